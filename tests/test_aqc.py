"""AQC and AC behaviour (SPEC §3): the Lyapunov-like gain error never grows, and x → 0."""

import pytest
import torch
from helpers import F64, PAPER_X0, paper_setup

from rl_vs_aqc.design import matched_gain
from rl_vs_aqc.evaluation.rollout import rollout
from rl_vs_aqc.plant import second_order
from rl_vs_aqc.quantizer import log_quantize
from rl_vs_aqc.verdicts import rollout_metrics

T_D = [10, 15, 20, 25, 30]


def _grid(alpha2=2.0):
    t_d = torch.tensor([t for t in T_D for _ in PAPER_X0])
    x0 = torch.tensor([x for _ in T_D for x in PAPER_X0], dtype=F64)
    return torch.full((len(t_d),), alpha2), t_d, x0


@pytest.mark.parametrize("controller", ["aqc", "ac"])
@pytest.mark.parametrize("alpha2", [2.0, 6.0])
def test_gain_error_trace_never_grows(controller, alpha2):
    """tr(K̃ᵀQ⁻¹K̃), K̃ = K − K_g of the plant in force, is non-increasing while that plant holds."""
    a2, t_d, x0 = _grid(alpha2)
    env, pol, d = paper_setup(a2, t_d, x0, controller=controller, horizon=80)
    traj = rollout(env, pol, 80)
    A, B = second_order(1.5, -0.5, 0.4)
    A_w, _ = second_order(alpha2, -0.5, 0.4)
    Kg = matched_gain(A, d.A_s[0], B)
    Kg_w = matched_gain(A_w, d.A_s[0], B)
    K = traj["K"]  # K(k), k = 0..H−1
    ks = torch.arange(K.shape[1])
    for i in range(K.shape[0]):
        td = int(t_d[i])
        # K(k) for k ≤ t_d was updated with data from the nominal plant, afterwards from A_w
        for Kg_i, span in ((Kg, ks[1:td + 1]), (Kg_w, ks[td + 1:])):
            err = (K[i, span] - Kg_i).pow(2).sum((-1, -2))  # Q = 1
            inc = err[1:] - err[:-1]
            assert float(inc.max()) <= 1e-9 * (1 + float(err.max())), (i, float(inc.max()))
    # after the earliest switch, while x is still excited, the gain moves toward the perturbed K_g
    # (it need not reach it; later switches find x ≈ 0 and the gain barely moves)
    at_switch = torch.stack([K[i, int(t_d[i]) + 1] for i in range(K.shape[0])])
    early = t_d == 10
    assert bool(((K[early, -1] - Kg_w).norm(dim=(-1, -2)) < (at_switch[early] - Kg_w).norm(dim=(-1, -2))).all())


@pytest.mark.parametrize("controller", ["aqc", "ac"])
def test_stable_every_switch_time_and_x0(controller):
    a2, t_d, x0 = _grid(2.0)
    env, pol, _ = paper_setup(a2, t_d, x0, controller=controller, horizon=300)
    traj = rollout(env, pol, 300)
    m = rollout_metrics(traj["x"], traj["v"], traj["eta"], traj["sector_violation"], traj["m2"],
                        traj["ctrl_on"], traj["diverged"])
    assert bool(m["stable"].all())
    assert float(traj["x"][:, -1].norm(dim=-1).max()) < 1e-6  # x → 0
    # earlier switches give larger transients after the switch (SPEC §7), on average over x0
    post = [traj["x"][t_d == t][:, t:].norm(dim=-1).amax(1).mean() for t in T_D]
    assert post[0] > post[-1]


def test_quantized_law_by_hand_first_steps():
    """k = 0: off. k = 1: K = 0 → coarsest level, u = 0. k = 2: K from (eq:gain_update). k = 3: the
    update's q_s(2) is the paper's q(u(2)) − K(2) x(2) (the policy reads the env's residual)."""
    env, pol, d = paper_setup([2.0], 10, PAPER_X0[0], horizon=4)
    traj = rollout(env, pol, 4)
    A, B = second_order(1.5, -0.5, 0.4)
    x0 = torch.tensor(PAPER_X0[0], dtype=F64)
    x1 = A @ x0
    x2 = A @ x1
    torch.testing.assert_close(traj["x"][0, 1], x1)
    torch.testing.assert_close(traj["x"][0, 2], x2)
    assert float(traj["m2"][0, 1]) == pytest.approx(1 + 3 * 1.3**4)
    # K(2) = 0 − 1/(1 + x1ᵀPx1) · B⁺ (x2 − A_s x1) x1ᵀ, B⁺ = [0, 1/0.4]
    P = torch.diag(torch.tensor([1.0, 2.0], dtype=F64))
    err = x2 - d.A_s[0] @ x1
    K2 = -(err[1] / 0.4) / (1 + x1 @ P @ x1) * x1
    torch.testing.assert_close(traj["K"][0, 2, 0], K2)
    u2 = float(traj["u"][0, 2])
    m2 = float(traj["m2"][0, 2])
    assert u2 == pytest.approx(2 / (1 + m2) * float(K2 @ x2))
    v2 = float(traj["v"][0, 2])
    assert v2 == pytest.approx(float(log_quantize(torch.tensor(u2, dtype=F64), m2)))
    x3 = A @ x2 + B[:, 0] * v2
    torch.testing.assert_close(traj["x"][0, 3], x3)
    qs2 = v2 - float(K2 @ x2)
    err = x3 - d.A_s[0] @ x2 - B[:, 0] * qs2
    K3 = K2 - (err[1] / 0.4) / (1 + x2 @ P @ x2) * x2
    torch.testing.assert_close(traj["K"][0, 3, 0], K3)
