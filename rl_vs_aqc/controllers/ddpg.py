"""``DDPGPolicy``: a trained actor, frozen and noise-free, as a policy module of the evaluation path.

Writes ``"action"`` = μ(x) and ``"gain"`` = ∂μ/∂x at x(k) (the policy's local feedback gain, the
counterpart of the AQC's K(k)). The actor runs in its own precision (float32); the env's state may
be float64.
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase

from rl_vs_aqc.controllers.ddpg_nets import Actor


class DDPGPolicy(TensorDictModuleBase):
    def __init__(self, actor: Actor):
        super().__init__()
        self.actor = actor.eval()
        self.in_keys = ["observation"]
        self.out_keys = ["action", "gain"]

    @torch.no_grad()
    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        obs = tensordict.get("observation")
        x = obs.to(self.actor.hidden.weight.dtype)
        tensordict.set("action", self.actor(x).to(obs.dtype))
        tensordict.set("gain", self.actor.local_gain(x).to(obs.dtype))
        return tensordict
