import math

import torch

from rl_vs_aqc.verdicts import rollout_metrics, tail_length


def test_metrics_by_hand():
    H = 10
    # rollout 0 settles at k = 4; rollout 1 stays at 0.5; rollout 2 diverges at k = 3
    n0 = [2.0, 1.0, 0.5, 0.2, 0.05, 0.01, 0.0, 0.0, 0.0, 0.0, 0.0]
    n1 = [0.5] * (H + 1)
    n2 = [1.0, 10.0, 1e3, 2e6] + [2e6] * (H - 3)
    x = torch.tensor([n0, n1, n2], dtype=torch.float64).unsqueeze(-1) * torch.tensor([1.0, 0.0], dtype=torch.float64)
    v = torch.tensor([[1.0, -2.0] + [0.0] * (H - 2)] * 3, dtype=torch.float64).unsqueeze(-1)
    eta = torch.ones(3, H, dtype=torch.bool)
    eta[0, :3] = False
    viol = torch.zeros(3, H, dtype=torch.bool)
    viol[1, 5] = True
    m2 = torch.full((3, H), 4.0, dtype=torch.float64)
    m2[:, 1] = 2.0
    on = torch.ones(3, H, dtype=torch.bool)
    on[:, 0] = False
    div = torch.tensor([[False] * (H + 1), [False] * (H + 1), [False] * 3 + [True] * (H - 2)])
    m = rollout_metrics(x, v, eta, viol, m2, on, div, tol=0.1, x_div=1e6, tail_fraction=0.1)
    assert m["stable"].tolist() == [True, False, False]
    assert m["settling_step"].tolist() == [4, -1, -1]
    assert m["peak_norm"].tolist() == [2.0, 0.5, 2e6]
    assert math.isclose(m["iae"][0].item(), sum(n0))
    assert m["effort"].tolist() == [3.0, 3.0, 3.0]
    assert math.isclose(m["loss_rate"][0].item(), 0.3)
    assert m["sector_violations"].tolist() == [0, 1, 0]
    assert math.isclose(m["mean_level"][0].item(), (2.0 + 4.0 * 8) / 9)
    assert m["diverged_step"].tolist() == [-1, -1, 3]
    assert "peak_after_switch" not in m
    m = rollout_metrics(x, v, eta, viol, m2, on, div, t_d=torch.tensor([2, 0, 1]))
    assert m["peak_after_switch"].tolist() == [0.5, 0.5, 2e6]  # max over k ≥ t_d of the norms above


def test_tail_length():
    assert tail_length(300, 0.1) == 30 and tail_length(5, 0.1) == 1 and tail_length(10, 1.0) == 10


def test_metrics_boundaries_with_the_default_thresholds():
    """The defaults tol = 0.1, x_div = 1e6 and tail 10 % of H = 30 (3 states), at their edges:
    ‖x‖ = tol is inside (stable, not "above" for settling); ‖x‖ = x_div is out even unflagged; a
    spike at k = H − 1 is in the tail; a NaN state is unstable with an infinite peak; a rollout always
    within tol settles at 0; the mean level divides by the steps with the controller on."""
    H = 30
    rows = [
        [0.05] * (H + 1),                              # 0: never above tol
        [1.0] * 20 + [0.1] * (H + 1 - 20),             # 1: settles to exactly tol at k = 20
        [0.01] * (H - 1) + [0.5, 0.01],                # 2: a spike at k = H − 1, inside the 3-state tail
        [1e6] + [0.01] * H,                            # 3: peak exactly x_div, no divergence flag
        [0.01] * 5 + [math.nan] + [0.01] * (H - 5),    # 4: one NaN state
    ]
    x = torch.tensor(rows, dtype=torch.float64).unsqueeze(-1) * torch.tensor([0.0, 1.0], dtype=torch.float64)
    N = len(rows)
    v = torch.zeros(N, H, 1, dtype=torch.float64)
    eta = torch.ones(N, H, dtype=torch.bool)
    on = torch.zeros(N, H, dtype=torch.bool)
    on[0, 7] = True  # one step on: mean level = that step's level
    m2 = torch.full((N, H), 3.0, dtype=torch.float64)
    div = torch.zeros(N, H + 1, dtype=torch.bool)
    m = rollout_metrics(x, v, eta, torch.zeros(N, H, dtype=torch.bool), m2, on, div)
    assert m["stable"].tolist() == [True, True, False, False, False]
    assert m["settling_step"].tolist() == [0, 20, 30, 1, 6]
    assert m["final_norm"].tolist() == [0.05, 0.1, 0.01, 0.01, 0.01]
    assert m["peak_norm"][4] == math.inf and m["peak_norm"][3] == 1e6
    assert m["mean_level"].tolist() == [3.0, 0.0, 0.0, 0.0, 0.0]
