"""The certificates' mathematics (rl_vs_aqc/certificates.py), no solver: the sector bounds against
dense chords, the equilibrium against its fixed-point equation and the linear limit, the lifted
loop against the network it encodes, the LMI matrix against V along the true loop, the re-check's
margin and level, and the sampling of ellipsoids. Fast: `make mutation` runs it on this module."""

import numpy as np
import pytest
import torch
from helpers import linear_actor

from rl_vs_aqc.certificates import (
    LMI_MARGIN,
    actor_weights,
    equilibrium,
    in_ellipsoid,
    inside,
    lmi_holds,
    lmi_matrix,
    recheck,
    refusal,
    sector_bounds,
    sector_form,
    sector_loop,
)
from rl_vs_aqc.controllers.networks import Actor


def _plant(alpha):
    return np.array([[0.0, 1.0], [-alpha, 0.5]]), np.array([[0.0], [0.4]])  # β = −0.5, b = 0.4


def _actor(seed=0, scale=1.0, bias=0.0) -> Actor:
    torch.manual_seed(seed)
    a = Actor(2, 1, last_init=None)
    with torch.no_grad():
        a.hidden.weight.mul_(scale)
        a.out.bias.fill_(bias)
    return a


def test_sector_bounds_hold_and_are_tight_on_a_dense_grid():
    rng = np.random.default_rng(0)
    c, half = rng.uniform(-3, 3, 40), rng.uniform(0.01, 4, 40)
    alpha, beta, omega = sector_bounds(c, half)
    d = np.linspace(-1, 1, 20001)[None, :] * half[:, None]
    d = np.where(d == 0, 1e-12, d)
    chord = (np.tanh(c[:, None] + d) - np.tanh(c[:, None])) / d
    assert np.all(chord >= alpha[:, None] - 1e-9) and np.all(chord <= beta[:, None] + 1e-9)
    np.testing.assert_allclose(alpha, chord.min(1), atol=1e-6)  # the smallest chord is attained
    np.testing.assert_allclose(omega, np.abs(np.tanh(c[:, None] + d) - np.tanh(c[:, None])).max(1), atol=1e-9)
    assert np.all(beta <= 1) and np.all(beta >= chord.max(1) - 1e-9)
    # β is tanh′ at the interval's point nearest 0: 1 when the interval holds 0
    np.testing.assert_allclose(beta, 1 - np.tanh(np.maximum(np.abs(c) - half, 0)) ** 2, rtol=1e-12)


def test_sector_bounds_by_hand():
    # c = 0, Δ = 1: chord tanh(1) both ways, β = 1, ω = tanh(1)
    a, b, w = sector_bounds(np.array([0.0]), np.array([1.0]))
    assert a[0] == pytest.approx(np.tanh(1.0), rel=1e-15) and b[0] == 1.0 and w[0] == pytest.approx(np.tanh(1.0))
    # c = 2, Δ = 0.5: the down chord (tanh 2 − tanh 1.5)/0.5 is the larger, the up chord the smaller;
    # β = tanh′(1.5); ω the down step
    a, b, w = sector_bounds(np.array([2.0]), np.array([0.5]))
    up, down = np.tanh(2.5) - np.tanh(2.0), np.tanh(2.0) - np.tanh(1.5)
    assert a[0] == pytest.approx(min(up / 0.5, 1 - np.tanh(2.0) ** 2)) and w[0] == pytest.approx(max(up, down))
    assert b[0] == pytest.approx(1 - np.tanh(1.5) ** 2, rel=1e-14)
    # a unit whose input cannot move (Δ = 0 or below 1e-9): both slopes are tanh′(c), it moves by 0
    for half in (0.0, 1e-10):
        a, b, w = sector_bounds(np.array([0.7]), np.array([half]))
        assert a[0] == pytest.approx(1 - np.tanh(0.7) ** 2, rel=1e-12) and w[0] == pytest.approx(0.0, abs=1e-9)
        assert b[0] == pytest.approx(1 - np.tanh(0.7) ** 2, rel=1e-9)
    # and at Δ = 2e-9 (above the cut-off) the chord is used: slightly below tanh′(c)
    a, _, _ = sector_bounds(np.array([0.7]), np.array([2e-9]))
    assert a[0] == pytest.approx(1 - np.tanh(0.7) ** 2, rel=1e-6)


def test_actor_weights_are_the_networks_blocks():
    actor = _actor(3)
    W1, b1, W2, b2, u_max = actor_weights(actor)
    x = np.array([[0.3, -1.7], [2.0, 0.5]])
    want = actor.double()(torch.as_tensor(x)).detach().numpy()
    got = u_max * np.tanh(np.tanh(x @ W1.T + b1) @ W2.T + b2)
    np.testing.assert_allclose(got, want, rtol=1e-6)  # W₁ = obs_scale·W rounded in float32
    assert W1.shape == (25, 2) and W2.shape == (1, 25) and u_max == actor.u_max and W1.dtype == np.float64


def test_equilibrium_solves_the_fixed_point_with_an_offset():
    A, B = _plant(1.5)
    actor = linear_actor([3.75, -1.25], bias=0.001)  # μ(0) = u_max tanh(0.001) ≈ 0.1
    x = equilibrium(actor, A, B)
    assert all(p.dtype == torch.float32 for p in actor.parameters())  # the caller's actor is left as it was
    u = actor.double()(torch.as_tensor(x)).detach().numpy()
    np.testing.assert_allclose(A @ x + B @ u, x, atol=1e-12)
    assert np.linalg.norm(x) > 1e-3  # the offset moves it off 0
    # deadbeat K_g: x* = (A + BK_g − I)⁻¹(−B u₀) in the linear limit
    u0 = float(actor.u_max * np.tanh(0.001))
    lin = np.linalg.solve(A + B @ np.array([[3.75, -1.25]]) - np.eye(2), -B[:, 0] * u0)
    np.testing.assert_allclose(x, lin, rtol=1e-3)
    assert np.array_equal(equilibrium(linear_actor([3.75, -1.25]), A, B), np.zeros(2))  # no offset: 0 itself


def test_equilibrium_is_none_when_newton_does_not_converge():
    A, B = _plant(1.5)
    offset = linear_actor([3.75, -1.25], bias=0.01)
    assert equilibrium(offset, A, B, iters=1) is None  # one Newton step does not reach 1e-13
    assert equilibrium(offset, A, B, iters=5) is not None
    # a singular Newton matrix A + BJ − I (J = ∂μ/∂x at the iterate): K with det(A + BK − I) = 0,
    # K₂ = (1 − β + α − bK₁)/b, and an offset so that F ≠ 0 at the start
    K1 = 0.0
    K2 = (1 + 0.5 + 1.5 - 1 - 0.4 * K1) / 0.4
    singular = linear_actor([K1, K2], bias=0.0)
    with torch.no_grad():
        singular.out.bias[0] = 0.0
        singular.hidden.bias[1] = 1.0   # an unused unit's bias: moves nothing, μ(0) stays 0
    assert np.array_equal(equilibrium(singular, A, B), np.zeros(2))  # F = 0 at 0: no solve needed


def test_the_lifted_loop_is_the_network_and_its_region():
    """F z is the next deviation δ⁺ for z = [δ, w₁, w₂] of the network, V₁z and V₂z its
    pre-activation deviations, E₁z and E₂z its activation deviations; d₁ = κ‖W₁ᵢ‖; the sectors
    hold on the region."""
    A, B = _plant(1.5)
    actor = _actor(1, scale=0.3, bias=0.01)
    W1, b1, W2, b2, u_max = actor_weights(actor)
    x_star = equilibrium(actor, A, B)
    v1 = W1 @ x_star + b1
    v2 = W2 @ np.tanh(v1) + b2
    loop = sector_loop(A, B, W1, W2, u_max, v1, v2, kappa=0.5)
    np.testing.assert_allclose(loop.d1, 0.5 * np.linalg.norm(W1, axis=1), rtol=1e-15)
    rng = np.random.default_rng(0)
    for _ in range(50):
        d = rng.normal(size=2)
        d *= 0.5 / np.linalg.norm(d) * rng.uniform()  # ‖δ‖ ≤ κ: |W₁ᵢδ| ≤ κ‖W₁ᵢ‖
        w1 = np.tanh(v1 + W1 @ d) - np.tanh(v1)
        w2 = np.tanh(v2 + W2 @ w1) - np.tanh(v2)
        z = np.concatenate([d, w1, w2])
        x_next = A @ (x_star + d) + B @ (u_max * np.tanh(v2 + W2 @ w1))
        np.testing.assert_allclose(loop.F @ z, x_next - x_star, atol=1e-7)  # x*: of the float64 actor
        np.testing.assert_allclose(loop.V1 @ z, W1 @ d, atol=1e-15)
        np.testing.assert_allclose(loop.V2 @ z, W2 @ w1, atol=1e-15)
        np.testing.assert_allclose(loop.E1 @ z, w1, atol=0)
        np.testing.assert_allclose(loop.E2 @ z, w2, atol=0)
        for V, E, a, b in ((loop.V1, loop.E1, loop.a1, loop.b1), (loop.V2, loop.E2, loop.a2, loop.b2)):
            v, w = V @ z, E @ z
            assert np.all((w - a * v) * (b * v - w) >= -1e-12)  # each unit in its sector
            lam = rng.uniform(size=len(a))
            assert z @ sector_form(V, E, a, b, np.diag(lam)) @ z == pytest.approx(
                np.sum(lam * (w - a * v) * (b * v - w)), rel=1e-9, abs=1e-15)


def test_the_lmi_matrix_bounds_the_decrease_of_v():
    """zᵀM(P, λ)z = V(δ⁺) − ρ²V(δ) + Σλ(sector products) for any z, so a negative M gives the decrease."""
    A, B = _plant(1.5)
    actor = _actor(2, scale=0.2)
    W1, b1, W2, b2, u_max = actor_weights(actor)
    loop = sector_loop(A, B, W1, W2, u_max, b1, W2 @ np.tanh(b1) + b2, kappa=1.0)
    rng = np.random.default_rng(1)
    P = np.array([[2.0, 0.3], [0.3, 1.0]])
    lam1, lam2, rho = rng.uniform(size=25), rng.uniform(size=1), 0.97
    M = lmi_matrix(loop, P, lam1, lam2, rho)
    assert np.allclose(M, M.T)
    for _ in range(20):
        z = rng.normal(size=M.shape[0])
        d, dn = z[:2], loop.F @ z
        s1 = np.sum(lam1 * (loop.E1 @ z - loop.a1 * (loop.V1 @ z)) * (loop.b1 * (loop.V1 @ z) - loop.E1 @ z))
        s2 = np.sum(lam2 * (loop.E2 @ z - loop.a2 * (loop.V2 @ z)) * (loop.b2 * (loop.V2 @ z) - loop.E2 @ z))
        assert z @ M @ z == pytest.approx(dn @ P @ dn - rho ** 2 * d @ P @ d + s1 + s2, rel=1e-9)


def test_the_re_check_wants_a_strictly_negative_lmi_with_margin():
    P = np.eye(2)
    assert lmi_holds(-2 * LMI_MARGIN, P) and lmi_holds(-LMI_MARGIN, P)
    for top in (-0.5 * LMI_MARGIN, 0.0, 1e-12):  # what the solver's ⪯ 0 can return
        assert not lmi_holds(top, P)
    assert not lmi_holds(-1.0, np.diag([1.0, -1e-12])) and not lmi_holds(-1.0, np.diag([1.0, 0.0]))


def _deadbeat_loop():
    """The near-linear deadbeat actor's lifted loop at x* = 0 with κ = 1 (one unit used)."""
    A, B = _plant(1.5)
    actor = linear_actor([3.75, -1.25])
    W1, b1, W2, b2, u_max = actor_weights(actor)
    return sector_loop(A, B, W1, W2, u_max, b1, W2 @ np.tanh(b1) + b2, kappa=1.0), W1


def test_the_re_check_accepts_a_decrease_and_refuses_an_increase():
    """P = diag(1, 2) (the paper's Riccati P) with multipliers found by a grid search certifies the
    deadbeat loop at ρ = 0.99; the LMI is homogeneous, so (sP, sλ) certifies too with a level that
    shrinks E into the region when s is small; ρ = 0.5 is too fast a decrease."""
    loop, W1 = _deadbeat_loop()
    n1 = W1.shape[0]
    P = np.diag([1.0, 2.0])
    lam1 = np.full(n1, 1e-3)  # the unused units' own sectors (w = 0) need a multiplier too
    lam1[0], lam2 = 6300.0, np.array([1e4])
    top, level = recheck(loop, P, lam1, lam2, 0.99)
    assert top == pytest.approx(np.linalg.eigvalsh(lmi_matrix(loop, P, lam1, lam2, 0.99)).max(), rel=1e-12)
    assert top == pytest.approx(-1e-3, rel=1e-6) and level == 1.0
    for s in (1e-2, 1e-3):
        top_s, level_s = recheck(loop, s * P, s * lam1, s * lam2, 0.99)
        assert top_s == pytest.approx(s * top, rel=1e-9)
        # the largest level keeping E inside |W₁₀δ| ≤ d₁₀: d₁₀² / (W₁₀ (sP)⁻¹ W₁₀ᵀ)
        assert level_s == pytest.approx(loop.d1[0] ** 2 / (W1[0] @ np.linalg.inv(s * P) @ W1[0]), rel=1e-12)
        assert level_s < 1
    assert recheck(loop, 1e-4 * P, 1e-4 * lam1, 1e-4 * lam2, 0.99) is not None  # top = −1e-7: the margin itself
    assert recheck(loop, 1e-5 * P, 1e-5 * lam1, 1e-5 * lam2, 0.99) is None      # −1e-8: within the margin
    assert recheck(loop, P, lam1, lam2, 0.5) is None
    assert recheck(loop, P, np.zeros(n1), lam2, 0.99) is None  # the sectors' multipliers are needed
    # negative multipliers count as 0; the re-check symmetrizes P (a skew part changes nothing)
    neg = lam1.copy()
    neg[0] = -1.0
    zero = lam1.copy()
    zero[0] = 0.0
    assert recheck(loop, P, neg, lam2, 0.99) == recheck(loop, P, zero, lam2, 0.99)
    skew = np.array([[0.0, 1e-4], [-1e-4, 0.0]])
    assert recheck(loop, P + skew, lam1, lam2, 0.99) == (top, level)
    # a certificate whose λ₂ is below 1 (the LMI scaled by 1e-5 with the other units' multipliers at
    # 10): λ₂ = 0.1 is used as it is, the re-check's top is M's at λ₂ = 0.1 to rounding
    lam1_s, lam2_s = 1e-5 * np.where(lam1 < 1, 10.0, lam1), np.array([0.1])
    top_s, _ = recheck(loop, 1e-5 * P, lam1_s, lam2_s, 0.99)
    assert top_s == pytest.approx(np.linalg.eigvalsh(lmi_matrix(loop, 1e-5 * P, lam1_s, lam2_s, 0.99)).max(), rel=1e-12)
    assert top_s < -LMI_MARGIN


def test_an_ellipsoid_certifies_only_with_a_ball_about_0_inside_x_div_before_the_tail():
    assert refusal(1.0, 2.0, 0.01, 10, 269, 1e6) is None
    assert refusal(1.0, 2.0, 0.01, 269, 269, 2.02) is None      # k = k_tail, just inside x_div
    assert "no ball about 0" in refusal(0.05, 2.0, 0.05, 10, 269, 1e6)  # inner radius = ‖x*‖
    assert "no ball about 0" in refusal(0.04, 2.0, 0.05, 10, 269, 1e6)
    assert "x_div" in refusal(1.0, 2.0, 0.01, 10, 269, 2.01)    # ‖x*‖ + outer = x_div
    assert "tail" in refusal(1.0, 2.0, 0.01, 270, 269, 1e6)


def test_states_in_and_on_an_ellipsoid():
    rng = np.random.default_rng(0)
    P, c = np.array([[4.0, 1.0], [1.0, 2.0]]), np.array([0.5, -0.2])
    on = in_ellipsoid(c, P, 64, rng, surface=True)
    np.testing.assert_allclose(np.einsum("ij,jk,ik->i", on - c, P, on - c), 1.0, rtol=1e-12)
    u = np.linalg.cholesky(P).T @ (on - c).T  # the unit circle's points the boundary came from
    angles = np.angle(u[0] + 1j * u[1])
    np.testing.assert_allclose(np.diff(np.unwrap(angles)), 2 * np.pi / 64, rtol=1e-9)  # evenly spaced in 2-D
    vol = in_ellipsoid(c, P, 20000, rng, surface=False)
    r2 = np.einsum("ij,jk,ik->i", vol - c, P, vol - c)
    assert r2.max() <= 1 + 1e-12 and np.mean(r2 <= 0.25) == pytest.approx(0.25, abs=0.02)  # uniform: area ∝ r²
    assert np.all(inside(c, P, 1.0, vol)) and np.all(inside(c, P, 1.0 + 1e-9, on))
    assert not np.any(inside(c, P, 0.999, on)) and inside(c, P, 4.0, c + 1.999 * (on - c)).all()
    # in 3-D the boundary comes from Gaussian directions, the volume as U^{1/3}
    P3 = np.diag([1.0, 4.0, 9.0])
    on3 = in_ellipsoid(np.zeros(3), P3, 500, rng, surface=True)
    np.testing.assert_allclose(np.einsum("ij,jk,ik->i", on3, P3, on3), 1.0, rtol=1e-12)
    vol3 = in_ellipsoid(np.zeros(3), P3, 20000, rng, surface=False)
    assert np.mean(np.einsum("ij,jk,ik->i", vol3, P3, vol3) <= 0.25) == pytest.approx(0.125, abs=0.015)


def test_the_small_print_of_the_mathematics():
    """Exact refusal messages; a state exactly on E's boundary is inside; the first boundary state
    in 2-D is x* + L⁻ᵀ[1, 0]; the re-check's division by a zero row's reach raises no warning; a
    zero-width unit's bounds come without a division by zero; multipliers below 0 count as 0 and
    those above are used as they are."""
    import warnings

    assert refusal(0.05, 2.0, 0.05, 10, 269, 1e6) == "E holds no ball about 0 (its inner radius ≤ ‖x*‖)"
    assert refusal(1.0, 2.0, 0.01, 10, 269, 2.01) == "E reaches past x_div = 2.01"
    assert refusal(1.0, 2.0, 0.01, 270, 269, 1e6) == "E does not reach tol before the verdict's tail"
    P = np.array([[4.0, 0.0], [0.0, 1.0]])
    assert inside([1.0, 2.0], P, 1.0, np.array([[1.5, 2.0], [1.0, 3.0], [1.0, 3.0 + 1e-12]])).tolist() == [
        True, True, False]
    assert inside([0, 0], np.eye(2), 25.0, [[3, 4], [3, 5]]).tolist() == [True, False]  # integer states
    first = in_ellipsoid(np.array([1.0, 2.0]), P, 8, np.random.default_rng(0), surface=True)[0]
    np.testing.assert_allclose(first, [1.5, 2.0], rtol=1e-15)
    loop, W1 = _deadbeat_loop()
    n1 = W1.shape[0]
    lam1 = np.full(n1, 1e-3)
    lam1[0] = 6300.0
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        got = recheck(loop, np.diag([1.0, 2.0]), lam1, np.array([1e4]), 0.99)
        with np.errstate(divide="raise", invalid="raise"):
            a, b, w = sector_bounds(np.array([0.3, 0.0]), np.array([0.0, 0.5]))
    assert got is not None and a[0] == pytest.approx(1 - np.tanh(0.3) ** 2) and w[0] == 0.0
    # λ₂ = 0.5 is used as 0.5 (not raised to any floor): the re-check's top is M's at 0.5
    P2 = np.diag([1.0, 2.0])
    for lam2 in (0.5, 3.0):
        M = lmi_matrix(loop, P2, lam1, np.array([lam2]), 0.99)
        got = recheck(loop, P2, lam1, np.array([lam2]), 0.99)
        want = np.linalg.eigvalsh(M).max()
        assert (got is None) == (want > -LMI_MARGIN)
        if got is not None:
            assert got[0] == pytest.approx(want, rel=1e-12)
    tops = [np.linalg.eigvalsh(lmi_matrix(loop, P2, lam1, np.array([v]), 0.99)).max() for v in (0.0, 0.5, 1.0)]
    assert len({round(t, 12) for t in tops}) == 3  # λ₂ matters there, so a floor would show
