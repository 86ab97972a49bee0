"""TD3 (Fujimoto, van Hoof & Meger 2018): the paper's actor and its critic twice; the target is the
smaller of the two target critics at the target actor's smoothed action
ã′ = clip(μ′(x′) + clip(ε, ±c), ±u_max), ε ~ N(0, σ̃²), with TD(0) on ``("next", "terminated")``;
the critics learn every update, the actor (through the first critic) and all targets every
``algo.policy_delay``; Gaussian exploration (``AdditiveGaussianModule``, clipped to the bound).

:func:`build` makes one member's TorchRL modules (``TD3Loss`` with ``num_qvalue_nets=2`` holds its
networks); :class:`Update` is the update of S ≥ 1 members at once, stacked."""

from __future__ import annotations

from dataclasses import dataclass

import torch
from tensordict.nn import TensorDictModule, TensorDictSequential
from torch import Tensor
from torchrl.envs import EnvBase
from torchrl.modules import AdditiveGaussianModule
from torchrl.objectives import SoftUpdate, TD3Loss, ValueEstimators

from rl_vs_aqc.config import AlgoConfig, ConfigError, RunConfig
from rl_vs_aqc.training.algorithms import ddpg
from rl_vs_aqc.training.algorithms.base import Agent, dims, make_actor, make_critic, obs_key, target_actor
from rl_vs_aqc.training.stacked import Batch, Stream, td0_target, twin_q


@dataclass(frozen=True)
class TD3Config(AlgoConfig):
    """TD3's settings (noise in action units; their values in conf/algo/td3.yaml)."""

    policy_delay: int      # critic updates per actor (and target) update
    expl_sigma: float      # std of the Gaussian exploration noise
    policy_noise: float    # std of the target-policy smoothing noise
    noise_clip: float      # its clip

    def check(self) -> None:
        super().check()
        if self.policy_delay < 1:
            raise ConfigError("algo.policy_delay", self.policy_delay, "must be an integer ≥ 1")
        for key in ("expl_sigma", "policy_noise", "noise_clip"):
            if getattr(self, key) < 0:
                raise ConfigError(f"algo.{key}", getattr(self, key), "must be ≥ 0")


def build(cfg: RunConfig, env: EnvBase) -> Agent:
    t, a = cfg.train, cfg.algo
    assert isinstance(a, TD3Config)
    n, m = dims(cfg, env)
    actor = TensorDictModule(make_actor(cfg, n, m), in_keys=[obs_key(cfg)], out_keys=["action"])
    # its buffers stay on the CPU, where it draws its noise (then moved to the action's device)
    noise = AdditiveGaussianModule(spec=env.action_spec.clone(), sigma_init=1.0, sigma_end=1.0,
                                   annealing_num_steps=1, std=a.expl_sigma, safe=True)
    loss = TD3Loss(actor, make_critic(cfg, n, m), bounds=(-cfg.action_bound, cfg.action_bound), num_qvalue_nets=2,
                   policy_noise=a.policy_noise, noise_clip=a.noise_clip, loss_function="l2",
                   delay_actor=True, delay_qvalue=True)
    loss.make_value_estimator(ValueEstimators.TD0, gamma=t.gamma)
    SoftUpdate(loss, tau=t.tau)  # tells the loss its targets are updated: by Update.soft_update, stacked
    exploration = TensorDictSequential(actor, noise)
    return Agent(policy=exploration, loss=loss, actor=lambda: actor.module,
                 target_actor=target_actor(loss, actor.module), state={"exploration": exploration},
                 noise_scale=lambda: float(noise.sigma) * a.expl_sigma)


class Update(ddpg.Update):
    """One TD3 update of every member: ``TD3Loss.value_loss`` and the critics' Adam step; every
    ``policy_delay`` updates also ``TD3Loss.actor_loss``, the actor's step and ``SoftUpdate(τ)`` of
    all targets. Each member's smoothing noise is drawn first, on its own stream, as TD3Loss draws it."""

    critic = "qvalue"  # both critics stacked per member: (S, 2, ...)

    def __init__(self, agents: list[Agent], cfg: RunConfig):
        super().__init__(agents, cfg)
        self.delay, self.noise, self.clip = cfg.algo.policy_delay, cfg.algo.policy_noise, cfg.algo.noise_clip
        self._value_loss, self._actor_loss = self.compiled(self.value_loss), self.compiled(self.actor_loss)

    def _q(self, p: dict[str, Tensor], x: Tensor, u: Tensor) -> Tensor:
        return twin_q(p, x, u, self.u_max, self.obs_scale)

    def value_loss(self, batch: Batch, noise: Tensor) -> Tensor:
        """Every member's critic loss (S,) with its smoothing noise (S, B, m), differentiable."""
        s, a, st = batch["observation"], batch["action"], self.stacks
        with torch.no_grad():
            s2 = batch["next_observation"]
            a2 = (self.mu(st["t_actor"].stacked, s2) + noise).clamp(-self.u_max, self.u_max)
            y = td0_target(batch, self.gamma, self._q(st["t_critic"].stacked, s2, a2).min(1)[0])
        return (self._q(st["critic"].stacked, s, a) - y.unsqueeze(1)).pow(2).sum(1).mean(-1)

    def actor_loss(self, s: Tensor) -> Tensor:
        """Every member's actor loss (S,) through its first critic as it is now, differentiable."""
        st = self.stacks
        first = {k: v[:, :1].detach() for k, v in st["critic"].stacked.items()}
        return -self._q(first, s, self.mu(st["actor"].stacked, s))[:, 0].mean(-1)

    def update(self, batch: Batch, i: int, streams: list[Stream]) -> dict[str, Tensor]:
        a = batch["action"]
        noise = torch.stack([mb.run(lambda: (torch.randn(a.shape[1:], dtype=a.dtype) * self.noise).clamp(
            -self.clip, self.clip)) for mb in streams]).to(a.device)  # drawn on the CPU streams
        loss_value = self._value_loss(batch, noise)
        self.critic_opt.zero_grad()
        loss_value.sum().backward()
        self.critic_opt.step()
        out = {"loss_value": loss_value.detach()}
        if i % self.delay == 0:
            loss_actor = self._actor_loss(batch["observation"])  # after the critics' step
            self.actor_opt.zero_grad()
            loss_actor.sum().backward()
            self.actor_opt.step()
            self.soft_update(self.tau)
            out["loss_actor"] = loss_actor.detach()
        return out
