"""Trained policies of every learner (DDPG, TD3, SAC), cached under
``<policy_cache>/<hash of the training config>/``: the algorithm and its settings, the training
distribution and the seed enter the hash.

An entry holds ``actor.pt`` (the kept actor's weights), ``meta.json`` (what it was trained from,
its evaluation, the weights' SHA-256, ``resumed_from``: the frames at the checkpoint a resumed
training loaded, null for a fresh one) and ``curve.json`` (the training curve). A run whose training
config hashes the same reuses the entry. Jobs that need the same entry at once train it once: the
first holds ``<hash>.lock`` (``filelock``) while it trains; the others wait, then load. An entry is
written into a temporary directory and renamed into place, so a reader never sees half of one;
a damaged entry (checksum mismatch, unreadable weights) is refused with a clear message.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import shutil
from dataclasses import dataclass
from pathlib import Path

import torch
from filelock import FileLock

from rl_vs_aqc import zoo
from rl_vs_aqc.config import AlgoConfig, RunConfig, action_bound, is_learner
from rl_vs_aqc.controllers.networks import PAPER_HIDDEN, Actor
from rl_vs_aqc.controllers.recurrent import RecurrentActor
from rl_vs_aqc.design import AQCDesign
from rl_vs_aqc.envs.build import nominal_design
from rl_vs_aqc.file_formats import write_json
from rl_vs_aqc.training import loop

CACHE_VERSION = 3  # 2: keep-best and restarts judge on held-out selection states, not the test x0;
#                   3: one stacked update for every S (not bit-identical to version 2's per-seed update)
# training settings left out of the fingerprint: they do not change the trained policy
_NOT_HASHED = ("resume", "checkpoint_every", "jobs", "compile")  # (a compiled training's key names it, below)


class PolicyCacheError(RuntimeError):
    """A cache entry or policy file that cannot be trusted."""


@dataclass
class PolicyEntry:
    path: Path
    actor: Actor | RecurrentActor
    meta: dict
    trained: bool  # True when this call trained it, False when it was loaded


def algo_fingerprint(algo: AlgoConfig) -> dict:
    """The learner's settings; ``history``, ``hidden`` and the residual's only when not the paper's
    (0, 25, none), so the memoryless, plain learners' entries (the shipped zoo's) keep their keys."""
    out = dataclasses.asdict(algo)
    del out["search"]  # what experiment=tune may vary, not a setting of this training
    if not algo.history:
        del out["history"]
    if algo.hidden == PAPER_HIDDEN:
        del out["hidden"]
    if not algo.residual:
        del out["residual"], out["residual_bound"]
    if not algo.recurrent:  # the memoryless learners' entries keep their keys
        for key in ("recurrent", "seq_len", "burn_in"):
            out.pop(key, None)
    return out


def training_fingerprint(cfg: RunConfig) -> dict:
    """Everything the trained policy depends on, and nothing else."""
    p = cfg.plant
    plant = {"A": p.A, "B": p.B} if p.explicit else {"alpha1": p.alpha1, "beta1": p.beta1, "b1": p.b1}
    ev = cfg.eval
    # train.ensemble and train.threads stay in: an ensemble member equals its seed trained alone only
    # up to rounding, and so does a training with another torch thread count (reductions split differently)
    train = {k: v for k, v in dataclasses.asdict(cfg.train).items() if k not in _NOT_HASHED}
    fp = {
        "version": CACHE_VERSION,
        "algo": algo_fingerprint(cfg.algo),
        "seed": cfg.seed,
        "train": train,
        "plant": plant,
        # the evaluation-only switch stays out: training keeps the quantizer either way
        "quantizer": {k: v for k, v in dataclasses.asdict(cfg.quantizer).items() if k != "enabled"},
        "design": {"gamma": cfg.controller.gamma, "R": cfg.controller.R},
        # the selection states are the train group's (selection_states, selection_seed), not the run's x0
        "selection": {"n_state": len(cfg.x0[0]), "horizon": ev.horizon, "tol": ev.tol,
                      "x_div": ev.x_div, "tail_fraction": ev.tail_fraction},
    }
    if cfg.device != "cpu":  # a GPU's rounding is not the CPU's; the CPU's entries keep their keys
        fp["device"] = torch.device(cfg.device).type
    if cfg.train.compile:  # nor is a compiled update's (fused kernels); the eager entries keep theirs
        fp["compile"] = True
    return fp


def _algo_name(fp: dict) -> str:
    """The learner a fingerprint trains (entries of cache version 2 and before name none: DDPG)."""
    return fp.get("algo", {}).get("name", "ddpg")


def fingerprint_hash(fp: dict) -> str:
    return hashlib.sha256(json.dumps(fp, sort_keys=True).encode()).hexdigest()[:16]


def _sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def load_policy(path: str | Path) -> tuple[Actor | RecurrentActor, dict]:
    """Load a cache entry (its directory, or the ``actor.pt`` inside it)."""
    path = Path(path)
    entry = path if path.is_dir() else path.parent
    meta_file, weights = entry / "meta.json", entry / "actor.pt"
    if not meta_file.is_file() or not weights.is_file():
        raise PolicyCacheError(f"{entry}: not a policy entry (needs actor.pt and meta.json)")
    try:
        meta = json.loads(meta_file.read_text())
    except (OSError, json.JSONDecodeError) as e:
        raise PolicyCacheError(f"{meta_file}: unreadable ({e})") from None
    if _sha256(weights) != meta.get("actor_sha256"):
        raise PolicyCacheError(f"{weights}: checksum mismatch; the entry is damaged, delete {entry}")
    t, a = meta["fingerprint"]["train"], meta["fingerprint"]["algo"]
    meta.setdefault("algo", _algo_name(meta["fingerprint"]))
    bound = action_bound(t["u_max"], a.get("residual"), a.get("residual_bound"))
    shape = {"hidden": a.get("hidden", PAPER_HIDDEN), "u_max": bound, "obs_scale": t["obs_scale"], "last_init": None}
    if a.get("recurrent"):  # the memory and the head (algo.recurrent)
        actor = RecurrentActor(meta["n"], meta["m"], a["recurrent"], **shape)
    else:
        actor = Actor(meta["n"], meta["m"], **shape)
    try:
        actor.load_state_dict(torch.load(weights, weights_only=True))
    except Exception as e:  # noqa: BLE001 - any failure to read weights is a damaged entry
        raise PolicyCacheError(f"{weights}: cannot load weights ({e})") from None
    return actor, meta


def _write_entry(dest: Path, actor: Actor | RecurrentActor, meta: dict, curve: list) -> None:
    tmp = dest.parent / f".{dest.name}.tmp-{os.getpid()}"
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    try:
        torch.save(actor.state_dict(), tmp / "actor.pt")
        meta = {**meta, "actor_sha256": _sha256(tmp / "actor.pt")}
        write_json(tmp / "curve.json", curve, indent=None)
        write_json(tmp / "meta.json", meta)
        os.replace(tmp, dest)
    except BaseException:  # interrupted or out of space: no half-written entry is left behind
        shutil.rmtree(tmp, ignore_errors=True)
        raise


def _store(dest: Path, fp: dict, res) -> None:
    """A training result as the cache entry ``dest``."""
    n, m = res.actor.dims
    meta = {"fingerprint": fp, "key": dest.name, "algo": _algo_name(fp),
            "n": n, "m": m, "best": res.best, "origin": res.origin,
            "frames": res.frames, "updates": res.updates, "train_seconds": res.seconds,
            "resumed_from": res.resumed_from, "ensemble_size": res.ensemble_size,
            "versions": {"torch": torch.__version__}}
    _write_entry(dest, res.actor, meta, res.curve)


def _train_entries(cfgs: list[RunConfig], design: AQCDesign, log_dirs: list[Path | None] | None = None,
                   progress_bar: bool = False) -> list[RunConfig]:
    """Train the seeds of ``cfgs`` (one training config) that are neither cached nor shipped at
    once (:func:`~rl_vs_aqc.training.loop.train`) and store each member's entry, each under its
    lock; the checkpoints go to ``<key>.partial`` (a single seed's key, or the hash of the members'
    keys), which ``train.resume`` continues. ``log_dirs[i]``: the TensorBoard curves of ``cfgs[i]``.
    Returns the configs it trained (not those another job trained meanwhile)."""
    root = Path(cfgs[0].policy_cache)
    root.mkdir(parents=True, exist_ok=True)
    fps = [training_fingerprint(c) for c in cfgs]
    keys = [fingerprint_hash(fp) for fp in fps]
    # taken in key order, so two jobs with overlapping seed sets cannot wait on each other
    locks = [FileLock(str(root / f"{key}.lock")) for key in sorted(set(keys))]
    for lock in locks:
        lock.acquire()
    try:
        logs = log_dirs or [None] * len(cfgs)
        todo = [(c, fp, key, lg) for c, fp, key, lg in zip(cfgs, fps, keys, logs, strict=True)
                if not is_cached(c, key)]
        if todo:
            work = root / f"{todo[0][2] if len(todo) == 1 else fingerprint_hash([k for *_, k, _ in todo])}.partial"
            work.mkdir(exist_ok=True)
            results = loop.train(todo[0][0], design, work, seeds=tuple(c.seed for c, *_ in todo),
                            log_dirs=[lg for *_, lg in todo], progress_bar=progress_bar)
            for (_, fp, key, _), res in zip(todo, results, strict=True):
                _store(root / key, fp, res)
            shutil.rmtree(work, ignore_errors=True)
    finally:
        for lock in locks:
            lock.release()
    return [c for c, *_ in todo]


def _cached(cfg: RunConfig) -> PolicyEntry | None:
    """The cache's or the zoo's entry for ``cfg`` (loaded), or None."""
    key = fingerprint_hash(training_fingerprint(cfg))
    dest = Path(cfg.policy_cache) / key
    if dest.is_dir():
        actor, meta = load_policy(dest)
        return PolicyEntry(dest, actor, meta, trained=False)
    shipped = zoo.entry(key)
    if shipped is None:
        return None
    actor, meta = load_policy(shipped)
    print(f"{meta['algo'].upper()} seed {cfg.seed}: the shipped policy {key} (rl_vs_aqc/zoo), no training")
    return PolicyEntry(shipped, actor, meta, trained=False)


def get_policy(cfg: RunConfig, design: AQCDesign, log_dir: Path | None = None,
               progress_bar: bool = True) -> PolicyEntry:
    """The policy ``cfg`` asks for: ``cfg.policy`` if set, else the cache entry, trained on a miss."""
    if cfg.policy:
        actor, meta = load_policy(cfg.policy)
        return PolicyEntry(Path(cfg.policy), actor, meta, trained=False)
    entry = _cached(cfg)
    if entry is not None:
        return entry
    trained = _train_entries([cfg], design, [log_dir], progress_bar=progress_bar)
    entry = _cached(cfg)
    entry.trained = bool(trained)
    return entry


def usable_cores() -> int:
    """CPU cores this process may run on (a Slurm or cgroup allotment, not the node's count)."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1


def worker_processes(tasks: int, jobs: int, cfgs: list[RunConfig]) -> int:
    """How many worker processes run ``tasks`` tasks of the configs ``cfgs``: ``jobs`` (0: one per
    usable core, one when a config is on a GPU), never more than the tasks."""
    return min(tasks, jobs or (usable_cores() if all(c.device == "cpu" for c in cfgs) else 1))


def _train_in_child(cfg: RunConfig, design: AQCDesign, log_dir: Path | None) -> str:
    entry = get_policy(cfg, design, log_dir=log_dir, progress_bar=False)
    return str(entry.path)


def is_cached(cfg: RunConfig, key: str | None = None) -> bool:
    """Whether the policy ``cfg`` asks for (its fingerprint's hash ``key``, computed when not given)
    is in its cache or shipped (:mod:`rl_vs_aqc.zoo`)."""
    key = key or fingerprint_hash(training_fingerprint(cfg))
    return (Path(cfg.policy_cache) / key).is_dir() or zoo.entry(key) is not None


def train_missing(cfgs: list[RunConfig], design: AQCDesign, log_dirs: list[Path | None] | None = None,
                  jobs: int = 0) -> list[RunConfig]:
    """Train the configs of ``cfgs`` whose policies are not cached (any learners, seeds and training
    distributions mixed), ``jobs`` at a time (0: one per usable core, one on a GPU, where
    ``train.ensemble`` is the way to train seeds together) in joblib's worker processes, each
    single-threaded, or, with ``train.ensemble``, the seeds of each config as one ensemble per
    worker; returns those it trained. One pool for all, so no core idles between the groups of a
    sweep."""
    from joblib import Parallel, delayed

    logs = log_dirs if log_dirs is not None else [None] * len(cfgs)
    todo = [(c, lg) for c, lg in zip(cfgs, logs, strict=True) if not is_cached(c)]
    if any(c.train.ensemble for c, _ in todo):
        # with train.ensemble the seeds of each training config are one ensemble, the ensembles
        # spread over the jobs
        groups: dict[str, list[tuple[RunConfig, Path | None]]] = {}
        for c, lg in todo:
            group = fingerprint_hash(training_fingerprint(dataclasses.replace(c, seed=0)))
            groups.setdefault(group, []).append((c, lg))
        tasks = [delayed(_train_entries)([c for c, _ in g], design, [lg for _, lg in g])
                 for g in groups.values()]
    else:
        tasks = [delayed(_train_in_child)(c, design, lg) for c, lg in todo]
    n = worker_processes(len(tasks), jobs, cfgs)
    if n > 1:
        Parallel(n_jobs=n, backend="loky")(tasks)
    else:
        for fn, args, kwargs in tasks:
            fn(*args, **kwargs)
    return [c for c, _ in todo]


def get_policies(cfg: RunConfig, design: AQCDesign, seeds: tuple[int, ...], log_dir: Path | None = None,
                 progress_bar: bool = True) -> list[PolicyEntry]:
    """The policies of several training seeds. Missing entries are trained ``train.jobs`` at a time
    (0: one per usable core) in joblib's worker processes, each single-threaded, or, with
    ``train.ensemble``, together in this process (:func:`~rl_vs_aqc.training.loop.train`, stacked); then all are
    loaded."""
    cfgs = [dataclasses.replace(cfg, seed=s) for s in seeds]
    if cfg.policy:
        return [get_policy(c, design) for c in cfgs]
    missing = [c for c in cfgs if not is_cached(c)]
    jobs = min(len(missing), cfg.train.jobs or usable_cores())
    name = cfg.algo.name.upper()
    if cfg.train.ensemble and missing:
        print(f"training {len(missing)} {name} seeds ({', '.join(str(c.seed) for c in missing)}) as one ensemble")
        _train_entries(missing, design, [None if log_dir is None else Path(log_dir) / f"seed{c.seed}"
                                         for c in missing], progress_bar=progress_bar)
    elif jobs > 1:
        print(f"training {len(missing)} {name} seeds ({', '.join(str(c.seed) for c in missing)}), {jobs} at a time")
        train_missing(missing, design, [None if log_dir is None else Path(log_dir) / f"seed{c.seed}" for c in missing],
                      jobs)
    entries = []
    for c in cfgs:
        lg = log_dir if log_dir is None or len(cfgs) == 1 else Path(log_dir) / f"seed{c.seed}"
        e = get_policy(c, design, log_dir=lg, progress_bar=progress_bar)
        e.trained = e.trained or c in missing
        if lg is not None and not e.trained and (e.path / "curve.json").is_file():
            # a cached or shipped policy: its stored curve, as its training would have logged it
            loop.log_curve(json.loads((e.path / "curve.json").read_text()), e.meta["origin"]["K_g"], lg)
        entries.append(e)
    return entries


class PolicyMissingError(RuntimeError):
    """A learner's policy asked to be loaded that is neither cached nor shipped."""


def resolve_policies(cfg: RunConfig, log_dir: Path | None = None, progress_bar: bool = True,
                     train: bool = True) -> dict[str, list[PolicyEntry]]:
    """The policies of every learner of ``cfg.controllers``, one per training seed of
    ``cfg.train_seeds``: ``cfg.policy``, the cache's or the zoo's entry, and where there is none,
    trained (``train``) or refused (:class:`PolicyMissingError`). ``log_dir``: the TensorBoard curves
    (``<log_dir>`` for DDPG, ``<log_dir>/<learner>`` for the others)."""
    out: dict[str, list[PolicyEntry]] = {}
    design = None
    for learner in (c for c in cfg.controllers if is_learner(c)):
        lcfg = cfg.for_learner(learner)
        if not train and not lcfg.policy:
            missing = [s for s in cfg.train_seeds if not is_cached(dataclasses.replace(lcfg, seed=s))]
            if missing:
                raise PolicyMissingError(
                    f"{learner.upper()} seeds {missing}: not trained (neither in {lcfg.policy_cache} nor shipped); "
                    "the pipeline trains them (rl_vs_aqc.pipeline.run, python train.py), evaluation only loads")
        design = design if design is not None else nominal_design(cfg)
        log = log_dir if log_dir is None or learner == "ddpg" else Path(log_dir) / learner
        out[learner] = get_policies(lcfg, design, cfg.train_seeds, log_dir=log, progress_bar=progress_bar)
    return out
