"""Every config of ``conf/`` composes and validates, and each value has one home: the yaml (the
settings dataclasses are schemas without defaults; the paper preset holds only its differences)."""

import dataclasses

import pytest
from helpers import compose_raw
from omegaconf import OmegaConf

from rl_vs_aqc.config import CONF, ConfigError, SensitivitySpec, load_algo, validate
from rl_vs_aqc.config.groups import SCHEMAS, AlgoConfig
from rl_vs_aqc.report.learners import LearnersSpec

GROUPS = sorted(p.name for p in CONF.iterdir() if p.is_dir() and p.name != "hydra")
OPTIONS = [(g, p.stem) for g in GROUPS for p in sorted((CONF / g).glob("*.yaml"))]


def test_the_tree_has_the_groups_and_options_the_docs_name():
    assert GROUPS == ["algo", "channel", "controller", "eval", "experiment", "plant", "quantizer", "scenario", "train"]
    assert {o for g, o in OPTIONS if g == "experiment"} == {"fig5", "fig6", "table1", "sensitivity", "learners", "tune"}
    assert len(OPTIONS) >= 25


@pytest.mark.parametrize(("group", "option"), OPTIONS, ids=[f"{g}={o}" for g, o in OPTIONS])
def test_every_group_option_composes_and_validates(group, option):
    recipe = OmegaConf.load(CONF / group / f"{option}.yaml")
    if group == "algo" and "defaults" in recipe:  # a tuned recipe: its learner alone, its train values with it
        cfg = validate(compose_raw("scenario=rl", f"algo={option}"))
        assert cfg.algo.name == option and cfg.controllers == (option,)
        assert {k: getattr(cfg.train, k) for k in recipe.train} == OmegaConf.to_container(recipe.train)
        assert {k: getattr(cfg.algo, k) for k in recipe.algo} == OmegaConf.to_container(recipe.algo)
        return
    cfg = validate(compose_raw(f"{group}={option}"))
    if group == "algo":
        assert cfg.algo == load_algo(option) and cfg.algo.name == option
    elif group == "train":
        assert cfg.train.preset == option
    elif group == "experiment":
        assert cfg.experiment == option
    elif group == "channel":
        assert cfg.channel.model == option


@pytest.mark.parametrize("experiment", ["fig5", "fig6", "table1", "sensitivity", "learners", "tune"])
@pytest.mark.parametrize("train", ["quick", "paper"])
def test_every_experiment_validates_with_every_train_preset_and_learner(experiment, train):
    for algo in ("ddpg", "td3", "sac"):
        cfg = validate(compose_raw(f"experiment={experiment}", f"train={train}", f"algo={algo}"))
        assert cfg.experiment == experiment and cfg.train.preset == train and cfg.algo.name == algo


def test_no_settings_dataclass_holds_a_default():
    """The yaml is the one home of every value: a schema default would be a second one."""
    classes = [*SCHEMAS.values(), AlgoConfig, LearnersSpec, SensitivitySpec,
               *(type(load_algo(n)) for n in ("ddpg", "td3", "sac"))]
    for cls in classes:
        with_default = [f.name for f in dataclasses.fields(cls)
                        if f.default is not dataclasses.MISSING or f.default_factory is not dataclasses.MISSING]
        assert with_default == [], (cls.__name__, with_default)


def test_the_paper_preset_holds_only_its_differences_from_the_quick_one():
    quick = OmegaConf.to_container(OmegaConf.load(CONF / "train" / "quick.yaml"))
    paper = OmegaConf.to_container(OmegaConf.load(CONF / "train" / "paper.yaml"))
    assert paper.pop("defaults") == ["quick", "_self_"]
    assert paper and all(quick[k] != v for k, v in paper.items()), {k: v for k, v in paper.items() if quick[k] == v}
    assert set(quick) - {"defaults"} == {f.name for f in dataclasses.fields(SCHEMAS["train"])}
    t = validate(compose_raw("train=paper")).train
    assert (t.frames, t.n_envs, t.episode_len, t.mirror, t.attempts) == (750_000, 1, 750, False, 1)
    assert t.batch_size == 256 and t.T_h == 20.0  # from the quick preset, its one home


def test_a_value_missing_unknown_or_of_the_wrong_type_names_its_key():
    raw = compose_raw()
    for group, key in (("train", "gamma"), ("eval", "tol"), ("plant", "b1"), ("quantizer", "mu")):
        bad = {**raw, group: {k: v for k, v in raw[group].items() if k != key}}
        with pytest.raises(ConfigError, match=rf"^{group}\.{key}=None: Missing mandatory value"):
            validate(bad)
    with pytest.raises(ConfigError, match=r"^train\.nope="):
        validate({**raw, "train": {**raw["train"], "nope": 1}})
    with pytest.raises(ConfigError, match=r"^eval\.horizon='long'"):
        validate({**raw, "eval": {**raw["eval"], "horizon": "long"}})
    with pytest.raises(ConfigError, match=r"^t_d=None: must be given"):
        validate({k: v for k, v in raw.items() if k != "t_d"})
    with pytest.raises(ConfigError, match=r"^train\.alpha2=\[3\.0, 1\.0\]: must have lo ≤ hi"):
        validate({**raw, "train": {**raw["train"], "alpha2": [3, 1]}})


def test_a_nested_list_where_the_schema_says_integers_is_still_refused():
    """OmegaConf lets a list of lists into ``list[int]`` (hypothesis found ``eval.shard=[[],[-941,false,0]]``):
    the group's check refuses it in one line rather than failing on a comparison."""
    with pytest.raises(ConfigError, match=r"^eval\.shard=\[\[\], \[-941, False, 0\]\]: must be \[i, n\]"):
        validate(compose_raw("eval.shard=[[],[-941,false,0]]"))


@pytest.mark.parametrize(("override", "line"), [
    ("eval.chunk=-1", "eval.chunk=-1: must be an integer ≥ 0 (0: the whole grid at once)"),
    ("eval.horizon=0", "eval.horizon=0: must be an integer ≥ 1"),
    ("eval.tb_traces=-2", "eval.tb_traces=-2: must be an integer ≥ 0"),
    ("train.selection_states=0", "train.selection_states=0: must be an integer ≥ 1"),
    ("train.restart_at=-1", "train.restart_at=-1: must be an integer ≥ 0"),
    ("algo.quick_frames=-5 train.frames=800", "algo.quick_frames=-5: must be an integer ≥ 0"),
    ("train.lr_actor=0", "train.lr_actor=0.0: must be > 0"),
    ("train.noise_sigma=-0.5", "train.noise_sigma=-0.5: must be ≥ 0"),
    ("eval.tol=0", "eval.tol=0.0: must be > 0"),
])
def test_a_value_below_its_range_is_one_line_with_the_bound(override, line):
    """The lower bounds of the groups (``checks.at_least``): the bound, strict or not, an integer
    where the schema says one, and the first offending key of a group's list."""
    with pytest.raises(ConfigError) as e:
        validate(compose_raw(*override.split()))
    assert str(e.value) == line
