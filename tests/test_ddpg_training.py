"""DDPG training, checkpoints and the policy cache, on small budgets."""

import json
import math
from pathlib import Path

import pytest
import torch
from helpers import ROOT, TINY_TRAIN, compose_cfg
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

from rl_vs_aqc.envs.build import make_design, make_plants
from rl_vs_aqc.evaluation.grid import make_grid
from rl_vs_aqc.file_formats import read_trajectories
from rl_vs_aqc.pipeline import run
from rl_vs_aqc.training.loop import CheckpointDamaged, SelectionEvaluator, train, untrained_actor
from rl_vs_aqc.training.policy_cache import PolicyCacheError, get_policy, load_policy


def _design(cfg):
    return make_design(cfg, make_plants(cfg, make_grid([2.0], [0.0], [10], [[1.0, -1.0]], 1)))


def test_resume_continues_exactly(tmp_path):
    cfg, _ = compose_cfg(tmp_path, *TINY_TRAIN)
    design = _design(cfg)
    full = train(cfg, design, tmp_path / "a", progress_bar=False)[0]
    # interrupted after 2 of 4 batches (a checkpoint is written after every batch here) ...
    seen = []
    train(cfg, design, tmp_path / "b", progress_bar=False, stop_after_batches=2, on_checkpoint=seen.append)
    assert seen == [1, 2] and (tmp_path / "b" / "checkpoint.zip").is_file()
    # ... then resumed: the same final weights and curve as the uninterrupted run
    resumed_cfg, _ = compose_cfg(tmp_path, *TINY_TRAIN, "train.resume=true")
    after = []  # (frames, updates) of every batch collected after the resume
    (res,) = train(resumed_cfg, design, tmp_path / "b", progress_bar=False,
                   on_batch=lambda _, mb: after.append((mb.prog.frames, mb.prog.updates)))
    assert res.frames == full.frames == 800 and res.updates == full.updates
    # only the remaining two batches were collected and updated on, from where the checkpoint was
    per_batch = full.updates // 4
    assert res.resumed_from == 400 and full.resumed_from is None
    assert after == [(600, 3 * per_batch), (800, 4 * per_batch)]
    for k, v in full.actor.state_dict().items():
        assert torch.equal(v, res.actor.state_dict()[k]), k
    assert [r["episode_return"] for r in res.curve] == [r["episode_return"] for r in full.curve]


@pytest.mark.slow  # two trainings and a resume: .ci/run runs it after make test (test_resume_continues_exactly stays)
def test_resume_from_a_checkpoint_caught_mid_publish(tmp_path):
    """Killed between torchrl moving the old checkpoint aside and renaming the new one in: the
    moved-aside file is the last complete checkpoint, and resuming from it ends like no crash."""
    cfg, _ = compose_cfg(tmp_path, *TINY_TRAIN)
    design = _design(cfg)
    full = train(cfg, design, tmp_path / "a", progress_bar=False)[0]
    train(cfg, design, tmp_path / "b", progress_bar=False, stop_after_batches=2)
    ckpt = tmp_path / "b" / "checkpoint.zip"
    ckpt.rename(tmp_path / "b" / ".checkpoint.zip.backup-0123")
    resumed, _ = compose_cfg(tmp_path, *TINY_TRAIN, "train.resume=true")
    batches = []
    res = train(resumed, design, tmp_path / "b", progress_bar=False,
                        on_batch=lambda _, mb: batches.append(mb.prog.frames))[0]
    assert res.updates == full.updates and res.resumed_from == 400 and batches == [600, 800]
    for k, v in full.actor.state_dict().items():
        assert torch.equal(v, res.actor.state_dict()[k]), k


@pytest.mark.parametrize("damage", ["flip", "truncate"])
def test_damaged_checkpoint_is_refused(tmp_path, damage):
    cfg, _ = compose_cfg(tmp_path, *TINY_TRAIN)
    design = _design(cfg)
    train(cfg, design, tmp_path / "w", progress_bar=False, stop_after_batches=2)
    path = tmp_path / "w" / "checkpoint.zip"
    data = bytearray(path.read_bytes())
    if damage == "flip":
        data[len(data) // 2] ^= 0xFF
    else:
        data = data[: len(data) // 2]
    path.write_bytes(bytes(data))
    resumed, _ = compose_cfg(tmp_path, *TINY_TRAIN, "train.resume=true")
    with pytest.raises(CheckpointDamaged, match="damaged"):
        train(resumed, design, tmp_path / "w", progress_bar=False)[0]


def test_cache_hit_and_explicit_policy(tmp_path):
    cfg, raw = compose_cfg(tmp_path, *TINY_TRAIN, "scenario=ddpg", "eval.horizon=30", "t_d=[10]")
    first = run(cfg, tmp_path / "run1", raw, progress_bar=False)
    assert first["ddpg"]["trained"] and not first["ddpg"]["cache_hit"]
    second = run(cfg, tmp_path / "run2", raw, progress_bar=False)
    assert not second["ddpg"]["trained"] and second["ddpg"]["cache_hit"]
    assert first["ddpg"]["policy"] == second["ddpg"]["policy"]
    assert [r["iae"] for r in first["records"]] == [r["iae"] for r in second["records"]]
    entry = Path(first["ddpg"]["policy"])
    assert {"actor.pt", "meta.json", "curve.json"} <= {p.name for p in entry.iterdir()}
    # the training run logged its curve to TensorBoard
    (events,) = (tmp_path / "run1" / "tb" / "train").glob("events.out.tfevents*")
    acc = EventAccumulator(str(events.parent))
    acc.Reload()
    tags = set(acc.Tags()["scalars"])
    assert {"train/episode_return", "train/episode_length", "train/loss_value", "train/loss_actor",
            "train/noise_scale", "train/fps", "eval/stable_fraction", "eval/iae", "policy/J0_1",
            "policy/K_g_1"} <= tags
    assert json.loads((entry / "meta.json").read_text())["fingerprint"]["seed"] == 0
    # the second run loaded the policy from the cache and logged its stored curve, the same numbers
    (cached,) = (tmp_path / "run2" / "tb" / "train").glob("events.out.tfevents*")
    acc2 = EventAccumulator(str(cached.parent), size_guidance={"scalars": 0})
    acc2.Reload()
    curve = json.loads((entry / "curve.json").read_text())
    evals = [r for r in curve if "eval_worst_tail" in r]
    assert [e.step for e in acc2.Scalars("eval/worst_tail")] == [r["frames"] for r in evals]
    assert [e.value for e in acc2.Scalars("eval/worst_tail")] == pytest.approx(
        [r["eval_worst_tail"] for r in evals], rel=1e-6)
    assert [e.value for e in acc2.Scalars("train/episode_return")] == pytest.approx(
        [r["episode_return"] for r in curve], rel=1e-6)
    # another training config is another entry; an explicit policy is loaded as it is
    other, _ = compose_cfg(tmp_path, *TINY_TRAIN, "train.tau=0.002")
    assert get_policy(other, _design(other), progress_bar=False).path != entry
    explicit, raw3 = compose_cfg(tmp_path, *TINY_TRAIN, "scenario=ddpg", "eval.horizon=30", "t_d=[10]",
                                 f"policy={entry}")
    third = run(explicit, tmp_path / "run3", raw3, progress_bar=False)
    assert not third["ddpg"]["trained"] and [r["iae"] for r in third["records"]] == [
        r["iae"] for r in first["records"]]


def test_damaged_entry_is_refused(tmp_path):
    cfg, _ = compose_cfg(tmp_path, *TINY_TRAIN)
    entry = get_policy(cfg, _design(cfg), progress_bar=False).path
    data = bytearray((entry / "actor.pt").read_bytes())
    data[-10] ^= 0xFF
    (entry / "actor.pt").write_bytes(bytes(data))
    with pytest.raises(PolicyCacheError, match="checksum"):
        load_policy(entry)


@pytest.mark.parametrize("scenario", ["ddpg_loss", "compare"])
def test_ddpg_scenarios_end_to_end(tmp_path, scenario):
    cfg, raw = compose_cfg(tmp_path, *TINY_TRAIN, f"scenario={scenario}", "eval.horizon=40", "t_d=[10,20]")
    res = run(cfg, tmp_path / "run", raw, progress_bar=False)
    ctrls = {r["controller"] for r in res["records"]}
    assert ctrls == ({"ddpg"} if scenario == "ddpg_loss" else {"aqc", "ac", "ddpg"})
    assert all(r["p_bar"] == (0.3 if scenario == "ddpg_loss" else 0.0) for r in res["records"])
    ddpg = [r for r in res["records"] if r["controller"] == "ddpg"]
    assert len(ddpg) == 6 and all(r["effort"] is not None for r in ddpg)
    traj = read_trajectories(tmp_path / "run")
    assert traj["K"].shape[0] == len(res["records"])  # DDPG's K is its local gain ∂μ/∂x
    assert math.isfinite(res["ddpg"]["train_seconds"])


@pytest.mark.slow  # 50 s: make test stays under 4 minutes; .ci/run runs the slow tests after it
def test_short_training_stabilizes_from_one_x0(tmp_path):
    """A fixed-seed training of well under a minute (the quick preset cut at 19,200 frames, every
    batch evaluated on the selection states) stabilizes the nominal plant from the test x0 [1, −1]
    and beats the untrained actor on IAE."""
    cfg, _ = compose_cfg(tmp_path, "x0=[[1.0,-1.0]]", "train.frames=19200", "train.eval_every=1600", "seed=0")
    design = _design(cfg)
    res = train(cfg, design, tmp_path / "w", progress_bar=False)[0]
    ev = SelectionEvaluator(cfg, design, x0=cfg.x0)  # the test x0, which the selection never saw
    trained, untrained = ev(res.actor), ev(untrained_actor(cfg))
    assert trained["n_stable"] == 1, trained
    assert trained["iae"] < untrained["iae"]


CONCURRENT = """
import json, sys
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf
from rl_vs_aqc.config import validate
from rl_vs_aqc.envs.build import make_design, make_plants
from rl_vs_aqc.evaluation.grid import make_grid
from rl_vs_aqc.training.policy_cache import get_policy
with initialize_config_dir(config_dir=sys.argv[1], version_base="1.3"):
    raw = OmegaConf.to_container(compose("config", overrides=sys.argv[3:]), resolve=True)
raw["policy_cache"] = sys.argv[2]
cfg = validate(raw)
design = make_design(cfg, make_plants(cfg, make_grid([2.0], [0.0], [10], [[1.0, -1.0]], 1)))
e = get_policy(cfg, design, progress_bar=False)
print(json.dumps({"trained": e.trained, "path": str(e.path), "sha": e.meta["actor_sha256"]}))
"""


@pytest.mark.slow  # two processes training: .ci/run runs it after make test
def test_concurrent_jobs_train_once(tmp_path):
    """Two processes asking for the same entry at once: one trains, the other waits and loads it."""
    import subprocess
    import sys
    cache = tmp_path / "policies"
    cmd = [sys.executable, "-c", CONCURRENT, str(ROOT / "conf"), str(cache), *TINY_TRAIN]
    procs = [subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True) for _ in range(2)]
    outs = [json.loads(p.communicate(timeout=300)[0].strip().splitlines()[-1]) for p in procs]
    assert sorted(o["trained"] for o in outs) == [False, True]
    assert outs[0]["path"] == outs[1]["path"] and outs[0]["sha"] == outs[1]["sha"]
    entries = [p for p in cache.iterdir() if p.is_dir()]
    assert len(entries) == 1 and not list(cache.glob("*.partial")) and not list(cache.glob(".*tmp*"))


def test_mirrored_transitions_are_transitions_of_the_plant(tmp_path):
    """Stepping the training env from −x with −u gives −x′ and the same reward and termination."""
    from rl_vs_aqc.envs.build import make_train_env
    from rl_vs_aqc.training.loop import mirrored
    cfg, _ = compose_cfg(tmp_path, "train.n_envs=64")
    design = _design(cfg)
    env = make_train_env(cfg, design)
    td = env.reset()
    x = td["observation"].clone()
    td["action"] = torch.randn(64, 1) * 20
    fwd = env.step(td.clone())
    mir = mirrored(fwd.select("observation", "action", ("next", "observation"), ("next", "reward"),
                              ("next", "terminated")))
    env.base_env._x = -x  # put every plant at −x
    td2 = td.clone()
    td2["observation"], td2["action"] = -x, -td["action"]
    back = env.step(td2)
    torch.testing.assert_close(back["next", "observation"], mir["next", "observation"])
    torch.testing.assert_close(back["next", "reward"], mir["next", "reward"])
    assert torch.equal(back["next", "terminated"], mir["next", "terminated"])
    assert torch.equal(back["next", "m2"], fwd["next", "m2"])


def test_selection_states_are_held_out_from_the_test_x0_and_the_cache_key_ignores_x0(tmp_path):
    """Keep-best and the restart rule judge on the training box's own states: none is (or is near)
    a test x0, they do not move with the run's x0, and neither does the cache key, so a run with
    other x0 reuses the policy; the states cover the box (a Latin hypercube: one per stratum)."""
    import numpy as np

    from rl_vs_aqc.training.loop import selection_states
    from rl_vs_aqc.training.policy_cache import fingerprint_hash, training_fingerprint

    cfg, _ = compose_cfg(tmp_path)
    other, _ = compose_cfg(tmp_path, "x0=[[0.5,0.5],[-1.0,2.0]]")
    states = np.asarray(selection_states(cfg.train, 2))
    test = np.asarray(cfg.x0)
    assert states.shape == (cfg.train.selection_states, 2) == (8, 2)
    assert np.linalg.norm(states[:, None] - test[None], axis=-1).min() > 0.1  # no test x0 among them
    assert np.all((states >= cfg.train.x0_low) & (states <= cfg.train.x0_high))
    strata = np.floor((states - cfg.train.x0_low) / (cfg.train.x0_high - cfg.train.x0_low) * 8)
    assert all(sorted(strata[:, i]) == list(range(8)) for i in range(2))
    for c in (cfg, other):
        ev = SelectionEvaluator(c, _design(c))
        assert ev.parts[0][1].x0.tolist() == states.tolist()  # the same states whatever the test x0
    assert fingerprint_hash(training_fingerprint(cfg)) == fingerprint_hash(training_fingerprint(other))
    assert "x0" not in json.dumps(training_fingerprint(cfg)["selection"])
    reseeded, _ = compose_cfg(tmp_path, "train.selection_seed=1")
    assert selection_states(reseeded.train, 2) != states.tolist()
    assert fingerprint_hash(training_fingerprint(reseeded)) != fingerprint_hash(training_fingerprint(cfg))
    # the shipped seed-0 policy serves a run with other test x0 without training
    shipped, _ = compose_cfg(tmp_path, "scenario=ddpg", "x0=[[0.5,0.5]]")
    got = get_policy(shipped, None)
    assert not got.trained and got.path.parent.name == "zoo"
