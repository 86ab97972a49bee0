"""The plant as Gymnasium envs, for any RL library (Stable-Baselines3, CleanRL, your own).

``import rl_vs_aqc.gymnasium_tasks`` registers two tasks, each the very TorchRL env this framework uses, for one
plant, configured by Hydra ``overrides`` as on the command line (``overrides=["train.T_h=50"]``):

- ``rl_vs_aqc/QuantizedPlant-v0``, the **training task** (:class:`TrainingTask`): the env our
  learners train on (:func:`rl_vs_aqc.envs.build.make_train_env`, SPEC §4): the nominal plant in
  float32 behind the quantizer with Alg. 2's trajectory rule, the controller on from k = 0 (the first
  action acts), x0 uniform in the training box [x0_low, x0_high]ⁿ, reward eq:reward
  (1/(‖x(k+1)‖ + ψ), −100 past ``train.T_h``), terminated when ‖x(k+1)‖ > ``train.T_h`` and truncated
  after ``train.episode_len`` steps. ``train.alpha2``, ``train.p_bar`` and ``train.observe_ack`` give
  the randomized training distributions and the ack observation, as in training; ``reset`` returns
  the episode's drawn α2, t_d and p̄ in ``info``.
- ``rl_vs_aqc/QuantizedPlantEval-v0``, the **evaluation task** (:class:`EvaluationTask`): the env
  every controller is evaluated on (:func:`rl_vs_aqc.envs.build.make_env`): float64, the controller
  on from ``controller.k_on`` (1: u(0) is not applied), terminated only when the plant diverges
  (‖x‖ ≥ ``eval.x_div`` or non-finite), truncated at ``eval.horizon``, with the loss ``p_bar``, the
  switch to A_w(``alpha2``) at ``t_d`` and the reward of eq:reward (not used by the verdicts);
  ``…EvalLoss-v0`` (p̄ = 0.3), ``…EvalSwitch-v0`` (α2 = 2 at t_d = 10) and ``…EvalLossSwitch-v0``
  (both) are its variants.

Observations are the true state x(k) (a learner's scaling belongs to the learner), or
[x, η(k−1), (ηv)(k−1)] with ``train.observe_ack``, or the last k of those, oldest first, with
``algo.history`` = k; the action is the commanded input u(k) in [−u_max, u_max], or with
``algo.residual=aqc`` the correction π(k) in ±``algo.residual_bound`` that the env adds to AQC's
command, AQC adapting in the loop (:class:`rl_vs_aqc.envs.residual.ResidualPrior`).
``reset(seed=…)`` seeds the x0 draws and the channel; ``reset(options={"x0": […]})`` sets the
initial state. A task runs on the CPU whatever ``device`` says (one plant a step).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

import gymnasium as gym
import numpy as np
import torch
from gymnasium import spaces
from torchrl.envs.utils import step_mdp

from rl_vs_aqc.config.compose import compose_config
from rl_vs_aqc.envs.build import DTYPE, make_design, make_env, make_plants, make_train_env, nominal_design
from rl_vs_aqc.envs.transforms import LEARNER_OBS, EpisodeConditions
from rl_vs_aqc.evaluation.grid import make_grid
from rl_vs_aqc.training.prior import residual_prior

LEARNER = "ddpg"  # the evaluation env's controller kind for an outside learner: bounded action, quantized


class _PlantTask(gym.Env):
    """What both tasks share: the config, the spaces and a step of the TorchRL env for one plant."""

    metadata = {"render_modes": []}
    dtype: torch.dtype = DTYPE

    def __init__(self, overrides: Sequence[str]):
        cfg, _ = compose_config(list(overrides))
        self.cfg = dataclasses.replace(cfg, device="cpu")  # one plant, NumPy in and out: the CPU's work
        n, m = len(self.cfg.x0[0]), 1
        frames = self.cfg.learner_frames
        self.key = LEARNER_OBS if frames else "observation"
        width = frames * (n + 1 + m) if frames else n
        np_dtype = np.float32 if self.dtype == torch.float32 else np.float64
        self.observation_space = spaces.Box(-np.inf, np.inf, (width,), np_dtype)
        self.action_space = spaces.Box(-self.cfg.action_bound, self.cfg.action_bound, (m,), np.float64)
        self._env = self._td = None

    def _obs(self, td) -> np.ndarray:
        return td[self.key][0].numpy().astype(self.observation_space.dtype)

    def step(self, action):
        td = self._td
        td["action"] = torch.as_tensor(np.asarray(action, dtype=np.float64).reshape(1, -1), dtype=self.dtype)
        td = self._env.step(td)
        nxt = td["next"]
        info = {k: float(nxt[k][0].reshape(-1)[0]) for k in ("v", "applied", "m2")}
        info["eta"] = bool(nxt["ack"][0].reshape(-1)[0]) if "ack" in nxt.keys() else True
        terminated = bool(nxt["terminated"][0, 0])
        truncated = bool(nxt["truncated"][0, 0]) and not terminated
        self._td = step_mdp(td)
        return self._obs(nxt), float(nxt["reward"][0, 0]), terminated, truncated, info


class TrainingTask(_PlantTask):
    """The learners' training env for one plant (see the module docstring); ``episode_len`` sets
    ``train.episode_len``."""

    dtype = torch.float32

    def __init__(self, episode_len: int | None = None, overrides: Sequence[str] = ()):
        over = list(overrides) + ([f"train.episode_len={episode_len}"] if episode_len is not None else [])
        super().__init__(over)
        self.cfg = dataclasses.replace(self.cfg, train=dataclasses.replace(self.cfg.train, n_envs=1))
        self._design = nominal_design(self.cfg)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        if self._env is None or seed is not None:  # a fresh env: its generator and channel from the seed
            s = int(self.np_random.integers(0, 2**31 - 1))
            self._env = make_train_env(dataclasses.replace(self.cfg, seed=s), self._design,
                                       prior=residual_prior(self.cfg, self._design))
        x0 = (options or {}).get("x0")
        base = self._env.base_env
        if x0 is not None:  # this episode from x0 instead of a draw from the training box
            base.x0 = torch.tensor([x0], dtype=self.dtype)
        try:
            self._td = self._env.reset()
        finally:
            base.x0 = None
        cond = [tr for tr in self._env.transform if isinstance(tr, EpisodeConditions)]
        info = {"alpha2": self.cfg.plant.alpha1, "t_d": None, "p_bar": 0.0}
        if cond and cond[0].switch is not None:
            info.update(alpha2=float(cond[0].alpha2[0]), t_d=int(cond[0].t_d[0]))
        if cond and cond[0].loss is not None:
            info["p_bar"] = float(cond[0].p_bar[0])
        return self._obs(self._td), info


class EvaluationTask(_PlantTask):
    """The evaluation env for one plant (see the module docstring): loss ``p_bar``, the switch to
    A_w(``alpha2``) at ``t_d`` (none within the horizon by default), ``horizon`` steps."""

    def __init__(self, p_bar: float = 0.0, alpha2: float | None = None, t_d: int | None = None,
                 horizon: int | None = None, overrides: Sequence[str] = ()):
        super().__init__(list(overrides) + ([f"eval.horizon={horizon}"] if horizon is not None else []))
        self.p_bar = float(p_bar)
        self.alpha2 = self.cfg.plant.alpha1 if alpha2 is None else float(alpha2)
        self.t_d = self.cfg.eval.horizon + 1 if t_d is None else int(t_d)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        t = self.cfg.train
        n = len(self.cfg.x0[0])
        x0 = (options or {}).get("x0")
        if x0 is None:
            x0 = self.np_random.uniform(t.x0_low, t.x0_high, n).tolist()
        stream = int(self.np_random.integers(0, 2**31 - 1)) if self.p_bar > 0 else 0
        grid = make_grid([self.alpha2], [self.p_bar], [self.t_d], [[float(v) for v in x0]], 1, dtype=DTYPE)
        grid = dataclasses.replace(grid, seed=torch.tensor([stream]))  # the episode's channel stream
        plants = make_plants(self.cfg, grid)
        design = make_design(self.cfg, plants)
        self._env = make_env(self.cfg, grid, plants, design, LEARNER, prior=residual_prior(self.cfg, design))
        self._td = self._env.reset()
        return self._obs(self._td), {"channel_stream": stream}


TASKS = {"QuantizedPlant-v0": (TrainingTask, {}),
         "QuantizedPlantEval-v0": (EvaluationTask, {}),
         "QuantizedPlantEvalLoss-v0": (EvaluationTask, {"p_bar": 0.3}),
         "QuantizedPlantEvalSwitch-v0": (EvaluationTask, {"alpha2": 2.0, "t_d": 10}),
         "QuantizedPlantEvalLossSwitch-v0": (EvaluationTask, {"p_bar": 0.3, "alpha2": 2.0, "t_d": 10})}
for _name, (_cls, _kwargs) in TASKS.items():
    if f"rl_vs_aqc/{_name}" not in gym.registry:
        gym.register(f"rl_vs_aqc/{_name}", entry_point=_cls, kwargs=_kwargs)
