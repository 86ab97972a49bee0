"""No module of the package shadows a standard-library module or a dependency: ``python
rl_vs_aqc/<file>.py`` puts the package's directory first on ``sys.path``, where an ``io.py`` would
be the ``io`` every library imports (``io``, ``inspect`` and ``gym`` were renamed for this)."""

import sys

from helpers import ROOT

THIRD_PARTY = {"gym", "gymnasium", "tensorboard", "torch", "torchrl", "tensordict", "hydra", "omegaconf", "cvxpy",
               "pandas", "pyarrow", "matplotlib", "numpy", "scipy", "rliable", "joblib", "submitit", "tbparse"}


def test_no_module_name_is_a_stdlib_or_dependency_name():
    pkg = ROOT / "rl_vs_aqc"
    names = {p.stem if p.is_file() else p.name for p in pkg.rglob("*")
             if (p.suffix == ".py" and p.stem != "__init__" and p.stem != "__main__") or (p / "__init__.py").is_file()}
    assert {"file_formats", "gymnasium_tasks", "loop", "stacked"} <= names  # the walk sees the package
    clash = sorted(n for n in names if n in sys.stdlib_module_names or n in THIRD_PARTY)
    assert clash == [], clash

