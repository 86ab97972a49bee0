"""The paper's DDPG networks, every learner's (section "Deep Deterministic Policy Gradient", SPEC §4).

Actor (eq:actor): ``x → 25 (tanh) → m``, output ``u_max · tanh`` (the paper's "softmax" cannot
apply to one output; a bounded output is what |u| < 𝒜_φ = 100 needs). Critic (eq:critic):
state path ``x → 50 (ReLU) → 25``, action path ``u → 25``, summed, ReLU, ``→ 1``.

Inputs are scaled by fixed factors (observations by ``obs_scale``, actions by 1/u_max in the
critic): a preprocessing, not a layer, so the layer shapes stay the paper's.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

PAPER_HIDDEN = 25  # the actor's hidden width (eq:actor); the critic's state path is twice it


class Actor(nn.Module):
    def __init__(self, n: int = 2, m: int = 1, hidden: int = PAPER_HIDDEN, u_max: float = 100.0,
                 obs_scale: float = 0.1, last_init: float = 3e-3):
        super().__init__()
        self.hidden = nn.Linear(n, hidden)
        self.out = nn.Linear(hidden, m)
        self.u_max, self.obs_scale = u_max, obs_scale
        if last_init is not None:
            nn.init.uniform_(self.out.weight, -last_init, last_init)
            nn.init.uniform_(self.out.bias, -last_init, last_init)

    def forward(self, x: Tensor) -> Tensor:
        return self.u_max * torch.tanh(self.out(torch.tanh(self.hidden(x * self.obs_scale))))

    @property
    def dims(self) -> tuple[int, int]:
        """(its input's width, its action's)."""
        return self.hidden.in_features, self.out.out_features

    @torch.no_grad()
    def compact_form(self) -> tuple[Tensor, list[str], list[int]]:
        """N of eq:actor_compact / eq:actor_matrix: [u; v_q] = N [x; φ_q; 1], φ_q = Δ(v_q).

        The output u_max·tanh(·) is read as a second hidden layer (v₂ = W_out φ₁ + b_out, φ₂ = tanh v₂)
        and a linear output layer W₃ = u_max·I, b₃ = 0; the input scaling is folded into
        W₁ = obs_scale·W_hidden. Returns (N, the activation of each hidden layer, their sizes):
        N is (m + n₁ + m) × (n + n₁ + m + 1), rows [u; v₁; v₂], columns [x; φ₁; φ₂; 1]."""
        W1, b1 = self.hidden.weight * self.obs_scale, self.hidden.bias
        W2, b2 = self.out.weight, self.out.bias
        n1, n = W1.shape
        m = W2.shape[0]
        N = torch.zeros(m + n1 + m, n + n1 + m + 1, dtype=W1.dtype)
        N[:m, n + n1:n + n1 + m] = self.u_max * torch.eye(m, dtype=W1.dtype)   # u = W₃ φ₂ + b₃
        N[m:m + n1, :n], N[m:m + n1, -1] = W1, b1                               # v₁ = W₁ x + b₁
        N[m + n1:, n:n + n1], N[m + n1:, -1] = W2, b2                           # v₂ = W₂ φ₁ + b₂
        return N, ["tanh", "tanh"], [n1, m]

    def local_gain(self, x: Tensor) -> Tensor:
        """∂μ/∂x at each x (..., n) → (..., m, n), in closed form:
        ``u_max (1 − tanh²(o)) W₂ diag(1 − h²) W₁ · obs_scale``."""
        return self.action_and_gain(x)[1]

    def action_and_gain(self, x: Tensor) -> tuple[Tensor, Tensor]:
        """μ(x) and ∂μ/∂x from one forward pass."""
        h = torch.tanh(self.hidden(x * self.obs_scale))
        o = torch.tanh(self.out(h))
        inner = (1 - h * h).unsqueeze(-1) * self.hidden.weight  # (..., hidden, n)
        gain = self.u_max * (1 - o * o).unsqueeze(-1) * (self.out.weight @ inner) * self.obs_scale
        return self.u_max * o, gain


class Critic(nn.Module):
    def __init__(self, n: int = 2, m: int = 1, state_hidden: int = 2 * PAPER_HIDDEN, common: int = PAPER_HIDDEN,
                 u_max: float = 100.0, obs_scale: float = 0.1):
        super().__init__()
        self.state1 = nn.Linear(n, state_hidden)
        self.state2 = nn.Linear(state_hidden, common)
        self.action1 = nn.Linear(m, common)
        self.out = nn.Linear(common, 1)
        self.u_max, self.obs_scale = u_max, obs_scale

    def forward(self, x: Tensor, u: Tensor) -> Tensor:
        s = self.state2(torch.relu(self.state1(x * self.obs_scale)))
        return self.out(torch.relu(s + self.action1(u / self.u_max)))


def state_at(n_in: int, n: int, m: int) -> int:
    """Where x(k) starts in an actor's input of ``n_in``: 0 when it observes x alone (n_in = n), else
    in the newest of its frames [x, η, ηv] of width n + 1 + m, the last (``CatFrames`` puts it there)."""
    return 0 if n_in == n else n_in - (n + 1 + m)


def policy_at_origin(actor: Actor, n_state: int | None = None) -> tuple[Tensor, Tensor]:
    """μ(0) (m,) and ∂μ/∂x at 0 (m, n): the learned policy's bias and local gain (compare with K_g).
    An actor that also observes [η(k−1), (ηv)(k−1)] (``n_state`` < its inputs), or k such frames
    (``algo.history``), is read at x = 0 with every packet delivered (η = 1) and no input, its gain
    taken by the current state (the last frame's). A recurrent actor is read at its first step from
    zero memory (its ``at_origin``)."""
    if hasattr(actor, "at_origin"):
        return actor.at_origin(n_state)
    n_in, m = actor.hidden.in_features, actor.out.out_features
    n = n_in if n_state is None else n_state
    x0 = torch.zeros(n_in, dtype=actor.hidden.weight.dtype, device=actor.hidden.weight.device)
    if n < n_in:
        x0[n::n + 1 + m] = 1.0
    at = state_at(n_in, n, m)
    with torch.no_grad():
        return actor(x0), actor.local_gain(x0)[..., at:at + n]


def _linear(x: Tensor, W: Tensor, b: Tensor) -> Tensor:
    """Per member ``x @ Wᵀ + b``: x (S, B, in), W (S, out, in), b (S, out)."""
    return torch.baddbmm(b.unsqueeze(1), x, W.transpose(1, 2))


def actor_forward(p: dict[str, Tensor], x: Tensor, u_max: float, obs_scale: float) -> Tensor:
    """:class:`Actor` with stacked weights."""
    h = torch.tanh(_linear(x * obs_scale, p["hidden.weight"], p["hidden.bias"]))
    return u_max * torch.tanh(_linear(h, p["out.weight"], p["out.bias"]))


def critic_forward(p: dict[str, Tensor], x: Tensor, u: Tensor, u_max: float, obs_scale: float) -> Tensor:
    """:class:`Critic` with stacked weights."""
    return critic_head(p, critic_state_path(p, x, obs_scale), u, u_max)


def critic_state_path(p: dict[str, Tensor], x: Tensor, obs_scale: float) -> Tensor:
    """The critic's state path ``x → 50 (ReLU) → 25`` (stacked weights): an update that evaluates
    Q(x, ·) twice with the same weights computes it once."""
    return _linear(torch.relu(_linear(x * obs_scale, p["state1.weight"], p["state1.bias"])),
                   p["state2.weight"], p["state2.bias"])


def critic_head(p: dict[str, Tensor], s: Tensor, u: Tensor, u_max: float) -> Tensor:
    """The rest of the critic on its state path's output ``s``: the action path, the sum, ReLU, ``→ 1``."""
    a = _linear(u / u_max, p["action1.weight"], p["action1.bias"])
    return _linear(torch.relu(s + a), p["out.weight"], p["out.bias"])
