"""DDPG, TD3 and SAC updates on plain tensors: the same mathematics as TorchRL's ``DDPGLoss``,
``TD3Loss`` and ``SACLoss`` (TD(0) targets from the target networks, l2 value losses, the actor loss
through a detached critic, SAC's temperature loss), the Adam steps and ``SoftUpdate``, with none of
the per-call tensordict and vmap work (about 2.5 ms of a 4 ms stock DDPG update on these small
networks, 3 of 5 ms for TD3, 5 of 8 ms for SAC).

Each reads and writes the very parameter tensors of the loss module it is built from (online and
target), so checkpoints, the collector's policy and the stock path all see the same weights.
"""

from __future__ import annotations

import copy

import torch
from tensordict import TensorDictBase
from torch import nn
from torchrl.modules import TanhNormal
from torchrl.objectives import DDPGLoss, SACLoss, TD3Loss

from rl_vs_aqc.controllers.ddpg_nets import critic_forward


def _named(params: TensorDictBase) -> dict[str, torch.Tensor]:
    """``("module", "hidden", "weight")`` → ``"hidden.weight"``."""
    out = {}
    for key, val in params.items(include_nested=True, leaves_only=True):
        key = key if isinstance(key, tuple) else (key,)
        out[".".join(key[1:] if key[0] == "module" else key)] = val
    return out


def _view(module: nn.Module, tensors: dict[str, torch.Tensor]) -> nn.Module:
    """A copy of ``module`` whose parameters are the given tensors' storage, without grad."""
    view = copy.deepcopy(module)
    for name, p in view.named_parameters():
        p.requires_grad_(False)
        p.data = tensors[name].data
    return view


class FastDDPGUpdate:
    """``update(batch)`` = ``DDPGLoss(batch)``, one backward of both losses, both optimizers'
    steps and ``SoftUpdate(tau)``; returns the detached (loss_value, loss_actor)."""

    def __init__(self, loss: DDPGLoss, actor_opt: torch.optim.Optimizer, critic_opt: torch.optim.Optimizer,
                 gamma: float, tau: float, key: str = "observation"):
        self.actor = loss.actor_network.module
        self.critic = loss.value_network.module
        actor_p, critic_p = _named(loss.actor_network_params), _named(loss.value_network_params)
        t_actor, t_critic = _named(loss.target_actor_network_params), _named(loss.target_value_network_params)
        self.target_actor, self.target_critic = _view(self.actor, t_actor), _view(self.critic, t_critic)
        self.frozen_critic = _view(self.critic, critic_p)  # the online critic, detached
        self.online = list(actor_p.values()) + list(critic_p.values())
        self.target = [t_actor[k] for k in actor_p] + [t_critic[k] for k in critic_p]
        self.actor_opt, self.critic_opt = actor_opt, critic_opt
        self.gamma, self.tau, self.key = gamma, tau, key

    def update(self, batch: TensorDictBase) -> tuple[torch.Tensor, torch.Tensor]:
        s, a = batch[self.key], batch["action"]
        nxt = batch["next"]
        with torch.no_grad():
            s2 = nxt[self.key]
            q2 = self.target_critic(s2, self.target_actor(s2)).squeeze(-1)
            notdone = (~nxt["terminated"]).squeeze(-1).to(q2.dtype)
            y = nxt["reward"].squeeze(-1) + self.gamma * notdone * q2
        loss_value = (self.critic(s, a).squeeze(-1) - y).pow(2).mean()
        loss_actor = -self.frozen_critic(s, self.actor(s)).squeeze(-1).mean()
        self.actor_opt.zero_grad(set_to_none=True)
        self.critic_opt.zero_grad(set_to_none=True)
        (loss_value + loss_actor).backward()
        self.actor_opt.step()
        self.critic_opt.step()
        with torch.no_grad():
            torch._foreach_lerp_(self.target, self.online, self.tau)
        return loss_value.detach(), loss_actor.detach()


class FastTD3Update:
    """``update(batch, i)`` = ``TD3Loss.value_loss`` and the critics' Adam step; when i is a multiple
    of ``policy_delay`` also ``TD3Loss.actor_loss`` (the first critic), the actor's step and
    ``SoftUpdate(tau)`` of both targets. The smoothing noise is drawn first, as TD3Loss draws it,
    so both paths consume the same random numbers."""

    def __init__(self, loss: TD3Loss, actor_opt: torch.optim.Optimizer, critic_opt: torch.optim.Optimizer,
                 gamma: float, tau: float, policy_delay: int, key: str = "observation"):
        self.actor = loss.actor_network.module
        critic = loss.qvalue_network.module
        self.u_max, self.obs_scale = critic.u_max, critic.obs_scale
        actor_p = _named(loss.actor_network_params)
        self.critic_p, self.t_critic = _named(loss.qvalue_network_params), _named(loss.target_qvalue_network_params)
        t_actor = _named(loss.target_actor_network_params)
        self.target_actor = _view(self.actor, t_actor)
        self.online = list(actor_p.values()) + list(self.critic_p.values())
        self.target = [t_actor[k] for k in actor_p] + [self.t_critic[k] for k in self.critic_p]
        self.actor_opt, self.critic_opt = actor_opt, critic_opt
        self.gamma, self.tau, self.delay, self.key = gamma, tau, policy_delay, key
        self.noise, self.clip = loss.policy_noise, loss.noise_clip
        self.low, self.high = loss.min_action, loss.max_action

    def _q(self, p, x, u):
        S = p["out.weight"].shape[0]
        return critic_forward(p, x.expand(S, *x.shape), u.expand(S, *u.shape), self.u_max, self.obs_scale).squeeze(-1)

    def update(self, batch: TensorDictBase, i: int) -> dict[str, torch.Tensor]:
        s, a = batch[self.key], batch["action"]
        nxt = batch["next"]
        noise = (torch.randn_like(a) * self.noise).clamp(-self.clip, self.clip)
        with torch.no_grad():
            s2 = nxt[self.key]
            a2 = (self.target_actor(s2) + noise).clamp(self.low, self.high)
            q2 = self._q(self.t_critic, s2, a2).min(0)[0]
            notdone = (~nxt["terminated"]).squeeze(-1).to(q2.dtype)
            y = nxt["reward"].squeeze(-1) + self.gamma * notdone * q2
        loss_value = (self._q(self.critic_p, s, a) - y).pow(2).sum(0).mean()
        self.critic_opt.zero_grad(set_to_none=True)
        loss_value.backward()
        self.critic_opt.step()
        out = {"loss_value": loss_value.detach()}
        if i % self.delay == 0:
            first = {k: v[:1].detach() for k, v in self.critic_p.items()}
            loss_actor = -self._q(first, s, self.actor(s))[0].mean()
            self.actor_opt.zero_grad(set_to_none=True)
            loss_actor.backward()
            self.actor_opt.step()
            with torch.no_grad():
                torch._foreach_lerp_(self.target, self.online, self.tau)
            out["loss_actor"] = loss_actor.detach()
        return out


class FastSACUpdate:
    """``update(batch, i)`` = ``SACLoss`` (v2) forward — the critics' target from the current actor's
    next action and log-probability and the target critics (the smaller of r + γ(Q′ − α log π)),
    the critics' l2 loss summed over both, the actor loss α log π − min Q through the detached
    critics, the temperature loss −log α (log π + H̄) — one backward, one Adam step, ``SoftUpdate``
    of the target critics. The two reparametrized samples are drawn in SACLoss's order (next state,
    then state) from TorchRL's own ``TanhNormal``, so both paths consume the same random numbers."""

    def __init__(self, loss: SACLoss, head: nn.Module, opt: torch.optim.Optimizer, gamma: float, tau: float,
                 u_max: float, key: str = "observation"):
        critic = loss.qvalue_network.module
        self.head, self.opt, self.u_max, self.key = head, opt, u_max, key
        self.c_scale, self.obs_scale = critic.u_max, critic.obs_scale
        self.critic_p, self.t_critic = _named(loss.qvalue_network_params), _named(loss.target_qvalue_network_params)
        self.online = list(self.critic_p.values())
        self.target = [self.t_critic[k] for k in self.critic_p]
        self.log_alpha, self.target_entropy = loss.log_alpha, float(loss.target_entropy)
        self.gamma, self.tau = gamma, tau

    def _q(self, p, x, u):
        S = p["out.weight"].shape[0]
        return critic_forward(p, x.expand(S, *x.shape), u.expand(S, *u.shape), self.c_scale,
                              self.obs_scale).squeeze(-1)

    def _sample(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        loc, scale = self.head(x)
        return TanhNormal(loc, scale, low=-self.u_max, high=self.u_max).rsample_and_log_prob()

    def update(self, batch: TensorDictBase, i: int) -> dict[str, torch.Tensor]:
        s, a = batch[self.key], batch["action"]
        nxt = batch["next"]
        alpha = self.log_alpha.detach().exp()
        with torch.no_grad():
            s2 = nxt[self.key]
            a2, logp2 = self._sample(s2)
            v2 = (self._q(self.t_critic, s2, a2) - alpha * logp2).min(0)[0]
            notdone = (~nxt["terminated"]).squeeze(-1).to(v2.dtype)
            y = nxt["reward"].squeeze(-1) + self.gamma * notdone * v2
        loss_value = (self._q(self.critic_p, s, a) - y).pow(2).sum(0).mean()
        a_new, logp = self._sample(s)
        frozen = {k: v.detach() for k, v in self.critic_p.items()}
        loss_actor = (alpha * logp - self._q(frozen, s, a_new).min(0)[0]).mean()
        loss_alpha = (-self.log_alpha * (logp.detach() + self.target_entropy)).mean()
        self.opt.zero_grad(set_to_none=True)
        (loss_actor + loss_value + loss_alpha).backward()
        self.opt.step()
        with torch.no_grad():
            torch._foreach_lerp_(self.target, self.online, self.tau)
        return {"loss_value": loss_value.detach(), "loss_actor": loss_actor.detach(),
                "loss_alpha": loss_alpha.detach(), "alpha": alpha}
