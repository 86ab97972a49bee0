"""Seed ensembles: each member follows the training of its seed alone."""

import dataclasses

import pytest
import torch
from helpers import compose_cfg
from test_ddpg_training import _design as design_for

from rl_vs_aqc.training.ensemble import train_ensemble
from rl_vs_aqc.training.fast_update import _named
from rl_vs_aqc.training.loop import train_learner

# 4 plants × 25 steps = 100 frames a batch, one update a frame: batch 1 ends after 100 updates
SMALL = ["train.frames=800", "train.n_envs=4", "train.episode_len=25", "train.eval_every=400",
         "train.checkpoint_every=400", "train.batch_size=32", "train.buffer_size=5000"]


def _params(loss):
    out = {f"actor.{k}": v.detach().clone() for k, v in _named(loss.actor_network_params).items()}
    out.update({f"critic.{k}": v.detach().clone() for k, v in _named(loss.value_network_params).items()})
    out.update({f"target.{k}": v.detach().clone() for k, v in _named(loss.target_actor_network_params).items()})
    return out


def test_ensemble_members_follow_single_seed_training(tmp_path):
    cfg, _ = compose_cfg(tmp_path, *SMALL)
    design = design_for(cfg)
    alone = {}
    for s in (0, 1):
        got = {}
        train_learner(dataclasses.replace(cfg, seed=s), design, tmp_path / f"w{s}", progress_bar=False,
                   stop_after_batches=1, on_batch=lambda prog, loss, got=got: got.update(
                       updates=prog.updates, **_params(loss)))
        alone[s] = got
    together = {}
    train_ensemble(cfg, design, (0, 1), stop_after_batches=1,
                   on_batch=lambda s, mb: together.__setitem__(s, {"updates": mb.prog.updates, **_params(mb.loss)}))
    for s in (0, 1):
        assert alone[s]["updates"] == together[s]["updates"] == 100
        for k, v in alone[s].items():
            if k != "updates":
                torch.testing.assert_close(together[s][k], v, atol=1e-4, rtol=0, msg=f"seed {s}: {k}")
    # the members are different runs, and they learned
    assert not torch.allclose(together[0]["actor.hidden.weight"], together[1]["actor.hidden.weight"])


def test_ensemble_entries_are_cached_apart_from_single_seed_ones(tmp_path):
    from helpers import TINY_TRAIN, compose_raw

    from rl_vs_aqc.app import run
    from rl_vs_aqc.config import ConfigError, validate

    raw = compose_raw("scenario=ddpg", "eval.horizon=40", "t_d=[10]", "ddpg_seeds=[0,1,2]", *TINY_TRAIN,
                      "train.ensemble=true", "train.restart_at=0", f"policy_cache={tmp_path / 'policies'}")
    res = run(validate(raw), tmp_path / "run", raw, progress_bar=False)
    assert [p["train_seed"] for p in res["ddpg_policies"]] == [0, 1, 2]
    assert all(p["trained"] for p in res["ddpg_policies"])
    entries = {p["policy"] for p in res["ddpg_policies"]}
    assert len(entries) == 3 and all("ensemble" in json_meta(e)["fingerprint"] for e in entries)
    # the same seeds trained alone are other cache entries
    raw1 = {**raw, "train": {**raw["train"], "ensemble": False}, "ddpg_seeds": [1]}
    alone = run(validate(raw1), tmp_path / "run1", raw1, progress_bar=False)
    assert alone["ddpg"]["trained"] and alone["ddpg"]["policy"] not in entries
    # a second ensemble run loads them
    again = run(validate(raw), tmp_path / "run2", raw, progress_bar=False)
    assert not any(p["trained"] for p in again["ddpg_policies"])
    with pytest.raises(ConfigError, match="train.resume"):
        validate({**raw, "train": {**raw["train"], "resume": True}})


def json_meta(entry):
    import json
    from pathlib import Path

    return json.loads((Path(entry) / "meta.json").read_text())


def test_thread_count_and_ensemble_get_their_own_cache_keys(tmp_path):
    from rl_vs_aqc.training.policy_cache import fingerprint_hash, training_fingerprint

    cfg, _ = compose_cfg(tmp_path)
    keys = {fingerprint_hash(training_fingerprint(dataclasses.replace(cfg, train=dataclasses.replace(cfg.train, **kw))))
            for kw in ({}, {"threads": 2}, {"ensemble": True}, {"jobs": 4}, {"resume": True})}
    assert len(keys) == 3  # default (= jobs, resume), threads=2, ensemble


def test_one_batched_evaluation_equals_each_member_alone(tmp_path):
    from rl_vs_aqc.controllers.ddpg import StackedActorPolicy
    from rl_vs_aqc.controllers.ddpg_nets import Actor
    from rl_vs_aqc.training.loop import NominalEvaluator

    cfg, _ = compose_cfg(tmp_path, "eval.horizon=60")
    ev = NominalEvaluator(cfg, design_for(cfg))
    torch.manual_seed(3)
    actors = [Actor(2, 1, last_init=None) for _ in range(3)]  # untrained: large, distinct gains
    stacked = {k: torch.stack([dict(a.named_parameters())[k].detach() for a in actors])
               for k, _ in actors[0].named_parameters()}
    together = ev.many(StackedActorPolicy(stacked, actors[0].u_max, actors[0].obs_scale), 3)
    alone = [ev(a) for a in actors]
    assert len({round(e["iae"], 3) for e in alone}) == 3  # three different policies
    for a, b in zip(alone, together, strict=True):
        assert a["n_stable"] == b["n_stable"]
        for k in ("iae", "worst_tail"):
            assert b[k] == pytest.approx(a[k], rel=1e-4)
