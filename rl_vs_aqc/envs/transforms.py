"""Transforms that make the channel and the plant switch: :class:`PacketLoss`, :class:`DynamicsSwitch`;
for learners, :class:`EpisodeConditions` (a training distribution over α2, t_d and p̄, redrawn at
each episode) and :class:`LearnerObservation` (x with the last acknowledgement and applied input).

The first two work through the step's input (the inverse pass, on TorchRL's copy of the tensordict):
they put ``"eta"`` and ``"plant_A"``/``"plant_B"`` there for :class:`QuantizedPlantEnv` to read, and
then record what happened in the step's output (``"ack"``, ``"switched"``).
"""

from __future__ import annotations

import math

import torch
from tensordict import TensorDictBase
from torch import Tensor
from torchrl.data import Binary, Composite, Unbounded
from torchrl.envs import Transform

from rl_vs_aqc.plant import second_order
from rl_vs_aqc.random_streams import stream_keys, uniform

LEARNER_OBS = "learner_obs"  # the learner's observation with train.observe_ack
SWITCH_STEPS = (10, 30)  # the test's range of t_d (SPEC §5): training switches, and keep-best's cells


class PacketLoss(Transform):
    """η(k) ∈ {0, 1} per plant; writes ``"ack"`` = η(k) into the step's output (the TCP-like
    acknowledgement the AQC reads; a DDPG actor does not).

    ``model="bernoulli"``: i.i.d. with P(η = 0) = p̄.
    ``model="gilbert_elliott"``: a two-state Markov chain (good: η = 1, bad: η = 0) with
    P(bad → good) = 1/L for mean burst length L and P(good → bad) = p̄/(L(1 − p̄)), so the
    stationary loss rate is p̄; the initial state is drawn from the stationary law. Needs L ≥ p̄/(1−p̄).

    Draws are counter-based (:mod:`rl_vs_aqc.random_streams`): plant i at step k uses
    ``uniform(key_i, k)`` with ``key_i = stream_keys(seed, stream_index_i)``, so a plant's channel
    is the same alone or in any batch. ``set_seed`` must be called with the run's seed
    (``TransformedEnv.set_seed`` seeds only the base env).
    """

    def __init__(self, p_bar: Tensor, stream_index: Tensor | None = None, *,
                 model: str = "bernoulli", burst_len: float = 4.0, seed: int = 0):
        super().__init__(in_keys=[], out_keys=["ack"])
        if model not in ("bernoulli", "gilbert_elliott"):
            raise ValueError(f"channel model must be 'bernoulli' or 'gilbert_elliott'; got {model!r}")
        self.p_bar = torch.as_tensor(p_bar, dtype=torch.float64).reshape(-1, 1)
        if bool(((self.p_bar < 0) | (self.p_bar >= 1)).any()):
            raise ValueError(f"p_bar must lie in [0, 1); got {self.p_bar.flatten().tolist()}")
        N = self.p_bar.shape[0]
        self.stream_index = (torch.arange(N) if stream_index is None
                             else torch.as_tensor(stream_index, dtype=torch.int64)).reshape(-1, 1).to(self.p_bar.device)
        self.model, self.burst_len = model, float(burst_len)
        if model == "gilbert_elliott":
            if burst_len < 1:
                raise ValueError(f"burst_len must be ≥ 1; got {burst_len}")
            self.p_gb = self.p_bar / ((1 - self.p_bar) * self.burst_len)
            if bool((self.p_gb > 1).any()):
                raise ValueError(f"burst_len={burst_len} is too short for p_bar up to "
                                 f"{float(self.p_bar.max())}: need burst_len ≥ p̄/(1−p̄)")
        self.set_seed(seed)
        self._bad = torch.zeros_like(self.p_bar, dtype=torch.bool)

    def set_seed(self, seed: int) -> None:
        self.seed = int(seed)
        self._keys = stream_keys(self.seed, self.stream_index)

    def restream(self, idx: Tensor, stream_index: Tensor, p_bar: Tensor) -> None:
        """Plants ``idx`` draw from new streams ``stream_index`` with loss bounds ``p_bar`` (a new
        training episode: without a new stream its step counter would replay the last one's draws)."""
        self.stream_index = self.stream_index.clone()
        self.stream_index[idx, 0] = stream_index
        self._keys = stream_keys(self.seed, self.stream_index)
        self.p_bar = self.p_bar.clone()
        self.p_bar[idx, 0] = p_bar.to(self.p_bar.dtype)
        if self.model == "gilbert_elliott":
            self.p_gb = self.p_bar / ((1 - self.p_bar) * self.burst_len)

    def _draw(self, k: Tensor) -> Tensor:
        return uniform(self._keys, 2 * k + 1)  # odd counters for steps, even ones for resets

    def _inv_call(self, tensordict: TensorDictBase) -> TensorDictBase:
        u = self._draw(tensordict.get("k"))
        if self.model == "bernoulli":
            eta = u >= self.p_bar
        else:
            # the state at step k decides η(k); then the chain moves on for step k + 1
            eta = ~self._bad
            self._bad = torch.where(self._bad, u >= 1.0 / self.burst_len, u < self.p_gb)
        tensordict.set("eta", eta)
        return tensordict

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        next_tensordict.set("ack", tensordict.get("eta"))
        return next_tensordict

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        mask = tensordict.get("_reset", None) if tensordict is not None else None
        mask = torch.ones_like(self._bad) if mask is None else mask.reshape(-1, 1)
        if self.model == "gilbert_elliott":
            u0 = uniform(self._keys, 2 * tensordict_reset.get("k"))
            self._bad = torch.where(mask, u0 < self.p_bar, self._bad)
        tensordict_reset.set("ack", torch.ones_like(self._bad))
        return tensordict_reset

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        observation_spec["ack"] = Binary(n=1, shape=(*observation_spec.shape, 1), dtype=torch.bool)
        return observation_spec


class DynamicsSwitch(Transform):
    """σ(k) = nominal for k < t_d, perturbed (A_w, B_w) for k ≥ t_d, per plant.

    Puts the matrices in force into the step's input (``"plant_B"`` only when B_w differs from B)
    and writes ``"switched"`` (k ≥ t_d for the step just taken) into its output.
    """

    def __init__(self, A_w: Tensor, B_w: Tensor, t_d: Tensor, A: Tensor, B: Tensor):
        super().__init__(in_keys=[], out_keys=["switched"])
        self.A, self.B, self.A_w, self.B_w = A, B, A_w, B_w
        self.t_d = torch.as_tensor(t_d, dtype=torch.int64).reshape(-1, 1)
        self._B_switches = not (B_w.shape == B.shape and torch.equal(B_w, B))

    def _inv_call(self, tensordict: TensorDictBase) -> TensorDictBase:
        sw = tensordict.get("k") >= self.t_d
        tensordict.set("switched", sw)
        tensordict.set("plant_A", torch.where(sw[..., None], self.A_w, self.A))
        if self._B_switches:
            tensordict.set("plant_B", torch.where(sw[..., None], self.B_w, self.B))
        return tensordict

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        next_tensordict.set("switched", tensordict.get("switched"))
        return next_tensordict

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        tensordict_reset.set("switched", torch.zeros_like(tensordict_reset.get("k"), dtype=torch.bool))
        return tensordict_reset

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        observation_spec["switched"] = Binary(n=1, shape=(*observation_spec.shape, 1), dtype=torch.bool)
        return observation_spec


class EpisodeConditions(Transform):
    """A training distribution: at each reset of a plant, draw its episode's conditions from
    ``generator`` (the base env's, so a checkpoint of it covers these draws too; ``episodes`` is the
    rest of the state) and set them in the ``switch`` and ``loss`` transforms (placed after this one):

    - ``alpha2=(lo, hi)``: α2 ~ U[lo, hi] and t_d ~ U{t_d_range}; A_w = A(α2, β2, b2) of
      (eq:simulation_system) from step t_d on (``switch``);
    - ``p_bar=(lo, hi)``: p̄ ~ U[lo, hi] and a fresh channel stream (``loss``).

    The drawn values of the current episodes are ``alpha2``, ``t_d`` and ``p_bar`` (per plant), on
    the transforms' device; they are drawn on the generator's (the CPU), whatever that is.
    """

    def __init__(self, generator: torch.Generator, *, alpha2: tuple[float, float] | None = None,
                 plant: tuple[float, float] | None = None, switch: DynamicsSwitch | None = None,
                 p_bar: tuple[float, float] | None = None, loss: PacketLoss | None = None,
                 t_d_range: tuple[int, int] = SWITCH_STEPS):
        super().__init__(in_keys=[], out_keys=[])
        if (alpha2 is None) != (switch is None) or (p_bar is None) != (loss is None):
            raise ValueError("alpha2 needs a switch transform and p_bar a loss transform")
        self.gen, self.alpha2_range, self.p_bar_range = generator, alpha2, p_bar
        self.beta2, self.b2 = plant if plant is not None else (None, None)
        self.switch, self.loss, self.t_d_range = switch, loss, t_d_range
        ref = (switch.t_d if switch is not None else loss.p_bar)[:, 0]  # (N,) on the transforms' device
        self.alpha2 = torch.full_like(ref, math.nan, dtype=torch.float64)
        self.t_d = torch.full_like(ref, -1, dtype=torch.int64)
        self.p_bar = torch.zeros_like(ref, dtype=torch.float64)
        self.episodes = 0  # episodes begun so far: the next channel stream's index

    def _uniform(self, count: int, lo: float, hi: float) -> Tensor:
        return lo + (hi - lo) * torch.rand(count, generator=self.gen, dtype=torch.float64)

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        mask = tensordict.get("_reset", None) if tensordict is not None else None
        mask = torch.ones_like(self.t_d, dtype=torch.bool) if mask is None else mask.reshape(-1)
        idx = mask.nonzero().squeeze(-1)
        if len(idx) == 0:
            return tensordict_reset
        if self.switch is not None:  # drawn on the generator's device (the CPU), then moved
            a2 = self._uniform(len(idx), *self.alpha2_range)
            lo, hi = self.t_d_range
            t_d = torch.randint(lo, hi + 1, (len(idx),), generator=self.gen)
            A_w, _ = second_order(a2, self.beta2, self.b2, dtype=self.switch.A_w.dtype)
            a2, t_d, A_w = (v.to(self.t_d.device) for v in (a2, t_d, A_w))
            sw = self.switch
            sw.A_w, sw.t_d = sw.A_w.clone(), sw.t_d.clone()
            sw.A_w[idx], sw.t_d[idx, 0] = A_w, t_d
            self.alpha2[idx], self.t_d[idx] = a2, t_d
        if self.loss is not None:
            p = self._uniform(len(idx), *self.p_bar_range)
            p, streams = (v.to(self.t_d.device) for v in (p, self.episodes + torch.arange(len(idx))))
            self.loss.restream(idx, streams, p)
            self.p_bar[idx] = p
        self.episodes += len(idx)
        return tensordict_reset


class LearnerObservation(Transform):
    """``"learner_obs"`` = [x(k), η(k−1), (η v)(k−1)]: the state with the last acknowledgement and the
    input the plant last applied, the information the AQC's update uses (eq:gain_update). Without a
    :class:`PacketLoss` before it, every packet arrives (η ≡ 1). At a reset: η = 1 and no input."""

    def __init__(self):
        super().__init__(in_keys=[], out_keys=[LEARNER_OBS])

    @staticmethod
    def _observe(td: TensorDictBase) -> TensorDictBase:
        x = td.get("observation")
        ack = td.get("ack", None)
        ack = torch.ones_like(x[..., :1]) if ack is None else ack.to(x.dtype)
        td.set(LEARNER_OBS, torch.cat([x, ack, td.get("applied").to(x.dtype)], -1))
        return td

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        return self._observe(next_tensordict)

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        return self._observe(tensordict_reset)

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        x = observation_spec["observation"]
        m = observation_spec["applied"].shape[-1]
        observation_spec[LEARNER_OBS] = Unbounded(shape=(*x.shape[:-1], x.shape[-1] + 1 + m), dtype=x.dtype)
        return observation_spec
