"""examples/quickstart.ipynb and its jupytext pair examples/quickstart.py hold the same cells, so a
diff of the .py is a diff of the notebook (CI's slow pass executes the notebook with nbmake)."""

import jupytext
from helpers import ROOT


def test_the_notebook_and_its_py_pair_hold_the_same_cells():
    nb = jupytext.read(ROOT / "examples" / "quickstart.ipynb")
    py = jupytext.read(ROOT / "examples" / "quickstart.py")
    cells = [(c.cell_type, c.source) for c in nb.cells]
    assert cells == [(c.cell_type, c.source) for c in py.cells]
    code = "\n".join(s for t, s in cells if t == "code")
    assert "rl_vs_aqc.evaluate(" in code and "gym.make(" in code and "plt.subplots" in code
    assert all(not c.get("outputs") for c in nb.cells if c.cell_type == "code")  # committed without outputs
