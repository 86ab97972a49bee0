"""``rl-vs-aqc``, the installed console command: the same Hydra apps as ``python train.py`` and
``python report.py``, and the aggregator."""

import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from helpers import ROOT

from rl_vs_aqc import console

EXE = shutil.which("rl-vs-aqc", path=str(Path(sys.executable).parent))
TINY = ["scenario=aqc_loss", "p_bar=0.3", "t_d=[10]", "eval.horizon=30", "eval.n_seeds=2"]


@pytest.mark.slow  # four Hydra apps started: make test stays under 4 minutes
def test_the_console_command_is_installed_and_runs_train_py(tmp_path):
    assert EXE is not None, "pyproject.toml's [project.scripts] rl-vs-aqc is not installed"
    a = subprocess.run([EXE, "train", *TINY, f"hydra.run.dir={tmp_path / 'a'}"], cwd=tmp_path,
                       capture_output=True, text=True, timeout=300)
    b = subprocess.run([sys.executable, "train.py", *TINY, f"hydra.run.dir={tmp_path / 'b'}"], cwd=ROOT,
                       capture_output=True, text=True, timeout=300)
    assert a.returncode == b.returncode == 0, a.stderr[-2000:]
    ra, rb = (json.loads((tmp_path / d / "metrics.json").read_text()) for d in ("a", "b"))
    assert ra["records"] == rb["records"] and len(ra["records"]) == 6
    bad = subprocess.run([EXE, "train", "p_bar=2"], cwd=tmp_path, capture_output=True, text=True, timeout=300)
    ref = subprocess.run([sys.executable, "train.py", "p_bar=2"], cwd=ROOT, capture_output=True, text=True,
                         timeout=300)
    assert bad.returncode == ref.returncode == 2 and bad.stderr == ref.stderr and bad.stderr.count("\n") == 1


def test_the_console_dispatches_and_refuses_what_it_does_not_know(tmp_path, capsys):
    assert console.main([]) == 2 and "usage: rl-vs-aqc {train,report,aggregate}" in capsys.readouterr().out
    assert console.main(["--help"]) == 0
    assert console.main(["evaluate"]) == 2
    assert capsys.readouterr().err == ("error: unknown command 'evaluate'; usage: rl-vs-aqc {train,report,aggregate} "
                                       "[ARGS…] (rl-vs-aqc COMMAND --help for its own)\n")
    assert console.main(["aggregate", str(tmp_path)]) == 2  # the aggregator's own refusal of an empty dir
    assert "no metrics.json" in capsys.readouterr().err
    assert console.ROOT == ROOT and (console.ROOT / "report.py").is_file()
