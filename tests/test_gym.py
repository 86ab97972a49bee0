"""The Gymnasium env: passes Gymnasium's checker, and gives the TorchRL evaluation env's states,
rewards and flags step for step under the same commands, loss and switch included."""

import warnings

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium.utils.env_checker import check_env

import rl_vs_aqc.gym  # noqa: F401  (registers the envs)
from rl_vs_aqc.envs.build import DTYPE, make_design, make_env, make_plants
from rl_vs_aqc.evaluation.grid import make_grid


@pytest.mark.parametrize("name", sorted(rl_vs_aqc.gym.VARIANTS))
def test_each_variant_passes_the_checker(name):
    env = gym.make(f"rl_vs_aqc/{name}")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # its advice on unbounded observation boxes
        check_env(env.unwrapped)
    obs, _ = env.reset(seed=0)
    assert obs.dtype == np.float64 and obs.shape == (2,)


def test_steps_equal_the_torchrl_env_under_the_same_commands():
    env = gym.make("rl_vs_aqc/QuantizedPlantLossSwitch-v0", horizon=40).unwrapped
    obs, info = env.reset(seed=11, options={"x0": [1.0, -1.0]})
    assert obs.tolist() == [1.0, -1.0]
    cfg, stream = env.cfg, info["channel_stream"]
    grid = make_grid([2.0], [0.3], [10], [[1.0, -1.0]], 1, dtype=DTYPE)
    grid = type(grid)(**{**grid.__dict__, "seed": torch.tensor([stream])})
    plants = make_plants(cfg, grid)
    ref = make_env(cfg, grid, plants, make_design(cfg, plants), "gym")
    td = ref.reset()
    rng = np.random.default_rng(0)
    lost = 0
    for k in range(40):
        u = rng.uniform(-3, 3, 1)
        obs, reward, terminated, truncated, info = env.step(u)
        td["action"] = torch.tensor([u], dtype=DTYPE)
        td = ref.step(td)
        nxt = td["next"]
        assert obs.tolist() == nxt["observation"][0].tolist(), k  # bit for bit
        assert reward == float(nxt["reward"][0, 0]) and terminated == bool(nxt["terminated"][0, 0])
        assert info["eta"] == bool(nxt["ack"][0, 0])
        lost += not info["eta"]
        td = ref._step_mdp(td)
        if terminated:
            break
    assert lost > 0 and (terminated or truncated)  # the channel lost packets; the episode ended
    # the same seed gives the same episode: x0 draw and channel stream
    a, ia = env.reset(seed=5)
    b, ib = env.reset(seed=5)
    assert a.tolist() == b.tolist() and ia == ib and env.reset(seed=6)[1] != ia
