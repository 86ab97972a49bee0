"""Shipped policies: the trained quick-preset DDPG policies the defaults need (seed 0 for
``make run``, seeds 0–4 for ``make report``), a read-only zoo beside the package, found by the same
training fingerprint as the cache (:mod:`rl_vs_aqc.training.policy_cache`). A run whose fingerprint
matches a shipped entry uses it and says so; any other trains as before.

``python -m rl_vs_aqc.zoo`` (``make zoo``, :mod:`rl_vs_aqc.zoo.__main__`) rebuilds it: it trains
(or takes from the cache) the default DDPG policy of every seed of ``SEEDS`` with the configuration ``python train.py
scenario=ddpg seed=S`` gives, and copies each cache entry (``actor.pt``, ``meta.json`` with the
fingerprint and the weights' SHA-256, ``curve.json``) to ``rl_vs_aqc/zoo/<key>/``.
"""

from __future__ import annotations

from pathlib import Path

ZOO = Path(__file__).resolve().parent
SEEDS = (0, 1, 2, 3, 4)  # seed 0 for make run, 0–4 for make report
FILES = ("actor.pt", "meta.json", "curve.json")


def entry(key: str) -> Path | None:
    """The shipped entry of fingerprint hash ``key``, if there is one."""
    path = ZOO / key
    return path if (path / "actor.pt").is_file() else None
