"""Benchmarks: `python bench/run.py` prints one table, each row against a baseline measured in the
same run. Rows: plant-steps/s of the evaluation path (env + AQC policy + rollout loop, recording the
states) against a hand-written pure-torch loop of the same arithmetic (recording the states) and
against stepping one unbatched env per rollout; the wall time of the Table-1-with-loss grid (AQC and
AC); each learner's stacked update against TorchRL's loss per member and, for DDPG, that loss
vmapped over the stacked parameters, and against itself under ``torch.compile``
(``bench/updates.py``); training frames/s of each learner (DDPG, TD3, SAC
quick presets, one seed, one thread) against DDPG's, and seeds trained in parallel processes
(``train.jobs``) against the same seeds one after another; DDPG seed ensembles (S = 1, 8, 32
members in one process) against one seed trained alone, and TD3 and SAC ensembles of 10 (the learners
experiment's seeds per row) against one seed alone; peak memory. On a 2-core machine one run of
anything varies by up to ±40 %, so the ratios of the targets come from medians of runs that alternate
with their baselines.
``--threads`` torch threads (default: every usable core, as issue 4's targets are for the machine's
2 cores); numbers are for the machine it runs on (it prints which)."""

from __future__ import annotations

import argparse
import math
import platform
import resource
import statistics
import sys
import time
from dataclasses import replace
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from hydra import compose, initialize_config_dir  # noqa: E402
from omegaconf import OmegaConf  # noqa: E402
from tensordict import TensorDict  # noqa: E402

from rl_vs_aqc.config import validate  # noqa: E402
from rl_vs_aqc.design import gain_update  # noqa: E402
from rl_vs_aqc.envs.build import DTYPE, make_design, make_env, make_levels, make_plants  # noqa: E402
from rl_vs_aqc.evaluation.grid import Grid, make_grid  # noqa: E402
from rl_vs_aqc.evaluation.rollout import METRIC_KEYS, rollout  # noqa: E402
from rl_vs_aqc.plant import plant_step  # noqa: E402
from rl_vs_aqc.quantizer import choose_level_gain, log_quantize, quantizer_residual  # noqa: E402
from rl_vs_aqc.random_streams import stream_keys, uniform  # noqa: E402
from rl_vs_aqc.training.policy_cache import usable_cores  # noqa: E402
from rl_vs_aqc.training.prior import make_aqc_policy  # noqa: E402
from rl_vs_aqc.verdicts import tail_length  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
from updates import update_rows  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


def _cfg(*overrides):
    with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base="1.3"):
        return validate(OmegaConf.to_container(compose("config", overrides=list(overrides)), resolve=True))


def _grid(N: int):
    """N plants of the Table-1-with-loss grid α2 × p̄ × t_d × x0 × seed as issue 4 counts it: every
    p̄ (0 included) with every channel seed (``make_grid`` would keep one seed at p̄ = 0)."""
    n_seeds = max(1, -(-N // (20 * 4 * 5 * 3)))
    axes = (list(range(1, 21)), [10, 15, 20, 25, 30], [[1.0, -1.0], [-1.5, 0.5], [2.0, 1.0]])
    lossy = make_grid(axes[0], [0.15, 0.3, 0.6], *axes[1:], n_seeds, dtype=DTYPE)
    zero = make_grid(axes[0], [1e-300], *axes[1:], n_seeds, dtype=DTYPE)  # p̄ > 0 keeps the seeds …
    zero = Grid(**{**{f: getattr(zero, f) for f in zero.__dataclass_fields__},
                   "p_bar": torch.zeros_like(zero.p_bar)})  # … and is then set to exactly 0
    g = Grid(**{f: torch.cat([getattr(zero, f), getattr(lossy, f)]) for f in lossy.__dataclass_fields__})
    return g.subset(torch.arange(N))


def ours(cfg, N: int, H: int, controller: str = "aqc", keep=None) -> tuple[float, TensorDict]:
    """Seconds of the evaluation path's rollout (env + policy + ``rollout``) over the first N
    plants of the grid, and what it recorded."""
    grid = _grid(N)
    plants = make_plants(cfg, grid)
    design = make_design(cfg, plants)
    env = make_env(cfg, grid, plants, design, controller)
    pol = make_aqc_policy(cfg, controller, design, plants.B)
    env.append_transform(pol.make_tensordict_primer())
    t = time.perf_counter()
    out = rollout(env, pol, H, keep=keep)
    return time.perf_counter() - t, out


@torch.no_grad()
def raw(cfg, N: int, H: int) -> tuple[float, torch.Tensor]:
    """The same arithmetic as env + AQCPolicy, written as one plain loop over steps: seconds and the
    states (N, H+1, n). It does not hold a diverged plant (the env does), so it equals the env path
    on the plants that stay below x_div (``tests/test_bench.py``)."""
    grid = _grid(N)
    pl = make_plants(cfg, grid)
    d = make_design(cfg, pl)
    L = make_levels(cfg)
    A_s, P = d.A_s.expand(N, 2, 2), d.P.expand(N, 2, 2)
    keys = stream_keys(cfg.seed, grid.seed).unsqueeze(-1)
    p_bar, t_d = grid.p_bar.unsqueeze(-1), grid.t_d.unsqueeze(-1)
    x = grid.x0.clone()
    K = torch.zeros(N, 1, 2, dtype=DTYPE)
    x_prev, qs_prev = torch.zeros_like(x), torch.zeros(N, 1, dtype=DTYPE)
    eta_prev = torch.ones(N, 1, dtype=torch.bool)
    X = torch.empty(N, H + 1, 2, dtype=DTYPE)
    X[:, 0] = x
    t = time.perf_counter()
    for k in range(H):
        if k >= 2:
            K = gain_update(K, x_prev, x, qs_prev, eta_prev, A_s, pl.B, P, d.Q)
        idx, _ = choose_level_gain(K, pl.B, P, d.R, d.gamma, L)
        m2 = L.m2[idx].unsqueeze(-1)
        Kx = (K @ x.unsqueeze(-1)).squeeze(-1)
        u = 2.0 / (1.0 + m2) * Kx if k >= 1 else torch.zeros_like(Kx)
        v = log_quantize(u, m2)
        eta = uniform(keys, torch.tensor(2 * k + 1)) >= p_bar
        sw = (k >= t_d).unsqueeze(-1)
        A = torch.where(sw, pl.A_w, pl.A)
        x_prev, qs_prev, eta_prev = x, quantizer_residual(v, u, m2), eta
        x = plant_step(A, pl.B, x, eta * v)
        X[:, k + 1] = x
    return time.perf_counter() - t, X


def paired(cfg, N: int, H: int, reps: int) -> tuple[float, float, float]:
    """Median seconds of ours at N, of the raw loop at N and of one unbatched env (ours at N = 1)
    over ``reps`` runs that alternate the three, so a slow spell of the machine hits every one
    (a single run varies by up to ±40 % on 2 cores)."""
    o, r, one = [], [], []
    for _ in range(reps):
        o.append(ours(cfg, N, H, keep=())[0])  # all record the states x only
        r.append(raw(cfg, N, H)[0])
        one.append(ours(cfg, 1, H, keep=())[0] if N > 1 else o[-1])
    return statistics.median(o), statistics.median(r), statistics.median(one)


def learner_wall(algo: str, frames: int, seeds: int = 1, jobs: int = 1) -> float:
    """Wall time of training ``seeds`` seeds of ``algo`` (its quick preset cut at ``frames``) through
    the policy cache, ``jobs`` processes at a time (1: one after another in this process)."""
    import tempfile

    from rl_vs_aqc.training.policy_cache import get_policies

    with tempfile.TemporaryDirectory() as cache:
        cfg = _cfg(f"algo={algo}", f"train.frames={frames}", f"train.jobs={jobs}", f"policy_cache={cache}")
        design = make_design(cfg, make_plants(cfg, _grid(1)))
        t = time.perf_counter()
        get_policies(cfg, design, tuple(range(seeds)), progress_bar=False)
        return time.perf_counter() - t


def training_wall(seeds: int | None, frames: int, algo: str = "ddpg") -> float:
    """Wall time of training ``algo`` at ``frames`` per seed (:func:`~rl_vs_aqc.training.loop.train`):
    one seed alone (seeds=None) or ``seeds`` members stacked in one process."""
    import tempfile

    from rl_vs_aqc.training.loop import train

    cfg = _cfg(f"algo={algo}", f"train.frames={frames}", f"train.threads={torch.get_num_threads()}")
    design = make_design(cfg, make_plants(cfg, _grid(1)))
    t = time.perf_counter()
    with tempfile.TemporaryDirectory() as work:
        train(cfg, design, Path(work), seeds=(0,) if seeds is None else tuple(range(seeds)), progress_bar=False)
    return time.perf_counter() - t


def copy_bandwidth(gib: float = 1.0) -> float:
    """Bytes/s of one thread copying ``gib`` GiB (``numpy.copyto``, read + write counted), best of 3."""
    import numpy as np

    src = np.ones(int(gib * 2**30) // 8)
    dst = np.empty_like(src)
    best = math.inf
    for _ in range(3):
        t = time.perf_counter()
        np.copyto(dst, src)
        best = min(best, time.perf_counter() - t)
    return 2 * src.nbytes / best


def fused_vs_env(cfg, N: int, H: int) -> tuple[float, float, float, int]:
    """Seconds of the compiled fused step (warm: compiled or loaded beforehand) over the first N
    plants of the grid in evaluate's chunks (``eval.chunk``), of the env path
    recording what the metrics need, and of the raw loop; and the bytes the fused step reads and
    writes per plant-step (its state, read and written, and the per-plant inputs it reads)."""
    from rl_vs_aqc.evaluation.fused import fused_rollout, initial_state, native_kernel, problem
    from rl_vs_aqc.run.evaluate import chunks

    grid = _grid(N)
    plants = make_plants(cfg, grid)
    design = make_design(cfg, plants)
    size = cfg.eval.chunk
    parts = []
    for idx in chunks(N, size):
        pb, st = problem(cfg, grid.subset(idx), plants.subset(idx), design, "aqc")
        parts.append((pb, replace(st, horizon=H, tail_from=H + 1 - tail_length(H, cfg.eval.tail_fraction)),
                      grid.x0[idx]))
    pb, st, x0 = parts[0]
    s0 = initial_state(x0, pb, st)
    native_kernel()  # build or load outside the timing
    t = time.perf_counter()
    for pb, st, x0 in parts:
        fused_rollout(pb, st, x0)
    t_fused = time.perf_counter() - t
    t_env = ours(cfg, N, H, keep=METRIC_KEYS)[0]
    t_raw = raw(cfg, N, H)[0]
    pb = parts[0][0]
    per_plant = [pb.A_w, pb.B_w, pb.t_d, pb.p_bar, pb.keys]
    moved = 2 * sum(x.nbytes for x in s0) + sum(x.nbytes for x in per_plant)
    return t_fused, t_env, t_raw, moved // parts[0][2].shape[0]


def cli(*overrides: str) -> tuple[float, float, float]:
    """Wall seconds, peak resident MiB and the largest file's MiB of ``python train.py OVERRIDES``
    run from a shell-like subprocess (start-up, compile cache, writing and memory included)."""
    import subprocess
    import tempfile

    with tempfile.TemporaryDirectory() as d:
        cmd = [sys.executable, "train.py", *overrides, f"hydra.run.dir={d}"]
        t = time.perf_counter()
        proc = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True)
        wall = time.perf_counter() - t
        if proc.returncode != 0:
            raise RuntimeError(proc.stderr[-2000:])
        files = [f.stat().st_size for f in Path(d).rglob("*") if f.is_file()]
    peak = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024  # the largest child so far
    return wall, peak, max(files) / 2**20


def scale_rows(cfg, H: int, quick: bool) -> list[tuple[str, str, str, str]]:
    """Issue #14's rows: the CLI on the 120,000 and 1,000,000 grids against their targets, the fused
    step against the env path and the raw loop at 120,000 plants, and its distance to the
    memory-bandwidth floor (bytes it moves per plant-step ÷ the measured copy bandwidth)."""
    rows = []
    a2 = "alpha2=[" + ",".join(str(a) for a in range(1, 21)) + "]"
    grids = [("120,000", (a2, "p_bar=[0.05,0.15,0.3,0.6]", "eval.n_seeds=100"), 10.0, 1536)]
    if not quick:
        grids.append(("1,000,000", (a2, "p_bar=[0.05,0.15,0.3,0.45,0.6]", "x0=[[1,-1],[-1.5,0.5]]",
                                    "eval.n_seeds=1000"), 60.0, 2048))
    cli("scenario=aqc_loss", *grids[0][1])  # the first run fills the compile cache
    for (name, ov, wall_target, mem_target), reps in zip(grids, (3, 1), strict=False):
        runs = [cli("scenario=aqc_loss", *ov) for _ in range(reps if not quick else 1)]
        wall, peak, biggest = sorted(r[0] for r in runs)[len(runs) // 2], runs[-1][1], max(r[2] for r in runs)
        lo, hi = min(r[0] for r in runs), max(r[0] for r in runs)
        spread = f" (median of {len(runs)}, {lo:.1f}–{hi:.1f})" if len(runs) > 1 else ""
        rows.append((f"CLI, {name}-rollout AQC grid with loss, defaults (shell-like, kernel built)",
                     f"{wall:.1f} s{spread}, {peak:,.0f} MiB peak, largest file {biggest:.0f} MiB",
                     f"target {wall_target:.0f} s, {mem_target:,} MiB, 200 MiB",
                     f"{wall / wall_target:.2f}× time, {peak / mem_target:.2f}× memory"))
    N = 120_000 if not quick else 12_000
    t_fused, t_env, t_raw, per_step = fused_vs_env(cfg, N, H)
    sps = N * H / t_fused
    rows.append((f"fused step (C++ kernel), AQC, N={N:,} in eval.chunk chunks", f"{sps:,.0f} plant-steps/s",
                 f"env path (metrics' entries) {N * H / t_env:,.0f}/s", f"{t_env / t_fused:.1f}×"))
    rows.append((f"fused step (C++ kernel), AQC, N={N:,}", f"{sps:,.0f} plant-steps/s",
                 f"raw loop (states only) {N * H / t_raw:,.0f}/s", f"{t_raw / t_fused:.1f}×"))
    bw = copy_bandwidth(0.25 if quick else 1.0)
    floor = N * H * per_step / bw
    rows.append((f"fused step vs memory floor ({per_step} B/plant-step ÷ {bw / 1e9:.1f} GB/s copy)",
                 f"{t_fused:.2f} s", f"floor {floor:.2f} s", f"{t_fused / floor:.1f}× the floor"))
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--horizon", type=int, default=300)
    ap.add_argument("--quick", action="store_true", help="smaller sizes, for a smoke run")
    ap.add_argument("--scale", action="store_true", help="only the evaluation-at-scale rows (issue #14)")
    ap.add_argument("--threads", type=int, default=usable_cores(),
                    help="torch threads (default: the usable cores)")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    H = args.horizon if not args.quick else 50
    cfg = _cfg("scenario=aqc_loss")
    rows = []
    print(f"machine: {platform.machine()}, {usable_cores()} usable cores, torch {torch.__version__}, "
          f"{torch.get_num_threads()} torch threads; horizon {H}")
    reps = 5 if not args.quick else 1
    for N in () if args.scale else ((1, 64, 1024, 16384) if not args.quick else (1, 64, 1024)):
        to, tr, t1 = paired(cfg, N, H, reps if N < 16384 else 3)  # t1: one rollout of N = 1
        so, sr = N * H / to, N * H / tr
        rows.append((f"AQC env path, N={N}", f"{so:,.0f} plant-steps/s",
                     f"raw loop {sr:,.0f}/s", f"{so / sr:.2f}×"))
        rows.append((f"AQC env path, N={N}", f"{so:,.0f} plant-steps/s",
                     f"one unbatched env per rollout {H / t1:,.0f}/s", f"{so / (H / t1):.1f}×"))
    rows += scale_rows(cfg, H, args.quick)
    if args.scale:
        return _print(rows)
    if not args.quick:
        n_grid = 20 * 5 * 3 * 4 * 100
        wall = {c: ours(cfg, n_grid, H, c, keep=METRIC_KEYS)[0] for c in ("aqc", "ac")}
        rows.append((f"Table-1 grid with loss, {n_grid:,} AQC + {n_grid:,} AC rollouts (metrics' entries)",
                     f"{sum(wall.values()):.1f} s wall", "target 20 s",
                     f"{20 / sum(wall.values()):.2f}× of target"))
    rows += update_rows(reps)
    lf = 8000 if not args.quick else 1600
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # the learners' trainings are single-threaded (train.threads = 1)
    fps = {a: lf / learner_wall(a, lf) for a in ("ddpg", "td3", "sac")}
    for a, v in fps.items():
        rows.append((f"{a.upper()} training, quick preset, {lf:,} frames, 1 thread", f"{v:,.0f} frames/s",
                     f"DDPG {fps['ddpg']:,.0f} frames/s", f"{v / fps['ddpg']:.2f}×"))
    n_par = usable_cores()
    seq, par = learner_wall("ddpg", lf, n_par, 1), learner_wall("ddpg", lf, n_par, n_par)
    rows.append((f"{n_par} DDPG seeds, {lf:,} frames each, train.jobs={n_par}", f"{par:.1f} s wall",
                 f"one after another {seq:.1f} s", f"{seq / par:.2f}× faster"))
    torch.set_num_threads(threads)
    frames = 3200 if not args.quick else 1600
    # one seed alone and S = 8 (the target's case) alternate three times, medians; S = 1, 32 once
    walls: dict = {None: [], 8: []} if not args.quick else {None: []}
    train_reps = 3 if not args.quick else 1
    for _ in range(train_reps):
        for S in walls:
            walls[S].append(training_wall(S, frames))
    alone = statistics.median(walls[None])
    for S in ((1, 8, 32) if not args.quick else (1, 2)):
        wall = statistics.median(walls[S]) if S in walls else training_wall(S, frames)
        rows.append((f"DDPG seed ensemble S={S}, {frames:,} frames per seed", f"{wall:.1f} s wall",
                     f"one seed alone {alone:.1f} s", f"{wall / alone:.2f}× ({wall / alone / S:.2f}× per seed)"))
    S = 10 if not args.quick else 2  # the learners experiment's seeds per row
    for algo in ("td3", "sac"):
        alone, wall = training_wall(None, frames, algo), training_wall(S, frames, algo)
        rows.append((f"{algo.upper()} seed ensemble S={S}, {frames:,} frames per seed", f"{wall:.1f} s wall",
                     f"one seed alone {alone:.1f} s", f"{wall / alone:.2f}× ({wall / alone / S:.2f}× per seed)"))
    _print(rows)
    big = ", 3 at N = 16384" if not args.quick else ""
    print(f"Medians of alternating runs: env path, raw loop and one unbatched env {reps} each{big}; updates "
          f"{reps} each; one seed alone{' and S = 8' if not args.quick else ''} {train_reps} each; other S "
          "and the TD3/SAC rows one run.\nAgainst one unbatched env the ratio is at most N (a batch step never "
          "costs less than a one-plant step), so 100× needs N ≥ 100;\nthe grid runs its 120,000 plants as one batch.")


def _print(rows: list) -> None:
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    rows = [*rows, ("peak resident memory (this process)", f"{peak:,.0f} MiB", "", "")]
    w = [max(len(r[i]) for r in rows) for i in range(4)]
    head = ("what", "ours", "baseline", "ratio")
    print(" | ".join(h.ljust(w[i]) for i, h in enumerate(head)))
    print("-+-".join("-" * x for x in w))
    for r in rows:
        print(" | ".join(c.ljust(w[i]) for i, c in enumerate(r)))


if __name__ == "__main__":
    main()
