"""Plant models: x(k+1) = A_σ(k) x(k) + η(k) B_σ(k) v(k)   (eq:plant).

All functions take batched tensors: ``A`` (..., n, n), ``B`` (..., n, m), ``x`` (..., n).
"""

from __future__ import annotations

import torch
from torch import Tensor


def second_order(alpha, beta, b, dtype: torch.dtype = torch.float64) -> tuple[Tensor, Tensor]:
    """The paper's instance (eq:simulation_system): z(k+2) + β z(k+1) + α z(k) = η b v(k).

    With x = [z(k), z(k+1)]: ``A = [[0, 1], [-α, -β]]``, ``B = [0, b]ᵀ``.
    ``alpha``, ``beta``, ``b`` are scalars or tensors of one common batch shape.
    """
    alpha, beta, b = torch.broadcast_tensors(
        *(torch.as_tensor(v, dtype=dtype) for v in (alpha, beta, b))
    )
    zero, one = torch.zeros_like(alpha), torch.ones_like(alpha)
    A = torch.stack([torch.stack([zero, one], -1), torch.stack([-alpha, -beta], -1)], -2)
    B = torch.stack([zero, b], -1).unsqueeze(-1)
    return A, B


def plant_step(A: Tensor, B: Tensor, x: Tensor, applied: Tensor) -> Tensor:
    """x(k+1) = A x(k) + B (η v)(k), with ``applied`` = η(k) v(k) (..., m)."""
    return (A @ x.unsqueeze(-1) + B @ applied.unsqueeze(-1)).squeeze(-1)


def spectral_radius(A: Tensor) -> Tensor:
    """max |λ(A)| per matrix of the batch."""
    return torch.linalg.eigvals(A).abs().amax(-1)
