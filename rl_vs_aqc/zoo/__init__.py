"""Shipped policies: the trained quick-preset DDPG policies the defaults need (seed 0 for
``make run``, seeds 0–4 for ``make report``), a read-only zoo beside the package, found by the same
training fingerprint as the cache (:mod:`rl_vs_aqc.training.policy_cache`). A run whose fingerprint
matches a shipped entry uses it and says so; any other trains as before.

``python -m rl_vs_aqc.zoo`` (``make zoo``) rebuilds it: it trains (or takes from the cache) the
default DDPG policy of every seed of ``SEEDS`` with the configuration ``python train.py
scenario=ddpg seed=S`` gives, and copies each cache entry (``actor.pt``, ``meta.json`` with the
fingerprint and the weights' SHA-256, ``curve.json``) to ``rl_vs_aqc/zoo/<key>/``.
"""

from __future__ import annotations

import argparse
import dataclasses
import shutil
from pathlib import Path

ZOO = Path(__file__).resolve().parent
SEEDS = (0, 1, 2, 3, 4)  # seed 0 for make run, 0–4 for make report
FILES = ("actor.pt", "meta.json", "curve.json")


def entry(key: str) -> Path | None:
    """The shipped entry of fingerprint hash ``key``, if there is one."""
    path = ZOO / key
    return path if (path / "actor.pt").is_file() else None


def build(seeds: tuple[int, ...] = SEEDS, cache: str = "outputs/policies") -> list[Path]:
    """Train (or load from ``cache``) the default DDPG policy of each seed and ship its entry."""
    from rl_vs_aqc.api import compose_config
    from rl_vs_aqc.envs.build import nominal_design
    from rl_vs_aqc.training.policy_cache import get_policies

    cfg, _ = compose_config(["scenario=ddpg", f"policy_cache={cache}"])
    design = nominal_design(cfg)
    out = []
    for e in get_policies(dataclasses.replace(cfg, ddpg_seeds=tuple(seeds)), design, tuple(seeds), progress_bar=False):
        if e.path.parent == ZOO:
            out.append(e.path)
            continue
        dest = ZOO / e.path.name
        dest.mkdir(exist_ok=True)
        for f in FILES:
            shutil.copyfile(e.path / f, dest / f)
        out.append(dest)
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m rl_vs_aqc.zoo", description="Rebuild the shipped DDPG policies.")
    ap.add_argument("--seeds", type=int, nargs="*", default=list(SEEDS))
    ap.add_argument("--cache", default="outputs/policies", help="policy cache to train into or take from")
    args = ap.parse_args(argv)
    for path in build(tuple(args.seeds), args.cache):
        print(f"shipped {path.relative_to(ZOO.parents[1])}")
    return 0

