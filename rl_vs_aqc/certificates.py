"""The mathematics of a learned loop's certificate (:mod:`rl_vs_aqc.run.certify` solves and reports it):
pure functions of matrices and of the actor's weights, no solver.

The actor of eq:actor_compact, u = u_max tanh(W₂ tanh(W₁x + b₁) + b₂), closes the loop
x⁺ = A x + B μ(x) with an equilibrium x* = A x* + B μ(x*) (:func:`equilibrium`). In δ = x − x* the
network's deviations w₁ = tanh(v₁* + W₁δ) − tanh(v₁*), w₂ = tanh(v₂* + W₂w₁) − tanh(v₂*) lie, while
|W₁δ|ᵢ ≤ Δ₁ᵢ, in local sectors (wᵢ − αᵢΔvᵢ)(βᵢΔvᵢ − wᵢ) ≥ 0 (:func:`sector_bounds`, layer 2's
interval from layer 1's by interval arithmetic). With z = [δ, w₁, w₂] and F = [A, 0, B u_max]
(δ⁺ = F z), the S-procedure asks of P ≻ 0 and multipliers λ ≥ 0 that
    M(P, λ) = Fᵀ P F − ρ² diag(P, 0) + Σ λ-weighted sector forms ⪯ −margin · I
(:func:`lmi_matrix`); then V = δᵀPδ contracts by ρ² on E = {δᵀPδ ≤ level} inside the region, and
:func:`recheck` is the numpy verdict on a solver's (P, λ).
"""

from __future__ import annotations

import copy
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
import torch

if TYPE_CHECKING:  # the actor's type only: the mathematics reads its weights, it needs no network code
    from rl_vs_aqc.controllers.networks import Actor

LMI_MARGIN = 1e-7  # a certified LMI's largest eigenvalue is at most −LMI_MARGIN (checked in numpy)


def actor_weights(actor: Actor) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, float]:
    """W₁ = obs_scale·W_hidden, b₁, W₂, b₂ (eq:actor_compact's blocks) in float64, and u_max."""
    N, _, (n1, m) = actor.compact_form()
    N = N.detach().double().numpy()
    n = N.shape[1] - n1 - m - 1
    W1, b1 = N[m:m + n1, :n], N[m:m + n1, -1]
    W2, b2 = N[m + n1:, n:n + n1], N[m + n1:, -1]
    return W1, b1, W2, b2, float(actor.u_max)


def equilibrium(actor: Actor, A: np.ndarray, B: np.ndarray, iters: int = 100) -> np.ndarray | None:
    """x* with x* = A x* + B μ(x*), by Newton's method from 0 (None when it does not converge)."""
    net = copy.deepcopy(actor).double()
    x = torch.zeros(A.shape[0], dtype=torch.float64)
    At, Bt = torch.as_tensor(A), torch.as_tensor(B)
    eye = torch.eye(A.shape[0], dtype=torch.float64)
    with torch.no_grad():
        for _ in range(iters):
            u, J = net.action_and_gain(x)
            F = At @ x + Bt @ u - x
            if float(F.abs().max()) < 1e-13:
                return x.numpy()
            try:
                x = x - torch.linalg.solve(At + Bt @ J - eye, F)
            except RuntimeError:
                return None
            if not torch.isfinite(x).all():
                return None
    return None


def sector_bounds(c: np.ndarray, half: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Local sector of tanh about each centre cᵢ on [cᵢ − Δᵢ, cᵢ + Δᵢ]: (α, β, ω) with
    α ≤ (tanh(c + d) − tanh(c))/d ≤ β for 0 < |d| ≤ Δ, and |tanh(c + d) − tanh(c)| ≤ ω. The chord
    slope is unimodal, so α is the smaller end chord or tanh′(c); β is tanh′ nearest 0."""
    t = np.tanh(c)
    up, down = np.tanh(c + half) - t, t - np.tanh(c - half)
    tiny = half < 1e-9  # a unit whose input does not move (a zero row of W): its slope is tanh′(c)
    chord = np.minimum(up, down) / np.where(tiny, 1.0, half)  # the chord away from 0: the smaller one
    # below tanh′(c) in exact arithmetic (tanh′ falls away from 0); the minimum guards its rounding
    alpha = np.where(tiny, 1 - t * t, np.minimum(chord, 1 - t * t))
    beta = 1 - np.tanh(np.maximum(np.abs(c) - half, 0.0)) ** 2  # tanh′ at the interval's point nearest 0
    return alpha, beta, np.maximum(up, down)


def sector_form(V: np.ndarray, E: np.ndarray, alpha: np.ndarray, beta: np.ndarray, L) -> object:
    """Σᵢ λᵢ (wᵢ − αᵢvᵢ)(βᵢvᵢ − wᵢ) as a symmetric matrix in z (v = V z, w = E z), L = diag(λ): a
    cvxpy expression for the LMI, or a numpy array to re-check the solution."""
    X = E - np.diag(alpha) @ V
    Y = np.diag(beta) @ V - E
    M = X.T @ L @ Y
    return 0.5 * (M + M.T)


@dataclass(frozen=True)
class SectorLoop:
    """The lifted loop δ⁺ = F z, z = [δ, w₁, w₂], on the region |W₁δ|ᵢ ≤ ``d1``ᵢ: the pre-activation
    and activation selectors (V, E) of each layer and its sector slopes (α, β)."""

    F: np.ndarray
    V1: np.ndarray
    E1: np.ndarray
    a1: np.ndarray
    b1: np.ndarray
    V2: np.ndarray
    E2: np.ndarray
    a2: np.ndarray
    b2: np.ndarray
    W1: np.ndarray
    d1: np.ndarray

    @property
    def n(self) -> int:
        return self.W1.shape[1]


def sector_loop(A, B, W1, W2, u_max: float, v1, v2, kappa: float) -> SectorLoop:
    """The region Δ₁ᵢ = κ‖W₁ᵢ‖ and what the LMI needs on it; v₁, v₂: the pre-activations at x*."""
    n, n1, m = A.shape[0], W1.shape[0], W2.shape[0]
    d1 = kappa * np.linalg.norm(W1, axis=1)
    a1, b1, w1max = sector_bounds(v1, d1)
    a2, b2, _ = sector_bounds(v2, np.maximum(np.abs(W2) @ w1max, 1e-12))
    I = np.eye(n + n1 + m)
    return SectorLoop(F=np.hstack([A, np.zeros((n, n1)), B * u_max]),
                      V1=np.hstack([W1, np.zeros((n1, n1 + m))]), E1=I[n:n + n1, :], a1=a1, b1=b1,
                      V2=np.hstack([np.zeros((m, n)), W2, np.zeros((m, m))]), E2=I[n + n1:, :], a2=a2, b2=b2,
                      W1=W1, d1=d1)


def lmi_matrix(loop: SectorLoop, P: np.ndarray, lam1: np.ndarray, lam2: np.ndarray, rho: float) -> np.ndarray:
    """M(P, λ) = Fᵀ P F − ρ² diag(P, 0) + the λ-weighted sector forms (symmetric, numpy)."""
    n, dim = loop.n, loop.F.shape[1]
    Pz = np.zeros((dim, dim))
    Pz[:n, :n] = P
    M = (loop.F.T @ P @ loop.F - rho ** 2 * Pz + sector_form(loop.V1, loop.E1, loop.a1, loop.b1, np.diag(lam1))
         + sector_form(loop.V2, loop.E2, loop.a2, loop.b2, np.diag(lam2)))
    return 0.5 * (M + M.T)


def lmi_holds(top: float, P: np.ndarray) -> bool:
    """The re-check's verdict: P ≻ 0 and the LMI's largest eigenvalue ``top`` ≤ −``LMI_MARGIN``
    (strictly negative with that margin; the solver's own ⪯ 0 may be a rounding error above 0)."""
    return bool(np.linalg.eigvalsh(P).min() > 0 and top <= -LMI_MARGIN)


def recheck(loop: SectorLoop, P: np.ndarray, lam1: np.ndarray, lam2: np.ndarray, rho: float
            ) -> tuple[float, float] | None:
    """A solver's (P, λ) judged in numpy: (the LMI's largest eigenvalue, E's level) when
    :func:`lmi_holds`, else None. The level is the largest ≤ 1 with E = {δᵀPδ ≤ level} inside the
    region, max over E of (W₁ᵢδ)² = level · W₁ᵢP⁻¹W₁ᵢᵀ ≤ Δ₁ᵢ² (below 1 where the solver's P leaves E
    a rounding error outside); λ below 0 count as 0."""
    P = 0.5 * (P + P.T)
    top = float(np.linalg.eigvalsh(lmi_matrix(loop, P, np.maximum(lam1, 0), np.maximum(lam2, 0), rho)).max())
    if not lmi_holds(top, P):
        return None
    reach = np.einsum("ij,jk,ik->i", loop.W1, np.linalg.inv(P), loop.W1)
    with np.errstate(divide="ignore", invalid="ignore"):  # a zero row of W₁ (reach 0) constrains nothing
        level = float(min(1.0, np.min(np.where(reach > 0, loop.d1 ** 2 / reach, np.inf))))
    return top, level


def refusal(inner: float, outer: float, bound: float, k: int, k_tail: int, x_div: float) -> str | None:
    """Why a feasible E (inner and outer radius about x*, ‖x*‖ = ``bound``, reaching tol at step ``k``)
    does not certify the verdict, or None: it must hold a ball about 0, stay below ``x_div`` and
    reach tol by the tail's first step ``k_tail``."""
    if inner - bound <= 0:
        return "E holds no ball about 0 (its inner radius ≤ ‖x*‖)"
    if bound + outer >= x_div:
        return f"E reaches past x_div = {x_div:g}"
    if k > k_tail:
        return "E does not reach tol before the verdict's tail"
    return None


def in_ellipsoid(center: np.ndarray, P: np.ndarray, count: int, rng: np.random.Generator, surface: bool
                 ) -> np.ndarray:
    """``count`` states of {x : (x − c)ᵀP(x − c) ≤ 1}: on its boundary (evenly spaced angles in 2-D,
    Gaussian directions otherwise) or uniform in its volume (a direction times U^{1/n})."""
    n = P.shape[0]
    if surface and n == 2:
        th = np.linspace(0, 2 * np.pi, count, endpoint=False)
        u = np.stack([np.cos(th), np.sin(th)], 1)
    else:
        u = rng.standard_normal((count, n))
        u /= np.linalg.norm(u, axis=1, keepdims=True)
        if not surface:
            u *= rng.uniform(size=(count, 1)) ** (1.0 / n)
    L = np.linalg.cholesky(P)
    return np.asarray(center) + np.linalg.solve(L.T, u.T).T


def inside(center, P, level: float, x: np.ndarray) -> np.ndarray:
    """Whether each state of ``x`` lies in E = {x : (x − c)ᵀP(x − c) ≤ level}."""
    d = np.asarray(x, dtype=float) - np.asarray(center)
    return np.einsum("ij,jk,ik->i", d, np.asarray(P), d) <= level
