"""Hydra multirun on a real launcher, gathered by ``rl_vs_aqc.aggregate``."""

import csv
import subprocess
import sys

from helpers import ROOT

from rl_vs_aqc.aggregate import main


def test_joblib_multirun_aggregates_both_jobs(tmp_path):
    sweep = tmp_path / "sweep"
    p = subprocess.run([sys.executable, "train.py", "-m", "hydra/launcher=joblib", "hydra.launcher.n_jobs=2",
                        "scenario=aqc_loss", "p_bar=0.15,0.6", "eval.horizon=40", "t_d=[10,20]",
                        f"hydra.sweep.dir={sweep}"], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr[-2000:]
    assert main([str(sweep)]) == 0
    with open(sweep / "records.csv") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 2 * 2 * 3
    assert {r["p_bar"] for r in rows} == {"0.15", "0.6"} and len({r["job"] for r in rows}) == 2
    assert all(r["controller"] == "aqc" and r["stable"] in ("true", "false") for r in rows)


def test_aggregate_refuses_an_empty_dir(tmp_path, capsys):
    assert main([str(tmp_path)]) == 2
    assert "no metrics.json" in capsys.readouterr().err


def test_slurm_launcher_config_composes():
    p = subprocess.run([sys.executable, "train.py", "hydra/launcher=slurm", "hydra.launcher.partition=cpu",
                        "--cfg", "hydra", "-p", "hydra.launcher"], cwd=ROOT, capture_output=True, text=True,
                       timeout=120)
    assert p.returncode == 0, p.stderr
    assert "SlurmLauncher" in p.stdout and "partition: cpu" in p.stdout and "cpus_per_task: 1" in p.stdout
