"""Time-varying logarithmic quantizer and its sector levels (eq:log_quantizer … eq:quantizer_decomp).

Per input channel: sector ``[M1, M2(k)]`` with ``M1 ≡ 1`` and ``M2(k)`` in the level set
``L = {1 + â μ^j : j_min ≤ j ≤ j_max}``; ``ρ = M1/M2`` and ``δ = (M2 − M1)/(M2 + M1)``
(eq:rho, eq:delta, with the paper's β = 1). Levels are ``φ(l) = a ρ^l``, ``l ∈ Z``, and
``q(u) = sign(u) φ(l*)`` with ``φ(l*+1) < |u| ≤ φ(l*)``, so ``M1 u² ≤ q(u) u ≤ M2 u²``
(eq:sector_scalar) for M1 = 1.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch import Tensor


@dataclass(frozen=True)
class SectorLevels:
    """The admissible sector levels, coarsest first.

    ``j`` (L,) int64 exponents and ``m2`` (L,) the matching ``M2 = 1 + â μ^j``, ordered by
    decreasing ``M2`` (coarsest quantizer first).
    """

    j: Tensor
    m2: Tensor

    @property
    def delta(self) -> Tensor:
        return sector_delta(self.m2)


def sector_levels(a_hat: float, mu: float, m_phi: float, j_min: int,
                  dtype: torch.dtype = torch.float64) -> SectorLevels:
    """Level set ``{1 + â μ^j}`` below ``M_φ``: ``j_max`` is the largest j with 1 + â μ^j < M_φ.

    For μ < 1 the same set is read with μ → 1/μ (j → −j), so j_min always names the finest level.
    """
    if not (a_hat > 0 and mu > 0 and mu != 1 and m_phi > 1):
        raise ValueError(f"need â > 0, μ > 0, μ ≠ 1, M_φ > 1; got â={a_hat}, μ={mu}, M_φ={m_phi}")
    base = max(mu, 1.0 / mu)
    # 1 + â base^j < M_φ  ⇔  j < log((M_φ − 1)/â)/log(base)
    bound = math.log((m_phi - 1.0) / a_hat) / math.log(base)
    j_max = math.ceil(bound) - 1
    if j_max < j_min:
        raise ValueError(f"no sector level: j_max={j_max} < j_min={j_min} (â={a_hat}, μ={mu}, M_φ={m_phi})")
    j = torch.arange(j_max, j_min - 1, -1)
    m2 = 1.0 + a_hat * torch.tensor(base, dtype=dtype) ** j.to(dtype)
    return SectorLevels(j=j if mu > 1 else -j, m2=m2)


def sector_delta(m2: Tensor, m1: float = 1.0) -> Tensor:
    """δ = (M2 − M1)/(M2 + M1)   (eq:delta, β = 1)."""
    return (m2 - m1) / (m2 + m1)


def log_quantize(u: Tensor, m2: Tensor | float, m1: float = 1.0, a: float = 1.0) -> Tensor:
    """q(u) = sign(u) a ρ^{l*}, ρ = m1/m2, with a ρ^{l*+1} < |u| ≤ a ρ^{l*}   (eq:log_quantizer).

    Batched and odd; ``m2`` broadcasts against ``u``. Defined everywhere: q(0) = 0, subnormals
    are quantized like any positive number, q(±inf) = ±inf, and q(NaN) = 0 (an undefined command
    sends no packet content). With ``m1 = 1`` the result lies in the sector (eq:sector_scalar).
    """
    m2 = torch.as_tensor(m2, dtype=u.dtype)
    log_rho = torch.log(m1 / m2)  # < 0
    mag = u.abs()
    finite = torch.isfinite(mag) & (mag > 0)
    safe = torch.where(finite, mag, torch.ones_like(mag))
    l = torch.floor(torch.log(safe / a) / log_rho)
    # Correct the rounding of log at exact level boundaries: need φ(l+1) < |u| ≤ φ(l).
    phi = a * torch.exp(l * log_rho)
    l = torch.where(phi < safe, l - 1, l)
    l = torch.where(a * torch.exp((l + 1) * log_rho) >= safe, l + 1, l)
    q = a * torch.exp(l * log_rho)
    q = torch.where(finite, q, torch.where(torch.isinf(mag), mag, torch.zeros_like(mag)))
    return torch.copysign(q, u)


def quantizer_residual(v: Tensor, u: Tensor, m2: Tensor, m1: float = 1.0) -> Tensor:
    """q_s = q(u) − ½(M1 + M2) u, with |q_s| ≤ ½(M2 − M1)|u|   (eq:quantizer_decomp, eq:sector_qs)."""
    return v - 0.5 * (m1 + m2) * u


def _choose(delta_max: Tensor, levels: SectorLevels) -> tuple[Tensor, Tensor]:
    """Index of the coarsest level with δ ≤ δ_max (δ grows with M2), and whether none qualifies.

    ``levels.delta`` is decreasing, so the number of admissible levels is a binary search in the
    reversed (increasing) array; the coarsest admissible is the last of them."""
    delta_up = levels.delta.to(delta_max.dtype).flip(0).contiguous()
    count = torch.searchsorted(delta_up, delta_max.contiguous(), right=True)  # levels with δ ≤ δ_max
    return len(levels.m2) - count.clamp_min(1), count == 0


def gain_rule_factors(B: Tensor, P: Tensor, R: Tensor) -> tuple[Tensor, Tensor]:
    """What :func:`choose_level_gain` needs of B, P, R, computed once: L with BᵀPB = L Lᵀ, and R⁻¹."""
    return torch.linalg.cholesky(B.mT @ P @ B), torch.linalg.inv(R)


def choose_level_gain(K: Tensor, B: Tensor, P: Tensor, R: Tensor, gamma: float,
                      levels: SectorLevels, factors: tuple[Tensor, Tensor] | None = None
                      ) -> tuple[Tensor, Tensor]:
    """AQC rule: the coarsest M2 with ``R − 2 Kᵀ Δ BᵀPB Δ K ⪰ γ R``   (eq:sector_condition).

    One common level for all m channels, so Δ = δ I and the inequality reads
    ``2 δ² λmax(R^{-½} Kᵀ BᵀPB K R^{-½}) ≤ 1 − γ``: the matrix inequality solved exactly for δ.
    ``K`` (..., m, n). Returns the level index (...) into ``levels`` and a sector-violation flag
    (True where even the finest level fails; that level is then used). K = 0 gives the coarsest.
    ``factors`` = :func:`gain_rule_factors` (B, P, R), when the caller keeps them.
    """
    # λmax(R^{-½} Kᵀ W K R^{-½}) = λmax(Lᵀ K R⁻¹ Kᵀ L), W = BᵀPB = L Lᵀ: an m × m problem.
    L, R_inv = gain_rule_factors(B, P, R) if factors is None else factors
    G = L.mT @ K @ R_inv @ K.mT @ L
    lam = G[..., 0, 0] if G.shape[-1] == 1 else torch.linalg.eigvalsh(G).amax(-1)
    lam = lam.clamp_min(0.0)
    delta_max = torch.sqrt((1.0 - gamma) / (2.0 * lam))  # inf where lam = 0
    return _choose(delta_max, levels)


def choose_level_trajectory(u_r: Tensor, x: Tensor, B: Tensor, P: Tensor, R: Tensor, gamma: float,
                            levels: SectorLevels) -> tuple[Tensor, Tensor]:
    """DDPG rule (Alg. 2, "K(k)x(k) replaced by u_r(k)"): the coarsest M2 with
    ``2 (Δ u_r)ᵀ BᵀPB (Δ u_r) ≤ (1 − γ) xᵀ R x``, i.e. ``δ² ≤ (1−γ) xᵀRx / (2 u_rᵀBᵀPBu_r)``.

    ``u_r`` (..., m), ``x`` (..., n). u_r = 0 gives the coarsest level.
    """
    num = (1.0 - gamma) * torch.einsum("...i,ij,...j->...", x, R, x)
    den = 2.0 * torch.einsum("...i,...ij,...j->...", u_r, B.mT @ P @ B, u_r)
    ratio = torch.where(den > 0, num / den, math.inf)  # NaN (a non-finite x) → 0: the finest level
    delta_max = torch.sqrt(torch.nan_to_num(ratio).clamp_min(0.0))
    return _choose(delta_max, levels)
