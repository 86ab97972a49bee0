"""``ResidualPrior``: a residual learner's env (``algo.residual=aqc``, issue #25): the plant is commanded
u(k) = u_p(k) + π(k), where π is the learner's action, |π| ≤ ``bound``, and u_p is the action of a
prior controller (AQC, :class:`rl_vs_aqc.controllers.aqc.AQCPolicy`, handed in: this layer does not
build controllers) running in the loop unchanged: its gain update (eq:gain_update) and sector rule
(eq:sector_condition) on every step, its level index M2(k) sent to the plant.

The prior learns from its own command: with v = q(u) and u = u_p + π, its residual of the last step
is q_s,p(k−1) = q_s(k−1) + ½(1 + M2(k−1)) π(k−1) = v(k−1) − ½(1 + M2(k−1)) u_p(k−1)
(eq:quantizer_decomp with u_p = 2(1 + M2)⁻¹ K x: q(u) − K x), so x(k) − A_s x(k−1) − B q_s,p(k−1)
= B (K(k−1) − K*) x(k−1) as for AQC alone; with π ≡ 0 it is the env's own q_s, bit for bit (also
where the env applied no command: a diverged plant), and the loop is AQC's.

The prior's recurrent state (K, x(k−1), on(k−1)), π(k−1) and u_p(k−1) are kept here, one row per plant, and
zeroed with the plant at a (partial) reset (the prior starts again from K_0), as TorchRL's
``CatFrames`` keeps its frames. The learner's action spec becomes Bounded(±``bound``); each step's
u_p(k) is written to the output as ``"prior_action"``.
"""

from __future__ import annotations

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torchrl.data import Bounded, Composite, Unbounded
from torchrl.envs import Transform

PRIOR_ACTION = "prior_action"  # u_p(k), the prior's own command, in each step's output
_PI = "residual_prev"          # π(k−1) as applied (clipped), beside the prior's recurrent state


class ResidualPrior(Transform):
    """u = u_p + clip(π, ±bound) with ``prior`` (a policy module with a ``make_tensordict_primer``
    for its recurrent state, reading ``"observation"``, ``"ctrl_on"``, ``"q_s"`` and ``"ack"`` when
    there is one) on the env's plants."""

    def __init__(self, prior: TensorDictModuleBase, bound: float):
        super().__init__(in_keys=[], out_keys=[PRIOR_ACTION])
        self.prior, self.bound = prior, float(bound)
        self._spec = prior.make_tensordict_primer().primers
        self._state: TensorDict | None = None

    def _zero_state(self, like: TensorDictBase) -> TensorDict:
        x = like.get("observation")
        state = self._spec.expand(*like.batch_size, *self._spec.shape).zero().to(x.device)
        zero = torch.zeros_like(like.get("applied"), dtype=x.dtype)
        return state.set(_PI, zero).set(PRIOR_ACTION, zero.clone())

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        zero = self._zero_state(tensordict_reset)
        mask = None if tensordict is None else tensordict.get("_reset", None)
        if self._state is None or mask is None:
            self._state = zero
        else:  # the rows reset start again: the prior from K_0 (its on(k−1) false)
            mask = mask.reshape(-1)
            self._state = TensorDict({k: torch.where(mask.reshape(-1, *[1] * (v.dim() - 1)), zero.get(k), v)
                                      for k, v in self._state.items()}, batch_size=self._state.batch_size)
        tensordict_reset.set(PRIOR_ACTION, torch.zeros_like(self._state.get(PRIOR_ACTION)))
        return tensordict_reset

    def _inv_call(self, tensordict: TensorDictBase) -> TensorDictBase:
        st = self._state
        inp = st.exclude(_PI, PRIOR_ACTION)
        q_s = tensordict.get("q_s") + 0.5 * (1.0 + tensordict.get("m2")) * st.get(_PI)  # eq:quantizer_decomp
        inp.update({"observation": tensordict.get("observation"), "ctrl_on": tensordict.get("ctrl_on"), "q_s": q_s})
        if "ack" in tensordict.keys():
            inp.set("ack", tensordict.get("ack"))
        out = self.prior(inp)
        u_p = out.get("action")
        # a NaN correction is none: the prior's loop goes on (its gain is not poisoned by π(k−1))
        pi = tensordict.get("action").to(u_p.dtype).nan_to_num(0.0).clamp(-self.bound, self.bound)
        tensordict.set("action", u_p + pi)
        for key in ("m2_index_cmd", "m2_violation"):
            if key in out.keys():
                tensordict.set(key, out.get(key))
        self._state = out.select(*self._spec.keys()).set(_PI, pi).set(PRIOR_ACTION, u_p)
        return tensordict

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        next_tensordict.set(PRIOR_ACTION, self._state.get(PRIOR_ACTION))
        return next_tensordict

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        applied = observation_spec["applied"]
        observation_spec[PRIOR_ACTION] = Unbounded(shape=applied.shape, dtype=applied.dtype,
                                                   device=applied.device)
        return observation_spec

    def transform_action_spec(self, action_spec: Composite) -> Composite:
        u = action_spec["action"]
        action_spec = action_spec.clone()
        action_spec["action"] = Bounded(low=-self.bound, high=self.bound, shape=u.shape, dtype=u.dtype,
                                        device=u.device)
        return action_spec
