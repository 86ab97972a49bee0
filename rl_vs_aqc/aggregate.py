"""Gather a Hydra multirun: its runs and its rollouts as tables (CSV or Parquet), and a summary.

:func:`read_sweep` gives the multirun as a pandas DataFrame: one row per run (job) with its
overrides as columns beside its summary per controller (P(✓), α2 edge, stable fraction, median
IAE), or with ``records=True`` one row per rollout. ``python -m rl_vs_aqc.aggregate MULTIRUN_DIR
[--out FILE.csv|FILE.parquet] [--partial]`` writes the same two tables, ``records.csv`` (or the
``--out`` file: CSV or Parquet by its suffix; :func:`rl_vs_aqc.file_formats.read_records_csv` and
``read_records_parquet`` read it back, labels and records typed) and ``runs.csv`` beside it (or
``runs.parquet``), and prints the stable fraction, median settling step, largest peak and median
IAE per controller × p̄ × α2 over all jobs.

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

import yaml

from rl_vs_aqc.config.compose import parse_overrides
from rl_vs_aqc.file_formats import (
    RECORD_COLUMNS,
    TEXT_LABELS,
    atomic_write,
    label_text,
    read_records,
    write_json,
    write_records_csv,
    write_records_parquet,
)
from rl_vs_aqc.report.sweep import run_summary
from rl_vs_aqc.run.records import summarize

COLUMNS = (*TEXT_LABELS, *RECORD_COLUMNS)  # an aggregate's records, before its overrides are added


def jobs(multirun_dir: Path) -> dict[str, dict]:
    """Each job's ``metrics.json`` below ``multirun_dir``, by its directory (relative)."""
    return {str(p.parent.relative_to(multirun_dir)): json.loads(p.read_text())
            for p in sorted(Path(multirun_dir).rglob("metrics.json"))}


def records_of(found: dict[str, dict], multirun_dir: Path) -> list[dict]:
    """The records of the jobs ``found`` below ``multirun_dir``, each tagged with its job and scenario."""
    return [{"job": job, "scenario": m["scenario"], **r} for job, m in found.items()
            for r in read_records(Path(multirun_dir) / job, m)]


def overrides_of(multirun_dir: Path, job: str) -> dict:
    """The job's Hydra overrides (``<job>/.hydra/overrides.yaml``: ``key=value``), values as YAML
    (``p_bar=0.3`` → 0.3, ``alpha2=[1,2]`` → [1, 2]); ``+``/``++``/``~`` prefixes dropped."""
    f = Path(multirun_dir) / job / ".hydra" / "overrides.yaml"
    return parse_overrides((yaml.safe_load(f.read_text()) or []) if f.is_file() else [])


def sweep_tables(multirun_dir: Path, found: dict[str, dict], records: bool = False
                 ) -> tuple[list[dict], list[dict], list[str]]:
    """One pass over the jobs: the runs' rows of :func:`read_sweep`, the rollouts' rows (with
    ``records``; else empty) and the override keys (in first-seen order). A rollout's row holds the
    overrides that are not record columns (an override of ``p_bar``, ``alpha2``, ``t_d`` or
    ``seed`` is the record's own column there)."""
    overrides = {job: overrides_of(multirun_dir, job) for job in found}
    keys = list(dict.fromkeys(k for o in overrides.values() for k in o if k not in TEXT_LABELS))
    per_rollout = [k for k in keys if k not in RECORD_COLUMNS]  # p_bar=…: the records' own column there
    runs, rollouts = [], []
    for job, m in found.items():
        labels = {"job": job, "scenario": m["scenario"]}
        recs = read_records(Path(multirun_dir) / job, m)
        runs.append({**labels, **{k: overrides[job].get(k) for k in keys}, **run_summary(recs)})
        if records:
            mine = {**labels, **{k: overrides[job].get(k) for k in per_rollout}}
            rollouts += [{**mine, **r} for r in recs]
    return runs, rollouts, keys


def read_sweep(multirun_dir: Path, records: bool = False, partial: bool = False):
    """A Hydra multirun as a pandas DataFrame: one row per run (``job``, ``scenario``, each override,
    then :func:`run_summary`'s columns), or with ``records`` one row per rollout (the labels, then
    the record columns). A multirun that is not whole (:func:`shard_problems`) raises ValueError
    unless ``partial``."""
    import pandas as pd

    found = jobs(multirun_dir)
    problems = shard_problems(found)
    if problems and not partial:
        raise ValueError(f"{multirun_dir} is not whole: {'; '.join(problems)} (partial=True reads it anyway)")
    runs, rollouts, _ = sweep_tables(multirun_dir, found, records)
    return pd.DataFrame(rollouts if records else runs)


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


def write_tables(multirun_dir: Path, found: dict[str, dict], out: Path) -> tuple[list[dict], Path]:
    """The sweep's rollouts into ``out`` (CSV, or Parquet for a ``.parquet`` name; overrides as
    YAML text, which the record readers parse back) and its runs, :func:`read_sweep`'s table, beside
    it (``runs.csv`` / ``runs.parquet``; an override column holding lists as YAML text): the
    rollouts' rows and the runs' path."""
    import pandas as pd

    runs, rollouts, keys = sweep_tables(multirun_dir, found, records=True)
    parquet = out.suffix == ".parquet"
    if rollouts:
        labels = [k for k in keys if k not in RECORD_COLUMNS]
        as_text = [{**r, **{k: label_text(r[k]) for k in labels}} for r in rollouts]
        write = write_records_parquet if parquet else write_records_csv
        write(out, as_text, (*TEXT_LABELS, *labels, *RECORD_COLUMNS))
    table = pd.DataFrame(runs)
    for k in keys:  # an override column of scalars stays typed; one holding lists is YAML text
        if not all(v is None or isinstance(v, bool | int | float | str) for v in table[k]):
            table[k] = [label_text(v) for v in table[k]]
    path = out.with_name("runs.parquet" if parquet else "runs.csv")
    if rollouts:
        with atomic_write(path) as tmp:
            table.to_parquet(tmp, index=False) if parquet else table.to_csv(tmp, index=False)
    return rollouts, path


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
    ap.add_argument("--out", type=Path, default=None,
                    help="the rollouts' table, CSV or .parquet (default MULTIRUN_DIR/records.csv); runs.csv beside")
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
    out = args.out or args.multirun_dir / "records.csv"
    if found:
        out.parent.mkdir(parents=True, exist_ok=True)
    rows, runs = write_tables(args.multirun_dir, found, out)
    if not rows:
        print(f"error: no metrics.json below {args.multirun_dir}", file=sys.stderr)
        return 2
    write_json(out.with_name("aggregate.json"), {"records": out.name, "runs": runs.name, "jobs": sorted(found),
                                                 "partial": bool(problems), "problems": problems})
    if problems:
        print(f"PARTIAL aggregate (--partial): {'; '.join(problems)}")
    print(f"{len(rows)} records from {len({r['job'] for r in rows})} jobs → {out}")
    print(format_summary(rows))
    return 0


if __name__ == "__main__":
    sys.exit(main())
