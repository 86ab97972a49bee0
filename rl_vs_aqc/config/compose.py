"""``conf/`` composed by Hydra's compose API (for the Python API, the experiments and the tests),
with the overrides a command line would take."""

from __future__ import annotations

from collections.abc import Mapping, Sequence

from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf

from rl_vs_aqc.config import CONF, RunConfig, validate


def as_list(overrides: Sequence[str] | Mapping) -> list[str]:
    """``{"p_bar": 0.3}`` as ``["p_bar=0.3"]``; a sequence as it is."""
    return [f"{k}={v}" for k, v in overrides.items()] if isinstance(overrides, Mapping) else list(overrides)


def parse_overrides(items: Sequence[str]) -> dict:
    """Hydra overrides ``key=value`` as a dict, values as YAML (``p_bar=0.3`` → 0.3,
    ``alpha2=[1,2]`` → [1, 2]); the ``+``/``++``/``~`` prefixes dropped."""
    import yaml

    out = {}
    for item in items:
        key, _, value = str(item).partition("=")
        out[key.lstrip("+~")] = yaml.safe_load(value) if value else None
    return out


def compose_raw(overrides: Sequence[str] | Mapping = ()) -> dict:
    """The resolved config dict of ``conf/`` with Hydra ``overrides`` (``["p_bar=0.3"]`` or
    ``{"p_bar": 0.3}``), not yet validated; Hydra's own errors for unknown keys and groups."""
    with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
        return OmegaConf.to_container(compose("config", overrides=as_list(overrides)), resolve=True)


def compose_config(overrides: Sequence[str] | Mapping = ()) -> tuple[RunConfig, dict]:
    """:func:`compose_raw` validated, and the resolved dict; a bad value raises
    :class:`~rl_vs_aqc.config.ConfigError`."""
    raw = compose_raw(overrides)
    return validate(raw), raw
