"""A DDPG update on plain tensors: the same mathematics as TorchRL's ``DDPGLoss`` (TD(0) targets
from the target networks, l2 value loss, actor loss −Q(s, μ(s)) through a detached critic),
two Adam steps and ``SoftUpdate``, with one backward pass and none of the per-call tensordict
work (about 2.5 ms of a 4 ms stock update on these small networks).

It reads and writes the very parameter tensors of the ``DDPGLoss`` it is built from (online and
target), so checkpoints, the collector's policy and the stock path all see the same weights.
"""

from __future__ import annotations

import copy

import torch
from tensordict import TensorDictBase
from torch import nn
from torchrl.objectives import DDPGLoss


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
