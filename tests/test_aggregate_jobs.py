"""The aggregator on job directories written here (fast; the real multiruns are in test_aggregate.py):
the table it writes, and its check that a multirun is whole."""

import csv
import json

from rl_vs_aqc.aggregate import collect, format_summary, main, shard_problems
from rl_vs_aqc.file_formats import RECORD_COLUMNS, read_records_csv


def _record(controller="aqc", p_bar=0.3, stable=True, settle=12, iae=2.5, peak=3.0):
    rec = {k: 0 for k in RECORD_COLUMNS}
    return rec | {"controller": controller, "p_bar": p_bar, "alpha2": 2.0, "x0": [1.0, -1.0], "stable": stable,
                  "settling_step": settle, "iae": iae, "peak_norm": peak, "train_seed": None}


def test_aggregate_refuses_an_empty_dir(tmp_path, capsys):
    assert main([str(tmp_path)]) == 2
    assert "no metrics.json" in capsys.readouterr().err


def _job(shard=None, **cfg):
    config = {"p_bar": 0.3, "seed": 0, "eval": {"horizon": 40, "shard": shard}, **cfg}
    return {"config": config, "scenario": "aqc", "records": []}


def test_shards_must_be_0_to_n_minus_1_once_each_per_configuration(capsys):
    from rl_vs_aqc.aggregate import shard_problems

    whole = {"0_a": _job([0, 2]), "1_a": _job([1, 2]), "2_b": _job([0, 2], p_bar=0.6), "3_b": _job([1, 2], p_bar=0.6),
             "4_c": _job(None, seed=1)}
    assert shard_problems(whole) == []  # two sharded grids (p̄ = 0.3, 0.6) and an unsharded run
    missing = {k: v for k, v in whole.items() if k != "3_b"}
    assert shard_problems(missing) == ["jobs 2_b: shard 1 of 2 missing"]
    assert shard_problems({**whole, "5_a": _job([1, 2])}) == ["jobs 0_a, 1_a, 5_a: shard 1 of 2 doubled"]
    assert shard_problems({**whole, "5_c": _job(None, seed=1)}) == [
        "jobs 4_c, 5_c: shard 0 of 1 doubled (a job run twice)"]
    mixed = {"0_a": _job([0, 2]), "1_a": _job([1, 3]), "2_a": _job([2, 3])}
    assert shard_problems(mixed) == ["jobs 0_a, 1_a, 2_a split one grid into 2 and 3 shards"]
    # a shard run with another configuration is not that grid's shard: both grids then lack shards
    other = {"0_a": _job([0, 2]), "1_a": _job([1, 2], seed=7)}
    assert shard_problems(other) == ["jobs 0_a: shard 1 of 2 missing", "jobs 1_a: shard 0 of 2 missing"]


def _write(root, name, m):
    (root / name).mkdir(parents=True)
    (root / name / "metrics.json").write_text(json.dumps(m))


def test_main_writes_one_table_of_every_jobs_records(tmp_path, capsys):
    a = _job([0, 2]) | {"records": [_record(iae=1.0), _record(stable=False, settle=None, iae=4.0, peak=1e7)]}
    b = _job([1, 2]) | {"records": [_record(controller="ac", p_bar=0.3, iae=3.0)], "scenario": "ac"}
    _write(tmp_path, "0_x", a)
    _write(tmp_path, "sub/1_x", b)
    assert main([str(tmp_path)]) == 0
    with open(tmp_path / "records.csv") as f:
        rows = list(csv.DictReader(f))
    assert [r["job"] for r in rows] == ["0_x", "0_x", "sub/1_x"] and [r["scenario"] for r in rows] == [
        "aqc", "aqc", "ac"]
    assert list(rows[0]) == ["job", "scenario", *RECORD_COLUMNS] and rows[1]["stable"] == "false"
    mark = json.loads((tmp_path / "aggregate.json").read_text())
    assert mark == {"records": "records.csv", "runs": "runs.csv", "jobs": ["0_x", "sub/1_x"], "partial": False,
                    "problems": []}
    # the project's own reader loads the aggregate's table: labels as text, records typed
    assert read_records_csv(tmp_path / "records.csv") == [{"job": "0_x", "scenario": "aqc", **a["records"][0]},
                                                         {"job": "0_x", "scenario": "aqc", **a["records"][1]},
                                                         {"job": "sub/1_x", "scenario": "ac", **b["records"][0]}]
    out = capsys.readouterr().out
    assert "3 records from 2 jobs" in out and "PARTIAL" not in out
    assert collect(tmp_path) == [{"job": "0_x", "scenario": "aqc", **a["records"][0]},
                                 {"job": "0_x", "scenario": "aqc", **a["records"][1]},
                                 {"job": "sub/1_x", "scenario": "ac", **b["records"][0]}]
    # the summary: per controller/p̄/α2, n, the stable fraction, median settling, max peak, median IAE
    table = format_summary(collect(tmp_path)).splitlines()
    aqc = next(ln for ln in table if ln.startswith("aqc/0.3/2.0")).split()
    assert aqc[1:] == ["2", "0.500", "12", "1e+07", "2.5"]
    ac = next(ln for ln in table if ln.startswith("ac/0.3/2.0")).split()
    assert ac[1:] == ["1", "1.000", "12", "3", "3"]
    # --out elsewhere (a directory not there yet): the CSV and its aggregate.json there
    assert main([str(tmp_path), "--out", str(tmp_path / "elsewhere" / "all.csv")]) == 0
    assert (tmp_path / "elsewhere" / "all.csv").read_text() == (tmp_path / "records.csv").read_text()
    assert json.loads((tmp_path / "elsewhere" / "aggregate.json").read_text())["records"] == "all.csv"


def test_main_refuses_a_multirun_that_is_not_whole_unless_partial(tmp_path, capsys):
    _write(tmp_path, "0_x", _job([0, 3]) | {"records": [_record()]})
    _write(tmp_path, "2_x", _job([2, 3]) | {"records": [_record()]})
    assert main([str(tmp_path)]) == 2 and not (tmp_path / "records.csv").exists()
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: ") and "shard 1 of 3 missing" in err[0]
    assert "--partial" in err[0]
    assert main([str(tmp_path), "--partial"]) == 0
    out = capsys.readouterr().out
    assert out.startswith("PARTIAL aggregate (--partial): jobs 0_x, 2_x: shard 1 of 3 missing")
    mark = json.loads((tmp_path / "aggregate.json").read_text())
    assert mark["partial"] is True and mark["problems"] == ["jobs 0_x, 2_x: shard 1 of 3 missing"]
    assert main([str(tmp_path / "nope")]) == 2 and "is not a directory" in capsys.readouterr().err
    # several shards missing, and several doubled, are named together
    more = {"0_x": _job([0, 4]), "1_x": _job([0, 4]), "2_x": _job([3, 4]), "3_x": _job([3, 4])}
    assert shard_problems(more) == ["jobs 0_x, 1_x, 2_x, 3_x: shards 1, 2 of 4 missing",
                                    "jobs 0_x, 1_x, 2_x, 3_x: shards 0, 3 of 4 doubled"]


def test_the_summary_table_and_the_lines_main_prints_by_hand(tmp_path, capsys):
    """Every character of format_summary and of main's lines, worked out by hand: the header, the
    rule, per group n, the stable fraction, the median settling step of the stable rollouts, the
    largest peak and the median IAE ("-" where there is none)."""
    rows = [_record(iae=1.0, settle=10, peak=2.0), _record(iae=3.0, settle=20, peak=5.0),
            _record(stable=False, settle=None, iae=8.0, peak=7.5),
            _record(controller="ac", p_bar=0.0, stable=False, settle=None, iae=None, peak=None)]
    head = "controller/p̄/α2               n  stable  settle       peak        IAE"
    assert format_summary(rows).splitlines() == [
        head, "-" * len(head),
        "aqc/0.3/2.0                    3   0.667      15        7.5          3",
        "ac/0.0/2.0                     1   0.000       -          -          -"]
    _write(tmp_path, "0_x", _job() | {"records": rows})
    assert main([str(tmp_path)]) == 0
    out = capsys.readouterr().out.splitlines()
    assert out[0] == f"4 records from 1 jobs → {tmp_path / 'records.csv'}" and out[1:] == format_summary(
        rows).splitlines()
    (tmp_path / "0_x" / "metrics.json").unlink()
    assert main([str(tmp_path)]) == 2
    assert capsys.readouterr().err == f"error: no metrics.json below {tmp_path}\n"
    assert main([str(tmp_path / "x")]) == 2
    assert capsys.readouterr().err == f"error: {tmp_path / 'x'} is not a directory\n"
    _write(tmp_path, "1_y", _job([0, 2]) | {"records": rows})
    assert main([str(tmp_path)]) == 2
    assert capsys.readouterr().err == (f"error: {tmp_path} is not whole: jobs 1_y: shard 1 of 2 missing "
                                       "(--partial aggregates it anyway)\n")
    assert main([str(tmp_path), "--partial"]) == 0
    assert capsys.readouterr().out.splitlines()[:2] == [
        "PARTIAL aggregate (--partial): jobs 1_y: shard 1 of 2 missing",
        f"4 records from 1 jobs → {tmp_path / 'records.csv'}"]
    doubled = {"0_a": _job(), "1_a": _job(), "2_b": _job([1, 2], seed=1), "3_b": _job([1, 2], seed=1)}
    assert shard_problems(doubled) == ["jobs 0_a, 1_a: shard 0 of 1 doubled (a job run twice)",
                                       "jobs 2_b, 3_b: shard 0 of 2 missing", "jobs 2_b, 3_b: shard 1 of 2 doubled"]
    # the whole grid run unsharded beside its shards would count it twice
    assert shard_problems({"0_a": _job(), "1_a": _job([0, 2]), "2_a": _job([1, 2])}) == [
        "jobs 0_a, 1_a, 2_a split one grid into 1 and 2 shards"]
    assert shard_problems({"0_a": {"scenario": "aqc", "records": []}}) == []  # no config: one unsharded job


def test_help_grouping_and_large_runs(tmp_path, capsys):
    """The command's help names it and its options; configurations group whatever their key order;
    a group of mixed shard counts does not hide the problems of the next; a large run's records come
    from its records file; --out may name directories not there yet."""
    import pytest

    from rl_vs_aqc import file_formats

    with pytest.raises(SystemExit) as e:
        main(["--help"])
    assert e.value.code == 0
    text = " ".join(capsys.readouterr().out.split())
    assert text.startswith("usage: python -m rl_vs_aqc.aggregate [-h] [--out OUT] [--partial] multirun_dir")
    assert "Gather a Hydra multirun: its runs and its rollouts as tables (CSV or Parquet), and a summary." in text
    assert ("--out OUT the rollouts' table, CSV or .parquet (default MULTIRUN_DIR/records.csv); runs.csv beside "
            "--partial aggregate even when shards are missing or doubled (marked partial)") in text
    # the same configuration written with its keys in another order is the same grid
    a = _job([0, 2])
    b = {"config": {"eval": {"shard": [1, 2], "horizon": 40}, "seed": 0, "p_bar": 0.3}, "scenario": "aqc",
         "records": []}
    assert shard_problems({"0_a": a, "1_a": b}) == []
    mixed = {"0_a": _job([0, 2]), "1_a": _job([1, 3]), "2_b": _job([0, 2], seed=5)}
    assert shard_problems(mixed) == ["jobs 0_a, 1_a split one grid into 2 and 3 shards",
                                     "jobs 2_b: shard 1 of 2 missing"]
    # a large run keeps its records in records.parquet, which metrics.json names
    big = tmp_path / "sweep" / "0_big"
    big.mkdir(parents=True)
    file_formats.write_records_parquet(big / file_formats.RECORDS_FILE, [_record(iae=7.0)])
    meta = {**_job(), "records": None, "records_file": file_formats.RECORDS_FILE}
    (big / "metrics.json").write_text(json.dumps(meta))
    assert [r["iae"] for r in collect(tmp_path / "sweep")] == [7.0]
    out = tmp_path / "a" / "b" / "c.csv"
    assert main([str(tmp_path / "sweep"), "--out", str(out)]) == 0 and out.is_file()
    # two problems are joined by "; " in the error line and in the partial mark
    (tmp_path / "sweep" / "1_s").mkdir()
    (tmp_path / "sweep" / "1_s" / "metrics.json").write_text(json.dumps(_job([0, 2], seed=1)))
    (tmp_path / "sweep" / "2_t").mkdir()
    (tmp_path / "sweep" / "2_t" / "metrics.json").write_text(json.dumps(_job([1, 2], seed=2)))
    capsys.readouterr()
    assert main([str(tmp_path / "sweep")]) == 2
    assert "jobs 1_s: shard 1 of 2 missing; jobs 2_t: shard 0 of 2 missing (" in capsys.readouterr().err
    assert main([str(tmp_path / "sweep"), "--partial"]) == 0
    assert capsys.readouterr().out.startswith(
        "PARTIAL aggregate (--partial): jobs 1_s: shard 1 of 2 missing; jobs 2_t: shard 0 of 2 missing\n")


def _sweep_job(root, job, overrides, records, scenario="aqc"):
    _write(root, job, {"config": {"seed": 0, "set": overrides}, "scenario": scenario, "records": records})
    (root / job / ".hydra").mkdir()
    (root / job / ".hydra" / "overrides.yaml").write_text("".join(f"- {o}\n" for o in overrides))


def test_read_sweep_is_one_row_per_run_with_its_overrides_and_summary(tmp_path):
    """Two runs of a two-axis sweep (p̄ × a list-valued axis): each run's overrides as columns, per
    controller P(✓) (trials stable for every t_d and x0), the α2 edge, the stable fraction and the
    median IAE, by hand; records=True: one row per rollout; the aggregate writes the same tables,
    in CSV and in Parquet, and the record readers load the rollouts' table back exactly."""
    import pandas as pd
    import pyarrow.parquet as pq
    import pytest

    import rl_vs_aqc
    from rl_vs_aqc.aggregate import jobs, read_sweep, sweep_tables
    from rl_vs_aqc.file_formats import label_text, read_records_parquet

    def rec(seed, stable, alpha2=2.0, iae=1.0, controller="aqc", p_bar=0.3, x0=(1.0, -1.0)):
        return _record(controller=controller, p_bar=p_bar, stable=stable, iae=iae) | {
            "channel_seed": seed, "alpha2": alpha2, "x0": list(x0)}

    # run 0: AQC at α2 = 2 (seeds 0, 1: seed 1 fails from one x0) and α2 = 4 (both fail): P(✓) = 1/4,
    # edge 2.0 only if α2 = 2 is ✓ — it is not (seed 1), so the edge is None; AC ✓ everywhere: edge 4
    r0 = [rec(0, True, iae=1.0), rec(0, True, x0=(2.0, 1.0), iae=3.0), rec(1, True, iae=2.0),
          rec(1, False, x0=(2.0, 1.0), iae=4.0), rec(0, False, alpha2=4.0, iae=5.0), rec(1, False, alpha2=4.0, iae=6.0),
          rec(0, True, controller="ac", iae=7.0), rec(0, True, alpha2=4.0, controller="ac", iae=9.0)]
    r1 = [rec(0, True, p_bar=0.6), rec(0, True, p_bar=0.0)]  # two p̄ in one run: P(✓) and edge per p̄
    _sweep_job(tmp_path, "0", ["p_bar=0.3", "x0=[[1,-1],[2,1]]", "scenario=aqc_loss"], r0)
    _sweep_job(tmp_path, "1", ["p_bar=[0,0.6]", "+eval.tol=0.05"], r1)
    runs = read_sweep(tmp_path)
    pd.testing.assert_frame_equal(rl_vs_aqc.read_sweep(tmp_path), runs)  # the package's own name for it
    assert list(runs["job"]) == ["0", "1"] and list(runs.columns[:5]) == ["job", "scenario", "p_bar", "x0",
                                                                          "eval.tol"]
    first = runs.iloc[0]
    assert first["p_bar"] == 0.3 and first["x0"] == [[1, -1], [2, 1]] and pd.isna(first["eval.tol"])
    assert first["aqc/P_check"] == pytest.approx(1 / 4) and pd.isna(first["aqc/edge"])
    assert first["aqc/stable_fraction"] == pytest.approx(3 / 6) and first["aqc/median_iae"] == pytest.approx(3.5)
    assert first["ac/P_check"] == 1.0 and first["ac/edge"] == 4.0 and first["ac/median_iae"] == pytest.approx(8.0)
    second = runs.iloc[1]
    assert second["p_bar"] == [0, 0.6] and second["eval.tol"] == 0.05
    assert second["aqc/P_check@p_bar=0"] == 1.0 and second["aqc/edge@p_bar=0.6"] == 2.0
    rollouts = read_sweep(tmp_path, records=True)
    assert rollouts["eval.tol"].isna().tolist() == [True] * 8 + [False] * 2 and rollouts["eval.tol"].iloc[-1] == 0.05
    assert len(rollouts) == 10 and "p_bar" in rollouts.columns and list(rollouts["p_bar"][-2:]) == [0.6, 0.0]
    assert rollouts.iloc[0]["x0"] == [1.0, -1.0]  # the record's own x0, not the override's list
    # the aggregate's tables: rollouts read back by the record readers, runs equal to read_sweep's
    assert main([str(tmp_path)]) == 0 and main([str(tmp_path), "--out", str(tmp_path / "t" / "all.parquet")]) == 0
    back = read_records_csv(tmp_path / "records.csv")
    _, want, _ = sweep_tables(tmp_path, jobs(tmp_path), records=True)  # read_sweep's rows before pandas
    assert back == read_records_parquet(tmp_path / "t" / "all.parquet") == want and len(want) == len(rollouts)
    csv_runs = pd.read_csv(tmp_path / "runs.csv")
    assert list(csv_runs.columns) == list(runs.columns)
    pd.testing.assert_series_equal(csv_runs["aqc/P_check"], runs["aqc/P_check"])
    pq_runs = pd.read_parquet(tmp_path / "t" / "runs.parquet")
    assert pq_runs["p_bar"].tolist() == ["0.3", "[0, 0.6]"]  # a column holding a list is YAML text
    assert pq_runs["ac/edge"].tolist()[0] == 4.0 and pq_runs["eval.tol"].dtype == float  # scalars stay typed
    assert pq.read_table(tmp_path / "t" / "runs.parquet").column_names == list(runs.columns)  # no index column
    # a sweep that is not whole is refused unless partial, naming every problem
    _sweep_job(tmp_path, "2", ["p_bar=0.3", "x0=[[1,-1],[2,1]]", "scenario=aqc_loss"], r0)
    _sweep_job(tmp_path, "3", ["p_bar=[0,0.6]", "+eval.tol=0.05"], r1)
    with pytest.raises(ValueError) as e:
        read_sweep(tmp_path)
    assert str(e.value) == (f"{tmp_path} is not whole: jobs 0, 2: shard 0 of 1 doubled (a job run twice); jobs 1, 3: "
                            "shard 0 of 1 doubled (a job run twice) (partial=True reads it anyway)")
    assert len(read_sweep(tmp_path, partial=True)) == 4
    # a label's YAML text is one line, lists in flow style however long
    assert label_text([[1, -1], [2, 1]]) == "[[1, -1], [2, 1]]" and label_text(list(range(40))).count("\n") == 0
    assert label_text("1") == "'1'" and label_text(None) == "null" and label_text(0.3) == "0.3"
