"""Learners as modules: DDPG, TD3 and SAC through one loop; training distributions; the ack observation."""

import dataclasses
import json
import math
import subprocess
import sys

import pytest
import torch
import yaml
from helpers import ROOT, TINY_TRAIN, compose_cfg, compose_raw, single_update, transition_batch
from scipy import stats
from tensordict import TensorDict
from torchrl.envs.utils import ExplorationType, set_exploration_type, step_mdp

from rl_vs_aqc.config import ConfigError, learner_names, load_algo, validate, validate_algo
from rl_vs_aqc.envs.build import make_design, make_env, make_plants, make_train_env
from rl_vs_aqc.envs.transforms import LEARNER_OBS, DynamicsSwitch, EpisodeConditions, PacketLoss
from rl_vs_aqc.evaluation.grid import make_grid
from rl_vs_aqc.pipeline import run
from rl_vs_aqc.plant import second_order
from rl_vs_aqc.training.loop import buffer_keys, learner, mirrored, train
from rl_vs_aqc.training.policy_cache import fingerprint_hash, get_policy, training_fingerprint

# the learners with their own module: a tuned recipe (conf/algo/<name>_tuned.yaml) is one of them with
# other values, told by its `defaults` as load_algo tells it (tests/test_config_tree.py composes it)
ALGOS = [n for n in learner_names()
         if "defaults" not in yaml.safe_load((ROOT / "conf" / "algo" / f"{n}.yaml").read_text())]
DIST = ["train.alpha2=[1,5]", "train.p_bar=[0,0.3]", "train.observe_ack=true"]


def _design(cfg):
    return make_design(cfg, make_plants(cfg, make_grid([2.0], [0.0], [10], [[1.0, -1.0]], 1)))


def test_every_algo_yaml_is_its_learners_whole_settings():
    """conf/algo/<name>.yaml names its settings class with _target_ and holds every value (the
    dataclass holds only the types): each loads as that class; a key left out, an unknown key and
    a wrong type are errors naming the key."""
    assert ALGOS == ["ddpg", "sac", "td3"]
    for name in ALGOS:
        raw = yaml.safe_load((ROOT / "conf" / "algo" / f"{name}.yaml").read_text())
        algo = load_algo(name)
        assert algo.name == name and type(algo).__name__ == f"{name.upper()}Config"
        assert dataclasses.asdict(algo) == {k: v for k, v in raw.items() if k != "_target_"}
        assert raw["_target_"] == f"{type(algo).__module__}.{type(algo).__name__}"
    raw = yaml.safe_load((ROOT / "conf" / "algo" / "td3.yaml").read_text())
    for bad, key in (({k: v for k, v in raw.items() if k != "noise_clip"}, "algo.noise_clip"),
                     ({**raw, "nope": 1}, "algo.nope"), ({**raw, "policy_delay": "two"}, "algo.policy_delay"),
                     ({**raw, "_target_": "rl_vs_aqc.config.PlantConfig"}, "algo._target_")):
        with pytest.raises(ConfigError, match=key.replace(".", r"\.")):
            validate_algo(bad)


@pytest.mark.parametrize("algo", ALGOS)
@pytest.mark.parametrize("dist", [False, pytest.param(True, marks=pytest.mark.slow)], ids=["nominal", "randomized_ack"])
def test_each_algorithm_trains_with_finite_losses(tmp_path, algo, dist):
    cfg, _ = compose_cfg(tmp_path, *TINY_TRAIN, f"algo={algo}", *(DIST if dist else []))
    res = train(cfg, _design(cfg), tmp_path / "w", progress_bar=False)[0]
    assert res.frames == 800 and res.updates == 800 * (cfg.algo.updates_per_frame or 1)
    rows = [r for r in res.curve if r["updates"] > 0]
    assert rows and all(math.isfinite(r["loss_value"]) and math.isfinite(r["loss_actor"]) for r in rows)
    assert all(torch.isfinite(v).all() for v in res.actor.state_dict().values())
    assert res.actor.hidden.in_features == (4 if dist else 2)
    assert res.best and ("nominal_n_stable" in res.best) == dist
    if algo == "sac":
        assert all(r["alpha"] > 0 and math.isfinite(r["loss_alpha"]) for r in rows)


def test_td3_updates_the_actor_and_targets_every_policy_delay(tmp_path):
    cfg, _ = compose_cfg(tmp_path, "algo=td3", "algo.policy_delay=3")
    agent = learner(cfg).build(cfg, make_train_env(cfg, _design(cfg)))
    update = single_update(cfg, agent)
    g = torch.Generator().manual_seed(0)
    actor = agent.loss.actor_network_params
    target = agent.loss.target_actor_network_params
    critic = agent.loss.qvalue_network_params
    for i in range(7):
        a0, t0, c0 = actor.clone(), target.clone(), critic.clone()
        out = update(transition_batch(g), i)
        moved = [not all(torch.equal(x, y) for x, y in zip(p.values(True, True), q.values(True, True)))
                 for p, q in ((actor, a0), (target, t0), (critic, c0))]
        assert moved == [i % 3 == 0, i % 3 == 0, True], i
        assert ("loss_actor" in out) == (i % 3 == 0)


def test_sac_actor_average_is_the_polyak_recursion(tmp_path):
    """θ̄ after 20 updates against θ̄_k = (1 − τ) θ̄_{k−1} + τ θ_k computed here in float64 from the
    actor's weights after each update; the candidate is its deterministic policy; without
    algo.average_actor there is none."""
    cfg, _ = compose_cfg(tmp_path, "algo=sac", "train.tau=0.1")
    agent = learner(cfg).build(cfg, make_train_env(cfg, _design(cfg)))
    update, net = single_update(cfg, agent), agent.average
    online = dict(agent.policy.module[0].module[0].named_parameters())
    ref = {k: v.detach().double().clone() for k, v in online.items()}
    g = torch.Generator().manual_seed(0)
    for i in range(20):
        update(transition_batch(g), i)
        for k, v in online.items():
            ref[k] = 0.9 * ref[k] + 0.1 * v.detach().double()
    for k, v in net.named_parameters():
        torch.testing.assert_close(v.double(), ref[k], atol=1e-6, rtol=0, msg=k)
        assert not torch.allclose(v, online[k]), k
    x = torch.randn(16, 2, generator=g) * 3
    torch.testing.assert_close(agent.target_actor()(x), net.deterministic()(x))
    plain, _ = compose_cfg(tmp_path, "algo=sac", "algo.average_actor=false")
    bare = learner(plain).build(plain, make_train_env(plain, _design(plain)))
    assert bare.target_actor is None and bare.average is None


def test_sac_noise_free_policy_is_tanhnormal_deterministic_sample(tmp_path):
    cfg, _ = compose_cfg(tmp_path, "algo=sac")
    agent = learner(cfg).build(cfg, make_train_env(cfg, _design(cfg)))
    x = torch.randn(8, 2) * 3
    with set_exploration_type(ExplorationType.DETERMINISTIC), torch.no_grad():
        det = agent.policy(TensorDict({"observation": x}, batch_size=[8]))["action"]
    torch.testing.assert_close(agent.actor()(x), det)
    with set_exploration_type(ExplorationType.RANDOM), torch.no_grad():
        rnd = agent.policy(TensorDict({"observation": x}, batch_size=[8]))["action"]
    assert not torch.allclose(rnd, det) and bool((rnd.abs() <= cfg.train.u_max).all())


def _conditions(env) -> EpisodeConditions:
    return next(tr for tr in env.transform if isinstance(tr, EpisodeConditions))


def test_randomized_training_draws_what_it_says(tmp_path):
    """α2 ~ U[1, 5], t_d ~ U{10..30}, p̄ ~ U[0, 0.3] per episode; the plant switches to A_w(α2) at t_d,
    and loses packets at the drawn rate on a fresh channel stream each episode."""
    cfg, _ = compose_cfg(tmp_path, "train.n_envs=400", "train.alpha2=[1,5]", "train.p_bar=[0,0.3]",
                         "train.T_h=1e12", "eval.x_div=1e30")  # no plant ends within the 40 steps
    env = make_train_env(cfg, _design(cfg))
    cond = _conditions(env)
    switch = next(tr for tr in env.transform if isinstance(tr, DynamicsSwitch))
    loss = next(tr for tr in env.transform if isinstance(tr, PacketLoss))
    a2, td_, pb, acks = [], [], [], []
    for _ in range(3):
        td = env.reset()
        a2.append(cond.alpha2.clone())
        td_.append(cond.t_d.clone())
        pb.append(cond.p_bar.clone())
        A_w, _ = second_order(cond.alpha2, -0.5, 0.4, dtype=torch.float32)
        torch.testing.assert_close(switch.A_w, A_w)
        assert torch.equal(switch.t_d.squeeze(-1), cond.t_d)
        torch.testing.assert_close(loss.p_bar.squeeze(-1), cond.p_bar)
        eta = []
        for _ in range(40):
            td["action"] = torch.zeros(400, 1)
            x = td["observation"]
            k = td["k"].squeeze(-1)
            td = env.step(td)
            nxt = td["next"]
            # zero input: x(k+1) = A_σ(k) x(k), σ switching at the drawn t_d
            A_nom, _ = second_order(1.5, -0.5, 0.4, dtype=torch.float32)
            A = torch.where((k >= cond.t_d)[:, None, None], A_w, A_nom)
            assert not bool(nxt["done"].any())
            torch.testing.assert_close(nxt["observation"], (A @ x.unsqueeze(-1)).squeeze(-1))
            eta.append(nxt["ack"].squeeze(-1))
            td = step_mdp(td)
        acks.append(torch.stack(eta, 1))
    a2, td_, pb = torch.cat(a2), torch.cat(td_), torch.cat(pb)
    assert 1 <= float(a2.min()) and float(a2.max()) <= 5
    assert stats.kstest(a2.numpy(), stats.uniform(1, 4).cdf).pvalue > 1e-3
    assert set(td_.tolist()) == set(range(10, 31))
    assert 0 <= float(pb.min()) and float(pb.max()) <= 0.3
    assert stats.kstest(pb.numpy(), stats.uniform(0, 0.3).cdf).pvalue > 1e-3
    # realised loss rate against the drawn p̄ over the first episode's 40 steps
    rate = 1 - acks[0].double().mean(1)
    slope = stats.linregress(pb[:400].numpy(), rate.numpy()).slope
    assert 0.8 < slope < 1.2
    # a fresh stream each episode: a plant's channel draws differ between episodes
    assert not torch.equal(acks[0], acks[1])
    assert cond.episodes >= 1200


def test_nominal_training_has_no_conditions(tmp_path):
    cfg, _ = compose_cfg(tmp_path)
    env = make_train_env(cfg, _design(cfg))
    assert not any(isinstance(tr, (EpisodeConditions, PacketLoss, DynamicsSwitch)) for tr in env.transform)
    assert LEARNER_OBS not in env.observation_spec.keys()


def test_ack_observation_is_the_channels_ack_and_the_applied_input(tmp_path):
    cfg, _ = compose_cfg(tmp_path, "train.observe_ack=true", "scenario=rl_loss", "p_bar=0.4")
    grid = make_grid([2.0], [0.4], [10], [[1.0, -1.0], [2.0, 1.0]], 8)
    plants = make_plants(cfg, grid)
    env = make_env(cfg, grid, plants, make_design(cfg, plants), "ddpg")
    td = env.reset()
    obs0 = td[LEARNER_OBS]
    torch.testing.assert_close(obs0[:, :2], td["observation"])
    assert bool((obs0[:, 2] == 1).all()) and bool((obs0[:, 3] == 0).all())  # η = 1, nothing applied yet
    g = torch.Generator().manual_seed(3)
    n_lost = 0
    for _ in range(30):
        td["action"] = torch.randn(len(grid), 1, generator=g, dtype=torch.float64) * 0.5
        td = env.step(td)
        nxt = td["next"]
        obs = nxt[LEARNER_OBS]
        torch.testing.assert_close(obs[:, :2], nxt["observation"])
        assert torch.equal(obs[:, 2], nxt["ack"].squeeze(-1).to(obs.dtype))
        torch.testing.assert_close(obs[:, 3:], nxt["applied"])
        n_lost += int((~nxt["ack"]).sum())
        td = env._step_mdp(td)
        assert torch.equal(td[LEARNER_OBS], obs)
    assert n_lost > 0


@pytest.mark.parametrize("frames", [1, 3])
def test_mirrored_ack_transitions_keep_the_ack(tmp_path, frames):
    """[x, η, ηv] → [−x, η, −ηv], in each of the k frames of ``algo.history`` (1: ``train.observe_ack``)."""
    obs = "train.observe_ack=true" if frames == 1 else f"algo.history={frames}"
    cfg, _ = compose_cfg(tmp_path, obs, "train.p_bar=[0.5,0.5]", "train.n_envs=16")
    env = make_train_env(cfg, _design(cfg))
    td = env.reset()
    for _ in range(frames):  # every frame filled
        td["action"] = torch.randn(16, 1) * 10
        td = env._step_mdp(env.step(td))
    td["action"] = torch.randn(16, 1) * 10
    data = env.step(td).select(*buffer_keys(cfg))
    mir = mirrored(data, LEARNER_OBS, 2)
    for key in (LEARNER_OBS, ("next", LEARNER_OBS)):
        o, mo = data[key], mir[key]
        assert o.shape == (16, 4 * frames) and (o[:, 2::4] == 1).any() and (o[:, 2::4] == 0).any()
        for f in range(frames):
            torch.testing.assert_close(mo[:, 4 * f:4 * f + 2], -o[:, 4 * f:4 * f + 2])
            torch.testing.assert_close(mo[:, 4 * f + 2], o[:, 4 * f + 2])
            torch.testing.assert_close(mo[:, 4 * f + 3], -o[:, 4 * f + 3])
    torch.testing.assert_close(mir["action"], -data["action"])


@pytest.mark.slow  # make test stays under 4 minutes; .ci/run runs the slow tests after it
@pytest.mark.parametrize(("algo", "compiled"), [("td3", False), ("sac", False), ("td3", True)])
def test_resume_is_exact_for(tmp_path, algo, compiled):
    """Interrupted after 2 of 4 batches, then resumed: the remaining 2 batches only are collected and
    their updates only are made, and the weights and curve equal the uninterrupted run's (with
    ``train.compile`` too: TD3's two compiled losses, its delay and the compiled Adam steps)."""
    over = [*TINY_TRAIN, f"algo={algo}", "train.alpha2=[1,5]", "train.p_bar=[0,0.3]",
            f"train.compile={str(compiled).lower()}"]
    cfg, _ = compose_cfg(tmp_path, *over)
    design = _design(cfg)
    full = train(cfg, design, tmp_path / "a", progress_bar=False)[0]
    train(cfg, design, tmp_path / "b", progress_bar=False, stop_after_batches=2)
    resumed, _ = compose_cfg(tmp_path, *over, "train.resume=true")
    seen = []
    (res,) = train(resumed, design, tmp_path / "b", progress_bar=False,
                   on_batch=lambda _, mb: seen.append((mb.prog.frames, mb.prog.updates)))
    upf = cfg.algo.updates_per_frame or 1
    assert seen == [(600, 600 * upf), (800, 800 * upf)] and res.resumed_from == 400
    assert res.updates == full.updates == 800 * upf
    for k, v in full.actor.state_dict().items():
        assert torch.equal(v, res.actor.state_dict()[k]), k
    assert [r["episode_return"] for r in res.curve] == [r["episode_return"] for r in full.curve]
    # the target actor (TD3's; SAC's Polyak average of its actor) is checkpointed too
    assert [r.get("eval_target_worst_tail") for r in res.curve] == [r.get("eval_target_worst_tail") for r in full.curve]
    assert any("eval_target_worst_tail" in r for r in res.curve)


def test_algorithm_and_distribution_enter_the_cache_key(tmp_path):
    base, _ = compose_cfg(tmp_path)
    keys = {fingerprint_hash(training_fingerprint(c)) for c in (
        base, base.for_learner("td3"), base.for_learner("sac"),
        compose_cfg(tmp_path, "algo=td3", "algo.policy_delay=3")[0],
        compose_cfg(tmp_path, "train.alpha2=[1,5]")[0], compose_cfg(tmp_path, "train.p_bar=[0,0.3]")[0],
        compose_cfg(tmp_path, "train.observe_ack=true")[0])}
    assert len(keys) == 7
    # every value of the train and algo groups, at its default or not, but those that cannot change
    # the trained policy (resume, checkpoint_every, jobs, algo.search: what a tuning may vary) and
    # train.compile, algo.history, algo.hidden, algo.residual(_bound) and algo.recurrent, which name
    # themselves only when not the paper's (the other entries, the zoo's among them, keep their keys)
    fp = training_fingerprint(base)
    assert fp["algo"] == {k: v for k, v in dataclasses.asdict(base.algo).items()
                          if k not in ("history", "hidden", "residual", "residual_bound", "recurrent", "search")}
    assert fp["algo"]["name"] == "ddpg"
    assert set(fp["train"]) == {f.name for f in dataclasses.fields(base.train)} - {
        "resume", "checkpoint_every", "jobs", "compile"}
    assert fp["train"] == {k: v for k, v in dataclasses.asdict(base.train).items() if k in fp["train"]}
    compiled = training_fingerprint(compose_cfg(tmp_path, "train.compile=true")[0])
    assert "compile" not in fp and compiled == {**fp, "compile": True}


@pytest.mark.parametrize("override,key,allowed", [
    ("train.alpha2=[5,1]", "train.alpha2", "lo ≤ hi"), ("train.alpha2=[0,2]", "train.alpha2", "α2 > 0"),
    ("train.p_bar=[0,1]", "train.p_bar", "[0, 1)"), ("train.p_bar=[-0.1,0.2]", "train.p_bar", "[0, 1)"),
    ("train.p_bar=[0.1,0.2,0.3]", "train.p_bar", "range [lo, hi]"),
    ("algo.policy_delay=0", "algo.policy_delay", "≥ 1"),
])
def test_bad_distribution_values_are_refused(override, key, allowed):
    over = ["algo=td3"] if key.startswith("algo") else []
    with pytest.raises(ConfigError) as e:
        validate(compose_raw(*over, override))
    assert str(e.value).startswith(f"{key}=") and allowed in str(e.value)


def test_cli_bad_range_one_line_exit_2(tmp_path):
    p = subprocess.run([sys.executable, "train.py", "scenario=rl", "algo=sac", "train.alpha2=[5,1]",
                        f"hydra.run.dir={tmp_path / 'run'}"], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert p.returncode == 2 and "Traceback" not in p.stderr
    lines = [ln for ln in p.stderr.strip().splitlines() if ln]
    assert len(lines) == 1 and lines[0] == "error: train.alpha2=[5.0, 1.0]: must have lo ≤ hi"


@pytest.mark.slow  # make test stays under 4 minutes; .ci/run runs the slow tests after it
def test_learners_side_by_side(tmp_path):
    cfg, raw = compose_cfg(tmp_path, *TINY_TRAIN, "scenario=compare", "scenario.controllers=[aqc,ddpg,td3,sac]",
                           "eval.horizon=40", "t_d=[10]", "seeds=[0,1]")
    res = run(cfg, tmp_path / "run", raw, progress_bar=False)
    by = {}
    for r in res["records"]:
        by.setdefault(r["controller"], []).append(r)
    assert sorted(by) == ["aqc", "ddpg", "sac", "td3"]
    for c in ("ddpg", "td3", "sac"):
        assert sorted({r["train_seed"] for r in by[c]}) == [0, 1] and len(by[c]) == 6
    assert all(r["train_seed"] is None for r in by["aqc"])
    assert [p["algo"] for p in res["policies"]] == ["ddpg", "ddpg", "td3", "td3", "sac", "sac"]
    assert len({p["policy"] for p in res["policies"]}) == 6 and res["ddpg"]["algo"] == "ddpg"
    assert (tmp_path / "run" / "tb" / "td3" / "seed0" / "train").is_dir()


@pytest.mark.slow  # make test stays under 4 minutes; .ci/run runs the slow tests after it
def test_cli_randomized_ack_training_records_its_distribution(tmp_path):
    """The issue's command, on a tiny budget: trains, evaluates, and its cache entry says what it
    was trained on."""
    out, cache = tmp_path / "run", tmp_path / "policies"
    p = subprocess.run([sys.executable, "train.py", "scenario=rl", "algo=ddpg", "train.alpha2=[1,5]",
                        "train.p_bar=[0,0.3]", "train.observe_ack=true", *TINY_TRAIN, "eval.horizon=40",
                        f"policy_cache={cache}", f"hydra.run.dir={out}"],
                       cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr[-2000:]
    m = json.loads((out / "metrics.json").read_text())
    assert {r["controller"] for r in m["records"]} == {"ddpg"} and len(m["records"]) == 15
    meta = json.loads((next(d for d in cache.iterdir() if d.is_dir()) / "meta.json").read_text())
    train = meta["fingerprint"]["train"]
    assert train["alpha2"] == [1.0, 5.0] and train["p_bar"] == [0.0, 0.3] and train["observe_ack"] is True
    assert meta["n"] == 4 and meta["algo"] == "ddpg"
    # the entry loads for evaluation only with the observation it was trained on
    with pytest.raises(ConfigError, match="observe_ack"):
        validate(compose_raw("scenario=rl", f"policy={cache / meta['key']}"))
    cfg, _ = compose_cfg(tmp_path, "scenario=rl", *DIST, *TINY_TRAIN, "eval.horizon=40")
    assert get_policy(dataclasses.replace(cfg, policy_cache=str(cache)), _design(cfg)).trained is False


@pytest.mark.slow  # make test stays under 4 minutes; .ci/run runs the slow tests after it
def test_restart_abandons_a_failing_attempt_and_resumes_exactly(tmp_path):
    """restart_at=400, attempts=2, evaluations every 200 frames: the tiny training's first three
    evaluations leave tails ~1e6 (> restart_tail = 1), so at 600 frames a second attempt (fresh
    networks, another seed) trains frames 600–1200; killed inside it and resumed, it ends with the
    uninterrupted run's weights."""
    over = [*TINY_TRAIN, "train.frames=1200", "train.eval_every=200", "train.restart_at=400", "train.attempts=2"]
    cfg, _ = compose_cfg(tmp_path, *over)
    design = _design(cfg)
    full = train(cfg, design, tmp_path / "a", progress_bar=False)[0]
    assert [r["attempt"] for r in full.curve] == [0, 0, 0, 1, 1, 1] and full.frames == 1200
    one, _ = compose_cfg(tmp_path, *TINY_TRAIN, "train.frames=1200", "train.eval_every=200")
    plain = train(one, design, tmp_path / "p", progress_bar=False)[0]
    assert [r["episode_return"] for r in plain.curve[:3]] == [r["episode_return"] for r in full.curve[:3]]
    assert plain.curve[3]["episode_return"] != full.curve[3]["episode_return"]  # fresh networks from 600 on
    train(cfg, design, tmp_path / "b", progress_bar=False, stop_after_batches=5)
    resumed, _ = compose_cfg(tmp_path, *over, "train.resume=true")
    res = train(resumed, design, tmp_path / "b", progress_bar=False)[0]
    for k, v in full.actor.state_dict().items():
        assert torch.equal(v, res.actor.state_dict()[k]), k
    assert [r["episode_return"] for r in res.curve] == [r["episode_return"] for r in full.curve]
    # attempts=1: no restart whatever restart_at says
    once, _ = compose_cfg(tmp_path, *TINY_TRAIN, "train.restart_at=400")
    assert {r["attempt"] for r in train(once, design, tmp_path / "c", progress_bar=False)[0].curve} == {0}


def test_an_attempt_near_the_verdict_once_in_three_evaluations_is_not_restarted(tmp_path, monkeypatch):
    import rl_vs_aqc.training.loop as loop

    calls = []

    def verdict(self, policy, members):  # every third evaluation brings every x0 near 0 (tail 0.5 < restart_tail)
        calls.append(1)
        return [{"n_stable": 0, "stable_fraction": 0.0, "worst_tail": 0.5 if len(calls) % 3 == 0 else 1e6,
                 "iae": 1.0}]

    monkeypatch.setattr(loop.SelectionEvaluator, "many", verdict)
    cfg, _ = compose_cfg(tmp_path, *TINY_TRAIN, "train.frames=1600", "train.restart_at=200", "train.attempts=3",
                         "train.eval_every=200", "train.eval_target=false",
                         "train.updates_per_frame=0.25")  # the verdicts are given: a quarter of the updates
    res = train(cfg, _design(cfg), tmp_path / "w", progress_bar=False)[0]
    assert {r["attempt"] for r in res.curve} == {0} and len(calls) == 8 and res.best["frames"] == 600


@pytest.mark.parametrize("nominal_tail, attempts", [(0.05, {0}), (1e6, {0, 1, 2})])
def test_restarts_judge_the_nominal_plant_not_the_distributions_corners(tmp_path, monkeypatch, nominal_tail,
                                                                       attempts):
    """A randomized distribution's corners (here always diverging) do not make an attempt hopeless
    while it stabilizes the nominal plant; a nominal failure still does."""
    import rl_vs_aqc.training.loop as loop

    def verdict(self, policy, members):
        return [{"n_stable": 3, "stable_fraction": 0.2, "worst_tail": 1e6, "iae": 1.0, "nominal_n_stable": 3,
                 "nominal_worst_tail": nominal_tail}]

    monkeypatch.setattr(loop.SelectionEvaluator, "many", verdict)
    cfg, _ = compose_cfg(tmp_path, *TINY_TRAIN, "train.frames=2400", "train.restart_at=600", "train.attempts=3",
                         "train.eval_every=200", "train.eval_target=false",
                         "train.updates_per_frame=0.25")  # the verdicts are given: a quarter of the updates
    res = train(cfg, _design(cfg), tmp_path / "w", progress_bar=False)[0]
    assert {r["attempt"] for r in res.curve} == attempts


def test_the_evaluators_nominal_tail_is_the_nominal_evaluation(tmp_path):
    from rl_vs_aqc.controllers.networks import Actor
    from rl_vs_aqc.training.loop import SelectionEvaluator

    nominal, _ = compose_cfg(tmp_path, "eval.horizon=60")
    randomized, _ = compose_cfg(tmp_path, "eval.horizon=60", "train.alpha2=[1,4]", "train.p_bar=[0,0.3]")
    torch.manual_seed(0)
    actor = Actor(2, 1, last_init=None)
    with torch.no_grad():  # a gain near K_g: stable on the nominal plant, not on every corner
        actor.hidden.weight.mul_(0.5)
    a = SelectionEvaluator(nominal, _design(nominal))(actor)
    b = SelectionEvaluator(randomized, _design(randomized))(actor)
    assert "nominal_worst_tail" not in a and b["nominal_worst_tail"] == pytest.approx(a["worst_tail"], rel=1e-12)
    assert b["nominal_n_stable"] == a["n_stable"] and b["worst_tail"] >= b["nominal_worst_tail"]
    assert b["worst_tail"] != b["nominal_worst_tail"]  # the corners differ, so the two tails are two numbers


@pytest.mark.parametrize("algo", ["ddpg", pytest.param("td3", marks=pytest.mark.slow)])
def test_target_actor_candidate_has_the_target_weights_and_can_be_kept(tmp_path, algo):
    cfg, _ = compose_cfg(tmp_path, f"algo={algo}")
    agent = learner(cfg).build(cfg, make_train_env(cfg, _design(cfg)))
    update = single_update(cfg, agent)
    g = torch.Generator().manual_seed(0)
    for i in range(30):
        update(transition_batch(g), i)
    target = agent.target_actor().state_dict()
    params = agent.loss.target_actor_network_params
    for name, val in target.items():
        assert torch.equal(val, params.get(("module", *name.split(".")))), name
    assert not torch.equal(target["out.weight"], agent.actor().state_dict()["out.weight"])
    # with train.eval_target the curve records the target's evaluation and the kept one names its candidate
    cfg, _ = compose_cfg(tmp_path, *TINY_TRAIN, f"algo={algo}", "train.eval_target=true")
    res = train(cfg, _design(cfg), tmp_path / "w", progress_bar=False)[0]
    assert all("eval_target_worst_tail" in r for r in res.curve if "eval_worst_tail" in r)
    assert res.best["candidate"] in ("online", "target")
    kept = [r for r in res.curve if r["frames"] == res.best["frames"]][0]
    tail = kept["eval_worst_tail"] if res.best["candidate"] == "online" else kept["eval_target_worst_tail"]
    assert tail == res.best["worst_tail"]


def test_keep_best_keeps_the_best_evaluation_not_the_last(tmp_path, monkeypatch):
    """A scripted sequence of evaluations: the best (most stable x0, then the smaller tail) is kept
    with the actor it evaluated, though later evaluations are worse or tie on stability."""
    import rl_vs_aqc.training.loop as loop

    script = [(1, 5.0), (3, 0.05), (3, 0.2), (2, 0.01)]  # (n_stable, worst tail) per evaluation
    seen = []

    def verdict(self, policy, members):
        n, tail = script[len(seen)]
        seen.append({k: v[0].detach().clone() for k, v in policy.params.items()})
        return [{"n_stable": n, "stable_fraction": n / 3, "worst_tail": tail, "iae": 1.0}]

    monkeypatch.setattr(loop.SelectionEvaluator, "many", verdict)
    cfg, _ = compose_cfg(tmp_path, *TINY_TRAIN, "train.frames=800", "train.eval_every=200", "train.eval_target=false",
                         "train.restart_at=0")
    res = train(cfg, _design(cfg), tmp_path / "w", progress_bar=False)[0]
    assert len(seen) == 4 and res.best["frames"] == 400 and res.best["worst_tail"] == 0.05
    for k, v in seen[1].items():
        assert torch.equal(res.actor.state_dict()[k], v), k
    assert not torch.equal(res.actor.state_dict()["out.weight"], seen[3]["out.weight"])  # not the last


def test_quick_preset_length_and_restart_horizon_are_the_learners_own(tmp_path):
    """TD3's delayed actor learns at half DDPG's pace: its quick preset trains 120k frames with
    restarts after 36k (DDPG and SAC 80k, 24k); a learner beside the one algo= names gets its own,
    unless train.frames or train.restart_at was set."""
    ddpg, _ = compose_cfg(tmp_path)
    td3, _ = compose_cfg(tmp_path, "algo=td3")
    assert (ddpg.train.frames, ddpg.train.restart_at) == (80_000, 24_000)
    assert (td3.train.frames, td3.train.restart_at) == (120_000, 36_000)
    side = ddpg.for_learner("td3")
    assert (side.algo.name, side.train.frames, side.train.restart_at) == ("td3", 120_000, 36_000)
    assert ddpg.for_learner("sac").train.frames == 80_000 and td3.for_learner("ddpg").train.frames == 80_000
    set_by_user, _ = compose_cfg(tmp_path, "train.frames=4000")
    assert set_by_user.for_learner("td3").train.frames == 4000
    paper, _ = compose_cfg(tmp_path, "train=paper", "algo=td3")
    assert paper.train.frames == 750_000 and paper.for_learner("sac").train.frames == 750_000


def test_the_buffer_holds_what_a_training_writes_and_trains_as_a_full_size_one(tmp_path, monkeypatch):
    """The storage allocates min(buffer_size, the frames a training writes: twice with the mirror),
    and a training on it is the one on a storage of the full ``buffer_size``: the same weights and
    curve (a capacity below what is written would overwrite transitions and change both)."""
    from rl_vs_aqc.training import loop

    cfg, _ = compose_cfg(tmp_path, *TINY_TRAIN, "algo.history=2", "train.frames=700")  # 4 batches of 200
    t = cfg.train
    assert loop.make_replay_buffer(t, "cpu")._storage.max_size == 1600 and t.mirror
    no_mirror = dataclasses.replace(t, mirror=False)
    assert loop.make_replay_buffer(no_mirror, "cpu")._storage.max_size == 800
    assert loop.make_replay_buffer(dataclasses.replace(t, buffer_size=1000), "cpu")._storage.max_size == 1000
    capped = train(cfg, _design(cfg), tmp_path / "a", progress_bar=False)[0]
    full = loop.TensorDictReplayBuffer
    monkeypatch.setattr(loop, "make_replay_buffer", lambda t, device: full(
        storage=loop.LazyTensorStorage(t.buffer_size, device=device), sampler=loop.RandomSampler(),
        batch_size=t.batch_size))
    wide = train(cfg, _design(cfg), tmp_path / "b", progress_bar=False)[0]
    for k, v in capped.actor.state_dict().items():
        assert torch.equal(v, wide.actor.state_dict()[k]), k
    assert [{k: v for k, v in r.items() if k != "seconds"} for r in capped.curve] == [
        {k: v for k, v in r.items() if k != "seconds"} for r in wide.curve]


@pytest.mark.parametrize("algo", ["ddpg", pytest.param("td3", marks=pytest.mark.slow),
                                  pytest.param("sac", marks=pytest.mark.slow)])
def test_the_hidden_width_sizes_every_network_and_names_itself_when_not_the_papers(tmp_path, algo):
    """``algo.hidden`` = h: the actor x → h → m (SAC's head 2m), the critic's state path 2h → h and its
    action path h; the cache key names h only when it is not the paper's 25, and the entry loads
    back with its width (a loader that assumed 25 fails)."""
    from rl_vs_aqc.training.policy_cache import load_policy

    base, _ = compose_cfg(tmp_path, "scenario=rl", f"algo={algo}")
    cfg, _ = compose_cfg(tmp_path, "scenario=rl", f"algo={algo}", "algo.hidden=7", *TINY_TRAIN, "train.restart_at=0")
    assert "hidden" not in training_fingerprint(base)["algo"] and training_fingerprint(cfg)["algo"]["hidden"] == 7
    agent = learner(cfg).build(cfg, make_train_env(cfg, _design(cfg)))
    shapes = sorted(tuple(p.shape[-2:]) for p in agent.loss.parameters() if p.dim() >= 2)
    m = 2 if algo == "sac" else 1
    assert (7, 2) in shapes and (m, 7) in shapes and (14, 2) in shapes and (7, 14) in shapes and (7, 1) in shapes
    assert all(w in (1, 2, 7, 14) for s in shapes for w in s)
    entry = get_policy(cfg, _design(cfg), progress_bar=False)
    actor, _ = load_policy(entry.path)
    assert actor.hidden.out_features == 7
    torch.testing.assert_close(actor(torch.ones(3, 2)), entry.actor(torch.ones(3, 2)))
    with pytest.raises(ConfigError, match=r"algo\.hidden"):
        validate(compose_raw("scenario=rl", f"algo={algo}", "algo.hidden=0"))
