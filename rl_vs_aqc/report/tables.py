"""Table 1 (✓/✗ per α2 with η ≡ 1, as the paper draws it) and its packet-loss version
(P(✓) with a 95 % Wilson interval per α2 and p̄), as Markdown and CSV."""

from __future__ import annotations

import csv
from pathlib import Path

from rl_vs_aqc.file_formats import atomic_write
from rl_vs_aqc.report.stats import Cell

LABELS = {"ddpg": "RL", "aqc": "AQC", "ac": "AC"}
ORDER = ("ddpg", "aqc", "ac")


def _controllers(grid: dict) -> list[str]:
    present = {k[0] for k in grid}
    return [c for c in ORDER if c in present]


def _alphas(grid: dict) -> list[float]:
    return sorted({k[1] for k in grid})


def _num(a: float) -> str:
    return f"{a:g}"


def table1_rows(grid: dict[tuple, Cell], p_bar: float = 0.0) -> list[dict]:
    """One row per α2: ``alpha2``, then per controller its ✓ (bool) and stable fraction."""
    ctrls = _controllers(grid)
    rows = []
    for a in _alphas(grid):
        row: dict = {"alpha2": a}
        for c in ctrls:
            cell = grid.get((c, a, p_bar))
            row[LABELS[c].lower()] = None if cell is None else cell.check
            row[f"{LABELS[c].lower()}_fraction"] = None if cell is None else cell.rollout_fraction
        rows.append(row)
    return rows


def write_table1_csv(path: Path, rows: list[dict]) -> None:
    cols = ["alpha2", "rl", "aqc", "ac", "rl_fraction", "aqc_fraction", "ac_fraction"]
    with atomic_write(path) as tmp, open(tmp, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=cols, extrasaction="ignore")
        w.writeheader()
        for r in rows:
            w.writerow({k: ("" if r.get(k) is None else str(r[k]).lower() if isinstance(r.get(k), bool)
                            else (_num(r[k]) if k == "alpha2" else f"{r[k]:.4f}")) for k in cols})


def table1_markdown(grid: dict[tuple, Cell], p_bar: float = 0.0) -> str:
    """The paper's layout: a row per controller, a column per α2; ✓ (stable for every t_d and x0)
    or ✗, with the fraction of stable rollouts beside it."""
    alphas, ctrls = _alphas(grid), _controllers(grid)
    lines = ["| α2 = | " + " | ".join(_num(a) for a in alphas) + " |",
             "|---|" + "---|" * len(alphas)]
    for c in ctrls:
        cells = []
        for a in alphas:
            cell = grid.get((c, a, p_bar))
            cells.append("" if cell is None else f"{'✓' if cell.check else '✗'} {cell.rollout_fraction:.2f}")
        lines.append(f"| {LABELS[c]} | " + " | ".join(cells) + " |")
        if c == "ddpg" and any(cell.trials > 1 for k, cell in grid.items() if k[0] == c and k[2] == p_bar):
            # one trial per training seed at p̄ = 0: how many seeds alone would earn the ✓
            lines.append("| RL seeds ✓ | " + " | ".join(
                "" if (cell := grid.get((c, a, p_bar))) is None else f"{cell.successes}/{cell.trials}"
                for a in alphas) + " |")
    return "\n".join(lines)


def loss_markdown(grid: dict[tuple, Cell], p_bars: list[float]) -> str:
    """Per p̄, a row per α2: P(✓) [95 % Wilson interval] per controller, and the trials behind it."""
    ctrls = _controllers(grid)
    out = []
    for p in p_bars:
        trials = {c: next((v.trials for k, v in grid.items() if k[0] == c and k[2] == p), 0) for c in ctrls}
        out += [f"### p̄ = {p:g}", "",
                "| α2 | " + " | ".join(f"{LABELS[c]} P(✓) [95 % CI], n = {trials[c]}" for c in ctrls) + " |",
                "|---|" + "---|" * len(ctrls)]
        for a in _alphas(grid):
            row = []
            for c in ctrls:
                cell = grid.get((c, a, p))
                row.append("" if cell is None else f"{cell.p:.2f} [{cell.low:.2f}, {cell.high:.2f}]")
            out.append(f"| {_num(a)} | " + " | ".join(row) + " |")
        out.append("")
    return "\n".join(out)


def write_loss_csv(path: Path, grid: dict[tuple, Cell]) -> None:
    cols = ["p_bar", "alpha2", "controller", "trials", "successes", "p_stable", "wilson_low", "wilson_high",
            "rollouts", "rollout_fraction"]
    with atomic_write(path) as tmp, open(tmp, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(cols)
        for (c, a, p), cell in sorted(grid.items(), key=lambda kv: (kv[0][2], kv[0][1], ORDER.index(kv[0][0]))):
            w.writerow([f"{p:g}", _num(a), LABELS[c].lower(), cell.trials, cell.successes, f"{cell.p:.4f}",
                        f"{cell.low:.4f}", f"{cell.high:.4f}", cell.rollouts, f"{cell.rollout_fraction:.4f}"])
