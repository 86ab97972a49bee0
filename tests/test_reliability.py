"""Reliability (issue 5): divergence-safe numerics, property tests, crash safety, determinism."""

import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch
from helpers import ROOT, TINY_TRAIN, compose_cfg
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

from rl_vs_aqc.design import gain_update
from rl_vs_aqc.envs import QuantizedPlantEnv
from rl_vs_aqc.file_formats import read_trajectories
from rl_vs_aqc.pipeline import run
from rl_vs_aqc.quantizer import choose_level_gain, choose_level_trajectory, sector_delta, sector_levels

F64 = torch.float64
LEVELS = sector_levels(3.0, 1.3, 10.0, -30)
finite = st.floats(-1e6, 1e6, allow_nan=False, allow_infinity=False)


# ------------------------------------------------------------------ numerics
def test_divergence_is_a_verdict_not_a_nan(tmp_path):
    """A plant far past the AQC's reach (α2 = 200) and AC: recorded unstable at a step, with
    finite gains, trajectories, metrics (strict JSON) and TensorBoard values."""
    cfg, raw = compose_cfg(tmp_path, "scenario=ac", "alpha2=[2,200]", "t_d=[10]", "eval.horizon=120",
                           "eval.tb_traces=6")
    res = run(cfg, tmp_path / "run", raw, progress_bar=False)
    bad = [r for r in res["records"] if r["alpha2"] == 200]
    assert bad and all(not r["stable"] and r["diverged_step"] is not None and r["diverged_step"] > 10
                       for r in bad)
    assert all(r["stable"] and r["diverged_step"] is None for r in res["records"] if r["alpha2"] == 2)
    json.loads((tmp_path / "run" / "metrics.json").read_text(),
               parse_constant=lambda c: pytest.fail(f"non-finite {c} in metrics.json"))
    traj = read_trajectories(tmp_path / "run")
    for key in ("x", "u", "v", "applied", "K", "m2"):
        assert torch.isfinite(traj[key]).all(), key
    (events,) = (tmp_path / "run" / "tb").rglob("events.out.tfevents*")
    acc = EventAccumulator(str(events.parent), size_guidance={"scalars": 0})
    acc.Reload()
    for tag in acc.Tags()["scalars"]:
        assert all(math.isfinite(e.value) for e in acc.Scalars(tag)), tag


def test_training_buffer_and_losses_stay_finite(tmp_path):
    from rl_vs_aqc.envs.build import make_design, make_plants
    from rl_vs_aqc.evaluation.grid import make_grid
    from rl_vs_aqc.training.loop import train
    cfg, _ = compose_cfg(tmp_path, *TINY_TRAIN, "train.x0_low=-15", "train.x0_high=15")  # many terminations
    design = make_design(cfg, make_plants(cfg, make_grid([2.0], [0.0], [10], [[1.0, -1.0]], 1)))
    res = train(cfg, design, tmp_path / "w", progress_bar=False)[0]
    assert sum(r["diverged"] for r in res.curve) > 0
    for r in res.curve[1:]:
        assert math.isfinite(r["loss_value"]) and math.isfinite(r["loss_actor"])
    assert all(torch.isfinite(p).all() for p in res.actor.parameters())


@settings(max_examples=150, deadline=None)
@given(k=st.lists(finite, min_size=2, max_size=2), gamma=st.floats(0.05, 0.95))
def test_gain_rule_property(k, gamma):
    """The chosen level satisfies (eq:sector_condition) unless flagged, and the next coarser fails."""
    K = torch.tensor([k], dtype=F64)
    B = torch.tensor([[0.0], [0.4]], dtype=F64)
    P = torch.diag(torch.tensor([1.0, 2.0], dtype=F64))
    R = torch.eye(2, dtype=F64)
    idx, viol = choose_level_gain(K, B, P, R, gamma, LEVELS)
    d = sector_delta(LEVELS.m2)
    lhs = 2 * d**2 * float(K @ K.T) * 0.32  # λmax of 2δ²KᵀBᵀPBK for m = 1
    ok = lhs <= (1 - gamma) * (1 + 1e-9)
    if bool(viol):
        assert not ok.any()
    else:
        assert ok[idx] and (idx == 0 or not ok[idx - 1])


@settings(max_examples=150, deadline=None)
@given(u=finite, x=st.lists(finite, min_size=2, max_size=2))
def test_trajectory_rule_property(u, x):
    B = torch.tensor([[0.0], [0.4]], dtype=F64)
    P = torch.diag(torch.tensor([1.0, 2.0], dtype=F64))
    idx, viol = choose_level_trajectory(torch.tensor([u], dtype=F64), torch.tensor(x, dtype=F64), B, P,
                                        torch.eye(2, dtype=F64), 0.5, LEVELS)
    assert 0 <= int(idx) < len(LEVELS.m2)
    d = float(sector_delta(LEVELS.m2[idx]))
    if not bool(viol):
        assert 2 * d * d * 0.32 * u * u <= 0.5 * (x[0] ** 2 + x[1] ** 2) * (1 + 1e-9) + 1e-300


@settings(max_examples=150, deadline=None)
@given(K=st.lists(finite, min_size=2, max_size=2), xp=st.lists(finite, min_size=2, max_size=2),
       x=st.lists(finite, min_size=2, max_size=2), qs=finite, eta=st.booleans())
def test_gain_update_property(K, xp, x, qs, eta):
    """Finite in, finite out; η = 0 holds the gain."""
    def t(v):
        return torch.tensor(v, dtype=F64)

    P = torch.diag(t([1.0, 2.0]))
    B = t([[0.0], [0.4]])
    A_s = t([[0.0, 1.0], [0.0, 0.0]])
    K1 = gain_update(t([K]), t(xp), t(x), t([qs]), torch.tensor(eta), A_s, B, P, torch.eye(1, dtype=F64))
    assert torch.isfinite(K1).all()
    if not eta:
        assert torch.equal(K1, t([K]))


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(x=st.lists(finite, min_size=2, max_size=2), u=st.one_of(finite, st.just(math.inf), st.just(math.nan)),
       alpha=st.floats(-50, 50), mode=st.sampled_from(["train", "eval"]))
def test_env_step_property(x, u, alpha, mode):
    """Any state and command: the next state is finite; a divergence is flagged and terminates."""
    from rl_vs_aqc.plant import second_order
    A, B = second_order(torch.tensor([alpha]), -0.5, 0.4)
    env = QuantizedPlantEnv(A, B, torch.tensor([x], dtype=F64), levels=LEVELS,
                            P=torch.diag(torch.tensor([1.0, 2.0], dtype=F64)).expand(1, 2, 2), k_on=0,
                            mode=mode, x_div=1e6, T_h=20.0, psi=0.1)
    td = env.reset()
    td["action"] = torch.tensor([[u]], dtype=F64)
    nxt = env.step(td)["next"]
    assert torch.isfinite(nxt["observation"]).all() and torch.isfinite(nxt["reward"]).all()
    norm = float(nxt["observation"].norm())
    if bool(nxt["diverged"]):
        assert bool(nxt["terminated"])
    else:
        assert norm < 1e6


# ------------------------------------------------------------------ crash safety
KILL_ARGS = ["train.frames=6400", "train.n_envs=4", "train.episode_len=50", "train.eval_every=800",
             "train.checkpoint_every=200", "train.batch_size=32", "train.buffer_size=10000", "scenario=ddpg",
             "eval.horizon=20", "t_d=[5]", "x0=[[1.0,-1.0]]"]


def _train_cmd(cache: Path, out: Path, *extra: str) -> list[str]:
    return [sys.executable, "train.py", *KILL_ARGS, f"policy_cache={cache}", f"hydra.run.dir={out}", *extra]


@pytest.mark.slow
def test_sigkill_then_resume_gives_the_uninterrupted_weights(tmp_path):
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    ref = subprocess.run(_train_cmd(tmp_path / "ref", tmp_path / "r0"), cwd=ROOT, capture_output=True,
                         text=True, timeout=300, env=env)
    assert ref.returncode == 0, ref.stderr[-2000:]
    # the same training, killed with SIGKILL once a few checkpoints exist
    proc = subprocess.Popen(_train_cmd(tmp_path / "kill", tmp_path / "r1"), cwd=ROOT, env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    ckpt = None
    deadline = time.time() + 240
    while time.time() < deadline and proc.poll() is None:
        found = list((tmp_path / "kill").glob("*.partial/checkpoint.zip"))
        if found and ckpt is None:
            ckpt, first_seen = found[0], time.time()
        if ckpt is not None and time.time() - first_seen > 2.0:
            break
        time.sleep(0.05)
    assert proc.poll() is None, "the training finished before it could be killed"
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    assert ckpt is not None and ckpt.is_file()
    assert not [p for p in (tmp_path / "kill").iterdir() if p.is_dir() and not p.name.endswith(".partial")]
    res = subprocess.run(_train_cmd(tmp_path / "kill", tmp_path / "r2", "train.resume=true"), cwd=ROOT,
                         capture_output=True, text=True, timeout=300, env=env)
    assert res.returncode == 0, res.stderr[-2000:]
    (a,) = [p for p in (tmp_path / "ref").iterdir() if p.is_dir()]
    (b,) = [p for p in (tmp_path / "kill").iterdir() if p.is_dir()]
    wa, wb = torch.load(a / "actor.pt"), torch.load(b / "actor.pt")
    for k in wa:
        assert torch.equal(wa[k], wb[k]), k
    # it resumed, from a checkpoint part of the way through, and said so
    ma, mb = (json.loads((d / "meta.json").read_text()) for d in (a, b))
    assert ma["resumed_from"] is None and 0 < mb["resumed_from"] < mb["frames"]
    assert f"resumed from the checkpoint at {mb['resumed_from']} frames" in res.stdout


# ------------------------------------------------------------------ determinism
def test_same_seed_same_records_all_controllers(tmp_path):
    recs = []
    for i in range(2):
        cfg, raw = compose_cfg(tmp_path / str(i), *TINY_TRAIN, "train.frames=400", "scenario=compare",
                               "p_bar=[0.0,0.3]", "eval.n_seeds=2", "eval.horizon=60", "t_d=[10]")
        recs.append(run(cfg, tmp_path / f"run{i}", raw, progress_bar=False)["records"])
    assert recs[0] == recs[1]
    cfg, raw = compose_cfg(tmp_path / "other", *TINY_TRAIN, "train.frames=400", "scenario=compare", "p_bar=[0.0,0.3]",
                           "eval.n_seeds=2", "eval.horizon=60", "t_d=[10]", "seed=1")
    other = run(cfg, tmp_path / "run_other", raw, progress_bar=False)["records"]
    lossy = [(a["loss_rate"], b["loss_rate"]) for a, b in zip(recs[0], other, strict=True) if a["p_bar"] > 0]
    assert any(x != y for x, y in lossy)  # another seed, other channel draws


@pytest.mark.parametrize("scenario", ["aqc_loss", "ac_loss"])
def test_a_cell_alone_equals_the_cell_in_the_grid(tmp_path, scenario):
    cfg, raw = compose_cfg(tmp_path, f"scenario={scenario}", "p_bar=[0.15,0.6]", "alpha2=[2,9]", "eval.n_seeds=3",
                    "eval.horizon=80")
    full = run(cfg, tmp_path / "full", raw, progress_bar=False)["records"]
    pick = next(r for r in full if r["p_bar"] == 0.6 and r["alpha2"] == 9 and r["t_d"] == 20
                and r["x0"] == [-1.5, 0.5] and r["channel_seed"] == 2)
    # the same cell alone: channel stream 2 is the third seed, so ask for 3 seeds of one cell
    cfg1, raw1 = compose_cfg(tmp_path, f"scenario={scenario}", "p_bar=0.6", "alpha2=9", "t_d=[20]",
                      "x0=[[-1.5,0.5]]", "eval.n_seeds=3", "eval.horizon=80")
    alone = next(r for r in run(cfg1, tmp_path / "alone", raw1, progress_bar=False)["records"]
                 if r["channel_seed"] == 2)
    assert alone == pick


# ------------------------------------------------------------------ records
MANY_DIGITS = "x0=[[0.123456789012,-1.0000000000001],[-2.7182818284590451,3.141592653589793]]"


@pytest.mark.slow  # make test stays under 4 minutes; .ci/run runs the slow tests after it
def test_a_large_runs_records_come_back_exact_through_the_cli(tmp_path):
    """20,400 rollouts (> RECORDS_IN_JSON: records.parquet) with many-digit x0: every field of every
    record read back equals the in-process evaluation of the same config."""
    from helpers import compose_raw

    from rl_vs_aqc.config import validate
    from rl_vs_aqc.file_formats import read_records
    from rl_vs_aqc.run.evaluate import evaluate
    from rl_vs_aqc.run.outputs import RECORDS_IN_JSON

    over = ["scenario=aqc_loss", "p_bar=[0.3]", "alpha2=[2,12]", "t_d=[10]", MANY_DIGITS, "eval.n_seeds=5100",
            "eval.horizon=15", "eval.trajectories=false", "eval.tb_traces=0"]
    p = subprocess.run([sys.executable, "train.py", *over, f"hydra.run.dir={tmp_path / 'run'}"], cwd=ROOT,
                       capture_output=True, text=True, timeout=600)
    assert p.returncode == 0, p.stderr[-2000:]
    assert (tmp_path / "run" / "records.parquet").is_file()
    back = read_records(tmp_path / "run")
    mem = evaluate(validate(compose_raw(*over))).records
    assert len(back) == len(mem) == 20_400 > RECORDS_IN_JSON
    assert {tuple(r["x0"]) for r in back} == {(0.123456789012, -1.0000000000001),
                                              (-2.718281828459045, 3.141592653589793)}
    assert any(r["stable"] for r in back) and not all(r["stable"] for r in back)  # both verdicts occur
    for a, b in zip(back, mem, strict=True):
        assert a == b


def test_records_with_other_columns_are_an_error(tmp_path):
    import csv
    import gzip

    from rl_vs_aqc.file_formats import RECORD_COLUMNS, RecordColumnsError, read_records_csv, write_records_csv

    rec = {k: None for k in RECORD_COLUMNS} | {"controller": "aqc", "x0": [0.1, 0.2], "stable": True, "p_bar": 0.1}
    write_records_csv(tmp_path / "ok.csv.gz", [rec])
    assert read_records_csv(tmp_path / "ok.csv.gz") == [rec]
    with pytest.raises(RecordColumnsError, match="unknown \\['extra'\\]"):
        write_records_csv(tmp_path / "x.csv.gz", [rec, {**rec, "extra": 1}])
    assert not (tmp_path / "x.csv.gz").exists() and not list(tmp_path.glob(".x.csv.gz*"))  # nothing left
    with pytest.raises(RecordColumnsError, match="missing \\['iae'\\]"):
        write_records_csv(tmp_path / "y.csv", [{k: v for k, v in rec.items() if k != "iae"}])
    # the Parquet path (large runs) round-trips the same record exactly and is as strict
    from rl_vs_aqc.file_formats import read_records_parquet, write_records_parquet

    many = {**rec, "x0": [0.123456789012, -1.0000000000001], "iae": 1 / 3, "settling_step": 12, "train_seed": None}
    write_records_parquet(tmp_path / "r.parquet", [rec, many])
    assert read_records_parquet(tmp_path / "r.parquet") == [rec, many]
    with pytest.raises(RecordColumnsError, match="unknown \\['extra'\\]"):
        write_records_parquet(tmp_path / "x.parquet", [{**rec, "extra": 1}])
    assert not (tmp_path / "x.parquet").exists()
    for name, header in (("more", [*RECORD_COLUMNS, "extra"]), ("less", list(RECORD_COLUMNS[:-1]))):
        with gzip.open(tmp_path / f"{name}.csv.gz", "wt", newline="") as f:
            csv.writer(f).writerow(header)
        with pytest.raises(RecordColumnsError, match="not the record columns"):
            read_records_csv(tmp_path / f"{name}.csv.gz")


# ------------------------------------------------------------------ interrupts and faults
def _default_sigint() -> None:
    """In the child: SIGINT as a terminal delivers it (a job started in the background of a
    non-interactive shell, as CI may be, inherits SIGINT ignored, and Python then keeps ignoring it)."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def _tmp_files(d: Path) -> list[Path]:
    return [p for p in d.rglob(".*") if ".tmp-" in p.name]


def _signal_when(proc: subprocess.Popen, ready, sig: int, delay: float = 0.0, timeout: float = 240) -> None:
    """Send ``sig`` ``delay`` seconds after ``ready()`` first holds."""
    deadline = time.time() + timeout
    while time.time() < deadline and proc.poll() is None and not ready():
        time.sleep(0.05)
    time.sleep(delay)
    assert proc.poll() is None, "the run finished before it could be interrupted"
    proc.send_signal(sig)


@pytest.mark.slow
@pytest.mark.parametrize("sig,n_seeds", [(signal.SIGINT, 100), (signal.SIGTERM, 100), (signal.SIGINT, 375)],
                         ids=["SIGINT-120k", "SIGTERM-120k", "SIGINT-450k"])
def test_an_interrupted_grid_run_leaves_nothing_half_written(tmp_path, sig, n_seeds):
    """The Table-1 grid with loss (1,200 cells) × 100 or 375 channel seeds = 120,000 or 450,000 AQC
    rollouts, interrupted while it rolls out: exit 130 with one line, no metrics.json, records or
    trajectories, no temporary file."""
    out = tmp_path / "run"
    proc = subprocess.Popen([sys.executable, "train.py", "scenario=aqc_loss", f"alpha2={list(range(1, 21))}",
                             "p_bar=[0.05,0.15,0.3,0.6]", f"eval.n_seeds={n_seeds}", f"hydra.run.dir={out}"], cwd=ROOT,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, preexec_fn=_default_sigint)
    staged = out / f".trajectories.tmp-{proc.pid}"  # the run's staging directory: the rollout has begun
    _signal_when(proc, staged.exists, sig, delay=2.0)  # inside the rollout (≥ 10 s)
    stdout, stderr = proc.communicate(timeout=120)
    assert proc.returncode == 130, stderr[-2000:]
    lines = stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("interrupted: "), stderr[-2000:]
    assert not any((out / f).exists() for f in ("metrics.json", "records.parquet", "trajectories.pt"))
    assert _tmp_files(out) == []


@pytest.mark.slow
def test_an_interrupt_while_the_run_starts_is_one_line(tmp_path):
    """Ctrl-C half a second after Hydra's job began (train.py still importing the pipeline, or
    already running it): exit 130 and the one line, not a KeyboardInterrupt traceback."""
    out = tmp_path / "run"
    proc = subprocess.Popen([sys.executable, "train.py", "scenario=aqc", f"hydra.run.dir={out}"], cwd=ROOT,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, preexec_fn=_default_sigint)
    _signal_when(proc, lambda: (out / "train.log").exists(), signal.SIGINT, delay=0.5)
    _, stderr = proc.communicate(timeout=120)
    lines = stderr.strip().splitlines()
    assert proc.returncode == 130 and len(lines) == 1 and lines[0].startswith("interrupted: "), stderr[-2000:]


@pytest.mark.slow
def test_an_interrupted_training_keeps_its_checkpoint_and_resumes(tmp_path):
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    proc = subprocess.Popen(_train_cmd(tmp_path / "c", tmp_path / "r1"), cwd=ROOT, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, preexec_fn=_default_sigint)
    _signal_when(proc, lambda: bool(list((tmp_path / "c").glob("*.partial/checkpoint.zip"))), signal.SIGINT)
    _, stderr = proc.communicate(timeout=120)
    # the training's progress bar is on stderr; after it, one line, and no traceback
    last = stderr.strip().replace("\r", "\n").splitlines()[-1]
    assert proc.returncode == 130 and last.startswith("interrupted: ") and "Traceback" not in stderr, stderr[-2000:]
    assert list((tmp_path / "c").glob("*.partial/checkpoint.zip")) and _tmp_files(tmp_path / "c") == []
    res = subprocess.run(_train_cmd(tmp_path / "c", tmp_path / "r2", "train.resume=true"), cwd=ROOT,
                         capture_output=True, text=True, timeout=300, env=env)
    assert res.returncode == 0, res.stderr[-2000:]
    (entry,) = [p for p in (tmp_path / "c").iterdir() if p.is_dir()]
    assert json.loads((entry / "meta.json").read_text())["resumed_from"] > 0


def test_a_full_disk_is_one_line_and_leaves_no_partial_file(tmp_path, monkeypatch, capsys):
    import errno

    from rl_vs_aqc import file_formats
    from rl_vs_aqc.cli import guarded

    cfg, raw = compose_cfg(tmp_path, "scenario=aqc_loss", "t_d=[10]", "eval.horizon=40")
    real = file_formats.os.replace

    def full(src, dst):
        if Path(dst).name == "metrics.json":
            raise OSError(errno.ENOSPC, "No space left on device", str(dst))
        return real(src, dst)

    monkeypatch.setattr(file_formats.os, "replace", full)
    out = tmp_path / "run"
    assert guarded(lambda: run(cfg, out, raw, progress_bar=False)) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"error: no space left on device writing {out / 'metrics.json'}; nothing half-written was "
                   "left under the final names"]
    assert not (out / "metrics.json").exists() and _tmp_files(out) == []


@pytest.mark.slow
def test_two_reports_at_once_both_finish_complete(tmp_path):
    out = tmp_path / "report"
    args = [sys.executable, "report.py", "--out", str(out), "experiment=learners", *TINY_TRAIN, "seeds=[0]",
            "eval.n_seeds=2", "alpha2=[1,2]", "p_bar=[0,0.3]", "t_d=[10]", "eval.horizon=60",
            "learners.algos=[ddpg]", "learners.distributions=[nominal]", f"policy_cache={tmp_path / 'policies'}"]
    procs = [subprocess.Popen([*args, f"seed={s}"], cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                              text=True) for s in (0, 1)]
    outs = [p.communicate(timeout=600) for p in procs]
    assert [p.returncode for p in procs] == [0, 0], [o[1][-2000:] for o in outs]
    j = json.loads((out / "learners.json").read_text())  # the later report, whole: its meta and its rows
    seed = 0 if "seed=0" in j["meta"]["command"] else 1
    md = (out / "learners.md").read_text()
    assert j["meta"]["command"] in md and f"seed={1 - seed}" not in md
    csv_text = (out / "learners.csv").read_text()
    assert csv_text.count("\n") == 1 + len(j["rows"]) and _tmp_files(out) == []


@pytest.mark.slow  # a report.py process: .ci/run runs it after make test
def test_ctrl_c_while_a_report_waits_for_another_is_one_line(tmp_path):
    """A second report on the same outputs/ says that it waits for the first; Ctrl-C while it waits
    ends it with one line and exit 130, no traceback (the lock is taken inside the guard)."""
    from filelock import FileLock

    out = tmp_path / "report"
    out.mkdir()
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    with FileLock(str(out / ".report.lock")):  # the first report, writing
        proc = subprocess.Popen([sys.executable, "report.py", "--out", str(out), "experiment=learners", *TINY_TRAIN,
                                 "seeds=[0]", "learners.algos=[ddpg]", "learners.distributions=[nominal]"],
                                cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                                preexec_fn=_default_sigint)
        line = proc.stdout.readline()
        assert line.startswith("waiting for the report already writing"), line + proc.stderr.read()[-2000:]
        proc.send_signal(signal.SIGINT)
        _, stderr = proc.communicate(timeout=60)
    lines = stderr.strip().splitlines()
    assert proc.returncode == 130 and len(lines) == 1 and lines[0].startswith("interrupted: "), stderr[-2000:]
    assert "rerun with train.resume=true" in lines[0]  # its ensembles keep checkpoints too


def test_the_interrupt_line_says_how_to_continue_a_training(capsys):
    from rl_vs_aqc.cli import guarded

    def stop():
        raise KeyboardInterrupt("SIGINT")

    assert guarded(stop) == 130
    err = capsys.readouterr().err
    assert "rerun with train.resume=true to continue it" in err and err.count("\n") == 1


@pytest.mark.slow
def test_an_interrupted_ensemble_training_says_how_to_resume_and_resumes(tmp_path):
    """An ensemble keeps checkpoints as a single seed does: the interrupt line offers
    train.resume=true, and the rerun with it finishes both members' entries."""
    cache = tmp_path / "c"
    proc = subprocess.Popen(_train_cmd(cache, tmp_path / "r", "train.ensemble=true", "seeds=[0,1]"), cwd=ROOT,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, preexec_fn=_default_sigint)
    _signal_when(proc, lambda: bool(list(cache.glob("*.lock"))), signal.SIGINT, delay=1.0)
    _, stderr = proc.communicate(timeout=120)
    last = stderr.strip().replace("\r", "\n").splitlines()[-1]
    assert proc.returncode == 130 and last.startswith("interrupted: ") and "rerun with train.resume=true" in last, \
        stderr[-2000:]
    cmd = _train_cmd(cache, tmp_path / "r2", "train.ensemble=true", "seeds=[0,1]", "train.resume=true")
    again = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert again.returncode == 0, again.stderr[-2000:]
    assert len([d for d in cache.iterdir() if (d / "actor.pt").is_file()]) == 2
