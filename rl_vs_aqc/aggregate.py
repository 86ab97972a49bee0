"""Gather a Hydra multirun: every job's ``metrics.json`` → one tidy CSV and a summary table.

``python -m rl_vs_aqc.aggregate MULTIRUN_DIR [--out FILE.csv]`` writes ``records.csv`` (one row per
rollout, with the job's directory name, scenario and seed) into MULTIRUN_DIR unless told otherwise,
and prints the stable fraction, median settling step, largest peak and median IAE per
controller × p̄ × α2 over all jobs.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from rl_vs_aqc.app import summarize
from rl_vs_aqc.io import RECORD_COLUMNS, read_records, write_records_csv

COLUMNS = ("job", "scenario", *RECORD_COLUMNS)


def collect(multirun_dir: Path) -> list[dict]:
    """All records of all jobs below ``multirun_dir``, each tagged with its job and scenario."""
    rows = []
    for path in sorted(Path(multirun_dir).rglob("metrics.json")):
        m = json.loads(path.read_text())
        job = str(path.parent.relative_to(multirun_dir))
        for r in read_records(path.parent, m):
            rows.append({"job": job, "scenario": m["scenario"], **r})
    return rows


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
    args = ap.parse_args(argv)
    if not args.multirun_dir.is_dir():
        print(f"error: {args.multirun_dir} is not a directory", file=sys.stderr)
        return 2
    rows = collect(args.multirun_dir)
    if not rows:
        print(f"error: no metrics.json below {args.multirun_dir}", file=sys.stderr)
        return 2
    out = args.out or args.multirun_dir / "records.csv"
    write_csv(rows, out)
    print(f"{len(rows)} records from {len({r['job'] for r in rows})} jobs → {out}")
    print(format_summary(rows))
    return 0


if __name__ == "__main__":
    sys.exit(main())
