"""Learners as modules: each algorithm is one module with ``build(cfg, env) -> Agent`` (one
member's networks, TorchRL loss and exploration) and ``Update`` (the update of S ≥ 1 members at
once, stacked), and one ``conf/algo/<name>.yaml``. :func:`rl_vs_aqc.training.loop.train` trains any
of them."""

from __future__ import annotations

from types import ModuleType

from rl_vs_aqc.training.algorithms import ddpg, sac, td3
from rl_vs_aqc.training.algorithms.base import Agent

MODULES: dict[str, ModuleType] = {"ddpg": ddpg, "td3": td3, "sac": sac}

__all__ = ["MODULES", "Agent"]
