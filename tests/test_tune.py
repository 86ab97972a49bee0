"""``experiment=tune`` (issue #25, a tuned recipe): the validation objective by hand, its grid disjoint
from every test grid (refused when it is not), the learner's own search keys, the tuned recipe's yaml."""

import datetime
import json
import math
import subprocess
import sys
from types import SimpleNamespace

import optuna
import pytest
import yaml
from helpers import ROOT, TINY_TRAIN, compose_raw
from omegaconf import OmegaConf

from rl_vs_aqc.config import ConfigError, validate
from rl_vs_aqc.random_streams import stream_keys
from rl_vs_aqc.report import tune

TESTS = ("table1", "learners")


def _cfg(*overrides):
    return validate(compose_raw(*overrides))


def test_the_validation_grid_shares_no_cell_axis_with_the_test_grids():
    """α2, t_d, x0 and the channel streams of experiment=tune against those of Table 1 and the learners
    experiment, computed here from the composed configs (not by check_disjoint): no value in common."""
    val = _cfg("experiment=tune", "algo=td3")
    assert val.alpha2 == (1.5, 2.5, 3.5, 4.5) and val.p_bar == (0.0, 0.15, 0.3) and val.train_seeds == (0, 1, 2)
    tests = {name: _cfg(f"experiment={name}") for name in TESTS}
    for name, test in tests.items():
        assert not set(val.alpha2) & set(test.alpha2), name
        assert not set(val.t_d) & set(test.t_d), name
        assert not {tuple(x) for x in val.x0} & {tuple(x) for x in test.x0}, name
        mine = set(stream_keys(val.seed, range(val.eval.n_seeds)).tolist())
        theirs = set(stream_keys(test.seed, range(test.eval.n_seeds)).tolist())
        assert len(mine) == val.eval.n_seeds and len(theirs) == test.eval.n_seeds and not mine & theirs, name
    tune.check_disjoint(val, tests)  # and the check agrees


@pytest.mark.parametrize("override, key", [("alpha2=[2.5,3]", "alpha2"), ("t_d=[12,20]", "t_d"),
                                           ("x0=[[2.0,1.0]]", "x0"), ("seed=0", "seed")])
def test_a_validation_grid_touching_a_test_grid_is_refused(override, key):
    val = _cfg("experiment=tune", "algo=td3", override)
    with pytest.raises(ConfigError, match=rf"^{key}="):
        tune.check_disjoint(val, {name: _cfg(f"experiment={name}") for name in TESTS})


def test_a_continued_study_seeds_its_sampler_past_the_trials_it_holds(tmp_path):
    """study_seed: the base on an empty study, base + its trials after; with the seed fixed instead,
    a rerun's TPE start-up repeats the first run's draws (the defect this seed avoids)."""
    from rl_vs_aqc.config import study_seed

    storage = f"sqlite:///{tmp_path / 'optuna.db'}"
    objective = lambda t: t.suggest_float("x", 0.0, 1.0)  # noqa: E731

    def run(seed):
        study = optuna.create_study(storage=storage, study_name="tune_td3", load_if_exists=True,
                                    sampler=optuna.samplers.TPESampler(seed=seed))
        study.optimize(objective, n_trials=2)
        return [t.params["x"] for t in study.trials]

    assert study_seed(storage, "tune_td3", 0) == 0
    first = run(study_seed(storage, "tune_td3", 0))
    assert study_seed(storage, "tune_td3", 0) == 2 and study_seed(storage, "other", 5) == 5
    xs = run(study_seed(storage, "tune_td3", 0))
    assert xs[:2] == first and len(set(xs)) == 4
    assert run(0)[4:] == first  # a fixed seed draws the first run's values again
    from hydra import compose, initialize_config_dir

    with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base="1.3"):
        cfg = compose("config", overrides=["experiment=tune", "algo=td3", f"hydra.sweep.dir={tmp_path}"],
                      return_hydra_config=True)
    assert cfg.hydra.sweeper.sampler.seed == 6  # what the sweep's TPE gets: the study holds 6 trials


def test_a_studys_cost_counts_its_completed_trials_minutes():
    """Minutes from Optuna's start and completion times, completed trials only (a failed trial, or
    one cut off while running, counted apart and not timed)."""
    start = datetime.datetime(2026, 12, 24, 18, 0)
    trials = []
    for minutes, state in [(4, "COMPLETE"), (10, "COMPLETE"), (30, "FAIL"), (7, "COMPLETE"), (None, "RUNNING")]:
        end = start + datetime.timedelta(minutes=minutes) if minutes else None
        trials.append(SimpleNamespace(state=optuna.trial.TrialState[state], datetime_start=start,
                                      datetime_complete=end))
    cost = tune.study_cost(trials)
    assert cost == {"completed": 3, "not_completed": 2, "hours": 21 / 60, "median_min": 7.0, "min_min": 4.0,
                    "max_min": 10.0}
    assert math.isnan(tune.study_cost([])["median_min"])


@pytest.mark.slow  # make test stays under 4 minutes; .ci/run runs the slow tests after it
def test_the_cli_refuses_it_before_a_trial_trains(tmp_path):
    p = subprocess.run([sys.executable, "train.py", "-m", "experiment=tune", "algo=ddpg", "alpha2=[3]",
                        f"hydra.sweep.dir={tmp_path / 'sweep'}", f"policy_cache={tmp_path / 'policies'}"],
                       cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert p.returncode == 2 and "alpha2=[3.0]" in p.stderr and "table1" in p.stderr
    assert not (tmp_path / "policies").exists()


def _rec(alpha2, p_bar, train_seed, channel_seed, stable, t_d=12):
    return {"controller": "td3", "alpha2": alpha2, "p_bar": p_bar, "train_seed": train_seed,
            "channel_seed": channel_seed, "stable": stable, "t_d": t_d}


def test_the_objective_is_the_mean_cell_p_check():
    """Two cells: (1.5, 0): seed 0 stable at both t_d, seed 1 not at one → 1/2; (1.5, 0.3) over 2
    seeds × 2 channel streams, three of four trials stable → 3/4; the mean 5/8 (not the pooled 4/6)."""
    recs = [_rec(1.5, 0.0, 0, 0, True), _rec(1.5, 0.0, 0, 0, True, t_d=18),
            _rec(1.5, 0.0, 1, 0, True), _rec(1.5, 0.0, 1, 0, False, t_d=18),
            *[_rec(1.5, 0.3, s, c, not (s == 1 and c == 1)) for s in (0, 1) for c in (0, 1)]]
    v = tune.validation(recs)
    assert [(c["alpha2"], c["p_bar"], c["p_check"], c["trials"]) for c in v["cells"]] == [
        (1.5, 0.0, 0.5, 2), (1.5, 0.3, 0.75, 4)]
    assert v["objective"] == pytest.approx(5 / 8) and v["train_seeds"] == [0, 1]


@pytest.mark.parametrize("algo, keys", [("ddpg", {"train.noise_sigma"}),
                                        ("td3", {"algo.expl_sigma", "algo.policy_noise"}),
                                        ("sac", {"algo.alpha_init", "algo.init_scale"})])
def test_each_learner_adds_its_own_exploration_keys(algo, keys):
    cfg = OmegaConf.create(compose_raw("experiment=tune", f"algo={algo}"))
    study = optuna.create_study(sampler=optuna.samplers.RandomSampler(seed=0))
    trial = study.ask()
    tune.learner_search_space(cfg, trial)
    assert set(trial.params) == keys
    for k, v in trial.params.items():
        lo, hi = (float(x) for x in cfg.algo.search[k].split("interval(")[1].rstrip(")").split(","))
        assert lo <= v <= hi, k


def test_the_tuned_recipe_composes_as_its_learner_with_its_training_values(tmp_path):
    """The written yaml, on a search path, selected with algo=td3_tuned: TD3's own settings with the
    tuned algo values, and the tuned train values in force; other keys of a trial are refused."""
    best = {"algo.expl_sigma": 0.4, "algo.hidden": 50, "train.lr_actor": 3e-4, "train.batch_size": 128}
    (tmp_path / "algo").mkdir()
    (tmp_path / "algo" / "td3_tuned.yaml").write_text(tune.tuned_yaml("td3", best, 0.5, 40, "outputs/tune/td3"))
    cfg = _cfg(f"hydra.searchpath=[file://{tmp_path}]", "scenario=rl", "algo=td3_tuned")
    td3 = _cfg("scenario=rl", "algo=td3")
    assert (cfg.algo.name, cfg.controllers, type(cfg.algo)) == ("td3_tuned", ("td3_tuned",), type(td3.algo))
    assert (cfg.algo.expl_sigma, cfg.algo.hidden, cfg.train.lr_actor, cfg.train.batch_size) == (0.4, 50, 3e-4, 128)
    assert (cfg.algo.policy_delay, cfg.train.frames, cfg.train.gamma) == (td3.algo.policy_delay, td3.train.frames,
                                                                          td3.train.gamma)
    assert yaml.safe_load((tmp_path / "algo" / "td3_tuned.yaml").read_text())["algo"]["name"] == "td3_tuned"
    with pytest.raises(ValueError, match="seed"):
        tune.tuned_yaml("td3", {**best, "seed": 3}, 0.5, 40, "x")


@pytest.mark.slow  # make test stays under 4 minutes; .ci/run runs the slow tests after it
def test_a_sweep_scores_its_trials_resumes_its_study_and_writes_the_best(tmp_path):
    """Two tiny trials, then the same command again: the study holds four (it continued), each trial's
    tune.json is the objective Optuna recorded, and the writer names the best."""
    sweep, cache = tmp_path / "sweep", tmp_path / "policies"
    cmd = [sys.executable, "train.py", "-m", "experiment=tune", "algo=ddpg", "hydra.sweeper.n_trials=2",
           *TINY_TRAIN, "eval.horizon=60", f"hydra.sweep.dir={sweep}", f"policy_cache={cache}"]
    for _ in range(2):
        p = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=600)
        assert p.returncode == 0, p.stderr[-2000:]
    study = optuna.load_study(study_name="tune_ddpg", storage=f"sqlite:///{sweep / 'optuna.db'}")
    done = [t for t in study.trials if t.state == optuna.trial.TrialState.COMPLETE]
    assert len(done) == 4
    draws = [tuple(sorted(t.params.items())) for t in done]
    assert len(set(draws)) == 4  # the rerun drew new recipes, not the first run's again
    values = sorted(json.loads(f.read_text())["objective"] for f in sweep.glob("trial*/tune.json"))
    assert values == sorted(t.value for t in done)  # the resumed run's trials beside the first ones'
    cells = json.loads(next(sweep.glob("trial*/tune.json")).read_text())["cells"]
    assert len(cells) == 12 and {c["trials"] for c in cells} == {3, 15}  # 3 seeds; × 5 channel streams
    out = tmp_path / "conf"
    out.mkdir()
    p = subprocess.run([sys.executable, "-m", "rl_vs_aqc.report.tune", str(sweep), "--name", "ddpg", "--out", str(out)],
                       cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr
    assert "the study: 4 trials completed" in p.stdout and p.stdout.rstrip().endswith("0 not")
    body = yaml.safe_load((out / "ddpg_tuned.yaml").read_text())
    assert body["train"]["lr_actor"] == study.best_trial.params["train.lr_actor"]
