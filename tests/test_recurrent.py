"""``algo.recurrent`` (issue #25, the recurrent learner): its configuration, the stacked LSTM
against TorchRL's ``LSTMModule`` in recurrent mode, and the recurrent policy on the evaluation path
against its own LSTM run over the frames the rollout produced."""

import pytest
import torch
from helpers import compose_cfg, compose_raw
from tensordict import TensorDict
from torchrl.envs import Compose, TransformedEnv
from torchrl.modules import LSTMModule, set_recurrent_mode

from rl_vs_aqc.config import ConfigError, validate
from rl_vs_aqc.controllers.recurrent import (
    MEMORY,
    RecurrentActor,
    RecurrentPolicy,
    lstm_params,
    lstm_unroll,
    memory_primer,
)
from rl_vs_aqc.envs.transforms import LearnerObservation
from rl_vs_aqc.training.algorithms.base import obs_key
from rl_vs_aqc.training.policy_cache import fingerprint_hash, training_fingerprint

RECURRENT = ["scenario=rl", "algo=sac", "algo.recurrent=8", "train.mirror=false"]


def test_recurrent_is_in_the_key_only_when_set(tmp_path):
    """A memoryless SAC's fingerprint has none of the recurrent keys (its cached entries keep their
    keys); H > 0 is in it with its sequences, and observes the frame [x, η, ηv]."""
    base, _ = compose_cfg(tmp_path, "scenario=rl", "algo=sac")
    assert not {"recurrent", "seq_len", "burn_in"} & set(training_fingerprint(base)["algo"])
    cfg, _ = compose_cfg(tmp_path, *RECURRENT)
    fp = training_fingerprint(cfg)["algo"]
    assert (fp["recurrent"], fp["seq_len"], fp["burn_in"]) == (8, 16, 4)
    assert cfg.learner_frames == 1 and obs_key(cfg) == "learner_obs"
    other, _ = compose_cfg(tmp_path, *RECURRENT, "algo.seq_len=8")
    assert fingerprint_hash(training_fingerprint(other)) != fingerprint_hash(training_fingerprint(cfg))


@pytest.mark.parametrize("overrides, key", [
    (["algo=ddpg", "algo.recurrent=8", "train.mirror=false"], r"algo\.recurrent.*ddpg has no recurrent form"),
    (["algo=sac", "algo.recurrent=8"], r"train\.mirror"),
    (["algo=sac", "algo.recurrent=-1", "train.mirror=false"], r"algo\.recurrent"),
    (["algo=sac", "algo.recurrent=8", "algo.seq_len=1", "train.mirror=false"], r"algo\.seq_len"),
    (["algo=sac", "algo.recurrent=8", "algo.burn_in=16", "train.mirror=false"], r"algo\.burn_in"),
    (["algo=sac", "algo.recurrent=8", "algo.history=4", "train.mirror=false"], r"algo\.history"),
    (["algo=sac", "algo.recurrent=8", "algo.residual=aqc", "train.mirror=false"], r"algo\.residual"),
])
def test_a_bad_recurrent_setting_names_the_key(overrides, key):
    with pytest.raises(ConfigError, match=key):
        validate(compose_raw("scenario=rl", *overrides))


def test_the_stacked_lstm_is_torchrls_lstm_module_in_recurrent_mode():
    """Two members' weights stacked, sequences with an episode starting inside: each member's
    states equal its own ``LSTMModule`` run in recurrent mode from the same stored state (which
    at ``is_init`` starts afresh from the state stored there: zero, as the primer resets it)."""
    torch.manual_seed(0)
    S, B, L, d, H = 2, 3, 7, 4, 5
    modules = [LSTMModule(input_size=d, hidden_size=H, in_key="x", out_key="h").double() for _ in range(S)]
    p = {k: torch.stack([lstm_params(m.lstm)[k] for m in modules]) for k in lstm_params(modules[0].lstm)}
    x = torch.randn(S, B, L, d, dtype=torch.float64)
    h0, c0 = torch.randn(S, B, H, dtype=torch.float64), torch.randn(S, B, H, dtype=torch.float64)
    is_init = torch.zeros(S, B, L, dtype=torch.bool)
    is_init[0, 1, 3] = is_init[1, 2, 5] = True
    hs, cs = lstm_unroll(p, x, h0, c0, is_init)
    for s, mod in enumerate(modules):
        stored = [(z[s].unsqueeze(1) * (~is_init[s]).unsqueeze(-1)).unsqueeze(2) for z in (h0, c0)]
        td = TensorDict({"x": x[s], "is_init": is_init[s].unsqueeze(-1), "recurrent_state_h": stored[0],
                         "recurrent_state_c": stored[1]}, batch_size=[B, L])
        with set_recurrent_mode(True):
            out = mod(td)
        torch.testing.assert_close(hs[s], out["h"])
        # in recurrent mode the module writes the state it ends each sequence with at its last step
        torch.testing.assert_close(cs[s][:, -1], out["next", "recurrent_state_c"][:, -1, 0])
        torch.testing.assert_close(hs[s][:, -1], out["next", "recurrent_state_h"][:, -1, 0])
    # the reset matters: without it member 0's row 1 goes on from its state before step 3
    assert not torch.allclose(lstm_unroll(p, x, h0, c0)[0][0, 1, 3:], hs[0, 1, 3:])


def test_the_actors_step_is_its_lstm_over_the_sequence():
    """Stepping the actor frame by frame from zero memory (the evaluation's form) gives the actions
    of its ``nn.LSTM`` run over the whole sequence (torch's fused kernel: a second method)."""
    torch.manual_seed(1)
    actor = RecurrentActor(4, 1, units=6, last_init=None).double()
    frames = torch.randn(3, 9, 4, dtype=torch.float64) * 5
    h = c = torch.zeros(3, 6, dtype=torch.float64)
    steps = []
    for t in range(9):
        u, h, c = actor.step(frames[:, t], h, c)
        steps.append(u)
    torch.testing.assert_close(torch.stack(steps, 1), actor(frames))


def test_the_recurrent_policy_carries_its_memory_through_an_env_rollout():
    """On the evaluation env (the primer zeroes the memory at reset and carries the policy's new
    memory into the next step), the rollout's actions are the actor's over the frames the rollout
    saw; with the memory zeroed at every step instead, they differ (the memory is used)."""
    from helpers import paper_setup

    torch.manual_seed(2)
    env, _, _ = paper_setup([1.5, 3.0], 12, [1.0, -1.0], p_bar=0.3, controller="ddpg", seeds=[0, 1])
    env = TransformedEnv(env.base_env, Compose(*[t.clone() for t in env.transform], LearnerObservation(),
                                               memory_primer(6, torch.float64)))
    actor = RecurrentActor(4, 1, units=6, last_init=None, u_max=100.0)
    with torch.no_grad():
        actor.head.out.weight.mul_(30)  # actions of a few units, so the plants stay finite
    td = env.rollout(40, RecurrentPolicy(actor, "learner_obs"))
    frames = td["learner_obs"].float()
    torch.testing.assert_close(td["action"].float(), actor(frames).detach(), atol=1e-5, rtol=1e-5)
    out, _ = actor.lstm(frames * actor.obs_scale)  # h(k) after frame k: what the policy wrote and the env carried
    torch.testing.assert_close(td[MEMORY[0]].float(), out.detach(), atol=1e-5, rtol=1e-5)
    torch.testing.assert_close(td["next", MEMORY[0]], td[MEMORY[0]])
    memoryless = actor.head(torch.cat([frames, torch.zeros(*frames.shape[:2], 6)], -1))
    assert not torch.allclose(td["action"].float(), memoryless.detach(), atol=1e-3)
