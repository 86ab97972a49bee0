"""The fused evaluation step: AQC or AC, the quantizer, the channel, the switch, the plant and the
metrics' running reductions as one function of plain tensors (``_step``, the specification, run
eagerly), and the same step compiled from C++ (``fused_kernel.cpp``) over the whole horizon.

It computes what the TorchRL path (``QuantizedPlantEnv`` + ``PacketLoss`` + ``DynamicsSwitch`` +
``AQCPolicy``, then :func:`rl_vs_aqc.verdicts.rollout_metrics`) computes, step by step in the same
order of operations, for single-input plants (m = 1; the paper's instance): at step k, per plant,

1. AQC: η = on(k−1)·η(k−1); ``K(k) = K(k−1) − η/(1 + x(k−1)ᵀPx(k−1)) · Q B⁺ [x − A_s x(k−1) − B q_s(k−1)]
   x(k−1)ᵀ`` (eq:gain_update), from K_0 when the controller was off; the coarsest M2 with
   ``2 δ² bᵀPb · K R⁻¹ Kᵀ ≤ 1 − γ`` (eq:sector_condition, m = 1) and ``u = 2(1 + M2)⁻¹ K x``
   (eq:adaptive_control); AC: ``u = K x``, no quantizer;
2. η(k) from the plant's counter-based channel stream (Bernoulli or Gilbert–Elliott);
3. ``v = q(u)`` (eq:log_quantizer), ``q_s = v − ½(1 + M2)u`` (eq:quantizer_decomp),
   ``x(k+1) = A_σ x + B_σ η v`` (eq:plant) with σ = perturbed from k ≥ t_d, a diverged plant held;
4. the running peak, tail maximum, last step above tol, first divergence, IAE, effort, losses,
   sector violations and level sum of SPEC §6.

Only the plants' state and these accumulators live between steps (147 bytes a plant), so there is
no (N, H) tensor. The kernel (two-state plants) carries a block of ``BLOCK`` plants through all H
steps while their state stays in the core's cache, the blocks spread over torch's threads; it is
built once with the system's C++ compiler and kept on disk (:func:`native_kernel`). Its records
equal the env path's, every field bit for bit: it makes the same floating-point operations in the
same order without contraction, calls the MKL routines behind ATen's log and exp, and computes the
norm as ATen does (``tests/test_fused.py``).
"""

from __future__ import annotations

import ctypes
import functools
import hashlib
import math
import os
import platform
import shutil
import subprocess
import threading
from dataclasses import dataclass
from pathlib import Path

import torch
from torch import Tensor

from rl_vs_aqc.random_streams import stream_keys, uniform
from rl_vs_aqc.verdicts import tail_length


def _norm(x: Tensor) -> Tensor:
    """‖x‖ of (n, N) component-major states, as the env computes it on (N, n)."""
    return torch.linalg.vector_norm(x.T.contiguous(), dim=-1)


@dataclass(frozen=True)
class Problem:
    """Everything the step reads but does not change. Per plant (N last): ``A_w`` (n, n, N),
    ``B_w`` (n, N), ``t_d``, ``p_bar``, ``keys`` (N,). Shared: nominal ``A`` (n, n), ``B`` (n,),
    the design's ``A_s``, ``P``, ``R_inv`` (n, n), ``B_pinv`` (n,), ``L`` = √(BᵀPB), ``q`` (Q as a scalar), the
    level table (``m2`` coarsest first, ``log_rho`` = log(1/M2) of each, ``delta_up`` increasing),
    ``K0`` (n,)."""

    A: Tensor
    B: Tensor
    A_w: Tensor
    B_w: Tensor
    t_d: Tensor
    p_bar: Tensor
    keys: Tensor
    A_s: Tensor
    P: Tensor
    R_inv: Tensor
    B_pinv: Tensor
    L: float
    q: float
    gamma: float
    K0: Tensor
    m2: Tensor
    log_rho: Tensor
    delta_up: Tensor


@dataclass(frozen=True)
class Settings:
    """The step's constants (the kernel's scalar arguments)."""

    quantized: bool
    fixed_level: int | None
    gilbert_elliott: bool
    burst_len: float
    k_on: int
    x_div: float
    tol: float
    horizon: int
    tail_from: int  # first state index of the tail


def _dot(terms: list[Tensor]) -> Tensor:
    """t₀ + t₁ + … left to right: the order a matrix product sums its n terms in."""
    out = terms[0]
    for t in terms[1:]:
        out = out + t
    return out


def _step(k: Tensor, s: tuple[Tensor, ...], pb: Problem, st: Settings) -> tuple[Tensor, ...]:
    """One step k → k + 1 of every plant; ``s`` is the state tuple of :func:`initial_state`.

    Per-plant vectors are stored component-major, (n, N), so that every operation runs along the
    plants (contiguous, vectorized); the n-term sums are written out in the matrix products' order."""
    (x, xn, x_prev, K, q_s, ack, diverged, bad,
     peak, tail, last_above, first_div, iae, effort, delivered, violations, level_sum, peak_after) = s
    f64 = x.dtype
    n = x.shape[0]
    on = k >= st.k_on                                                    # ctrl_on of the observation
    on_prev = (k >= 1) & (k - 1 >= st.k_on)                              # the same for every plant
    # -- the policy (AQCPolicy.forward, gain_update)
    eta_prev = (ack & on_prev).to(f64)
    K_prev = torch.where(on_prev, K, pb.K0[:, None])
    err = [(x[i] - _dot([pb.A_s[i, j] * x_prev[j] for j in range(n)])) - pb.B[i] * q_s for i in range(n)]
    xP = [_dot([x_prev[j] * pb.P[j, i] for j in range(n)]) for i in range(n)]
    scale = eta_prev / (1.0 + _dot([xP[i] * x_prev[i] for i in range(n)]))
    w = _dot([(pb.q * pb.B_pinv[j]) * err[j] for j in range(n)])        # Q B⁺ err
    K = torch.stack([K_prev[i] - scale * (w * x_prev[i]) for i in range(n)])
    Kx = _dot([K[j] * x[j] for j in range(n)])
    if st.quantized:
        # λ = Lᵀ K R⁻¹ Kᵀ L with L = √(BᵀPB), multiplied in choose_level_gain's order
        LK = [pb.L * K[i] for i in range(n)]
        KR = [_dot([LK[i] * pb.R_inv[i, j] for i in range(n)]) for j in range(n)]
        lam = (_dot([KR[j] * K[j] for j in range(n)]) * pb.L).clamp_min(0.0)
        delta_max = torch.sqrt((1.0 - pb.gamma) / (2.0 * lam))
        # the levels with δ ≤ δ_max (_choose's searchsorted), one comparison per level, as the kernel counts
        count = _dot([(pb.delta_up[l] <= delta_max).to(torch.int64) for l in range(pb.delta_up.shape[0])])
        idx = pb.m2.shape[0] - count.clamp_min(1)
        violation = count == 0
        if st.fixed_level is not None:
            violation = violation | (idx > st.fixed_level)
            idx = torch.full_like(idx, st.fixed_level)
        m2 = pb.m2[idx]
        u_cmd = 2.0 / (1.0 + m2) * Kx
        violation = violation & on
    else:
        m2 = torch.ones_like(Kx)
        u_cmd = Kx
    a = torch.where(on, u_cmd, 0.0)
    # -- the channel (PacketLoss) and the switch (DynamicsSwitch)
    r = uniform(pb.keys, 2 * k + 1)
    if st.gilbert_elliott:
        eta = ~bad
        p_gb = pb.p_bar / ((1 - pb.p_bar) * st.burst_len)
        bad = torch.where(bad, r >= 1.0 / st.burst_len, r < p_gb)
    else:
        eta = r >= pb.p_bar
    sw = k >= pb.t_d
    # -- the env (QuantizedPlantEnv._step)
    on_env = on & ~diverged
    u = torch.where(on_env & (a == a), a, 0.0)
    if st.quantized:
        violation = violation & on_env
        log_rho = pb.log_rho[idx]  # log(1/M2), the level table's: bit for bit log_quantize's per plant
        mag = u.abs()
        finite = torch.isfinite(mag) & (mag > 0)
        safe = torch.where(finite, mag, 1.0)
        l = torch.floor(torch.log(safe / 1.0) / log_rho)
        # log_quantize's two corrections move l by at most one each way, so φ(l) = exp(l log ρ) is
        # needed at l − 1, l, l + 1 only: one call (the same products of exact integers and log ρ)
        e = torch.exp(torch.stack([(l - 1) * log_rho, l * log_rho, (l + 1) * log_rho]))
        down = e[1] < safe                                # φ(l) < |u|: l → l − 1
        up = torch.where(down, e[1], e[2]) >= safe       # φ(l + 1) ≥ |u| at the new l: l → l + 1
        qv = torch.where(down & ~up, e[0], torch.where(~down & up, e[2], e[1]))
        qv = torch.where(finite, qv, torch.where(torch.isinf(mag), mag, 0.0))
        v = torch.copysign(qv, u)
    else:
        violation = torch.zeros_like(on_env)
        v = u
    q_s_new = v - 0.5 * (1.0 + m2) * u
    applied = v * eta.to(f64)
    x_new = torch.stack([_dot([torch.where(sw, pb.A_w[i, j], pb.A[i, j]) * x[j] for j in range(n)])
                         + torch.where(sw, pb.B_w[i], pb.B[i]) * applied for i in range(n)])
    norm = _norm(x_new)
    hold = diverged | ~torch.isfinite(norm)
    x_next = torch.where(hold, x, x_new)
    xn_next = torch.where(hold, xn, norm)
    diverged = diverged | ~(norm < st.x_div)
    # -- the metrics (rollout_metrics), on the recorded state x(k+1)
    k1 = k + 1
    clean = torch.nan_to_num(xn_next, nan=math.inf)
    peak = torch.maximum(peak, clean)
    tail = torch.where(k1 >= st.tail_from, torch.maximum(tail, clean), tail)
    last_above = torch.where(clean > st.tol, k1, last_above)
    first_div = torch.where(diverged & (first_div < 0), k1, first_div)
    iae = iae + clean
    effort = effort + v.abs()
    delivered = delivered + eta.to(torch.int64)
    violations = violations + violation.to(torch.int64)
    level_sum = level_sum + m2 * on.to(f64)
    peak_after = torch.where(k1 >= pb.t_d, torch.maximum(peak_after, clean), peak_after)
    return (x_next, xn_next, x, K, q_s_new, eta, diverged, bad,
            peak, tail, last_above, first_div, iae, effort, delivered, violations, level_sum, peak_after)


def initial_state(x0: Tensor, pb: Problem, st: Settings) -> tuple[Tensor, ...]:
    """The state at the reset: x(0) = x0, K = 0 (the primer's zeros; K0 applies once on), q_s = 0,
    η(−1) = 1, off, not diverged; the Gilbert–Elliott state drawn from its stationary law at
    counter 0 (PacketLoss._reset); the accumulators hold x(0)'s terms."""
    N, n = x0.shape
    f64 = x0.dtype
    xn = torch.linalg.vector_norm(x0, dim=-1)
    x0 = x0.T.contiguous()
    clean = torch.nan_to_num(xn, nan=math.inf)
    bad = torch.zeros(N, dtype=torch.bool)
    if st.gilbert_elliott:
        bad = uniform(pb.keys, torch.zeros_like(pb.keys)) < pb.p_bar
    zero_i = torch.zeros(N, dtype=torch.int64)
    return (x0.clone(), xn, torch.zeros_like(x0), torch.zeros(n, N, dtype=f64), torch.zeros(N, dtype=f64),
            torch.ones(N, dtype=torch.bool), torch.zeros(N, dtype=torch.bool), bad,
            clean.clone(), clean.clone() if st.tail_from <= 0 else torch.zeros_like(clean),
            torch.where(clean > st.tol, zero_i, zero_i - 1), zero_i - 1, clean.clone(), torch.zeros(N, dtype=f64),
            zero_i.clone(), zero_i.clone(), torch.zeros(N, dtype=f64),
            torch.where(pb.t_d <= 0, clean, torch.zeros_like(clean)))


def finish(s: tuple[Tensor, ...], st: Settings) -> dict[str, Tensor]:
    """The metrics of :func:`rl_vs_aqc.verdicts.rollout_metrics` from the final accumulators."""
    (x, xn, _, _, _, _, diverged, _, peak, tail, last_above, first_div, iae, effort, delivered, violations,
     level_sum, peak_after) = s
    H = st.horizon
    finite = torch.isfinite(peak)  # held states are finite; a non-finite x0 makes peak inf
    clean = torch.nan_to_num(xn, nan=math.inf)
    stable = finite & (first_div < 0) & (peak < st.x_div) & (tail <= st.tol)
    n_on = max(0, H - max(st.k_on, 0))
    return dict(
        peak_after_switch=peak_after, stable=stable, peak_norm=peak, final_norm=clean,
        settling_step=torch.where(clean > st.tol, torch.full_like(last_above, -1), last_above + 1),
        iae=iae, effort=effort, loss_rate=1.0 - delivered.to(torch.float64) / H,
        sector_violations=violations, mean_level=level_sum / max(n_on, 1), diverged_step=first_div)


BLOCK = 512  # plants a thread carries through the whole horizon at once (their state stays in its cache)
_KERNEL = Path(__file__).with_name("fused_kernel.cpp")
_LOADED: dict = {}
_LOCK = threading.Lock()


def cache_dir() -> Path:
    """Where the compiled kernel is kept between processes (``RL_VS_AQC_COMPILE_CACHE``, default
    ``~/.cache/rl_vs_aqc/fused``)."""
    return Path(os.environ.get("RL_VS_AQC_COMPILE_CACHE", Path.home() / ".cache" / "rl_vs_aqc" / "fused"))


def _build_command(source: Path, out: Path) -> list[str]:
    """The C++ compiler's command: optimized for this CPU, no floating-point contraction (an FMA the
    env path does not make would change the last bit; errno is not kept, which changes no value),
    OpenMP for the blocks, and torch's own libtorch_cpu for MKL's vmdLn/vmdExp (the calls behind
    torch.log and torch.exp)."""
    lib = Path(torch.__file__).parent / "lib"
    cxx = os.environ.get("CXX") or shutil.which("c++") or "g++"
    return [cxx, "-O3", "-march=native", "-ffp-contract=off", "-fno-math-errno", "-fopenmp", "-fPIC", "-shared",
            str(source), "-o", str(out), f"-L{lib}", "-ltorch_cpu", f"-Wl,-rpath,{lib}"]


@functools.cache
def _kernel_name(command: tuple[str, ...]) -> str:
    """The kept kernel's file name: a hash of its source, torch's version, the build command and the
    CPU's flags (read once a process, not once a chunk)."""
    try:
        cpu = next((ln for ln in Path("/proc/cpuinfo").read_text().splitlines() if ln.startswith("flags")), "")
    except OSError:
        cpu = platform.processor()
    key = hashlib.sha256(repr((_KERNEL.read_text(), torch.__version__, command, cpu)).encode())
    return f"kernel-{key.hexdigest()[:24]}.so"


def native_kernel():
    """The kernel of ``fused_kernel.cpp`` (ctypes), compiled once per source, torch and CPU and kept
    under :func:`cache_dir` (a second or two with the system's C++ compiler); None if it cannot be
    built or loaded (no compiler), and the step then runs eagerly: the same numbers, slower."""
    path = cache_dir() / _kernel_name(tuple(_build_command(_KERNEL, Path("x"))))
    with _LOCK:
        if path not in _LOADED:
            _LOADED[path] = _load_or_build(path)
        return _LOADED[path]


def _load_or_build(path: Path):
    try:
        if not path.exists():
            path.parent.mkdir(parents=True, exist_ok=True)
            tmp = path.with_name(f"{path.stem}.{os.getpid()}.tmp.so")
            subprocess.run(_build_command(_KERNEL, tmp), check=True, capture_output=True)
            os.replace(tmp, path)
        fn = ctypes.CDLL(str(path)).rl_vs_aqc_fused
    except (OSError, subprocess.CalledProcessError):
        return None
    fn.restype = None
    return fn


def fused_rollout(pb: Problem, st: Settings, x0: Tensor, compile_: bool = True) -> dict[str, Tensor]:
    """Every plant of ``pb`` for the horizon; the metrics per plant. Two-state plants run through the
    compiled kernel (``fused_kernel.cpp``: ``_step`` over the horizon, a block of plants at a time);
    other plants, ``compile_=False`` or no compiler: ``_step`` eagerly, step by step."""
    s = initial_state(x0, pb, st)
    kernel = native_kernel() if compile_ and x0.shape[1] == 2 else None
    if kernel is None:
        for k in range(st.horizon):
            s = _step(torch.tensor(k), s, pb, st)
        return finish(s, st)
    ptr = ctypes.c_void_p
    tensors = [*s, pb.A_w, pb.B_w, pb.t_d, pb.p_bar, pb.keys, pb.A, pb.B, pb.A_s, pb.P, pb.R_inv, pb.B_pinv, pb.K0,
               pb.m2, pb.log_rho, pb.delta_up]
    tensors = [t.contiguous() for t in tensors]
    s = tuple(tensors[:len(s)])
    f64, i64 = ctypes.c_double, ctypes.c_int64
    kernel(i64(x0.shape[0]), i64(st.horizon), i64(BLOCK), ctypes.c_int(torch.get_num_threads()),
           *(ptr(t.data_ptr()) for t in tensors), i64(pb.m2.shape[0]),
           f64(pb.L), f64(pb.q), f64(pb.gamma), f64(st.x_div), f64(st.tol), f64(st.burst_len),
           i64(st.k_on), i64(st.tail_from), i64(-1 if st.fixed_level is None else st.fixed_level),
           ctypes.c_int(st.quantized), ctypes.c_int(st.gilbert_elliott))
    return finish(s, st)


def supports(controller: str, n_inputs: int) -> bool:
    """Whether the fused step computes ``controller``: AQC or AC on single-input plants."""
    return controller in ("aqc", "ac") and n_inputs == 1


def problem(cfg, grid, plants, design, controller: str) -> tuple[Problem, Settings]:
    """The fused step's inputs for one chunk of the grid, from the same objects the env path uses
    (``make_env``, :func:`rl_vs_aqc.training.prior.make_aqc_policy`)."""
    from rl_vs_aqc.design import pseudo_inverse
    from rl_vs_aqc.envs.build import DTYPE, fixed_level, make_levels
    from rl_vs_aqc.quantizer import gain_rule_factors

    c, q, ch = cfg.controller, cfg.quantizer, cfg.channel
    quantized = controller == "aqc" and q.enabled
    levels = make_levels(cfg)
    fixed = fixed_level(cfg, levels) if quantized else None
    B1, P1 = plants.B[:1], design.P[:1]
    L, R_inv = gain_rule_factors(B1, P1, design.R)
    K0 = torch.zeros(1, plants.A.shape[-1], dtype=DTYPE) if c.K0 is None else torch.tensor(c.K0, dtype=DTYPE)
    pb = Problem(
        A=plants.A[0], B=plants.B[0, :, 0], A_w=plants.A_w.permute(1, 2, 0).contiguous(),
        B_w=plants.B_w[:, :, 0].T.contiguous(),
        t_d=grid.t_d, p_bar=grid.p_bar.to(DTYPE), keys=stream_keys(cfg.seed, grid.seed),
        A_s=design.A_s[0], P=design.P[0], R_inv=R_inv, B_pinv=pseudo_inverse(B1)[0, 0],
        L=float(L[0, 0, 0]), q=float(design.Q[0, 0]), gamma=design.gamma, K0=K0[0],
        m2=levels.m2.to(DTYPE), log_rho=torch.log(1.0 / levels.m2.to(DTYPE)),
        delta_up=levels.delta.to(DTYPE).flip(0).contiguous())
    H = cfg.eval.horizon
    st = Settings(quantized=quantized, fixed_level=fixed, gilbert_elliott=ch.model == "gilbert_elliott",
                  burst_len=float(ch.burst_len), k_on=c.k_on, x_div=cfg.eval.x_div, tol=cfg.eval.tol,
                  horizon=H, tail_from=H + 1 - tail_length(H, cfg.eval.tail_fraction))
    return pb, st
