"""DDPG and TD3 updates on plain tensors: the same mathematics as TorchRL's ``DDPGLoss`` and
``TD3Loss`` (TD(0) targets from the target networks, l2 value loss, actor loss −Q(s, μ(s)) through a
detached critic), the Adam steps and ``SoftUpdate``, with none of the per-call tensordict work
(about 2.5 ms of a 4 ms stock DDPG update on these small networks, 3 of 5 ms for TD3).

Each reads and writes the very parameter tensors of the loss module it is built from (online and
target), so checkpoints, the collector's policy and the stock path all see the same weights.
"""

from __future__ import annotations

import copy

import torch
from tensordict import TensorDictBase
from torch import nn
from torchrl.objectives import DDPGLoss, TD3Loss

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
