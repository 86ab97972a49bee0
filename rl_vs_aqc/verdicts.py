"""Verdicts and per-rollout metrics (SPEC §6), as batched tensor functions.

A rollout is *stable* when every state is finite, ``max_k ‖x(k)‖ < x_div`` and
``max ‖x‖ ≤ tol`` over the last ``tail_fraction`` of the horizon.
"""

from __future__ import annotations

import math

import torch
from torch import Tensor


def tail_length(horizon: int, tail_fraction: float) -> int:
    """Number of final states the tolerance test looks at: ⌈tail_fraction · H⌉, at least 1."""
    return max(1, math.ceil(tail_fraction * horizon - 1e-9))


def _running_sum(t: Tensor) -> Tensor:
    """Σ_k t(k) added in order k = 0, 1, … (``torch.sum`` reassociates), the order in which the fused
    evaluation step accumulates it, so both give the same bits."""
    return t.cumsum(1)[:, -1]


def rollout_metrics(x: Tensor, v: Tensor, eta: Tensor, violation: Tensor, m2: Tensor,
                    ctrl_on: Tensor, diverged: Tensor, *, tol: float = 0.1, x_div: float = 1e6,
                    tail_fraction: float = 0.1, t_d: Tensor | None = None) -> dict[str, Tensor]:
    """Metrics of N rollouts of H steps.

    Args:
        x: (N, H+1, n) states x(0..H). v: (N, H, m) commanded inputs. eta: (N, H) delivery flags.
        violation: (N, H) sector violations. m2: (N, H) sector levels, averaged over the steps
            with ``ctrl_on`` (N, H). diverged: (N, H+1) divergence flags.

    Returns tensors of shape (N,): ``stable``, ``peak_norm``, ``final_norm``, ``settling_step``
    (first k after which ‖x‖ stays ≤ tol; −1 if it never does), ``iae`` = Σ_k ‖x(k)‖,
    ``effort`` = Σ_k ‖v(k)‖₁, ``loss_rate``, ``sector_violations``, ``mean_level`` (mean M2),
    ``diverged_step`` (first k with x(k) past x_div or non-finite; −1 if none).
    """
    H = v.shape[1]
    norms = torch.linalg.vector_norm(x, dim=-1)
    finite = torch.isfinite(norms).all(1)
    clean = torch.nan_to_num(norms, nan=math.inf)
    peak = clean.amax(1)
    tail = clean[:, -tail_length(H, tail_fraction):].amax(1)
    ever_diverged = diverged.any(1)
    stable = finite & ~ever_diverged & (peak < x_div) & (tail <= tol)
    above = clean > tol
    steps = torch.arange(x.shape[1], device=x.device)
    last_above = torch.where(above, steps, torch.full_like(steps, -1)).amax(1)
    settling = torch.where(above[:, -1], torch.full_like(last_above, -1), last_above + 1)
    first_div = torch.where(diverged, steps, torch.full_like(steps, x.shape[1])).amin(1)
    n_on = ctrl_on.sum(1)
    level_mean = _running_sum(m2 * ctrl_on) / n_on.clamp_min(1)
    extra = {}
    if t_d is not None:
        after = steps >= t_d[:, None]
        extra["peak_after_switch"] = torch.where(after, clean, torch.zeros_like(clean)).amax(1)
    return dict(
        **extra,
        stable=stable,
        peak_norm=peak,
        final_norm=clean[:, -1],
        settling_step=settling,
        iae=_running_sum(clean),
        effort=_running_sum(v.abs().sum(2)),
        loss_rate=1.0 - eta.to(torch.float64).mean(1),
        sector_violations=violation.sum(1),
        mean_level=level_mean,
        diverged_step=torch.where(first_div == x.shape[1], torch.full_like(first_div, -1), first_div),
    )
