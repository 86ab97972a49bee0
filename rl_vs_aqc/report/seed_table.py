"""The per-seed table of a learner run: for each (learner, training seed) of a run's
``metrics.json``, how many test x0 meet the run's verdict (every rollout from that x0 stable), the kept
policy's frames, attempt and candidate, its selection score in training (stable held-out selection
states and their worst tail: states the test x0 are not among), its local gain ∂μ/∂x(0) and offset
μ(0), and the training wall.

``python -m rl_vs_aqc.report.seed_table RUN_DIR [RUN_DIR ...]`` prints it as markdown, with the count
of seeds meeting the verdict from every test x0 and its 95 % Wilson interval (the issue-#11 measure,
on a run at α2 = α1, η ≡ 1).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from rl_vs_aqc.report.stats import wilson_interval


def seed_rows(metrics: dict) -> list[dict]:
    """One row per (learner, training seed) of a run's metrics."""
    by_x0: dict[tuple, dict[tuple, bool]] = {}
    for r in metrics["records"]:
        if r.get("train_seed") is None:
            continue
        key = (r["controller"], r["train_seed"])
        x0 = tuple(r["x0"])
        by_x0.setdefault(key, {})
        by_x0[key][x0] = by_x0[key].get(x0, True) and bool(r["stable"])
    rows = []
    for p in metrics["policies"]:
        key = (p["algo"], p["train_seed"])
        best, origin = p["best_eval"], p["at_origin"]
        stable = by_x0.get(key, {})
        rows.append({"algo": p["algo"], "seed": p["train_seed"], "stable_x0": sum(stable.values()),
                     "n_x0": len(stable), "frames_kept": best.get("frames"), "attempt": best.get("attempt", 0),
                     "candidate": best.get("candidate", "online"), "best_tail": best.get("worst_tail"),
                     "held_out_stable": best.get("n_stable"),
                     "J0": origin["J0"], "mu0": origin["mu0"][0], "train_seconds": p.get("train_seconds")})
    return rows


def markdown(rows: list[dict]) -> str:
    out = []
    for algo in dict.fromkeys(r["algo"] for r in rows):
        mine = [r for r in rows if r["algo"] == algo]
        ok = sum(r["stable_x0"] == r["n_x0"] > 0 for r in mine)
        lo, hi = wilson_interval(ok, len(mine))
        out += [f"**{algo.upper()}**: {ok} of {len(mine)} seeds meet the verdict from every test x0 "
                f"({ok / len(mine):.2f}, 95 % Wilson [{lo:.2f}, {hi:.2f}]).", "",
                "| seed | stable test x0 | frames kept | attempt, candidate | held-out stable | best held-out tail "
                "| ∂μ/∂x(0) | μ(0) | training wall |", "|---:|---:|---:|---|---:|---:|---|---:|---:|"]
        for r in mine:
            j0 = ", ".join(f"{v:.2f}" for v in r["J0"])
            wall = "—" if r["train_seconds"] is None else f"{r['train_seconds']:.0f} s"
            held = "—" if r["held_out_stable"] is None else str(r["held_out_stable"])
            out.append(f"| {r['seed']} | {r['stable_x0']}/{r['n_x0']} | {r['frames_kept']:,} | {r['attempt']}, "
                       f"{r['candidate']} | {held} | {r['best_tail']:.2g} | [{j0}] | {r['mu0']:+.3f} | {wall} |")
        out.append("")
    return "\n".join(out)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("runs", nargs="+", type=Path, help="run directories (each with a metrics.json)")
    args = ap.parse_args(argv)
    rows = [r for d in args.runs for r in seed_rows(json.loads((d / "metrics.json").read_text()))]
    print(markdown(rows))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
