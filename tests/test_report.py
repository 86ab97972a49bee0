"""The report: statistics against closed forms, each experiment on a reduced grid, figures drawn
from the data, the one-command report whose summary numbers equal the metrics they came from."""

import csv
import json
import math
import re
import statistics
import subprocess
import sys

import matplotlib.image as mpimg
import matplotlib.pyplot as plt
import pytest
import torch
from helpers import ROOT, TINY_TRAIN, compose_raw, load_script
from matplotlib.text import Text
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

from rl_vs_aqc.config import ConfigError, validate
from rl_vs_aqc.file_formats import read_records
from rl_vs_aqc.pipeline import run
from rl_vs_aqc.report import figures, learners, stats
from rl_vs_aqc.run.evaluate import evaluate

# a small grid every experiment accepts (t_d, horizon and seeds reduced)
REDUCED = ["t_d=[10,20]", "eval.horizon=80", "eval.n_seeds=3", "seeds=[0,1]", *TINY_TRAIN]


def test_wilson_interval_matches_closed_form():
    z = 1.959963984540054
    for k, n in ((8, 10), (0, 100), (37, 50)):
        p = k / n
        centre = (p + z * z / (2 * n)) / (1 + z * z / n)
        half = z / (1 + z * z / n) * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n))
        lo, hi = stats.wilson_interval(k, n)
        assert lo == pytest.approx(max(0.0, centre - half), abs=1e-12) and hi == pytest.approx(centre + half, abs=1e-12)
    lo, hi = stats.wilson_interval(8, 10)  # the textbook value
    assert (round(lo, 4), round(hi, 4)) == (0.4902, 0.9433)


def _rec(c, a, p, td, x, ch, ok, ts=None):
    return {"controller": c, "alpha2": a, "p_bar": p, "t_d": td, "x0": x, "channel_seed": ch, "stable": ok,
            "train_seed": ts}


def test_a_trial_succeeds_only_when_every_t_d_and_x0_is_stable():
    recs = [_rec("aqc", 2.0, 0.3, td, [x, 0], ch, not (ch == 1 and td == 20 and x == 1))
            for ch in range(4) for td in (10, 20) for x in (1, 2)]
    recs += [_rec("ddpg", 2.0, 0.3, 10, [1, 0], ch, ts == 0, ts) for ts in (0, 1, 2) for ch in range(4)]
    g = stats.cells(recs)
    a = g[("aqc", 2.0, 0.3)]
    assert (a.trials, a.successes, a.rollouts, a.stable_rollouts) == (4, 3, 16, 15) and not a.check
    d = g[("ddpg", 2.0, 0.3)]
    assert (d.trials, d.successes) == (12, 4) and d.p == pytest.approx(1 / 3)
    assert stats.edge({1.0: True, 2.0: True, 3.0: False, 4.0: True}) == 2.0
    assert stats.edge({1.0: False, 2.0: True}) is None


def test_p_bar_zero_cells_keep_one_channel_seed(tmp_path):
    raw = compose_raw("scenario=aqc_loss", "p_bar=[0,0.3]", "eval.n_seeds=4", "t_d=[10]", "eval.horizon=30")
    ev = evaluate(validate(raw))
    assert sum(r["p_bar"] == 0 for r in ev.records) == 3 and sum(r["p_bar"] == 0.3 for r in ev.records) == 12


def _png(path):
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    img = mpimg.imread(path)
    assert img.shape[0] > 300 and img.shape[1] > 300 and img[..., :3].std() > 0.05  # drawn, not blank


@pytest.mark.parametrize("name", [pytest.param("fig5", marks=pytest.mark.slow),
                                  pytest.param("fig6", marks=pytest.mark.slow), "table1"])
def test_each_experiment_runs_on_a_reduced_grid(name, tmp_path):
    extra = ["alpha2=[1,2,3]", "certify=false"] if name == "table1" else []  # certified rows: test_certify
    raw = compose_raw(f"experiment={name}", *REDUCED, *extra, f"policy_cache={tmp_path / 'policies'}")
    cfg = validate(raw)
    assert cfg.experiment == name
    res = run(cfg, tmp_path / "run", raw, progress_bar=False)
    out = tmp_path / "run"
    records = read_records(out)
    assert len(records) == len(res["records"])
    if name == "fig5":
        _png(out / "fig5.png")
        nominal = read_records(out / "nominal")
        assert {r["alpha2"] for r in nominal} == {1.5} and len(nominal) == 3 + 2 * 3  # AQC, DDPG × 2 seeds; 3 x0
    elif name == "fig6":
        _png(out / "fig6.png")
        assert {r["p_bar"] for r in records} == {0.15, 0.3, 0.6}
    else:
        for f in ("table1.md", "table1_loss.md", "table1_loss.csv"):
            assert (out / f).is_file()
        _png(out / "robustness.png")
        with open(out / "table1.csv") as f:
            rows = list(csv.DictReader(f))
        assert list(rows[0]) == ["alpha2", "rl", "aqc", "ac", "rl_fraction", "aqc_fraction", "ac_fraction"]
        assert [r["alpha2"] for r in rows] == ["1", "2", "3"]
        for row in rows:  # recomputed from the records: η ≡ 1, every t_d, x0 and training seed
            for c, col in (("ddpg", "rl"), ("aqc", "aqc"), ("ac", "ac")):
                sel = [r["stable"] for r in records if r["controller"] == c and r["p_bar"] == 0
                       and r["alpha2"] == float(row["alpha2"])]
                assert len(sel) == (2 if c == "ddpg" else 1) * 2 * 3
                assert row[col] == ("true" if all(sel) else "false")
                assert float(row[f"{col}_fraction"]) == pytest.approx(sum(sel) / len(sel), abs=1e-4)
        text = (out / "table1_loss.md").read_text()
        assert "n = 6" in text and "n = 3" in text  # 3 channel seeds × 2 DDPG seeds; 3 for AQC and AC
    (tb_run,) = (out / "tb").glob(f"{name}_p*_s0")  # the run's readable name: scenario, p̄, seed
    ea = EventAccumulator(str(tb_run))
    ea.Reload()
    assert any(t.startswith("figures/") for t in ea.Tags()["images"])


def test_fig5_lines_are_the_trajectories():
    raw = compose_raw("experiment=fig5", "scenario.controllers=[aqc]", "t_d=[10,20]", "eval.horizon=60")
    ev = evaluate(validate(raw))
    fig = figures.fig5(ev.records, ev.traj["x"], ("aqc",), steps=60)
    ax_x1, ax_x2 = fig.axes[:2]
    drawn = [ln for ln in ax_x1.get_lines() if len(ln.get_xdata()) == 61]
    assert len(drawn) == len(ev.records) == 6
    for i, ln in enumerate(drawn):
        assert torch.allclose(torch.as_tensor(ln.get_ydata()), ev.traj["x"][i, :, 0])
    styles = {(ln.get_color() if isinstance(ln.get_color(), str) else tuple(ln.get_color()), ln.get_linestyle())
              for ln in drawn}
    assert len(styles) == 6  # a colour per t_d × a style per x0
    assert [ln.get_xdata()[0] for ln in ax_x2.get_lines() if len(ln.get_xdata()) == 2][:2] == [10, 20]  # switches


@pytest.mark.parametrize("algos, dists, variant, title", [
    (["sac"], ["alpha2_loss"], "recurrent", "SAC (recurrent)\nalpha2_loss"),  # one learner's rows: the narrowest
    (["ddpg", "sac"], ["nominal", "alpha2", "alpha2_loss", "alpha2_loss_ack"], "history4",
     "SAC (history4)\nalpha2_loss")])
def test_the_learners_maps_keep_every_label_inside_the_figure(algos, dists, variant, title):
    """learners.png's title, panel titles and axis labels are drawn inside the figure however many
    columns it has (a one-column figure once cut its title and its α2 labels off); a variant's panel
    is named as its table row (it once read "SAC+HISTORY4", a tuned learner's "DDPG_TUNED+TUNED")."""
    spec = learners.validate_spec({**compose_raw("experiment=learners")["learners"], "algos": algos,
                                   "distributions": dists,
                                   "variants": {variant: {"algos": ["sac"], "distributions": ["alpha2_loss"],
                                                          "overrides": ["algo.history=4"]}}})
    alphas, p_bars = [float(a) for a in range(1, 21)], [0.0, 0.15, 0.3, 0.6]
    keys = [f"{a}/{d}" for a in algos for d in dists] + list(spec.variant_panels()) + ["aqc", "ac"]
    panels = {k: {(k, a, p): stats.Cell(k, a, p, 10, 5, 30, 15, 0.2, 0.8) for a in alphas for p in p_bars}
              for k in keys}
    fig = figures.robustness_maps(panels, algos, dists, spec.variant_panels())
    assert title in [ax.get_title() for ax in fig.axes]
    renderer = fig.canvas.get_renderer()
    fig.draw(renderer)
    box = fig.bbox
    texts = [t for t in fig.findobj(Text) if t.get_visible() and t.get_text()]
    assert any("P(✓) over training seeds" in t.get_text() for t in texts) and len(texts) > 100
    for t in texts:
        e = t.get_window_extent(renderer)
        assert box.x0 - 0.5 <= e.x0 and e.x1 <= box.x1 + 0.5 and box.y0 - 0.5 <= e.y0 and e.y1 <= box.y1 + 0.5, \
            t.get_text()
    plt.close(fig)


def test_experiment_bad_values_are_one_line(capsys):
    with pytest.raises(ConfigError, match="p_bar"):
        validate(compose_raw("experiment=fig6", "p_bar=0"))
    with pytest.raises(ConfigError, match="eval.trajectories"):
        validate(compose_raw("experiment=fig5", "eval.trajectories=false"))
    with pytest.raises(ConfigError, match="seeds"):
        validate(compose_raw("seeds=[1,1]"))
    with pytest.raises(ConfigError, match="seeds"):
        validate(compose_raw("experiment=table1", f"policy={ROOT}"))
    p = subprocess.run([sys.executable, "report.py", "p_bar=2"], cwd=ROOT, capture_output=True, text=True,
                       timeout=120)
    assert p.returncode == 2 and p.stderr.strip().splitlines() == ["error: p_bar=2.0: must lie in [0, 1)"]
    assert _report_cli().main(["eval.nope=1"]) == 2  # Hydra's own error, also one line (in-process)
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and err.startswith("error: ") and "eval.nope" in err


def test_run_dirs_have_readable_names(tmp_path):
    p = subprocess.run([sys.executable, str(ROOT / "train.py"), "scenario=aqc_loss", "p_bar=0.3", "seed=1",
                        "eval.horizon=30", "t_d=[10]"], cwd=tmp_path, capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr[-2000:]
    (run_dir,) = (tmp_path / "outputs" / "runs" / "aqc_loss_p0.3_s1").iterdir()
    assert (run_dir / "metrics.json").is_file()
    assert [d.name for d in (run_dir / "tb").iterdir()] == ["aqc_loss_p0.3_s1"]  # TensorBoard's run name


def _number_after(text: str, label: str) -> str:
    m = re.search(re.escape(label) + r"\s*([-\d.e+]+)", text)
    assert m, label
    return m.group(1)


@pytest.mark.slow  # make test stays under 4 minutes; .ci/run runs the slow tests after it
def test_report_writes_everything_and_its_numbers_are_the_metrics(tmp_path):
    out = tmp_path / "report"
    p = subprocess.run([sys.executable, "report.py", "--out", str(out), *REDUCED, "eval.n_seeds=2",
                        f"policy_cache={tmp_path / 'policies'}"], cwd=ROOT, capture_output=True, text=True,
                       timeout=600)
    assert p.returncode == 0, p.stderr[-3000:]
    for f in ("fig5.png", "fig6.png", "robustness.png"):
        _png(out / f)
    for f in ("table1.md", "table1.csv", "table1_loss.md", "table1_loss.csv", "summary.md", "summary.json"):
        assert (out / f).is_file(), f
    md = (out / "summary.md").read_text()
    runs = out / "runs"
    # claim 1: AQC's stable count in Fig. 5, from fig5's metrics
    fig5 = [r for r in read_records(runs / "fig5") if r["controller"] == "aqc"]
    assert f"AQC stable in {sum(r['stable'] for r in fig5)}/{len(fig5)} rollouts" in md
    # claim 2: medians on the nominal plant
    nom = [r for r in read_records(runs / "fig5" / "nominal") if r["controller"] == "aqc"]
    settle = [r["settling_step"] for r in nom if r["settling_step"] is not None]
    over = statistics.median(r["peak_norm"] / math.hypot(*r["x0"]) for r in nom)
    sec = {m.group(1): m.group(2) for m in re.finditer(r"## (\d)\. .*?\n(.*?)(?=\n## |\Z)", md, re.S)}
    row = next(line for line in sec["2"].splitlines() if line.startswith("| AQC | "))
    cells = [c.strip() for c in row.split("|")[1:-1]]
    assert cells[2] == (f"{statistics.median(settle):.0f}" if settle else "–") and cells[3] == f"{over:.3g}"
    # claim 3: the α2 edges, from table1's records
    t1 = read_records(runs / "table1")
    for c, label in (("aqc", "AQC"), ("ac", "AC"), ("ddpg", "RL")):
        ok = {a: all(r["stable"] for r in t1 if r["controller"] == c and r["alpha2"] == a and r["p_bar"] == 0)
              for a in sorted({r["alpha2"] for r in t1})}
        edge = None
        for a in sorted(ok):
            if not ok[a]:
                break
            edge = a
        line = next(line for line in sec["3"].splitlines() if line.startswith(f"| {label} | "))
        assert line.split("|")[2].strip() == ("–" if edge is None else f"{edge:g}")
    # claim 4: P(✓) at α2 = 2, p̄ = 0.3 for AQC (trials = channel seeds)
    sel = [r for r in t1 if r["controller"] == "aqc" and r["alpha2"] == 2.0 and r["p_bar"] == 0.3]
    trials = {}
    for r in sel:
        trials[r["channel_seed"]] = trials.get(r["channel_seed"], True) and r["stable"]
    k, n = sum(trials.values()), len(trials)
    lo, hi = stats.wilson_interval(k, n)
    assert f"{k / n:.2f} [{lo:.2f}, {hi:.2f}] (n = {n})" in sec["4"]
    # claim 5: the certificate, from fig6's design
    p_star = json.loads((runs / "fig6" / "metrics.json").read_text())["design"]["max_guaranteed_p_bar"]
    assert _number_after(md, "Largest guaranteed p̄ =") == f"{p_star:.4f}"
    # the yes/no verdicts of summary.json, recomputed here from the records
    s_json = json.loads((out / "summary.json").read_text())
    ok_sets = {}
    for c in ("ddpg", "aqc", "ac"):
        trials = {}
        for r in t1:
            if r["controller"] == c and r["p_bar"] == 0:
                key = (r["alpha2"], r["train_seed"])
                trials[key] = trials.get(key, True) and r["stable"]
        ok_sets[c] = {a for a in {k[0] for k in trials} if all(v for k, v in trials.items() if k[0] == a)}
    assert s_json["table1"]["order_holds"] == (ok_sets["ddpg"] <= ok_sets["aqc"] <= ok_sets["ac"])
    def p_check(c, p):
        tr = {}
        for r in t1:
            if r["controller"] == c and r["p_bar"] == p and r["alpha2"] == 2.0:
                key = (r["train_seed"], r["channel_seed"])
                tr[key] = tr.get(key, True) and r["stable"]
        return sum(tr.values()) / len(tr)
    lossy = sorted({r["p_bar"] for r in t1 if r["p_bar"] > 0})
    assert s_json["loss"]["aqc_at_least_ddpg_everywhere"] == all(p_check("aqc", p) >= p_check("ddpg", p) for p in lossy)
    d5 = [r for r in read_records(runs / "fig5") if r["controller"] == "ddpg"]
    for c, recs in (("aqc", fig5), ("ddpg", [r for r in d5 if r["train_seed"] == d5[0]["train_seed"]])):
        t_ds = sorted({r["t_d"] for r in recs})
        peaks = [max(r["peak_after_switch"] for r in recs if r["t_d"] == t) for t in t_ds]
        assert s_json["switch"][c]["peak_non_increasing_in_t_d"] == all(a >= b for a, b in zip(peaks, peaks[1:]))
    assert s_json["certificate"]["certified"] == {f"{p:g}": p < p_star for p in s_json["certificate"]["tested_p_bar"]}
    # reproduction explained: the sweep's files, and the summary's closest setting is the CSV's best
    _png(out / "sensitivity.png")
    sens = list(csv.DictReader(open(out / "sensitivity.csv")))
    best = max(int(r["matches"]) for r in sens)
    n_best = sum(int(r["matches"]) == best for r in sens)
    assert len(sens) == 2 * 16 * 2 * 3 * 3 * 2 + 4 and f"## Closest settings ({n_best} with {best}/40" in (
        out / "sensitivity.md").read_text()
    assert "## Reproduction explained" in md and f"{n_best} settings" in md
    # every value used: each experiment's resolved config
    s = json.loads((out / "summary.json").read_text())
    assert s["configs"]["table1"]["seeds"] == [0, 1] and "experiment=table1" in md


def test_report_composes_the_paper_training_protocol():
    sys.path.insert(0, str(ROOT))
    from report import compose_experiments

    exps = compose_experiments(["train=paper"])
    assert set(exps) == {"fig5", "fig6", "table1", "sensitivity"}
    # the sensitivity RL row scores the seeds table1 trains, under the same training config
    assert exps["sensitivity"][0].train_seeds == exps["table1"][0].train_seeds
    assert exps["sensitivity"][0].train == exps["table1"][0].train
    for cfg, _ in exps.values():
        assert cfg.train.preset == "paper" and cfg.train.frames == 750_000 and cfg.train.n_envs == 1
    assert exps["table1"][0].train_seeds == (0, 1, 2, 3, 4) and exps["table1"][0].eval.n_seeds == 100


def _report_cli():
    """``report.py`` as a module (it is a script at the repository's root)."""
    return load_script("report_cli", "report.py")


def test_report_commit_says_when_the_tree_is_dirty(tmp_path):
    """The summary's commit names the checkout's HEAD, marked -dirty when tracked files changed."""
    mod = _report_cli()

    def git(*args):
        return subprocess.run(["git", *args], cwd=tmp_path, check=True, capture_output=True, text=True).stdout

    git("init", "-q")
    (tmp_path / "a.txt").write_text("1\n")
    git("add", "a.txt")
    git("-c", "user.name=t", "-c", "user.email=t@t", "commit", "-q", "-m", "one")
    head = git("rev-parse", "--short=7", "HEAD").strip()
    assert mod._commit(tmp_path) == head
    (tmp_path / "a.txt").write_text("2\n")
    assert mod._commit(tmp_path) == f"{head}-dirty"
    assert mod._commit(tmp_path / "missing") == "unknown"
