"""``algo.recurrent`` (issue #25, the recurrent learner): its configuration, the stacked LSTM
against TorchRL's ``LSTMModule`` in recurrent mode, and the recurrent policy on the evaluation path
against its own LSTM run over the frames the rollout produced."""

import pytest
import torch
from helpers import compose_cfg, compose_raw
from tensordict import TensorDict
from tensordict.nn import TensorDictModuleBase
from torchrl.envs import Compose, TransformedEnv
from torchrl.modules import LSTMModule, set_recurrent_mode
from torchrl.objectives import SoftUpdate

from rl_vs_aqc.config import ConfigError, validate
from rl_vs_aqc.controllers.recurrent import (
    MEMORY,
    RecurrentActor,
    RecurrentPolicy,
    lstm_params,
    lstm_unroll,
    memory_primer,
)
from rl_vs_aqc.envs.transforms import LearnerObservation
from rl_vs_aqc.training.algorithms.base import obs_key
from rl_vs_aqc.training.policy_cache import fingerprint_hash, training_fingerprint
from rl_vs_aqc.training.stacked import named

RECURRENT = ["scenario=rl", "algo=sac", "algo.recurrent=8"]


def test_recurrent_is_in_the_key_only_when_set(tmp_path):
    """A memoryless SAC's fingerprint has none of the recurrent keys (its cached entries keep their
    keys); H > 0 is in it with its sequences, and observes the frame [x, η, ηv]."""
    base, _ = compose_cfg(tmp_path, "scenario=rl", "algo=sac")
    assert not {"recurrent", "seq_len", "burn_in"} & set(training_fingerprint(base)["algo"])
    cfg, _ = compose_cfg(tmp_path, *RECURRENT)
    fp = training_fingerprint(cfg)["algo"]
    assert (fp["recurrent"], fp["seq_len"], fp["burn_in"]) == (8, 16, 4)
    assert cfg.learner_frames == 1 and obs_key(cfg) == "learner_obs"
    other, _ = compose_cfg(tmp_path, *RECURRENT, "algo.seq_len=8")
    assert fingerprint_hash(training_fingerprint(other)) != fingerprint_hash(training_fingerprint(cfg))


@pytest.mark.parametrize("overrides, key", [
    (["algo=ddpg", "algo.recurrent=8"], r"algo\.recurrent.*ddpg has no recurrent form"),
    (["algo=sac", "algo.recurrent=-1"], r"algo\.recurrent"),
    (["algo=sac", "algo.recurrent=8", "algo.seq_len=1"], r"algo\.seq_len"),
    (["algo=sac", "algo.recurrent=8", "algo.burn_in=16"], r"algo\.burn_in"),
    (["algo=sac", "algo.recurrent=8", "algo.history=4"], r"algo\.history"),
    (["algo=sac", "algo.recurrent=8", "algo.residual=aqc"], r"algo\.residual"),
    (["algo=sac", "algo.recurrent=8", "train.episode_len=10"], r"algo\.seq_len.*episode_len"),
])
def test_a_bad_recurrent_setting_names_the_key(overrides, key):
    with pytest.raises(ConfigError, match=key):
        validate(compose_raw("scenario=rl", *overrides))


def test_the_stacked_lstm_is_torchrls_lstm_module_in_recurrent_mode():
    """Two members' weights stacked, sequences with an episode starting inside: each member's
    states equal its own ``LSTMModule`` run in recurrent mode from the same stored state (which
    at ``is_init`` starts afresh from the state stored there: zero, as the primer resets it)."""
    torch.manual_seed(0)
    S, B, L, d, H = 2, 3, 7, 4, 5
    modules = [LSTMModule(input_size=d, hidden_size=H, in_key="x", out_key="h").double() for _ in range(S)]
    p = {k: torch.stack([lstm_params(m.lstm)[k] for m in modules]) for k in lstm_params(modules[0].lstm)}
    x = torch.randn(S, B, L, d, dtype=torch.float64)
    h0, c0 = torch.randn(S, B, H, dtype=torch.float64), torch.randn(S, B, H, dtype=torch.float64)
    is_init = torch.zeros(S, B, L, dtype=torch.bool)
    is_init[0, 1, 3] = is_init[1, 2, 5] = True
    hs, cs = lstm_unroll(p, x, h0, c0, is_init)
    for s, mod in enumerate(modules):
        stored = [(z[s].unsqueeze(1) * (~is_init[s]).unsqueeze(-1)).unsqueeze(2) for z in (h0, c0)]
        td = TensorDict({"x": x[s], "is_init": is_init[s].unsqueeze(-1), "recurrent_state_h": stored[0],
                         "recurrent_state_c": stored[1]}, batch_size=[B, L])
        with set_recurrent_mode(True):
            out = mod(td)
        torch.testing.assert_close(hs[s], out["h"])
        # in recurrent mode the module writes the state it ends each sequence with at its last step
        torch.testing.assert_close(cs[s][:, -1], out["next", "recurrent_state_c"][:, -1, 0])
        torch.testing.assert_close(hs[s][:, -1], out["next", "recurrent_state_h"][:, -1, 0])
    # the reset matters: without it member 0's row 1 goes on from its state before step 3
    assert not torch.allclose(lstm_unroll(p, x, h0, c0)[0][0, 1, 3:], hs[0, 1, 3:])


def test_the_actors_step_is_its_lstm_over_the_sequence():
    """Stepping the actor frame by frame from zero memory (the evaluation's form) gives the actions
    of its ``nn.LSTM`` run over the whole sequence (torch's fused kernel: a second method)."""
    torch.manual_seed(1)
    actor = RecurrentActor(4, 1, units=6, last_init=None).double()
    frames = torch.randn(3, 9, 4, dtype=torch.float64) * 5
    h = c = torch.zeros(3, 6, dtype=torch.float64)
    steps = []
    for t in range(9):
        u, h, c = actor.step(frames[:, t], h, c)
        steps.append(u)
    torch.testing.assert_close(torch.stack(steps, 1), actor(frames))


def test_the_recurrent_policy_carries_its_memory_through_an_env_rollout():
    """On the evaluation env (the primer zeroes the memory at reset and carries the policy's new
    memory into the next step), the rollout's actions are the actor's over the frames the rollout
    saw; with the memory zeroed at every step instead, they differ (the memory is used)."""
    from helpers import paper_setup

    torch.manual_seed(2)
    env, _, _ = paper_setup([1.5, 3.0], 12, [1.0, -1.0], p_bar=0.3, controller="ddpg", seeds=[0, 1])
    env = TransformedEnv(env.base_env, Compose(*[t.clone() for t in env.transform], LearnerObservation(),
                                               memory_primer(6, torch.float64)))
    actor = RecurrentActor(4, 1, units=6, last_init=None, u_max=100.0)
    with torch.no_grad():
        actor.head.out.weight.mul_(30)  # actions of a few units, so the plants stay finite
    td = env.rollout(40, RecurrentPolicy(actor, "learner_obs"))
    frames = td["learner_obs"].float()
    torch.testing.assert_close(td["action"].float(), actor(frames).detach(), atol=1e-5, rtol=1e-5)
    out, _ = actor.lstm(frames * actor.scale)  # h(k) after frame k: what the policy wrote, the env carried
    torch.testing.assert_close(td["next", MEMORY[0]].squeeze(-2).float(), out.detach(), atol=1e-5, rtol=1e-5)
    torch.testing.assert_close(td[MEMORY[0]][:, 1:], td["next", MEMORY[0]][:, :-1])
    assert (td[MEMORY[0]][:, 0] == 0).all()
    memoryless = actor.head(torch.cat([frames * actor.scale, torch.zeros(*frames.shape[:2], 6)], -1))
    assert not torch.allclose(td["action"].float(), memoryless.detach(), atol=1e-3)


# ------------------------------------------------------------------ the update against TorchRL's
SEQ = {"algo.recurrent": 5, "algo.seq_len": 6, "algo.burn_in": 2}


def _sequences(g: torch.Generator, B: int = 8, L: int = 6, d: int = 4, H: int = 5, b: int = 2) -> dict:
    """B random stored sequences of one member, as the loop samples them: frames, actions, rewards,
    terminations, episode starts (one inside, and the first sequence starting one), the state stored
    before the first step (zero where an episode starts) and where the loss steps begin."""
    init = torch.zeros(B, L, 1, dtype=torch.bool)
    init[1, 3] = init[0, 0] = True
    h0, c0 = (torch.randn(B, 1, H, generator=g) * 0.5 * (~init[:, :1]) for _ in range(2))
    return {"observation": torch.randn(B, L, d, generator=g) * 5,
            "next_observation": torch.randn(B, L, d, generator=g) * 5,
            "action": torch.randn(B, L, 1, generator=g) * 30, "reward": torch.rand(B, L, 1, generator=g),
            "terminated": torch.rand(B, L, 1, generator=g) < 0.1, "is_init": init, "h0": h0, "c0": c0,
            "first": torch.randint(0, b + 1, (B,), generator=g)}


class RecurrentOracle:
    """One member by TorchRL's modules: its memory through ``LSTMModule`` in recurrent mode (the
    next memory: the average's LSTMModule over the frames up to each step and the next frame),
    ``SACLoss.qvalue_v2_loss`` on [f, h] and ``actor_loss`` on [f, h] detached, one torch Adam
    (the memory with the critics' rate), ``SoftUpdate`` and the averages' Polyak steps."""

    def __init__(self, agent, cfg):
        t, a = cfg.train, cfg.algo
        self.agent, self.loss, self.tau, self.b = agent, agent.loss, t.tau, a.burn_in
        self.scale = torch.tensor([t.obs_scale, t.obs_scale, 1.0, 1.0 / cfg.action_bound])  # D, by hand
        loss = self.loss
        self.opt = torch.optim.Adam([
            {"params": list(loss.actor_network_params.values(True, True)), "lr": t.lr_actor},
            {"params": list(loss.qvalue_network_params.values(True, True)) + list(agent.encoder.parameters()),
             "lr": t.lr_critic},
            {"params": [loss.log_alpha], "lr": a.lr_alpha}])
        self.target = SoftUpdate(loss, tau=t.tau)
        self.memory = LSTMModule(lstm=agent.encoder, in_key="x", out_key="h")
        self.average = LSTMModule(lstm=agent.target_encoder, in_key="x", out_key="h")

    @staticmethod
    def _run(module, x, init, h0, c0):
        B, L = x.shape[:2]
        # the state stored at each step (B, L, 1, H): read at the first and where an episode starts (zero)
        stored = [torch.cat([z.unsqueeze(1), torch.zeros(B, L - 1, *z.shape[1:])], 1) for z in (h0, c0)]
        td = TensorDict({"x": x, "is_init": init, "recurrent_state_h": stored[0], "recurrent_state_c": stored[1]},
                        batch_size=[B, L])
        with set_recurrent_mode(True):
            return module(td)["h"]

    def step(self, seq: dict) -> None:
        from rl_vs_aqc.training.algorithms.sac_recurrent import ACTOR_IN

        x, x2, init = seq["observation"] * self.scale, seq["next_observation"] * self.scale, seq["is_init"]
        B, L = x.shape[:2]
        hs = self._run(self.memory, x, init, seq["h0"], seq["c0"])
        with torch.no_grad():
            nxt = torch.stack([self._run(self.average, torch.cat([x[:, :t + 1], x2[:, t:t + 1]], 1),
                                         torch.cat([init[:, :t + 1], torch.zeros(B, 1, 1, dtype=torch.bool)], 1),
                                         seq["h0"], seq["c0"])[:, -1] for t in range(L)], 1)
        steps = seq["first"].unsqueeze(-1) + torch.arange(L - self.b)

        def pick(z):
            return z.gather(1, steps.unsqueeze(-1).expand(*steps.shape, z.shape[-1])).reshape(-1, z.shape[-1])

        term = pick(seq["terminated"])
        td = TensorDict({ACTOR_IN: pick(torch.cat([x, hs], -1)), "action": pick(seq["action"]),
                         ("next", ACTOR_IN): pick(torch.cat([x2, nxt], -1)),
                         ("next", "reward"): pick(seq["reward"]), ("next", "terminated"): term,
                         ("next", "done"): term.clone()}, batch_size=[B * (L - self.b)])
        value, _ = self.loss.qvalue_v2_loss(td)
        detached = td.clone()
        detached.set(ACTOR_IN, td[ACTOR_IN].detach())
        actor, meta = self.loss.actor_loss(detached)
        alpha = self.loss._alpha_loss(log_prob=meta["log_prob"]).mean()
        self.opt.zero_grad()
        (value + actor + alpha).backward()
        self.opt.step()
        self.target.step()
        online = {k.rsplit(".", 2)[-2] + "." + k.rsplit(".", 1)[-1]: v
                  for k, v in named(self.loss.actor_network_params).items()}
        with torch.no_grad():
            for k, p in self.agent.average.named_parameters():
                p.lerp_(online[k], self.tau)
            for p, q in zip(self.agent.target_encoder.parameters(), self.agent.encoder.parameters(), strict=True):
                p.lerp_(q, self.tau)


def _member_weights(agent) -> dict[str, torch.Tensor]:
    out = {k: v.detach().clone() for k, v in agent.loss.state_dict().items()
           if "network_params" in k or k == "log_alpha"}
    for name in ("average", "encoder", "target_encoder"):
        out.update({f"{name}.{k}": v.detach().clone() for k, v in getattr(agent, name).named_parameters()})
    return out


def test_each_member_of_the_recurrent_update_equals_its_torchrl_training(tmp_path):
    """Two members, 30 updates on sequences with an episode starting inside one: each member's every
    weight (heads, critics and their targets, memory and its average, temperature, the actor's
    average) equals its training by TorchRL's modules on the same sequences and draws (1e-5); every
    weight moved, and the memory moved through the critics' loss alone."""
    from test_ddpg_training import _design
    from test_stacked_update import Stream

    from rl_vs_aqc.envs.build import make_train_env
    from rl_vs_aqc.training.loop import learner

    cfg, _ = compose_cfg(tmp_path, *RECURRENT, *(f"{k}={v}" for k, v in SEQ.items()))
    env, mod = make_train_env(cfg, _design(cfg)), learner(cfg)
    assert mod.__name__.endswith("sac_recurrent")
    g = torch.Generator().manual_seed(3)
    batches = [[_sequences(g) for _ in range(2)] for _ in range(10)]

    def build(seed):
        torch.manual_seed(seed)
        return mod.build(cfg, env)

    agents = [build(s) for s in (0, 1)]
    initial = [_member_weights(a) for a in agents]
    upd, streams = mod.Update(agents, cfg), [Stream(100 + s) for s in (0, 1)]
    for i in range(30):
        per = batches[i % 10]
        upd.update({k: torch.stack([b[k] for b in per]) for k in per[0]}, i, streams)
    for s in (0, 1):
        oracle, stream = RecurrentOracle(build(s), cfg), Stream(100 + s)
        for i in range(30):
            stream.run(lambda i=i, o=oracle, s=s: o.step({k: v.clone() for k, v in batches[i % 10][s].items()}))
        alone, stacked = _member_weights(oracle.agent), _member_weights(agents[s])
        assert alone.keys() == stacked.keys()
        for k, v in alone.items():
            torch.testing.assert_close(stacked[k], v, atol=1e-5, rtol=0, msg=f"member {s}: {k}")
            assert not torch.equal(v, initial[s][k]), f"member {s}: {k} did not move"


# ------------------------------------------------------------------ collection, evaluation, the CLI
def test_the_buffer_holds_the_memorys_state_before_each_stored_step(tmp_path):
    """One collector batch of a recurrent member (episodes that diverge and restart inside it): each
    stored step's state is its LSTM's after the episode's frames before it (zero at a start), torch's
    ``nn.LSTM`` run over the stored frames being the second method; the episodes do restart."""
    from test_ddpg_training import _design

    from rl_vs_aqc.training.loop import Member, Progress, _collect, _collector

    # the collected half alone (the mirrored half: the next test)
    cfg, _ = compose_cfg(tmp_path, *RECURRENT, "train.mirror=false", "train.n_envs=3", "train.episode_len=40",
                         "train.p_bar=[0,0.3]")
    member = Member(cfg, _design(cfg), Progress())
    _, collector = _collector(cfg, _design(cfg), [member])
    _collect([member], next(iter(collector)))
    stored = member.buffer._storage._storage[: len(member.buffer)]
    frames, init = stored["learner_obs"].view(3, 40, -1), stored["is_init"].view(3, 40)
    h_stored = stored["recurrent_state_h"].view(3, 40, -1)
    assert init[:, 0].all() and init[:, 1:].any()  # every row starts an episode; some restart inside
    lstm = member.agent.encoder
    scale = torch.tensor([cfg.train.obs_scale] * 2 + [1.0, 1.0 / cfg.action_bound])  # D: x, η, ηv
    for row in range(3):
        starts = [*init[row].nonzero().flatten().tolist(), 40]
        for a, b in zip(starts[:-1], starts[1:], strict=True):
            out, _ = lstm(frames[row, a:b].unsqueeze(0) * scale)
            before = torch.cat([torch.zeros(1, lstm.hidden_size), out[0, :-1]])
            torch.testing.assert_close(h_stored[row, a:b], before.detach(), atol=1e-6, rtol=1e-5)


def test_mirrored_transitions_hold_the_memorys_state_over_the_mirrored_frames(tmp_path):
    """With ``train.mirror`` the buffer's second half is the batch reflected through the origin
    ([−x, η, −ηv], −u) with the state the memory would have held over those frames: TorchRL's
    ``LSTMModule`` in recurrent mode (resetting at ``is_init``) run over them is the second method.
    Keeping the collected states, reflecting the states, or storing the state after a frame for the
    one before it each fails it."""
    from test_ddpg_training import _design

    from rl_vs_aqc.training.loop import Member, Progress, _collect, _collector

    cfg, _ = compose_cfg(tmp_path, "scenario=rl", "algo=sac", "algo.recurrent=8", "train.n_envs=3",
                         "train.episode_len=40", "train.p_bar=[0,0.3]")
    member = Member(cfg, _design(cfg), Progress())
    _, collector = _collector(cfg, _design(cfg), [member])
    _collect([member], next(iter(collector)))
    stored = member.buffer._storage._storage[: len(member.buffer)]
    assert len(member.buffer) == 2 * 3 * 40
    first, second = stored[:120], stored[120:]
    sign = torch.tensor([-1.0, -1.0, 1.0, -1.0])
    torch.testing.assert_close(second["learner_obs"], first["learner_obs"] * sign, rtol=0, atol=0)
    torch.testing.assert_close(second["action"], -first["action"], rtol=0, atol=0)
    assert torch.equal(second["is_init"], first["is_init"]) and first["is_init"].view(3, 40)[:, 1:].any()
    lstm = LSTMModule(input_size=4, hidden_size=8, in_key="f", out_key="h", device="cpu")
    lstm.lstm.load_state_dict(member.agent.encoder.state_dict())
    scale = torch.tensor([cfg.train.obs_scale] * 2 + [1.0, 1.0 / cfg.action_bound])
    seq = TensorDict({"f": second["learner_obs"].view(3, 40, 4) * scale, "is_init": second["is_init"].view(3, 40, 1),
                      **{k: torch.zeros(3, 40, 1, 8) for k in MEMORY}}, [3, 40])
    with set_recurrent_mode(True), torch.no_grad():
        out = lstm(seq)
    h_after = out["h"]  # the memory after each mirrored frame
    h_stored = second["recurrent_state_h"].view(3, 40, 8)
    init = second["is_init"].view(3, 40)
    expected = torch.cat([torch.zeros(3, 1, 8), h_after[:, :-1]], 1) * (~init).unsqueeze(-1)
    torch.testing.assert_close(h_stored, expected, atol=1e-6, rtol=1e-5)
    assert (h_stored - first["recurrent_state_h"].view(3, 40, 8)).abs().max() > 1e-3  # not the collected ones


@pytest.mark.slow  # make test stays under 4 minutes; .ci/run runs the slow tests after it
def test_the_members_recurrent_actors_evaluate_in_one_rollout_as_each_alone(tmp_path):
    """The training's evaluation: three members' recurrent actors stacked in one rollout (the policy
    the loop builds from the update's ``actor_params``) give each member's own evaluation (its
    :class:`RecurrentPolicy` alone)."""
    from test_ddpg_training import _design

    from rl_vs_aqc.controllers.actor_policy import stacked_policy
    from rl_vs_aqc.controllers.recurrent import StackedRecurrentPolicy
    from rl_vs_aqc.training.loop import SelectionEvaluator

    cfg, _ = compose_cfg(tmp_path, *RECURRENT, "eval.horizon=60", "train.p_bar=[0,0.3]")
    ev = SelectionEvaluator(cfg, _design(cfg))
    torch.manual_seed(4)
    actors = [RecurrentActor(4, 1, 8, last_init=None) for _ in range(3)]
    lstm = {k: torch.stack([lstm_params(a.lstm)[k].detach() for a in actors]) for k in lstm_params(actors[0].lstm)}
    head = {k: torch.stack([dict(a.head.named_parameters())[k].detach() for a in actors])
            for k, _ in actors[0].head.named_parameters()}
    params = {**head, **{f"lstm.{k}": v for k, v in lstm.items()}}  # as the update's actor_params() holds them
    policy = stacked_policy(params, 100.0, cfg.train.obs_scale, "learner_obs")  # the loop's choice of policy
    assert isinstance(policy, StackedRecurrentPolicy)
    together = ev.many(policy, 3)
    alone = [ev(a) for a in actors]
    assert len({round(e["iae"], 3) for e in alone}) == 3
    for a, b in zip(alone, together, strict=True):
        assert a["n_stable"] == b["n_stable"]
        for k in ("iae", "worst_tail"):
            assert b[k] == pytest.approx(a[k], rel=1e-4)


@pytest.mark.slow  # two processes from the shell
def test_a_recurrent_learner_trains_caches_and_evaluates_from_the_cli(tmp_path):
    """``python train.py … algo.recurrent=8``: the entry trains, is cached and read back as data
    (the memory and the head), evaluates again from the cache to the same records, and its
    certificates say why none applies."""
    import json
    import subprocess
    import sys

    from helpers import ROOT, TINY_TRAIN

    from rl_vs_aqc.training.policy_cache import load_policy

    cache = tmp_path / "cache"
    args = [sys.executable, str(ROOT / "train.py"), *RECURRENT, *TINY_TRAIN, "eval.horizon=40",
            f"policy_cache={cache}", "train.p_bar=[0,0.3]", "certify=true"]
    runs, said = [], []
    for i in range(2):
        out = subprocess.run([*args, f"hydra.run.dir={tmp_path / f'run{i}'}"], capture_output=True, text=True,
                             cwd=tmp_path, timeout=600)
        assert out.returncode == 0, out.stderr[-2000:]
        runs.append(json.loads((tmp_path / f"run{i}" / "metrics.json").read_text()))
        said.append(out.stdout)
    assert "SAC policy (seed 0) trained" in said[0] and "SAC policy (seed 0) loaded" in said[1]
    entry = next(p for p in cache.iterdir() if p.is_dir())
    actor, meta = load_policy(entry)
    assert isinstance(actor, RecurrentActor) and actor.units == 8 and meta["fingerprint"]["algo"]["recurrent"] == 8
    assert [r["iae"] for r in runs[0]["records"]] == [r["iae"] for r in runs[1]["records"]]
    certs = [c for c in runs[0].get("certificates", []) if c.get("controller") == "sac"]
    assert certs and all("memory" in c["reason"] for c in certs)


@pytest.mark.slow  # make test stays under 4 minutes; .ci/run runs the slow tests after it
def test_a_recurrent_training_resumes_exactly(tmp_path):
    """Interrupted after 2 of 4 batches and resumed: the memory, its average, the heads and the
    buffer's stored states come back from the checkpoint, so the kept policy (memory and head) and
    the curve equal the uninterrupted run's."""
    from helpers import TINY_TRAIN
    from test_ddpg_training import _design

    from rl_vs_aqc.training.loop import train

    over = [*RECURRENT, *TINY_TRAIN, "train.alpha2=[1,5]", "train.p_bar=[0,0.3]"]
    cfg, _ = compose_cfg(tmp_path, *over)
    design = _design(cfg)
    full = train(cfg, design, tmp_path / "a", progress_bar=False)[0]
    train(cfg, design, tmp_path / "b", progress_bar=False, stop_after_batches=2)
    resumed, _ = compose_cfg(tmp_path, *over, "train.resume=true")
    (res,) = train(resumed, design, tmp_path / "b", progress_bar=False)
    assert res.resumed_from == 400 and res.updates == full.updates
    assert isinstance(res.actor, RecurrentActor)
    for k, v in full.actor.state_dict().items():
        assert torch.equal(v, res.actor.state_dict()[k]), k
    assert [r["episode_return"] for r in res.curve] == [r["episode_return"] for r in full.curve]
    assert [r.get("eval_target_worst_tail") for r in res.curve] == [r.get("eval_target_worst_tail") for r in full.curve]


def test_sequences_lie_in_one_row_and_cover_each_step_as_its_windows_do():
    """200,000 draws over 5 rows of 40 steps, L = 16, b = 4: every sequence lies in one row; its
    loss steps begin b steps in, or earlier at a row's start (where the stored state is exact); a
    step's share of loss steps is the share of loss windows holding it, counted by hand."""
    from rl_vs_aqc.training.sequences import count, sample_starts

    T, L, b, n = 40, 16, 4, 200_000
    assert count(256, L, b) == 22
    starts, first = sample_starts(5, T, L, b, n, torch.Generator().manual_seed(0))
    assert ((starts // T) == ((starts + L - 1) // T)).all()
    offset = starts % T
    assert ((first == b) | ((offset == 0) & (first < b))).all() and (first < b).any()
    loss = (offset + first).unsqueeze(-1) + torch.arange(L - b)  # each draw's loss steps in its row
    share = torch.bincount(loss.flatten(), minlength=T).double() / (n * (L - b))
    windows = T - (L - b) + 1
    by_hand = torch.tensor([min(p, T - (L - b)) - max(0, p - (L - b) + 1) + 1 for p in range(T)],
                           dtype=torch.float64) / (windows * (L - b))
    torch.testing.assert_close(share, by_hand, atol=2e-3, rtol=0)


def test_a_rows_recurrent_seeds_roll_out_in_one_env_as_each_alone():
    """The grid's evaluation of a row: two seeds' recurrent policies over consecutive blocks of one
    env (``BlockPolicy``) give each block the actions and memory its policy gives alone (to float32
    rounding: the products run over blocks of another size)."""
    from helpers import paper_setup

    from rl_vs_aqc.controllers.actor_policy import BlockPolicy

    def env_of(x0s):
        env, _, _ = paper_setup([1.5] * len(x0s), 12, x0s, p_bar=0.3, controller="ddpg", seeds=list(range(len(x0s))))
        return TransformedEnv(env.base_env, Compose(*[t.clone() for t in env.transform], LearnerObservation(),
                                                    memory_primer(6, torch.float64)))

    torch.manual_seed(5)
    actors = [RecurrentActor(4, 1, units=6, last_init=None) for _ in range(2)]
    for a in actors:
        with torch.no_grad():
            a.head.out.weight.mul_(30)
    x0s = [[1.0, -1.0], [-1.5, 0.5], [2.0, 1.0], [0.5, 0.5]]
    both = env_of(x0s).rollout(25, BlockPolicy([RecurrentPolicy(a, "learner_obs") for a in actors], [2, 2]))
    for i, a in enumerate(actors):
        env = env_of(x0s)
        alone = env.rollout(25, _Rows(RecurrentPolicy(a, "learner_obs"), slice(2 * i, 2 * i + 2)))
        for key in ("action", ("next", MEMORY[0])):
            torch.testing.assert_close(both[key][2 * i:2 * i + 2], alone[key][2 * i:2 * i + 2], rtol=1e-5, atol=1e-5)
    assert not torch.allclose(both["action"][:2], both["action"][2:])


class _Rows(TensorDictModuleBase):
    """A policy acting on the rows ``rows`` of a batch (the others: zero action, their memory kept)."""

    def __init__(self, policy, rows):
        super().__init__()
        self.policy, self.rows = policy, rows
        self.in_keys, self.out_keys = policy.in_keys, policy.out_keys

    def forward(self, td):
        out = self.policy(td.clone())
        td.set("action", torch.zeros_like(out["action"]))
        td["action"][self.rows] = out["action"][self.rows]
        for k in MEMORY:
            td.set(("next", k), out["next", k])
        return td
