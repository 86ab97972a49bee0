"""Compose a run: validated config → grid → env + policy per controller → rollouts → outputs.

Outputs in the run directory: ``metrics.json`` (scenario, resolved config, one record per
rollout, a summary per controller), ``trajectories.pt`` (a TensorDict indexed like the records),
``tb/`` (TensorBoard) and a summary table on the console.
"""

from __future__ import annotations

import gc
import math
import statistics
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModuleBase

from rl_vs_aqc.config import AUTO_FUSED, AUTO_TRAJECTORIES, LEARNERS, RunConfig, evaluated_runs, run_name
from rl_vs_aqc.controllers.aqc import AQCPolicy
from rl_vs_aqc.controllers.ddpg import DDPGPolicy
from rl_vs_aqc.design import AQCDesign, max_guaranteed_loss
from rl_vs_aqc.envs.build import DTYPE, Plants, fixed_level, make_design, make_env, make_levels, make_plants
from rl_vs_aqc.evaluation.fused import fused_rollout, problem, supports
from rl_vs_aqc.evaluation.grid import Grid, make_grid
from rl_vs_aqc.evaluation.rollout import METRIC_KEYS, rollout
from rl_vs_aqc.inspect.tensorboard import trace_indices, write_tensorboard
from rl_vs_aqc.io import (
    RECORDS_FILE,
    TRAJECTORY_PARTS,
    atomic_dir,
    cat_trajectories,
    save_tensordict,
    write_json,
    write_records_parquet,
)
from rl_vs_aqc.training.algorithms.base import obs_key
from rl_vs_aqc.training.policy_cache import PolicyEntry, get_policies, load_policy
from rl_vs_aqc.verdicts import rollout_metrics

RECORDS_IN_JSON = 20_000  # larger runs keep their records in records.parquet, not metrics.json


def make_aqc_policy(cfg: RunConfig, controller: str, design: AQCDesign, plants: Plants) -> AQCPolicy:
    """AQC or AC for the grid's plants."""
    N = plants.A.shape[0]
    c, q = cfg.controller, cfg.quantizer
    quantized = controller == "aqc" and q.enabled  # without the quantizer AQC's law is AC's
    levels = make_levels(cfg)
    fixed = fixed_level(cfg, levels) if quantized else None
    def expand(M):
        return (M.expand(N, *M.shape[1:]))
    return AQCPolicy(
        expand(design.A_s), plants.B, expand(design.P), design.Q, design.R, design.gamma,
        levels=levels if quantized else None,
        K0=None if c.K0 is None else torch.tensor(c.K0, dtype=DTYPE),
        quantized=quantized, fixed_level=fixed)


def certificate(cfg: RunConfig, design: AQCDesign, plants: Plants) -> dict[str, Any]:
    """The packet-loss certificate (eq:packet_bound) with σ̄_A = max(‖A‖₂, max ‖A_w‖₂)."""
    sigma = max(float(torch.linalg.matrix_norm(plants.A, 2).max()),
                float(torch.linalg.matrix_norm(plants.A_w, 2).max()))
    p_star = float(max_guaranteed_loss(design.P[0], design.R, design.gamma, sigma))
    return {"sigma_A": sigma, "max_guaranteed_p_bar": p_star,
            "p_bar_certified": {str(p): p < p_star for p in cfg.p_bar}}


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


@dataclass
class Evaluation:
    """What :func:`evaluate` computed: the grid, its plants and AQC design, one record per rollout,
    the trajectories indexed like the records (None with ``eval.trajectories=false``), the traced
    subset (``trace_rows`` into the records, ``traces`` their trajectories) and the learners' policies
    used (``policies``: every learner's, in controller order)."""

    grid: Grid
    plants: Plants
    design: AQCDesign
    records: list[dict]
    traj: TensorDict | None
    trace_rows: list[int]
    traces: TensorDict | None
    policies: list[dict]


def _policy_info(entry: PolicyEntry, cfg: RunConfig, seed: int) -> dict:
    return {"algo": cfg.algo.name, "train_seed": seed, "policy": str(entry.path), "trained": entry.trained,
            "cache_hit": not entry.trained and not cfg.policy, "train_seconds": entry.meta["train_seconds"],
            "frames": entry.meta["frames"], "best_eval": entry.meta["best"],
            "at_origin": entry.meta["origin"], "train": entry.meta["fingerprint"]["train"],
            "ensemble": bool(entry.meta["fingerprint"].get("ensemble", False)),
            "ensemble_size": entry.meta.get("ensemble_size")}


def shard_indices(n: int, i: int, shards: int) -> torch.Tensor:
    """The i-th of ``shards`` disjoint, contiguous parts of 0..n−1, their sizes within one of each
    other; the parts in order are the whole grid in order."""
    return torch.arange(i * n // shards, (i + 1) * n // shards)


def chunks(n: int, size: int) -> list[torch.Tensor]:
    """The plant indices 0..n−1 in consecutive chunks of ``size`` (one chunk when size is 0)."""
    size = n if size <= 0 else size
    return [torch.arange(a, min(n, a + size)) for a in range(0, n, size)]


def evaluate(cfg: RunConfig, tb_dir: Path | None = None, progress_bar: bool = True,
             extra: dict[str, TensorDictModuleBase] | None = None, traj_dir: Path | None = None) -> Evaluation:
    """Every controller of ``cfg`` (a learner once per training seed), then each policy of ``extra``
    (name → a policy module reading ``"observation"``, writing ``"action"``; it acts through the
    quantizer with the trajectory rule, as a learner does), on the grid α2 × p̄ × t_d × x0 ×
    channel seed, ``eval.chunk`` plants at a time, each chunk reduced to its records as it finishes
    (peak memory is bounded by the chunk unless trajectories are kept; every plant's channel stream
    and dynamics are its own, so the records do not depend on the chunk size); the trained
    policies' curves go to ``tb_dir/train``. With ``traj_dir``, kept trajectories of a run of more
    than ``AUTO_TRAJECTORIES`` rollouts are written there chunk by chunk in float32
    (:func:`write_trajectory_part`) instead of being kept in memory."""
    if cfg.sb3:  # policy=sb3:PATH: the Stable-Baselines3 agent beside the scenario's controllers
        from rl_vs_aqc.api import CallablePolicy
        from rl_vs_aqc.sb3 import load

        extra = {"sb3": CallablePolicy(load(cfg.sb3, trusted=cfg.sb3_trusted)), **(extra or {})}
    torch.manual_seed(cfg.seed)
    grid = make_grid(list(cfg.alpha2) if not cfg.plant.explicit else [math.nan], list(cfg.p_bar),
                     list(cfg.t_d), [list(v) for v in cfg.x0], cfg.eval.n_seeds, dtype=DTYPE)
    if cfg.eval.shard is not None:
        grid = grid.subset(shard_indices(len(grid), *cfg.eval.shard))
    plants = make_plants(cfg, grid)
    design = make_design(cfg, plants)
    keep = None if cfg.eval.trajectories else METRIC_KEYS
    n_runs = evaluated_runs(cfg.controllers, len(cfg.train_seeds)) + len(extra or {})
    parts = [] if traj_dir is not None and cfg.eval.trajectories and len(grid) * n_runs > AUTO_TRAJECTORIES else None
    records: list[dict] = []
    trajs: list[TensorDict] = []
    trace_rows: list[int] = []
    traces: list[TensorDict] = []
    infos: list[dict] = []
    for controller in (*cfg.controllers, *(extra or {})):
        if extra and controller in extra:
            runs = [(extra[controller], None)]
        elif controller in LEARNERS:
            lcfg = cfg.for_learner(controller)
            log = tb_dir if tb_dir is None or controller == "ddpg" else tb_dir / controller  # <tb>/td3/train
            entries = get_policies(lcfg, design, cfg.train_seeds, log_dir=log, progress_bar=progress_bar)
            infos += [_policy_info(e, lcfg, s) for e, s in zip(entries, cfg.train_seeds, strict=True)]
            runs = [(DDPGPolicy(e.actor, gain=cfg.eval.trajectories, key=obs_key(lcfg), n_state=plants.A.shape[-1]), s)
                    for e, s in zip(entries, cfg.train_seeds, strict=True)]
        else:
            runs = [(None, None)]  # AQC/AC: built per chunk, for its plants
        rows = trace_indices(len(grid), cfg.eval.tb_traces)
        fused = use_fused(cfg, controller, len(grid), plants.B.shape[-1])
        size = cfg.eval.chunk
        for learned, seed in runs:
            trace_rows += [len(records) + i for i in rows]
            if fused and rows:  # the traced rows' steps from the env path, on those plants alone
                traced = torch.tensor(rows, dtype=torch.long)
                traces.append(_env_rollout(cfg, grid.subset(traced), plants.subset(traced), design, controller,
                                           learned, keep)[0])
            for idx in chunks(len(grid), size):
                g, pl = grid.subset(idx), plants.subset(idx)
                if fused:  # the same records as the env path
                    m = fused_rollout(*problem(cfg, g, pl, design, controller), g.x0)
                else:
                    traj, m = _env_rollout(cfg, g, pl, design, controller, learned, keep)
                    start = int(idx[0])
                    local = torch.tensor([i - start for i in rows if start <= i < start + len(idx)],
                                         dtype=torch.long)
                    if len(local):
                        traces.append(traj[local])
                    if parts is not None:
                        parts.append(write_trajectory_part(traj_dir, len(parts), traj, controller, len(records)))
                    elif cfg.eval.trajectories:
                        trajs.append(traj)
                    del traj
                with gc_paused():
                    records += make_records(controller, cfg, g, m, train_seed=seed)  # the chunk reduced to records
                del m
    if parts is not None:
        write_json(traj_dir / "index.json", {"dtype": "float32", "rollouts": len(records), "parts": parts})
    return Evaluation(grid, plants, design, records, cat_trajectories(trajs), trace_rows, cat_trajectories(traces),
                      infos)


def write_trajectory_part(traj_dir: Path, i: int, traj: TensorDict, controller: str, first_row: int) -> dict:
    """One chunk's trajectories as ``part-i.pt``, floating entries in float32 (half the bytes of
    float64; states to 7 significant digits, enough to plot and inspect, while the records keep
    float64), and its index entry: the file, the controller and the rows of the records it holds."""
    name = f"part-{i:05d}.pt"
    save_tensordict(traj_dir / name, traj.apply(lambda t: t.to(torch.float32) if t.is_floating_point() else t))
    return {"file": name, "controller": controller, "rows": [first_row, first_row + traj.batch_size[0]]}


def use_fused(cfg: RunConfig, controller: str, n_rollouts: int, n_inputs: int) -> bool:
    """Whether ``controller`` runs through the fused step: AQC or AC with one input, trajectories not
    kept, and ``eval.fused`` true, or auto with at least ``AUTO_FUSED`` rollouts (below that, the
    compilation is not paid back)."""
    if cfg.eval.fused is False or cfg.eval.trajectories or not supports(controller, n_inputs):
        return False
    return cfg.eval.fused is True or n_rollouts >= AUTO_FUSED


def _env_rollout(cfg: RunConfig, g: Grid, pl: Plants, design: AQCDesign, controller: str,
                 learned: TensorDictModuleBase | None, keep) -> tuple[TensorDict, dict[str, torch.Tensor]]:
    """The TorchRL path: env + policy rolled out, the trajectories (what the metrics need, or all
    with ``keep=None``) and their metrics."""
    policy = learned if learned is not None else make_aqc_policy(cfg, controller, design, pl)
    env = make_env(cfg, g, pl, design, controller)
    if controller in ("aqc", "ac"):
        env.append_transform(policy.make_tensordict_primer())
    traj = rollout(env, policy, cfg.eval.horizon, keep=keep)
    m = rollout_metrics(traj["x"], traj["v"], traj["eta"], traj["sector_violation"], traj["m2"],
                        traj["ctrl_on"], traj["diverged"], tol=cfg.eval.tol, x_div=cfg.eval.x_div,
                        tail_fraction=cfg.eval.tail_fraction, t_d=g.t_d)
    return traj.exclude("ctrl_on", "diverged", "level", "sector_violation"), m


def run(cfg: RunConfig, out_dir: Path, resolved: dict | None = None, progress_bar: bool = True) -> dict:
    """Evaluate every controller of the scenario on the grid and write the run's outputs; with
    ``cfg.experiment`` also that experiment's figure or tables (:mod:`rl_vs_aqc.report`)."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    with atomic_dir(out_dir / TRAJECTORY_PARTS) as staged:  # renamed into place once the run is written
        return _run(cfg, out_dir, resolved, progress_bar, staged)


def _run(cfg: RunConfig, out_dir: Path, resolved: dict | None, progress_bar: bool, staged: Path) -> dict:
    ev = evaluate(cfg, out_dir / "tb", progress_bar=progress_bar, traj_dir=staged if cfg.experiment is None else None)
    records = ev.records
    with gc_paused():
        summary = summarize(records)
    result = {
        "scenario": cfg.scenario,
        "config": resolved if resolved is not None else {},
        "design": {"P": ev.design.P[0].tolist(), "K_g": ev.design.K_g[0].tolist(),
                   "A_s": ev.design.A_s[0].tolist(), "eps": float(ev.design.eps[0]),
                   **certificate(cfg, ev.design, ev.plants)},
        "records": records,
        "summary": summary,
    }
    ddpg = [p for p in ev.policies if p["algo"] == "ddpg"]
    if ddpg:
        result["ddpg"] = ddpg[0]
        result["ddpg_policies"] = ddpg
    if ev.policies:
        result["policies"] = ev.policies
    learned = None
    if cfg.certify:
        from rl_vs_aqc.certify import for_run

        learned = {(p["algo"], p["train_seed"]): load_policy(p["policy"])[0] for p in ev.policies}
        result["certificates"] = for_run(cfg, ev.design, learned)
    with gc_paused():
        if len(records) > RECORDS_IN_JSON:
            write_records_parquet(out_dir / RECORDS_FILE, records)
            write_json(out_dir / "metrics.json", {**result, "records": None, "records_file": RECORDS_FILE})
        else:
            write_json(out_dir / "metrics.json", result)
    if ev.traj is not None:
        save_tensordict(out_dir / "trajectories.pt", ev.traj)
    elif any(staged.iterdir()):
        (out_dir / "trajectories.pt").unlink(missing_ok=True)
        print(f"trajectories of {len(records):,} rollouts written chunk by chunk in float32 under "
              f"{out_dir / TRAJECTORY_PARTS} (rl_vs_aqc.io.read_trajectories reads them)")
    logger = write_tensorboard(out_dir / "tb", run_name(cfg.scenario, cfg.p_bar, cfg.seed),
                               [records[i] for i in ev.trace_rows],
                               ev.traces, summary, cfg.eval.tb_traces)
    if resolved and (resolved.get("eval") or {}).get("trajectories") == "auto" and not cfg.eval.trajectories:
        print(f"trajectories not kept: {len(records):,} rollouts > {AUTO_TRAJECTORIES:,} (eval.trajectories=auto; "
              "eval.trajectories=true keeps them)")
    print(f"scenario {cfg.scenario}: {len(records)} rollouts, horizon {cfg.eval.horizon}, "
          f"seed {cfg.seed}; certified p̄ < {result['design']['max_guaranteed_p_bar']:.4f}")
    for info in ev.policies:
        how = "trained" if info["trained"] else "loaded"
        print(f"{info['algo'].upper()} policy (seed {info['train_seed']}) {how}: {info['policy']} "
              f"({info['frames']} frames, "
              f"{info['train_seconds']:.0f} s of training)")
    with gc_paused():
        print(format_table(records))
    for c in result.get("certificates", []):
        seed = "" if c["train_seed"] is None else f" seed {c['train_seed']}"
        verdict = (f"certified, ball ‖x‖ ≤ {c['radius']:.3g}" if c["certified"] else
                   "asymptotic only" if c["asymptotic"] else "not certified")
        print(f"certificate {c['controller']}{seed} α2={c['alpha2']:g} "
              f"{'quantized' if c['quantized'] else 'no quantizer'}: {verdict} ({c['reason'][:90]})")
    if cfg.experiment is not None:
        from rl_vs_aqc.report.experiments import write_experiment

        write_experiment(cfg, ev, out_dir, logger, resolved=resolved, certificates=result.get("certificates"),
                         learned=learned)
    logger.experiment.close()  # every event on disk
    return result
