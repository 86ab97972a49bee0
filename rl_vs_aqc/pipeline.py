"""A run, end to end: resolve the learners' policies (train what is missing) → evaluate →
outputs → the run's certificates (``certify=true``) → the experiment's report (``experiment=``).

Each step is a layer below this one (``pyproject.toml``'s import-linter contract); this module
only orders them.
"""

from __future__ import annotations

import contextlib
import io
import json
from pathlib import Path

from rl_vs_aqc.config import RunConfig
from rl_vs_aqc.config.compose import parse_overrides
from rl_vs_aqc.file_formats import TRAJECTORY_PARTS, atomic_dir
from rl_vs_aqc.report.experiments import nominal_config, write_experiment
from rl_vs_aqc.report.sweep import run_summary
from rl_vs_aqc.run.certify import for_run
from rl_vs_aqc.run.evaluate import evaluate
from rl_vs_aqc.run.outputs import run_result, write_outputs
from rl_vs_aqc.run.tensorboard_log import log_hparams
from rl_vs_aqc.training.policy_cache import resolve_policies, usable_cores, worker_processes


def run_hparams(cfg: RunConfig, overrides: list[str]) -> dict:
    """A run's hyperparameters for HParams: its scenario and seed, and each override's value (YAML,
    as the aggregate reads it; a list as its text)."""
    return {"scenario": cfg.scenario, "seed": cfg.seed, **parse_overrides(overrides)}


def run(cfg: RunConfig, out_dir: Path, resolved: dict | None = None, progress_bar: bool = True,
        overrides: list[str] | None = None) -> dict:
    """Evaluate every controller of the scenario on the grid and write the run's outputs into
    ``out_dir``; with ``cfg.experiment`` also that experiment's figure or tables
    (:mod:`rl_vs_aqc.report`; fig5's nominal panel is a run of its own in ``out_dir/nominal``).
    The run's ``overrides`` (Hydra's ``key=value``) and its summary go to TensorBoard's HParams."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    policies = resolve_policies(cfg, log_dir=out_dir / "tb", progress_bar=progress_bar)
    with atomic_dir(out_dir / TRAJECTORY_PARTS) as staged:  # renamed into place once the run is written
        ev = evaluate(cfg, policies, traj_dir=staged if cfg.experiment is None else None)
        result = run_result(cfg, ev, resolved)
        learned = None
        if cfg.certify:
            learned = {(learner, seed): e.actor for learner, entries in policies.items()
                       for e, seed in zip(entries, cfg.train_seeds, strict=True)}  # the actors evaluated
            result["certificates"] = for_run(cfg, ev.design, learned)
        logger = write_outputs(cfg, ev, result, out_dir, staged, resolved)
        log_hparams(logger, run_hparams(cfg, overrides or []), run_summary(result["records"], result["summary"]))
        if cfg.experiment is not None:
            paths = write_experiment(cfg, ev, out_dir, logger, resolved=resolved,
                                     certificates=result.get("certificates"), learned=learned)
            if "tune_json" in paths:  # experiment=tune: the trial's objective, for the sweeper
                result["tune"] = json.loads(paths["tune_json"].read_text())
        logger.experiment.close()  # every event on disk
    if cfg.experiment == "fig5":
        run(nominal_config(cfg), out_dir / "nominal", progress_bar=progress_bar)
    return result


def run_all(runs: list[tuple[RunConfig, Path, dict | None]], jobs: int = 0) -> None:
    """:func:`run` of each (config, out_dir, resolved) of ``runs``, their learners' policies already
    trained, ``jobs`` at a time (0: one per usable core; one when a run is on a GPU) in joblib's
    worker processes, the cores shared out among them as torch threads. Each run's console output
    is printed whole, in the order of ``runs``; a run's records do not depend on where it ran (its
    grid's streams and seed are its own)."""
    from joblib import Parallel, delayed

    n = worker_processes(len(runs), jobs, [c for c, _, _ in runs])
    if n <= 1:
        for cfg, out_dir, resolved in runs:
            run(cfg, out_dir, resolved, progress_bar=False)
        return
    threads = max(1, usable_cores() // n)
    tasks = (delayed(_run_captured)(cfg, out_dir, resolved, threads) for cfg, out_dir, resolved in runs)
    for text in Parallel(n_jobs=n, backend="loky", return_as="generator")(tasks):
        print(text, end="", flush=True)


def _run_captured(cfg: RunConfig, out_dir: Path, resolved: dict | None, threads: int) -> str:
    """:func:`run` in a worker with ``threads`` torch threads; its console output, returned."""
    import torch

    torch.set_num_threads(threads)
    with contextlib.redirect_stdout(io.StringIO()) as text:
        run(cfg, out_dir, resolved, progress_bar=False)
    return text.getvalue()
