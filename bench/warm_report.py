"""Issue #25's warm cost from the shell: ``python report.py experiment=learners`` with every policy
of its rows already in a policy cache, at this checkout and at a baseline commit (a ``git worktree``
of it, run with this checkout's environment), alternating; each run's wall seconds and the largest
process's peak memory, whether its ``learners.csv`` is byte for byte the baseline's, against the
issue's target (≤ 5 min). A run that had to train (an entry missing from the cache: its
``learners.json`` counts what it trained) is refused: it was not a warm report.

    python bench/warm_report.py CACHE                        # baseline b2f9b25, 1 alternation
    python bench/warm_report.py CACHE --reps 2 --baseline HEAD~3

CACHE: a ``policy_cache`` that ``make report-learners`` filled (all 170 entries of the default rows)."""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from train_commands import ROOT, timed_command  # noqa: E402

# the last commit before a row's seeds shared one batch and the table's bootstraps were vectorized
BASELINE = "b2f9b25"
TARGET_S = 300.0


def command(checkout: Path, cache: Path, out: Path) -> list[str]:
    """The warm report of ``checkout`` on ``cache``, written to ``out``."""
    return [sys.executable, str(checkout / "report.py"), "--out", str(out), "experiment=learners",
            f"policy_cache={cache}"]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("cache", type=Path)
    ap.add_argument("--baseline", default=BASELINE, help="the commit to compare with (default %(default)s)")
    ap.add_argument("--reps", type=int, default=1)
    args = ap.parse_args()
    runs: dict[str, list[tuple[float, float]]] = {"ours": [], "baseline": []}
    same = []
    with tempfile.TemporaryDirectory() as d:
        base = Path(d) / "baseline"
        subprocess.run(["git", "-C", str(ROOT), "worktree", "add", "-q", "--detach", str(base), args.baseline],
                       check=True)
        try:
            for rep in range(args.reps):
                for which, checkout in (("ours", ROOT), ("baseline", base)):
                    out = Path(d) / f"{which}{rep}"
                    wall, peak = timed_command(checkout, command(checkout, args.cache.resolve(), out), which)
                    trained = json.loads((out / "learners.json").read_text())["meta"]["trained"]
                    if trained:
                        raise SystemExit(f"{which} trained {trained} entries missing from {args.cache}: not warm")
                    runs[which].append((wall, peak))
                    print(f"  {which:8s} {wall:.1f} s, {peak:,.0f} MiB", flush=True)
                csv = [(Path(d) / f"{w}{rep}" / "learners.csv").read_bytes() for w in ("ours", "baseline")]
                same.append(csv[0] == csv[1])
        finally:
            subprocess.run(["git", "-C", str(ROOT), "worktree", "remove", "--force", str(base)], check=False)
    ours, baseline = (statistics.median(w for w, _ in runs[k]) for k in ("ours", "baseline"))
    peaks = [max(p for _, p in runs[k]) for k in ("ours", "baseline")]
    verdict = "met" if ours <= TARGET_S else f"{ours / TARGET_S:.2f}× over"
    print(f"warm learners report (python report.py experiment=learners policy_cache=CACHE): {ours:.0f} s wall, "
          f"{peaks[0]:,.0f} MiB | baseline {baseline:.0f} s, {peaks[1]:,.0f} MiB | {baseline / ours:.2f}× faster; "
          f"target ≤ {TARGET_S:.0f} s: {verdict}; learners.csv {'identical' if all(same) else 'DIFFERS'}")
    print(f"baseline {args.baseline} (a worktree, this environment); medians of {args.reps} alternation(s); "
          "peak: the largest process (a worker or the parent), not their sum")


if __name__ == "__main__":
    main()
