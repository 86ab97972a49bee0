"""Each learner's one update, for S stacked members, against TorchRL's own losses (the oracle):
``DDPGLoss``, ``TD3Loss`` and ``SACLoss`` with torch's Adam and ``SoftUpdate``, as torchrl's sota
implementations run them, one member at a time."""

import pytest
import torch
from helpers import compose_cfg, stacked_batch, transition_batch
from tensordict import TensorDict
from test_ddpg_training import _design
from torchrl.objectives import SoftUpdate

from rl_vs_aqc.envs.build import make_train_env
from rl_vs_aqc.training.loop import ATTEMPT_STRIDE, learner
from rl_vs_aqc.training.stacked import StackedAdam, named

SEEDS = (0, 1, 2)
UPDATES, RESTART, RESTARTED = 500, 250, 1  # member 1 restarts at update 250: fresh networks, fresh Adam


class Stream:
    """A member's own random stream, as the loop's Member keeps it."""

    def __init__(self, seed: int):
        self.rng = torch.Generator().manual_seed(seed).get_state()

    def run(self, fn):
        torch.set_rng_state(self.rng)
        try:
            return fn()
        finally:
            self.rng = torch.get_rng_state()


class Oracle:
    """One member trained by TorchRL's loss: DDPG's both losses in one backward; TD3's critics
    every update and its actor and targets every ``policy_delay``; SAC's three losses in one
    backward, one Adam, the actor's Polyak average after each update."""

    def __init__(self, algo: str, agent, cfg):
        t, self.algo, self.agent, self.loss = cfg.train, algo, agent, agent.loss
        loss = self.loss
        critic = loss.value_network_params if algo == "ddpg" else loss.qvalue_network_params
        if algo == "sac":
            actor = list(loss.actor_network_params.values(True, True))
            self.opts = [torch.optim.Adam([{"params": actor, "lr": t.lr_actor},
                                           {"params": list(critic.values(True, True)), "lr": t.lr_critic},
                                           {"params": [loss.log_alpha], "lr": cfg.algo.lr_alpha}])]
        else:
            self.opts = [torch.optim.Adam(list(loss.actor_network_params.values(True, True)), lr=t.lr_actor),
                         torch.optim.Adam(list(critic.values(True, True)), lr=t.lr_critic)]
        self.target, self.tau = SoftUpdate(loss, tau=t.tau), t.tau
        self.delay = getattr(cfg.algo, "policy_delay", 1)

    def step(self, td: TensorDict, i: int) -> None:
        loss = self.loss
        if self.algo == "td3":
            value, _ = loss.value_loss(td)
            self.opts[1].zero_grad()
            value.backward()
            self.opts[1].step()
            if i % self.delay == 0:
                actor, _ = loss.actor_loss(td)
                self.opts[0].zero_grad()
                actor.backward()
                self.opts[0].step()
                self.target.step()
            return
        out = loss(td)
        for opt in self.opts:
            opt.zero_grad()
        sum(v for k, v in out.items() if k.startswith("loss_")).backward()
        for opt in self.opts:
            opt.step()
        self.target.step()
        if self.agent.average is not None:
            online = {k.rsplit(".", 2)[-2] + "." + k.rsplit(".", 1)[-1]: v
                      for k, v in named(loss.actor_network_params).items()}
            with torch.no_grad():
                for k, p in self.agent.average.named_parameters():
                    p.lerp_(online[k], self.tau)


def _weights(agent) -> dict[str, torch.Tensor]:
    """Every trained tensor of a member: the loss's online and target networks, SAC's temperature
    and its actor's Polyak average."""
    out = {k: v.detach().clone() for k, v in agent.loss.state_dict().items()
           if "network_params" in k or k == "log_alpha"}
    if agent.average is not None:
        out.update({f"average.{k}": v.detach().clone() for k, v in agent.average.named_parameters()})
    return out


def _build(cfg, algo_module, env, seed: int):
    torch.manual_seed(seed)
    return algo_module.build(cfg, env)


@pytest.mark.parametrize("compiled", [False, pytest.param(True, marks=pytest.mark.slow)])  # inductor: 10–20 s
@pytest.mark.parametrize("algo", ["ddpg", pytest.param("td3", marks=pytest.mark.slow),  # make test: < 4 minutes
                                  pytest.param("sac", marks=pytest.mark.slow)])
def test_each_stacked_member_equals_its_own_torchrl_loss_training_through_a_restart(tmp_path, algo, compiled):
    """S = 3 members, 500 updates, member 1 restarting in its slot at update 250: each member's
    every weight equals its own training by TorchRL's loss on the same batches and random draws
    to 1e-5, eager and under ``train.compile``; the members are different runs, and every weight moved."""
    cfg, _ = compose_cfg(tmp_path, f"algo={algo}", f"train.compile={str(compiled).lower()}")
    assert cfg.train.compile is compiled
    env, mod = make_train_env(cfg, _design(cfg)), learner(cfg)
    g = torch.Generator().manual_seed(1)
    batches = [[transition_batch(g) for _ in SEEDS] for _ in range(100)]
    restart_seed = SEEDS[RESTARTED] + ATTEMPT_STRIDE

    def run_stacked(cfg):
        agents = [_build(cfg, mod, env, s) for s in SEEDS]
        initial = [_weights(a) for a in agents]
        upd, streams = mod.Update(agents, cfg), [Stream(100 + s) for s in SEEDS]
        for i in range(UPDATES):
            if i == RESTART:
                agents[RESTARTED] = _build(cfg, mod, env, restart_seed)
                upd.adopt(RESTARTED, agents[RESTARTED])
            upd.update(stacked_batch([td.clone() for td in batches[i % 100]]), i, streams)
        return initial, [_weights(a) for a in agents]

    initial, stacked = run_stacked(cfg)
    if compiled:  # inductor's kernels ran: close to the eager update, not its bits
        _, eager = run_stacked(compose_cfg(tmp_path, f"algo={algo}")[0])
        assert any(not torch.equal(stacked[s][k], eager[s][k]) for s in SEEDS for k in eager[s])

    for s in SEEDS:
        oracle, stream = Oracle(algo, _build(cfg, mod, env, s), cfg), Stream(100 + s)
        for i in range(UPDATES):
            if i == RESTART and s == RESTARTED:
                oracle = Oracle(algo, _build(cfg, mod, env, restart_seed), cfg)
            stream.run(lambda i=i, o=oracle, s=s: o.step(batches[i % 100][s].clone(), i))
        alone = _weights(oracle.agent)
        assert alone.keys() == stacked[s].keys()
        for k, v in alone.items():
            torch.testing.assert_close(stacked[s][k], v, atol=1e-5, rtol=0, msg=f"member {s}: {k}")
            assert not torch.equal(v, initial[s][k]), f"member {s}: {k} did not move"
    key = next(k for k in stacked[0] if "actor_network_params" in k and "weight" in k)
    assert not torch.allclose(stacked[0][key], stacked[2][key])


def test_stacked_adam_is_adam_per_member():
    """Three members' tensors stacked, driven by the same gradients as three torch.optim.Adam; member
    1 restarts at step 20 (fresh values, a fresh Adam): every member equals its own Adam throughout."""
    g = torch.Generator().manual_seed(0)
    shapes = [(25, 3), (25,), ()]
    alone = [[torch.randn(s, generator=g).requires_grad_() for s in shapes] for _ in range(3)]
    stacked = [torch.stack([a[i].detach() for a in alone]).requires_grad_() for i in range(len(shapes))]
    lrs = (1e-3, 1e-2)
    def adam(ps):
        return torch.optim.Adam([{"params": ps[:2], "lr": lrs[0]}, {"params": ps[2:], "lr": lrs[1]}])
    opts = [adam(a) for a in alone]
    ours = StackedAdam([(stacked[:2], lrs[0]), (stacked[2:], lrs[1])], 3)
    for step in range(40):
        if step == 20:
            alone[1] = [torch.randn(s, generator=g).requires_grad_() for s in shapes]
            opts[1] = adam(alone[1])
            with torch.no_grad():
                for i, p in enumerate(stacked):
                    p[1] = alone[1][i]
            ours.reset(1)
        grads = [torch.randn((3, *s), generator=g) * (1 + step) for s in shapes]
        for s in range(3):
            for i, p in enumerate(alone[s]):
                p.grad = grads[i][s].clone()
            opts[s].step()
        for i, p in enumerate(stacked):
            p.grad = grads[i].clone()
        ours.step()
        for s in range(3):
            for i, p in enumerate(alone[s]):
                torch.testing.assert_close(stacked[i][s], p, atol=1e-6, rtol=1e-6, msg=f"step {step} member {s}")
    assert ours.steps.tolist() == [40, 20, 40]
    ours.zero_grad()
    assert all(p.grad is None for p in stacked)


def test_the_update_state_round_trips_through_its_state_dict(tmp_path):
    """A checkpoint's view of the update: loading the state saved after 3 updates into an update
    that has gone on restores every stacked tensor and Adam's moments and step counts, so the next
    update equals the one that followed the save."""
    cfg, _ = compose_cfg(tmp_path, "algo=td3")
    env, mod = make_train_env(cfg, _design(cfg)), learner(cfg)
    g = torch.Generator().manual_seed(2)
    batches = [stacked_batch([transition_batch(g) for _ in range(2)]) for _ in range(6)]
    upd, streams = mod.Update([_build(cfg, mod, env, s) for s in (0, 1)], cfg), [Stream(5), Stream(6)]
    for i in range(3):
        upd.update(batches[i], i, streams)
    saved, rng = upd.state_dict(), [st.rng.clone() for st in streams]
    upd.update(batches[3], 3, streams)
    after = upd.state_dict()
    for i in (4, 5):
        upd.update(batches[i], i, streams)
    upd.load_state_dict(saved)
    for st, r in zip(streams, rng, strict=True):
        st.rng = r
    assert all(torch.equal(v, saved[k]) for k, v in upd.state_dict().items())
    upd.update(batches[3], 3, streams)
    for k, v in upd.state_dict().items():
        assert torch.equal(v, after[k]), k
    assert any(k.startswith("opt") and not torch.equal(v, saved[k]) for k, v in after.items())
