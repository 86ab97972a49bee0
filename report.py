"""``python report.py [HYDRA_OVERRIDES...] [--out DIR]`` (``make report``): the paper's Figures 5–6
and Table 1 with Monte Carlo stability probabilities, and a claims-versus-evidence summary.

Runs ``experiment=fig5``, ``fig6``, ``table1`` and ``sensitivity`` (the overrides apply to all of
them, e.g. ``train=paper`` or ``eval.n_seeds=20``), after training every missing DDPG seed in
parallel (one thread each), and writes ``DIR`` (default ``outputs/report``): fig5.png, fig6.png, table1.md/.csv,
table1_loss.md/.csv, robustness.png, sensitivity.csv/.md/.png, summary.md/.json, and each
experiment's run in ``runs/``.

``python report.py experiment=learners [OVERRIDES...]`` (``make report-learners``) runs the learners
experiment instead (:mod:`rl_vs_aqc.report.learners`): learners.md/.csv/.json/.png, its runs in
``runs/learners/``, and the learners section of summary.md when the paper report is there.
"""

from __future__ import annotations

import argparse
import dataclasses
import datetime
import json
import platform
import shlex
import shutil
import subprocess
import sys
import time
from pathlib import Path

import torch
from filelock import FileLock, Timeout
from hydra.errors import HydraException
from omegaconf.errors import OmegaConfBaseException

from rl_vs_aqc.cli import guarded
from rl_vs_aqc.config import PAPER_EXPERIMENTS, ConfigError, RunConfig, validate
from rl_vs_aqc.config.compose import compose_raw
from rl_vs_aqc.file_formats import copy_file, write_json, write_text
from rl_vs_aqc.report import learners, summary

# The pipeline, the training and the env path are imported by the functions that run them, so a bad
# override is answered without loading them (checking the algo group still imports its learner module).

ROOT = Path(__file__).resolve().parent
ARTEFACTS = {"fig5": ("fig5.png",), "fig6": ("fig6.png",),
             "table1": ("table1.md", "table1.csv", "table1_loss.md", "table1_loss.csv", "robustness.png"),
             "sensitivity": ("sensitivity.csv", "sensitivity.md", "sensitivity.png")}


def compose_experiments(overrides: list[str]) -> dict[str, tuple[RunConfig, dict]]:
    """Each experiment's validated config and its resolved dict (ConfigError on a bad value)."""
    out = {}
    for name in PAPER_EXPERIMENTS:
        raw = compose_raw([f"experiment={name}", *overrides])
        out[name] = (validate(raw), raw)
    return out


def train_all(cfgs: list[RunConfig], log_dir: Path | None = None) -> list:
    """Every DDPG seed any experiment needs, the missing ones trained in parallel (their curves in
    ``log_dir/seed<S>/train``)."""
    base = cfgs[-1]
    seeds = tuple(dict.fromkeys(s for c in cfgs if "ddpg" in c.controllers for s in c.train_seeds))
    if not seeds:
        return []
    from rl_vs_aqc.envs.build import nominal_design
    from rl_vs_aqc.training.policy_cache import get_policies

    design = nominal_design(base)
    return get_policies(dataclasses.replace(base, seeds=seeds), design, seeds, log_dir=log_dir,
                        progress_bar=False)


def _commit(root: Path = ROOT) -> str:
    """The checkout's commit, with ``-dirty`` when tracked files differ from it (the report then
    came from code that no commit holds); ``unknown`` outside a git checkout."""
    try:
        return subprocess.run(["git", "describe", "--always", "--dirty", "--abbrev=7"], cwd=root,
                              capture_output=True, text=True, timeout=10).stdout.strip() or "unknown"
    except OSError:
        return "unknown"


def _meta(argv: list[str] | None, t0: float, **extra) -> dict:
    from rl_vs_aqc.training.policy_cache import usable_cores

    return {"command": shlex.join(["python", "report.py", *(argv if argv is not None else sys.argv[1:])]),
            "commit": _commit(), "torch": torch.__version__,
            "machine": f"{platform.machine()}, {usable_cores()} cores, {torch.get_num_threads()} torch "
                       f"thread{'s' if torch.get_num_threads() != 1 else ''}",
            "date": datetime.datetime.now().isoformat(timespec="seconds"), **extra,
            "wall_seconds": time.perf_counter() - t0}


def run_learners(plan: tuple, out: Path, argv: list[str] | None, t0: float) -> int:
    """``experiment=learners`` (``plan``: :func:`rl_vs_aqc.report.learners.compose_rows`): train every
    missing (learner × distribution × seed) in one pool, evaluate each row and the baselines, write
    the tables, the maps and the summary section."""
    from rl_vs_aqc.envs.build import nominal_design
    from rl_vs_aqc.pipeline import run_all
    from rl_vs_aqc.report.experiments import nominal_config
    from rl_vs_aqc.training.policy_cache import is_cached, train_missing, usable_cores

    spec, base, base_raw, rows = plan
    runs = out / "runs" / "learners"
    shutil.rmtree(runs, ignore_errors=True)
    for f in ("learners.md", "learners.csv", "learners.json", "learners.png"):
        (out / f).unlink(missing_ok=True)
    cfgs, logs = [], []
    seeds = dict.fromkeys(s for r in rows for s in r.cfg.train_seeds)  # a variant may set its own seeds=
    for s in seeds:  # seed by seed, so an interrupted sweep leaves whole seeds in the cache
        for r in sorted((r for r in rows if s in r.cfg.train_seeds), key=lambda r: -learners.training_cost(r.cfg)):
            cfgs.append(dataclasses.replace(r.cfg, seed=s))
            logs.append(out / "runs" / "learners_training" / r.name / f"seed{s}")
    missing = [c for c in cfgs if not is_cached(c)]
    jobs = min(len(missing), base.train.jobs or usable_cores())
    print(f"== experiment=learners: {len(rows)} rows, {len(cfgs)} trainings; "
          f"{len(missing)} to train, {max(jobs, 1)} at a time")
    trained = train_missing(cfgs, nominal_design(base), logs, jobs=base.train.jobs)
    t_train = time.perf_counter() - t0
    plain = dataclasses.replace(base, experiment=None)
    evaluations = [(plain, runs / "baselines", base_raw), (nominal_config(plain), runs / "baselines_nominal", None)]
    for r in rows:  # every policy is trained by now: the rows' evaluations, a core each
        cfg = dataclasses.replace(r.cfg, experiment=None)
        evaluations += [(cfg, runs / r.name, r.raw), (nominal_config(cfg), runs / f"{r.name}_nominal", None)]
    run_all(evaluations, jobs=base.train.jobs)
    table, maps, levels = learners.table(runs, spec, [(r.algo, r.distribution, r.variant) for r in rows])
    meta = _meta(argv, t0, train_seeds=list(base.train_seeds), n_seeds=base.eval.n_seeds, trained=len(trained),
                 cached=len(cfgs) - len(trained), train_seconds=t_train)
    learners.write_outputs(out, table, maps, levels, spec, meta)
    if (out / "summary.json").is_file():  # the paper report is there: its summary gains the section
        s = json.loads((out / "summary.json").read_text())
        s["learners"] = summary.learners_section(out)
        write_json(out / "summary.json", s)
        write_text(out / "summary.md", summary.render(s))
    print(f"learners report written to {out}/ in {meta['wall_seconds']:.0f} s")
    return 0


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python report.py", description="The paper's Figures 5-6 and Table 1 "
                                 "(with Monte Carlo stability under packet loss) and a claims-vs-evidence "
                                 "summary, into outputs/report/.")
    ap.add_argument("--out", type=Path, default=Path("outputs/report"))
    ap.add_argument("overrides", nargs="*", help="Hydra overrides applied to every experiment")
    args = ap.parse_args(argv)
    t0 = time.perf_counter()
    out: Path = args.out
    plan = None
    try:
        if "experiment=learners" in args.overrides:
            plan = learners.compose_rows(compose_raw, [o for o in args.overrides if o != "experiment=learners"])
        else:
            exps = compose_experiments(args.overrides)
    except ConfigError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    except (HydraException, OmegaConfBaseException) as e:  # unknown key, group or option: Hydra's message
        print(f"error: {' '.join(str(e).split())}", file=sys.stderr)
        return 2
    out.mkdir(parents=True, exist_ok=True)
    if plan is not None:
        return guarded(lambda: one_at_a_time(out, lambda: run_learners(plan, out, argv, t0)))
    return guarded(lambda: one_at_a_time(out, lambda: paper_report(exps, out, argv, t0, args.overrides)))


def one_at_a_time(out: Path, write) -> int:
    """``write()`` holding ``out/.report.lock``: a second report on the same outputs/ says it waits,
    waits for the first (an interrupt while waiting is one line, as any), then writes its own."""
    lock = FileLock(str(out / ".report.lock"))
    try:
        lock.acquire(timeout=0)
    except Timeout:
        print(f"waiting for the report already writing {out}/ ({lock.lock_file})", flush=True)
        lock.acquire()
    try:
        return write()
    finally:
        lock.release()


def paper_report(exps: dict, out: Path, argv: list[str] | None, t0: float, overrides: list[str] = ()) -> int:
    """fig5, fig6, table1 and sensitivity into ``out``, then the summary; each run's HParams are
    its experiment and the report's ``overrides``."""
    from rl_vs_aqc.pipeline import run

    runs = out / "runs"
    for name in PAPER_EXPERIMENTS:  # a report is written whole: nothing of an earlier one survives
        shutil.rmtree(runs / name, ignore_errors=True)
        for f in ARTEFACTS[name]:
            (out / f).unlink(missing_ok=True)
    for f in ("summary.md", "summary.json"):
        (out / f).unlink(missing_ok=True)
    entries = train_all([c for c, _ in exps.values()], log_dir=runs / "ddpg_training")
    t_train = time.perf_counter() - t0
    for name, (cfg, raw) in exps.items():
        print(f"== experiment={name}")
        run(cfg, runs / name, raw, progress_bar=False, overrides=[f"experiment={name}", *overrides])
        for f in ARTEFACTS[name]:
            if (runs / name / f).is_file():
                copy_file(runs / name / f, out / f)
    meta = _meta(argv, t0, trained=sum(e.trained for e in entries), cached=sum(not e.trained for e in entries),
                 train_seconds=t_train)
    s = summary.build(out, meta)
    write_json(out / "summary.json", s)
    write_text(out / "summary.md", summary.render(s))
    print(f"report written to {out}/ in {meta['wall_seconds']:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
