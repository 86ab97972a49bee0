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


def test_plant_step_and_spectral_radius_batched_two_inputs():
    """x⁺ = A x + B (ηv) on a (2, 3) batch with n = 3, m = 2, against a per-plant loop; ρ(A) per matrix."""
    from rl_vs_aqc.plant import plant_step

    g = torch.Generator().manual_seed(4)
    A = torch.randn(2, 3, 3, 3, generator=g, dtype=torch.float64)
    B = torch.randn(2, 3, 3, 2, generator=g, dtype=torch.float64)
    x = torch.randn(2, 3, 3, generator=g, dtype=torch.float64)
    a = torch.randn(2, 3, 2, generator=g, dtype=torch.float64)
    out = plant_step(A, B, x, a)
    rho = spectral_radius(A)
    for i in range(2):
        for j in range(3):
            torch.testing.assert_close(out[i, j], A[i, j] @ x[i, j] + B[i, j] @ a[i, j], rtol=0, atol=1e-14)
            eig = torch.linalg.eigvals(A[i, j]).tolist()
            assert float(rho[i, j]) == pytest.approx(max(abs(e) for e in eig), rel=1e-12)


def test_riccati_iterations_and_relative_tolerance():
    """From P = R the paper's instance reaches its fixed point in one step (P₁ = R·diag(1, 2) when
    R = rI), so the second iteration has error 0. The error is relative to max |P| (absolute below
    1): with R = 0.5 I the first step's error is 0.5, with R = 2 I it is |4 − 2|/4 = 0.5."""
    from rl_vs_aqc.design import riccati_zero_input

    A, B = second_order(1.5, -0.5, 0.4)
    I2 = torch.eye(2, dtype=torch.float64)
    P, it = riccati_zero_input(A, B, I2)
    assert it == 2
    torch.testing.assert_close(P, torch.diag(torch.tensor([1.0, 2.0], dtype=torch.float64)), rtol=0, atol=1e-14)
    assert design_aqc(A, B).riccati_iterations == 2
    for r in (0.5, 2.0):
        assert riccati_zero_input(A, B, r * I2, tol=0.5)[1] == 2  # error 0.5 is not < 0.5
        assert riccati_zero_input(A, B, r * I2, tol=0.50001)[1] == 1
    assert riccati_zero_input(A, B, I2, max_iter=2)[1] == 2
    with pytest.raises(ValueError, match=r"^Riccati iteration did not converge: is \(A, B\) stabilizable\?$"):
        riccati_zero_input(A, B, I2, max_iter=1)


def test_design_weights_as_lists_are_float64_and_used():
    A, B = second_order(1.5, -0.5, 0.4)
    d = design_aqc(A, B, R=[[2.0, 0.0], [0.0, 2.0]], Q=[[0.3]], gamma=0.3)
    assert d.R.dtype == d.Q.dtype == torch.float64 and d.gamma == 0.3
    torch.testing.assert_close(d.P, torch.diag(torch.tensor([2.0, 4.0], dtype=torch.float64)), rtol=0, atol=1e-14)
    # (1/ε)(2 − 0.3) = 2 BᵀPB = 2 · 4 · 0.16  →  ε = 1.7 / 1.28
    assert float(d.eps) == pytest.approx(1.7 / 1.28, rel=1e-14)
    for bad, match in ((dict(gamma=0.0), "gamma"), (dict(Q=[[0.0]]), "0 ≺ Q ≺ 2I")):
        with pytest.raises(ValueError, match=match):
            design_aqc(A, B, **bad)


def test_batched_epsilon_and_loss_bound_are_per_plant():
    b = torch.tensor([0.4, 1.0], dtype=torch.float64)
    A, B = second_order(torch.tensor([1.5, 3.0]), torch.tensor([-0.5, 0.2]), b)
    d = design_aqc(A, B)
    torch.testing.assert_close(d.eps, 1 / (4 * b * b))
    P = torch.stack([torch.eye(2, dtype=torch.float64), torch.diag(torch.tensor([1.0, 2.0], dtype=torch.float64))])
    p = max_guaranteed_loss(P, torch.eye(2, dtype=torch.float64), 0.5, torch.tensor([1.2, 1.5], dtype=torch.float64))
    # μ = λmax(P)σ² − λmin(P): 1.44 − 1 and 2·2.25 − 1
    for i, mu in enumerate((1.44 - 1, 4.5 - 1)):
        assert float(p[i]) == pytest.approx((0.5 / mu) / (1 + 0.5 / mu), rel=1e-13)


def test_loss_bound_with_mu_below_one_and_at_zero():
    I2 = torch.eye(2, dtype=torch.float64)
    # P = R = I, σ̄² = 1.5: μ = 0.5, r* = 1, p* = 1/2
    assert float(max_guaranteed_loss(I2, I2, 0.5, math.sqrt(1.5))) == pytest.approx(0.5, rel=1e-14)
    assert float(max_guaranteed_loss(I2, I2, 0.5, 1.0)) == 1.0  # μ = 0: every p̄ < 1


def test_gain_update_with_a_drift_and_two_inputs_batched():
    """(eq:gain_update) with A_s ≠ 0, m = 2 and a (2, 3) batch, against the formula written per plant."""
    g = torch.Generator().manual_seed(5)
    f = dict(generator=g, dtype=torch.float64)
    K, A_s, B = torch.randn(2, 3, 2, 3, **f), torch.randn(2, 3, 3, 3, **f), torch.randn(2, 3, 3, 2, **f)
    xp, x, qs = torch.randn(2, 3, 3, **f), torch.randn(2, 3, 3, **f), torch.randn(2, 3, 2, **f)
    P = torch.diag(torch.tensor([1.0, 2.0, 3.0], dtype=torch.float64))
    Q = torch.tensor([[1.0, 0.2], [0.2, 0.5]], dtype=torch.float64)
    eta = torch.tensor([[True, False, True], [True, True, False]])
    out = gain_update(K, xp, x, qs, eta, A_s, B, P, Q)
    for i in range(2):
        for j in range(3):
            Bp = torch.linalg.pinv(B[i, j])
            e = x[i, j] - A_s[i, j] @ xp[i, j] - B[i, j] @ qs[i, j]
            want = K[i, j] - float(eta[i, j]) / (1 + xp[i, j] @ P @ xp[i, j]) * torch.outer(Q @ Bp @ e, xp[i, j])
            torch.testing.assert_close(out[i, j], want, rtol=1e-12, atol=1e-12)
    # a B⁺ the caller keeps is the one used
    twice = gain_update(K, xp, x, qs, eta, A_s, B, P, Q, B_pinv=2 * torch.linalg.pinv(B))
    torch.testing.assert_close(twice - K, 2 * (out - K))


def test_matched_gain_of_a_general_plant():
    g = torch.Generator().manual_seed(6)
    A, B = torch.randn(3, 3, generator=g, dtype=torch.float64), torch.randn(3, 2, generator=g, dtype=torch.float64)
    K = torch.randn(2, 3, generator=g, dtype=torch.float64)
    torch.testing.assert_close(matched_gain(A, A + B @ K, B), K)  # A − A_s = −BK


def test_epsilon_and_loss_bound_over_a_two_dimensional_batch():
    b = torch.tensor([[0.4, 1.0, 2.0], [0.5, 0.8, 1.5]], dtype=torch.float64)
    A, B = second_order(torch.full_like(b, 1.5), torch.full_like(b, -0.5), b)
    P = torch.diag(torch.tensor([1.0, 2.0], dtype=torch.float64)).expand(2, 3, 2, 2)
    Q = torch.full((2, 3, 1, 1), 0.5, dtype=torch.float64)
    torch.testing.assert_close(epsilon_bound(P, B, Q), 1.5 / (4 * b * b))  # (1/ε)(2 − ½) = 4b²
    sigma = torch.linspace(1.1, 1.6, 6, dtype=torch.float64).reshape(2, 3)
    mu = 2 * sigma**2 - 1  # λmax(M) with M = diag(2σ² − 1, 2σ² − 2)
    torch.testing.assert_close(max_guaranteed_loss(P, torch.eye(2, dtype=torch.float64), 0.5, sigma),
                               (0.5 / mu) / (1 + 0.5 / mu))
