"""The Gymnasium env: passes Gymnasium's checker, and gives the TorchRL evaluation env's states,
rewards and flags step for step under the same commands, loss and switch included."""

import warnings

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium.utils.env_checker import check_env
from helpers import ROOT

import rl_vs_aqc
import rl_vs_aqc.gym  # noqa: F401  (registers the envs)
from rl_vs_aqc.api import compose_config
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


def test_sb3_example_and_policy_adapter(tmp_path):
    """examples/sb3_td3.py on a small budget trains SB3's TD3 on the Gymnasium plant and evaluates it
    beside AQC; ``policy=sb3:PATH`` puts the saved agent into a run as controller "sb3", with the same
    records as the Python call; a missing or foreign file is refused in one line."""
    pytest.importorskip("stable_baselines3")
    import runpy

    from rl_vs_aqc.app import evaluate as evaluate_grid
    from rl_vs_aqc.config import ConfigError
    from rl_vs_aqc.sb3 import algorithm, load

    example = runpy.run_path(str(ROOT / "examples" / "sb3_td3.py"))
    out = tmp_path / "td3.zip"
    stable = example["main"](["--steps", "300", "--out", str(out), "alpha2=[1.5]", "t_d=[10]"])
    assert set(stable) == {"aqc", "sb3_td3"} and stable["aqc"] == 3
    assert algorithm(out) == "td3"
    cfg, _ = compose_config([f"policy=sb3:{tmp_path / 'td3'}", "scenario.controllers=[aqc]", "t_d=[10]"])
    assert cfg.sb3 == str(out) and cfg.policy is None  # PATH without .zip, as SB3's save names it
    recs = evaluate_grid(cfg, progress_bar=False).records
    mine = [r for r in recs if r["controller"] == "sb3"]
    again = rl_vs_aqc.evaluate(["t_d=[10]"], policy=load(out), name="sb3", controllers=[])
    assert len(mine) == 3 and [r["iae"] for r in mine] == [r["iae"] for r in again]
    with pytest.raises(ConfigError, match="names no file"):
        compose_config([f"policy=sb3:{tmp_path / 'nope.zip'}"])
    (tmp_path / "junk.zip").write_text("not a zip")
    with pytest.raises(ConfigError, match="not a Stable-Baselines3 model"):
        compose_config([f"policy=sb3:{tmp_path / 'junk.zip'}"])
