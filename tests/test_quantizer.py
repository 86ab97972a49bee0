"""The logarithmic quantizer, its sector levels and the two level rules (SPEC §2)."""

import math

import pytest
import torch
from hypothesis import given, settings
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


@settings(max_examples=300, deadline=None)
@given(u=st.floats(-1e200, 1e200, allow_nan=False), m2=st.floats(1.0001, 50.0))
def test_sector_bounds_property(u, m2):
    """M1 u² ≤ q(u) u ≤ M2 u² (eq:sector_scalar), q odd, |q_s| ≤ ½(M2 − M1)|u| (eq:sector_qs)."""
    t = torch.tensor([u, -u], dtype=F64)
    q = log_quantize(t, m2)
    assert float(q[0]) == -float(q[1])
    if u != 0:
        r = float(q[0]) / u
        assert 1 - 1e-12 <= r <= m2 * (1 + 1e-12)
        qs = quantizer_residual(q[:1], t[:1], torch.tensor(m2, dtype=F64))
        assert abs(float(qs)) <= 0.5 * (m2 - 1) * abs(u) * (1 + 1e-9)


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
