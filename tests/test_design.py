"""Closed forms of SPEC §3, checked by hand for several (α, β, b)."""

import math

import pytest
import torch

from rl_vs_aqc.design import design_aqc, epsilon_bound, gain_update, matched_gain, max_guaranteed_loss
from rl_vs_aqc.plant import second_order, spectral_radius

CASES = [(1.5, -0.5, 0.4), (2.0, -0.5, 0.4), (20.0, 0.3, 1.0), (0.7, 1.2, -2.0)]


@pytest.mark.parametrize("alpha,beta,b", CASES)
def test_instance_closed_forms(alpha, beta, b):
    A, B = second_order(alpha, beta, b)
    d = design_aqc(A, B)
    torch.testing.assert_close(d.P, torch.diag(torch.tensor([1.0, 2.0], dtype=torch.float64)))
    torch.testing.assert_close(d.K_g, torch.tensor([[alpha / b, beta / b]], dtype=torch.float64))
    torch.testing.assert_close(d.A_s, torch.tensor([[0.0, 1.0], [0.0, 0.0]], dtype=torch.float64))
    assert torch.linalg.matrix_power(d.A_s, 2).abs().max() < 1e-12  # nilpotent: deadbeat
    # (1/ε)(2 − Q) = 2 BᵀPB = 4b² with Q = 1  →  ε = 1/(4b²)
    assert float(d.eps) == pytest.approx(1 / (4 * b * b))


def test_batched_design_matches_single():
    A, B = second_order(torch.tensor([1.5, 3.0]), torch.tensor([-0.5, 0.2]), 0.4)
    d = design_aqc(A, B)
    for i in range(2):
        di = design_aqc(A[i], B[i])
        torch.testing.assert_close(d.K_g[i], di.K_g)


def test_riccati_general_plant_is_fixed_point():
    torch.manual_seed(0)
    A = torch.randn(3, 3, dtype=torch.float64) * 0.9
    B = torch.randn(3, 2, dtype=torch.float64)
    d = design_aqc(A, B)
    P, R = d.P, torch.eye(3, dtype=torch.float64)
    rhs = A.T @ P @ A + R - A.T @ P @ B @ torch.linalg.solve(B.T @ P @ B, B.T @ P @ A)
    torch.testing.assert_close(P, rhs, atol=1e-9, rtol=1e-9)
    assert torch.linalg.eigvalsh(P - R).min() > -1e-9  # P ⪰ I
    assert spectral_radius(d.A_s) < 1


def test_epsilon_is_the_largest():
    A, B = second_order(1.5, -0.5, 0.4)
    d = design_aqc(A, B, Q=torch.tensor([[0.5]], dtype=torch.float64))
    eps = float(d.eps)
    # (1/ε)(2 − 0.5) = 2·0.32  →  ε = 1.5/0.64
    assert eps == pytest.approx(1.5 / 0.64)
    Q = torch.tensor([[0.5]], dtype=torch.float64)
    assert float(epsilon_bound(d.P, B, Q)) == pytest.approx(eps)


def test_bad_design_inputs():
    A, B = second_order(1.5, -0.5, 0.4)
    with pytest.raises(ValueError, match="Q"):
        design_aqc(A, B, Q=torch.tensor([[2.0]], dtype=torch.float64))
    with pytest.raises(ValueError, match="gamma"):
        design_aqc(A, B, gamma=1.0)
    with pytest.raises(ValueError, match="stabilizable"):
        # an unstable mode B cannot reach
        design_aqc(torch.tensor([[2.0, 0.0], [0.0, 0.5]], dtype=torch.float64),
                   torch.tensor([[0.0], [1.0]], dtype=torch.float64))


def test_packet_loss_certificate_by_hand():
    P = torch.diag(torch.tensor([1.0, 2.0], dtype=torch.float64))
    R = torch.eye(2, dtype=torch.float64)
    # σ̄² = 4.325 (‖A_w‖₂² for α=2, β=−0.5): M = diag(2σ̄² − 1, 2σ̄² − 2), μ = 2σ̄² − 1
    Aw, _ = second_order(2.0, -0.5, 0.4)
    s2 = float(torch.linalg.matrix_norm(Aw, 2)) ** 2
    assert s2 == pytest.approx((5.25 + math.sqrt(5.25**2 - 16)) / 2)
    r = 0.5 / (2 * s2 - 1)
    p = float(max_guaranteed_loss(P, R, 0.5, math.sqrt(s2)))
    assert p == pytest.approx(r / (1 + r))
    # the bound holds just below p* and fails just above it
    for q, ok in ((p * 0.999, True), (p * 1.001, False)):
        M = (q / (1 - q)) * (2 * s2 * torch.eye(2, dtype=torch.float64) - P)
        assert bool(torch.linalg.eigvalsh(0.5 * R - M).min() > 0) == ok
    # σ̄ < 1 with P = I gives M ≺ 0: every p̄ < 1 is certified
    assert float(max_guaranteed_loss(R, R, 0.5, 0.5)) == 1.0


def test_gain_update_by_hand():
    # K = [1, 0], x_prev = [1, 1], x = [2, 0], q_s = 0.5, A_s = 0, B = [0, 1]ᵀ, P = I, Q = 1
    K = torch.tensor([[1.0, 0.0]], dtype=torch.float64)
    B = torch.tensor([[0.0], [1.0]], dtype=torch.float64)
    P = torch.eye(2, dtype=torch.float64)
    args = dict(x_prev=torch.tensor([1.0, 1.0], dtype=torch.float64),
                x=torch.tensor([2.0, 0.0], dtype=torch.float64), q_s_prev=torch.tensor([0.5], dtype=torch.float64),
                A_s=torch.zeros(2, 2, dtype=torch.float64), B=B, P=P, Q=torch.eye(1, dtype=torch.float64))
    # err = x − B q_s = [2, −0.5]; B⁺ err = −0.5; scale = 1/(1 + 2) → K − (1/3)(−0.5)[1, 1]
    K1 = gain_update(K, eta_prev=torch.tensor(True), **args)
    torch.testing.assert_close(K1, torch.tensor([[1 + 0.5 / 3, 0.5 / 3]], dtype=torch.float64))
    K0 = gain_update(K, eta_prev=torch.tensor(False), **args)
    torch.testing.assert_close(K0, K)  # a lost packet holds the gain


def test_matched_gain_is_the_perturbed_kg():
    A, B = second_order(1.5, -0.5, 0.4)
    Aw, _ = second_order(7.0, -0.5, 0.4)
    d = design_aqc(A, B)
    torch.testing.assert_close(matched_gain(Aw, d.A_s, B), torch.tensor([[7 / 0.4, -0.5 / 0.4]], dtype=torch.float64))
