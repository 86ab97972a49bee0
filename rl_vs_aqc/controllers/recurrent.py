"""A recurrent learner's policy (issue #25, item 1's step beyond the history): an LSTM memory over
the frames f(k) = [x(k), η(k−1), (ηv)(k−1)] and the paper's actor on [f(k), h(k)].

Memory (``algo.recurrent`` = H units): (h(k), c(k)) = LSTM(D f(k), (h(k−1), c(k−1))), zero before
an episode's first frame, with D = diag(obs_scale, …, obs_scale, 1, 1/u_max) the frame's scaling
(x as the memoryless learners scale it, the applied input as the critic scales actions: every
input of order one), in torch's gate order (input, forget, cell, output):
i, f, g, o = W_ih x + b_ih + W_hh h + b_hh; c′ = σ(f) c + σ(i) tanh(g); h′ = σ(o) tanh(c′).
Action: u(k) = μ([D f(k), h(k)]), the paper's :class:`Actor` (eq:actor) on the scaled frame and the
memory (its own input scale 1).

- :class:`RecurrentActor`: the noise-free policy as one module (what is evaluated, kept and cached);
- :class:`RecurrentPolicy`: it as a policy module of the evaluation path; its memory is the env's
  recurrent state under TorchRL's ``LSTMModule`` keys (``recurrent_state_h``, ``recurrent_state_c``,
  (1, H) a plant), read at the root and written into ``"next"`` as ``LSTMModule`` writes it (the
  env's step keeps it, a reset zeroes it: :func:`memory_primer`); :class:`StackedRecurrentPolicy`
  the members' actors at once (the training's evaluations);
- :func:`lstm_unroll`: the LSTM of S members at once with stacked weights, over sequences, resetting
  where an episode starts (the update's form; TorchRL's ``LSTMModule`` in recurrent mode is its
  oracle, ``tests/test_recurrent.py``).
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torch import Tensor, nn
from torchrl.data import Composite, Unbounded
from torchrl.envs import TensorDictPrimer

from rl_vs_aqc.controllers.networks import PAPER_HIDDEN, Actor, actor_forward

MEMORY = ("recurrent_state_h", "recurrent_state_c")  # the env's recurrent state: h(k−1), c(k−1), (1, H)
LSTM = "lstm."  # a stacked recurrent actor's memory tensors beside its head's (StackedRecurrentPolicy)


def frame_scale(frame: int, m: int, obs_scale: float, u_max: float) -> Tensor:
    """D of a frame [x, η, ηv] of width ``frame`` (m inputs): obs_scale for x, 1 for η, 1/u_max for ηv."""
    n = frame - 1 - m
    return torch.tensor([obs_scale] * n + [1.0] + [1.0 / u_max] * m)


class RecurrentActor(nn.Module):
    """``lstm`` (frame → H, one layer, batch first) and ``head``, the paper's actor on [D f, h]
    (input scale 1); ``scale`` (a buffer) is D."""

    def __init__(self, frame: int, m: int, units: int, hidden: int = PAPER_HIDDEN, u_max: float = 100.0,
                 obs_scale: float = 0.1, last_init: float | None = 3e-3, head: Actor | None = None):
        super().__init__()
        self.lstm = nn.LSTM(frame, units, batch_first=True)
        self.head = head if head is not None else Actor(frame + units, m, hidden=hidden, u_max=u_max,
                                                        obs_scale=1.0, last_init=last_init)
        self.register_buffer("scale", frame_scale(frame, m, obs_scale, self.head.u_max))
        self.frame, self.units = frame, units

    @property
    def u_max(self) -> float:
        return self.head.u_max

    def step(self, f: Tensor, h: Tensor, c: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        """One step: frames f (N, frame), memory (N, H) each → u (N, m) and the new memory."""
        p = {k: v.unsqueeze(0) for k, v in lstm_params(self.lstm).items()}
        x = f * self.scale
        h, c = lstm_cell(p, x.unsqueeze(0), h.unsqueeze(0), c.unsqueeze(0))
        h, c = h.squeeze(0), c.squeeze(0)
        return self.head(torch.cat([x, h], -1)), h, c

    @property
    def dims(self) -> tuple[int, int]:
        """(its frame's width, its action's)."""
        return self.frame, self.head.out.out_features

    def at_origin(self, n_state: int | None = None) -> tuple[Tensor, Tensor]:
        """μ and ∂μ/∂x at x = 0 on its first step (zero memory, every packet delivered, no input):
        the bias and local gain of its first action (autograd through the memory and the head)."""
        n = self.frame - 1 - self.dims[1] if n_state is None else n_state
        w = self.head.hidden.weight
        f = torch.zeros(1, self.frame, dtype=w.dtype, device=w.device)
        f[0, n] = 1.0
        zero = torch.zeros(1, self.units, dtype=w.dtype, device=w.device)
        x = torch.zeros(1, n, dtype=w.dtype, device=w.device, requires_grad=True)
        with torch.enable_grad():
            u = self.step(torch.cat([x, f[:, n:]], -1), zero, zero)[0]
            gain = torch.stack([torch.autograd.grad(u[0, i], x, retain_graph=True)[0][0] for i in range(u.shape[1])])
        return u[0].detach(), gain.detach()

    def forward(self, frames: Tensor) -> Tensor:
        """Actions along whole episodes from their start: frames (N, T, frame) → (N, T, m)."""
        x = frames * self.scale
        out, _ = self.lstm(x)
        return self.head(torch.cat([x, out], -1))


def lstm_params(lstm: nn.LSTM) -> dict[str, Tensor]:
    """A one-layer ``nn.LSTM``'s tensors by the names :func:`lstm_cell` reads."""
    return {"w_ih": lstm.weight_ih_l0, "w_hh": lstm.weight_hh_l0, "b_ih": lstm.bias_ih_l0, "b_hh": lstm.bias_hh_l0}


def lstm_cell(p: dict[str, Tensor], x: Tensor, h: Tensor, c: Tensor) -> tuple[Tensor, Tensor]:
    """One LSTM step of S members: x (S, N, d), h and c (S, N, H), weights (S, 4H, ·) → (h′, c′)."""
    gates = torch.baddbmm((p["b_ih"] + p["b_hh"]).unsqueeze(1), x, p["w_ih"].transpose(1, 2))
    return _gates(gates.baddbmm(h, p["w_hh"].transpose(1, 2)), c)


def _gates(gates: Tensor, c: Tensor) -> tuple[Tensor, Tensor]:
    i, f, g, o = gates.chunk(4, -1)
    c = torch.sigmoid(f) * c + torch.sigmoid(i) * torch.tanh(g)
    return torch.sigmoid(o) * torch.tanh(c), c


def lstm_unroll(p: dict[str, Tensor], x: Tensor, h0: Tensor, c0: Tensor, is_init: Tensor | None = None
                ) -> tuple[Tensor, Tensor]:
    """The LSTM of S members along sequences: x (S, B, L, d) from the states (h0, c0) (S, B, H) →
    every step's (h, c) (S, B, L, H) each; where ``is_init`` (S, B, L) is true an episode starts and
    the state before it is zero (as ``LSTMModule`` resets at ``is_init``)."""
    S, B, L, _ = x.shape
    proj = torch.baddbmm((p["b_ih"] + p["b_hh"]).unsqueeze(1), x.reshape(S, B * L, -1),
                         p["w_ih"].transpose(1, 2)).view(S, B, L, -1)
    h, c, hs, cs = h0, c0, [], []
    keep = None if is_init is None else (~is_init).unsqueeze(-1).to(x.dtype)
    for t in range(L):
        if keep is not None:
            h, c = h * keep[:, :, t], c * keep[:, :, t]
        h, c = _gates(proj[:, :, t].baddbmm(h, p["w_hh"].transpose(1, 2)), c)
        hs.append(h)
        cs.append(c)
    return torch.stack(hs, 2), torch.stack(cs, 2)


@torch.no_grad()
def memory_before(lstm: nn.LSTM, f: Tensor, is_init: Tensor, scale: Tensor) -> tuple[Tensor, Tensor]:
    """The memory's state before each frame of B rows that each begin an episode, as the collection's
    ``LSTMModule`` holds it: f (B, L, frame), ``is_init`` (B, L) → (h, c) (B, L, H), zero where an
    episode starts, elsewhere the LSTM's after the episode's frames before it (on D f, D = ``scale``)."""
    if not bool(is_init[:, 0].all()):
        raise ValueError("memory_before: each row must begin an episode (is_init at its first step)")
    p = {k: v.unsqueeze(0) for k, v in lstm_params(lstm).items()}
    x = (f.to(p["w_ih"].dtype) * scale.to(f.device, p["w_ih"].dtype)).unsqueeze(0)
    zero = x.new_zeros(1, x.shape[1], lstm.hidden_size)
    hs, cs = lstm_unroll(p, x, zero, zero, is_init.unsqueeze(0))
    keep = (~is_init).unsqueeze(-1).to(x.dtype)
    h, c = (torch.cat([zero.unsqueeze(2), z[:, :, :-1]], 2)[0] * keep for z in (hs, cs))
    return h, c


def memory_primer(units: int, dtype: torch.dtype = torch.float32) -> TensorDictPrimer:
    """The env's recurrent state of a recurrent learner (:data:`MEMORY`, (1, H) a plant, as
    ``LSTMModule.make_tensordict_primer`` makes it), zero at every reset."""
    spec = Composite({k: Unbounded(shape=(1, units), dtype=dtype) for k in MEMORY})
    return TensorDictPrimer(spec, default_value=0.0, expand_specs=True)


class RecurrentPolicy(TensorDictModuleBase):
    """A frozen :class:`RecurrentActor` as a policy module: reads ``key`` (the frame) and the memory,
    writes ``"action"`` and the new memory into ``"next"`` (in the actor's float32, like
    :class:`~rl_vs_aqc.controllers.actor_policy.ActorPolicy`)."""

    def __init__(self, actor: RecurrentActor, key: str):
        super().__init__()
        self.actor, self.key = actor.eval(), key
        self.in_keys = [key, *MEMORY]
        self.out_keys = ["action", *(("next", k) for k in MEMORY)]

    @torch.no_grad()
    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        obs = tensordict.get(self.key)
        dtype = self.actor.head.hidden.weight.dtype
        h, c = (tensordict.get(k).squeeze(-2).to(dtype) for k in MEMORY)
        u, h, c = self.actor.step(obs.to(dtype), h, c)
        return _write(tensordict, u.to(obs.dtype), h, c)


def _write(tensordict: TensorDictBase, u: Tensor, h: Tensor, c: Tensor) -> TensorDictBase:
    tensordict.set("action", u)
    for k, v in zip(MEMORY, (h, c), strict=True):
        tensordict.set(("next", k), v.unsqueeze(-2).to(tensordict.get(k).dtype))
    return tensordict


class StackedRecurrentPolicy(TensorDictModuleBase):
    """S members' recurrent actors as one frozen policy over member-major plants (member s acts on
    plants s·k … (s+1)·k − 1), from stacked weights (S, ·): the head's (the paper's actor's, as
    :func:`~rl_vs_aqc.controllers.networks.actor_forward` reads them) and the memory's, named
    ``lstm.`` + :func:`lstm_params`' names; the frames scaled by D (:func:`frame_scale`)."""

    def __init__(self, params: dict[str, Tensor], u_max: float, obs_scale: float, key: str):
        super().__init__()
        self.lstm = {k.removeprefix(LSTM): v.detach() for k, v in params.items() if k.startswith(LSTM)}
        self.head = {k: v.detach() for k, v in params.items() if not k.startswith(LSTM)}
        frame, m = self.lstm["w_ih"].shape[-1], self.head["out.weight"].shape[1]
        self.u_max, self.scale, self.key = u_max, frame_scale(frame, m, obs_scale, u_max), key
        self.in_keys = [key, *MEMORY]
        self.out_keys = ["action", *(("next", k) for k in MEMORY)]

    @torch.no_grad()
    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        obs = tensordict.get(self.key)
        S, N = self.head["out.weight"].shape[0], obs.shape[0]
        dtype = self.head["out.weight"].dtype
        x = obs.to(dtype).reshape(S, N // S, -1) * self.scale.to(obs.device, dtype)
        h, c = (tensordict.get(k).to(dtype).reshape(S, N // S, -1) for k in MEMORY)
        h, c = lstm_cell(self.lstm, x, h, c)
        u = actor_forward(self.head, torch.cat([x, h], -1), self.u_max, 1.0)
        return _write(tensordict, u.reshape(N, -1).to(obs.dtype), h.reshape(N, -1), c.reshape(N, -1))
