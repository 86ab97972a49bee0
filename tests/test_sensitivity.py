"""experiment=sensitivity: the scoring against the paper's Table 1 by hand, the default setting's
rows against a plain run's Table 1, the x_div/tol/horizon thresholding shortcut against direct runs
with those values, the RL row from cached seeds, bad values in one line."""

import dataclasses
import math

import pytest
from helpers import TINY_TRAIN, compose_cfg, compose_raw

from rl_vs_aqc.config import ConfigError, validate, validate_spec
from rl_vs_aqc.envs.build import make_design, make_plants
from rl_vs_aqc.evaluation.grid import make_grid
from rl_vs_aqc.report import sensitivity as S
from rl_vs_aqc.report import stats
from rl_vs_aqc.run.evaluate import evaluate
from rl_vs_aqc.training.policy_cache import get_policies, is_cached

ALPHAS = [1, 8, 10, 12, 16, 19, 20]


def _ev(c):
    return evaluate(c)


def _row(cells, c):
    return "".join("✓" if cells[(c, float(a), 0.0)].check else "✗" for a in ALPHAS)


def test_scoring_against_the_papers_rows_by_hand():
    a = S.PAPER_ALPHA2
    assert S.matches(S.PAPER_ROWS["aqc"], "aqc", a) + S.matches(S.PAPER_ROWS["ac"], "ac", a) == 40
    ours = "✓" * 9 + "✗" * 11  # our default Table 1: AQC and AC both to α2 = 9
    assert S.matches(ours, "aqc", a) == 9 + 2 and S.matches(ours, "ac", a) == 9 and S.edge(ours, a) == 9.0
    assert S.edge("✗✓✓", (1.0, 2.0, 3.0)) == 0.0 and S.edge("✓✓✗✓", (1.0, 2.0, 3.0, 4.0)) == 2.0
    assert S.matches("✓✗", "ddpg", (2.0, 3.0)) == 2  # only the α2 given are scored, at their own column


def _cfg(tmp_path, *extra):
    cfg, _ = compose_cfg(tmp_path, "experiment=sensitivity", f"alpha2={ALPHAS}", *extra)
    return cfg


def _spec(cfg, **kw):
    base = {"K0": ["zero"], "x_div": [1e6], "horizon": [300], "Q": [1.0], "gamma": [0.5], "tol": [0.1],
            "j_min": [], "m_phi": []}
    return validate_spec({**base, **kw}, cfg.t_d)


def test_the_default_rows_are_a_plain_runs_table1_and_the_rl_row_its_seeds(tmp_path):
    cfg = _cfg(tmp_path, "seeds=[0]", *TINY_TRAIN)
    rows = S.sweep(cfg, _spec(cfg), _ev)
    (row,) = [r for r in rows if r["default"]]
    plain = stats.cells(_ev(dataclasses.replace(cfg, experiment=None)).records)
    assert row["aqc_row"] == _row(plain, "aqc") and row["ac_row"] == _row(plain, "ac")
    assert "✓" in row["aqc_row"] and "✗" in row["aqc_row"]  # the grid spans the edge
    # the RL row: none while the seed is not cached (the experiment never trains), then its own Table 1
    assert S.rl_rows(cfg, _ev, is_cached) == []
    lcfg = cfg.for_learner("ddpg")
    design = make_design(cfg, make_plants(cfg, make_grid([1.0], [0.0], [10], [[1.0, -1.0]], 1)))
    get_policies(lcfg, design, (0,), progress_bar=False)
    (rl,) = S.rl_rows(cfg, _ev, is_cached)
    direct = dataclasses.replace(lcfg, experiment=None, controllers=("ddpg",), seeds=(0,))
    direct = stats.cells(_ev(direct).records)
    assert rl["rl_row"] == _row(direct, "ddpg") and rl["of"] == 7
    assert rl["matches"] == S.matches(rl["rl_row"], "ddpg", tuple(float(a) for a in ALPHAS))


@pytest.mark.slow  # make test stays under 4 minutes; .ci/run runs the slow tests after it
@pytest.mark.parametrize("K0,Q,gamma", [("K_g", 1.9, 0.25), ("zero", 1.0, 0.5)])
def test_thresholding_equals_direct_runs_with_those_values(tmp_path, K0, Q, gamma):
    cfg = _cfg(tmp_path)
    spec = _spec(cfg, K0=[K0], Q=[Q], gamma=[gamma], x_div=[1e8, 1e12, math.inf], horizon=[300, 750], tol=[0.1, 0.01])
    rows = S.sweep(cfg, spec, _ev)
    K_g = _ev(dataclasses.replace(cfg, experiment=None)).design.K_g[0].flatten().tolist()
    seen = set()
    for x_div, H, tol in ((1e8, 300, 0.1), (1e12, 750, 0.01), (math.inf, 750, 0.1), (1e12, 300, 0.1)):
        (r,) = [r for r in rows if (r["x_div"], r["horizon"], r["tol"]) == (x_div, H, tol)]
        ctrl = dataclasses.replace(cfg.controller, K0=None if K0 == "zero" else [K_g], Q=[[Q]], gamma=gamma)
        direct = dataclasses.replace(cfg, experiment=None, controller=ctrl,
                                     eval=dataclasses.replace(cfg.eval, x_div=x_div, horizon=H, tol=tol))
        ev = _ev(direct)
        cells = stats.cells(ev.records)
        assert r["aqc_row"] == _row(cells, "aqc") and r["ac_row"] == _row(cells, "ac"), (x_div, H, tol)
        ok = [rec for rec in ev.records if cells[(rec["controller"], rec["alpha2"], 0.0)].check]
        assert r["max_stable_peak"] == pytest.approx(max((rec["peak_norm"] for rec in ok), default=0.0), rel=1e-12)
        seen.add(r["aqc_row"] + r["ac_row"])
    assert len(seen) > 1  # the thresholds move the rows: a shortcut that ignored them would fail above


def test_sensitivity_bad_values_are_one_line(tmp_path):
    with pytest.raises(ConfigError, match="sensitivity.Q"):
        _cfg(tmp_path, "sensitivity.Q=[2.5]")
    with pytest.raises(ConfigError, match="sensitivity.horizon"):
        _cfg(tmp_path, "sensitivity.horizon=[20]")
    with pytest.raises(ConfigError, match="sensitivity.K0"):
        _cfg(tmp_path, "sensitivity.K0=[one]")
    with pytest.raises(ConfigError, match="p_bar"):
        _cfg(tmp_path, "p_bar=0.3")
    with pytest.raises(ConfigError, match="sensitivity.nope"):
        validate(compose_raw("experiment=sensitivity", "+sensitivity.nope=1"))
