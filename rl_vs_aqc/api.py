"""The Python API for a notebook: ``rl_vs_aqc.evaluate(overrides, policy=...)`` → records.

Any callable ``u = policy(x)`` (a function or a ``torch.nn.Module``; x the true states (N, n) in
float64, u the commanded inputs (N, m)) is evaluated on the grid the overrides describe, through
the same env, quantizer (trajectory rule), channel and switch as every controller, on the same
channel seeds, beside the configured controllers (AQC by default).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from pathlib import Path

import torch
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase

from rl_vs_aqc.config import CONTROLLERS, RunConfig, validate

CONF = Path(__file__).resolve().parents[1] / "conf"


def _as_list(overrides: Sequence[str] | Mapping) -> list[str]:
    return [f"{k}={v}" for k, v in overrides.items()] if isinstance(overrides, Mapping) else list(overrides)


def compose_raw(overrides: Sequence[str] | Mapping = ()) -> dict:
    """The resolved config dict of ``conf/`` with Hydra ``overrides`` (``["p_bar=0.3"]`` or
    ``{"p_bar": 0.3}``), not yet validated; Hydra's own errors for unknown keys and groups."""
    with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
        return OmegaConf.to_container(compose("config", overrides=_as_list(overrides)), resolve=True)


def compose_config(overrides: Sequence[str] | Mapping = ()) -> tuple[RunConfig, dict]:
    """:func:`compose_raw` validated, and the resolved dict; a bad value raises
    :class:`~rl_vs_aqc.config.ConfigError`."""
    raw = compose_raw(overrides)
    return validate(raw), raw


class CallablePolicy(TensorDictModuleBase):
    """``u = fn(x)`` as a policy module of the evaluation env (reads ``"observation"``, writes
    ``"action"``), without gradients. A ``torch.nn.Module`` gets x in its parameters' dtype (the env
    runs in float64, a trained actor in float32)."""

    def __init__(self, fn: Callable[[torch.Tensor], torch.Tensor]):
        super().__init__()
        self.fn = fn
        self.in_keys, self.out_keys = ["observation"], ["action"]
        params = list(fn.parameters()) if isinstance(fn, torch.nn.Module) else []
        self.dtype = params[0].dtype if params else None

    @torch.no_grad()
    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        x = tensordict.get("observation")
        u = torch.as_tensor(self.fn(x if self.dtype is None else x.to(self.dtype)))
        tensordict.set("action", u.to(x.dtype).reshape(x.shape[0], -1))
        return tensordict


def evaluate(overrides: Sequence[str] | Mapping = (), policy: Callable | None = None, name: str = "policy",
             controllers: Sequence[str] | None = ("aqc",)) -> list[dict]:
    """The records (one dict per rollout, as in ``metrics.json``) of ``controllers`` (``None``: the
    scenario's own, which may train a learner) and of ``policy`` under the name ``name``."""
    overrides = _as_list(overrides)
    if controllers is not None:
        overrides.append(f"scenario.controllers=[{','.join(controllers)}]")
    cfg, _ = compose_config(overrides)
    extra = None
    if policy is not None:
        if name in CONTROLLERS:
            raise ValueError(f"name={name!r}: is a built-in controller; give the policy another name")
        extra = {name: policy if isinstance(policy, TensorDictModuleBase) else CallablePolicy(policy)}
    from rl_vs_aqc.app import evaluate as evaluate_grid

    return evaluate_grid(cfg, progress_bar=False, extra=extra).records
