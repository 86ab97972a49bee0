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
