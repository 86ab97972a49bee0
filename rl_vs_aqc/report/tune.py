"""``experiment=tune`` (issue #25, a tuned recipe): what ``python train.py -m experiment=tune algo=td3``
maximizes, and where its validation grid may not reach.

- :func:`validation` is a trial's objective: P(✓) (stable for every t_d and x0) per (α2, p̄) cell of
  the validation grid, over training seed × channel seed, averaged over the cells with equal weight.
- :func:`check_disjoint` refuses a validation grid that shares an α2, a t_d, an x0 or a channel
  stream (the key ``stream_keys(seed, i)`` that draws its losses) with a test grid (Table 1's, the
  learners experiment's): a recipe chosen on them would be scored on what it was tuned on.
- :func:`learner_search_space` adds the learner's own keys (``algo.search`` in its
  ``conf/algo/<name>.yaml``: its exploration) to the sweep's shared ones (Optuna's
  ``custom_search_space``).
- ``python -m rl_vs_aqc.report.tune SWEEP_DIR`` writes the study's best trial as
  ``conf/algo/<name>_tuned.yaml``: the learner's settings and its tuned training values; it prints
  what the study's trials cost (:func:`study_cost`).
"""

from __future__ import annotations

import argparse
import math
import statistics
import sys
from pathlib import Path

import torch
from omegaconf import DictConfig, OmegaConf

from rl_vs_aqc.config import CONF, ConfigError, RunConfig
from rl_vs_aqc.file_formats import write_text
from rl_vs_aqc.random_streams import stream_keys
from rl_vs_aqc.report import stats


def channel_keys(cfg: RunConfig) -> set[int]:
    """The channel streams a run's lossy cells draw from (none without loss)."""
    if not any(p > 0 for p in cfg.p_bar):
        return set()
    return set(stream_keys(cfg.seed, torch.arange(cfg.eval.n_seeds)).tolist())


def check_disjoint(validation: RunConfig, tests: dict[str, RunConfig]) -> None:
    """``ConfigError`` naming the axis when the validation grid shares a value with a test grid."""
    for name, test in tests.items():
        axes = (("alpha2", validation.alpha2, test.alpha2), ("t_d", validation.t_d, test.t_d),
                ("x0", [tuple(x) for x in validation.x0], [tuple(x) for x in test.x0]))
        for key, mine, theirs in axes:
            shared = sorted(set(map(_value, mine)) & set(map(_value, theirs)))
            if shared:
                raise ConfigError(key, shared, f"is also on experiment={name}'s test grid: experiment=tune's "
                                  "validation grid must share no α2, t_d, x0 or channel stream with it")
        if channel_keys(validation) & channel_keys(test):
            raise ConfigError("seed", validation.seed, f"draws channel streams experiment={name}'s test grid draws "
                              "(its seed and eval.n_seeds): choose another seed")


def _value(v):
    return tuple(float(x) for x in v) if isinstance(v, tuple) else float(v)


def validation(records: list[dict]) -> dict:
    """The objective: P(✓) of each (α2, p̄) over training seed × channel seed, and their mean."""
    rows = [{"alpha2": c.alpha2, "p_bar": c.p_bar, "p_check": c.p, "trials": c.trials}
            for _, c in sorted(stats.cells(records).items())]
    objective = sum(r["p_check"] for r in rows) / len(rows) if rows else math.nan
    return {"objective": objective, "cells": rows,
            "train_seeds": sorted({r.get("train_seed") for r in records}, key=lambda s: -1 if s is None else s)}


def learner_search_space(cfg: DictConfig, trial) -> None:
    """Optuna's ``custom_search_space``: suggest each key of the learner's ``algo.search`` (a sweep
    expression as on the command line, ``tag(log, interval(0.05, 2.0))``) in ``trial``."""
    from hydra_plugins.hydra_optuna_sweeper._impl import create_params_from_overrides

    space = dict(cfg.algo.get("search") or {})
    clash = sorted(set(space) & set(OmegaConf.select(cfg, "hydra.sweeper.params") or {}))
    if clash:
        raise ConfigError(f"algo.search.{clash[0]}", space[clash[0]], "is also a shared key of hydra.sweeper.params")
    dists, fixed = create_params_from_overrides([f"{k}={v}" for k, v in space.items()])
    if fixed:
        raise ConfigError("algo.search", dict(fixed), "must give ranges (interval, choice, range), not values")
    for name, dist in dists.items():
        trial._suggest(name, dist)


def study_cost(trials) -> dict:
    """What a study's trials cost, from Optuna's own times: how many completed and how many did not
    (failed, pruned, or cut off while running), and the completed ones' minutes (total, median, range)."""
    import optuna

    done = [t for t in trials if t.state == optuna.trial.TrialState.COMPLETE]
    minutes = sorted((t.datetime_complete - t.datetime_start).total_seconds() / 60 for t in done
                     if t.datetime_start and t.datetime_complete)
    return {"completed": len(done), "not_completed": len(trials) - len(done),
            "hours": sum(minutes) / 60, "median_min": statistics.median(minutes) if minutes else math.nan,
            "min_min": minutes[0] if minutes else math.nan, "max_min": minutes[-1] if minutes else math.nan}


def tuned_yaml(name: str, best: dict, value: float, trials: int, sweep: str) -> str:
    """``conf/algo/<name>_tuned.yaml``: learner ``name``'s settings (its own yaml, as the defaults)
    with the best trial's ``algo.*`` values, and its ``train.*`` values for every run that selects it."""
    import yaml

    algo = {k.removeprefix("algo."): v for k, v in best.items() if k.startswith("algo.")}
    train = {k.removeprefix("train."): v for k, v in best.items() if k.startswith("train.")}
    other = sorted(set(best) - {f"algo.{k}" for k in algo} - {f"train.{k}" for k in train})
    if other:
        raise ValueError(f"the best trial sets {', '.join(other)}: only algo.* and train.* keys form a recipe")
    body = {"defaults": [f"/algo/{name}@algo", "_self_"], "algo": {"name": f"{name}_tuned", **algo}}
    if train:
        body["train"] = train
    head = (f"# @package _global_\n# {name} tuned by experiment=tune ({sweep}): the best of {trials} trials, "
            f"validation P(✓) {value:.3f}.\n# Select it with algo={name}_tuned (learners.algos=[{name}_tuned]); its "
            "train values apply to that run.\n")
    return head + yaml.safe_dump(body, sort_keys=False)


def main(argv: list[str] | None = None) -> int:
    import optuna

    ap = argparse.ArgumentParser(prog="python -m rl_vs_aqc.report.tune",
                                 description="Write a tuning sweep's best recipe as conf/algo/<name>_tuned.yaml")
    ap.add_argument("sweep", type=Path, help="the sweep dir (outputs/tune/<name>, holding optuna.db)")
    ap.add_argument("--name", help="the learner (default: the sweep dir's name)")
    ap.add_argument("--out", type=Path, default=CONF / "algo", help="where to write <name>_tuned.yaml")
    args = ap.parse_args(argv)
    name = args.name or args.sweep.name
    db = args.sweep / "optuna.db"
    if not db.is_file():
        print(f"error: {db} not found: run python train.py -m experiment=tune algo={name} first", file=sys.stderr)
        return 2
    study = optuna.load_study(study_name=f"tune_{name}", storage=f"sqlite:///{db}")
    cost = study_cost(study.trials)
    if not cost["completed"]:
        print(f"error: no completed trial in {db}", file=sys.stderr)
        return 2
    best = study.best_trial
    path = args.out / f"{name}_tuned.yaml"
    write_text(path, tuned_yaml(name, best.params, best.value, cost["completed"], str(args.sweep)))
    print(f"{path}: trial {best.number}, the best of {cost['completed']} completed, validation P(✓) {best.value:.3f}\n"
          f"the study: {cost['completed']} trials completed ({cost['hours']:.1f} h of trials, "
          f"{cost['min_min']:.1f} to {cost['max_min']:.1f} min each, median {cost['median_min']:.1f}), "
          f"{cost['not_completed']} not")
    return 0


if __name__ == "__main__":
    sys.exit(main())
