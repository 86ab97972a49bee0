"""The Python API for a notebook: ``rl_vs_aqc.evaluate(overrides, policy=...)`` → records.

Any callable ``u = policy(x)`` (a function or a ``torch.nn.Module``; x the true states (N, n) in
float64, u the commanded inputs (N, m)) is evaluated on the grid the overrides describe, through
the same env, quantizer (trajectory rule), channel and switch as every controller, on the same
channel seeds, beside the configured controllers (AQC by default).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence

from tensordict.nn import TensorDictModuleBase

from rl_vs_aqc.config import MODEL_CONTROLLERS
from rl_vs_aqc.config.compose import as_list, compose_config, compose_raw
from rl_vs_aqc.controllers.callable import CallablePolicy
from rl_vs_aqc.run.evaluate import evaluate as evaluate_grid
from rl_vs_aqc.training.policy_cache import resolve_policies

__all__ = ["CallablePolicy", "compose_config", "compose_raw", "evaluate"]


def evaluate(overrides: Sequence[str] | Mapping = (), policy: Callable | None = None, name: str = "policy",
             controllers: Sequence[str] | None = ("aqc",)) -> list[dict]:
    """The records (one dict per rollout, as in ``metrics.json``) of ``controllers`` (``None``: the
    scenario's own, which may train a learner) and of ``policy`` under the name ``name``."""
    overrides = as_list(overrides)
    if controllers is not None:
        overrides.append(f"scenario.controllers=[{','.join(controllers)}]")
    cfg, _ = compose_config(overrides)
    extra = None
    if policy is not None:
        if name in (*MODEL_CONTROLLERS, *cfg.controllers, cfg.algo.name):
            raise ValueError(f"name={name!r}: is a built-in controller or this run's learner; give the policy "
                             "another name")
        extra = {name: policy if isinstance(policy, TensorDictModuleBase) else CallablePolicy(policy)}
    return evaluate_grid(cfg, resolve_policies(cfg, progress_bar=False), extra=extra).records
