"""A run's records: one tidy dict per rollout (:func:`make_records`), their summaries per group
(:func:`summarize`) and the console table (:func:`format_table`)."""

from __future__ import annotations

import gc
import math
import statistics
from collections.abc import Iterator
from contextlib import contextmanager

import torch

from rl_vs_aqc.config import RunConfig
from rl_vs_aqc.evaluation.grid import Grid


@contextmanager
def gc_paused() -> Iterator[None]:
    """Python's cyclic collector off meanwhile: building and writing 100,000s of records (dicts,
    which form no cycles) otherwise triggers collections that scan them all again and again
    (a third of a 120,000-rollout run's time)."""
    was = gc.isenabled()
    gc.disable()
    try:
        yield
    finally:
        if was:
            gc.enable()


def make_records(controller: str, cfg: RunConfig, grid: Grid, m: dict[str, torch.Tensor],
                 train_seed: int | None = None) -> list[dict]:
    """One tidy record per rollout; non-finite numbers become null. ``train_seed``: a learner's."""
    def col(name: str, missing: int | None = None) -> list:
        vals = m[name].tolist()
        if missing is not None:  # an integer column with a "none" marker
            return [None if v == missing else int(v) for v in vals]
        return [v if math.isfinite(v) else None for v in vals] if m[name].is_floating_point() else vals

    alpha2 = [None] * len(grid) if cfg.plant.explicit else grid.alpha2.tolist()
    level = [None] * len(grid) if controller == "ac" or not cfg.quantizer.enabled else col("mean_level")
    names = ("p_bar", "alpha2", "t_d", "x0", "channel_seed", "stable", "peak_norm", "peak_after_switch",
             "final_norm", "settling_step", "iae", "effort", "loss_rate", "sector_violations", "mean_level",
             "diverged_step")
    after = col("peak_after_switch") if "peak_after_switch" in m else [None] * len(grid)
    columns = (grid.p_bar.tolist(), alpha2, grid.t_d.tolist(), grid.x0.tolist(), grid.seed.tolist(),
               [bool(v) for v in m["stable"].tolist()], col("peak_norm"), after, col("final_norm"),
               col("settling_step", -1), col("iae"), col("effort"), col("loss_rate"),
               [int(v) for v in m["sector_violations"].tolist()], level, col("diverged_step", -1))
    head = {"controller": controller}
    tail = {"seed": cfg.seed, "train_seed": train_seed}
    return [{**head, **dict(zip(names, row, strict=True)), **tail} for row in zip(*columns, strict=True)]


def _median(vals: list) -> float | None:
    vals = [v for v in vals if v is not None]
    return statistics.median(vals) if vals else None


def summarize(records: list[dict], keys: tuple[str, ...] = ("controller",)) -> dict[str, dict]:
    """Per group: n, stable_fraction, median settling step (stable rollouts), median and max peak,
    median IAE, realised loss rate."""
    groups: dict[str, list[dict]] = {}
    for r in records:
        groups.setdefault("/".join(str(r[k]) for k in keys), []).append(r)
    out = {}
    for name, rs in groups.items():
        stable = [r for r in rs if r["stable"]]
        peaks = [r["peak_norm"] for r in rs if r["peak_norm"] is not None]
        out[name] = {
            "n": len(rs),
            "stable_fraction": len(stable) / len(rs),
            "median_settling_step": _median([r["settling_step"] for r in stable]),
            "median_peak_norm": _median(peaks),
            "max_peak_norm": max(peaks) if peaks else None,
            "median_iae": _median([r["iae"] for r in rs]),
            "mean_loss_rate": sum(r["loss_rate"] for r in rs) / len(rs),
            "sector_violations": sum(r["sector_violations"] for r in rs),
        }
    return out


def _fmt(v: float | None, spec: str) -> str:
    return "-" if v is None else format(v, spec)


def format_table(records: list[dict]) -> str:
    """Side by side per p̄ (× α2 when several): for each controller the stable fraction, the median
    settling step of the stable rollouts, the largest peak ‖x‖ and the median IAE."""
    many_alpha = len({r["alpha2"] for r in records}) > 1
    cell_keys = ("p_bar", "alpha2") if many_alpha else ("p_bar",)
    controllers = list(dict.fromkeys(r["controller"] for r in records))
    stats = summarize(records, ("controller", *cell_keys))
    cells = list(dict.fromkeys("/".join(str(r[k]) for k in cell_keys) for r in records))
    label = "p̄/α2" if many_alpha else "p̄"
    width = 33
    head = f"{label:<12}" + "".join(f" | {c.upper():^{width}}" for c in controllers)
    sub = f"{'':<12}" + f" | {'stable':>6} {'settle':>6} {'peak':>9} {'IAE':>9}" * len(controllers)
    lines = [head, sub, "-" * len(sub)]
    for cell in cells:
        row = f"{cell:<12}"
        for c in controllers:
            s = stats.get(f"{c}/{cell}")
            row += (" | " + " " * width if s is None else
                    f" | {s['stable_fraction']:>6.2f} {_fmt(s['median_settling_step'], '>6.0f')} "
                    f"{_fmt(s['max_peak_norm'], '>9.3g')} {_fmt(s['median_iae'], '>9.3g')}")
        lines.append(row)
    return "\n".join(lines)
