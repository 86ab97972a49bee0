"""``python -m rl_vs_aqc.zoo`` (``make zoo``): rebuild the shipped policies of :mod:`rl_vs_aqc.zoo`."""

from __future__ import annotations

import argparse
import dataclasses
import shutil
import sys
from pathlib import Path

from rl_vs_aqc.config.compose import compose_config
from rl_vs_aqc.envs.build import nominal_design
from rl_vs_aqc.training.policy_cache import get_policies
from rl_vs_aqc.zoo import FILES, SEEDS, ZOO


def build(seeds: tuple[int, ...] = SEEDS, cache: str | None = None) -> list[Path]:
    """Train (or load from ``cache``; by default the config's ``policy_cache``) the default DDPG
    policy of each seed and ship its entry; a rebuild of every seed of ``SEEDS`` removes the shipped
    entries it did not build (keys of an earlier cache version)."""
    cfg, _ = compose_config(["scenario=ddpg", *([f"policy_cache={cache}"] if cache else [])])
    design = nominal_design(cfg)
    out = []
    for e in get_policies(dataclasses.replace(cfg, seeds=tuple(seeds)), design, tuple(seeds), progress_bar=False):
        if e.path.parent == ZOO:
            out.append(e.path)
            continue
        dest = ZOO / e.path.name
        dest.mkdir(exist_ok=True)
        for f in FILES:
            shutil.copyfile(e.path / f, dest / f)
        out.append(dest)
    if tuple(seeds) == SEEDS:  # the whole zoo rebuilt: entries of an earlier cache version are dead weight
        for old in ZOO.iterdir():
            if old.is_dir() and (old / "actor.pt").is_file() and old not in out:
                shutil.rmtree(old)
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m rl_vs_aqc.zoo", description="Rebuild the shipped DDPG policies.")
    ap.add_argument("--seeds", type=int, nargs="*", default=list(SEEDS))
    ap.add_argument("--cache", help="policy cache to train into or take from (default: the config's policy_cache)")
    args = ap.parse_args(argv)
    for path in build(tuple(args.seeds), args.cache):
        print(f"shipped {path.relative_to(ZOO.parents[1])}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
