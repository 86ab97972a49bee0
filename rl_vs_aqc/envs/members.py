"""S members' training envs stepped as one: the members' plants in one batch of S·n, so a step of
every member is one TorchRL step, not S (issue #24, item 8).

Each member keeps its own training env of n plants (``make_train_env``): its generator draws its
plants' initial states (:class:`MemberStarts`) and its episode conditions, its condition transforms
(switch, loss) keep their state (:class:`MemberConditions`), in the order and on the counts its own
env would, so member s's data are those of its env stepped alone. Only what is row-wise per plant
is batched: the plants' arithmetic, the learner's observation (the ack frame, ``CatFrames``'s
history, a recurrent learner's memory) and a residual learner's prior controller: :func:`members_env`.
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from torch import Tensor
from torchrl.data import Composite
from torchrl.envs import CatFrames, Compose, InitTracker, StepCounter, TensorDictPrimer, Transform, TransformedEnv

from rl_vs_aqc.config import RunConfig
from rl_vs_aqc.design import AQCDesign
from rl_vs_aqc.envs.build import Prior, episode_transforms, learner_observation, residual, training_plants
from rl_vs_aqc.envs.residual import ResidualPrior
from rl_vs_aqc.envs.transforms import LearnerObservation

# deterministic, their state one row per plant: the members' envs end with them, batched over the members
# (TensorDictPrimer: a recurrent learner's memory, zero at a reset)
ROW_WISE = (LearnerObservation, CatFrames, TensorDictPrimer, ResidualPrior)


def _own(env: TransformedEnv) -> list[Transform]:
    """A member env's transforms other than its episodes' (its step count and start flag)."""
    return [t for t in env.transform if not isinstance(t, (StepCounter, InitTracker))]


def _conditions(env: TransformedEnv) -> list[Transform]:
    """A member env's transforms that draw or keep its own conditions (the switch, the loss with its
    channel streams, the episode draws): its own but the row-wise ones (``ROW_WISE``)."""
    return [t for t in _own(env) if not isinstance(t, ROW_WISE)]


def _mask(td: TensorDictBase | None, N: int, device) -> Tensor:
    mask = None if td is None else td.get("_reset", None)
    return torch.ones(N, dtype=torch.bool, device=device) if mask is None else mask.reshape(-1)


class MemberStarts(Transform):
    """Before each reset, member s's plants being reset take the initial states its own env draws
    for them (its generator, as many as it resets), written into the batched plants' ``x0``."""

    def __init__(self, envs: list[TransformedEnv], x0: Tensor):
        super().__init__(in_keys=[], out_keys=[])
        self.envs, self.x0, self.n = envs, x0, envs[0].batch_size[0]

    def _reset_env_preprocess(self, tensordict: TensorDictBase | None) -> TensorDictBase | None:
        mask, n = _mask(tensordict, self.x0.shape[0], self.x0.device), self.n
        for s, env in enumerate(self.envs):
            idx = mask[s * n:(s + 1) * n].nonzero().squeeze(-1)
            if len(idx):
                self.x0[s * n + idx] = env.base_env._draw_x0(len(idx))
        return tensordict


class MemberConditions(Transform):
    """Each member's condition transforms on its own n plants of the batch (a member's episode
    draws, switch and loss keep their own state: their draws are its own)."""

    def __init__(self, envs: list[TransformedEnv]):
        super().__init__(in_keys=[], out_keys=[])
        self.members = [_conditions(e) for e in envs]
        self.n = envs[0].batch_size[0]

    def _parts(self, *tds: TensorDictBase | None) -> list:
        split = [td.split(self.n) if td is not None else [None] * len(self.members) for td in tds]
        return list(zip(self.members, *split, strict=True))

    def _inverse(self, method: str, tensordict: TensorDictBase) -> TensorDictBase:
        """Each member's transforms' ``method`` (an inverse: last transform first) on its plants."""
        out = []
        for ts, td in self._parts(tensordict):
            for t in reversed(ts):
                td = getattr(t, method)(td)
            out.append(td)
        return torch.cat(out)

    def _forward(self, method: str, tensordict: TensorDictBase, other: TensorDictBase) -> TensorDictBase:
        """Each member's transforms' ``method`` (first transform first) on its plants of ``other``."""
        out = []
        for ts, td, nxt in self._parts(tensordict, other):
            for t in ts:
                nxt = getattr(t, method)(td, nxt)
            out.append(nxt)
        return torch.cat(out)

    def _reset_env_preprocess(self, tensordict: TensorDictBase | None) -> TensorDictBase | None:
        return None if tensordict is None else self._inverse("_reset_env_preprocess", tensordict)

    def _inv_call(self, tensordict: TensorDictBase) -> TensorDictBase:
        return self._inverse("_inv_call", tensordict)

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        return self._forward("_step", tensordict, next_tensordict)

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        return self._forward("_reset", tensordict, tensordict_reset)

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        for t in self.members[0]:
            observation_spec = t.transform_observation_spec(observation_spec)
        return observation_spec

    def transform_action_spec(self, action_spec: Composite) -> Composite:
        for t in self.members[0]:
            action_spec = t.transform_action_spec(action_spec)
        return action_spec


class MembersEnv(TransformedEnv):
    """The S members' plants as one env of S·n (member s: rows s·n … (s+1)·n − 1)."""

    def adopt(self, s: int, env: TransformedEnv) -> None:
        """Slot s's plants now belong to ``env`` (a member's fresh attempt)."""
        for t in self.transform:
            if isinstance(t, MemberStarts):
                t.envs[s] = env
            elif isinstance(t, MemberConditions):
                t.members[s] = _conditions(env)


def members_env(cfg: RunConfig, design: AQCDesign, envs: list[TransformedEnv],
                prior: Prior | None = None) -> MembersEnv:
    """The members' training envs ``envs`` (each of ``train.n_envs`` plants) stepped as one. Each
    member's env ends with the row-wise transforms (the learner's observation, a residual learner's
    prior ``prior(B)``, as in :func:`make_train_env`); they act once on all S·n plants, in the same
    place: after the members' own conditions on a step, before them on the action."""
    N = sum(e.batch_size[0] for e in envs)
    plants = training_plants(cfg, design, N, x0=torch.zeros(N, envs[0].base_env._x.shape[-1], device=cfg.device))
    rows = [*learner_observation(cfg), *residual(cfg, prior, plants.B)]
    own = _own(envs[0])
    if [type(t) for t in own[len(own) - len(rows):]] != [type(t) for t in rows]:
        raise ValueError(f"a member's env must end with its row-wise transforms {[type(t).__name__ for t in rows]}; "
                         f"its transforms are {[type(t).__name__ for t in own]}")
    conditions = [MemberConditions(envs)] if _conditions(envs[0]) else []
    return MembersEnv(plants, Compose(MemberStarts(envs, plants.x0), *conditions, *rows, *episode_transforms(cfg)))
