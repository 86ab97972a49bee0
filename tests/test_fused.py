"""The fused evaluation step (rl_vs_aqc/evaluation/fused.py) against the TorchRL env path."""

import math
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from helpers import compose_cfg

from rl_vs_aqc.config import ConfigError
from rl_vs_aqc.evaluation import fused
from rl_vs_aqc.run.evaluate import evaluate

GRID = ["alpha2=[1,2,6,9,12,20]", "p_bar=[0,0.3,0.6]", "t_d=[10,20]", "x0=[[1,-1],[-1.5,0.5]]",
        "eval.n_seeds=12", "eval.trajectories=false", "eval.tb_traces=0"]


def _records(tmp_path, *overrides):
    cfg, _ = compose_cfg(tmp_path, *GRID, *overrides)
    return evaluate(cfg).records


@pytest.mark.parametrize("extra", [
    ["scenario=compare", "scenario.controllers=[aqc,ac]"],
    pytest.param(["scenario=compare", "scenario.controllers=[aqc,ac]", "channel=gilbert_elliott"],
                 marks=pytest.mark.slow),
    pytest.param(["scenario=aqc_loss", "quantizer.rule=fixed", "quantizer.fixed_m2=4",
                  "controller.K0=[[3.75,-1.25]]"], marks=pytest.mark.slow),
    pytest.param(["scenario=aqc_loss", "eval.chunk=100", "controller.k_on=3", "eval.x_div=1e4"],
                 marks=pytest.mark.slow),
], ids=["aqc-ac", "gilbert-elliott", "fixed-level-K0", "chunks-k_on-x_div"])
def test_fused_records_equal_the_env_path_bit_for_bit(tmp_path, extra, monkeypatch):
    """Loss, switches at two t_d, divergence (α2 up to 20) and several channel seeds: every field of
    every record equal between the TorchRL env path and the compiled fused step (which ran: its calls
    are counted)."""
    from rl_vs_aqc.run import evaluate as app

    monkeypatch.setenv("RL_VS_AQC_COMPILE_CACHE", str(tmp_path / "compiled"))
    env = _records(tmp_path, *extra, "eval.fused=false")
    calls = []
    real = app.fused_rollout
    monkeypatch.setattr(app, "fused_rollout", lambda *a, **k: calls.append(1) or real(*a, **k))
    fused = _records(tmp_path, *extra, "eval.fused=true")
    assert calls and list((tmp_path / "compiled").glob("kernel-*.so"))
    assert len(env) == len(fused) > 400
    assert fused == env
    stable = [r["stable"] for r in env]
    assert any(stable) and not all(stable)
    assert any(r["diverged_step"] is not None for r in env) and any(r["loss_rate"] > 0 for r in env)


def test_the_eager_step_is_the_compiled_kernel(tmp_path, monkeypatch):
    """The step run eagerly (``_step``, the kernel's specification) equals the compiled kernel, with
    one thread and two, in blocks of 512 and of 96 (the last ones partial); a later process loads
    the kept kernel without building it again or importing a compiler, and gets the same numbers."""
    monkeypatch.setenv("RL_VS_AQC_COMPILE_CACHE", str(tmp_path / "compiled"))
    from rl_vs_aqc.envs.build import make_design, make_plants
    from rl_vs_aqc.evaluation import fused
    from rl_vs_aqc.evaluation.grid import make_grid

    cfg, _ = compose_cfg(tmp_path, "scenario=aqc_loss", *GRID)
    grid = make_grid(list(cfg.alpha2), list(cfg.p_bar), list(cfg.t_d), [list(v) for v in cfg.x0], cfg.eval.n_seeds)
    plants = make_plants(cfg, grid)
    pb, st = fused.problem(cfg, grid, plants, make_design(cfg, plants), "aqc")
    want = fused.fused_rollout(pb, st, grid.x0, compile_=False)
    assert len(grid) % 96 and len(grid) % 512 and len(grid) > 512
    threads = torch.get_num_threads()
    for n, block in ((1, 512), (2, 512), (2, 96)):
        monkeypatch.setattr(fused, "BLOCK", block)
        torch.set_num_threads(n)
        try:
            got = fused.fused_rollout(pb, st, grid.x0)
        finally:
            torch.set_num_threads(threads)
        for k in want:
            assert torch.equal(got[k], want[k]), (n, block, k)
    assert fused.native_kernel() is not None
    (kernel,) = (tmp_path / "compiled").glob("kernel-*.so")
    stamp = kernel.stat().st_mtime_ns
    torch.save((pb, st, grid.x0), tmp_path / "problem.pt")
    code = (
        "import sys, torch\n"
        "from rl_vs_aqc.evaluation import fused\n"
        f"pb, st, x0 = torch.load({str(tmp_path / 'problem.pt')!r}, weights_only=False)\n"
        "assert fused.native_kernel() is not None\n"
        f"torch.save(fused.fused_rollout(pb, st, x0), {str(tmp_path / 'later.pt')!r})\n"
        "print(sorted(k for k in ('torch._inductor', 'torch._dynamo') if k in sys.modules))\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                         env={**os.environ, "RL_VS_AQC_COMPILE_CACHE": str(tmp_path / "compiled")})
    assert out.stdout.strip() == "[]", out.stdout + out.stderr
    assert kernel.stat().st_mtime_ns == stamp and len(list((tmp_path / "compiled").iterdir())) == 1
    later = torch.load(tmp_path / "later.pt")
    assert all(torch.equal(later[k], want[k]) for k in want)


def test_fused_is_chosen_only_where_it_applies(tmp_path):
    from rl_vs_aqc.run.evaluate import use_fused

    cfg, _ = compose_cfg(tmp_path, "scenario=compare", "eval.trajectories=false")
    assert use_fused(cfg, "aqc", 20_000, 1) and use_fused(cfg, "ac", 50_000, 1)
    assert not use_fused(cfg, "aqc", 19_999, 1)  # auto: too small to pay for the compilation
    assert not use_fused(cfg, "ddpg", 50_000, 1) and not use_fused(cfg, "aqc", 50_000, 2)
    cfg, _ = compose_cfg(tmp_path, "scenario=compare", "eval.trajectories=true", "eval.fused=true")
    assert not use_fused(cfg, "aqc", 50_000, 1)  # trajectories kept: the env path records them
    with pytest.raises(ConfigError, match="eval.fused"):
        compose_cfg(tmp_path, "eval.fused=sometimes")


def test_large_runs_write_their_asked_for_trajectories_in_float32_chunks(tmp_path):
    """More than 10,000 rollouts with eval.trajectories=true: no trajectories.pt, parts of at most
    eval.chunk rollouts under trajectories/, float32, equal to the float64 trajectories cast."""
    from rl_vs_aqc.file_formats import read_records, read_trajectories
    from rl_vs_aqc.pipeline import run
    from rl_vs_aqc.run.evaluate import evaluate

    ov = ["scenario=aqc_loss", "alpha2=[1,2,5]", "p_bar=[0.3]", "t_d=[10]", "x0=[[1,-1],[-1.5,0.5]]",
          "eval.n_seeds=1700", "eval.horizon=20", "eval.trajectories=true", "eval.chunk=4000", "eval.tb_traces=0"]
    cfg, raw = compose_cfg(tmp_path, *ov)
    out = tmp_path / "run"
    run(cfg, out, raw, progress_bar=False)
    assert not (out / "trajectories.pt").exists()
    parts = sorted((out / "trajectories").glob("part-*.pt"))
    assert len(parts) == 3 and [p for p in out.rglob(".*") if ".tmp-" in p.name] == []
    got = read_trajectories(out)
    ref = evaluate(cfg).traj  # the same run kept in memory, float64
    assert got.batch_size[0] == ref.batch_size[0] == len(read_records(out)) == 10_200
    assert got["x"].dtype == torch.float32 and got["eta"].dtype == ref["eta"].dtype
    for k in ref.keys():
        want = ref[k].to(torch.float32) if ref[k].is_floating_point() else ref[k]
        assert torch.equal(got[k], want), k


def test_without_a_compiler_the_step_runs_eagerly(tmp_path, monkeypatch):
    """No working C++ compiler is not an error: nothing is kept, and the same step runs eagerly."""
    from rl_vs_aqc.envs.build import make_design, make_plants
    from rl_vs_aqc.evaluation import fused
    from rl_vs_aqc.evaluation.grid import make_grid

    monkeypatch.setenv("RL_VS_AQC_COMPILE_CACHE", str(tmp_path / "compiled"))
    monkeypatch.setenv("CXX", str(tmp_path / "no-such-compiler"))
    cfg, _ = compose_cfg(tmp_path, "scenario=aqc_loss", "t_d=[10]", "eval.horizon=30")
    grid = make_grid([2.0, 9.0], [0.3], [10], [[1.0, -1.0]], 7)
    plants = make_plants(cfg, grid)
    pb, st = fused.problem(cfg, grid, plants, make_design(cfg, plants), "aqc")
    assert fused.native_kernel() is None
    got = fused.fused_rollout(pb, st, grid.x0)
    assert not list((tmp_path / "compiled").glob("kernel-*"))
    want = fused.fused_rollout(pb, st, grid.x0, compile_=False)
    assert all(torch.equal(got[k], want[k]) for k in want)


def _vml():
    """MKL's vmdLn and vmdExp from torch's libtorch_cpu, the calls fused_kernel.cpp makes (None without MKL)."""
    import ctypes

    try:
        lib = ctypes.CDLL(str(Path(torch.__file__).parent / "lib" / "libtorch_cpu.so"))
        fns = lib.vmdLn, lib.vmdExp
    except (OSError, AttributeError):
        return None
    for f in fns:
        f.restype = None
        f.argtypes = [ctypes.c_int, ctypes.c_void_p, ctypes.c_void_p, ctypes.c_longlong]
    return fns


def test_the_kernels_log_and_exp_are_torchs_on_2_million_values():
    """vmdLn/vmdExp with the kernel's VML_MODE (read from fused_kernel.cpp) equal torch.log/torch.exp
    bit for bit on 2,000,000 values: zeros of both signs, subnormals, ±inf, NaN, negatives, tiny and
    huge magnitudes, and the range the quantizer's levels and exponents take."""
    import re

    fns = _vml()
    if fns is None:
        pytest.skip("this torch build has no MKL VML (the kernel then is not built from it either)")
    src = (Path(fused.__file__).parent / "fused_kernel.cpp").read_text()
    mode = sum(int(h, 16) for h in re.search(r"VML_MODE = ([^;]+);", src).group(1).split("|"))
    g = torch.Generator().manual_seed(0)
    n = 2_000_000
    special = torch.tensor([0.0, -0.0, 5e-324, 2.2e-308, 1e-310, math.inf, -math.inf, math.nan, -1.0, 1.0,
                            1.7976931348623157e308], dtype=torch.float64)
    mags = torch.exp(torch.empty(n - 2 * len(special), dtype=torch.float64).uniform_(-745, 709, generator=g))
    signs = torch.where(torch.rand(len(mags), generator=g) < 0.05, -1.0, 1.0)
    x = torch.cat([special, special, mags * signs])
    for fn, ref, arg in ((fns[0], torch.log, x), (fns[1], torch.exp, torch.log(x.abs()) * signs.new_ones(1))):
        arg = arg.contiguous()
        out = torch.empty_like(arg)
        fn(len(arg), arg.data_ptr(), out.data_ptr(), mode)
        want = ref(arg)
        same = (out == want) | (out.isnan() & want.isnan())
        assert bool(same.all()), f"{fn.__name__}: {int((~same).sum())} of {len(arg)} differ"
        assert bool((torch.signbit(out) == torch.signbit(want))[~want.isnan()].all())


def test_the_kernels_norm_is_atens_two_component_norm_by_exact_rationals():
    """torch.linalg.vector_norm of two components is √fma(x₂, x₂, x₁²) rounded as IEEE says, which
    the kernel computes: checked on 3,000 draws (and extreme magnitudes) against exact rational
    arithmetic (Fraction), so neither the kernel's formula nor a plain √(x₁² + x₂²) is assumed."""
    from fractions import Fraction

    g = torch.Generator().manual_seed(1)
    x = torch.randn(3000, 2, dtype=torch.float64, generator=g) * torch.exp(
        torch.empty(3000, 1, dtype=torch.float64).uniform_(-30, 30, generator=g))
    got = torch.linalg.vector_norm(x, dim=-1)
    plain_differs = 0
    for (a, b), n in zip(x.tolist(), got.tolist(), strict=True):
        sq = float(Fraction(a) ** 2)  # x₁², rounded
        fma = float(Fraction(b) ** 2 + Fraction(sq))  # fma(x₂, x₂, x₁²): one rounding
        assert n == math.sqrt(fma), (a, b)
        plain_differs += math.sqrt(sq + float(Fraction(b) ** 2)) != n
    assert plain_differs > 0  # the two formulas do differ somewhere, so the check has teeth
