"""rl_vs_aqc/file_formats.py and the config's edge, by property: any records round-trip through JSON
(non-finite numbers as null), CSV and Parquet exactly; atomic writes leave the old file or the new
one, never a half; any generated override gives a config or one ConfigError line, never another
exception."""

import gzip
import json
import math

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from rl_vs_aqc import file_formats
from rl_vs_aqc.file_formats import RECORD_COLUMNS, RecordColumnsError

FLOAT_COLS = ("p_bar", "alpha2", "peak_norm", "peak_after_switch", "final_norm", "iae", "effort", "loss_rate",
              "mean_level")
INT_COLS = ("t_d", "seed", "train_seed", "channel_seed", "settling_step", "sector_violations", "diverged_step")
NULLABLE = {"train_seed", "settling_step", "diverged_step", "peak_after_switch", "mean_level", "effort"}

floats = st.floats(allow_nan=False, width=64)  # ±inf included; NaN has no equality to compare by
ints = st.integers(min_value=-(2**62), max_value=2**62)


@st.composite
def records(draw, finite=False):
    f = st.floats(allow_nan=False, allow_infinity=not finite, width=64)
    rec = {"controller": draw(st.text(st.characters(codec="utf-8", exclude_categories=("Cs",)), min_size=1,
                                      max_size=8)),
           "x0": draw(st.lists(f, min_size=1, max_size=3)), "stable": draw(st.booleans())}
    for k in FLOAT_COLS:
        rec[k] = draw(st.none() | f) if k in NULLABLE else draw(f)
    for k in INT_COLS:
        rec[k] = draw(st.none() | ints) if k in NULLABLE else draw(ints)
    return {k: rec[k] for k in RECORD_COLUMNS}


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(recs=st.lists(records(), min_size=0, max_size=6))
def test_records_round_trip_through_csv_and_parquet_exactly(tmp_path, recs):
    for name in ("r.csv", "r.csv.gz"):
        file_formats.write_records_csv(tmp_path / name, recs)
        assert file_formats.read_records_csv(tmp_path / name) == recs
    if recs:
        file_formats.write_records_parquet(tmp_path / "r.parquet", recs)
        assert file_formats.read_records_parquet(tmp_path / "r.parquet") == recs
    with gzip.open(tmp_path / "r.csv.gz", "rt") as f:  # really compressed, and a plain CSV inside
        assert f.readline().strip().split(",") == list(RECORD_COLUMNS)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(recs=st.lists(records(), min_size=1, max_size=6))
def test_records_round_trip_through_strict_json_with_non_finite_as_null(tmp_path, recs):
    file_formats.write_json(tmp_path / "metrics.json", {"records": recs})
    text = (tmp_path / "metrics.json").read_text()
    def non_finite(token):  # called by json for the tokens NaN, Infinity and -Infinity alone (not in strings)
        raise AssertionError(f"{token} in strict JSON")

    json.loads(text, parse_constant=non_finite)
    back = file_formats.read_records(tmp_path)
    assert back == file_formats.json_safe(recs)
    for a, b in zip(recs, back, strict=True):
        for k, v in a.items():
            if isinstance(v, float) and not math.isfinite(v):
                assert b[k] is None
    frame = file_formats.read_records(tmp_path, as_frame=True)
    assert list(frame.columns) == list(RECORD_COLUMNS) and len(frame) == len(recs)


def test_json_safe_by_hand():
    obj = {"a": [1.0, math.inf, (-math.inf, math.nan)], "b": {"c": math.nan, "d": "x"}, "e": 3, "f": True}
    want = {"a": [1.0, None, [None, None]], "b": {"c": None, "d": "x"}, "e": 3, "f": True}
    assert file_formats.json_safe(obj) == want


def test_a_record_or_a_header_with_other_columns_is_an_error(tmp_path):
    good = {k: 0 for k in RECORD_COLUMNS} | {"x0": [1.0], "controller": "aqc", "stable": True}
    for bad in ({**good, "extra": 1}, {k: v for k, v in good.items() if k != "iae"}):
        for write in (file_formats.write_records_csv, file_formats.write_records_parquet):
            with pytest.raises(RecordColumnsError, match="record 1"):
                write(tmp_path / "r.x", [good, bad])
            assert not (tmp_path / "r.x").exists()  # nothing written
    file_formats.write_records_csv(tmp_path / "ok.csv", [good])
    text = (tmp_path / "ok.csv").read_text()
    (tmp_path / "moved.csv").write_text(text.replace("iae", "IAE", 1))
    with pytest.raises(RecordColumnsError, match="unknown \\['IAE'\\], missing \\['iae'\\]") as e:
        file_formats.read_records_csv(tmp_path / "moved.csv")
    assert str(e.value).startswith(f"{tmp_path / 'moved.csv'}: columns ['controller', ")
    (tmp_path / "long.csv").write_text(text.rstrip("\n") + ",surplus\n")
    with pytest.raises(RecordColumnsError) as e:
        file_formats.read_records_csv(tmp_path / "long.csv")
    assert str(e.value) == f"{tmp_path / 'long.csv'}: a row has more cells than the 19 columns"
    labelled = "job," + text.replace("\n", "\n0_a,", 1).rstrip("\n") + ",surplus\n"  # a label column, then
    (tmp_path / "long2.csv").write_text(labelled)
    with pytest.raises(RecordColumnsError, match="more cells than the 20 columns"):
        file_formats.read_records_csv(tmp_path / "long2.csv")
    file_formats.write_records_parquet(tmp_path / "ok.parquet", [good])
    with pytest.raises(RecordColumnsError, match="not the record columns") as e:
        file_formats.read_records_parquet(tmp_path / "ok.parquet", columns=RECORD_COLUMNS[:-1])
    assert str(e.value).startswith(f"{tmp_path / 'ok.parquet'}: columns ['controller', ")
    # empty cells read back as None, booleans as booleans, x0 as floats
    row = file_formats.read_records_csv(tmp_path / "ok.csv")[0]
    assert row["stable"] is True and row["x0"] == [1.0] and isinstance(row["iae"], float)
    assert isinstance(row["t_d"], int) and row["controller"] == "aqc"


def test_records_of_a_large_run_are_read_from_the_file_metrics_names(tmp_path):
    rec = {k: 1 for k in RECORD_COLUMNS} | {"x0": [0.5, 2.0], "controller": "ac", "stable": False, "iae": 0.25}
    file_formats.write_records_parquet(tmp_path / file_formats.RECORDS_FILE, [rec, rec])
    m = {"records": None, "records_file": file_formats.RECORDS_FILE}
    assert file_formats.read_records(tmp_path, m) == [rec, rec]
    file_formats.write_records_csv(tmp_path / "records.csv.gz", [rec])
    assert file_formats.read_records(tmp_path, {"records": None, "records_file": "records.csv.gz"}) == [rec]


def test_atomic_writes_leave_the_old_file_or_the_new_one(tmp_path):
    path = tmp_path / "f.txt"
    file_formats.write_text(path, "old")
    with pytest.raises(RuntimeError), file_formats.atomic_write(path) as tmp:
        tmp.write_text("half")
        raise RuntimeError("interrupted")
    assert path.read_text() == "old" and list(tmp_path.iterdir()) == [path]
    file_formats.copy_file(path, tmp_path / "g.txt")
    assert (tmp_path / "g.txt").read_text() == "old"
    d = tmp_path / "dir"
    with file_formats.atomic_dir(d) as tmp:
        (tmp / "a").write_text("1")
    assert (d / "a").read_text() == "1"
    with pytest.raises(RuntimeError), file_formats.atomic_dir(d) as tmp:
        (tmp / "b").write_text("2")
        raise RuntimeError
    assert sorted(p.name for p in d.iterdir()) == ["a"]  # the old directory, whole
    with file_formats.atomic_dir(d):  # nothing written: the old one stays
        pass
    assert (d / "a").exists() and sorted(p.name for p in tmp_path.iterdir()) == ["dir", "f.txt", "g.txt"]
    with file_formats.atomic_dir(d) as tmp:  # something written: it replaces the old one
        (tmp / "c").write_text("3")
    assert sorted(p.name for p in d.iterdir()) == ["c"]
    assert json.loads(file_formats.json.dumps({"x": 1})) == {"x": 1}


def test_cat_trajectories_fills_what_a_policy_does_not_write_with_nan():
    import torch
    from tensordict import TensorDict

    a = TensorDict({"x": torch.zeros(2, 3, 2), "K": torch.ones(2, 3, 1, 2)}, batch_size=[2])
    b = TensorDict({"x": torch.ones(1, 3, 2)}, batch_size=[1])
    both = file_formats.cat_trajectories([a, b])
    assert both.batch_size == (3,) and torch.isnan(both["K"][2]).all() and not torch.isnan(both["K"][:2]).any()
    assert torch.equal(both["x"], torch.cat([a["x"], b["x"]]))
    assert file_formats.cat_trajectories([]) is None and file_formats.cat_trajectories([a]) is a


# ------------------------------------------------------------------ the config's edge, by property
KEYS = ["p_bar", "alpha2", "t_d", "x0", "seed", "eval.horizon", "eval.n_seeds", "eval.tol", "eval.x_div",
        "eval.tail_fraction", "eval.chunk", "eval.shard", "eval.fused", "train.frames", "train.gamma", "train.tau",
        "train.alpha2", "train.p_bar", "train.x0_low", "train.selection_states", "quantizer.mu", "quantizer.a_hat",
        "quantizer.m_phi", "quantizer.j_min", "quantizer.rule", "controller.gamma", "controller.k_on",
        "channel.burst_len", "channel.model", "seeds", "certify", "sb3_trusted", "plant.A"]
scalar = st.one_of(st.integers(-10**6, 10**6).map(str), st.floats(allow_nan=True, width=64).map(
    lambda v: "nan" if v != v else ("inf" if v == math.inf else "-inf" if v == -math.inf else repr(v))),
    st.sampled_from(["null", "true", "false", "abc", "'x y'", "[]", "auto", "fixed", "bernoulli"]))
value = st.one_of(scalar, st.lists(scalar, max_size=3).map(lambda v: "[" + ",".join(v) + "]"),
                  st.lists(st.lists(scalar, max_size=3).map(lambda v: "[" + ",".join(v) + "]"), max_size=2).map(
                      lambda v: "[" + ",".join(v) + "]"))


def _config_or_one_line(overrides):
    from hydra.errors import HydraException
    from omegaconf.errors import OmegaConfBaseException

    from rl_vs_aqc.api import compose_config
    from rl_vs_aqc.config import ConfigError, RunConfig

    over = [f"{k}={v}" for k, v in overrides]
    try:
        cfg, _ = compose_config(over)
    except ConfigError as e:
        assert "\n" not in str(e) and str(e).startswith(f"{e.key}=")  # the key, the value, what is allowed
    except (HydraException, OmegaConfBaseException):
        pass  # Hydra's own grammar and type errors (its message names the key)
    else:
        assert isinstance(cfg, RunConfig)


OVERRIDES = st.lists(st.tuples(st.sampled_from(KEYS), value), min_size=1, max_size=3)


@settings(max_examples=15, deadline=None)  # a Hydra composition each: ~0.3 s
@given(overrides=OVERRIDES)
def test_any_override_gives_a_config_or_one_line_naming_a_key(overrides):
    _config_or_one_line(overrides)


@pytest.mark.slow
@settings(max_examples=400, deadline=None)
@given(overrides=OVERRIDES)
def test_any_override_gives_a_config_or_one_line_naming_a_key_many(overrides):
    _config_or_one_line(overrides)


def test_file_formats_by_hand(tmp_path):
    """What the files hold, byte for byte where it is a choice: JSON indented by one space, CSV rows
    that keep a field's \\r and \\n, Parquet's typed columns (float64, int64, bool, list<double>) with
    zstd compression, and an empty records frame that still has the columns."""
    import pyarrow.parquet as pq

    file_formats.write_json(tmp_path / "a.json", {"a": [1, math.inf], "b": "x"})
    assert (tmp_path / "a.json").read_text() == '{\n "a": [\n  1,\n  null\n ],\n "b": "x"\n}'
    file_formats.write_json(tmp_path / "b.json", {"a": [1]}, indent=None)
    assert (tmp_path / "b.json").read_text() == '{"a": [1]}'
    rec = {k: 0 for k in RECORD_COLUMNS} | {"x0": [0.1, -2.0], "stable": True, "controller": "a\r\nb\rc\n",
                                            "p_bar": 0.0, "train_seed": None}
    for name in ("r.csv", "r.csv.gz"):
        file_formats.write_records_csv(tmp_path / name, [rec])
        assert file_formats.read_records_csv(tmp_path / name) == [rec]
    file_formats.write_records_parquet(tmp_path / "r.parquet", [rec, {**rec, "p_bar": 1}])
    schema = pq.read_schema(tmp_path / "r.parquet")
    types = {f.name: str(f.type) for f in schema}
    assert types["p_bar"] == "double" and types["t_d"] == "int64" and types["train_seed"] == "int64"
    assert types["stable"] == "bool" and types["x0"] == "list<element: double>" and types["controller"] == "string"
    back = file_formats.read_records_parquet(tmp_path / "r.parquet")
    assert isinstance(back[1]["p_bar"], float) and back[1]["p_bar"] == 1.0
    meta = pq.ParquetFile(tmp_path / "r.parquet").metadata
    assert meta.row_group(0).column(0).compression == "ZSTD"
    file_formats.write_json(tmp_path / "metrics.json", {"records": []})
    frame = file_formats.read_records(tmp_path, as_frame=True)
    assert list(frame.columns) == list(RECORD_COLUMNS) and len(frame) == 0
