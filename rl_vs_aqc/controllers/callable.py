"""Any callable ``u = fn(x)`` as a policy module of the evaluation env."""

from __future__ import annotations

from collections.abc import Callable

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase


class CallablePolicy(TensorDictModuleBase):
    """``u = fn(x)`` as a policy module of the evaluation env (reads ``"observation"``, writes
    ``"action"``), without gradients. A ``torch.nn.Module`` gets x in its parameters' dtype and on
    their device (the env runs in float64 on the run's device, a trained actor in float32); a plain
    function gets x as the env gives it."""

    def __init__(self, fn: Callable[[torch.Tensor], torch.Tensor]):
        super().__init__()
        self.fn = fn
        self.in_keys, self.out_keys = ["observation"], ["action"]
        params = list(fn.parameters()) if isinstance(fn, torch.nn.Module) else []
        self.dtype = params[0].dtype if params else None
        self.fn_device = params[0].device if params else None

    @torch.no_grad()
    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        x = tensordict.get("observation")
        u = torch.as_tensor(self.fn(x if self.dtype is None else x.to(self.fn_device, self.dtype)))
        tensordict.set("action", u.to(x.device, x.dtype).reshape(x.shape[0], -1))
        return tensordict
