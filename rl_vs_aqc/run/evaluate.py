"""Evaluate a configuration: grid → env + policy per controller (a learner's training seeds in one
batch, each seed's policy on its own copy of the grid) → rollouts → records, chunk by chunk, on the
env path or the fused step. The learners' policies are handed in
(:func:`rl_vs_aqc.training.policy_cache.resolve_policies`): evaluation loads, it never trains."""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModuleBase

from rl_vs_aqc.config import AUTO_FUSED, AUTO_TRAJECTORIES, RunConfig, evaluated_runs, is_learner
from rl_vs_aqc.controllers.actor_policy import BlockPolicy, policy_for
from rl_vs_aqc.controllers.callable import CallablePolicy
from rl_vs_aqc.design import AQCDesign, max_guaranteed_loss
from rl_vs_aqc.devices import moved
from rl_vs_aqc.envs.build import DTYPE, Plants, make_design, make_env, make_plants
from rl_vs_aqc.evaluation.fused import fused_rollout, problem, supports
from rl_vs_aqc.evaluation.grid import Grid, make_grid
from rl_vs_aqc.evaluation.rollout import METRIC_KEYS, rollout
from rl_vs_aqc.file_formats import cat_trajectories, save_tensordict, write_json
from rl_vs_aqc.run.records import gc_paused, make_records
from rl_vs_aqc.run.tensorboard_log import trace_indices
from rl_vs_aqc.sb3 import load
from rl_vs_aqc.training.algorithms.base import obs_key
from rl_vs_aqc.training.policy_cache import PolicyEntry, resolve_policies
from rl_vs_aqc.training.prior import make_aqc_policy, residual_prior
from rl_vs_aqc.verdicts import rollout_metrics


def certificate(cfg: RunConfig, design: AQCDesign, plants: Plants) -> dict[str, Any]:
    """The packet-loss certificate (eq:packet_bound) with σ̄_A = max(‖A‖₂, max ‖A_w‖₂)."""
    sigma = max(float(torch.linalg.matrix_norm(plants.A, 2).max()),
                float(torch.linalg.matrix_norm(plants.A_w, 2).max()))
    p_star = float(max_guaranteed_loss(design.P[0], design.R, design.gamma, sigma))
    return {"sigma_A": sigma, "max_guaranteed_p_bar": p_star,
            "p_bar_certified": {str(p): p < p_star for p in cfg.p_bar}}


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


Piece = tuple[int, int, int]  # (member, first cell, end cell): rows member·N + first … member·N + end − 1


def batches(members: int, n: int, size: int) -> list[list[Piece]]:
    """The rows of ``members`` copies of an n-cell grid in batches of at most ``size`` rows (0: one
    batch): each member's cells cut as :func:`chunks` cuts them alone, whole pieces packed in order.
    Each policy so acts on the blocks it would act on alone (a float32 tanh's last bits depend on its
    block's length: its tail is computed apart), and its records, gains and inputs are those."""
    out: list[list[Piece]] = []
    total = 0
    for i in range(members):
        for c in chunks(n, size):
            piece = (i, int(c[0]), int(c[-1]) + 1)
            if out and (size <= 0 or total + len(c) <= size):
                out[-1].append(piece)
                total += len(c)
            else:
                out.append([piece])
                total = len(c)
    return out


def evaluate(cfg: RunConfig, policies: dict[str, list[PolicyEntry]] | None = None,
             extra: dict[str, TensorDictModuleBase] | None = None, traj_dir: Path | None = None) -> Evaluation:
    """Every controller of ``cfg`` (a learner once per training seed, its seeds' copies of the grid
    rolled out as one batch, with ``policies[learner]`` resolved beforehand; ``None``: loaded from the
    cache or the zoo, a missing one refused), then each policy of ``extra`` (name → a policy module
    reading ``"observation"``, writing ``"action"``; it acts through the quantizer with the trajectory
    rule, as a learner does), on the grid α2 × p̄ × t_d × x0 × channel seed, at most ``eval.chunk``
    plants at a time (:func:`batches`: a learner's seeds cut alike, whole pieces packed), each chunk reduced to
    its records as it finishes (peak memory is bounded by the chunk unless trajectories are kept;
    every plant's channel stream and dynamics are its own, so the records do not depend on the
    chunk size). With ``traj_dir``, kept trajectories of a run of more than ``AUTO_TRAJECTORIES``
    rollouts are written there chunk by chunk in float32 (:func:`write_trajectory_part`) instead of
    being kept in memory."""
    if cfg.sb3:  # policy=sb3:PATH: the Stable-Baselines3 agent beside the scenario's controllers
        extra = {"sb3": CallablePolicy(load(cfg.sb3, trusted=cfg.sb3_trusted)), **(extra or {})}
    if policies is None:
        policies = resolve_policies(cfg, train=False)
    torch.manual_seed(cfg.seed)
    grid = make_grid(list(cfg.alpha2) if not cfg.plant.explicit else [math.nan], list(cfg.p_bar),
                     list(cfg.t_d), [list(v) for v in cfg.x0], cfg.eval.n_seeds, dtype=DTYPE)
    if cfg.eval.shard is not None:
        grid = grid.subset(shard_indices(len(grid), *cfg.eval.shard))
    plants = make_plants(cfg, grid)
    design = make_design(cfg, plants)
    keep = None if cfg.eval.trajectories else METRIC_KEYS
    n_runs = evaluated_runs(cfg.controllers, len(cfg.train_seeds)) + len(extra or {})
    out = _Outputs(parts=[] if traj_dir is not None and cfg.eval.trajectories
                   and len(grid) * n_runs > AUTO_TRAJECTORIES else None)
    N = len(grid)
    for controller in (*cfg.controllers, *(extra or {})):
        members = _runs(cfg, controller, policies, extra, plants, out.infos)
        # a learner's seeds as one batch, member-major: seed i's policy acts on rows i·N … (i+1)·N − 1
        rows = [i * N + r for i in range(len(members)) for r in trace_indices(N, cfg.eval.tb_traces)]
        fused = use_fused(cfg, controller, N, plants.B.shape[-1])  # AQC or AC: one member
        if fused and rows:  # the traced rows' steps from the env path, on those plants alone
            traced = torch.tensor(rows, dtype=torch.long)
            out.traces.append(_env_rollout(cfg, grid.subset(traced), plants.subset(traced), design, controller,
                                           members[0][0], keep)[0])
        out.trace_rows += [len(out.records) + i for i in rows]
        for pieces in batches(len(members), N, cfg.eval.chunk):
            _chunk(cfg, grid, plants, design, controller, members, pieces, rows, fused, keep, out, traj_dir)
    if out.parts is not None:
        write_json(traj_dir / "index.json", {"dtype": "float32", "rollouts": len(out.records), "parts": out.parts})
    return Evaluation(grid, plants, design, out.records, cat_trajectories(out.trajs), out.trace_rows,
                      cat_trajectories(out.traces), out.infos)


@dataclass
class _Outputs:
    """What the chunks of every controller add up to (``parts``: trajectory files written, or None)."""

    parts: list[dict] | None
    records: list[dict] = field(default_factory=list)
    trajs: list[TensorDict] = field(default_factory=list)
    trace_rows: list[int] = field(default_factory=list)
    traces: list[TensorDict] = field(default_factory=list)
    infos: list[dict] = field(default_factory=list)


def _runs(cfg: RunConfig, controller: str, policies: dict[str, list[PolicyEntry]],
          extra: dict[str, TensorDictModuleBase] | None, plants: Plants, infos: list[dict]) -> list[tuple]:
    """(policy module, training seed) of each evaluation of ``controller``: a learner once per
    seed (its entry's info added to ``infos``), AQC/AC once with no module (built per chunk)."""
    if extra and controller in extra:
        return [(extra[controller], None)]
    if not is_learner(controller):
        return [(None, None)]
    lcfg = cfg.for_learner(controller)
    entries = policies[controller]
    infos += [_policy_info(e, lcfg, s) for e, s in zip(entries, cfg.train_seeds, strict=True)]
    return [(policy_for(copy.deepcopy(e.actor).to(cfg.device), gain=cfg.eval.trajectories, key=obs_key(lcfg),
                        n_state=plants.A.shape[-1]), s) for e, s in zip(entries, cfg.train_seeds, strict=True)]


def _chunk(cfg: RunConfig, grid: Grid, plants: Plants, design: AQCDesign, controller: str,
           members: list[tuple[TensorDictModuleBase | None, int | None]], pieces: list[Piece], rows: list[int],
           fused: bool, keep, out: _Outputs, traj_dir: Path | None) -> None:
    """One batch of the members' stacked grid (row i·N + j: member i, grid cell j; ``pieces``, from
    :func:`batches`) rolled out in one env, each piece's rows under its member's policy
    (:class:`BlockPolicy`), and reduced to its records (its traced rows and, when kept, its
    trajectories set aside or written)."""
    cell = torch.cat([torch.arange(a, b) for _, a, b in pieces])
    counts = [b - a for _, a, b in pieces]
    g, pl = grid.subset(cell), plants.subset(cell)
    if fused:  # the same records as the env path
        m = fused_rollout(*problem(cfg, g, pl, design, controller), g.x0)
    else:
        policies = [members[i][0] for i, _, _ in pieces]
        learned = policies[0] if len(pieces) == 1 else BlockPolicy(policies, counts)
        traj, m = _env_rollout(cfg, g, pl, design, controller, learned, keep)
        start = pieces[0][0] * len(grid) + pieces[0][1]  # the batch's first stacked row (pieces are consecutive)
        local = torch.tensor([i - start for i in rows if start <= i < start + len(cell)], dtype=torch.long)
        if len(local):
            out.traces.append(traj[local])
        if out.parts is not None:
            out.parts.append(write_trajectory_part(traj_dir, len(out.parts), traj, controller, len(out.records)))
        elif cfg.eval.trajectories:
            out.trajs.append(traj)
        del traj
    with gc_paused():  # the batch reduced to records, piece by piece (each with its member's seed)
        a = 0
        for (i, _, _), n in zip(pieces, counts, strict=True):
            out.records += make_records(controller, cfg, g.subset(torch.arange(a, a + n)),
                                        {k: v[a:a + n] for k, v in m.items()}, train_seed=members[i][1])
            a += n
    del m


def write_trajectory_part(traj_dir: Path, i: int, traj: TensorDict, controller: str, first_row: int) -> dict:
    """One chunk's trajectories as ``part-i.pt``, floating entries in float32 (half the bytes of
    float64; states to 7 significant digits, enough to plot and inspect, while the records keep
    float64), and its index entry: the file, the controller and the rows of the records it holds."""
    name = f"part-{i:05d}.pt"
    save_tensordict(traj_dir / name, traj.apply(lambda t: t.to(torch.float32) if t.is_floating_point() else t))
    return {"file": name, "controller": controller, "rows": [first_row, first_row + traj.batch_size[0]]}


def use_fused(cfg: RunConfig, controller: str, n_rollouts: int, n_inputs: int) -> bool:
    """Whether ``controller`` runs through the fused step: AQC or AC with one input, trajectories not
    kept, on the CPU (the kernel's), and ``eval.fused`` true, or auto with at least ``AUTO_FUSED``
    rollouts (below that, the compilation is not paid back)."""
    if (cfg.eval.fused is False or cfg.eval.trajectories or not supports(controller, n_inputs)
            or cfg.device != "cpu"):
        return False
    return cfg.eval.fused is True or n_rollouts >= AUTO_FUSED


def _env_rollout(cfg: RunConfig, g: Grid, pl: Plants, design: AQCDesign, controller: str,
                 learned: TensorDictModuleBase | None, keep) -> tuple[TensorDict, dict[str, torch.Tensor]]:
    """The TorchRL path on ``cfg.device``: env + policy rolled out, the trajectories (what the
    metrics need, or all with ``keep=None``) and their metrics, both brought back to the CPU."""
    dev = torch.device(cfg.device)
    g, pl, design = moved(g, dev), moved(pl, dev), moved(design, dev)  # once: the policy and env take them as they are
    policy = learned if learned is not None else make_aqc_policy(cfg, controller, design, pl.B)
    env = make_env(cfg, g, pl, design, controller, prior=residual_prior(cfg, design))
    if controller in ("aqc", "ac"):
        env.append_transform(policy.make_tensordict_primer())
    traj = rollout(env, policy, cfg.eval.horizon, keep=keep)
    m = rollout_metrics(traj["x"], traj["v"], traj["eta"], traj["sector_violation"], traj["m2"],
                        traj["ctrl_on"], traj["diverged"], tol=cfg.eval.tol, x_div=cfg.eval.x_div,
                        tail_fraction=cfg.eval.tail_fraction, t_d=g.t_d)
    traj = traj.exclude("ctrl_on", "diverged", "level", "sector_violation")
    return (traj, m) if dev.type == "cpu" else (traj.cpu(), {k: v.cpu() for k, v in m.items()})
