"""Seed ensembles: S seeds trained at once by the one loop; each member follows the training of its
seed alone (S = 1), restarts in its slot and resumes exactly."""

import dataclasses

import pytest
import torch
from helpers import compose_cfg
from test_ddpg_training import _design as design_for
from torchrl.collectors import Collector

from rl_vs_aqc.training.loop import Member, Progress, _collect, _collector, _restart, learner, train
from rl_vs_aqc.training.stacked import named as _named

# 4 plants × 25 steps = 100 frames a batch, one update a frame: batch 1 ends after 100 updates
SMALL = ["train.frames=800", "train.n_envs=4", "train.episode_len=25", "train.eval_every=400",
         "train.checkpoint_every=400", "train.batch_size=32", "train.buffer_size=5000"]


def _alone(cfgs, design, batches: int, restart: int | None = None) -> list[list]:
    """Each member's batches on a collector of its own, as the loop ran them before the members' env:
    the members and their stacked update built as the loop builds them (a member's networks are views
    of the update's stacked tensors, whose layout its actions' rounding follows), then a collector per
    member built on the member's stream; member ``restart`` restarts after the first batch."""
    members = [Member(c, design, Progress()) for c in cfgs]
    upd = learner(cfgs[0]).Update([mb.agent for mb in members], cfgs[0])
    t = cfgs[0].train
    per = t.n_envs * t.episode_len

    def collector(mb):
        return iter(mb.run(lambda: Collector(mb.env, mb.agent.policy, frames_per_batch=per, total_frames=per * batches,
                                             reset_at_each_iter=True, auto_register_policy_transforms=False)))
    its = [collector(mb) for mb in members]
    out = [[] for _ in members]
    for b in range(batches):
        for s, mb in enumerate(members):
            out[s].append(mb.run(lambda s=s: next(its[s])))
        if b == 0 and restart is not None:
            members[restart].prog.next_attempt()
            members[restart] = Member(cfgs[restart], design, members[restart].prog)
            upd.adopt(restart, members[restart].agent)
            its[restart] = collector(members[restart])
    return out


@pytest.mark.parametrize("algo, extra", [
    ("ddpg", []),  # make test stays under 4 minutes; .ci/run runs the slow cases after it
    ("ddpg", ["algo.history=3", "train.alpha2=[1,3]", "train.p_bar=[0,0.3]"]),  # each member's frames its own
    ("ddpg", ["algo.residual=aqc", "train.alpha2=[1,3]", "train.p_bar=[0,0.3]"]),  # and its AQC prior's state
    # and its memory's state (algo.recurrent: the LSTMModule's, through the env's primer)
    pytest.param("sac", ["algo.recurrent=5", "train.alpha2=[1,3]", "train.p_bar=[0,0.3]"],
                 marks=pytest.mark.slow),
    pytest.param("sac", ["train.alpha2=[1,3]", "train.p_bar=[0,0.3]", "channel=gilbert_elliott",
                         "train.observe_ack=true"], marks=pytest.mark.slow),
    pytest.param("td3", ["train.p_bar=[0.1,0.3]"], marks=pytest.mark.slow)])
def test_members_collect_what_each_collects_alone(tmp_path, algo, extra):
    """One collector over three members' plants (their env stepped as one) gives each member the
    batches its own env, policy and collector give it, key for key and bit for bit: its x0, episode
    conditions (switch, loss stream, Gilbert–Elliott state), exploration noise and the plants'
    arithmetic; also after member 1 restarts in its slot, whose next batch is its fresh attempt's
    first. (A draw on another member's stream or generator, a condition on the wrong plants, or a
    restart without a fresh collector's start-up fails it.)"""
    cfg, _ = compose_cfg(tmp_path, "train.n_envs=3", "train.episode_len=40", f"algo={algo}", *extra)
    design, n = design_for(cfg), cfg.train.n_envs
    cfgs = [dataclasses.replace(cfg, seed=s) for s in range(3)]
    members = [Member(c, design, Progress()) for c in cfgs]
    upd = learner(cfg).Update([mb.agent for mb in members], cfg)
    env, collector = _collector(cfg, design, members)
    it = iter(collector)
    ours = [next(it)]
    _restart(members, [1], cfgs, design, upd, env)
    ours.append(next(it))
    alone = _alone(cfgs, design, 2, restart=1)
    for b in range(2):
        for s in range(3):
            mine, theirs = ours[b][s * n:(s + 1) * n], alone[s][b]
            keys = set(theirs.keys(True, True)) - {("collector", "traj_ids")}
            assert keys == set(mine.keys(True, True)) - {("collector", "traj_ids")}
            for k in keys:
                assert torch.equal(mine[k], theirs[k]), f"batch {b}, member {s}: {k}"
    assert not torch.equal(ours[1][n:2 * n]["observation"], ours[1][:n]["observation"])


def _params(agent):
    """Every trained tensor of an agent: actor, critic(s), target actor, SAC's temperature and its
    actor's Polyak average."""
    loss = agent.loss
    out = {f"actor.{k}": v.detach().clone() for k, v in _named(loss.actor_network_params).items()}
    critic = getattr(loss, "value_network_params", None)
    critic = loss.qvalue_network_params if critic is None else critic
    out.update({f"critic.{k}": v.detach().clone() for k, v in _named(critic).items()})
    if hasattr(loss, "target_actor_network_params"):
        out.update({f"target.{k}": v.detach().clone() for k, v in _named(loss.target_actor_network_params).items()})
    if hasattr(loss, "log_alpha"):
        out["log_alpha"] = loss.log_alpha.detach().clone()
    if agent.average is not None:
        out.update({f"average.{k}": v.detach().clone() for k, v in agent.average.named_parameters()})
    for name in ("encoder", "target_encoder"):  # a recurrent learner's memory and its average
        if getattr(agent, name) is not None:
            out.update({f"{name}.{k}": v.detach().clone() for k, v in getattr(agent, name).named_parameters()})
    return out


@pytest.mark.parametrize("algo, extra, updates", [
    ("ddpg", [], 100), pytest.param("td3", [], 100, marks=pytest.mark.slow),
    pytest.param("sac", [], 50, marks=pytest.mark.slow),
    # randomized switch and loss with the ack observation: episodes of 40 steps (switches at 10…30)
    ("td3", ["train.episode_len=40", "train.alpha2=[1,3]", "train.p_bar=[0,0.3]", "train.observe_ack=true"], 160),
    pytest.param("sac", ["train.episode_len=40", "train.alpha2=[1,3]", "train.observe_ack=true"], 80,
                 marks=pytest.mark.slow),
    pytest.param("sac", ["train.episode_len=40", "algo.recurrent=5", "algo.seq_len=8",
                         "train.p_bar=[0,0.3]"], 80, marks=pytest.mark.slow)])
def test_ensemble_members_follow_single_seed_training(tmp_path, algo, extra, updates):
    cfg, _ = compose_cfg(tmp_path, *SMALL, f"algo={algo}", *extra)
    design = design_for(cfg)
    alone = {}
    for s in (0, 1):
        got = {}
        train(dataclasses.replace(cfg, seed=s), design, progress_bar=False, stop_after_batches=1,
              on_batch=lambda _, mb, got=got: got.update(updates=mb.prog.updates, **_params(mb.agent)))
        alone[s] = got
    together = {}
    train(cfg, design, seeds=(0, 1), progress_bar=False, stop_after_batches=1,
          on_batch=lambda s, mb: together.__setitem__(s, {"updates": mb.prog.updates, **_params(mb.agent)}))
    for s in (0, 1):
        assert alone[s]["updates"] == together[s]["updates"] == updates
        for k, v in alone[s].items():
            if k != "updates":
                torch.testing.assert_close(together[s][k], v, atol=1e-4, rtol=0, msg=f"seed {s}: {k}")
    # the members are different runs, and they learned
    assert not torch.allclose(together[0]["actor.hidden.weight"] if algo != "sac" else
                              together[0]["actor.0.module.0.hidden.weight"],
                              together[1]["actor.hidden.weight"] if algo != "sac" else
                              together[1]["actor.0.module.0.hidden.weight"])


@pytest.mark.slow  # make test stays under 4 minutes; .ci/run runs the slow tests after it
def test_ensemble_entries_are_cached_apart_from_single_seed_ones(tmp_path):
    from helpers import TINY_TRAIN, compose_raw

    from rl_vs_aqc.config import validate
    from rl_vs_aqc.pipeline import run

    raw = compose_raw("scenario=ddpg", "eval.horizon=40", "t_d=[10]", "seeds=[0,1,2]", *TINY_TRAIN,
                      "train.ensemble=true", "train.restart_at=0", f"policy_cache={tmp_path / 'policies'}")
    res = run(validate(raw), tmp_path / "run", raw, progress_bar=False)
    assert [p["train_seed"] for p in res["ddpg_policies"]] == [0, 1, 2]
    assert all(p["trained"] for p in res["ddpg_policies"])
    entries = {p["policy"] for p in res["ddpg_policies"]}
    assert len(entries) == 3 and all(json_meta(e)["fingerprint"]["train"]["ensemble"] is True for e in entries)
    # the same seeds trained alone are other cache entries
    raw1 = {**raw, "train": {**raw["train"], "ensemble": False}, "seeds": [1]}
    alone = run(validate(raw1), tmp_path / "run1", raw1, progress_bar=False)
    assert alone["ddpg"]["trained"] and alone["ddpg"]["policy"] not in entries
    # a second ensemble run loads them
    again = run(validate(raw), tmp_path / "run2", raw, progress_bar=False)
    assert not any(p["trained"] for p in again["ddpg_policies"])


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
    from rl_vs_aqc.controllers.actor_policy import StackedActorPolicy
    from rl_vs_aqc.controllers.networks import Actor
    from rl_vs_aqc.training.loop import SelectionEvaluator

    cfg, _ = compose_cfg(tmp_path, "eval.horizon=60")
    ev = SelectionEvaluator(cfg, design_for(cfg))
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


def test_actors_and_their_averages_are_evaluated_in_one_rollout_exactly(tmp_path):
    """The loop's evaluation of S actors and their S Polyak averages, as one rollout of 2S: each
    half equals its own rollout of S bit for bit, and without train.eval_target only the actors."""
    from types import SimpleNamespace

    from rl_vs_aqc.controllers.actor_policy import StackedActorPolicy
    from rl_vs_aqc.controllers.networks import Actor
    from rl_vs_aqc.training.algorithms.base import obs_key
    from rl_vs_aqc.training.loop import SelectionEvaluator, _evaluate

    cfg, _ = compose_cfg(tmp_path, "eval.horizon=60")
    ev = SelectionEvaluator(cfg, design_for(cfg))
    torch.manual_seed(4)

    def stacked(n: int) -> dict:
        actors = [Actor(2, 1, last_init=None) for _ in range(n)]
        return {k: torch.stack([dict(a.named_parameters())[k].detach() for a in actors])
                for k, _ in actors[0].named_parameters()}

    online, target = stacked(2), stacked(2)
    upd = SimpleNamespace(actor_params=lambda: online, target_params=lambda: target)
    alone = [ev.many(StackedActorPolicy(p, cfg.train.u_max, cfg.train.obs_scale, key=obs_key(cfg)), 2)
             for p in (online, target)]
    assert alone[0] != alone[1] and len({e["iae"] for e in alone[0] + alone[1]}) == 4
    assert _evaluate(ev, upd, cfg) == (alone[0], alone[1])
    no_target = dataclasses.replace(cfg, train=dataclasses.replace(cfg.train, eval_target=False))
    assert _evaluate(ev, upd, no_target) == (alone[0], None)


@pytest.mark.slow  # make test stays under 4 minutes; .ci/run runs the slow tests after it
def test_a_pool_with_ensembles_trains_each_configs_seeds_together(tmp_path, monkeypatch):
    from helpers import TINY_TRAIN

    from rl_vs_aqc.training import policy_cache

    calls = []
    real = policy_cache._train_entries
    monkeypatch.setattr(policy_cache, "_train_entries",
                        lambda cfgs, design, *rest: (calls.append([(c.algo.name, c.seed) for c in cfgs]),
                                                     real(cfgs, design, *rest)))
    cfgs = []
    for algo in ("td3", "sac"):
        cfg, _ = compose_cfg(tmp_path, *TINY_TRAIN, f"algo={algo}", "train.ensemble=true", "train.restart_at=0")
        cfgs += [dataclasses.replace(cfg, seed=s) for s in (0, 1)]
    trained = policy_cache.train_missing(cfgs, design_for(cfgs[0]), jobs=1)
    assert len(trained) == 4 and calls == [[("td3", 0), ("td3", 1)], [("sac", 0), ("sac", 1)]]
    assert all(policy_cache.is_cached(c) for c in cfgs)
    assert all(policy_cache.training_fingerprint(c)["train"]["ensemble"] is True for c in cfgs)
    assert policy_cache.train_missing(cfgs, design_for(cfgs[0]), jobs=1) == [] and len(calls) == 2  # all cached


@pytest.mark.slow  # make test stays under 4 minutes; .ci/run runs the slow tests after it
def test_a_member_restarts_in_its_slot_as_its_seed_restarts_alone(tmp_path):
    """restart_at=400, attempts=2, restart_tail=1.36e6 on the tiny training: seed 0's first three
    evaluations all leave selection-state tails above 1.36e6 (it restarts at 600 frames), seed 1's
    first does not (1.33e6: it goes on). Trained together, each member makes the same evaluations,
    restarts (or not) at the same frames and ends with the weights of its seed trained alone."""
    from helpers import TINY_TRAIN

    cfg, _ = compose_cfg(tmp_path, *TINY_TRAIN, "train.frames=1200", "train.eval_every=200", "train.restart_at=400",
                         "train.attempts=2", "train.restart_tail=1.36e6")
    design = design_for(cfg)
    alone = [train(dataclasses.replace(cfg, seed=s), design, progress_bar=False)[0] for s in (0, 1)]
    together = train(cfg, design, seeds=(0, 1), log_dirs=[tmp_path / "tb0", None], progress_bar=False)
    assert [r["attempt"] for r in alone[0].curve] == [0, 0, 0, 1, 1, 1]
    assert [r["attempt"] for r in alone[1].curve] == [0] * 6
    for a, e in zip(alone, together, strict=True):
        assert [r["attempt"] for r in e.curve] == [r["attempt"] for r in a.curve]
        for key in ("episode_return", "eval_worst_tail", "eval_target_worst_tail", "loss_value"):
            assert [r.get(key, 0) for r in e.curve] == pytest.approx([r.get(key, 0) for r in a.curve], rel=1e-5), key
        assert (e.best["attempt"], e.best["candidate"], e.best["frames"]) == (
            a.best["attempt"], a.best["candidate"], a.best["frames"])
        for k, v in a.actor.state_dict().items():
            torch.testing.assert_close(e.actor.state_dict()[k], v, atol=1e-5, rtol=0, msg=k)
    # member 0's TensorBoard curves (the single-seed tags) hold its curve's numbers
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    (events,) = (tmp_path / "tb0" / "train").glob("events.out.tfevents*")
    acc = EventAccumulator(str(events.parent), size_guidance={"scalars": 0})
    acc.Reload()
    logged = {ev.step: ev.value for ev in acc.Scalars("eval/worst_tail")}
    assert logged == pytest.approx({r["frames"]: r["eval_worst_tail"] for r in together[0].curve}, rel=1e-6)
    assert [ev.value for ev in acc.Scalars("train/loss_value")] == pytest.approx(
        [r["loss_value"] for r in together[0].curve], rel=1e-6)


@pytest.mark.parametrize("over, stop", [
    pytest.param([], 2, marks=pytest.mark.slow),  # make test: < 4 minutes (the single seed's resume tests run there)
    # member 0 restarts at 600 frames (see the test above); stopped at 1000, resumed there in its second attempt
    pytest.param(["train.frames=1200", "train.eval_every=200", "train.restart_at=400", "train.attempts=2",
                  "train.restart_tail=1.36e6"], 5, marks=pytest.mark.slow)])
def test_an_ensemble_resumes_exactly_from_its_checkpoint(tmp_path, over, stop):
    """Two members trained at once, interrupted and resumed with train.resume=true, end with the
    uninterrupted run's weights and curves (bit for bit): every member's buffer, stream, env state,
    progress and the stacked networks and Adam moments come back, a member in a later attempt too."""
    from helpers import TINY_TRAIN

    cfg, _ = compose_cfg(tmp_path, *TINY_TRAIN, *over)
    design = design_for(cfg)
    full = train(cfg, design, tmp_path / "a", seeds=(0, 1), progress_bar=False)
    train(cfg, design, tmp_path / "b", seeds=(0, 1), progress_bar=False, stop_after_batches=stop)
    resumed, _ = compose_cfg(tmp_path, *TINY_TRAIN, *over, "train.resume=true")
    res = train(resumed, design, tmp_path / "b", seeds=(0, 1), progress_bar=False)
    assert res[0].resumed_from is not None and res[0].resumed_from < full[0].frames
    for a, b in zip(full, res, strict=True):
        assert [r["episode_return"] for r in b.curve] == [r["episode_return"] for r in a.curve]
        assert [r["attempt"] for r in b.curve] == [r["attempt"] for r in a.curve]
        for k, v in a.actor.state_dict().items():
            assert torch.equal(v, b.actor.state_dict()[k]), k
    if over:
        assert {r["attempt"] for r in full[0].curve} == {0, 1} and res[0].resumed_from == 1000


def test_a_members_sample_is_what_its_torchrl_buffer_samples_on_its_stream(tmp_path):
    """Row s of the stacked batch is ``buffer.sample()`` of member s drawn on its own stream (the
    same transitions, every key), and both leave the stream in the same state: swapping two members'
    streams, rows or keys, or drawing on the global generator, fails it."""
    cfg, _ = compose_cfg(tmp_path, *SMALL)
    design = design_for(cfg)
    members = [Member(dataclasses.replace(cfg, seed=s), design, Progress()) for s in (0, 1)]
    _, collector = _collector(cfg, design, members)
    _collect(members, next(iter(collector)))
    collector.shutdown()
    states = [mb.rng.clone() for mb in members]
    expected = [mb.run(lambda mb=mb: mb.buffer.sample()) for mb in members]
    after = [mb.rng.clone() for mb in members]
    for mb, st in zip(members, states, strict=True):
        mb.rng = st
    torch.manual_seed(12345)  # the global stream is not the members'
    columns = [mb.columns() for mb in members]
    batch = {k: c.new_full((2, 32, *c.shape[1:]), 7) for k, c in columns[0].items()}
    for s, mb in enumerate(members):
        mb.sample_into(batch, s, columns[s])
    for s, (mb, td) in enumerate(zip(members, expected, strict=True)):
        assert torch.equal(mb.rng, after[s])
        for name, key in mb.keys.items():
            assert torch.equal(batch[name][s], td.get(key)), (s, name)
    assert not torch.equal(batch["observation"][0], batch["observation"][1])


def test_the_members_env_refuses_member_envs_without_its_row_wise_transforms(tmp_path):
    """The learner's observation and a residual learner's prior act once on all members' plants,
    where each member's env has them last; member envs built for another learner are refused."""
    from rl_vs_aqc.envs.build import make_train_env
    from rl_vs_aqc.envs.members import members_env

    cfg, _ = compose_cfg(tmp_path, "train.n_envs=2", "algo.history=2")
    plain, _ = compose_cfg(tmp_path, "train.n_envs=2")
    design = design_for(cfg)
    env = members_env(cfg, design, [make_train_env(cfg, design) for _ in range(2)])
    assert env.reset()["learner_obs"].shape == (4, 2 * 4)
    with pytest.raises(ValueError, match="LearnerObservation"):
        members_env(cfg, design, [make_train_env(plain, design) for _ in range(2)])
