"""``algo.history`` = k (issue #25, memory): the learner observes its last k frames [x, η, ηv] in
training and evaluation. The observation itself is tested against a scripted rollout in
``test_env.py``, each ensemble member's frames in ``test_ensemble.py``."""

import json
import subprocess
import sys

import gymnasium as gym
import pytest
import torch
from helpers import ROOT, TINY_TRAIN, compose_cfg, compose_raw
from tensordict import TensorDict

import rl_vs_aqc.gymnasium_tasks  # noqa: F401 - registers the tasks
from rl_vs_aqc.config import ConfigError, validate
from rl_vs_aqc.controllers.actor_policy import ActorPolicy
from rl_vs_aqc.controllers.networks import Actor, state_at
from rl_vs_aqc.training.algorithms.base import obs_key
from rl_vs_aqc.training.policy_cache import fingerprint_hash, training_fingerprint


def test_history_is_in_the_key_only_when_set(tmp_path):
    """A memoryless learner's fingerprint has no ``history`` (the shipped zoo's entries keep their
    keys); k > 0 is in it, and each k is its own policy."""
    base, _ = compose_cfg(tmp_path, "scenario=rl", "algo=sac")
    assert "history" not in training_fingerprint(base)["algo"] and base.learner_frames == 0
    keys = {fingerprint_hash(training_fingerprint(base))}
    for k in (1, 4, 16):
        cfg, _ = compose_cfg(tmp_path, "scenario=rl", "algo=sac", f"algo.history={k}")
        assert training_fingerprint(cfg)["algo"]["history"] == k and cfg.learner_frames == k
        assert obs_key(cfg) == "learner_obs"
        keys.add(fingerprint_hash(training_fingerprint(cfg)))
    assert len(keys) == 4
    ack, _ = compose_cfg(tmp_path, "scenario=rl", "train.observe_ack=true")
    assert ack.learner_frames == 1 and state_at(4, 2, 1) == 0 and state_at(2, 2, 1) == 0


@pytest.mark.parametrize("value", ["-1", "1.5", "x"])
def test_a_bad_history_names_the_key(value):
    with pytest.raises(ConfigError, match=r"algo\.history"):
        validate(compose_raw("scenario=rl", f"algo.history={value}"))


def test_the_gain_is_the_derivative_by_the_current_state():
    """With k frames of width 4 the gain is ∂μ/∂x(k), x(k) being columns 4(k−1) … 4(k−1)+1 (the
    newest frame is last); autograd's Jacobian of the actor is the second method."""
    torch.manual_seed(0)
    k = 3
    actor = Actor(4 * k, 1, last_init=None).double()
    obs = torch.randn(5, 4 * k, dtype=torch.float64)
    policy = ActorPolicy(actor, key="learner_obs", n_state=2)
    at = policy.state_at
    assert at == 8
    out = policy(TensorDict(learner_obs=obs, batch_size=[5]))
    jac = torch.stack([torch.autograd.functional.jacobian(actor, o) for o in obs])  # (5, 1, 12)
    torch.testing.assert_close(out["gain"], jac[..., at:at + 2])
    torch.testing.assert_close(out["action"], actor(obs))


def test_the_policy_at_the_origin_reads_k_frames_at_rest():
    """μ(0) and ∂μ/∂x(k) at 0 with k frames: every frame [0, 0, η = 1, 0] (the plant at rest, every
    packet delivered), the gain by the last frame's x (autograd's Jacobian, the second method)."""
    from rl_vs_aqc.controllers.networks import policy_at_origin

    torch.manual_seed(1)
    actor = Actor(12, 1, last_init=None).double()
    mu0, J0 = policy_at_origin(actor, 2)
    rest = torch.tensor([0.0, 0.0, 1.0, 0.0] * 3, dtype=torch.float64)
    torch.testing.assert_close(mu0, actor(rest))
    torch.testing.assert_close(J0, torch.autograd.functional.jacobian(actor, rest)[:, 8:10])


def test_the_gymnasium_training_task_observes_the_history():
    env = gym.make("rl_vs_aqc/QuantizedPlant-v0", overrides=["algo.history=3", "train.p_bar=[0.3,0.3]"])
    obs, _ = env.reset(seed=1)
    assert env.observation_space.shape == (12,) and obs.shape == (12,)
    assert (obs[:8] == 0).all() and obs[10:].tolist() == [1.0, 0.0]  # before the start: zeros; at it: [x0, 1, 0]
    nxt, *_ = env.step(env.action_space.sample())
    assert nxt.shape == (12,) and (nxt[4:8] == obs[8:]).all()  # the frames move one place to the left


@pytest.mark.slow  # make test stays under 4 minutes; .ci/run runs the slow tests after it
def test_cli_history_training_evaluates_and_is_loaded_only_with_its_history(tmp_path):
    """``python train.py scenario=rl algo=td3 algo.history=2`` on a tiny budget: its actor reads 2
    frames of 4, its records carry the gain, and its entry evaluates only with the same history."""
    out, cache = tmp_path / "run", tmp_path / "policies"
    p = subprocess.run([sys.executable, "train.py", "scenario=rl", "algo=td3", "algo.history=2", "train.p_bar=[0,0.3]",
                        *TINY_TRAIN, "eval.horizon=40", "eval.trajectories=true", f"policy_cache={cache}",
                        f"hydra.run.dir={out}"], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr[-2000:]
    m = json.loads((out / "metrics.json").read_text())
    assert {r["controller"] for r in m["records"]} == {"td3"} and len(m["records"]) == 15
    meta = json.loads((next(d for d in cache.iterdir() if d.is_dir()) / "meta.json").read_text())
    assert meta["n"] == 8 and meta["fingerprint"]["algo"]["history"] == 2
    entry = cache / meta["key"]
    with pytest.raises(ConfigError, match="algo.history=2"):
        validate(compose_raw("scenario=rl", "algo=td3", f"policy={entry}"))
    cfg = validate(compose_raw("scenario=rl", "algo=td3", "algo.history=2", f"policy={entry}"))
    assert cfg.policy == str(entry)
