"""What every algorithm hands the training loop (:class:`Agent`), and the parts they share."""

from __future__ import annotations

import copy
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from tensordict.nn import TensorDictModuleBase
from torch import nn
from torchrl.envs import EnvBase
from torchrl.modules import ValueOperator
from torchrl.objectives import LossModule

from rl_vs_aqc.config import RunConfig
from rl_vs_aqc.controllers.networks import Actor, Critic
from rl_vs_aqc.envs.transforms import LEARNER_OBS
from rl_vs_aqc.training.stacked import named


@dataclass
class Agent:
    """One member's TorchRL modules, as the loop sees them.

    ``policy``: what the collector runs (the actor with its exploration). ``loss``: the algorithm's
    TorchRL loss over the member's networks: it holds the online and target parameters (which the
    stacked update trains, :mod:`rl_vs_aqc.training.stacked`) and is the oracle the update is
    tested against. ``actor()``: the noise-free policy as the paper's :class:`Actor` (what is
    evaluated, kept and cached). ``state``: what a checkpoint holds of the member besides its
    buffer, its progress and the stacked update (the exploration's schedule). ``step_noise(frames)``
    advances the exploration schedule; ``noise_scale()`` is its current scale in action units.
    ``target_actor()``: the target actor (Polyak average) as an :class:`Actor`, for algorithms that
    keep one (``train.eval_target`` evaluates it as a candidate too); ``average``: a module that
    holds such an average outside the loss (SAC's). ``encoder``/``target_encoder``: a recurrent
    learner's LSTM memory and its average (:mod:`rl_vs_aqc.training.algorithms.sac_recurrent`).
    """

    policy: TensorDictModuleBase
    loss: LossModule
    actor: Callable[[], Actor]
    state: dict[str, Any] = field(default_factory=dict)
    step_noise: Callable[[int], None] = lambda frames: None
    noise_scale: Callable[[], float] = lambda: float("nan")
    target_actor: Callable[[], Actor] | None = None
    average: nn.Module | None = None
    encoder: nn.LSTM | None = None         # a recurrent learner's memory (``algo.recurrent``) ...
    target_encoder: nn.LSTM | None = None  # ... and its Polyak average, the target critics' memory


def target_actor(loss: LossModule, actor: Actor) -> Callable[[], Actor]:
    """A copy of ``actor`` with the loss's target-actor weights (``target_actor_network_params``)."""
    def make() -> Actor:
        out = copy.deepcopy(actor)
        out.load_state_dict({k: v.detach() for k, v in named(loss.target_actor_network_params).items()})
        return out
    return make


def obs_key(cfg: RunConfig) -> str:
    """The learner's observation: x(k), or ``"learner_obs"`` with ``train.observe_ack`` or ``algo.history``."""
    return LEARNER_OBS if cfg.learner_frames else "observation"


def dims(cfg: RunConfig, env: EnvBase) -> tuple[int, int]:
    """(observation size, action size) of the learner on ``env``."""
    return env.observation_spec[obs_key(cfg)].shape[-1], env.action_spec.shape[-1]


def last_init(cfg: RunConfig) -> float:
    """The range ±init of the actor's last layer: ``train.last_init``, or 0 for a residual learner, so
    its correction π starts at exactly 0 and the untrained loop is its prior's (``algo.residual``)."""
    return 0.0 if cfg.algo.residual else cfg.train.last_init


def make_critic(cfg: RunConfig, n: int, m: int, key: str | None = None, obs_scale: float | None = None
                ) -> ValueOperator:
    """The paper's critic (eq:critic) as Q(observation, action), on ``cfg.device`` (its weights
    drawn on the CPU, so every device starts from the same ones); ``key``: its input, the learner's
    observation by default, scaled by ``obs_scale`` (``train.obs_scale`` by default)."""
    h = cfg.algo.hidden
    scale = cfg.train.obs_scale if obs_scale is None else obs_scale
    critic = Critic(n, m, state_hidden=2 * h, common=h, u_max=cfg.action_bound, obs_scale=scale)
    critic = critic.to(cfg.device)
    return ValueOperator(critic, in_keys=[key or obs_key(cfg), "action"])


def make_actor(cfg: RunConfig, n: int, m: int) -> Actor:
    """The paper's actor (eq:actor), on ``cfg.device`` (drawn on the CPU, like the critic)."""
    return Actor(n, m, hidden=cfg.algo.hidden, u_max=cfg.action_bound, obs_scale=cfg.train.obs_scale,
                 last_init=last_init(cfg)).to(cfg.device)
