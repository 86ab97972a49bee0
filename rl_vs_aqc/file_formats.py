"""Small file helpers: strict JSON (non-finite numbers become null) and tidy record CSVs, each
written atomically (a temporary file, then a rename). A record CSV round-trips exactly: floats
(x0's components included) are written as Python's shortest repr, which reads back to the same
double; a record with keys other than the file's columns, or a file whose header is not the
expected columns, is an error (:class:`RecordColumnsError`), never a silently dropped field."""

from __future__ import annotations

import csv
import gzip
import json
import math
import os
import shutil
from collections.abc import Iterable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

RECORDS_FILE = "records.parquet"  # a large run's records (Parquet, pyarrow); older runs have records.csv.gz
# one rollout's record, in CSV column order (x0 as space-separated reprs, null as an empty cell)
RECORD_COLUMNS = ("controller", "p_bar", "alpha2", "t_d", "x0", "seed", "train_seed", "channel_seed",
                  "stable", "peak_norm", "peak_after_switch", "final_norm", "settling_step", "iae", "effort",
                  "loss_rate", "sector_violations", "mean_level", "diverged_step")
_INT = {"t_d", "seed", "train_seed", "channel_seed", "settling_step", "sector_violations", "diverged_step"}
TEXT_LABELS = ("job", "scenario")  # an aggregate's text labels; its other label columns are overrides
_FLOAT = {"p_bar", "alpha2", "peak_norm", "peak_after_switch", "final_norm", "iae", "effort", "loss_rate", "mean_level"}


class RecordColumnsError(ValueError):
    """Records and columns that do not match: a field would be lost or invented."""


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
        os.replace(tmp, path)
    except BaseException:  # interrupted, or the disk is full: the temporary file goes too
        tmp.unlink(missing_ok=True)
        raise


@contextmanager
def atomic_dir(path: Path) -> Iterator[Path]:
    """A temporary directory beside ``path`` to write into, renamed onto ``path`` (replacing it) when
    the block ends if anything was written, and removed if the block raises or wrote nothing."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    try:
        yield tmp
        if any(tmp.iterdir()):
            shutil.rmtree(path, ignore_errors=True)
            os.replace(tmp, path)
        else:
            tmp.rmdir()
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


TRAJECTORY_PARTS = "trajectories"  # a large run's asked-for trajectories: float32 parts, one per chunk


def cat_trajectories(tds: list) -> Any:
    """The rollouts of several controllers in one TensorDict; an entry some policy does not write
    (the gain K of a policy without one) is NaN for its rollouts."""
    import torch

    if not tds:
        return None
    if len(tds) == 1:
        return tds[0]
    keys = {k: td[k] for td in tds for k in td.keys()}
    for td in tds:
        for k, like in keys.items():
            if k not in td.keys():
                td.set(k, torch.full((td.batch_size[0], *like.shape[1:]), math.nan, dtype=like.dtype))
    return torch.cat(tds)


class UntrustedFileError(ValueError):
    """A file from a run directory that could run code when read, or a name that leaves its directory."""


def save_tensordict(path: Path, td: Any) -> None:
    """A TensorDict as plain tensors (``{"batch_size", "tensors"}``, nested dicts of tensors), written
    atomically, so :func:`load_tensordict` reads it with ``weights_only=True``: no unpickling."""
    import torch

    with atomic_write(Path(path)) as tmp:
        torch.save({"batch_size": list(td.batch_size), "tensors": td.to_dict()}, tmp)


def load_tensordict(path: Path) -> Any:
    """The TensorDict :func:`save_tensordict` wrote, read with ``weights_only=True`` (a file that needs
    unpickling, such as a pickled TensorDict, raises :class:`UntrustedFileError` and runs nothing)."""
    import pickle

    import torch
    from tensordict import TensorDict

    try:
        d = torch.load(path, weights_only=True)
        return TensorDict(d["tensors"], batch_size=d["batch_size"])
    except (pickle.UnpicklingError, RuntimeError, KeyError, TypeError, ValueError, EOFError) as e:
        raise UntrustedFileError(f"{path}: not a plain-tensor trajectory file; refused without unpickling "
                                 f"it ({type(e).__name__})") from None


# the pickle opcodes that build plain data (numbers, strings, bytes, None, booleans, tuples, lists,
# dicts, sets) and move it on the stack or memo: every other opcode (GLOBAL, STACK_GLOBAL, REDUCE,
# BUILD, INST, OBJ, NEWOBJ*, EXT*, PERSID*, or one a later protocol adds) imports, calls or builds an object
_DATA_OPCODES = frozenset({
    "PROTO", "FRAME", "STOP", "MARK", "POP", "POP_MARK", "DUP", "GET", "BINGET", "LONG_BINGET", "PUT",
    "BINPUT", "LONG_BINPUT", "MEMOIZE", "NONE", "NEWTRUE", "NEWFALSE", "INT", "BININT", "BININT1",
    "BININT2", "LONG", "LONG1", "LONG4", "FLOAT", "BINFLOAT", "STRING", "BINSTRING", "SHORT_BINSTRING",
    "UNICODE", "SHORT_BINUNICODE", "BINUNICODE", "BINUNICODE8", "BINBYTES", "SHORT_BINBYTES",
    "BINBYTES8", "BYTEARRAY8", "EMPTY_TUPLE", "TUPLE", "TUPLE1", "TUPLE2", "TUPLE3", "EMPTY_LIST",
    "APPEND", "APPENDS", "LIST", "EMPTY_DICT", "DICT", "SETITEM", "SETITEMS", "EMPTY_SET", "ADDITEMS",
    "FROZENSET"})
ARCHIVE_DATA = (".json", ".memmap")  # what a training checkpoint's members are, besides plain-data pickles


def plain_data_pickle(data: bytes) -> bool:
    """Whether a pickle builds plain data only (each opcode one of :data:`_DATA_OPCODES`), read by
    ``pickletools`` opcode by opcode: nothing is unpickled."""
    import pickletools

    try:
        return all(op.name in _DATA_OPCODES for op, _, _ in pickletools.genops(data))
    except Exception:  # noqa: BLE001 (a malformed pickle is not plain data, whatever genops raises)
        return False


def check_archive(path: Path) -> None:
    """A training checkpoint (TorchRL's ``Checkpoint`` archive, a zip) holds data only: every member a
    relative path inside it, and a ``.json`` or ``.memmap`` file or a plain-data pickle (TorchRL
    writes each replay buffer's empty prefetch queue as one, and TorchRL and tensordict unpickle what
    they find there). Else :class:`UntrustedFileError` naming the member; nothing is unpickled."""
    import zipfile
    from pathlib import PurePosixPath

    with zipfile.ZipFile(path) as archive:
        for info in archive.infolist():
            name, parts = info.filename, PurePosixPath(info.filename)
            if parts.is_absolute() or ".." in parts.parts or "\\" in name:
                raise UntrustedFileError(f"{path}: its member {name!r} leaves the archive; refused")
            if info.is_dir() or name.endswith(ARCHIVE_DATA):
                continue
            if not (name.endswith(".pkl") and plain_data_pickle(archive.read(info))):
                raise UntrustedFileError(f"{path}: its member {name!r} is not data (.json, .memmap or a "
                                         "plain-data pickle) and could run code when read; refused")


def inside_dir(root: Path, name: str) -> Path:
    """``root/name`` when ``name`` is a plain file name (no separator) that resolves directly inside
    ``root`` (not '', '.', '..', nor a link out of it); else :class:`UntrustedFileError`."""
    root = Path(root)
    if not isinstance(name, str) or Path(name).name != name or (root / name).resolve().parent != root.resolve():
        raise UntrustedFileError(f"{root}: the file name {name!r} leaves its directory; refused")
    return root / name


def read_trajectories(run_dir: Path) -> Any:
    """A run's trajectories as one TensorDict indexed like its records: ``trajectories.pt`` (float64,
    runs of at most 10,000 rollouts, or an experiment's), or the float32 parts under
    ``trajectories/`` that a large run with ``eval.trajectories=true`` writes chunk by chunk. Every
    file is read as plain tensors (``weights_only=True``) and every part's name must stay inside
    ``trajectories/``: a run directory someone sends runs no code and reads nothing outside itself
    (:class:`UntrustedFileError`)."""
    run_dir = Path(run_dir)
    if (run_dir / "trajectories.pt").exists():
        return load_tensordict(run_dir / "trajectories.pt")
    parts_dir = run_dir / TRAJECTORY_PARTS
    index = json.loads((parts_dir / "index.json").read_text())
    return cat_trajectories([load_tensordict(inside_dir(parts_dir, p["file"])) for p in index["parts"]])


def write_text(path: Path, text: str) -> None:
    """Write ``text`` to ``path`` atomically."""
    with atomic_write(path) as tmp:
        tmp.write_text(text)


def copy_file(src: Path, dst: Path) -> None:
    """Copy ``src`` onto ``dst`` atomically."""
    with atomic_write(dst) as tmp:
        shutil.copyfile(src, tmp)


def write_json(path: Path, obj: Any, indent: int | None = 1) -> None:
    """Write strict JSON to ``path`` atomically."""
    with atomic_write(path) as tmp:
        tmp.write_text(json.dumps(json_safe(obj), indent=indent, allow_nan=False))


def csv_row(rec: dict) -> dict:
    """A record as CSV cells: x0 as space-separated reprs, floats as repr (exact round trip),
    booleans as true/false, null as ''."""
    out = {}
    for k, v in rec.items():
        if k == "x0":
            v = " ".join(repr(float(c)) for c in v)
        elif isinstance(v, bool):
            v = "true" if v else "false"
        elif isinstance(v, float):
            v = repr(v)
        out[k] = v  # None: csv writes an empty cell
    return out


def _checked(records: Iterable[dict], columns: tuple[str, ...]) -> Iterator[dict]:
    """The records, each checked to have exactly ``columns`` (:class:`RecordColumnsError` otherwise)."""
    want = set(columns)
    for i, r in enumerate(records):
        if r.keys() != want:
            extra, missing = sorted(set(r) - want), sorted(want - set(r))
            raise RecordColumnsError(f"record {i} does not match the columns: unknown {extra}, missing {missing}")
        yield r


def write_records_csv(path: Path, records: Iterable[dict], columns: tuple[str, ...] = RECORD_COLUMNS) -> None:
    """Records as a CSV (gzip-compressed when the name ends in .gz), written atomically; every record
    must have exactly ``columns`` (:class:`RecordColumnsError` otherwise, and nothing is written)."""
    path = Path(path)
    with atomic_write(path) as tmp:
        opener = gzip.open(tmp, "wt", newline="", compresslevel=3) if path.suffix == ".gz" else open(
            tmp, "w", newline="")
        with opener as f:
            w = csv.DictWriter(f, fieldnames=columns)
            w.writeheader()
            w.writerows(map(csv_row, _checked(records, columns)))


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


def label_text(value: Any) -> str:
    """A sweep label's value (a Hydra override's) as YAML flow text, the form :func:`_label` reads."""
    import yaml

    return yaml.safe_dump(value, default_flow_style=True, width=math.inf).removesuffix("\n...\n").strip()


def _label(key: str, cell: str | None) -> Any:
    """A label cell read back: ``job`` and ``scenario`` as text, an override's value as YAML."""
    import yaml

    return cell if key in TEXT_LABELS or cell is None else yaml.safe_load(cell)  # YAML reads "" as None


def _labels(path: Path, got: tuple[str, ...], columns: tuple[str, ...]) -> tuple[str, ...]:
    """The label columns before ``columns`` in a table's header (an aggregate's job, scenario and
    overrides; none in a run's own records); any other header raises :class:`RecordColumnsError`."""
    n = len(got) - len(columns)
    if n < 0 or got[n:] != tuple(columns) or set(got[:n]) & set(columns):
        raise RecordColumnsError(f"{path}: columns {list(got)} are not the record columns: unknown "
                                 f"{sorted(set(got) - set(columns))}, missing {sorted(set(columns) - set(got))}")
    return got[:n]


def read_records_csv(path: Path, columns: tuple[str, ...] = RECORD_COLUMNS) -> list[dict]:
    """The records of :func:`write_records_csv`, with their types back; label columns before the
    record columns (an aggregate's) come back by :func:`_label`; any other header (an unknown or a
    missing column) raises :class:`RecordColumnsError`."""
    path = Path(path)
    opener = gzip.open(path, "rt", newline="") if path.suffix == ".gz" else open(path, newline="")
    with opener as f:
        reader = csv.DictReader(f)
        labels = _labels(path, tuple(reader.fieldnames or ()), columns)
        rows = [{k: _label(k, v) if k in labels else _parse(k, v) for k, v in row.items()} for row in reader]
    if any(None in row for row in rows):  # a row with more cells than the header
        raise RecordColumnsError(f"{path}: a row has more cells than the {len(labels) + len(columns)} columns")
    return rows


def _arrow_schema(columns: tuple[str, ...] = RECORD_COLUMNS):
    import pyarrow as pa

    def kind(k: str):
        if k == "x0":
            return pa.list_(pa.float64())
        if k == "stable":
            return pa.bool_()
        if k in _INT:
            return pa.int64()
        if k in _FLOAT:
            return pa.float64()
        return pa.string()
    return pa.schema([(k, kind(k)) for k in columns])


def write_records_parquet(path: Path, records: list[dict], columns: tuple[str, ...] = RECORD_COLUMNS) -> None:
    """Records as a Parquet file (pyarrow, typed columns, nulls kept), written atomically; every
    record must have exactly ``columns`` (:class:`RecordColumnsError` otherwise)."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    for _ in _checked(records, columns):
        pass
    table = pa.Table.from_pylist(records, schema=_arrow_schema(columns))
    with atomic_write(Path(path)) as tmp:
        pq.write_table(table, tmp, compression="zstd")


def read_records_parquet(path: Path, columns: tuple[str, ...] = RECORD_COLUMNS) -> list[dict]:
    """The records of :func:`write_records_parquet`, exactly; label columns before the record
    columns come back by :func:`_label`; any other schema raises :class:`RecordColumnsError`."""
    import pyarrow.parquet as pq

    table = pq.read_table(path)
    labels = _labels(Path(path), tuple(table.column_names), columns)
    rows = table.to_pylist()
    return [{k: _label(k, v) if k in labels else v for k, v in r.items()} for r in rows] if labels else rows


def read_records(run_dir: Path, metrics: dict | None = None, as_frame: bool = False):
    """A run's records: from ``metrics.json`` (or its already loaded ``metrics``), or from the file it
    names for large runs (``records.parquet``; ``records.csv.gz`` of older runs); a list of dicts, or
    with ``as_frame`` a pandas DataFrame, a row per rollout."""
    m = metrics if metrics is not None else json.loads((Path(run_dir) / "metrics.json").read_text())
    if m.get("records") is not None:
        records = m["records"]
    else:
        f = Path(run_dir) / m["records_file"]
        records = read_records_parquet(f) if f.suffix == ".parquet" else read_records_csv(f)
    if as_frame:
        import pandas as pd

        return pd.DataFrame(records, columns=list(RECORD_COLUMNS))
    return records
