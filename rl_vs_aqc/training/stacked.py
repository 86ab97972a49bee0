"""The parts every learner's update shares, for S ≥ 1 members trained at once (a single seed is
S = 1): parameters stacked along a leading member axis (:class:`Stacked`), Adam with one step count
per member (:class:`StackedAdam`), the TD(0) target (:func:`td0_target`), the twin critics
(:func:`twin_q`) and the base of every algorithm's update (:class:`StackedUpdate`); with
``train.compile`` the losses and Adam's steps run under ``torch.compile`` (:func:`compiled`).

Each member's own TorchRL modules (its loss, its collector's policy) keep their parameter tensors,
which become views of the member's slice: the collector acts, the evaluation judges and a restart
replaces a member with the current weights, and TorchRL's ``DDPGLoss``/``TD3Loss``/``SACLoss`` built
on the same modules are the oracle the updates are tested against (``tests/test_stacked_update.py``).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, Protocol

import torch
from tensordict import TensorDictBase
from torch import Tensor

from rl_vs_aqc.controllers.networks import critic_head, critic_state_path

Batch = dict[str, Tensor]  # "observation", "action", "next_observation", "reward", "terminated": (S, B, ...)


def compiled(fn: Callable, on: bool) -> Callable:
    """``fn`` under ``torch.compile`` (inductor, static shapes) when ``on``, else ``fn`` itself.

    What ``train.compile`` compiles: each update's differentiable losses (AOTAutograd compiles
    their backward with them) and each optimizer's step; the random draws, ``backward()`` and the
    soft update stay eager. The same operations in fused kernels: the same update up to float
    rounding (``tests/test_stacked_update.py``), so a compiled training has its own cache key."""
    return torch.compile(fn, dynamic=False) if on else fn


class Stream(Protocol):
    """A member's own random stream: ``run(fn)`` calls ``fn`` with the global RNG set to it."""

    def run(self, fn: Callable[[], Any]) -> Any: ...


def named(params: TensorDictBase) -> dict[str, Tensor]:
    """A TorchRL loss's parameters by module name: ``("module", "hidden", "weight")`` → ``"hidden.weight"``."""
    out = {}
    for key, val in params.items(include_nested=True, leaves_only=True):
        key = key if isinstance(key, tuple) else (key,)
        out[".".join(key[1:] if key[0] == "module" else key)] = val
    return out


class Stacked:
    """The members' tensors of one group (an actor, the critics, their targets) in one flat leaf
    ``flat`` (S, P), member s's tensors end to end in row s; :attr:`stacked` gives each tensor as a
    (S, ...) view of it (a fresh, differentiable view each time, so a backward fills ``flat.grad``
    and Adam and the soft update are a few operations on one tensor). Each member's own tensors
    become views of its row."""

    def __init__(self, params: list[dict[str, Tensor]], grad: bool):
        first = params[0]
        self.shapes = {k: tuple(v.shape) for k, v in first.items()}
        self.spans, offset = {}, 0
        for k, v in first.items():
            self.spans[k] = (offset, offset + v.numel())
            offset += v.numel()
        self.sizes = [b - a for a, b in self.spans.values()]
        self.flat = torch.cat([torch.stack([p[k].detach().reshape(-1) for p in params]) for k in first], 1)
        self.flat.requires_grad_(grad)
        for s, p in enumerate(params):
            self.point(s, p)

    @property
    def stacked(self) -> dict[str, Tensor]:
        S = self.flat.shape[0]
        return {k: part.view(S, *self.shapes[k])
                for k, part in zip(self.spans, self.flat.split(self.sizes, 1), strict=True)}

    def point(self, s: int, params: dict[str, Tensor]) -> None:
        """Member s's tensors become views of row s (which takes their values first)."""
        with torch.no_grad():
            for k, v in params.items():
                a, b = self.spans[k]
                self.flat[s, a:b] = v.detach().reshape(-1)
                v.data = self.flat.data[s, a:b].view(self.shapes[k])

    def tensors(self) -> list[Tensor]:
        return [self.flat]


class StackedAdam:
    """``torch.optim.Adam`` (betas 0.9, 0.999; eps 1e-8; no weight decay) over stacked tensors, with
    one step count per member, so a member can start afresh (:meth:`reset`) while the others go on:
    m ← lerp(m, g, 1 − β1), v ← β2 v + (1 − β2) g², p ← p − (lr / (1 − β1ᵗ)) · m / (√v / √(1 − β2ᵗ) + ε),
    in torch's order, with t the member's own step (``test_stacked_adam_is_adam_per_member``)."""

    def __init__(self, groups: list[tuple[list[Tensor], float]], members: int,
                 betas: tuple[float, float] = (0.9, 0.999), eps: float = 1e-8, compile: bool = False):
        self.groups = groups
        self.betas, self.eps = betas, eps
        self.steps = torch.zeros(members, dtype=torch.float64)
        self.state = [[(torch.zeros_like(p), torch.zeros_like(p)) for p in ts] for ts, _ in groups]
        self.step = compiled(self.step, compile)

    def zero_grad(self) -> None:
        for ts, _ in self.groups:
            for p in ts:
                p.grad = None

    @torch.no_grad()
    def step(self) -> None:
        b1, b2 = self.betas
        self.steps += 1
        bc1 = 1 - b1 ** self.steps
        bc2_sqrt = (1 - b2 ** self.steps).sqrt()
        for (ts, lr), state in zip(self.groups, self.state, strict=True):
            step_size = lr / bc1
            for p, (m, v) in zip(ts, state, strict=True):
                g, shape = p.grad, (-1,) + (1,) * (p.dim() - 1)
                m.lerp_(g, 1 - b1)
                v.mul_(b2).addcmul_(g, g, value=1 - b2)
                denom = (v.sqrt() / bc2_sqrt.to(p.device, p.dtype).view(shape)).add_(self.eps)
                p.sub_(step_size.to(p.device, p.dtype).view(shape) * (m / denom))

    def reset(self, s: int) -> None:
        """Member s starts afresh: step 0, both moments zero."""
        self.steps[s] = 0
        for state in self.state:
            for m, v in state:
                m[s] = 0
                v[s] = 0

    def tensors(self) -> list[Tensor]:
        """The state a checkpoint holds: the step counts, then every (m, v)."""
        return [self.steps] + [t for state in self.state for mv in state for t in mv]


def td0_target(batch: Batch, gamma: float, q2: Tensor) -> Tensor:
    """TD(0) targets y = r + γ (1 − terminated) q2 (divergence terminates, the horizon truncates)."""
    notdone = (~batch["terminated"]).squeeze(-1).to(q2.dtype)
    return batch["reward"].squeeze(-1) + gamma * notdone * q2


def twin_q(p: dict[str, Tensor], x: Tensor, u: Tensor, u_max: float, obs_scale: float) -> Tensor:
    """Both critics of every member: p (S, 2, ...), x (S, B, n), u (S, B, m) → (S, 2, B)."""
    return twin_head(p, twin_state_path(p, x, obs_scale), u, u_max)


def _twins(p: dict[str, Tensor]) -> dict[str, Tensor]:
    """Twin critics' stacked weights (S, 2, ...) as 2S critics (S·2, ...)."""
    return {k: v.reshape(-1, *v.shape[2:]) for k, v in p.items()}


def _twice(z: Tensor, C: int) -> Tensor:
    """Each member's input (S, ...) for its C critics (S·C, ...)."""
    S = z.shape[0]
    return z.unsqueeze(1).expand(S, C, *z.shape[1:]).reshape(S * C, *z.shape[1:])


def twin_state_path(p: dict[str, Tensor], x: Tensor, obs_scale: float) -> Tensor:
    """Both critics' state paths (:func:`critic_state_path`) → (S·2, B, ·)."""
    return critic_state_path(_twins(p), _twice(x, next(iter(p.values())).shape[1]), obs_scale)


def twin_head(p: dict[str, Tensor], path: Tensor, u: Tensor, u_max: float) -> Tensor:
    """Both critics on their state paths' outputs (:func:`twin_state_path`) → (S, 2, B)."""
    S, C = u.shape[0], next(iter(p.values())).shape[1]
    return critic_head(_twins(p), path, _twice(u, C), u_max).reshape(S, C, -1)


class StackedUpdate:
    """The base of every algorithm's update: its groups of stacked tensors (a group named ``t_…``
    is a target, not trained), its optimizers, the online tensors the targets follow (Polyak,
    ``SoftUpdate``: θ̄ ← (1 − τ) θ̄ + τ θ), a restart in a slot (:meth:`adopt`) and the state a
    checkpoint holds. An algorithm gives :meth:`parts` (a member's tensors by group, from its
    agent), ``optimizers`` and :meth:`update`; ``actor_params``/``target_params`` are the stacked
    noise-free actors (and their Polyak averages) the evaluation runs."""

    def __init__(self, agents: list, compile: bool = False):
        self.compile = compile  # train.compile: the subclass compiles its losses with :meth:`compiled`
        parts = [self.parts(a) for a in agents]
        self.stacks = {name: Stacked([p[name] for p in parts], not name.startswith("t_")) for name in parts[0]}
        self.opts: list[StackedAdam] = []
        self.online: list[Tensor] = []
        self.target: list[Tensor] = []

    def parts(self, agent) -> dict[str, dict[str, Tensor]]:
        raise NotImplementedError

    def compiled(self, fn: Callable) -> Callable:
        """``fn`` under ``torch.compile`` with ``train.compile`` (:func:`compiled`)."""
        return compiled(fn, self.compile)

    def adam(self, groups: list[tuple[list[Tensor], float]]) -> StackedAdam:
        """:class:`StackedAdam` over ``groups`` [(tensors, lr)] for every member, its step compiled
        with ``train.compile``."""
        return StackedAdam(groups, next(iter(self.stacks.values())).flat.shape[0], compile=self.compile)

    def follow(self, *pairs: tuple[str, str]) -> None:
        """The targets: group ``t`` follows group ``o`` for each (o, t) (the same tensors, laid out alike)."""
        for o, t in pairs:
            assert self.stacks[o].spans == self.stacks[t].spans, (o, t)
            self.online.append(self.stacks[o].flat)
            self.target.append(self.stacks[t].flat)

    @torch.no_grad()
    def soft_update(self, tau: float) -> None:
        torch._foreach_lerp_(self.target, self.online, tau)

    def adopt(self, s: int, agent) -> None:
        """Slot s takes ``agent``'s (fresh) tensors and optimizer state: a restart."""
        for name, params in self.parts(agent).items():
            self.stacks[name].point(s, params)
        for opt in self.opts:
            opt.reset(s)

    def actor_params(self) -> dict[str, Tensor]:
        return self.stacks["actor"].stacked

    def target_params(self) -> dict[str, Tensor] | None:
        return self.stacks["t_actor"].stacked if "t_actor" in self.stacks else None

    def update(self, batch: Batch, i: int, streams: list[Stream]) -> dict[str, Tensor]:
        """The i-th update of every member (i counts from 0 over the training, so schedules such as
        TD3's delay survive a resume), member s on ``batch[·][s]``, its random draws on
        ``streams[s]`` → the detached per-member losses (S,) by name."""
        raise NotImplementedError

    # ------------------------------------------------------------ checkpoint
    def _tensors(self) -> dict[str, Tensor]:
        out = {g: st.flat for g, st in self.stacks.items()}
        out.update({f"opt{j}.{i}": t for j, opt in enumerate(self.opts) for i, t in enumerate(opt.tensors())})
        return out

    def state_dict(self) -> dict[str, Tensor]:
        return {k: v.detach().clone() for k, v in self._tensors().items()}

    def load_state_dict(self, state: dict[str, Tensor]) -> None:
        with torch.no_grad():
            for k, v in self._tensors().items():
                v.copy_(state[k])
