"""The benchmark's baseline is the same computation as the evaluation path it is compared with."""

import torch
from helpers import load_script


def _bench():
    return load_script("bench_run", "bench/run.py")


def test_raw_loop_equals_env_path_on_plants_that_stay_bounded():
    """bench's hand-written loop and env + AQCPolicy + rollout give the same states on every
    Table-1 plant (all α2, t_d, x0, p̄ = 0, 0.15, 0.3, 0.6) that does not diverge; the env holds a
    diverged plant, the raw loop does not."""
    bench = _bench()
    cfg = bench._cfg("scenario=aqc_loss")
    _, ours = bench.ours(cfg, 1200, 120, keep=())
    _, X = bench.raw(cfg, 1200, 120)
    bounded = ~ours["diverged"].any(-1)
    assert 300 < int(bounded.sum()) < 1200  # both kinds are in the batch
    assert torch.equal(X[bounded], ours["x"][bounded])  # bit for bit
    assert bool(torch.isfinite(ours["x"]).all())


def test_a_failing_row_says_the_errors_own_line():
    """A bench row that cannot run says why in one line: inductor's wrapped error by its inner
    line, any other by its type and first line."""
    why = load_script("bench_updates", "bench/updates.py")._why
    wrapped = RuntimeError("backend='inductor' raised:\nAssertionError: any_leaf\n\nSet TORCH_LOGS")
    assert why(wrapped) == "AssertionError: any_leaf"
    assert why(ValueError("vmap over a buffer\nmore")) == "ValueError: vmap over a buffer"
    assert why(KeyError()) == "KeyError: " and len(why(ValueError("x" * 500))) == 110


def test_the_training_commands_rows_compare_medians_of_alternating_runs():
    """bench/train_commands.py: both checkouts run every row's command with the same seeds in each
    repetition, alternating; the ratio is of medians; the ensemble's target is per member."""
    tc = load_script("bench_train_commands", "bench/train_commands.py")
    calls = []
    ens = "10 DDPG seeds, train.ensemble=true"
    walls = {("ours", "DDPG seed"): [100.0, 300.0, 110.0], ("baseline", "DDPG seed"): [250.0, 240.0, 900.0],
             ("ours", ens): [500.0], ("baseline", ens): [800.0]}

    def run(checkout, row):
        which = "ours" if checkout == tc.ROOT else "baseline"
        calls.append((which, row.overrides))
        return walls[which, row.name][sum(c[0] == which and c[1][:2] == row.overrides[:2] for c in calls) - 1], 600.0
    out = tc.compare(["ddpg"], 3, run, tc.ROOT / "elsewhere")
    assert [c[0] for c in calls] == ["ours", "baseline"] * 3
    assert calls[0][1] == calls[1][1] and calls[0][1] != calls[2][1]  # same seed per repetition, a new one after
    assert "seed=100" in calls[0][1] and "seed=101" in calls[2][1]
    assert out[0][1].startswith("110 s wall") and out[0][2].startswith("baseline 250 s")
    assert out[0][3] == "2.27× faster; target ≤ 120 s: met"
    calls.clear()
    (row,) = tc.compare(["ensemble"], 1, run, tc.ROOT / "elsewhere")
    assert "50 s per member" in row[1] and row[3] == "1.60× faster; target ≤ 40 s per member: 1.25× over"
    assert tc.command(tc.ROOT, tc.rows(0)["td3"], tc.ROOT / "w")[2:5] == ["scenario=rl", "algo=td3", "seed=100"]
    calls.clear()  # --extra: this checkout's commands only, and its row says so
    (row,) = tc.compare(["ddpg"], 1, run, tc.ROOT / "elsewhere", extra=("train.compile=true",))
    assert calls == [("ours", ("scenario=rl", "algo=ddpg", "seed=100", "train.compile=true")),
                     ("baseline", ("scenario=rl", "algo=ddpg", "seed=100"))]
    assert row[0].endswith("seed=100 train.compile=true")
    calls.clear()  # --both: both checkouts' commands, and a shortened command has no target
    (row,) = tc.compare(["ddpg"], 1, run, tc.ROOT / "elsewhere", both=("train.frames=8000",))
    assert calls == [("ours", ("scenario=rl", "algo=ddpg", "seed=100", "train.frames=8000")),
                     ("baseline", ("scenario=rl", "algo=ddpg", "seed=100", "train.frames=8000"))]
    assert row[0].endswith("seed=100 train.frames=8000") and row[3] == "2.50× faster"  # 250 / 100, no target
    assert tc.rows(0)["td3-ensemble"].overrides[1] == "algo=td3" and tc.rows(0)["td3-ensemble"].members == 10


def test_a_timed_command_imports_its_checkouts_package_and_says_why_it_failed(tmp_path):
    """bench's shell timing (train_commands.timed_command, also the warm report's): the command runs
    in the checkout with that checkout's package first on the path, also for the processes it
    starts elsewhere (a report's workers: their path's first entry is not the checkout); a failure
    raises with its exit code and the end of its stderr."""
    import sys

    import pytest

    tc = load_script("bench_train_commands", "bench/train_commands.py")
    (tmp_path / "rl_vs_aqc.py").write_text("WHERE = 'the other checkout'\n")
    worker = "import rl_vs_aqc, sys; sys.exit(0 if getattr(rl_vs_aqc, 'WHERE', '') == 'the other checkout' else 3)"
    probe = f"import subprocess, sys; sys.exit(subprocess.call([sys.executable, '-c', {worker!r}], cwd='/'))"
    wall, peak = tc.timed_command(tmp_path, [sys.executable, "-c", probe], "probe")
    assert wall > 0 and peak > 1
    with pytest.raises(RuntimeError, match=r"fails at .*: exit 4\n.*no such thing"):
        tc.timed_command(tmp_path, [sys.executable, "-c", "import sys; print('no such thing', file=sys.stderr); "
                                    "sys.exit(4)"], "fails")
