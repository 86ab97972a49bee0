"""Learners as modules: each algorithm is one module with ``build(cfg, env) -> Agent`` (its networks,
its TorchRL loss, its exploration, its update), registered here, and one ``conf/algo/<name>.yaml``
(its settings dataclass in :mod:`rl_vs_aqc.config`). :func:`rl_vs_aqc.training.loop.train_learner`
trains any of them."""

from __future__ import annotations

from collections.abc import Callable

from rl_vs_aqc.training.algorithms import ddpg, sac, td3
from rl_vs_aqc.training.algorithms.base import Agent

BUILDERS: dict[str, Callable[..., Agent]] = {"ddpg": ddpg.build, "td3": td3.build, "sac": sac.build}

__all__ = ["Agent", "BUILDERS"]
