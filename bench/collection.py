"""Frames/s of the training's collection for S members: one TorchRL collector over the members'
plants stepped as one env (``rl_vs_aqc.envs.members``, what the loop runs) against one collector
per member on its own env (the loop before, and what a member collects alone), on the same members,
one thread; and whether the two gave every member the same batches (they must: the loop's
bits are the per-member path's).

    python bench/collection.py              # DDPG at S = 1 and 10, TD3 and SAC at S = 10, and the
                                            # residual and history rows' DDPG and SAC at S = 10
    python bench/collection.py ddpg 10 3    # one row: learner, S, batches
    python bench/collection.py ddpg 10 3 algo.residual=aqc 'train.alpha2=[1,5]' 'train.p_bar=[0,0.3]'
"""

from __future__ import annotations

import dataclasses
import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from torchrl.collectors import Collector  # noqa: E402

from rl_vs_aqc.config.compose import compose_config  # noqa: E402
from rl_vs_aqc.envs.build import nominal_design  # noqa: E402
from rl_vs_aqc.training.loop import Member, Progress, _collector  # noqa: E402

LOSSY = ("train.alpha2=[1,5]", "train.p_bar=[0,0.3]")  # the learners experiment's alpha2_loss


def _members(cfg, design, S: int) -> list[Member]:
    return [Member(dataclasses.replace(cfg, seed=s), design, Progress()) for s in range(S)]


def collection_row(algo: str, S: int, batches: int = 3, extra: tuple[str, ...] = ()) -> tuple[str, str, str, str]:
    cfg, _ = compose_config(["scenario=rl", f"algo={algo}", *extra])
    design, t = nominal_design(cfg), cfg.train
    per = t.n_envs * t.episode_len

    members = _members(cfg, design, S)
    _, collector = _collector(cfg, design, members)
    it = iter(collector)
    t0 = time.perf_counter()
    ours = [next(it) for _ in range(batches)]
    ours_s = time.perf_counter() - t0
    collector.shutdown()

    members = _members(cfg, design, S)  # the same seeds afresh, each on its own collector
    alone, alone_s = [], 0.0
    for mb in members:
        c = mb.run(lambda mb=mb: Collector(mb.env, mb.agent.policy, frames_per_batch=per, total_frames=per * batches,
                                           reset_at_each_iter=True, auto_register_policy_transforms=False))
        it = iter(c)
        t0 = time.perf_counter()
        alone.append([mb.run(lambda it=it: next(it)) for _ in range(batches)])
        alone_s += time.perf_counter() - t0
        c.shutdown()

    same = all(torch.equal(ours[b][s * t.n_envs:(s + 1) * t.n_envs][k], alone[s][b][k])
               for b in range(batches) for s in range(S)
               for k in alone[s][b].keys(True, True) if k != ("collector", "traj_ids"))
    frames = S * per * batches
    what = f"{algo.upper()} collection, S={S}{''.join(' ' + e for e in extra)}"
    return (f"{what}, {batches} batches of {per:,} frames a member",
            f"members' env {frames / ours_s:,.0f} frames/s", f"a collector per member {frames / alone_s:,.0f}/s",
            f"{alone_s / ours_s:.2f}×{'' if same else ' (batches DIFFER)'}")


def collection_rows() -> list[tuple[str, str, str, str]]:
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # the trainings are single-threaded (train.threads = 1)
    rows = [collection_row(a, S) for a, S in (("ddpg", 1), ("ddpg", 10), ("td3", 10), ("sac", 10))]
    rows += [collection_row(a, 10, extra=(*row, *LOSSY)) for a, row in (("ddpg", ("algo.residual=aqc",)),
                                                                         ("sac", ("algo.history=4",)))]
    torch.set_num_threads(threads)
    return rows


if __name__ == "__main__":
    from run import _print  # noqa: E402

    if len(sys.argv) >= 4:
        torch.set_num_threads(1)
        _print([collection_row(sys.argv[1], int(sys.argv[2]), int(sys.argv[3]), tuple(sys.argv[4:]))])
    else:
        _print(collection_rows())
