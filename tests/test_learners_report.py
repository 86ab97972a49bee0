"""experiment=learners: the rows' statistics against hand counts and closed forms, the composed
rows' training distributions, bad values in one line, and (slow) the whole report recomputed from
its runs' records."""

import csv
import json
import math
import subprocess
import sys

import matplotlib.image as mpimg
import pytest
from helpers import ROOT, TINY_TRAIN, compose_raw
from scipy.stats import trim_mean

from rl_vs_aqc.config import ConfigError
from rl_vs_aqc.file_formats import read_records
from rl_vs_aqc.report import learners, stats

SPEC = learners.validate_spec(compose_raw("experiment=learners")["learners"])  # the yaml's block
Z = 1.959963984540054


def _wilson(k: int, n: int) -> tuple[float, float]:
    p = k / n
    centre = (p + Z * Z / (2 * n)) / (1 + Z * Z / n)
    half = Z / (1 + Z * Z / n) * math.sqrt(p * (1 - p) / n + Z * Z / (4 * n * n))
    return max(0.0, centre - half), min(1.0, centre + half)


def _grid(seed: int, fail: set) -> list[dict]:
    """Records of one training seed: α2 ∈ {1, 2, 3} × p̄ ∈ {0, 0.3} × t_d ∈ {10, 20} × 2 x0, four
    channel seeds at p̄ = 0.3; a rollout fails when (α2, p̄, t_d, x0 index, channel seed) is in ``fail``."""
    out = []
    for a in (1.0, 2.0, 3.0):
        for p, chans in ((0.0, (0,)), (0.3, (0, 1, 2, 3))):
            for td in (10, 20):
                for i, x in enumerate(([1.0, -1.0], [2.0, 1.0])):
                    for ch in chans:
                        out.append({"controller": "td3", "alpha2": a, "p_bar": p, "t_d": td, "x0": x,
                                    "channel_seed": ch, "train_seed": seed, "stable": (a, p, td, i, ch) not in fail})
    return out


# per seed: what fails; the edges this gives are 3, 1, 0, 2, 3
FAILS = {0: set(), 1: {(2.0, 0.0, 20, 1, 0)}, 2: {(1.0, 0.0, 10, 0, 0), (2.0, 0.3, 10, 0, 2)},
         3: {(3.0, 0.0, 10, 1, 0), (2.0, 0.3, 20, 1, 0), (2.0, 0.3, 10, 0, 0), (2.0, 0.3, 10, 0, 3)},
         4: {(3.0, 0.3, 10, 0, 0)}}


def test_row_statistics_against_hand_counts():
    records = [r for s, f in FAILS.items() for r in _grid(s, f)]
    nominal = [{"controller": "td3", "train_seed": s, "stable": not (s == 2 and i == 1), "p_bar": 0.0}
               for s in FAILS for i in range(3)]
    walls = {0: 100.0, 1: 300.0, 2: 200.0, 3: 250.0, 4: 1000.0}
    r = learners.row_stats(records, nominal, walls, SPEC, [0.3])
    assert r["edges"] == [3.0, 1.0, 0.0, 2.0, 3.0]  # a p̄ = 0.3 failure never moves the η ≡ 1 edge
    assert r["nominal_ok"] == 4 and r["seeds"] == 5
    assert (r["edge_median"], r["edge_min"], r["edge_max"]) == (2.0, 0.0, 3.0)
    # IQM of five values drops one at each end: mean(1, 2, 3) = 2 (the mean would be 1.8)
    assert r["edge_iqm"] == pytest.approx(trim_mean([3, 1, 0, 2, 3], 0.25)) == pytest.approx(2.0)
    assert r["edge_iqm_low"] <= 2.0 <= r["edge_iqm_high"] and 0.0 <= r["edge_iqm_low"] and r["edge_iqm_high"] <= 3.0
    assert r["edge_iqm_low"] < r["edge_iqm_high"]  # the seeds differ, so the bootstrap spreads
    # P(✓) at α2 = 2, p̄ = 0.3: 5 seeds × 4 channel seeds = 20 trials; seed 2 loses channel 2, seed 3
    # channels 0 and 3 (two failures on channel 0 count once): 17 of 20
    d = r["p0.3"]
    assert (d["successes"], d["trials"]) == (17, 20)
    assert (d["low"], d["high"]) == pytest.approx(_wilson(17, 20), abs=1e-12)
    assert r["wall_iqm"] == pytest.approx(trim_mean([100, 300, 200, 250, 1000], 0.25)) and r["wall_max"] == 1000.0
    assert learners.row_stats(records, nominal, walls, SPEC, [0.3]) == r  # reproducible


def _row(algo, dist, edge, p, low, high):
    return {"algo": algo, "distribution": dist, "edge_median": edge,
            "p0.3": {"p": p, "low": low, "high": high, "successes": 0, "trials": 10}, "wall_iqm": 100.0}


def test_the_answer_names_the_rows_that_reach_aqc():
    rows = [_row("aqc", "model-based", 9, 0.9, 0.6, 1.0), _row("ddpg", "nominal", 1, 0.1, 0.02, 0.4),
            _row("td3", "alpha2_loss", 9, 0.7, 0.4, 0.95), _row("sac", "alpha2", 12, 0.8, 0.5, 0.89)]
    a = learners.answer(rows, [0.3], SPEC)
    assert a["reaching_at"]["0.3"] == ["td3/alpha2_loss"]  # its interval holds 0.9; sac's stops at 0.89
    assert a["reaching"] == ["td3/alpha2_loss"] and a["best"]["0.3"]["row"] == "sac/alpha2"
    assert a["best_edge"] == 12 and a["best_edge_rows"] == ["sac/alpha2"]
    text = "\n".join(learners.render_answer(a, SPEC))
    assert "td3/alpha2_loss reach AQC's robustness" in text and "AQC P(✓) = 0.90" in text
    rows[2]["edge_median"] = 8  # below AQC's edge: no row reaches it everywhere
    assert learners.answer(rows, [0.3], SPEC)["reaching"] == []


def test_rows_train_on_the_distributions_they_name():
    def compose(ov):
        return compose_raw(*ov)
    spec, base, _, rows = learners.compose_rows(compose, ["learners.alpha2=[1,4]", "learners.p_bar=[0,0.2]"])
    assert base.controllers == ("aqc", "ac") and len(rows) == 18 and base.train_seeds == tuple(range(10))
    by = {(r.algo, r.distribution): r.cfg for r in rows if not r.variant}
    # the yaml's variants: SAC (and DDPG) on alpha2_loss with 4 and 16 frames of memory, each its own run
    memory = {(r.algo, r.variant): r for r in rows if r.variant.startswith("history")}
    assert sorted(memory) == [("ddpg", "history4"), ("sac", "history16"), ("sac", "history4")]
    assert base.algo.history == 0
    for (algo, label), r in memory.items():
        k = int(label.removeprefix("history"))
        assert (r.algo, r.distribution, r.name) == (algo, "alpha2_loss", f"{algo}_alpha2_loss_history{k}")
        assert r.cfg.algo.history == k and r.cfg.algo.name == algo and r.cfg.train.p_bar == [0.0, 0.2]
        assert r.cfg.scenario == f"learners_{r.name}"
    assert all(r.cfg.algo.history == 0 for r in rows if not r.variant)
    # and AQC as a prior: SAC and DDPG correcting AQC's command on alpha2_loss
    residual = {r.algo: r for r in rows if r.variant == "residual"}
    assert sorted(residual) == ["ddpg", "sac"]
    for algo, r in residual.items():
        assert (r.cfg.algo.residual, r.cfg.algo.history, r.cfg.action_bound) == ("aqc", 0, 10.0)
        assert r.cfg.train.p_bar == [0.0, 0.2] and r.name == f"{algo}_alpha2_loss_residual"
    assert not any(r.cfg.algo.residual for r in rows if r.variant != "residual")
    # and memory in an LSTM: SAC's recurrent form on alpha2_loss, with mirrored transitions
    (rec,) = [r for r in rows if r.variant == "recurrent"]
    assert (rec.algo, rec.cfg.algo.recurrent, rec.cfg.train.mirror, rec.cfg.learner_frames) == ("sac", 25, True, 1)
    assert rec.name == "sac_alpha2_loss_recurrent" and rec.cfg.train.p_bar == [0.0, 0.2]
    assert not any(r.cfg.algo.recurrent for r in rows if r.variant != "recurrent")
    for algo in ("ddpg", "td3", "sac"):
        nom, a2, loss, ack = (by[algo, d] for d in learners.DISTRIBUTIONS)
        assert all(c.algo.name == algo and c.controllers == (algo,) for c in (nom, a2, loss, ack))
        assert (nom.train.alpha2, nom.train.p_bar, nom.train.observe_ack) == (None, None, False)
        assert (a2.train.alpha2, a2.train.p_bar, a2.train.observe_ack) == ([1.0, 4.0], None, False)
        assert (loss.train.alpha2, loss.train.p_bar, loss.train.observe_ack) == ([1.0, 4.0], [0.0, 0.2], False)
        assert (ack.train.alpha2, ack.train.p_bar, ack.train.observe_ack) == ([1.0, 4.0], [0.0, 0.2], True)
        assert nom.alpha2 == tuple(float(a) for a in range(1, 21)) and nom.p_bar == (0.0, 0.15, 0.3, 0.6)


def test_learners_bad_values_are_one_line():
    # a variant's errors against one base row and no other variant (each composed row costs Hydra a compose)
    ONE_ROW = ["learners.algos=[ddpg]", "learners.distributions=[nominal]",
               *(f"~learners.variants.{v}" for v in ("history4", "history16", "residual", "recurrent"))]

    def compose(ov):
        return compose_raw(*ov)
    with pytest.raises(ConfigError, match="learners.algos"):
        learners.compose_rows(compose, ["learners.algos=[ddpg,ppo]"])
    with pytest.raises(ConfigError, match="learners.distributions"):
        learners.compose_rows(compose, ["learners.distributions=[nominal,nominal]"])
    with pytest.raises(ConfigError, match="algo"):
        learners.compose_rows(compose, ["algo=td3"])
    with pytest.raises(ConfigError, match="train.alpha2"):  # the distribution's range is validated as train.alpha2
        learners.compose_rows(compose, ["learners.alpha2=[5,1]"])
    for variant, key in (("{algos:[ppo],distributions:[nominal],overrides:['algo.history=2']}", "h.algos"),
                         ("{algos:[ddpg],distributions:[wide],overrides:['algo.history=2']}", "h.distributions"),
                         ("{algos:[ddpg],distributions:[nominal],overrides:['algo=td3']}", "h.overrides"),
                         ("{algos:[ddpg],distributions:[nominal],overrides:[]}", "h.overrides"),
                         ("{algos:[ddpg],distributions:[nominal]}", "h.overrides"),
                         ("{algos:[ddpg],distributions:[nominal],overrides:['algo.history=-2']}", "algo.history")):
        with pytest.raises(ConfigError, match=key.replace(".", r"\.")):
            learners.compose_rows(compose, [*ONE_ROW, f"+learners.variants.h={variant}"])
    with pytest.raises(ConfigError, match="learners.variants.h-1"):
        learners.compose_rows(compose, ["+learners.variants.h-1={algos:[ddpg],distributions:[nominal],overrides:[]}"])
    assert len(learners.compose_rows(compose, ["learners.variants=null"])[3]) == 12  # no variant rows


@pytest.mark.slow  # make test stays under 4 minutes; .ci/run runs the slow tests after it
def test_learners_cli_bad_values_one_line_exit_2():
    p = subprocess.run([sys.executable, "report.py", "experiment=learners", "+learners.nope=1"], cwd=ROOT,
                       capture_output=True, text=True, timeout=120)
    assert p.returncode == 2 and p.stderr.strip().splitlines() == [
        "error: learners.nope=1: is not a key of learners (algos, distributions, alpha2, p_bar, edge_p_bar, "
        "at_alpha2, variants)"]
    p = subprocess.run([sys.executable, "train.py", "experiment=learners"], cwd=ROOT, capture_output=True,
                       text=True, timeout=120)
    assert p.returncode == 2 and len(p.stderr.strip().splitlines()) == 1 and "report.py experiment=learners" in p.stderr


@pytest.mark.slow
def test_learners_report_is_recomputed_from_its_records(tmp_path):
    out = tmp_path / "report"
    p = subprocess.run([sys.executable, "report.py", "--out", str(out), "experiment=learners", *TINY_TRAIN,
                        "seeds=[0,1]", "eval.n_seeds=3", "alpha2=[1,2,3]", "p_bar=[0,0.3]", "t_d=[10,20]",
                        "eval.horizon=80", "learners.algos=[ddpg,sac]", "learners.distributions=[nominal,alpha2_loss]",
                        "~learners.variants.history4", "~learners.variants.history16", "~learners.variants.residual",
                        "~learners.variants.recurrent",
                        "+learners.variants.h2={algos:[ddpg],distributions:[nominal],overrides:['algo.history=2','seeds=[1]']}",
                        f"policy_cache={tmp_path / 'policies'}"], cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert p.returncode == 0, p.stderr[-3000:]
    assert mpimg.imread(out / "learners.png").shape[0] > 200
    rows = {(r["algo"], r["distribution"], r["variant"] or ""): r for r in csv.DictReader(open(out / "learners.csv"))}
    assert set(rows) == {("aqc", "model-based", ""), ("ac", "model-based", ""), ("ddpg", "nominal", ""),
                         ("ddpg", "alpha2_loss", ""), ("sac", "nominal", ""), ("sac", "alpha2_loss", ""),
                         ("ddpg", "nominal", "h2")}
    runs = out / "runs" / "learners"
    aqc = {(r["alpha2"], r["p_bar"], r["t_d"], tuple(r["x0"]), r["channel_seed"]): r
           for r in read_records(runs / "baselines") if r["controller"] == "aqc"}
    for (algo, dist, variant), row in rows.items():
        name = "baselines" if dist == "model-based" else f"{algo}_{dist}" + (f"_{variant}" if variant else "")
        recs = [r for r in read_records(runs / name) if r["controller"] == algo]
        ratios = sorted(r["iae"] / a["iae"] for r in recs
                        if r["stable"] and (a := aqc[r["alpha2"], r["p_bar"], r["t_d"], tuple(r["x0"]),
                                                      r["channel_seed"]])["stable"])
        assert int(row["iae_vs_aqc_rollouts"]) == len(ratios)
        if ratios:  # the median of the pooled ratios, by hand
            mid = len(ratios) // 2
            median = ratios[mid] if len(ratios) % 2 else (ratios[mid - 1] + ratios[mid]) / 2
            assert float(row["iae_vs_aqc"]) == pytest.approx(median, rel=1e-5)
            assert float(row["iae_vs_aqc_low"]) <= float(row["iae_vs_aqc"]) <= float(row["iae_vs_aqc_high"])
        nom = [r for r in read_records(runs / f"{name}_nominal") if r["controller"] == algo]
        seeds = sorted({r["train_seed"] for r in recs}, key=lambda s: -1 if s is None else s)
        assert seeds == ([None] if dist == "model-based" else [1] if variant else [0, 1])  # h2 names its own
        edges, ok = [], 0
        for s in seeds:  # recomputed here, from the records, without the module's helpers
            ok += all(r["stable"] for r in nom if r["train_seed"] == s)
            edge = 0.0
            for a in (1.0, 2.0, 3.0):
                if not all(r["stable"] for r in recs if r["train_seed"] == s and r["alpha2"] == a and r["p_bar"] == 0):
                    break
                edge = a
            edges.append(edge)
        assert row["edges"] == " ".join(f"{e:g}" for e in edges) and int(row["nominal_ok"]) == ok
        trials = {}
        for r in recs:
            if r["alpha2"] == 2.0 and r["p_bar"] == 0.3:
                key = (r["train_seed"], r["channel_seed"])
                trials[key] = trials.get(key, True) and r["stable"]
        k, n = sum(trials.values()), len(trials)
        assert n == 3 * len(seeds) and int(row["trials_0.3"]) == n
        assert float(row["p_check_0.3"]) == pytest.approx(k / n, abs=1e-6)
        assert float(row["p_check_0.3_low"]) == pytest.approx(_wilson(k, n)[0], abs=1e-5)
    j = json.loads((out / "learners.json").read_text())
    assert j["meta"]["train_seeds"] == [0, 1] and j["meta"]["trained"] == 9
    assert float(rows["aqc", "model-based", ""]["iae_vs_aqc"]) == 1.0
    cells = stats.cells([{**r, "controller": "x"} for r in read_records(runs / "sac_alpha2_loss")])
    assert cells  # the map's panel data is the run's records
    md = (out / "learners.md").read_text()
    assert "## Learners against AQC" in md and "experiment=learners" in md


def test_seed_table_counts_x0_stable_over_every_t_d():
    """Hand-made records: seed 0 is stable from x0 a over both t_d and from b over one only (1 of 2
    x0), seed 1 from both; AQC's records (no train_seed) do not count."""
    from rl_vs_aqc.report.seed_table import markdown, seed_rows

    def rec(seed, x0, t_d, stable, controller="td3"):
        return {"controller": controller, "train_seed": seed, "x0": x0, "t_d": t_d, "stable": stable}

    records = [rec(0, [1, -1], 10, True), rec(0, [1, -1], 30, True), rec(0, [2, 1], 10, True),
               rec(0, [2, 1], 30, False), rec(1, [1, -1], 10, True), rec(1, [1, -1], 30, True),
               rec(1, [2, 1], 10, True), rec(1, [2, 1], 30, True), rec(None, [2, 1], 30, False, "aqc")]
    policy = {"best_eval": {"frames": 4000, "attempt": 1, "candidate": "target", "worst_tail": 0.05, "n_stable": 7},
              "at_origin": {"J0": [3.0, -1.0], "mu0": [0.01]}, "train_seconds": 60.0}
    metrics = {"records": records, "policies": [{"algo": "td3", "train_seed": s, **policy} for s in (0, 1)]}
    rows = seed_rows(metrics)
    assert [(r["seed"], r["stable_x0"], r["n_x0"]) for r in rows] == [(0, 1, 2), (1, 2, 2)]
    text = markdown(rows)
    assert "**TD3**: 1 of 2 seeds meet the verdict from every test x0 (0.50, 95 % Wilson [0.09, 0.91])." in text
    assert "| 0 | 1/2 | 4,000 | 1, target | 7 | 0.05 | [3.00, -1.00] | +0.010 | 60 s |" in text


def test_an_ensemble_members_wall_is_its_share():
    """A member's train_seconds is its ensemble's wall: the wall per seed divides it by the size
    (recorded, or for older entries the row's ensemble entries ending within a second together)."""
    from rl_vs_aqc.report.learners import _walls

    pols = [{"train_seed": 0, "train_seconds": 100.0, "ensemble": True, "ensemble_size": 4},
            {"train_seed": 1, "train_seconds": 300.0, "ensemble": False, "ensemble_size": 1}]
    assert _walls({"policies": pols}) == {0: 25.0, 1: 300.0}
    legacy = [{"train_seed": s, "train_seconds": t, "ensemble": True} for s, t in
              ((0, 600.2), (1, 600.5), (2, 600.9), (3, 80.0))] + [{"train_seed": 4, "train_seconds": 70.0}]
    assert _walls({"policies": legacy}) == pytest.approx({0: 200.07, 1: 200.17, 2: 200.3, 3: 80.0, 4: 70.0}, rel=1e-3)


def test_iae_and_peak_relative_to_aqc_pair_each_rollout_where_both_are_stable():
    """Hand-made records: AQC's IAE is 1, 2, 4, 8 on four rollouts (channel seeds 0–3); seed 0's is
    twice AQC's on each, seed 1's three times, but seed 1 is unstable on rollout 3 and AQC on
    rollout 2, so those two pairs drop out. Ratios: seed 0 [2, 2, 2] (rollout 2 dropped),
    seed 1 [3, 3]: median 2 of five; resampling seeds gives medians 2 or 3, so [2, 3]. A pairing by
    position instead of by rollout, or a ratio over an unstable rollout, gives other numbers."""
    def rec(ch, iae, stable=True, seed=None):
        return {"alpha2": 2.0, "p_bar": 0.3, "t_d": 10, "x0": [1.0, -1.0], "channel_seed": ch, "iae": iae,
                "peak_norm": 2.0 * iae, "stable": stable, "train_seed": seed}
    aqc = [rec(0, 1.0), rec(1, 2.0), rec(2, 4.0, stable=False), rec(3, 8.0)]
    rows = ([rec(ch, 2.0 * v, seed=0) for ch, v in zip((3, 2, 1, 0), (8.0, 4.0, 2.0, 1.0), strict=True)]
            + [rec(ch, 3.0 * v, ch != 3, seed=1) for ch, v in enumerate((1.0, 2.0, 4.0, 8.0))])
    r = learners.relative_to(rows, aqc, "iae")
    assert (r["median"], r["rollouts"]) == (2.0, 5) and (r["low"], r["high"]) == (2.0, 3.0)
    assert learners.relative_to(rows, aqc, "peak_norm") == r  # peak is 2 × IAE on both sides
    same = learners.relative_to(aqc, aqc, "iae")
    assert (same["median"], same["low"], same["high"], same["rollouts"]) == (1.0, 1.0, 1.0, 3)
    assert learners.relative_to([rec(0, 1.0, False, 0)], aqc, "iae")["rollouts"] == 0
    # one training seed: the interval resamples its rollouts (ratios 2, 2, 5: median 2; a resample has
    # two or three 5s with probability 7/27, so the 97.5th percentile is 5)
    one = learners.relative_to([rec(ch, v, seed=0) for ch, v in enumerate((2.0, 4.0, 8.0, 40.0))], aqc, "iae")
    assert (one["median"], one["rollouts"], one["low"], one["high"]) == (2.0, 3, 2.0, 5.0)
