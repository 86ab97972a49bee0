"""The logarithmic quantizer, its sector levels and the two level rules (SPEC §2)."""

import math

import pytest
import torch
from hypothesis import example, given, settings
from hypothesis import strategies as st

from rl_vs_aqc.quantizer import (
    choose_level_gain,
    choose_level_trajectory,
    log_quantize,
    quantizer_residual,
    sector_delta,
    sector_levels,
)

F64 = torch.float64


def test_paper_levels():
    L = sector_levels(3.0, 1.3, 10.0, -30)
    assert L.j[0] == 4 and L.j[-1] == -30 and len(L.j) == 35  # 1 + 3·1.3⁴ = 9.568 < 10 < 1 + 3·1.3⁵
    assert float(L.m2[0]) == pytest.approx(1 + 3 * 1.3**4)
    assert float(L.m2[-1]) == pytest.approx(1 + 3 * 1.3**-30)
    assert bool((L.m2[:-1] > L.m2[1:]).all())  # coarsest first
    # μ < 1 reads the same set with μ → 1/μ
    L2 = sector_levels(3.0, 1 / 1.3, 10.0, -30)
    torch.testing.assert_close(L2.m2, L.m2)


def test_values_by_hand():
    # M2 = 4: ρ = 1/4, levels 4^l; q picks the level at or above |u|
    u = torch.tensor([3.0, 0.7, 0.2, 4.0, 1.0, -3.0, 0.0, 17.0], dtype=F64)
    expect = torch.tensor([4.0, 1.0, 0.25, 4.0, 1.0, -4.0, 0.0, 64.0], dtype=F64)
    torch.testing.assert_close(log_quantize(u, 4.0), expect)
    # a = 2 scales the levels: 2·4^l
    torch.testing.assert_close(log_quantize(torch.tensor([3.0], dtype=F64), 4.0, a=2.0),
                               torch.tensor([8.0], dtype=F64))


def test_edge_inputs():
    u = torch.tensor([0.0, -0.0, 5e-324, 1e-300, 1e300, -1e300, math.inf, -math.inf, math.nan], dtype=F64)
    q = log_quantize(u, 2.5)
    assert q[0] == 0 and q[1] == 0
    finite = torch.tensor([2, 3, 4, 5])
    ratio = q[finite] / u[finite]
    assert bool(((ratio >= 1) & (ratio <= 2.5 * (1 + 1e-12))).all())
    assert q[6] == math.inf and q[7] == -math.inf and q[8] == 0


TINY = math.ulp(0.0)  # 5e-324: below 2.2e-308 a float's rounding error is absolute, not relative


@settings(max_examples=300, deadline=None)
@given(u=st.floats(-1e200, 1e200, allow_nan=False), m2=st.floats(1.0001, 50.0))
@example(u=5e-324, m2=2.0)  # hypothesis found: q_s = −5e-324 where ½(M2 − M1)|u| rounds to 0
def test_sector_bounds_property(u, m2):
    """M1 u² ≤ q(u) u ≤ M2 u² (eq:sector_scalar), q odd, |q_s| ≤ ½(M2 − M1)|u| (eq:sector_qs).

    The bound on q_s holds in exact arithmetic; in floating point each of its three operations
    rounds by up to half an ulp, relative for normal numbers and at most TINY / 2 for subnormal
    ones, hence the slack ``(1 + 1e-9)`` and ``+ 2 TINY``."""
    t = torch.tensor([u, -u], dtype=F64)
    q = log_quantize(t, m2)
    assert float(q[0]) == -float(q[1])
    if u != 0:
        r = float(q[0]) / u
        assert 1 - 1e-12 <= r <= m2 * (1 + 1e-12)
        qs = quantizer_residual(q[:1], t[:1], torch.tensor(m2, dtype=F64))
        assert abs(float(qs)) <= 0.5 * (m2 - 1) * abs(u) * (1 + 1e-9) + 2 * TINY


def _brute_gain(K, B, P, R, gamma, L):
    """The first (coarsest) level whose matrix inequality holds, checked by eigenvalues."""
    for i, m2 in enumerate(L.m2.tolist()):
        d = sector_delta(torch.tensor(m2, dtype=F64))
        Delta = d * torch.eye(K.shape[0], dtype=F64)
        M = R - 2 * K.T @ Delta @ B.T @ P @ B @ Delta @ K - gamma * R
        if torch.linalg.eigvalsh(M).min() >= -1e-12:
            return i, False
    return len(L.m2) - 1, True


def _paper_instance():
    """Levels, P = diag(1, 2), B = [0, 0.4]ᵀ and R = I of the paper's design."""
    P = torch.diag(torch.tensor([1.0, 2.0], dtype=F64))
    return sector_levels(3.0, 1.3, 10.0, -30), P, torch.tensor([[0.0], [0.4]], dtype=F64), torch.eye(2, dtype=F64)


def test_gain_rule_is_coarsest_admissible():
    torch.manual_seed(1)
    L, P, B, R = _paper_instance()
    scales = torch.logspace(-2, 3, 200, dtype=F64)[:, None, None]
    Ks = torch.cat([torch.zeros(1, 1, 2, dtype=F64), torch.randn(200, 1, 2, dtype=F64) * scales])
    idx, viol = choose_level_gain(Ks, B, P, R, 0.5, L)
    assert idx[0] == 0 and not viol[0]  # K = 0 → coarsest
    for i in range(len(Ks)):
        j, v = _brute_gain(Ks[i], B, P, R, 0.5, L)
        assert (int(idx[i]), bool(viol[i])) == (j, v)
    assert viol.any() and (~viol).any()


def test_gain_rule_two_inputs():
    torch.manual_seed(2)
    L = sector_levels(3.0, 1.3, 10.0, -30)
    B = torch.randn(3, 2, dtype=F64)
    P = torch.eye(3, dtype=F64) * 2
    R = torch.diag(torch.tensor([1.0, 2.0, 0.5], dtype=F64))
    for _ in range(50):
        K = torch.randn(2, 3, dtype=F64) * 0.3
        idx, viol = choose_level_gain(K, B, P, R, 0.3, L)
        assert (int(idx), bool(viol)) == _brute_gain(K, B, P, R, 0.3, L)


def test_trajectory_rule_is_coarsest_admissible():
    torch.manual_seed(3)
    L, P, B, R = _paper_instance()
    u = torch.randn(300, 1, dtype=F64) * 10
    x = torch.randn(300, 2, dtype=F64)
    u[0] = 0
    x[1] = 0
    idx, viol = choose_level_trajectory(u, x, B, P, R, 0.5, L)
    assert idx[0] == 0 and not viol[0] and viol[1]
    bpb = float(B.T @ P @ B)
    for i in range(2, 300):
        ok = [2 * float(sector_delta(m)) ** 2 * bpb * float(u[i]) ** 2 <= 0.5 * float(x[i] @ x[i])
              for m in L.m2]
        expect = ok.index(True) if any(ok) else len(ok) - 1
        assert int(idx[i]) == expect and bool(viol[i]) == (not any(ok))


def test_level_set_bounds_and_bad_parameters():
    # â = 1, μ = 2, M_φ = 5: 1 + 2¹ = 3 < 5 and 1 + 2² = 5 is not < 5, so j_max = 1 (the bound exactly)
    L = sector_levels(1.0, 2.0, 5.0, -2)
    assert L.j.tolist() == [1, 0, -1, -2] and L.j.dtype == torch.int64
    assert L.m2.tolist() == [3.0, 2.0, 1.5, 1.25]
    assert sector_levels(1.0, 2.0, 5.0, 1).j.tolist() == [1]  # j_min = j_max: one level
    assert sector_levels(0.5, 0.5, 2.0, -1).j.tolist() == [0, 1]  # μ < 1 reads μ → 1/μ, j → −j
    assert sector_levels(0.5, 2.0, 2.0, -1).j.tolist() == [0, -1]
    P, Pm = sector_levels(3.0, 1.3, 10.0, -30), sector_levels(3.0, 1 / 1.3, 10.0, -30)
    assert torch.equal(Pm.j, -P.j)
    assert P.m2.tolist() == [1.0 + 3.0 * 1.3**j for j in range(4, -31, -1)]  # float64 to the last bit
    with pytest.raises(ValueError, match=r"no sector level: j_max=1 < j_min=2"):
        sector_levels(1.0, 2.0, 5.0, 2)
    for a_hat, mu, m_phi in ((0.0, 1.3, 10.0), (3.0, 0.0, 10.0), (3.0, 1.0, 10.0), (3.0, 1.3, 1.0)):
        with pytest.raises(ValueError, match=r"need â > 0, μ > 0, μ ≠ 1, M_φ > 1; got"):
            sector_levels(a_hat, mu, m_phi, -30)


def _levels_at(u: float, m2: float, a: float) -> float:
    """q(|u|) of the definition, by scanning l: φ(l+1) < |u| ≤ φ(l), with the levels
    φ(l) = a·exp(l·log ρ) evaluated in float64 as the quantizer evaluates them."""
    log_rho = torch.log(torch.tensor(1.0 / m2, dtype=F64))

    def phi(l: int) -> float:
        return float(a * torch.exp(torch.tensor(float(l), dtype=F64) * log_rho))

    l = math.floor(math.log(u / a) / float(log_rho)) - 3
    while not phi(l + 1) < u:
        l += 1
    while not u <= phi(l):
        l -= 1
    return phi(l)


def test_quantizer_at_and_beside_its_levels():
    """Inputs exactly on a level φ(l) and one ulp either side, where log rounds either way: q must be
    φ(l) on and just below the level and φ(l − 1) just above it, for a = 1 and a = 100."""
    for m2 in (4.0, 1.3, 1 + 3 * 1.3**-7, 9.568):
        for a in (1.0, 100.0):
            log_rho = torch.log(torch.tensor(1.0 / m2, dtype=F64))
            us = []
            for l in range(-40, 41, 3):
                phi = float(a * torch.exp(torch.tensor(float(l), dtype=F64) * log_rho))
                us += [phi, math.nextafter(phi, 0.0), math.nextafter(phi, math.inf)]
            q = log_quantize(torch.tensor(us, dtype=F64), m2, a=a).tolist()
            assert q == [_levels_at(u, m2, a) for u in us]


def test_level_choice_on_a_boundary_and_in_float32():
    """δ_max exactly a level's δ admits that level (δ ≤ δ_max); float32 inputs with float64 levels
    pick the same levels as float64 inputs (on these 500 draws, none near a boundary at float32's precision)."""
    from rl_vs_aqc.quantizer import _choose

    L = sector_levels(3.0, 1.3, 10.0, -30)
    idx, none = _choose(L.delta[[0, 3, 34]].clone(), L)
    assert idx.tolist() == [0, 3, 34] and not none.any()
    idx, none = _choose(torch.tensor([L.delta[34].item() * 0.999, 2.0], dtype=F64), L)
    assert idx.tolist() == [34, 0] and none.tolist() == [True, False]
    _, P, B, R = _paper_instance()
    torch.manual_seed(7)
    u, x = torch.randn(500, 1, dtype=F64) * 3, torch.randn(500, 2, dtype=F64)
    f32 = [t.to(torch.float32) for t in (u, x, B, P, R)]
    i64, v64 = choose_level_trajectory(u, x, B, P, R, 0.5, L)
    i32, v32 = choose_level_trajectory(*f32, 0.5, L)
    assert torch.equal(i32, i64) and torch.equal(v32, v64) and len(set(i64.tolist())) > 5


def test_gain_rule_batched_two_inputs_and_kept_factors():
    from rl_vs_aqc.quantizer import gain_rule_factors

    torch.manual_seed(8)
    L = sector_levels(3.0, 1.3, 10.0, -30)
    B, P = torch.randn(3, 2, dtype=F64), torch.eye(3, dtype=F64) * 2
    R = torch.diag(torch.tensor([1.0, 2.0, 0.5], dtype=F64))
    K = torch.randn(4, 1, 2, 3, dtype=F64) * torch.logspace(-2, 0.5, 4, dtype=F64)[:, None, None, None]
    idx, viol = choose_level_gain(K, B, P, R, 0.3, L)
    assert idx.shape == (4, 1)
    for i in range(4):
        assert (int(idx[i, 0]), bool(viol[i, 0])) == _brute_gain(K[i, 0], B, P, R, 0.3, L)
    assert len(set(idx.flatten().tolist())) > 1
    # factors the caller keeps are the ones used: those of 4P
    kept = gain_rule_factors(B, 4 * P, R)
    assert not torch.equal(idx, choose_level_gain(K, B, 4 * P, R, 0.3, L)[0])
    assert torch.equal(choose_level_gain(K, B, P, R, 0.3, L, kept)[0], choose_level_gain(K, B, 4 * P, R, 0.3, L)[0])


def test_trajectory_rule_degenerate_and_batched():
    """u_r = 0 at x = 0 admits every level (0 ≤ 0): the coarsest, no violation. A NaN state gives
    the finest level with a violation. A (3, 4) batch equals the flat one."""
    L, P, B, R = _paper_instance()
    u, x = torch.tensor([[0.0], [1.0]], dtype=F64), torch.tensor([[0.0, 0.0], [math.nan, 1.0]], dtype=F64)
    idx, viol = choose_level_trajectory(u, x,
                                        B, P, R, 0.5, L)
    assert idx.tolist() == [0, 34] and viol.tolist() == [False, True]
    torch.manual_seed(9)
    u, x = torch.randn(12, 1, dtype=F64) * 5, torch.randn(12, 2, dtype=F64)
    flat = choose_level_trajectory(u, x, B, P, R, 0.5, L)
    Bb, Pb = B.expand(3, 4, 2, 1), P.expand(3, 4, 2, 2)
    idx, viol = choose_level_trajectory(u.reshape(3, 4, 1), x.reshape(3, 4, 2), Bb, Pb, R, 0.5, L)
    assert torch.equal(idx.flatten(), flat[0]) and torch.equal(viol.flatten(), flat[1])


def test_levels_are_compared_in_the_precision_of_the_bound():
    """A float32 δ_max equal to a level's δ rounded to float32 admits that level, also where the
    rounding went down (float32(δ) < δ in float64)."""
    from rl_vs_aqc.quantizer import _choose

    L = sector_levels(3.0, 1.3, 10.0, -30)
    down = [k for k in range(len(L.m2)) if float(L.delta[k].to(torch.float32)) < float(L.delta[k])]
    assert down
    idx, none = _choose(L.delta[down].to(torch.float32), L)
    assert idx.tolist() == down and not none.any()
