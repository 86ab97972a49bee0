"""A new learner is one module and one yaml: ``tests/plugin_learner.py`` and
``tests/conf/algo/delayed_ddpg.yaml``, outside the package, train, evaluate and appear in the
learners experiment's tables with ``algo=delayed_ddpg``; no package file names them."""

import csv
import os
import subprocess
import sys

import pytest
import torch
from helpers import ROOT, TINY_TRAIN, compose_cfg, single_update, transition_batch

from rl_vs_aqc.config import ConfigError
from rl_vs_aqc.envs.build import make_train_env, nominal_design
from rl_vs_aqc.pipeline import run
from rl_vs_aqc.training.loop import learner

SEARCH = f"hydra.searchpath=[file://{ROOT / 'tests' / 'conf'}]"


def test_the_package_names_no_learner_outside_conf_algo():
    names = {"delayed_ddpg", "plugin_learner", "DelayedDDPG"}
    hits = [str(p) for p in (ROOT / "rl_vs_aqc").rglob("*.py") if any(n in p.read_text() for n in names)]
    assert hits == []
    # and no list of the package's learners either: the algo group's yamls are the list
    lists = ("LEARNERS", "ALGORITHMS", "MODULES", "BUILDERS")
    assert not [p for p in (ROOT / "rl_vs_aqc").rglob("*.py") if any(n in p.read_text() for n in lists)]


def test_a_learner_from_a_search_path_trains_and_evaluates(tmp_path):
    cfg, raw = compose_cfg(tmp_path, SEARCH, "algo=delayed_ddpg", "scenario=rl", *TINY_TRAIN, "eval.horizon=40",
                           "t_d=[10]", "train.restart_at=0")
    assert type(cfg.algo).__name__ == "DelayedDDPGConfig" and cfg.controllers == ("delayed_ddpg",)
    assert learner(cfg).__name__ == "plugin_learner"
    # its own update: the actor moves on every second update only
    agent = learner(cfg).build(cfg, make_train_env(cfg, nominal_design(cfg)))
    update, g = single_update(cfg, agent), torch.Generator().manual_seed(0)
    actor = agent.actor()
    for i in range(4):
        before = actor.out.weight.detach().clone()
        out = update(transition_batch(g), i)
        assert (not torch.equal(before, actor.out.weight)) == (i % 2 == 0) and ("loss_actor" in out) == (i % 2 == 0)
    res = run(cfg, tmp_path / "run", raw, progress_bar=False)
    (policy,) = res["policies"]
    assert policy["trained"] and policy["algo"] == "delayed_ddpg"
    assert {r["controller"] for r in res["records"]} == {"delayed_ddpg"} and len(res["records"]) == 3
    with pytest.raises(ConfigError, match="algo.actor_every"):
        compose_cfg(tmp_path, SEARCH, "algo=delayed_ddpg", "algo.actor_every=0")


@pytest.mark.slow
def test_a_learner_from_a_search_path_appears_in_the_learners_experiment(tmp_path):
    out = tmp_path / "report"
    env = {**os.environ, "PYTHONPATH": str(ROOT / "tests")}
    p = subprocess.run([sys.executable, "report.py", "--out", str(out), "experiment=learners", SEARCH, *TINY_TRAIN,
                        "seeds=[0]", "alpha2=[1,2]", "p_bar=[0,0.3]", "t_d=[10]", "eval.horizon=60",
                        "learners.algos=[ddpg,delayed_ddpg]", "learners.distributions=[nominal]",
                        f"policy_cache={tmp_path / 'policies'}"], cwd=ROOT, capture_output=True, text=True,
                       timeout=600, env=env)
    assert p.returncode == 0, p.stderr[-3000:]
    rows = {(r["algo"], r["distribution"]) for r in csv.DictReader(open(out / "learners.csv"))}
    assert ("delayed_ddpg", "nominal") in rows and ("ddpg", "nominal") in rows
    assert "delayed_ddpg" in (out / "learners.md").read_text()
