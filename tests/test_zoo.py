"""The shipped policies: each entry is the one its default configuration asks for (its fingerprint
and key), its weights pass their SHA-256 check, and a run with an empty cache uses it, no training."""

import dataclasses
import json

import pytest
import torch
from helpers import compose_cfg

from rl_vs_aqc import zoo
from rl_vs_aqc.training.policy_cache import (
    PolicyCacheError,
    fingerprint_hash,
    get_policy,
    load_policy,
    training_fingerprint,
)

ENTRIES = sorted(p for p in zoo.ZOO.iterdir() if (p / "actor.pt").is_file())


def test_the_zoo_ships_the_default_seed_0():
    seeds = {json.loads((p / "meta.json").read_text())["fingerprint"]["seed"] for p in ENTRIES}
    assert 0 in seeds


@pytest.mark.parametrize("entry", ENTRIES, ids=[p.name for p in ENTRIES])
def test_each_shipped_entry_is_what_its_config_asks_for(tmp_path, entry):
    meta = json.loads((entry / "meta.json").read_text())
    fp = meta["fingerprint"]
    assert entry.name == fingerprint_hash(fp) == meta["key"]
    cfg, _ = compose_cfg(tmp_path, "scenario=ddpg", f"seed={fp['seed']}")
    assert training_fingerprint(cfg) == fp  # the default quick preset, that seed: python train.py scenario=ddpg
    actor, _ = load_policy(entry)  # the SHA-256 check
    assert all(torch.isfinite(v).all() for v in actor.state_dict().values())
    got = get_policy(cfg, None)  # an empty cache: the shipped entry, no training
    assert got.path == entry and not got.trained and not (tmp_path / "policies" / entry.name).exists()


def test_a_damaged_shipped_entry_is_refused(tmp_path, monkeypatch):
    src = ENTRIES[0]
    fake = tmp_path / "zoo"
    (fake / src.name).mkdir(parents=True)
    for f in zoo.FILES:
        (fake / src.name / f).write_bytes((src / f).read_bytes())
    w = bytearray((fake / src.name / "actor.pt").read_bytes())
    w[len(w) // 2] ^= 0xFF
    (fake / src.name / "actor.pt").write_bytes(bytes(w))
    monkeypatch.setattr(zoo, "ZOO", fake)
    seed = json.loads((src / "meta.json").read_text())["fingerprint"]["seed"]
    cfg, _ = compose_cfg(tmp_path, "scenario=ddpg", f"seed={seed}")
    with pytest.raises(PolicyCacheError, match="checksum"):
        get_policy(dataclasses.replace(cfg), None)
