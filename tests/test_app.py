"""The Hydra app: every scenario composes and runs; outputs have their schema; bad input is one line."""

import json
import subprocess
import sys

import pytest
import torch
from helpers import ROOT, TINY_TRAIN, compose_raw
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

from rl_vs_aqc.config import ConfigError, validate
from rl_vs_aqc.file_formats import read_trajectories
from rl_vs_aqc.pipeline import run

SCENARIOS = sorted(p.stem for p in (ROOT / "conf" / "scenario").glob("*.yaml"))
RECORD_KEYS = {"controller", "p_bar", "alpha2", "t_d", "x0", "seed", "stable", "peak_norm", "final_norm",
               "settling_step", "iae", "effort", "loss_rate", "sector_violations", "mean_level"}




@pytest.mark.parametrize("scenario", SCENARIOS)
def test_every_scenario_runs(scenario, tmp_path):
    raw = compose_raw(f"scenario={scenario}", "eval.horizon=40", "t_d=[10,20]", "eval.tb_traces=2", *TINY_TRAIN,
               f"policy_cache={tmp_path / 'policies'}")
    res = run(validate(raw), tmp_path, raw, progress_bar=False)
    assert res["scenario"] == scenario
    n_ctrl = len(raw["scenario"]["controllers"])
    assert len(res["records"]) == 2 * 3 * n_ctrl
    expect_p = 0.3 if scenario.endswith("_loss") else 0.0
    assert {r["p_bar"] for r in res["records"]} == {expect_p}
    for f in ("metrics.json", "trajectories.pt"):
        assert (tmp_path / f).is_file()
    assert any((tmp_path / "tb").rglob("events.out.tfevents*"))


def test_default_scenario_is_compare():
    assert compose_raw()["scenario"]["controllers"] == ["aqc", "ac", "ddpg"]


def test_outputs_schema_and_tensorboard(tmp_path):
    raw = compose_raw("scenario=aqc_loss", "eval.horizon=50", "t_d=[10]", "p_bar=[0.0,0.3]", "alpha2=[2,4]",
               "eval.n_seeds=2", "eval.tb_traces=3")
    run(validate(raw), tmp_path, raw)
    m = json.loads((tmp_path / "metrics.json").read_text())
    assert set(m) >= {"scenario", "config", "records", "summary"}
    assert m["config"]["p_bar"] == [0.0, 0.3]
    assert len(m["records"]) == 2 * (1 + 2) * 1 * 3  # p̄ = 0 keeps one channel seed, p̄ = 0.3 two
    for r in m["records"]:
        assert RECORD_KEYS <= set(r)
        assert isinstance(r["stable"], bool) and len(r["x0"]) == 2
    assert {"stable_fraction", "median_settling_step"} <= set(m["summary"]["aqc"])
    # the realised loss rate follows p̄
    lossy = [r["loss_rate"] for r in m["records"] if r["p_bar"] == 0.3]
    assert 0.15 < sum(lossy) / len(lossy) < 0.45
    assert all(r["loss_rate"] == 0 for r in m["records"] if r["p_bar"] == 0.0)

    traj = read_trajectories(tmp_path)
    assert traj.batch_size[0] == len(m["records"])
    for k in ("x", "u", "v", "applied", "eta", "K", "m2"):
        assert k in traj.keys()
    assert traj["x"].shape == (len(m["records"]), 51, 2)
    i = 5
    final = float(traj["x"][i, -1].norm())
    assert final == pytest.approx(m["records"][i]["final_norm"])

    (events,) = (tmp_path / "tb").rglob("events.out.tfevents*")
    acc = EventAccumulator(str(events.parent), size_guidance={"scalars": 0})
    acc.Reload()
    tags = acc.Tags()["scalars"]
    traces = [t for t in tags if t.startswith("trace/aqc/")]
    for sig in ("x1", "x2", "v1", "K1", "K2", "M2", "ack"):
        assert sum(t.endswith("/" + sig) for t in traces) == 3, sig
    assert "summary/aqc/stable_fraction" in tags
    x1 = next(t for t in traces if t.endswith("/x1"))
    assert len(acc.Scalars(x1)) == 51
    # the values, read back with TensorBoard's own reader: a traced rollout's states are the
    # trajectory of the record its label names, and the summary scalar is the records' stable fraction
    from rl_vs_aqc.run.tensorboard_log import rollout_label, trace_indices

    i = trace_indices(len(m["records"]), 3)[1]
    tag = f"trace/aqc/{rollout_label(m['records'][i])}"
    for c in (0, 1):
        got = [e.value for e in sorted(acc.Scalars(f"{tag}/x{c + 1}"), key=lambda e: e.step)]
        assert got == pytest.approx(traj["x"][i, :, c].tolist(), rel=1e-6, abs=1e-30)
    ack = [e.value for e in sorted(acc.Scalars(f"{tag}/ack"), key=lambda e: e.step)]
    assert ack == traj["eta"][i].double().tolist()
    (frac,) = acc.Scalars("summary/aqc/stable_fraction")
    assert frac.value == pytest.approx(sum(r["stable"] for r in m["records"]) / len(m["records"]), rel=1e-6)


@pytest.mark.parametrize("override,key", [
    ("p_bar=1.5", "p_bar"), ("p_bar=[0.1,-0.2]", "p_bar"), ("t_d=[-1]", "t_d"), ("t_d=[2.5]", "t_d"),
    ("t_d=[300]", "t_d"), ("eval.horizon=0", "eval.horizon"), ("x0=[[1,2,3]]", "x0"),
    ("controller.gamma=1.0", "controller.gamma"), ("controller.Q=[[2.0]]", "controller.Q"),
    ("controller.Q=[[1.0,0.0]]", "controller.Q"), ("quantizer.m_phi=1.0", "quantizer.m_phi"),
    ("quantizer.a_hat=0", "quantizer.a_hat"), ("quantizer.mu=1.0", "quantizer.mu"),
    ("quantizer.mu=-1", "quantizer.mu"), ("channel.burst_len=0.5", "channel.burst_len"),
    ("plant.b1=0", "plant.b1"), ("policy=/nonexistent/entry", "policy"),
    ("plant.A=[[2,0],[0,0.5]]", "plant.B"), ("plant.A=[[1,0]]", "plant.A"),
])
def test_bad_values_name_the_key(override, key):
    with pytest.raises(ConfigError) as e:
        validate(compose_raw(override))
    assert e.value.key == key and str(e.value).startswith(key + "=")


def test_seeds_is_every_learners_seeds_and_ddpg_seeds_its_old_name(capsys):
    """``seeds`` (every learner's training seeds, not DDPG's alone): the old key ``ddpg_seeds`` gives
    the same config with a one-line notice; both at once is refused naming the old key."""
    new = validate(compose_raw("scenario=rl", "algo=td3", "seeds=[3,4]"))
    assert new.train_seeds == (3, 4) and capsys.readouterr().err == ""
    old = validate(compose_raw("scenario=rl", "algo=td3", "ddpg_seeds=[3,4]"))
    assert old == new
    assert capsys.readouterr().err == ("notice: ddpg_seeds is now seeds (every learner's training seeds): "
                                       "read as seeds=[3, 4]\n")
    with pytest.raises(ConfigError, match=r"^ddpg_seeds=\[4\]: is the old name of seeds: give seeds alone$"):
        validate(compose_raw("seeds=[3]", "ddpg_seeds=[4]"))


def test_explicit_plants(tmp_path):
    with pytest.raises(ConfigError, match="stabilizable"):
        validate(compose_raw("plant.A=[[2,0],[0,0.5]]", "plant.B=[[0],[1]]"))
    with pytest.raises(ConfigError, match="full column rank"):
        validate(compose_raw("plant.A=[[2,0],[0,0.5]]", "plant.B=[[1,2],[2,4]]"))
    ok = validate(compose_raw("scenario=aqc", "plant.A=[[0,1],[-1.5,0.5]]", "plant.B=[[0],[0.4]]",
                       "plant.A_w=[[0,1],[-3,0.5]]"))
    assert ok.plant.explicit
    res = run(ok, tmp_path)
    assert all(r["alpha2"] is None and r["stable"] for r in res["records"])


def test_gilbert_elliott_channel_runs(tmp_path):
    raw = compose_raw("scenario=aqc_loss", "channel=gilbert_elliott", "p_bar=0.3", "eval.horizon=60", "t_d=[10]")
    res = run(validate(raw), tmp_path, raw)
    assert len(res["records"]) == 3 and all(0 < r["loss_rate"] < 0.8 for r in res["records"])


BAD_VALUES = [("p_bar=1.5", "p_bar", "[0, 1)"), ("t_d=[2.5]", "t_d", "integer"),
              ("controller.Q=[[2.5]]", "controller.Q", "0 ≺ Q ≺ 2I"), ("x0=[[1.0]]", "x0", "2 numbers")]


def test_cli_bad_value_one_line_exit_2(tmp_path):
    """From the shell: ``error: key=value: allowed`` alone on stderr, exit 2, nothing written."""
    out = tmp_path / "run"
    override, key, allowed = BAD_VALUES[0]
    p = subprocess.run([sys.executable, "train.py", "scenario=aqc", override, f"hydra.run.dir={out}"],
                       cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert p.returncode == 2
    lines = [ln for ln in p.stderr.strip().splitlines() if ln]
    assert len(lines) == 1 and lines[0].startswith(f"error: {key}=") and allowed in lines[0]
    assert "Traceback" not in p.stderr + p.stdout
    assert {f.name for f in out.iterdir()} <= {".hydra", "train.log"}  # nothing but Hydra's own


@pytest.mark.parametrize("override,key,allowed", BAD_VALUES[1:])
def test_bad_value_is_one_line_naming_key_and_allowed(override, key, allowed):
    """The line train.py prints (``error: {ConfigError}``) for other kinds of bad value, in-process."""
    with pytest.raises(ConfigError) as e:
        validate(compose_raw("scenario=aqc", override))
    line = f"error: {e.value}"
    assert "\n" not in line and line.startswith(f"error: {key}=") and allowed in line


def test_cli_unknown_scenario(tmp_path):
    p = subprocess.run([sys.executable, "train.py", "scenario=nope", f"hydra.run.dir={tmp_path / 'run'}"],
                       cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert p.returncode != 0 and "nope" in p.stderr and "Traceback" not in p.stderr


def test_cli_aqc_loss_end_to_end(tmp_path):
    out = tmp_path / "run"
    p = subprocess.run([sys.executable, "train.py", "scenario=aqc_loss", "p_bar=0.3", f"hydra.run.dir={out}"],
                       cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr
    assert "AQC" in p.stdout and any(line.startswith("0.3 ") for line in p.stdout.splitlines())
    for f in ("metrics.json", "trajectories.pt", "tb"):
        assert (out / f).exists()
    m = json.loads((out / "metrics.json").read_text())
    assert all(r["stable"] for r in m["records"]) and len(m["records"]) == 15


def test_side_by_side_table():
    from rl_vs_aqc.run.records import format_table
    recs = [{"controller": c, "p_bar": p, "alpha2": 2.0, "stable": st, "settling_step": 12 if st else None,
             "peak_norm": pk, "iae": 3.0, "loss_rate": 0.0, "sector_violations": 0}
            for c, p, st, pk in (("aqc", 0.0, True, 2.0), ("aqc", 0.3, True, 5.0), ("ddpg", 0.0, True, 1.5),
                                 ("ddpg", 0.3, False, 1e6))]
    lines = format_table(recs).splitlines()
    assert "AQC" in lines[0] and "DDPG" in lines[0] and lines[0].index("AQC") < lines[0].index("DDPG")
    row = lines[-1].split("|")
    assert row[0].strip() == "0.3"
    assert row[1].split() == ["1.00", "12", "5", "3"] and row[2].split() == ["0.00", "-", "1e+06", "3"]


def test_records_do_not_depend_on_the_chunk_size(tmp_path):
    """Streaming evaluation: the same records, bit for bit, with chunks of 7 and 50 plants and the
    whole grid as one chunk, for AQC, AC and a learner, on a grid with loss, switch and divergence
    (α2 = 20 diverges); the traced rollouts are the same ones."""
    from rl_vs_aqc.run.evaluate import evaluate
    from rl_vs_aqc.training.policy_cache import resolve_policies

    base = ["scenario=compare", "scenario.controllers=[aqc,ac,ddpg]", "alpha2=[2,20]", "p_bar=[0,0.3]",
            "t_d=[10,25]", "eval.n_seeds=4", "eval.horizon=60", "eval.tb_traces=3", *TINY_TRAIN,
            f"policy_cache={tmp_path / 'policies'}"]
    cfgs = {c: validate(compose_raw(*base, f"eval.chunk={c}")) for c in (0, 7, 50)}
    runs = {c: evaluate(cfg, resolve_policies(cfg, progress_bar=False)) for c, cfg in cfgs.items()}
    ref = runs[0]
    assert len(ref.records) == 3 * 2 * (1 + 4) * 2 * 3 and any(r["diverged_step"] is not None for r in ref.records)
    assert any(r["stable"] for r in ref.records) and 0 < sum(r["loss_rate"] > 0 for r in ref.records)
    for c in (7, 50):
        assert runs[c].records == ref.records, c
        assert runs[c].trace_rows == ref.trace_rows
        assert torch.equal(runs[c].traces["x"], ref.traces["x"]) and torch.equal(runs[c].traj["x"], ref.traj["x"])


def test_trajectories_auto_keeps_them_for_small_runs_only(tmp_path, capsys):
    small = validate(compose_raw("scenario=aqc_loss", "t_d=[10]", "eval.horizon=20"))
    big = compose_raw("scenario=aqc_loss", "t_d=[10]", "eval.horizon=20", "eval.n_seeds=3334", "eval.tb_traces=0")
    assert small.eval.trajectories is True and validate(big).eval.trajectories is False  # 3 × 3,334 = 10,002
    assert validate(compose_raw("scenario=aqc_loss", "eval.n_seeds=3334", "eval.trajectories=true")).eval.trajectories
    run(validate(big), tmp_path, big, progress_bar=False)
    out = capsys.readouterr().out
    assert "trajectories not kept: 10,002 rollouts > 10,000" in out and not (tmp_path / "trajectories.pt").exists()
    with pytest.raises(ConfigError, match="eval.trajectories"):
        validate(compose_raw("eval.trajectories=maybe"))
    with pytest.raises(ConfigError, match="eval.chunk"):
        validate(compose_raw("eval.chunk=-1"))


def test_a_learners_seeds_in_one_batch_give_each_seeds_own_records(tmp_path):
    """A learner's training seeds roll out as one batch (seed i's policy on rows i·N … (i+1)·N − 1),
    each seed's cells cut as alone and packed whole: its records, bit for bit, its inputs u and gains
    K and its traced rollouts are each seed's evaluated alone with the same ``eval.chunk``: 7 (every
    batch one piece of one seed, N = 48), 100 (two seeds a batch) and 0 (all three). Fails when a
    block goes to the wrong seed's policy, its records to the wrong train_seed, or a policy acts on
    other blocks than alone (a float32 tanh's last bits depend on its block's length)."""
    from rl_vs_aqc.run.evaluate import batches, evaluate
    from rl_vs_aqc.training.policy_cache import resolve_policies

    base = ["scenario=ddpg_loss", "scenario.controllers=[ddpg]", "alpha2=[2,20]", "p_bar=[0,0.3]", "t_d=[10,25]",
            "eval.n_seeds=3", "eval.horizon=40", "eval.tb_traces=2", *TINY_TRAIN,
            f"policy_cache={tmp_path / 'policies'}"]
    assert batches(3, 72, 150) == [[(0, 0, 72), (1, 0, 72)], [(2, 0, 72)]]
    assert batches(2, 9, 4) == [[(0, 0, 4)], [(0, 4, 8)], [(0, 8, 9)], [(1, 0, 4)], [(1, 4, 8)], [(1, 8, 9)]]
    assert batches(3, 5, 0) == [[(0, 0, 5), (1, 0, 5), (2, 0, 5)]] and batches(2, 3, 7) == [[(0, 0, 3), (1, 0, 3)]]
    for chunk in (7, 100, 0):
        alone = []
        for s in (0, 1, 2):
            cfg = validate(compose_raw(*base, f"seeds=[{s}]", f"eval.chunk={chunk}"))
            alone.append(evaluate(cfg, resolve_policies(cfg, progress_bar=False)))
        assert alone[0].records != alone[1].records  # the seeds' policies differ
        per_seed = len(alone[0].records)
        assert per_seed == 48
        cfg = validate(compose_raw(*base, "seeds=[0,1,2]", f"eval.chunk={chunk}"))
        together = evaluate(cfg, resolve_policies(cfg, progress_bar=False))
        assert together.records == [r for ev in alone for r in ev.records], chunk
        assert [r["train_seed"] for r in together.records] == [s for s in (0, 1, 2) for _ in range(per_seed)]
        assert together.trace_rows == [i * per_seed + r for i, ev in enumerate(alone) for r in ev.trace_rows]
        assert torch.equal(together.traces["x"], torch.cat([ev.traces["x"] for ev in alone]))
        for key in ("x", "u", "K"):
            assert torch.equal(together.traj[key], torch.cat([ev.traj[key] for ev in alone])), (chunk, key)


@pytest.mark.slow  # four runs (a minute on 2 cores): .ci/run runs it after make test
def test_the_api_docs_run(tmp_path, monkeypatch, capsys):
    """docs/api.md's code, run as written (in a scratch copy of the repository's entry point)."""
    import re
    import shutil

    text = (ROOT / "docs" / "api.md").read_text()
    blocks = re.findall(r"```python\n(.*?)```", text, re.S)
    assert len(blocks) == 3
    shutil.copy(ROOT / "train.py", tmp_path / "train.py")
    shutil.copytree(ROOT / "conf", tmp_path / "conf")
    monkeypatch.chdir(tmp_path)
    scope: dict = {}
    exec(blocks[0], scope)
    assert {r["controller"] for r in scope["records"]} == {"aqc", "deadbeat"} and len(scope["records"]) == 120
    assert scope["stable"]["aqc"] > 0
    exec(blocks[1], scope)
    df = scope["df"]
    assert list(df.columns[:3]) == ["controller", "p_bar", "alpha2"] and len(df) == 3
    assert df["stable"].dtype == bool and set(df["controller"]) == {"aqc"}
    exec(blocks[2], scope)  # a two-axis sweep as one table
    assert scope["table"].shape == (2, 2) and list(scope["table"].columns) == [0.15, 0.6]
    assert ((scope["table"] >= 0) & (scope["table"] <= 1)).all().all() and len(scope["runs"]) == 4


def test_without_the_quantizer_aqc_is_ac_and_learners_apply_u(tmp_path):
    """quantizer.enabled=false (the ablation of issue #16): v = u for every controller, so AQC's
    records are AC's (its law without the quantizer), a learner's commands are applied unquantized,
    and the trained policy's cache key is the one with the quantizer (training keeps it)."""
    from rl_vs_aqc.run.evaluate import evaluate
    from rl_vs_aqc.training.policy_cache import (
        PolicyMissingError,
        fingerprint_hash,
        resolve_policies,
        training_fingerprint,
    )

    over = ["scenario.controllers=[aqc,ac,ddpg]", "alpha2=[2,12]", "p_bar=[0,0.3]", "t_d=[10]", "eval.n_seeds=3",
            "eval.horizon=60", *TINY_TRAIN, f"policy_cache={tmp_path / 'policies'}"]
    off = validate(compose_raw(*over, "quantizer.enabled=false"))
    with pytest.raises(PolicyMissingError, match=r"DDPG seeds \[0\]: not trained"):
        evaluate(off)  # evaluation loads, never trains
    assert not (tmp_path / "policies").exists() or not any((tmp_path / "policies").iterdir())
    ev = evaluate(off, resolve_policies(off, progress_bar=False))
    by = {c: [{k: v for k, v in r.items() if k != "controller"} for r in ev.records if r["controller"] == c]
          for c in ("aqc", "ac", "ddpg")}
    assert by["aqc"] == by["ac"] and any(r["stable"] for r in by["aqc"]) and not all(r["stable"] for r in by["aqc"])
    # while a plant runs (a diverged one gets no command), every command is applied as it is
    compared = 0
    for i, r in enumerate(ev.records):
        if r["controller"] == "ddpg":
            end = r["diverged_step"] or 60  # x(d) diverged: u(d−1) was the last command applied
            assert torch.equal(ev.traj["u"][i, 1:end], ev.traj["v"][i, 1:end])
            compared += end - 1
    assert compared > 100 and all(r["mean_level"] is None for r in ev.records)
    on = validate(compose_raw(*over))
    assert fingerprint_hash(training_fingerprint(on)) == fingerprint_hash(training_fingerprint(off))
    quantized = [r for r in evaluate(on).records if r["controller"] == "aqc"]
    assert [r["peak_norm"] for r in quantized] != [r["peak_norm"] for r in by["aqc"]]  # the switch matters


def test_gc_paused_restores_the_collector_also_after_an_error():
    """Off inside; afterwards as before (on stays on after an exception, off stays off)."""
    import gc

    from rl_vs_aqc.run.records import gc_paused

    assert gc.isenabled()
    with pytest.raises(RuntimeError), gc_paused():
        assert not gc.isenabled()
        raise RuntimeError
    assert gc.isenabled()
    gc.disable()
    try:
        with gc_paused():
            pass
        assert not gc.isenabled()
    finally:
        gc.enable()


def test_the_grid_is_the_product_in_order_with_one_seed_for_lossless_cells():
    """make_grid against the nested loops it stands for: cells in α2, p̄, t_d, x0, seed order, and
    a p̄ = 0 cell once (seed 0)."""
    from rl_vs_aqc.evaluation.grid import make_grid

    alpha2, p_bar, t_d, x0 = [1.0, 7.0], [0.0, 0.3, 0.0, 0.6], [10, 20, 30], [[1.0, -1.0], [-1.5, 0.5]]
    want = [(a, p, t, x, s) for a in alpha2 for p in p_bar for t in t_d for x in x0
            for s in range(4 if p > 0 else 1)]
    g = make_grid(alpha2, p_bar, t_d, x0, 4)
    got = list(zip(g.alpha2.tolist(), g.p_bar.tolist(), g.t_d.tolist(), g.x0.tolist(), g.seed.tolist(), strict=True))
    assert got == [(a, p, t, x, s) for a, p, t, x, s in want]
    assert g.x0_index.tolist() == [x0.index(x) for _, _, _, x, _ in want]
