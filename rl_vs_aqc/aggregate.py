"""Gather a Hydra multirun: every job's ``metrics.json`` → one tidy CSV and a summary table.

``python -m rl_vs_aqc.aggregate MULTIRUN_DIR [--out FILE.csv] [--partial]`` writes ``records.csv``
(one row per rollout, with the job's directory name, scenario and seed) into MULTIRUN_DIR unless
told otherwise, and prints the stable fraction, median settling step, largest peak and median IAE
per controller × p̄ × α2 over all jobs.

Before it writes, it checks that the multirun is whole: the jobs that share a configuration but for
``eval.shard = [i, n]`` must be shards 0 … n−1 of one n, each once (an unsharded job is shard 0 of
1, so a job run twice is a doubled shard). A missing (failed) or doubled (rerun) shard, or shards of
one grid with different n, ends it with exit 2 and one line naming them; ``--partial`` aggregates
anyway, says so on the first line and writes ``partial: true`` with the problems into
``aggregate.json`` beside the CSV.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections import Counter
from pathlib import Path

from rl_vs_aqc.io import RECORD_COLUMNS, read_records, write_json, write_records_csv
from rl_vs_aqc.run.records import summarize

COLUMNS = ("job", "scenario", *RECORD_COLUMNS)


def jobs(multirun_dir: Path) -> dict[str, dict]:
    """Each job's ``metrics.json`` below ``multirun_dir``, by its directory (relative)."""
    return {str(p.parent.relative_to(multirun_dir)): json.loads(p.read_text())
            for p in sorted(Path(multirun_dir).rglob("metrics.json"))}


def records_of(found: dict[str, dict], multirun_dir: Path) -> list[dict]:
    """The records of the jobs ``found`` below ``multirun_dir``, each tagged with its job and scenario."""
    return [{"job": job, "scenario": m["scenario"], **r} for job, m in found.items()
            for r in read_records(Path(multirun_dir) / job, m)]


def collect(multirun_dir: Path) -> list[dict]:
    """All records of all jobs below ``multirun_dir``, each tagged with its job and scenario."""
    return records_of(jobs(multirun_dir), multirun_dir)


def shard_problems(found: dict[str, dict]) -> list[str]:
    """What keeps a multirun's jobs from being whole grids: per group of jobs whose configurations
    agree but for ``eval.shard``, the shards of 0 … n−1 missing or doubled, or differing n."""
    groups: dict[str, list[tuple[str, int, int]]] = {}
    for job, m in found.items():
        config = dict(m.get("config") or {})
        ev = dict(config.get("eval") or {})
        i, n = ev.pop("shard", None) or (0, 1)
        groups.setdefault(json.dumps({**config, "eval": ev}, sort_keys=True), []).append((job, int(i), int(n)))
    problems = []
    for members in groups.values():
        names = ", ".join(job for job, _, _ in members)
        counts = sorted({n for _, _, n in members})
        if len(counts) > 1:
            problems.append(f"jobs {names} split one grid into {' and '.join(map(str, counts))} shards")
            continue
        n, seen = counts[0], Counter(i for _, i, _ in members)
        missing = [i for i in range(n) if i not in seen]
        doubled = sorted(i for i, c in seen.items() if c > 1)
        if missing:
            problems.append(f"jobs {names}: shard{'s' * (len(missing) > 1)} {', '.join(map(str, missing))} "
                            f"of {n} missing")
        if doubled:
            problems.append(f"jobs {names}: shard{'s' * (len(doubled) > 1)} {', '.join(map(str, doubled))} "
                            f"of {n} {'doubled (a job run twice)' if n == 1 else 'doubled'}")
    return problems


def write_csv(rows: list[dict], out: Path) -> None:
    write_records_csv(out, rows, COLUMNS)


def format_summary(rows: list[dict]) -> str:
    stats = summarize(rows, ("controller", "p_bar", "alpha2"))
    head = f"{'controller/p̄/α2':<24} {'n':>7} {'stable':>7} {'settle':>7} {'peak':>10} {'IAE':>10}"
    lines = [head, "-" * len(head)]
    for name, s in stats.items():
        settle = "-" if s["median_settling_step"] is None else f"{s['median_settling_step']:.0f}"
        peak = "-" if s["max_peak_norm"] is None else f"{s['max_peak_norm']:.3g}"
        iae = "-" if s["median_iae"] is None else f"{s['median_iae']:.3g}"
        lines.append(f"{name:<24} {s['n']:>7} {s['stable_fraction']:>7.3f} {settle:>7} {peak:>10} {iae:>10}")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m rl_vs_aqc.aggregate", description=__doc__.splitlines()[0])
    ap.add_argument("multirun_dir", type=Path)
    ap.add_argument("--out", type=Path, default=None, help="CSV path (default MULTIRUN_DIR/records.csv)")
    ap.add_argument("--partial", action="store_true",
                    help="aggregate even when shards are missing or doubled (marked partial)")
    args = ap.parse_args(argv)
    if not args.multirun_dir.is_dir():
        print(f"error: {args.multirun_dir} is not a directory", file=sys.stderr)
        return 2
    found = jobs(args.multirun_dir)
    problems = shard_problems(found)
    if problems and not args.partial:
        print(f"error: {args.multirun_dir} is not whole: {'; '.join(problems)} (--partial aggregates it anyway)",
              file=sys.stderr)
        return 2
    rows = records_of(found, args.multirun_dir)
    if not rows:
        print(f"error: no metrics.json below {args.multirun_dir}", file=sys.stderr)
        return 2
    out = args.out or args.multirun_dir / "records.csv"
    out.parent.mkdir(parents=True, exist_ok=True)
    write_csv(rows, out)
    write_json(out.with_name("aggregate.json"), {"records": out.name, "jobs": sorted(found),
                                                 "partial": bool(problems), "problems": problems})
    if problems:
        print(f"PARTIAL aggregate (--partial): {'; '.join(problems)}")
    print(f"{len(rows)} records from {len({r['job'] for r in rows})} jobs → {out}")
    print(format_summary(rows))
    return 0


if __name__ == "__main__":
    sys.exit(main())
