"""The package's layers (pyproject.toml's import-linter contract): every import, function-level ones
included, points down; the contract itself catches an upward import."""

import shutil
import subprocess
import sys
from pathlib import Path

from helpers import ROOT


def _lint(root: Path) -> subprocess.CompletedProcess:
    exe = Path(sys.executable).with_name("lint-imports")
    return subprocess.run([str(exe)], cwd=root, capture_output=True, text=True,
                          env={"PYTHONPATH": str(root), "PATH": str(exe.parent)})


def test_every_import_points_down_the_layers():
    res = _lint(ROOT)
    assert res.returncode == 0, res.stdout[-3000:]
    assert "layers point down KEPT" in res.stdout


def test_an_import_from_the_core_up_to_the_pipeline_breaks_the_contract(tmp_path):
    shutil.copytree(ROOT / "rl_vs_aqc", tmp_path / "rl_vs_aqc", ignore=shutil.ignore_patterns("zoo", "__pycache__"))
    (tmp_path / "rl_vs_aqc" / "zoo").mkdir()
    shutil.copy(ROOT / "rl_vs_aqc" / "zoo" / "__init__.py", tmp_path / "rl_vs_aqc" / "zoo")
    shutil.copy(ROOT / "pyproject.toml", tmp_path)
    with open(tmp_path / "rl_vs_aqc" / "quantizer.py", "a") as f:
        f.write("\n\ndef _up():\n    from rl_vs_aqc.pipeline import run  # noqa: F401\n")
    res = _lint(tmp_path)
    assert res.returncode == 1 and "rl_vs_aqc.quantizer is not allowed to import rl_vs_aqc.pipeline" in res.stdout
