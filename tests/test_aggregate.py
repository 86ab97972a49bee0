"""Hydra multirun on a real launcher, gathered by ``rl_vs_aqc.aggregate``."""

import csv
import json
import subprocess
import sys

import pytest
from helpers import ROOT

from rl_vs_aqc.aggregate import main


@pytest.mark.slow  # four jobs: make test stays under 4 minutes (the fast tests of read_sweep: test_aggregate_jobs)
def test_a_two_axis_joblib_multirun_is_one_table_and_one_hparams_dashboard(tmp_path):
    """p̄ × α2 (2 × 2 jobs) on the joblib launcher: the aggregate's rollouts table holds every job's
    records; read_sweep gives one row per job with both overrides and its summary as metrics.json's
    records give it; and each job's TensorBoard events hold its overrides as HParams and that
    summary as HParams metrics (read back with tbparse)."""
    from tbparse import SummaryReader

    from rl_vs_aqc.aggregate import read_sweep
    from rl_vs_aqc.report.sweep import run_summary

    sweep = tmp_path / "sweep"
    p = subprocess.run([sys.executable, "train.py", "-m", "hydra/launcher=joblib", "hydra.launcher.n_jobs=2",
                        "scenario=aqc_loss", "p_bar=0.15,0.6", "alpha2=2,12", "eval.horizon=40", "t_d=[10,20]",
                        f"hydra.sweep.dir={sweep}"], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr[-2000:]
    assert main([str(sweep)]) == 0
    with open(sweep / "records.csv") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 4 * 2 * 3 and len({r["job"] for r in rows}) == 4
    assert {(r["p_bar"], r["alpha2"]) for r in rows} == {("0.15", "2.0"), ("0.15", "12.0"), ("0.6", "2.0"),
                                                         ("0.6", "12.0")}
    runs = read_sweep(sweep)
    assert sorted(zip(runs["p_bar"], runs["alpha2"], strict=True)) == [(0.15, 2), (0.15, 12), (0.6, 2), (0.6, 12)]
    for _, row in runs.iterrows():
        m = json.loads((sweep / row["job"] / "metrics.json").read_text())
        want = run_summary(m["records"])
        assert {k: row[k] for k in want if want[k] is not None} == {k: v for k, v in want.items() if v is not None}
        tb = SummaryReader(str(sweep / row["job"] / "tb"))
        hp = dict(zip(tb.hparams["tag"], tb.hparams["value"], strict=True))
        assert hp["p_bar"] == row["p_bar"] and hp["alpha2"] == row["alpha2"] and hp["scenario"] == "aqc_loss"
        scalars = tb.scalars[tb.scalars["tag"].str.startswith("hparams/")]
        logged = dict(zip(scalars["tag"], scalars["value"], strict=True))
        assert logged == pytest.approx({f"hparams/{k}": v for k, v in want.items() if v is not None})


def test_slurm_launcher_config_composes():
    p = subprocess.run([sys.executable, "train.py", "hydra/launcher=slurm", "hydra.launcher.partition=cpu",
                        "--cfg", "hydra", "-p", "hydra.launcher"], cwd=ROOT, capture_output=True, text=True,
                       timeout=120)
    assert p.returncode == 0, p.stderr
    assert "SlurmLauncher" in p.stdout and "partition: cpu" in p.stdout and "cpus_per_task: 1" in p.stdout


@pytest.mark.slow  # make test stays under 4 minutes; .ci/run runs the slow tests after it
def test_two_shards_aggregated_are_the_unsharded_records(tmp_path, capsys):
    """eval.shard=[0,2] and [1,2] as a Hydra multirun, gathered by the aggregator: the same records
    as the unsharded run (grid with loss, two controllers, a switch), in the same order."""
    import json

    from rl_vs_aqc.aggregate import collect

    grid = ["scenario=compare", "scenario.controllers=[aqc,ac]", "alpha2=[2,12]", "p_bar=[0,0.3]", "t_d=[10]",
            "eval.n_seeds=3", "eval.horizon=40"]
    p = subprocess.run([sys.executable, "train.py", "-m", *grid, "eval.shard=[0,2],[1,2]",
                        f"hydra.sweep.dir={tmp_path / 'sweep'}"], cwd=ROOT, capture_output=True, text=True,
                       timeout=300)
    assert p.returncode == 0, p.stderr[-2000:]
    one = subprocess.run([sys.executable, "train.py", *grid, f"hydra.run.dir={tmp_path / 'one'}"], cwd=ROOT,
                         capture_output=True, text=True, timeout=300)
    assert one.returncode == 0, one.stderr[-2000:]
    whole = json.loads((tmp_path / "one" / "metrics.json").read_text())["records"]
    shards = collect(tmp_path / "sweep")
    jobs = sorted({r["job"] for r in shards})
    assert len(jobs) == 2
    parts = [[{k: v for k, v in r.items() if k not in ("job", "scenario")} for r in shards if r["job"] == j]
             for j in jobs]
    assert abs(len(parts[0]) - len(parts[1])) <= 2  # balanced: the grid split in halves for each controller
    key = ("controller", "alpha2", "p_bar", "t_d", "x0", "channel_seed")
    assert sorted(parts[0] + parts[1], key=lambda r: [str(r[k]) for k in key]) == sorted(
        whole, key=lambda r: [str(r[k]) for k in key])
    # a failed shard (no metrics.json), a rerun one (its directory twice), both: exit 2 in one line
    import shutil

    shard1 = next(p for p in (tmp_path / "sweep").iterdir() if p.name.startswith("1_"))
    shutil.copytree(shard1, tmp_path / "sweep" / "2_rerun")
    (tmp_path / "sweep" / "records.csv").unlink(missing_ok=True)
    capsys.readouterr()
    assert main([str(tmp_path / "sweep")]) == 2 and not (tmp_path / "sweep" / "records.csv").exists()
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "shard 1 of 2 doubled" in err[0] and "2_rerun" in err[0]
    shutil.rmtree(tmp_path / "sweep" / "2_rerun")
    shutil.move(shard1 / "metrics.json", tmp_path / "failed.json")
    assert main([str(tmp_path / "sweep")]) == 2 and not (tmp_path / "sweep" / "records.csv").exists()
    assert "shard 1 of 2 missing" in capsys.readouterr().err
    assert main([str(tmp_path / "sweep"), "--partial"]) == 0  # half the grid, marked so
    mark = json.loads((tmp_path / "sweep" / "aggregate.json").read_text())
    assert mark["partial"] and "shard 1 of 2 missing" in mark["problems"][0] and len(mark["jobs"]) == 1
