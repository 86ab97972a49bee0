"""The plant as a Gymnasium env, for any RL library (Stable-Baselines3, CleanRL, your own).

``import rl_vs_aqc.gym`` registers

- ``rl_vs_aqc/QuantizedPlant-v0``: the nominal plant (α2 = α1, η ≡ 1), the paper's training task;
- ``rl_vs_aqc/QuantizedPlantLoss-v0``: the lossy channel (p̄ = 0.3);
- ``rl_vs_aqc/QuantizedPlantSwitch-v0``: the switch A → A_w(α2 = 2) at t_d = 10;
- ``rl_vs_aqc/QuantizedPlantLossSwitch-v0``: both,

each the very TorchRL env of the evaluation (:func:`rl_vs_aqc.envs.build.make_env`: the logarithmic
quantizer with Alg. 2's trajectory rule, the channel, the switch), for one plant. Keyword
arguments (``p_bar``, ``alpha2``, ``t_d``, ``horizon``) or Hydra ``overrides`` (as on the command
line: ``overrides=["quantizer.m_phi=20"]``) configure it. Observations are the true state x(k) in
float64 (a learner's scaling belongs to the learner); the action is the commanded input u(k) in
[−u_max, u_max]; the reward is eq:reward (1/(‖x(k+1)‖ + ψ), −100 past T_h); an episode terminates
when the plant diverges (‖x‖ ≥ x_div or non-finite) and is truncated at the horizon.
``reset(seed=…)`` seeds the channel stream and the x0 draw (uniform in [x0_low, x0_high]ⁿ, the
training box); ``reset(options={"x0": [...]})`` sets the initial state.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

import gymnasium as gym
import numpy as np
import torch
from gymnasium import spaces

from rl_vs_aqc.envs.build import DTYPE, make_design, make_env, make_plants
from rl_vs_aqc.evaluation.grid import make_grid

CONTROLLER = "gym"  # the evaluation env of a quantized controller that is not AQC's


class QuantizedPlantGym(gym.Env):
    metadata = {"render_modes": []}

    def __init__(self, p_bar: float = 0.0, alpha2: float | None = None, t_d: int | None = None,
                 horizon: int | None = None, overrides: Sequence[str] = ()):
        from rl_vs_aqc.api import compose_config

        over = list(overrides)
        if horizon is not None:
            over.append(f"eval.horizon={horizon}")
        self.cfg, _ = compose_config(over)
        self.p_bar = float(p_bar)
        self.alpha2 = self.cfg.plant.alpha1 if alpha2 is None else float(alpha2)
        self.t_d = self.cfg.eval.horizon + 1 if t_d is None else int(t_d)  # no switch within the horizon
        n, m = len(self.cfg.x0[0]), 1
        t = self.cfg.train
        self.observation_space = spaces.Box(-np.inf, np.inf, (n,), np.float64)
        self.action_space = spaces.Box(-t.u_max, t.u_max, (m,), np.float64)
        self._env = self._td = None

    def _build(self, x0: list[float], stream: int) -> None:
        grid = make_grid([self.alpha2], [self.p_bar], [self.t_d], [x0], 1, dtype=DTYPE)
        grid = dataclasses.replace(grid, seed=torch.tensor([stream]))  # the episode's channel stream
        plants = make_plants(self.cfg, grid)
        self._env = make_env(self.cfg, grid, plants, make_design(self.cfg, plants), CONTROLLER)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        t = self.cfg.train
        n = self.observation_space.shape[0]
        x0 = (options or {}).get("x0")
        if x0 is None:
            x0 = self.np_random.uniform(t.x0_low, t.x0_high, n).tolist()
        stream = int(self.np_random.integers(0, 2**31 - 1)) if self.p_bar > 0 else 0
        self._build([float(v) for v in x0], stream)
        self._td = self._env.reset()
        return self._obs(self._td), {"channel_stream": stream}

    @staticmethod
    def _obs(td) -> np.ndarray:
        return td["observation"][0].numpy().astype(np.float64)

    def step(self, action):
        td = self._td
        td["action"] = torch.as_tensor(np.asarray(action, dtype=np.float64).reshape(1, -1))
        td = self._env.step(td)
        nxt = td["next"]
        info = {k: float(nxt[k][0].reshape(-1)[0]) for k in ("v", "applied", "m2")}
        info["eta"] = bool(nxt["ack"][0].reshape(-1)[0]) if "ack" in nxt.keys() else True
        self._td = self._env._step_mdp(td)
        return (self._obs(nxt), float(nxt["reward"][0, 0]), bool(nxt["terminated"][0, 0]),
                bool(nxt["truncated"][0, 0]) and not bool(nxt["terminated"][0, 0]), info)


VARIANTS = {"QuantizedPlant-v0": {}, "QuantizedPlantLoss-v0": {"p_bar": 0.3},
            "QuantizedPlantSwitch-v0": {"alpha2": 2.0, "t_d": 10},
            "QuantizedPlantLossSwitch-v0": {"p_bar": 0.3, "alpha2": 2.0, "t_d": 10}}
for _name, _kwargs in VARIANTS.items():
    if f"rl_vs_aqc/{_name}" not in gym.registry:
        gym.register(f"rl_vs_aqc/{_name}", entry_point=QuantizedPlantGym, kwargs=_kwargs)
