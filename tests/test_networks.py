"""The paper's actor and critic (SPEC §4)."""

import torch

from rl_vs_aqc.controllers.actor_policy import ActorPolicy
from rl_vs_aqc.controllers.networks import Actor, Critic, policy_at_origin


def test_actor_shapes_and_bound():
    torch.manual_seed(0)
    a = Actor()
    shapes = [tuple(p.shape) for p in a.parameters()]
    assert shapes == [(25, 2), (25,), (1, 25), (1,)]
    assert a.out.weight.abs().max() <= 3e-3 and a.out.bias.abs().max() <= 3e-3
    x = torch.randn(64, 2) * 1e4
    with torch.no_grad():
        a.out.weight.fill_(10.0)
        u = a(x)
    assert u.shape == (64, 1) and u.abs().max() <= 100.0


def test_critic_shapes():
    c = Critic()
    shapes = {n: tuple(p.shape) for n, p in c.named_parameters()}
    assert shapes == {"state1.weight": (50, 2), "state1.bias": (50,), "state2.weight": (25, 50),
                      "state2.bias": (25,), "action1.weight": (25, 1), "action1.bias": (25,),
                      "out.weight": (1, 25), "out.bias": (1,)}
    assert c(torch.randn(7, 2), torch.randn(7, 1)).shape == (7, 1)


def test_local_gain_matches_autograd():
    torch.manual_seed(1)
    a = Actor(last_init=None).double()
    x = torch.randn(5, 2, dtype=torch.float64) * 3
    J = a.local_gain(x)
    for i in range(5):
        ref = torch.autograd.functional.jacobian(a, x[i])
        torch.testing.assert_close(J[i], ref)
    mu0, J0 = policy_at_origin(a)
    torch.testing.assert_close(J0, torch.autograd.functional.jacobian(a, torch.zeros(2, dtype=torch.float64)))
    assert mu0.shape == (1,)


def test_policy_module_casts_and_writes_gain():
    from tensordict import TensorDict
    a = Actor()
    td = TensorDict(observation=torch.randn(4, 2, dtype=torch.float64), batch_size=[4])
    out = ActorPolicy(a)(td)
    assert out["action"].dtype == torch.float64 and out["gain"].shape == (4, 1, 2)
    torch.testing.assert_close(out["action"].float(), a(td["observation"].float()).detach())


def test_compact_form_reproduces_the_actor():
    """eq:actor_compact: with N of eq:actor_matrix, the layers solved in order reproduce μ(x) for
    random x to float precision, and [u; v_q] = N [x; Δ(v_q); 1] holds at the solution."""
    torch.manual_seed(0)
    actor = Actor(2, 1, last_init=None).double()
    N, acts, sizes = actor.compact_form()
    assert acts == ["tanh", "tanh"] and sizes == [25, 1] and N.shape == (1 + 25 + 1, 2 + 25 + 1 + 1)
    x = torch.randn(200, 2, dtype=torch.float64) * 5
    ones = torch.ones(200, 1, dtype=torch.float64)
    z = torch.zeros(200, 26, dtype=torch.float64)
    v1 = torch.cat([x, z, ones], 1) @ N[1:26].T           # v₁ depends on x only
    phi1 = torch.tanh(v1)
    v2 = torch.cat([x, phi1, torch.zeros(200, 1, dtype=torch.float64), ones], 1) @ N[26:].T
    phi_q = torch.cat([phi1, torch.tanh(v2)], 1)
    out = torch.cat([x, phi_q, ones], 1) @ N.T            # [u; v₁; v₂]
    torch.testing.assert_close(out[:, :1], actor(x), rtol=0, atol=1e-12)
    torch.testing.assert_close(out[:, 1:], torch.cat([v1, v2], 1), rtol=0, atol=1e-12)
    # the block structure of eq:actor_matrix: the output row reads φ₂ only, v₁ reads x only
    assert torch.count_nonzero(N[0, :27]) == 0 and torch.count_nonzero(N[1:26, 2:28]) == 0
