"""Small file helpers: strict JSON (non-finite numbers become null) and tidy record CSVs, each
written atomically (a temporary file, then a rename)."""

from __future__ import annotations

import csv
import gzip
import json
import math
import os
from collections.abc import Iterable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

RECORDS_FILE = "records.csv.gz"
# one rollout's record, in CSV column order (x0 as space-separated numbers, null as an empty cell)
RECORD_COLUMNS = ("controller", "p_bar", "alpha2", "t_d", "x0", "seed", "train_seed", "channel_seed",
                  "stable", "peak_norm", "peak_after_switch", "final_norm", "settling_step", "iae", "effort",
                  "loss_rate", "sector_violations", "mean_level", "diverged_step")
_INT = {"t_d", "seed", "train_seed", "channel_seed", "settling_step", "sector_violations", "diverged_step"}
_FLOAT = {"p_bar", "alpha2", "peak_norm", "peak_after_switch", "final_norm", "iae", "effort", "loss_rate", "mean_level"}


def json_safe(obj: Any) -> Any:
    """A copy with every non-finite float replaced by None (JSON has no NaN or inf)."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [json_safe(v) for v in obj]
    return obj


@contextmanager
def atomic_write(path: Path) -> Iterator[Path]:
    """A temporary path beside ``path`` to write to, renamed onto ``path`` when the block ends
    (removed if it raises), so a reader never sees a half-written file."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    try:
        yield tmp
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    os.replace(tmp, path)


def write_json(path: Path, obj: Any, indent: int | None = 1) -> None:
    """Write strict JSON to ``path`` atomically."""
    with atomic_write(path) as tmp:
        tmp.write_text(json.dumps(json_safe(obj), indent=indent, allow_nan=False))


def csv_row(rec: dict) -> dict:
    """A record as CSV cells: x0 as space-separated numbers, booleans as true/false, null as ''."""
    out = {}
    for k, v in rec.items():
        if k == "x0":
            v = " ".join(f"{c:g}" for c in v)
        elif isinstance(v, bool):
            v = "true" if v else "false"
        out[k] = "" if v is None else v
    return out


def write_records_csv(path: Path, records: Iterable[dict], columns: tuple[str, ...] = RECORD_COLUMNS) -> None:
    """Records as a CSV (gzip-compressed when the name ends in .gz), written atomically."""
    path = Path(path)
    with atomic_write(path) as tmp:
        opener = gzip.open(tmp, "wt", newline="", compresslevel=3) if path.suffix == ".gz" else open(
            tmp, "w", newline="")
        with opener as f:
            w = csv.DictWriter(f, fieldnames=columns, extrasaction="ignore")
            w.writeheader()
            w.writerows(csv_row(r) for r in records)


def _parse(key: str, cell: str) -> Any:
    if cell == "":
        return None
    if key == "stable":
        return cell == "true"
    if key in _INT:
        return int(cell)
    if key in _FLOAT:
        return float(cell)
    if key == "x0":
        return [float(c) for c in cell.split()]
    return cell


def read_records_csv(path: Path) -> list[dict]:
    """The records of :func:`write_records_csv`, with their types back."""
    path = Path(path)
    opener = gzip.open(path, "rt", newline="") if path.suffix == ".gz" else open(path, newline="")
    with opener as f:
        return [{k: _parse(k, v) for k, v in row.items()} for row in csv.DictReader(f)]


def read_records(run_dir: Path, metrics: dict | None = None) -> list[dict]:
    """A run's records: from ``metrics.json`` (or its already loaded ``metrics``), or from the CSV it
    names for large runs."""
    m = metrics if metrics is not None else json.loads((Path(run_dir) / "metrics.json").read_text())
    return m["records"] if m.get("records") is not None else read_records_csv(Path(run_dir) / m["records_file"])
