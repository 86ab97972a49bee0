"""Issue #24 item 8 from the shell: each training command's wall seconds and peak memory, start-up,
training, evaluation and writing included, at this checkout and at a baseline commit (a ``git
worktree`` of it, run with this checkout's environment), alternating, each run on an empty policy
cache and on seeds the zoo does not ship (the zoo holds DDPG seeds 0–4), against the issue's target.

    python bench/train_commands.py                          # every row, baseline 9249da2, 1 rep
    python bench/train_commands.py ddpg td3 --reps 3        # those rows, medians of 3 alternations
    python bench/train_commands.py ddpg --baseline HEAD~5
    python bench/train_commands.py ddpg sac td3 --baseline HEAD --extra train.compile=true  # compiled vs eager
    python bench/train_commands.py td3-ensemble --baseline 9c164b8 --both train.frames=8000 --reps 2
    python bench/train_commands.py residual --baseline 25d5a6d

Rows: ``ddpg`` and ``sac`` (``python train.py scenario=rl algo=<a> seed=<s>``: one seed, the quick
preset's 80k frames), ``td3`` (its 120k), ``ensemble`` (10 DDPG seeds in one process,
``train.ensemble=true``; the target is per member), ``td3-ensemble`` (the same with 10 TD3 seeds),
``residual`` (issue #25: the learners experiment's residual DDPG row, 10 seeds as one ensemble on
α2 ~ U[1, 5], p̄ ~ U[0, 0.3]; ≤ 10 minutes for the row, 60 s a member; a baseline from 413c893 on).
The default baseline, 9249da2, is the last commit before the one-learner-stack work (issue #24).
``--extra`` appends overrides to this checkout's commands only (``train.compile=true`` against the
eager baseline); ``--both`` to both checkouts' (``train.frames=8000``: a shorter training for the
ratio, whose wall then has no target). ``make
report-learners`` (cold ≤ 45 min) is not a row: it is its own hour."""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, replace
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
BASELINE = "9249da2"


@dataclass(frozen=True)
class Row:
    name: str
    overrides: tuple[str, ...]
    target_s: float
    members: int = 1  # the target is per member: wall / members


def rows(rep: int) -> dict[str, Row]:
    """The rows' commands for repetition ``rep`` (its own seeds, the same at both checkouts)."""
    s = 100 + rep
    ens = ",".join(str(200 + 10 * rep + i) for i in range(10))
    return {"ddpg": Row("DDPG seed", ("scenario=rl", "algo=ddpg", f"seed={s}"), 120.0),
            "sac": Row("SAC seed", ("scenario=rl", "algo=sac", f"seed={s}"), 120.0),
            "td3": Row("TD3 seed", ("scenario=rl", "algo=td3", f"seed={s}"), 180.0),
            # ddpg_seeds: the baseline's name of `seeds` (this checkout reads it, with a notice)
            "ensemble": Row("10 DDPG seeds, train.ensemble=true", ("scenario=rl", "algo=ddpg", f"ddpg_seeds=[{ens}]",
                                                                    "train.ensemble=true"), 40.0, members=10),
            "td3-ensemble": Row("10 TD3 seeds, train.ensemble=true", ("scenario=rl", "algo=td3", f"ddpg_seeds=[{ens}]",
                                                                      "train.ensemble=true"), 40.0, members=10),
            # issue #25's new rows (a baseline from 413c893 on): one row's 10 seeds ≤ 10 min
            "residual": Row("10 residual DDPG seeds on alpha2_loss, train.ensemble=true",
                            ("scenario=rl", "algo=ddpg", "algo.residual=aqc", "train.alpha2=[1,5]",
                             "train.p_bar=[0,0.3]", f"seeds=[{ens}]", "train.ensemble=true"), 60.0, members=10)}


def command(checkout: Path, row: Row, work: Path) -> list[str]:
    """``python train.py`` of ``row`` in ``checkout``, its cache and run dir under ``work``."""
    return [sys.executable, str(checkout / "train.py"), *row.overrides, f"policy_cache={work / 'cache'}",
            f"hydra.run.dir={work / 'run'}"]


def timed(checkout: Path, row: Row) -> tuple[float, float]:
    """Wall seconds and peak resident MiB of the row's command run in ``checkout``, as from a shell."""
    with tempfile.TemporaryDirectory() as work:
        return timed_command(checkout, command(checkout, row, Path(work)), row.name)


def timed_command(checkout: Path, argv: list[str], name: str) -> tuple[float, float]:
    """Wall seconds and peak resident MiB (the largest of the child and the children it waited for,
    from ``wait4``) of ``argv`` run in ``checkout`` (its own package first on the path)."""
    env = {**os.environ, "PYTHONPATH": str(checkout)}
    with tempfile.TemporaryFile("w+") as err:
        t = time.perf_counter()
        proc = subprocess.Popen(argv, cwd=checkout, env=env, stdout=subprocess.DEVNULL, stderr=err)
        _, status, usage = os.wait4(proc.pid, 0)
        wall = time.perf_counter() - t
        proc.returncode = code = os.waitstatus_to_exitcode(status)
        if code != 0:
            err.seek(0)
            raise RuntimeError(f"{name} at {checkout}: exit {code}\n{err.read()[-1500:]}")
    return wall, usage.ru_maxrss / 1024


def compare(names: list[str], reps: int, run, baseline: Path, extra: tuple[str, ...] = (),
            both: tuple[str, ...] = ()) -> list[tuple[str, str, str, str]]:
    """Each row at this checkout (its overrides, ``both`` and ``extra``) and the baseline (its
    overrides and ``both``), alternating over ``reps`` (``run(checkout, row)`` → (wall s, peak MiB)):
    median walls, the largest peak; against the target only when ``both`` leaves the command as it is."""
    runs: dict[tuple[str, str], list[tuple[float, float]]] = {}
    for rep in range(reps):
        for name in names:
            row = rows(rep)[name]
            row = replace(row, overrides=row.overrides + both)
            for which, checkout, r in (("ours", ROOT, replace(row, overrides=row.overrides + extra)),
                                       ("baseline", baseline, row)):
                runs.setdefault((name, which), []).append(run(checkout, r))
    out = []
    for name in names:
        row = rows(0)[name]
        row = replace(row, overrides=row.overrides + both + extra)
        ours, base = (statistics.median(wall for wall, _ in runs[name, w]) for w in ("ours", "baseline"))
        peaks = [max(peak for _, peak in runs[name, w]) for w in ("ours", "baseline")]
        per = ours / row.members
        unit = " per member" if row.members > 1 else ""
        verdict = "met" if per <= row.target_s else f"{per / row.target_s:.2f}× over"
        target = f"; target ≤ {row.target_s:.0f} s{unit}: {verdict}" if not both else ""
        out.append((f"{row.name}: python train.py {' '.join(row.overrides)}",
                    f"{ours:.0f} s wall" + (f", {per:.0f} s per member" if unit else "") + f", {peaks[0]:,.0f} MiB",
                    f"baseline {base:.0f} s, {peaks[1]:,.0f} MiB",
                    f"{base / ours:.2f}× faster{target}"))
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("rows", nargs="*", default=list(rows(0)), choices=list(rows(0)))
    ap.add_argument("--baseline", default=BASELINE, help="the commit to compare with (default %(default)s)")
    ap.add_argument("--reps", type=int, default=1)
    ap.add_argument("--extra", nargs="*", default=[], help="overrides for this checkout's commands only")
    ap.add_argument("--both", nargs="*", default=[], help="overrides for both checkouts' commands")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as d:
        base = Path(d) / "baseline"
        subprocess.run(["git", "-C", str(ROOT), "worktree", "add", "-q", "--detach", str(base), args.baseline],
                       check=True)
        try:
            out = compare(args.rows, args.reps, lambda c, r: _logged(c, r, base), base, tuple(args.extra),
                          tuple(args.both))
        finally:
            subprocess.run(["git", "-C", str(ROOT), "worktree", "remove", "--force", str(base)], check=False)
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from run import _print

    _print(out)
    ours = f", ours with {' '.join(args.extra)}" if args.extra else ""
    ours += f", both with {' '.join(args.both)}" if args.both else ""
    print(f"baseline {args.baseline} (a worktree, this environment){ours}; medians of {args.reps} alternation(s); "
          f"torch threads: the trainings' own (train.threads = 1)")


def _logged(checkout: Path, row: Row, base: Path) -> tuple[float, float]:
    wall, peak = timed(checkout, row)
    print(f"  {'baseline' if checkout == base else 'ours':8s} {row.name}: {wall:.1f} s, {peak:,.0f} MiB", flush=True)
    return wall, peak


if __name__ == "__main__":
    main()
