"""``ActorPolicy``: a trained actor (DDPG's, or any learner's noise-free policy), frozen, as a policy
module of the evaluation path; ``BlockPolicy``: several such policies over consecutive blocks of
one batch (a row's training seeds evaluated in one env).

Reads ``key`` (x(k), or ``"learner_obs"`` = [x, η(k−1), (ηv)(k−1)] for a learner trained with
``train.observe_ack``, or its last k frames, oldest first, with ``algo.history`` = k). Writes
``"action"`` = μ(·) and, unless ``gain=False``, ``"gain"`` = ∂μ/∂x(k) at the observation (the
policy's local feedback gain w.r.t. the current state, the newest frame's x: :func:`state_at`; the
counterpart of the AQC's K(k); large grids that record only the metrics skip it). The actor runs in
its own precision (float32); the env's state may be float64.
"""

from __future__ import annotations

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torch import Tensor

from rl_vs_aqc.controllers.networks import Actor, actor_forward, state_at
from rl_vs_aqc.controllers.recurrent import LSTM, RecurrentActor, RecurrentPolicy, StackedRecurrentPolicy


class ActorPolicy(TensorDictModuleBase):
    def __init__(self, actor: Actor, gain: bool = True, key: str = "observation", n_state: int | None = None):
        super().__init__()
        self.actor = actor.eval()
        self.gain, self.key = gain, key
        self.n_state = actor.hidden.in_features if n_state is None else n_state
        self.state_at = state_at(actor.hidden.in_features, self.n_state, actor.out.out_features)
        self.in_keys = [key]
        self.out_keys = ["action", "gain"] if gain else ["action"]

    @torch.no_grad()
    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        obs = tensordict.get(self.key)
        x = obs.to(self.actor.hidden.weight.dtype)
        if self.gain:
            u, K = self.actor.action_and_gain(x)
            tensordict.set("gain", K[..., self.state_at:self.state_at + self.n_state].to(obs.dtype))
        else:
            u = self.actor(x)
        tensordict.set("action", u.to(obs.dtype))
        return tensordict


def policy_for(actor: Actor | RecurrentActor, gain: bool = True, key: str = "observation",
               n_state: int | None = None) -> TensorDictModuleBase:
    """A learned actor as the evaluation path's policy: :class:`ActorPolicy`, or a recurrent
    learner's :class:`RecurrentPolicy` (which writes no gain: its feedback depends on its memory)."""
    if isinstance(actor, RecurrentActor):
        return RecurrentPolicy(actor, key)
    return ActorPolicy(actor, gain=gain, key=key, n_state=n_state)


class BlockPolicy(TensorDictModuleBase):
    """``policies[i]`` acts on the next ``counts[i]`` plants of the batch, each on its own block of
    its in-keys (a fresh tensordict of views), as it would alone on those plants: its outputs are
    concatenated in block order, so one env rolls out several policies' plants at once."""

    def __init__(self, policies: list[TensorDictModuleBase], counts: list[int]):
        super().__init__()
        if len(policies) != len(counts) or not policies:
            raise ValueError(f"one count per policy; got {len(policies)} policies, {len(counts)} counts")
        self.policies = torch.nn.ModuleList(policies)
        self.bounds = [0, *torch.tensor(counts).cumsum(0).tolist()]
        self.in_keys = list(dict.fromkeys(k for p in policies for k in p.in_keys))
        self.out_keys = list(dict.fromkeys(k for p in policies for k in p.out_keys))

    @torch.no_grad()
    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        parts = []
        for p, a, b in zip(self.policies, self.bounds[:-1], self.bounds[1:], strict=True):
            block = TensorDict({k: tensordict.get(k)[a:b] for k in p.in_keys}, batch_size=[b - a],
                               device=tensordict.device)
            parts.append(p(block))
        for key in self.out_keys:
            tensordict.set(key, torch.cat([q.get(key) for q in parts]))
        return tensordict


class StackedActorPolicy(TensorDictModuleBase):
    """The members' actors as one frozen policy over member-major plants: member s acts on plants
    s·k … (s+1)·k − 1 (``SelectionEvaluator.many``), in the actors' precision like ``ActorPolicy``."""

    def __init__(self, params: dict[str, Tensor], u_max: float, obs_scale: float, key: str = "observation"):
        super().__init__()
        self.params, self.u_max, self.obs_scale, self.key = params, u_max, obs_scale, key
        self.in_keys, self.out_keys = [key], ["action"]

    @torch.no_grad()
    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        obs = tensordict.get(self.key)
        S = next(iter(self.params.values())).shape[0]
        w = self.params["hidden.weight"]
        x = obs.to(w.dtype).reshape(S, -1, obs.shape[-1])
        u = actor_forward({k: v.detach() for k, v in self.params.items()}, x, self.u_max, self.obs_scale)
        tensordict.set("action", u.reshape(obs.shape[0], -1).to(obs.dtype))
        return tensordict


def stacked_policy(params: dict[str, Tensor], u_max: float, obs_scale: float, key: str) -> TensorDictModuleBase:
    """Stacked members' actors as one frozen policy: :class:`StackedActorPolicy`, or, when ``params``
    hold a memory (``lstm.`` tensors), :class:`StackedRecurrentPolicy`."""
    if any(k.startswith(LSTM) for k in params):
        return StackedRecurrentPolicy(params, u_max, obs_scale, key)
    return StackedActorPolicy(params, u_max, obs_scale, key=key)
