"""Compose a run: validated config → grid → env + policy per controller → rollouts → outputs.

Outputs in the run directory: ``metrics.json`` (scenario, resolved config, one record per
rollout, a summary per controller), ``trajectories.pt`` (a TensorDict indexed like the records),
``tb/`` (TensorBoard) and a summary table on the console.
"""

from __future__ import annotations

import math
import os
import statistics
from pathlib import Path
from typing import Any

import torch
from tensordict import TensorDict

from rl_vs_aqc.config import RunConfig
from rl_vs_aqc.controllers.aqc import AQCPolicy
from rl_vs_aqc.controllers.ddpg import DDPGPolicy
from rl_vs_aqc.design import AQCDesign, max_guaranteed_loss
from rl_vs_aqc.envs.build import DTYPE, Plants, make_design, make_env, make_levels, make_plants
from rl_vs_aqc.evaluation.grid import Grid, make_grid
from rl_vs_aqc.evaluation.rollout import rollout
from rl_vs_aqc.inspect.tensorboard import write_tensorboard
from rl_vs_aqc.io import json_safe, write_json
from rl_vs_aqc.training.policy_cache import get_policy
from rl_vs_aqc.verdicts import rollout_metrics


def make_aqc_policy(cfg: RunConfig, controller: str, design: AQCDesign, plants: Plants) -> AQCPolicy:
    """AQC or AC for the grid's plants."""
    N = plants.A.shape[0]
    c, q = cfg.controller, cfg.quantizer
    levels = make_levels(cfg)
    fixed = None
    if controller == "aqc" and q.rule == "fixed":
        fixed = int(torch.argmin((levels.m2 - q.fixed_m2).abs()))
    def expand(M):
        return (M.expand(N, *M.shape[1:]))
    return AQCPolicy(
        expand(design.A_s), plants.B, expand(design.P), design.Q, design.R, design.gamma,
        levels=levels if controller == "aqc" else None,
        K0=None if c.K0 is None else torch.tensor(c.K0, dtype=DTYPE),
        quantized=controller == "aqc", fixed_level=fixed)


def certificate(cfg: RunConfig, design: AQCDesign, plants: Plants) -> dict[str, Any]:
    """The packet-loss certificate (eq:packet_bound) with σ̄_A = max(‖A‖₂, max ‖A_w‖₂)."""
    sigma = max(float(torch.linalg.matrix_norm(plants.A, 2).max()),
                float(torch.linalg.matrix_norm(plants.A_w, 2).max()))
    p_star = float(max_guaranteed_loss(design.P[0], design.R, design.gamma, sigma))
    return {"sigma_A": sigma, "max_guaranteed_p_bar": p_star,
            "p_bar_certified": {str(p): p < p_star for p in cfg.p_bar}}


def make_records(controller: str, cfg: RunConfig, grid: Grid, m: dict[str, torch.Tensor]) -> list[dict]:
    """One tidy record per rollout; non-finite numbers become null."""
    cols = {k: t.tolist() for k, t in m.items()}
    alpha2 = grid.alpha2.tolist()
    recs = []
    for i in range(len(grid)):
        settle = cols["settling_step"][i]
        div = cols["diverged_step"][i]
        recs.append(json_safe({
            "controller": controller, "p_bar": grid.p_bar[i].item(),
            "alpha2": None if cfg.plant.explicit else alpha2[i], "t_d": int(grid.t_d[i]),
            "x0": grid.x0[i].tolist(), "seed": cfg.seed, "channel_seed": int(grid.seed[i]),
            "stable": bool(cols["stable"][i]),
            "peak_norm": cols["peak_norm"][i], "final_norm": cols["final_norm"][i],
            "settling_step": None if settle < 0 else int(settle),
            "iae": cols["iae"][i], "effort": cols["effort"][i],
            "loss_rate": cols["loss_rate"][i], "sector_violations": int(cols["sector_violations"][i]),
            "mean_level": None if controller == "ac" else cols["mean_level"][i],
            "diverged_step": None if div < 0 else int(div),
        }))
    return recs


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


def run(cfg: RunConfig, out_dir: Path, resolved: dict | None = None, progress_bar: bool = True) -> dict:
    """Evaluate every controller of the scenario on the grid and write the run's outputs."""
    torch.manual_seed(cfg.seed)
    out_dir = Path(out_dir)
    grid = make_grid(list(cfg.alpha2) if not cfg.plant.explicit else [math.nan], list(cfg.p_bar),
                     list(cfg.t_d), [list(v) for v in cfg.x0], cfg.eval.n_seeds, dtype=DTYPE)
    plants = make_plants(cfg, grid)
    design = make_design(cfg, plants)
    records: list[dict] = []
    trajs: list[TensorDict] = []
    ddpg_info = None
    for controller in cfg.controllers:
        env = make_env(cfg, grid, plants, design, controller)
        if controller == "ddpg":
            entry = get_policy(cfg, design, log_dir=out_dir / "tb", progress_bar=progress_bar)
            policy = DDPGPolicy(entry.actor)
            ddpg_info = {"policy": str(entry.path), "trained": entry.trained, "cache_hit": not entry.trained
                         and not cfg.policy, "train_seconds": entry.meta["train_seconds"],
                         "frames": entry.meta["frames"], "best_eval": entry.meta["best"],
                         "at_origin": entry.meta["origin"], "train": entry.meta["fingerprint"]["train"]}
        else:
            policy = make_aqc_policy(cfg, controller, design, plants)
            env.append_transform(policy.make_tensordict_primer())
        traj = rollout(env, policy, cfg.eval.horizon)
        m = rollout_metrics(traj["x"], traj["v"], traj["eta"], traj["sector_violation"],
                            traj["m2"], traj["ctrl_on"], traj["diverged"], tol=cfg.eval.tol,
                            x_div=cfg.eval.x_div, tail_fraction=cfg.eval.tail_fraction)
        records += make_records(controller, cfg, grid, m)
        trajs.append(traj.exclude("ctrl_on", "diverged", "level", "sector_violation"))
    summary = summarize(records)
    result = {
        "scenario": cfg.scenario,
        "config": resolved if resolved is not None else {},
        "design": {"P": design.P[0].tolist(), "K_g": design.K_g[0].tolist(),
                   "A_s": design.A_s[0].tolist(), "eps": float(design.eps[0]),
                   **certificate(cfg, design, plants)},
        "records": records,
        "summary": summary,
    }
    if ddpg_info is not None:
        result["ddpg"] = ddpg_info
    out_dir.mkdir(parents=True, exist_ok=True)
    write_json(out_dir / "metrics.json", result)
    traj_all = torch.cat(trajs, 0) if len(trajs) > 1 else trajs[0]
    torch.save(traj_all, out_dir / "trajectories.pt.tmp")
    os.replace(out_dir / "trajectories.pt.tmp", out_dir / "trajectories.pt")
    write_tensorboard(out_dir / "tb", cfg.scenario, records, traj_all, summary, cfg.eval.tb_traces)
    print(f"scenario {cfg.scenario}: {len(records)} rollouts, horizon {cfg.eval.horizon}, "
          f"seed {cfg.seed}; certified p̄ < {result['design']['max_guaranteed_p_bar']:.4f}")
    if ddpg_info is not None:
        how = "trained" if ddpg_info["trained"] else "loaded"
        print(f"DDPG policy {how}: {ddpg_info['policy']} ({ddpg_info['frames']} frames, "
              f"{ddpg_info['train_seconds']:.0f} s of training)")
    print(format_table(records))
    return result
