"""SAC with memory (``algo.recurrent`` = H, issue #25 item 1's step beyond the history): an LSTM
over the scaled frames D f(k), f(k) = [x(k), η(k−1), (ηv)(k−1)] (TorchRL's ``LSTMModule``; its state
in the env, the collector's batches and the replay buffer; D: :func:`frame_scale`) and SAC's
networks on [D f(k), h(k)] (input scale 1).

The memory is the critics' (as an encoder is the critics' in SAC-AE/DrQ, Yarats et al.): the
critic loss trains it through Q([D f, h], a); the actor reads h detached. The target critics read
the memory's Polyak average (τ = ``train.tau``), run over the same frames. An update samples
sequences of L = ``algo.seq_len`` consecutive steps of one plant's row of a collector batch, from
the state the collection stored at their first step (zero at an episode's start; the LSTM resets
where an episode starts inside them), and takes SAC's losses on the last L − b steps of each
(b = ``algo.burn_in``: the first b only warm the memory up), or on L − b steps from the row's start
when it began less than b steps before them (where the stored state is exact); ⌈batch_size /
(L − b)⌉ sequences, so about ``train.batch_size`` transitions an update, as the memoryless learners.
With the memory and the next memory in hand, the losses are :class:`sac.Update`'s, unchanged.

The policy kept and evaluated is :class:`~rl_vs_aqc.controllers.recurrent.RecurrentActor`: the
memory and u_max·tanh(loc([D f, h])) (its Polyak average with ``algo.average_actor``: the averaged
head on the averaged memory)."""

from __future__ import annotations

import copy

import torch
from tensordict.nn import NormalParamExtractor, TensorDictModule, TensorDictSequential
from torch import Tensor, nn
from torchrl.envs import EnvBase
from torchrl.modules import LSTMModule, ProbabilisticActor, TanhNormal
from torchrl.objectives import SACLoss, SoftUpdate, ValueEstimators

from rl_vs_aqc.config import RunConfig
from rl_vs_aqc.controllers.recurrent import (
    LSTM,
    RecurrentActor,
    frame_scale,
    lstm_cell,
    lstm_params,
    lstm_unroll,
)
from rl_vs_aqc.envs.transforms import LEARNER_OBS
from rl_vs_aqc.training.algorithms import sac
from rl_vs_aqc.training.algorithms.base import Agent, dims, last_init, make_critic
from rl_vs_aqc.training.stacked import Batch, Stream

FRAME_IN, MEMORY_OUT, ACTOR_IN = "frame_in", "memory", "actor_in"  # D f, h, [D f, h]


class _Scale(nn.Module):
    def __init__(self, scale: Tensor):
        super().__init__()
        self.register_buffer("scale", scale)

    def forward(self, x: Tensor) -> Tensor:
        return x * self.scale


class _Join(nn.Module):
    def forward(self, f: Tensor, h: Tensor) -> Tensor:
        return torch.cat([f, h], -1)


def build(cfg: RunConfig, env: EnvBase) -> Agent:
    """One member: the memory (``LSTMModule``, step mode in the collector), SAC's actor and twin
    critics on [D f, h] (``SACLoss`` holds them: the oracle of the heads), and the averages."""
    t, a = cfg.train, cfg.algo
    d, m = dims(cfg, env)
    H = a.recurrent
    scale = frame_scale(d, m, t.obs_scale, cfg.action_bound).to(cfg.device)
    net = sac.GaussianActor(d + H, m, cfg.action_bound, 1.0, last_init(cfg), a.hidden).to(cfg.device)
    head = TensorDictModule(nn.Sequential(net, NormalParamExtractor(scale_mapping=f"biased_softplus_{a.init_scale}")),
                            in_keys=[ACTOR_IN], out_keys=["loc", "scale"])
    actor = ProbabilisticActor(head, in_keys=["loc", "scale"], spec=env.action_spec.clone(),
                               distribution_class=TanhNormal,
                               distribution_kwargs={"low": -cfg.action_bound, "high": cfg.action_bound},
                               return_log_prob=False)
    loss = SACLoss(actor, make_critic(cfg, d + H, m, key=ACTOR_IN, obs_scale=1.0), num_qvalue_nets=2,
                   loss_function="l2",
                   alpha_init=a.alpha_init, target_entropy=-float(m) if a.target_entropy is None else a.target_entropy)
    loss.make_value_estimator(ValueEstimators.TD0, gamma=t.gamma)
    SoftUpdate(loss, tau=t.tau)  # its targets are updated by Update.soft_update, stacked
    encoder = LSTMModule(input_size=d, hidden_size=H, in_key=FRAME_IN, out_key=MEMORY_OUT, device=cfg.device)
    target = _frozen(encoder.lstm)
    policy = TensorDictSequential(TensorDictModule(_Scale(scale), in_keys=[LEARNER_OBS], out_keys=[FRAME_IN]),
                                  encoder, TensorDictModule(_Join(), in_keys=[FRAME_IN, MEMORY_OUT],
                                                            out_keys=[ACTOR_IN]), actor)
    average = _frozen(net) if a.average_actor else None

    def recurrent(lstm: nn.LSTM, trunk: sac.GaussianActor) -> RecurrentActor:
        out = RecurrentActor(d, m, H, obs_scale=t.obs_scale, head=trunk.deterministic()).to(cfg.device)
        out.lstm.load_state_dict(lstm.state_dict())
        return out

    return Agent(policy=policy, loss=loss, actor=lambda: recurrent(encoder.lstm, net), average=average,
                 target_actor=(lambda: recurrent(target, average)) if average is not None else None,
                 encoder=encoder.lstm, target_encoder=target)


def _frozen(module: nn.Module) -> nn.Module:
    """A copy of ``module`` outside the learning (a Polyak average starts equal to it)."""
    out = copy.deepcopy(module)
    for p in out.parameters():
        p.requires_grad_(False)
    return out


class Update(sac.Update):
    """One update of every member: each member's sequences through its memory (and the targets'
    through the memory's average), then :class:`sac.Update`'s losses on the chosen steps, one Adam
    step of actor, critics with the memory, temperature, and ``SoftUpdate(τ)`` of the target critics,
    the memory's average (and the actor's)."""

    def __init__(self, agents: list[Agent], cfg: RunConfig):
        super().__init__(agents, cfg)
        t, a = cfg.train, cfg.algo
        st = self.stacks
        self.opt = self.adam([(st["actor"].tensors(), t.lr_actor),
                              (st["critic"].tensors() + st["encoder"].tensors(), t.lr_critic),
                              (st["log_alpha"].tensors(), a.lr_alpha)])
        self.opts = [self.opt]
        self.follow(("encoder", "t_encoder"))
        self.burn_in = a.burn_in
        frame = self.encoder_params()["w_ih"].shape[-1]
        self.frame_scale = frame_scale(frame, self.m, t.obs_scale, cfg.action_bound).to(st["actor"].flat.device)
        self.obs_scale = 1.0  # the heads read [D f, h]

    def parts(self, agent: Agent) -> dict[str, dict[str, Tensor]]:
        out = super().parts(agent)
        out["encoder"], out["t_encoder"] = lstm_params(agent.encoder), lstm_params(agent.target_encoder)
        return out

    def encoder_params(self, target: bool = False) -> dict[str, Tensor]:
        """The members' stacked memories (their averages with ``target``), :func:`lstm_params`' names."""
        return self.stacks["t_encoder" if target else "encoder"].stacked

    def actor_params(self) -> dict[str, Tensor]:
        """The noise-free actors: the heads' loc rows and the memories (``lstm.`` names)."""
        return {**super().actor_params(), **{LSTM + k: v for k, v in self.encoder_params().items()}}

    def target_params(self) -> dict[str, Tensor] | None:
        """Their Polyak averages: the averaged heads on the averaged memories."""
        head = super().target_params()
        return None if head is None else {**head, **{LSTM + k: v for k, v in self.encoder_params(True).items()}}

    def memories(self, batch: Batch) -> Batch:
        """A batch of sequences → the memoryless batch of their loss steps (S, N, ...), N = the
        sequences × (L − b): ``observation`` [D f, h] (h differentiable), ``next_observation``
        [D f′, h̄′] (the average memory one frame on), ``action``, ``reward``, ``terminated``.

        ``batch``: ``observation``, ``next_observation`` (S, B, L, d), ``action`` (S, B, L, m),
        ``reward``, ``terminated``, ``is_init`` (S, B, L, 1), the stored state ``h0``, ``c0`` (S, B, 1, H)
        before the first step, and ``first`` (S, B): where each sequence's L − b loss steps begin."""
        f, f2, init = batch["observation"], batch["next_observation"], batch["is_init"].squeeze(-1)
        h0, c0 = batch["h0"].squeeze(-2), batch["c0"].squeeze(-2)
        S, B, L, _ = f.shape
        x, x2 = f * self.frame_scale, f2 * self.frame_scale
        hs, _ = lstm_unroll(self.encoder_params(), x, h0, c0, init)
        with torch.no_grad():
            average = self.encoder_params(target=True)
            th, tc = lstm_unroll(average, x, h0, c0, init)  # the average's state after each frame
            h2, _ = lstm_cell(average, x2.reshape(S, B * L, -1), th.reshape(S, B * L, -1), tc.reshape(S, B * L, -1))
        steps = batch["first"].unsqueeze(-1) + torch.arange(L - self.burn_in, device=f.device)  # (S, B, L − b)

        def loss_steps(z: Tensor) -> Tensor:
            picked = z.gather(2, steps.unsqueeze(-1).expand(*steps.shape, z.shape[-1]))
            return picked.reshape(S, -1, z.shape[-1])

        return {"observation": loss_steps(torch.cat([x, hs], -1)),
                "next_observation": loss_steps(torch.cat([x2, h2.view(S, B, L, -1)], -1)),
                **{k: loss_steps(batch[k]) for k in ("action", "reward", "terminated")}}

    def update(self, batch: Batch, i: int, streams: list[Stream]) -> dict[str, Tensor]:
        return super().update(self.memories(batch), i, streams)
