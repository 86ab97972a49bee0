"""Offline AQC design from the nominal model (Theorem 1 of the paper, Alg. 1) and the gain update.

Design: P ⪰ I solves the zero-input-weight Riccati equation
``P = ÃᵀPÃ + R − ÃᵀPB(BᵀPB)⁻¹BᵀPÃ`` (Ã = A with K'_g = 0); ``K_g = −(BᵀPB)⁻¹BᵀPA``;
``A_s = A + B K_g``; ε the largest with ``(1/ε)(2I − Q) − 2BᵀPB ⪰ 0``. Every function is batched
over leading dimensions.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor


@dataclass(frozen=True)
class AQCDesign:
    """What the AQC needs, from the nominal (A, B): P, K_g, A_s, ε, and the R, Q, γ it used."""

    P: Tensor
    K_g: Tensor
    A_s: Tensor
    eps: Tensor
    R: Tensor
    Q: Tensor
    gamma: float
    riccati_iterations: int


def riccati_zero_input(A: Tensor, B: Tensor, R: Tensor, tol: float = 1e-12,
                       max_iter: int = 10_000) -> tuple[Tensor, int]:
    """Fixed point of ``P = AᵀPA + R − AᵀPB(BᵀPB)⁻¹BᵀPA`` from P = R.

    The DARE with zero input weight, which scipy's solver rejects. Converges when (A, B) is
    stabilizable; raises ``ValueError`` otherwise. Returns P and the iterations used.
    """
    P = R.expand_as(A).clone()
    for it in range(1, max_iter + 1):
        PB = P @ B
        gain = torch.linalg.solve(B.mT @ PB, PB.mT @ A)  # (BᵀPB)⁻¹BᵀPA
        P_new = A.mT @ P @ A + R - (A.mT @ PB) @ gain
        P_new = 0.5 * (P_new + P_new.mT)
        if not torch.isfinite(P_new).all():
            break
        err = (P_new - P).abs().amax() / P_new.abs().amax().clamp_min(1.0)
        P = P_new
        if err < tol:
            return P, it
    raise ValueError("Riccati iteration did not converge: is (A, B) stabilizable?")


def design_aqc(A: Tensor, B: Tensor, R: Tensor | None = None, Q: Tensor | None = None,
               gamma: float = 0.5) -> AQCDesign:
    """AQC design (Theorem 1): P, K_g = −(BᵀPB)⁻¹BᵀPA, A_s = A + BK_g, ε.

    Defaults R = I_n, Q = I_m. For the paper's instance P = diag(1, 2), K_g = [α/b, β/b] and
    A_s = [[0, 1], [0, 0]] for every α, β, b.
    """
    n, m = B.shape[-2], B.shape[-1]
    R = torch.eye(n, dtype=A.dtype) if R is None else torch.as_tensor(R, dtype=A.dtype)
    Q = torch.eye(m, dtype=A.dtype) if Q is None else torch.as_tensor(Q, dtype=A.dtype)
    if not 0.0 < gamma < 1.0:
        raise ValueError(f"gamma must lie in (0, 1); got {gamma}")
    q_eig = torch.linalg.eigvalsh(0.5 * (Q + Q.mT))
    if not bool(((q_eig > 0) & (q_eig < 2)).all()):
        raise ValueError(f"Q must satisfy 0 ≺ Q ≺ 2I; its eigenvalues are {q_eig.tolist()}")
    P, iters = riccati_zero_input(A, B, R)
    PB = P @ B
    K_g = -torch.linalg.solve(B.mT @ PB, PB.mT @ A)
    A_s = A + B @ K_g
    return AQCDesign(P=P, K_g=K_g, A_s=A_s, eps=epsilon_bound(P, B, Q), R=R, Q=Q, gamma=gamma,
                     riccati_iterations=iters)


def epsilon_bound(P: Tensor, B: Tensor, Q: Tensor) -> Tensor:
    """Largest ε with ``(1/ε)(2I − Q) − 2BᵀPB ⪰ 0``: ε = 1/λmax(2 C⁻¹ BᵀPB C⁻ᵀ), 2I − Q = C Cᵀ."""
    m = Q.shape[-1]
    C_inv = torch.linalg.inv(torch.linalg.cholesky(2 * torch.eye(m, dtype=Q.dtype) - Q))
    lam = torch.linalg.eigvalsh(2 * C_inv @ (B.mT @ P @ B) @ C_inv.mT).amax(-1)
    return 1.0 / lam


def max_guaranteed_loss(P: Tensor, R: Tensor, gamma: float, sigma_A: Tensor | float) -> Tensor:
    """Supremum of the p̄ that satisfy (eq:packet_bound):
    ``(p̄/(1−p̄)) (λmax(P) σ̄_A² I − P) ≺ γ R``; every p̄ below it is certified.

    With M = λmax(P) σ̄_A² I − P and μ = λmax(R^{-½} M R^{-½}): r* = γ/μ, p* = r*/(1 + r*);
    p* = 1 when μ ≤ 0.
    """
    n = P.shape[-1]
    sigma_A = torch.as_tensor(sigma_A, dtype=P.dtype)
    lam_P = torch.linalg.eigvalsh(P).amax(-1)
    M = (lam_P * sigma_A**2)[..., None, None] * torch.eye(n, dtype=P.dtype) - P
    L_inv = torch.linalg.inv(torch.linalg.cholesky(R))
    mu = torch.linalg.eigvalsh(L_inv @ M @ L_inv.mT).amax(-1)
    r = gamma / mu.clamp_min(torch.finfo(P.dtype).tiny)  # μ ≤ 0: r ≈ 1e307, so p* = 1 to the last bit
    return r / (1 + r)


def pseudo_inverse(B: Tensor) -> Tensor:
    """B⁺ = (BᵀB)⁻¹Bᵀ (B of full column rank)."""
    return torch.linalg.solve(B.mT @ B, B.mT)


def gain_update(K: Tensor, x_prev: Tensor, x: Tensor, q_s_prev: Tensor, eta_prev: Tensor,
                A_s: Tensor, B: Tensor, P: Tensor, Q: Tensor, B_pinv: Tensor | None = None) -> Tensor:
    """(eq:gain_update): ``K⁺ = K − η/(1 + xₚᵀPxₚ) · Q B⁺ [x − A_s xₚ − B q_s,ₚ] xₚᵀ``.

    ``K`` (..., m, n); ``x_prev``, ``x`` (..., n); ``q_s_prev`` (..., m); ``eta_prev`` (...) or
    (..., 1). With η = 0 the gain is held.
    """
    B_pinv = pseudo_inverse(B) if B_pinv is None else B_pinv
    eta = eta_prev.reshape(eta_prev.shape[: x.dim() - 1])
    xp = x_prev.unsqueeze(-1)
    err = x.unsqueeze(-1) - A_s @ xp - B @ q_s_prev.unsqueeze(-1)  # (..., n, 1)
    scale = eta / (1.0 + (xp.mT @ P @ xp)[..., 0, 0])
    return K - scale[..., None, None] * (Q @ B_pinv @ err @ xp.mT)


def matched_gain(A: Tensor, A_s: Tensor, B: Tensor) -> Tensor:
    """K_g of the plant in force relative to the designed A_s: the K with A − A_s = −B K
    (least squares; exact when A − A_s lies in the range of B, as for the paper's instance)."""
    return -pseudo_inverse(B) @ (A - A_s)
