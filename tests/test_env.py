"""QuantizedPlantEnv and its transforms."""

import math

import pytest
import torch
from helpers import F64, LEVELS, PAPER_X0, paper_setup
from torchrl.collectors import Collector
from torchrl.data import Unbounded
from torchrl.envs import Compose, StepCounter, TransformedEnv
from torchrl.envs.utils import check_env_specs

from rl_vs_aqc.design import design_aqc
from rl_vs_aqc.envs import DynamicsSwitch, PacketLoss, QuantizedPlantEnv
from rl_vs_aqc.evaluation.rollout import rollout
from rl_vs_aqc.plant import second_order
from rl_vs_aqc.quantizer import log_quantize


def _base(N=3, **kw):
    A, B = second_order(torch.full((N,), 1.5), -0.5, 0.4)
    d = design_aqc(A[:1], B[:1])
    kw.setdefault("levels", LEVELS)
    return A, B, QuantizedPlantEnv(A, B, torch.tensor(PAPER_X0, dtype=F64)[:N], P=d.P, **kw, T_h=20.0, psi=0.1)


@pytest.mark.parametrize("levels", [LEVELS, None])
@pytest.mark.parametrize("rule", ["trajectory", "fixed"])
@pytest.mark.parametrize("mode", ["train", "eval"])
@pytest.mark.parametrize("loss", [None, "bernoulli", "gilbert_elliott"])
@pytest.mark.parametrize("switch", [False, True])
@pytest.mark.parametrize("bound", [None, 100.0])
def test_check_env_specs_every_combination(levels, rule, mode, loss, switch, bound):
    A, B, base = _base(levels=levels, level_rule=rule, fixed_m2=4.0, mode=mode, action_bound=bound,
                       x0_box=(-2, 2))
    ts = []
    if loss:
        ts.append(PacketLoss(torch.full((3,), 0.3), model=loss, burst_len=3.0))
    if switch:
        Aw, Bw = second_order(torch.full((3,), 2.0), -0.5, 0.4)
        ts.append(DynamicsSwitch(Aw, Bw, torch.tensor([1, 2, 3]), A, B))
    ts.append(StepCounter(max_steps=20))
    check_env_specs(TransformedEnv(base, Compose(*ts)), seed=0)


def test_step_by_hand():
    """One step: v = q(u) with the trajectory rule's M2, x1 = A x0 + B v."""
    A, B, env = _base(N=1, k_on=0)
    td = env.reset()
    td["action"] = torch.tensor([[2.0]], dtype=F64)
    out = env.step(td)["next"]
    x0 = torch.tensor([1.0, -1.0], dtype=F64)
    # δ² ≤ (1−γ)|x|²/(2 u² BᵀPB) = 0.5·2/(2·4·0.32) = 0.390625 → δ ≤ 0.625 → M2 ≤ 4.333: j = 0 (M2 = 4)
    assert float(out["m2"]) == pytest.approx(4.0) and int(out["level"]) == 0
    v = float(log_quantize(torch.tensor([2.0], dtype=F64), 4.0))
    assert v == 4.0 and float(out["v"]) == 4.0 and float(out["q_s"]) == pytest.approx(4.0 - 2.5 * 2.0)
    torch.testing.assert_close(out["observation"][0], A[0] @ x0 + B[0, :, 0] * v)


def test_controller_off_before_k_on():
    A, B, env = _base(N=1, k_on=1)
    td = env.reset()
    assert not td["ctrl_on"].item()
    td["action"] = torch.tensor([[5.0]], dtype=F64)
    out = env.step(td)["next"]
    assert float(out["v"]) == 0.0 and out["ctrl_on"].item()
    torch.testing.assert_close(out["observation"][0], A[0] @ torch.tensor([1.0, -1.0], dtype=F64))


def test_divergence_is_masked_and_held():
    """x past x_div or non-finite: terminated, held at the last finite value; a NaN command sends 0."""
    A, B, env = _base(N=3, levels=None, x_div=100.0)
    td = env.reset()
    x_start = td["observation"].clone()
    cmd = torch.tensor([[1e3], [math.inf], [math.nan]], dtype=F64)
    for _ in range(3):
        td["action"] = cmd
        td = env.step(td)["next"].clone()
    assert td["diverged"][:2].all() and td["terminated"][:2].all() and not td["diverged"][2]
    assert torch.isfinite(td["observation"]).all()
    torch.testing.assert_close(td["observation"][1], A[1] @ x_start[1])  # the last finite state
    assert td["observation"][0].norm() >= 100  # the first state past x_div, then held
    x2 = x_start[2]
    for _ in range(3):
        x2 = A[2] @ x2
    torch.testing.assert_close(td["observation"][2], x2)  # NaN commands applied as 0


def test_batched_equals_single_envs():
    alpha2 = torch.tensor([2.0, 5.0, 10.0])
    t_d, x0s, pbar = [10, 20, 30], PAPER_X0, [0.0, 0.3, 0.6]
    env, pol, _ = paper_setup(alpha2, torch.tensor(t_d), torch.tensor(x0s, dtype=F64),
                              torch.tensor(pbar), seeds=torch.arange(3), horizon=60)
    batched = rollout(env, pol, 60)
    for i in range(3):
        e1, p1, _ = paper_setup(alpha2[i:i + 1], t_d[i], [x0s[i]], pbar[i], seeds=torch.tensor([i]),
                                horizon=60)
        single = rollout(e1, p1, 60)
        for key in ("x", "v", "eta", "K", "m2"):
            torch.testing.assert_close(single[key][0], batched[key][i], rtol=0, atol=0)


def test_loss_rate_in_binomial_interval():
    N, H, p = 400, 100, 0.3
    env, pol, _ = paper_setup(torch.full((N,), 1.5), 10**6, PAPER_X0[0], p, controller="ac", horizon=H)
    eta = rollout(env, pol, H)["eta"]
    n = eta.numel()
    lost = int((~eta).sum())
    # 99.9% normal-approximation interval of Binomial(n, p); n p (1−p) = 8400
    half = 3.29 * math.sqrt(n * p * (1 - p))
    assert abs(lost - n * p) < half


def test_gilbert_elliott_rate_and_bursts():
    N, H, p, L = 400, 200, 0.3, 5.0
    env, pol, _ = paper_setup(torch.full((N,), 1.5), 10**6, PAPER_X0[0], p, controller="ac", horizon=H,
                              channel="gilbert_elliott", burst_len=L)
    lost = ~rollout(env, pol, H)["eta"]
    rate = float(lost.double().mean())
    assert abs(rate - p) < 0.02
    # mean run length of consecutive losses ≈ L (geometric with P(end) = 1/L)
    starts = (lost[:, 1:] & ~lost[:, :-1]).sum() + lost[:, 0].sum()
    assert abs(float(lost.sum()) / float(starts) - L) < 0.5


def test_switch_exactly_at_t_d():
    """x(k+1) uses A for k < t_d and A_w for k ≥ t_d (checked against the plant equation)."""
    t_d = 7
    env, pol, _ = paper_setup([9.0], t_d, PAPER_X0[0], controller="ac", horizon=15)
    td = env.reset()
    A, _ = second_order(1.5, -0.5, 0.4)
    A_w, B = second_order(9.0, -0.5, 0.4)
    for k in range(15):
        td = pol(td)
        td = env.step(td)
        nxt = td["next"]
        assert bool(nxt["switched"]) == (k >= t_d)
        Ak = A_w if k >= t_d else A
        expect = Ak @ td["observation"][0] + B[:, 0] * nxt["applied"][0, 0]
        torch.testing.assert_close(nxt["observation"][0], expect)
        td = td["next"].clone()


def test_collector_keeps_recurrent_keys():
    env, pol, _ = paper_setup(torch.full((3,), 2.0), 10, PAPER_X0, 0.3, seeds=torch.arange(3), horizon=50)
    coll = Collector(env, pol, frames_per_batch=60, total_frames=60, auto_register_policy_transforms=False)
    batch = next(iter(coll))
    for key in ("aqc_K", "aqc_x_prev", "aqc_on_prev", "m2_index_cmd", "ack"):
        assert key in batch.keys(), key
    assert ("next", "aqc_K") in batch.keys(True)
    # the gain has moved off K0 = 0 after the first steps with the controller on
    assert batch["next", "aqc_K"][:, -1].abs().sum() > 0
    coll.shutdown()


def test_env_rollout_matches_fast_rollout():
    env, pol, _ = paper_setup(torch.full((3,), 2.0), 10, PAPER_X0, 0.3, seeds=torch.arange(3), horizon=40)
    td = env.rollout(40, pol, break_when_any_done=False)
    fast = rollout(env, pol, 40)
    torch.testing.assert_close(td["next", "observation"], fast["x"][:, 1:])


def test_metric_keys_rollout_gives_the_same_metrics():
    from rl_vs_aqc.evaluation.rollout import METRIC_KEYS
    from rl_vs_aqc.verdicts import rollout_metrics
    env, pol, _ = paper_setup(torch.full((3,), 2.0), 10, PAPER_X0, 0.3, seeds=torch.arange(3), horizon=60)
    full = rollout(env, pol, 60)
    lean = rollout(env, pol, 60, keep=METRIC_KEYS)
    assert set(lean.keys()) == {"x", "diverged", *METRIC_KEYS}

    def metrics(t):
        return rollout_metrics(t["x"], t["v"], t["eta"], t["sector_violation"], t["m2"], t["ctrl_on"], t["diverged"])
    a, b = metrics(full), metrics(lean)
    for k in a:
        assert torch.equal(a[k], b[k]), k


def test_max_steps_truncates_at_the_horizon():
    """With max_steps = 3: truncated (and done) at k = 3 only, never terminated; bad values refused."""
    _, _, env = _base(N=2, max_steps=3)
    check_env_specs(env, seed=0)
    td = env.reset()
    assert not td["truncated"].any() and not td["done"].any()
    flags = []
    for _ in range(3):
        td["action"] = torch.zeros(2, 1, dtype=F64)
        nxt = env.step(td)["next"]
        flags.append((bool(nxt["truncated"].all()), bool(nxt["done"].all()), bool(nxt["terminated"].any())))
        td = nxt.clone()
    assert flags == [(False, False, False), (False, False, False), (True, True, False)]
    with pytest.raises(ValueError, match="max_steps"):
        _base(N=2, max_steps=0)


def test_outputs_keep_their_values_after_later_steps_and_resets():
    """The env hands out its state tensors without copying them, so it must never write them in
    place: what a step returned is unchanged by the steps and the (partial) resets after it."""
    A, B = second_order(torch.full((3,), 1.5), -0.5, 0.4)
    env = QuantizedPlantEnv(A, B, None, levels=LEVELS, P=design_aqc(A[:1], B[:1]).P, mode="train",
                            T_h=3.0, seed=1, psi=0.1)  # x0 drawn at each reset
    td = env.reset()
    kept, copies = [], []
    for _ in range(6):
        td["action"] = torch.full((3, 1), 2.0, dtype=F64)
        nxt = env.step(td)["next"]
        kept.append(nxt)
        copies.append(nxt.clone())
        td = nxt.clone()
        td["_reset"] = torch.tensor([[True], [False], [True]])
        td = env.reset(td)
    for a, b in zip(kept, copies):
        for key in ("observation", "k", "diverged", "terminated", "done"):
            assert torch.equal(a[key], b[key]), key


def test_switch_of_the_input_matrix():
    """With B_w ≠ B the switch puts B_w in force from t_d on: x(k+1) = A_w x + B_w applied."""
    A, B = second_order(torch.full((1,), 1.5), -0.5, 0.4)
    A_w, B_w = second_order(torch.full((1,), 2.0), -0.5, 0.8)
    d = design_aqc(A[:1], B[:1])
    base = QuantizedPlantEnv(A, B, torch.tensor([PAPER_X0[0]], dtype=F64), levels=LEVELS, P=d.P, k_on=0,
                             T_h=20.0, psi=0.1)
    env = TransformedEnv(base, DynamicsSwitch(A_w, B_w, torch.tensor([2]), A, B))
    td = env.reset()
    for k in range(4):
        td["action"] = torch.tensor([[0.7]], dtype=F64)
        nxt = env.step(td)["next"]
        Ak, Bk = (A_w, B_w) if k >= 2 else (A, B)
        expect = Ak[0] @ td["observation"][0] + Bk[0, :, 0] * nxt["applied"][0, 0]
        torch.testing.assert_close(nxt["observation"][0], expect, rtol=0, atol=0)
        td = nxt.clone()


def test_reward_and_train_termination_against_hand_values():
    """eq:reward: r = 1/(‖x(k+1)‖ + ψ) while ‖x(k+1)‖ ≤ T_h, −100 and terminated beyond; in eval mode
    the same step only terminates past x_div. AC (no quantizer), so x(k+1) = A x + B u by hand."""
    A = torch.tensor([[[1.0, 0.5], [0.0, 1.0]]] * 3, dtype=F64)
    B = torch.tensor([[[0.0], [1.0]]] * 3, dtype=F64)
    x0 = torch.tensor([[1.0, 0.0], [2.0, 1.0], [0.0, 0.0]], dtype=F64)
    u = torch.tensor([[0.0], [3.0], [0.0]], dtype=F64)
    for mode in ("train", "eval"):
        env = QuantizedPlantEnv(A, B, x0, levels=None, mode=mode, T_h=4.0, psi=0.25, k_on=0)
        td = env.reset()
        td["action"] = u
        nxt = env.step(td)["next"]
        # by hand: [1, 0] → [1, 0], ‖·‖ = 1; [2, 1] + u=3 → [2.5, 4], ‖·‖ = √22.25 = 4.717 > T_h; 0 → 0
        torch.testing.assert_close(nxt["observation"], torch.tensor([[1.0, 0.0], [2.5, 4.0], [0.0, 0.0]], dtype=F64))
        torch.testing.assert_close(nxt["reward"].squeeze(-1),
                                   torch.tensor([1 / (1 + 0.25), -100.0, 1 / 0.25], dtype=nxt["reward"].dtype))
        expect = [False, mode == "train", False]
        assert nxt["terminated"].squeeze(-1).tolist() == expect and nxt["done"].squeeze(-1).tolist() == expect


def test_bernoulli_losses_are_not_bursts():
    """The contrast the Gilbert–Elliott test relies on: i.i.d. losses at p̄ = 0.3 come in runs of
    mean length 1/(1 − p̄) = 1.43, not the configured burst length."""
    N, H, p = 400, 200, 0.3
    env, pol, _ = paper_setup(torch.full((N,), 1.5), 10**6, PAPER_X0[0], p, controller="ac", horizon=H)
    lost = ~rollout(env, pol, H)["eta"]
    starts = (lost[:, 1:] & ~lost[:, :-1]).sum() + lost[:, 0].sum()
    assert abs(float(lost.sum()) / float(starts) - 1 / (1 - p)) < 0.05


def test_learner_observation_is_x_the_last_ack_and_the_applied_input():
    """[x(k), η(k−1), (ηv)(k−1)] after each step, [x0, 1, 0] at a reset, with and without a
    PacketLoss before it; its spec has n + 1 + m entries."""
    from rl_vs_aqc.envs.transforms import LEARNER_OBS, LearnerObservation

    for loss in (True, False):
        A, B, base = _base(N=3, k_on=0)
        ts = [PacketLoss(torch.full((3,), 0.5), seed=4)] if loss else []
        env = TransformedEnv(base, Compose(*ts, LearnerObservation()))
        assert env.observation_spec[LEARNER_OBS].shape == (3, 4)
        assert env.observation_spec[LEARNER_OBS].dtype == F64
        td = env.reset()
        torch.testing.assert_close(td[LEARNER_OBS], torch.cat([td["observation"], torch.ones(3, 1, dtype=F64),
                                                               torch.zeros(3, 1, dtype=F64)], -1))
        lost = 0
        for k in range(12):
            td["action"] = torch.full((3, 1), 0.5 * (k + 1), dtype=F64)
            nxt = env.step(td)["next"]
            ack = nxt["ack"].to(F64) if loss else torch.ones(3, 1, dtype=F64)
            want = torch.cat([nxt["observation"], ack, nxt["applied"]], -1)
            assert torch.equal(nxt[LEARNER_OBS], want), k
            assert torch.equal(nxt["applied"], nxt["v"] * ack)  # what the plant got: 0 when lost
            lost += int((ack == 0).sum())
            td = env._step_mdp(env.step(td))
        assert (lost > 0) == loss


def test_episode_conditions_draw_each_reset_plants_conditions_from_the_generator():
    """α2 ~ U[lo, hi] and t_d ~ U{10..30} into the switch (A_w = A(α2)), p̄ ~ U[lo, hi] and a fresh
    channel stream into the loss, only for the plants reset; the draws come from the generator in
    that order (α2, t_d, then p̄), so a second generator with the same seed gives the same draws."""
    from rl_vs_aqc.envs.transforms import EpisodeConditions

    N = 6
    A, B = second_order(torch.full((N,), 1.5), -0.5, 0.4)
    switch = DynamicsSwitch(A.clone(), B, torch.full((N,), 1 << 62), A, B)
    loss = PacketLoss(torch.zeros(N), seed=3)
    gen = torch.Generator().manual_seed(7)
    cond = EpisodeConditions(gen, alpha2=(2.0, 4.0), plant=(-0.5, 0.4), switch=switch, p_bar=(0.1, 0.3), loss=loss)
    assert torch.isnan(cond.alpha2).all() and (cond.t_d == -1).all() and (cond.p_bar == 0).all()
    from tensordict import TensorDict

    reset = TensorDict({}, batch_size=[N])
    cond._reset(None, reset)
    ref = torch.Generator().manual_seed(7)
    a2 = 2.0 + 2.0 * torch.rand(N, generator=ref, dtype=torch.float64)
    t_d = torch.randint(10, 31, (N,), generator=ref)
    p = 0.1 + 0.2 * torch.rand(N, generator=ref, dtype=torch.float64)
    assert torch.equal(cond.alpha2, a2) and torch.equal(cond.t_d, t_d) and torch.equal(cond.p_bar, p)
    torch.testing.assert_close(switch.A_w, second_order(a2, -0.5, 0.4)[0])
    assert torch.equal(switch.t_d[:, 0], t_d) and torch.equal(loss.p_bar[:, 0], p)
    assert torch.equal(loss.stream_index[:, 0], torch.arange(N)) and cond.episodes == N
    # a masked reset: only plants 1 and 4 get new conditions, streams N and N + 1
    before = (cond.alpha2.clone(), cond.t_d.clone(), cond.p_bar.clone(), switch.A_w.clone())
    mask = torch.zeros(N, 1, dtype=torch.bool)
    mask[[1, 4]] = True
    cond._reset(TensorDict({"_reset": mask}, batch_size=[N]), reset)
    a2b = 2.0 + 2.0 * torch.rand(2, generator=ref, dtype=torch.float64)
    tdb = torch.randint(10, 31, (2,), generator=ref)
    pb = 0.1 + 0.2 * torch.rand(2, generator=ref, dtype=torch.float64)
    keep = torch.tensor([0, 2, 3, 5])
    assert torch.equal(cond.alpha2[[1, 4]], a2b) and torch.equal(cond.alpha2[keep], before[0][keep])
    assert torch.equal(cond.t_d[[1, 4]], tdb) and torch.equal(cond.t_d[keep], before[1][keep])
    assert torch.equal(cond.p_bar[[1, 4]], pb) and torch.equal(cond.p_bar[keep], before[2][keep])
    assert torch.equal(switch.A_w[keep], before[3][keep]) and torch.equal(switch.t_d[[1, 4], 0], tdb)
    assert loss.stream_index[:, 0].tolist() == [0, N, 2, 3, N + 1, 5] and cond.episodes == N + 2
    torch.testing.assert_close(loss.p_bar[[1, 4], 0], pb)
    # an empty mask changes nothing and draws nothing
    state = ref.get_state()
    cond._reset(TensorDict({"_reset": torch.zeros(N, 1, dtype=torch.bool)}, batch_size=[N]), reset)
    assert cond.episodes == N + 2 and torch.equal(gen.get_state(), state)
    # a switch without its transform, or a loss range without one, is refused
    with pytest.raises(ValueError) as e:
        EpisodeConditions(gen, alpha2=(1.0, 2.0), p_bar=(0.0, 0.1), loss=loss)
    assert str(e.value) == "alpha2 needs a switch transform and p_bar a loss transform"
    with pytest.raises(ValueError, match="needs a switch"):
        EpisodeConditions(gen, switch=switch, p_bar=(0.0, 0.1), loss=loss)
    with pytest.raises(ValueError, match="needs a switch"):
        EpisodeConditions(gen, alpha2=(1.0, 2.0), plant=(-0.5, 0.4), switch=switch, p_bar=(0.0, 0.1))
    only_loss = EpisodeConditions(torch.Generator().manual_seed(1), p_bar=(0.2, 0.2), loss=PacketLoss(torch.zeros(2)))
    only_loss._reset(None, TensorDict({}, batch_size=[2]))
    assert only_loss.p_bar.tolist() == [0.2, 0.2] and torch.isnan(only_loss.alpha2).all()
    # a switch alone (no loss transform): its plants are counted from the switch
    only_switch = EpisodeConditions(torch.Generator().manual_seed(1), alpha2=(2.5, 2.5), plant=(-0.5, 0.4),
                                    switch=DynamicsSwitch(A[:3].clone(), B[:3], torch.zeros(3), A[:3], B[:3]))
    only_switch._reset(None, TensorDict({}, batch_size=[3]))
    assert only_switch.alpha2.tolist() == [2.5] * 3 and only_switch.p_bar.tolist() == [0.0] * 3
    torch.testing.assert_close(only_switch.switch.A_w, second_order(torch.full((3,), 2.5), -0.5, 0.4)[0])


def test_a_restreamed_channel_draws_from_its_new_streams_with_its_new_rate():
    """restream: the plants named get new stream indices (so their draws are the ones a fresh
    PacketLoss on those streams makes) and new p̄; the others keep theirs; Gilbert–Elliott's
    good→bad probability follows the new p̄."""
    from tensordict import TensorDict

    loss = PacketLoss(torch.tensor([0.2, 0.2, 0.2], dtype=F64), torch.tensor([0, 1, 2]), seed=5)
    loss.restream(torch.tensor([1]), torch.tensor([40]), torch.tensor([0.6], dtype=torch.float64))
    fresh = PacketLoss(torch.tensor([0.2, 0.6, 0.2], dtype=F64), torch.tensor([0, 40, 2]), seed=5)
    assert loss.stream_index[:, 0].tolist() == [0, 40, 2] and loss.p_bar[:, 0].tolist() == [0.2, 0.6, 0.2]
    for k in range(20):
        kk = torch.full((3, 1), k)
        a = loss._inv_call(TensorDict({"k": kk}, batch_size=[3]))["eta"]
        b = fresh._inv_call(TensorDict({"k": kk}, batch_size=[3]))["eta"]
        assert torch.equal(a, b), k
    ge = PacketLoss(torch.tensor([0.2, 0.2], dtype=F64), model="gilbert_elliott", burst_len=4.0)
    ge.restream(torch.tensor([0]), torch.tensor([9]), torch.tensor([0.5], dtype=torch.float64))
    torch.testing.assert_close(ge.p_gb[:, 0], torch.tensor([0.5 / (0.5 * 4.0), 0.2 / (0.8 * 4.0)], dtype=torch.float64))


def test_packet_loss_settings_and_their_errors():
    """p̄ per plant as a float64 column, stream indices 0…N−1 unless given, Gilbert–Elliott's
    good→bad probability p̄/(L(1 − p̄)); each bad setting is refused with its message."""
    loss = PacketLoss(torch.tensor([0.0, 0.25], dtype=torch.float32))
    assert loss.p_bar.dtype == F64 and loss.p_bar.shape == (2, 1) and loss.p_bar[1, 0] == 0.25
    assert loss.stream_index.tolist() == [[0], [1]] and loss.model == "bernoulli" and loss.seed == 0
    assert PacketLoss(torch.zeros(3), torch.tensor([7, 8, 9]), seed=2).stream_index.tolist() == [[7], [8], [9]]
    ge = PacketLoss(torch.tensor([0.2, 0.5], dtype=F64), model="gilbert_elliott", burst_len=2.0)
    torch.testing.assert_close(ge.p_gb[:, 0], torch.tensor([0.2 / (0.8 * 2.0), 0.5 / (0.5 * 2.0)], dtype=F64))
    assert ge.burst_len == 2.0 and isinstance(ge.burst_len, float)
    PacketLoss(torch.tensor([0.5]), model="gilbert_elliott", burst_len=1.0)  # L = p̄/(1 − p̄) = 1: allowed
    for kw, msg in (({"model": "markov"}, "channel model must be 'bernoulli' or 'gilbert_elliott'; got 'markov'"),
                    ({"model": "gilbert_elliott", "burst_len": 0.5}, "burst_len must be ≥ 1; got 0.5"),
                    ({"model": "gilbert_elliott", "burst_len": 1.5},
                     "burst_len=1.5 is too short for p_bar up to 0.75: need burst_len ≥ p̄/(1−p̄)")):
        with pytest.raises(ValueError) as e:
            PacketLoss(torch.tensor([0.1, 0.75], dtype=F64), **kw)
        assert str(e.value) == msg
    for bad in (-0.1, 1.0):
        with pytest.raises(ValueError) as e:
            PacketLoss(torch.tensor([0.2, bad], dtype=F64))
        assert str(e.value) == f"p_bar must lie in [0, 1); got [0.2, {bad}]"
    spec = TransformedEnv(_base(N=2)[2], loss).observation_spec["ack"]
    assert spec.shape == (2, 1) and spec.dtype == torch.bool


def test_a_reset_acks_and_draws_the_gilbert_elliott_state_from_its_stationary_law():
    """At a reset every ack is 1; Gilbert–Elliott draws the plant's state (bad with probability p̄)
    from the reset counter of its stream, only for the plants reset, so η(0) is lost at rate p̄."""
    from tensordict import TensorDict

    N = 4000
    ge = PacketLoss(torch.full((N,), 0.3, dtype=F64), model="gilbert_elliott", burst_len=3.0, seed=1)
    out = ge._reset(None, TensorDict({"k": torch.zeros(N, 1, dtype=torch.int64)}, batch_size=[N]))
    assert torch.equal(out["ack"], torch.ones(N, 1, dtype=torch.bool))
    bad = ge._bad.clone()
    assert 0.27 < float(bad.double().mean()) < 0.33
    from rl_vs_aqc.random_streams import uniform

    assert torch.equal(bad, uniform(ge._keys, torch.zeros(N, 1, dtype=torch.int64)) < ge.p_bar)  # counter 2k = 0
    # η(0) = not bad; the chain moves on
    eta = ge._inv_call(TensorDict({"k": torch.zeros(N, 1, dtype=torch.int64)}, batch_size=[N]))["eta"]
    assert torch.equal(eta, ~bad)
    # a masked reset redraws only the plants reset
    before = ge._bad.clone()
    mask = torch.zeros(N, 1, dtype=torch.bool)
    mask[:10] = True
    ge._reset(TensorDict({"_reset": mask}, batch_size=[N]),
              TensorDict({"k": torch.zeros(N, 1, dtype=torch.int64)}, batch_size=[N]))
    assert torch.equal(ge._bad[10:], before[10:]) and torch.equal(ge._bad[:10], bad[:10])
    # Bernoulli keeps no state: a reset only acks
    b = PacketLoss(torch.full((3,), 0.5, dtype=F64))
    assert torch.equal(b._reset(None, TensorDict({"k": torch.zeros(3, 1, dtype=torch.int64)}, batch_size=[3]))["ack"],
                       torch.ones(3, 1, dtype=torch.bool)) and not b._bad.any()


def test_switch_settings_and_the_env_seed():
    """A switch writes plant_B only when B_w differs from B; its spec holds "switched"; the env's
    generator is seeded by set_seed (None → 0) and draws x0 uniformly in x0_box."""
    from tensordict import TensorDict

    A, B = second_order(torch.full((2,), 1.5), -0.5, 0.4)
    Aw, Bw = second_order(torch.full((2,), 2.0), -0.5, 0.9)
    same = DynamicsSwitch(Aw, B.clone(), torch.tensor([1, 5]), A, B)
    other = DynamicsSwitch(Aw, Bw, torch.tensor([1, 5]), A, B)
    k = torch.tensor([[3], [3]])
    assert "plant_B" not in same._inv_call(TensorDict({"k": k}, batch_size=[2])).keys()
    td = other._inv_call(TensorDict({"k": k}, batch_size=[2]))
    assert torch.equal(td["plant_B"][0], Bw[0]) and torch.equal(td["plant_B"][1], B[1])
    assert torch.equal(td["plant_A"][0], Aw[0]) and torch.equal(td["plant_A"][1], A[1])
    assert td["switched"].tolist() == [[True], [False]] and other.t_d.shape == (2, 1)
    env = TransformedEnv(QuantizedPlantEnv(A, B, None, x0_box=(-0.5, 0.25), T_h=20.0, psi=0.1), other)
    assert env.observation_spec["switched"].shape == (2, 1) and env.observation_spec["switched"].dtype == torch.bool
    base = env.base_env
    base.set_seed(11)
    x = base._draw_x0(5000)
    assert x.shape == (5000, 2) and float(x.min()) >= -0.5 and float(x.max()) <= 0.25
    assert abs(float(x.mean()) + 0.125) < 0.01 and float(x.std()) == pytest.approx(0.75 / 12 ** 0.5, rel=0.03)
    base.set_seed(11)
    assert torch.equal(base._draw_x0(5000), x)
    base.set_seed(None)
    y = base._draw_x0(3)
    base.set_seed(0)
    assert torch.equal(base._draw_x0(3), y)


def test_channel_draws_are_the_streams_odd_counters():
    """η(k) = [uniform(key, 2k + 1) ≥ p̄] (Bernoulli); Gilbert–Elliott leaves the bad state when
    uniform(key, 2k + 1) ≥ 1/L and enters it when below p_gb; L defaults to 4."""
    from tensordict import TensorDict

    from rl_vs_aqc.random_streams import uniform

    assert PacketLoss(torch.tensor([0.1])).burst_len == 4.0
    N = 500
    b = PacketLoss(torch.full((N,), 0.3, dtype=F64), seed=9)
    ge = PacketLoss(torch.full((N,), 0.3, dtype=F64), model="gilbert_elliott", burst_len=3.0, seed=9)
    ge._reset(None, TensorDict({"k": torch.zeros(N, 1, dtype=torch.int64)}, batch_size=[N]))
    for k in range(6):
        kk = torch.full((N, 1), k)
        u = uniform(b._keys, 2 * kk + 1)
        assert torch.equal(b._inv_call(TensorDict({"k": kk}, batch_size=[N]))["eta"], u >= 0.3), k
        bad = ge._bad.clone()
        eta = ge._inv_call(TensorDict({"k": kk}, batch_size=[N]))["eta"]
        assert torch.equal(eta, ~bad)
        assert torch.equal(ge._bad, torch.where(bad, u >= 1 / 3.0, u < ge.p_gb)), k


def test_a_masked_reset_resets_only_the_plants_it_names():
    """A "_reset" mask resets its plants (state x0, k = 0, not diverged) and leaves the others as
    they were; a reset reports the coarsest level and flags of shape (N, 1) in the env's dtype."""
    A, B, env = _base(N=3, k_on=0)
    td = env.reset()
    assert td["m2"].dtype == F64 and torch.equal(td["m2"][:, 0], LEVELS.m2[0].expand(3).to(F64))
    assert torch.equal(td["level"][:, 0], LEVELS.j[0].expand(3)) and td["done"].shape == (3, 1)
    for _ in range(3):
        td["action"] = torch.full((3, 1), 0.5, dtype=F64)
        td = env._step_mdp(env.step(td))
    before = td["observation"].clone()
    mask = torch.tensor([[False], [True], [False]])
    out = env.reset(td.clone().set("_reset", mask))
    assert torch.equal(out["observation"][1], torch.tensor(PAPER_X0[1], dtype=F64))
    assert torch.equal(out["observation"][[0, 2]], before[[0, 2]])
    assert out["k"][:, 0].tolist() == [3, 0, 3]
    # the env's own state: plants 0 and 2 go on from where they were, plant 1 from its x0
    out["action"] = torch.zeros(3, 1, dtype=F64)
    after = env.step(out)["next"]
    torch.testing.assert_close(after["observation"][[0, 2]], torch.einsum("nij,nj->ni", A[[0, 2]], before[[0, 2]]))
    torch.testing.assert_close(after["observation"][1], A[1] @ torch.tensor(PAPER_X0[1], dtype=F64))
    assert after["k"][:, 0].tolist() == [4, 1, 4]
    bare = QuantizedPlantEnv(A, B, torch.tensor(PAPER_X0, dtype=F64)[:3], levels=None, T_h=20.0, psi=0.1)
    r = bare.reset()
    assert r["m2"].dtype == F64 and torch.equal(r["m2"], torch.ones(3, 1, dtype=F64)) and (r["level"] == 0).all()
    # a float32 command in a float64 env: quantized and applied in float64
    td = env.reset()
    td["action"] = torch.full((3, 1), 0.3, dtype=torch.float32)
    nxt = env.step(td)["next"]
    assert nxt["v"].dtype == F64 and nxt["applied"].dtype == F64
    want = log_quantize(torch.full((3, 1), 0.3, dtype=torch.float32).to(F64), nxt["m2"])
    assert torch.equal(nxt["v"], want)
    # the seed moves the x0 draws
    env.set_seed(0)
    a = env._draw_x0(4)
    env.set_seed(11)
    assert not torch.equal(env._draw_x0(4), a)


def test_a_controllers_level_command_and_its_violation_flag_are_used():
    """With "m2_index_cmd" the env quantizes at that level; "m2_violation" is reported where the
    controller is on, not before k_on; without the flag no violation."""
    A, B, env = _base(N=2, k_on=1)
    td = env.reset()
    for k in range(2):
        td["action"] = torch.full((2, 1), 1.7, dtype=F64)
        td["m2_index_cmd"] = torch.tensor([[3], [7]])
        td["m2_violation"] = torch.tensor([[True], [False]])
        nxt = env.step(td)["next"]
        assert torch.equal(nxt["m2"][:, 0], LEVELS.m2[[3, 7]].to(F64))
        assert nxt["sector_violation"][:, 0].tolist() == ([True, False] if k >= 1 else [False, False])
        td = env._step_mdp(env.step(td))
    td["action"] = torch.full((2, 1), 1.7, dtype=F64)
    td["m2_index_cmd"] = torch.tensor([[3], [7]])
    del td["m2_violation"]
    nxt = env.step(td)["next"]
    assert not nxt["sector_violation"].any()
    # two inputs and no quantizer: one M2 = 1 per plant
    A2 = torch.eye(2, dtype=F64).expand(2, 2, 2) * 0.5
    two = QuantizedPlantEnv(A2, torch.eye(2, dtype=F64).expand(2, 2, 2), torch.ones(2, 2, dtype=F64), levels=None,
                            k_on=0, T_h=20.0, psi=0.1)
    t = two.reset()
    assert t["m2"].shape == t["level"].shape == (2, 1)  # the reset's too: one level per plant, not per input
    t["action"] = torch.ones(2, 2, dtype=F64)
    out = two.step(t)["next"]
    assert out["m2"].shape == (2, 1) and torch.equal(out["observation"], torch.full((2, 2), 1.5, dtype=F64))


def test_the_reward_threshold_and_the_defaults_x_div_seed_and_device():
    """T_h = 50 is inclusive (‖x(k+1)‖ = 50 is rewarded 1/(50 + ψ), 50.5 is terminated with −100),
    and the documented defaults by their effect: x_div = 1e6 (‖x‖ = 1e6 exactly has diverged), the
    x0 draws of seed 0, a CPU env. T_h and ψ have no default (train.T_h and train.psi are their one
    home). A = I, controller off: x(k+1) = x(k), norms by hand."""
    A, B = torch.eye(1, dtype=F64).expand(4, 1, 1), torch.ones(4, 1, 1, dtype=F64)
    x0 = torch.tensor([[50.0], [50.5], [1e6], [2.0]], dtype=F64)
    for missing in ({"T_h": 50.0}, {"psi": 0.1}):
        with pytest.raises(TypeError, match="T_h" if "psi" in missing else "psi"):
            QuantizedPlantEnv(A, B, x0, levels=None, **missing)
    train = QuantizedPlantEnv(A, B, x0, levels=None, mode="train", k_on=10, T_h=50.0, psi=0.1)
    td = train.reset()
    td["action"] = torch.zeros(4, 1, dtype=F64)
    nxt = train.step(td)["next"]
    assert nxt["reward"][:, 0].tolist() == [1 / 50.1, -100.0, -100.0, 1 / 2.1]
    assert nxt["terminated"][:, 0].tolist() == [False, True, True, False]
    ev = QuantizedPlantEnv(A, B, x0, levels=None, k_on=10, T_h=20.0, psi=0.1)  # mode "eval" by default
    td = ev.reset()
    td["action"] = torch.zeros(4, 1, dtype=F64)
    nxt = ev.step(td)["next"]
    assert nxt["diverged"][:, 0].tolist() == [False, False, True, False]
    assert nxt["terminated"][:, 0].tolist() == [False, False, True, False]
    drawn = QuantizedPlantEnv(A, B, None, levels=None, T_h=20.0, psi=0.1)
    want = -2.0 + 4.0 * torch.rand(4, 1, generator=torch.Generator().manual_seed(0), dtype=F64)
    assert torch.equal(drawn.reset()["observation"], want)
    assert drawn.device == torch.device("cpu") and drawn.done_spec["done"].shape == (4, 1)


def test_constructor_errors_name_what_is_wrong():
    A, B, _ = _base(N=1)
    d = design_aqc(A, B)
    for kw, msg in [(dict(mode="test", P=d.P), "mode must be 'train' or 'eval'; got 'test'"),
                    (dict(level_rule="best", P=d.P), "level_rule must be 'trajectory' or 'fixed'; got 'best'"),
                    (dict(levels=LEVELS), "the trajectory level rule needs P (from the AQC design)"),
                    (dict(levels=LEVELS, level_rule="fixed"), "the fixed level rule needs fixed_m2"),
                    (dict(max_steps=0, P=d.P), "max_steps must be ≥ 1; got 0")]:
        with pytest.raises(ValueError) as e:
            QuantizedPlantEnv(A, B, **kw, T_h=20.0, psi=0.1)
        assert str(e.value) == msg
    QuantizedPlantEnv(A, B, levels=LEVELS, level_rule="fixed", fixed_m2=4.0, T_h=20.0, psi=0.1)  # no P needed
    QuantizedPlantEnv(A, B, levels=None, T_h=20.0, psi=0.1)  # nor without a quantizer
    one = QuantizedPlantEnv(A, B, torch.ones(1, 2, dtype=F64), levels=None, max_steps=1, T_h=20.0, psi=0.1)
    td = one.reset()
    td["action"] = torch.zeros(1, 1, dtype=F64)
    assert one.step(td)["next", "truncated"].tolist() == [[True]]


def test_the_fixed_rule_quantizes_at_the_level_nearest_fixed_m2():
    A, B, env = _base(N=2, k_on=0, level_rule="fixed", fixed_m2=float(LEVELS.m2[5]) + 0.01)
    td = env.reset()
    td["action"] = torch.tensor([[1.7], [-0.4]], dtype=F64)
    nxt = env.step(td)["next"]
    assert torch.equal(nxt["m2"][:, 0], LEVELS.m2[5].expand(2))
    assert torch.equal(nxt["level"][:, 0], LEVELS.j[5].expand(2)) and not nxt["sector_violation"].any()
    assert torch.equal(nxt["v"], log_quantize(td["action"], LEVELS.m2[5]))


def test_the_trajectory_rule_uses_R_and_reports_no_violation_where_the_rule_is_met():
    """The env's level is choose_level_trajectory's with the env's R (not I), P and R given in
    float32 are used in the plant's float64; where the rule's level is admissible, no violation."""
    from rl_vs_aqc.quantizer import choose_level_trajectory

    A, B = second_order(torch.full((2,), 1.5), -0.5, 0.4)
    d = design_aqc(A[:1], B[:1])
    x0 = torch.tensor([[1.0, -1.0], [0.5, 2.0]], dtype=F64)
    u = torch.tensor([[2.0], [0.9]], dtype=F64)
    R = torch.diag(torch.tensor([40.0, 0.2], dtype=F64))
    with_R = choose_level_trajectory(u, x0, B, d.P.expand(2, 2, 2), R, 0.5, LEVELS)[0]
    with_I = choose_level_trajectory(u, x0, B, d.P.expand(2, 2, 2), torch.eye(2, dtype=F64), 0.5, LEVELS)[0]
    assert not torch.equal(with_R, with_I)  # R matters at these states
    env = QuantizedPlantEnv(A, B, x0, levels=LEVELS, P=d.P.float(), R=R.float(), k_on=0, T_h=20.0, psi=0.1)
    td = env.reset()
    td["action"] = u
    nxt = env.step(td)["next"]
    assert torch.equal(nxt["m2"][:, 0], LEVELS.m2[with_R]) and not nxt["sector_violation"].any()


def test_specs_and_outputs_take_the_plants_dtype():
    """A float32 plant with float64 levels and a float64 x0: every float output and spec is float32;
    a bounded action spec is [−bound, bound]."""
    A, B = second_order(torch.full((2,), 1.5), -0.5, 0.4)
    d = design_aqc(A[:1], B[:1])
    env = QuantizedPlantEnv(A.float(), B.float(), torch.tensor(PAPER_X0[:2], dtype=F64), levels=LEVELS,
                            P=d.P, k_on=0, action_bound=3.0, T_h=20.0, psi=0.1)
    td = env.reset()
    assert td["observation"].dtype == torch.float32
    td["action"] = torch.full((2, 1), 0.7)
    nxt = env.step(td)["next"]
    assert all(nxt[k].dtype == torch.float32 for k in ("observation", "m2", "v", "applied", "q_s", "reward"))
    spec = env.action_spec
    assert spec.dtype == torch.float32 and spec.space.low.tolist() == [[-3.0], [-3.0]]
    assert spec.space.high.tolist() == [[3.0], [3.0]]
    assert env.reward_spec.dtype == torch.float32 and env.reward_spec.shape == (2, 1)
    free = QuantizedPlantEnv(A, B, levels=None, T_h=20.0, psi=0.1)
    assert free.action_spec.dtype == F64 and isinstance(free.action_spec, Unbounded)
    assert QuantizedPlantEnv(A, B, levels=None, action_bound=1.0, T_h=20.0, psi=0.1).action_spec.dtype == F64
    # the done flags: done and terminated, and truncated only with a horizon
    assert set(free.done_spec.keys()) == {"done", "terminated"}
    horizon = QuantizedPlantEnv(A, B, levels=None, max_steps=5, T_h=20.0, psi=0.1)
    assert set(horizon.done_spec.keys()) == {"done", "terminated", "truncated"}


def test_history_observation_is_the_last_k_frames_of_a_scripted_rollout(tmp_path):
    """``algo.history`` = k: "learner_obs" = the last k frames [x, η(k−1), (ηv)(k−1)] of the plant's own
    episode, oldest first, zeros before its start, restarted by a partial reset; built by hand from
    the steps' own x, ack and applied input of a scripted rollout with loss and early terminations."""
    from helpers import compose_cfg

    from rl_vs_aqc.envs.build import make_train_env, nominal_design
    from rl_vs_aqc.envs.transforms import LEARNER_OBS

    k, N = 3, 3
    cfg, _ = compose_cfg(tmp_path, "scenario=rl", f"algo.history={k}", f"train.n_envs={N}", "train.episode_len=9",
                         "train.p_bar=[0.5,0.5]", "train.T_h=6")
    env = make_train_env(cfg, nominal_design(cfg))
    assert env.observation_spec[LEARNER_OBS].shape == (N, 4 * k)
    td = env.reset()
    frames = [[torch.cat([td["observation"][i], torch.tensor([1.0, 0.0])])] for i in range(N)]
    resets = lost = partial = 0
    for step in range(30):
        for i in range(N):
            want = torch.cat([torch.zeros(4 * max(k - len(frames[i]), 0)), *frames[i][-k:]])
            assert torch.equal(td[LEARNER_OBS][i], want), (step, i)
        # plant 0 is pushed out of ‖x‖ ≤ T_h every few steps (a partial reset), the others are not
        td["action"] = torch.tensor([[40.0 * (-1) ** step], [0.5], [-0.3]])
        full, td = env.step_and_maybe_reset(td)
        nxt = full["next"]
        for i in range(N):
            if nxt["done"][i, 0]:
                resets += 1
                frames[i] = [torch.cat([td["observation"][i], torch.tensor([1.0, 0.0])])]
            else:
                frames[i].append(torch.cat([nxt["observation"][i], nxt["ack"][i].float(), nxt["applied"][i]]))
        lost += int((~nxt["ack"]).sum())
        partial += int(0 < int(nxt["done"].sum()) < N)
        assert torch.equal(nxt[LEARNER_OBS][:, -4:-2], nxt["observation"])  # the newest frame is last
    assert resets >= 3 and partial >= 2 and lost > 0
