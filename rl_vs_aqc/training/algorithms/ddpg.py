"""DDPG (SPEC §4, Alg. 2), the paper's learner: the paper's actor (eq:actor) and critic
(eq:critic), Ornstein–Uhlenbeck exploration reset at episode starts (``InitTracker``), TD(0)
targets y = r + γ (1 − terminated) Q′(x′, μ′(x′)) (divergence terminates, the horizon truncates),
the l2 critic loss, the actor loss −Q(x, μ(x)) through the critic, two Adam optimizers and the soft
update θ′ ← (1 − τ) θ′ + τ θ of both targets.

:func:`build` makes one member's TorchRL modules (``DDPGLoss`` holds its online and target
networks); :class:`Update` is the update of S ≥ 1 such members at once, stacked."""

from __future__ import annotations

from dataclasses import dataclass

import torch
from tensordict.nn import TensorDictModule, TensorDictSequential
from torch import Tensor
from torchrl.envs import EnvBase
from torchrl.modules import OrnsteinUhlenbeckProcessModule
from torchrl.objectives import DDPGLoss, SoftUpdate, ValueEstimators

from rl_vs_aqc.config import AlgoConfig, RunConfig
from rl_vs_aqc.controllers.networks import actor_forward, critic_forward, critic_head, critic_state_path
from rl_vs_aqc.training.algorithms.base import Agent, dims, make_actor, make_critic, obs_key, target_actor
from rl_vs_aqc.training.stacked import Batch, StackedUpdate, Stream, named, td0_target


@dataclass(frozen=True)
class DDPGConfig(AlgoConfig):
    """DDPG's settings: those of every learner; its exploration and update read the ``train`` group."""


def build(cfg: RunConfig, env: EnvBase) -> Agent:
    """One member: actor, critic, OU exploration (θ, σ in action units, dt = t_s = 1; its scale
    decaying linearly to ``noise_end`` over ``noise_decay_frames``, constant when 0; drawn on
    ``cfg.device``) and ``DDPGLoss``."""
    t, key = cfg.train, obs_key(cfg)
    n, m = dims(cfg, env)
    actor = TensorDictModule(make_actor(cfg, n, m), in_keys=[key], out_keys=["action"])
    ou = OrnsteinUhlenbeckProcessModule(
        spec=env.action_spec.clone(), theta=t.noise_theta, sigma=t.noise_sigma, dt=1.0,
        eps_init=1.0, eps_end=t.noise_end if t.noise_decay_frames else 1.0,
        annealing_num_steps=max(t.noise_decay_frames, 1), device=cfg.device)
    exploration = TensorDictSequential(actor, ou)
    loss = DDPGLoss(actor, make_critic(cfg, n, m), loss_function="l2", delay_actor=True, delay_value=True)
    loss.make_value_estimator(ValueEstimators.TD0, gamma=t.gamma)
    SoftUpdate(loss, tau=t.tau)  # tells the loss its targets are updated: by Update.soft_update, stacked
    return Agent(policy=exploration, loss=loss, actor=lambda: actor.module,
                 target_actor=target_actor(loss, actor.module), state={"exploration": exploration},
                 step_noise=lambda frames: ou.step(frames) if t.noise_decay_frames else None,
                 noise_scale=lambda: float(ou.eps) * t.noise_sigma)


class Update(StackedUpdate):
    """One DDPG update of every member: ``DDPGLoss``'s losses, one backward of both, both Adam
    steps and ``SoftUpdate(τ)``, batched over the member axis."""

    critic = "value"  # the loss's critic parameters: <critic>_network_params, target_<critic>_network_params

    def __init__(self, agents: list[Agent], cfg: RunConfig):
        t = cfg.train
        super().__init__(agents, t.compile)
        self.actor_opt = self.adam([(self.stacks["actor"].tensors(), t.lr_actor)])
        self.critic_opt = self.adam([(self.stacks["critic"].tensors(), t.lr_critic)])
        self.opts = [self.actor_opt, self.critic_opt]
        self.follow(("actor", "t_actor"), ("critic", "t_critic"))
        self.gamma, self.tau, self.u_max, self.obs_scale = t.gamma, t.tau, cfg.action_bound, t.obs_scale
        self._losses = self.compiled(self.losses)

    def parts(self, agent: Agent) -> dict[str, dict[str, Tensor]]:
        loss, c = agent.loss, self.critic
        return {"actor": named(loss.actor_network_params), "critic": named(getattr(loss, f"{c}_network_params")),
                "t_actor": named(loss.target_actor_network_params),
                "t_critic": named(getattr(loss, f"target_{c}_network_params"))}

    def mu(self, p: dict[str, Tensor], x: Tensor) -> Tensor:
        return actor_forward(p, x, self.u_max, self.obs_scale)

    def losses(self, batch: Batch) -> tuple[Tensor, Tensor]:
        """Every member's critic and actor losses (S,), differentiable."""
        s, a, st = batch["observation"], batch["action"], self.stacks
        with torch.no_grad():
            s2 = batch["next_observation"]
            y = td0_target(batch, self.gamma, self._q(st["t_critic"].stacked, s2, self.mu(st["t_actor"].stacked, s2)))
        critic = st["critic"].stacked
        path = critic_state_path(critic, s, self.obs_scale)  # Q(s, a) and Q(s, μ(s)): one state path
        loss_value = (self._head(critic, path, a) - y).pow(2).mean(-1)
        frozen = {k: v.detach() for k, v in critic.items()}
        loss_actor = -self._head(frozen, path.detach(), self.mu(st["actor"].stacked, s)).mean(-1)
        return loss_value, loss_actor

    def update(self, batch: Batch, i: int, streams: list[Stream]) -> dict[str, Tensor]:
        loss_value, loss_actor = self._losses(batch)
        self.actor_opt.zero_grad()
        self.critic_opt.zero_grad()
        (loss_value.sum() + loss_actor.sum()).backward()
        self.actor_opt.step()
        self.critic_opt.step()
        self.soft_update(self.tau)
        return {"loss_value": loss_value.detach(), "loss_actor": loss_actor.detach()}

    def _q(self, p: dict[str, Tensor], x: Tensor, u: Tensor) -> Tensor:
        return critic_forward(p, x, u, self.u_max, self.obs_scale).squeeze(-1)

    def _head(self, p: dict[str, Tensor], path: Tensor, u: Tensor) -> Tensor:
        return critic_head(p, path, u, self.u_max).squeeze(-1)
