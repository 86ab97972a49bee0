"""``algo.residual=aqc`` (issue #25, AQC as a prior): u = u_AQC + π, AQC's adaptation running in the
loop, π a bounded correction that starts at 0. The untrained loop is AQC's, record for record; a
scripted correction against a second computation of the prior's update; the prior's state per plant."""

import json
import math
from pathlib import Path

import gymnasium as gym
import pytest
import torch
from helpers import compose_cfg, compose_raw
from tensordict import TensorDict
from torchrl.envs.utils import step_mdp

import rl_vs_aqc.gymnasium_tasks  # noqa: F401 - registers the tasks
from rl_vs_aqc.config import ConfigError, validate
from rl_vs_aqc.envs.build import make_design, make_env, make_plants, make_train_env, nominal_design
from rl_vs_aqc.envs.residual import PRIOR_ACTION
from rl_vs_aqc.evaluation.grid import make_grid
from rl_vs_aqc.plant import second_order
from rl_vs_aqc.run.evaluate import evaluate
from rl_vs_aqc.training.loop import learner
from rl_vs_aqc.training.policy_cache import PolicyEntry, fingerprint_hash, training_fingerprint
from rl_vs_aqc.training.prior import make_aqc_policy, residual_prior

RESIDUAL = ["algo.residual=aqc", "train.alpha2=[1,5]", "train.p_bar=[0,0.3]"]


def test_the_residual_is_in_the_key_only_when_set(tmp_path):
    """A plain learner's fingerprint has neither key (every cached entry keeps its key); a residual
    one has both, each bound its own policy, and its action bound is the residual's."""
    base, _ = compose_cfg(tmp_path, "scenario=rl", "algo=sac")
    fp = training_fingerprint(base)["algo"]
    assert "residual" not in fp and "residual_bound" not in fp and base.action_bound == 100.0
    res, _ = compose_cfg(tmp_path, "scenario=rl", "algo=sac", "algo.residual=aqc")
    fp = training_fingerprint(res)["algo"]
    assert (fp["residual"], fp["residual_bound"]) == ("aqc", 10.0)
    assert res.action_bound == 10.0
    small, _ = compose_cfg(tmp_path, "scenario=rl", "algo=sac", "algo.residual=aqc", "algo.residual_bound=2")
    assert small.action_bound == 2.0
    assert len({fingerprint_hash(training_fingerprint(c)) for c in (base, res, small)}) == 3


@pytest.mark.parametrize("override, key", [("algo.residual=pid", r"algo\.residual\b"),
                                           ("algo.residual_bound=0", r"algo\.residual_bound"),
                                           ("algo.residual_bound=-1", r"algo\.residual_bound")])
def test_bad_residual_values_name_the_key(override, key):
    with pytest.raises(ConfigError, match=key):
        validate(compose_raw("scenario=rl", "algo=td3", override))


def _entry(actor) -> PolicyEntry:
    meta = {"train_seconds": 0.0, "frames": 0, "best": {}, "origin": {}, "fingerprint": {"train": {}}}
    return PolicyEntry(Path("untrained"), actor, meta, False)


@pytest.mark.parametrize("algo", ["ddpg", "td3", "sac"])
def test_an_untrained_residual_learner_is_aqc_record_for_record(tmp_path, algo):
    """Each learner's actor as built (π ≡ 0: its last layer starts at exactly 0) evaluated through
    the residual env gives AQC's records, every field bit for bit, on a grid with loss, switches
    and plants that diverge (where the env applies no command: the prior's q_s must still be AQC's).
    A sign error in the prior's q_s correction, its state not carried from step to step, or its
    level index not sent to the plant changes some record."""
    cfg, _ = compose_cfg(tmp_path, "scenario=rl", f"algo={algo}", *RESIDUAL, f"scenario.controllers=[aqc,{algo}]",
                         "alpha2=[1,3,6,9]", "p_bar=[0,0.3]", "t_d=[10,30]", "eval.n_seeds=2", "eval.horizon=120")
    design = nominal_design(cfg)
    agent = learner(cfg).build(cfg, make_train_env(cfg, design, prior=residual_prior(cfg, design)))
    actor = agent.actor()
    assert actor.u_max == 10.0 and not actor.out.weight.any() and not actor.out.bias.any()
    ev = evaluate(cfg, {algo: [_entry(actor)]})
    aqc = [r for r in ev.records if r["controller"] == "aqc"]
    ours = [r for r in ev.records if r["controller"] == algo]
    assert len(aqc) == len(ours) == 4 * 2 * 2 * 3 * 2 - 4 * 2 * 3  # p̄ = 0 once, p̄ > 0 over 2 seeds
    assert any(r["diverged_step"] is not None for r in aqc) and any(r["stable"] for r in aqc)
    assert any(r["loss_rate"] > 0 for r in aqc)
    for a, r in zip(aqc, ours, strict=True):
        assert {k: v for k, v in r.items() if k not in ("controller", "train_seed")} == \
               {k: v for k, v in a.items() if k not in ("controller", "train_seed")}


def test_a_scripted_correction_against_a_second_computation(tmp_path):
    """A scripted π(k) (inside, beyond the bound ±2, and one NaN) through the residual env, against
    the AQC module run by hand beside a plain AQC env: its q_s(k−1) taken as v(k−1) − ½(1 + M2(k−1))
    u_AQC(k−1) (the other form of eq:quantizer_decomp), u = u_AQC + clip(π, ±2) (NaN: 0), its level
    index sent with the command. Both loops give the same states, commands and gains."""
    cfg, _ = compose_cfg(tmp_path, "scenario=rl", "algo=sac", "algo.residual=aqc", "algo.residual_bound=2",
                         "eval.horizon=60")
    grid = make_grid([2.0], [0.3], [10], [[1.0, -1.0]], 1, dtype=torch.float64)
    plants = make_plants(cfg, grid)
    design = make_design(cfg, plants)
    env = make_env(cfg, grid, plants, design, "sac", prior=residual_prior(cfg, design))
    assert env.action_spec.space.high.item() == 2.0
    ref_env = make_env(cfg, grid, plants, design, "aqc")
    aqc = make_aqc_policy(cfg, "aqc", design, plants.B)
    H = cfg.eval.horizon
    g = torch.Generator().manual_seed(3)
    pis = (torch.rand(H, generator=g, dtype=torch.float64) - 0.5) * 6.0  # ±3: a third beyond the bound
    pis[7] = math.nan
    td, ref = env.reset(), ref_env.reset()
    f64 = torch.float64
    state = TensorDict(aqc_K=torch.zeros(1, 1, 2, dtype=f64), aqc_x_prev=torch.zeros(1, 2, dtype=f64),
                       aqc_on_prev=torch.zeros(1, 1, dtype=torch.bool), batch_size=[1])
    u_prev = torch.zeros(1, 1, dtype=torch.float64)
    xs, refs, prior_u, ref_u = [], [], [], []
    for k in range(H):
        pi = pis[k].reshape(1, 1)
        td.set("action", pi.clone())
        td = env.step(td)
        xs.append(td["next", "observation"])
        prior_u.append(td["next", PRIOR_ACTION])
        # the second computation: AQC by hand, its residual from the plant's v and its own last command
        q_s = ref["v"] - 0.5 * (1 + ref["m2"]) * u_prev
        inp = TensorDict(observation=ref["observation"], ctrl_on=ref["ctrl_on"], q_s=q_s, ack=ref["ack"],
                         **state, batch_size=[1])
        out = aqc(inp)
        u_aqc = out["action"]
        ref.set("action", u_aqc + (0.0 if math.isnan(pis[k]) else pi.clamp(-2.0, 2.0)))
        ref.set("m2_index_cmd", out["m2_index_cmd"])
        ref.set("m2_violation", out["m2_violation"])
        ref = ref_env.step(ref)
        refs.append(ref["next", "observation"])
        ref_u.append(u_aqc)
        state = out.select("aqc_K", "aqc_x_prev", "aqc_on_prev")
        u_prev = u_aqc
        td, ref = step_mdp(td), step_mdp(ref)
    x, x_ref = torch.cat(xs), torch.cat(refs)
    assert x.abs().max() < 1e3  # the loop stayed bounded, so the comparison is not of two divergences
    torch.testing.assert_close(x, x_ref, rtol=1e-9, atol=1e-12)
    torch.testing.assert_close(torch.cat(prior_u), torch.cat(ref_u), rtol=1e-9, atol=1e-12)
    assert torch.cat(ref_u).abs().max() > 0.1  # AQC acted, and π moved the plant off AQC's own path
    plain = make_env(cfg, grid, plants, design, "sac", prior=residual_prior(cfg, design))
    td = plain.reset()
    for _ in range(H):
        td = step_mdp(plain.step(td.set("action", torch.zeros(1, 1, dtype=torch.float64))))
    assert not torch.allclose(td["observation"], x[-1:])


def test_a_partial_reset_restarts_the_prior_of_those_plants_only(tmp_path):
    """Two training plants: after some steps plant 0 alone is reset; its prior starts again from
    K_0 = 0 (its first command is 0), plant 1's goes on adapting (its command is not)."""
    cfg, _ = compose_cfg(tmp_path, "scenario=rl", "algo=ddpg", "algo.residual=aqc", "train.n_envs=2")
    design = nominal_design(cfg)
    env = make_train_env(cfg, design, prior=residual_prior(cfg, design))
    td = env.reset()
    for _ in range(5):
        td = step_mdp(env.step(td.set("action", torch.zeros(2, 1))))
    assert (td[PRIOR_ACTION] != 0).all()
    td = env.reset(td.set("_reset", torch.tensor([[True], [False]])))
    td = env.step(td.set("action", torch.zeros(2, 1)))
    u = td["next", PRIOR_ACTION][:, 0]
    assert u[0] == 0 and u[1] != 0


def test_a_residual_policy_is_evaluated_only_as_one(tmp_path):
    entry = tmp_path / "entry"
    entry.mkdir()
    (entry / "actor.pt").write_bytes(b"")  # not read: the observation check comes first
    (entry / "meta.json").write_text(json.dumps({"fingerprint": {
        "train": {"observe_ack": False}, "algo": {"residual": "aqc", "residual_bound": 10.0}}}))
    with pytest.raises(ConfigError, match="algo.residual=aqc, algo.residual_bound=10.0"):
        validate(compose_raw("scenario=rl", "algo=sac", f"policy={entry}"))
    with pytest.raises(ConfigError, match="algo.residual_bound=10.0"):
        validate(compose_raw("scenario=rl", "algo=sac", "algo.residual=aqc", "algo.residual_bound=5",
                             f"policy={entry}"))


def test_the_gymnasium_training_task_is_the_residual_env():
    """Its action is the correction in ±residual_bound; the first step (K_0 = 0, π = 0) moves x0 by
    A alone, the next ones by AQC's commands."""
    env = gym.make("rl_vs_aqc/QuantizedPlant-v0", overrides=["algo.residual=aqc"])
    assert env.action_space.high.tolist() == [10.0]
    x0, _ = env.reset(seed=2)
    x1, *_ = env.step([0.0])
    p = env.unwrapped.cfg.plant
    A = second_order(p.alpha1, p.beta1, p.b1, dtype=torch.float32)[0]  # the nominal plant
    torch.testing.assert_close(torch.as_tensor(x1), A @ torch.as_tensor(x0), rtol=1e-6, atol=1e-6)
    x2, *_ = env.step([0.0])
    assert not torch.allclose(torch.as_tensor(x2), A @ torch.as_tensor(x1), atol=1e-4)


def test_a_residual_entry_loads_back_with_its_bound(tmp_path):
    """The cache's loader rebuilds a residual actor with |π| ≤ residual_bound, not train.u_max (an
    actor rebuilt with 100 would command ten times the correction it was trained to)."""
    from helpers import TINY_TRAIN

    from rl_vs_aqc.training.policy_cache import get_policy, load_policy

    cfg, _ = compose_cfg(tmp_path, "scenario=rl", "algo=ddpg", "algo.residual=aqc", "algo.residual_bound=3",
                         *TINY_TRAIN, "train.restart_at=0")
    entry = get_policy(cfg, nominal_design(cfg), progress_bar=False)
    actor, _ = load_policy(entry.path)
    assert actor.u_max == entry.actor.u_max == 3.0
    x = torch.randn(16, 2)
    torch.testing.assert_close(actor(x), entry.actor(x))
