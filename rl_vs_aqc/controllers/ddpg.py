"""``DDPGPolicy``: a trained actor, frozen and noise-free, as a policy module of the evaluation path.

Writes ``"action"`` = μ(x) and, unless ``gain=False``, ``"gain"`` = ∂μ/∂x at x(k) (the policy's
local feedback gain, the counterpart of the AQC's K(k); large grids that record only the metrics
skip it). The actor runs in its own precision (float32); the env's state may
be float64.
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase

from rl_vs_aqc.controllers.ddpg_nets import Actor


class DDPGPolicy(TensorDictModuleBase):
    def __init__(self, actor: Actor, gain: bool = True):
        super().__init__()
        self.actor = actor.eval()
        self.gain = gain
        self.in_keys = ["observation"]
        self.out_keys = ["action", "gain"] if gain else ["action"]

    @torch.no_grad()
    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        obs = tensordict.get("observation")
        x = obs.to(self.actor.hidden.weight.dtype)
        if self.gain:
            u, K = self.actor.action_and_gain(x)
            tensordict.set("gain", K.to(obs.dtype))
        else:
            u = self.actor(x)
        tensordict.set("action", u.to(obs.dtype))
        return tensordict
