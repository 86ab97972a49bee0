"""``device=``: resolved, refused in one line when it names no device torch sees, kept out of the
CPU's cache keys; and (marked ``cuda``, skipped without a GPU) the compare scenario and a short
training on the GPU against the CPU's records."""

import dataclasses
import math

import pytest
import torch
from helpers import TINY_TRAIN, compose_cfg, compose_raw

from rl_vs_aqc import devices
from rl_vs_aqc.config import ConfigError, validate
from rl_vs_aqc.training.policy_cache import fingerprint_hash, training_fingerprint

GPU = torch.cuda.is_available()


@pytest.mark.parametrize("value", ["gpu", "cuda:x", "CPU", "cuda0", "auto:0"])
def test_a_name_that_is_no_device_is_refused_naming_what_is_allowed(value):
    with pytest.raises(ConfigError) as e:
        validate(compose_raw(f"device={value}"))
    assert str(e.value) == f"device={value!r}: must be cpu, cuda, cuda:<index> or auto"


def test_cpu_is_the_default_and_auto_takes_a_gpu_only_when_torch_sees_one(monkeypatch):
    assert validate(compose_raw()).device == "cpu"
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    assert validate(compose_raw("device=auto")).device == "cpu"
    with pytest.raises(ConfigError) as e:
        validate(compose_raw("device=cuda"))
    assert str(e.value) == ("device='cuda': needs a CUDA device torch sees, and it sees 0 "
                            "(torch.cuda.is_available() is False): use cpu or auto")
    monkeypatch.setattr(torch.cuda, "is_available", lambda: True)
    monkeypatch.setattr(torch.cuda, "device_count", lambda: 2)
    assert devices.resolve("auto") == "cuda" and devices.resolve("cuda") == "cuda"
    assert devices.resolve("cuda:1") == "cuda:1"
    with pytest.raises(ValueError, match="sees 2"):
        devices.resolve("cuda:2")


def test_the_cpu_keeps_its_cache_keys_and_a_gpu_training_gets_its_own(tmp_path):
    """A GPU rounds otherwise than the CPU: its policies are other entries; the CPU's keys are the
    ones of every entry trained before the key existed (no ``device`` in the fingerprint)."""
    cfg, _ = compose_cfg(tmp_path, "scenario=ddpg")
    cpu = training_fingerprint(cfg)
    assert "device" not in cpu
    for name in ("cuda", "cuda:1"):
        gpu = training_fingerprint(dataclasses.replace(cfg, device=name))
        assert gpu == {**cpu, "device": "cuda"} and fingerprint_hash(gpu) != fingerprint_hash(cpu)


def test_moved_moves_the_tensor_fields_alone_and_returns_the_same_object_when_there():
    from rl_vs_aqc.envs.build import make_design, make_plants
    from rl_vs_aqc.evaluation.grid import make_grid

    cfg = validate(compose_raw())
    grid = make_grid([2.0], [0.0], [10], [[1.0, -1.0]], 1)
    design = make_design(cfg, make_plants(cfg, grid))
    assert devices.moved(design, "cpu") is design and devices.moved(grid, torch.device("cpu")) is grid
    meta = devices.moved(design, "meta")
    assert meta.P.device.type == "meta" and meta.gamma == design.gamma
    assert meta.riccati_iterations == design.riccati_iterations and design.P.device.type == "cpu"


def _records(tmp_path, name, *overrides):
    from rl_vs_aqc.pipeline import run

    cfg, raw = compose_cfg(tmp_path, *overrides)
    return run(cfg, tmp_path / name, raw, progress_bar=False)["records"]


def _same_verdicts(cpu: list[dict], gpu: list[dict]) -> None:
    assert len(cpu) == len(gpu) > 0
    for a, b in zip(cpu, gpu, strict=True):
        assert (a["controller"], a["alpha2"], a["p_bar"], a["t_d"]) == (b["controller"], b["alpha2"], b["p_bar"],
                                                                        b["t_d"])
        assert a["stable"] == b["stable"], (a, b)
        if math.isfinite(a["peak_norm"]) and a["peak_norm"] < 1e3:
            assert b["peak_norm"] == pytest.approx(a["peak_norm"], rel=1e-4)


@pytest.mark.cuda
@pytest.mark.skipif(not GPU, reason="needs a CUDA device")
def test_the_compare_scenario_on_the_gpu_gives_the_cpus_verdicts(tmp_path):
    """AQC, AC and the zoo's DDPG (seed 0, named by ``policy=``: a GPU training would be an entry of
    its own) on the GPU's env path (float64) and on the CPU's: the same verdicts, rollout by
    rollout, and peaks within 1e-4."""
    from rl_vs_aqc import zoo

    key = fingerprint_hash(training_fingerprint(compose_cfg(tmp_path, "scenario=compare")[0]))
    over = ("scenario=compare", "p_bar=[0.0,0.3]", "alpha2=[1.5,2.0,5.0]", f"policy={zoo.entry(key)}")
    _same_verdicts(_records(tmp_path, "cpu", *over), _records(tmp_path, "gpu", *over, "device=cuda"))


@pytest.mark.cuda
@pytest.mark.skipif(not GPU, reason="needs a CUDA device")
@pytest.mark.parametrize("algo", ["ddpg", "td3", "sac"])
def test_a_short_training_on_the_gpu_follows_the_cpus(tmp_path, algo):
    """Each learner trained a few hundred frames on the GPU (env, collector, buffer, networks and
    update there) and on the CPU from the same seed: the same draws (they are made on the CPU), so
    the kept actors agree to float32 rounding over the updates, and their records give the same
    verdicts; the GPU's entry is its own (``device`` in its fingerprint), its weights on the CPU."""
    from rl_vs_aqc.training.policy_cache import load_policy

    over = ("scenario=rl", f"algo={algo}", *TINY_TRAIN, "p_bar=[0.0]", "alpha2=[1.5]")
    cpu = _records(tmp_path, "cpu", *over)
    gpu = _records(tmp_path, "gpu", *over, "device=cuda")
    _same_verdicts(cpu, gpu)
    entries = {p.name: load_policy(p) for p in (tmp_path / "policies").iterdir() if (p / "meta.json").is_file()}
    assert len(entries) == 2
    (a_cpu, _), (a_gpu, meta) = sorted(entries.values(), key=lambda e: "device" in e[1]["fingerprint"])
    assert meta["fingerprint"]["device"] == "cuda" and a_gpu.hidden.weight.device.type == "cpu"
    for (name, w), w_gpu in zip(a_cpu.state_dict().items(), a_gpu.state_dict().values(), strict=True):
        assert torch.allclose(w, w_gpu, atol=1e-3), name


def test_the_env_lives_on_its_plants_device():
    """Built from plants on another device (``meta``: shapes without data, the one other device a
    CPU has), the env's state, its specs and what it hands out are there: nothing is pinned to the
    CPU (the env once passed ``device=cpu`` whatever its plants)."""
    from rl_vs_aqc.envs.quantized_plant import QuantizedPlantEnv
    from rl_vs_aqc.plant import second_order

    A, B = (M.to("meta") for M in second_order(torch.full((3,), 1.5), -0.5, 0.4))
    env = QuantizedPlantEnv(A, B, None, T_h=20.0, psi=0.1, levels=None)
    assert env.device == torch.device("meta")
    assert {t.device.type for t in (env._x, env._k, env._diverged, env.R)} == {"meta"}
    assert env.observation_spec.device == env.action_spec.device == torch.device("meta")
    info = env._coarsest_info()
    assert {v.device.type for v in info.values()} == {"meta"}
    assert env._draw_x0(4).device.type == "meta"  # drawn on the CPU generator, handed out on the device


def test_the_verdicts_are_computed_where_the_rollouts_are():
    """``rollout_metrics`` of rollouts on another device (``meta``) is there too: its step index
    is made on the rollouts' device, not the CPU (mixing them raises)."""
    from rl_vs_aqc.verdicts import rollout_metrics

    N, H, meta = 3, 10, torch.device("meta")
    f, b = dict(dtype=torch.float64, device=meta), dict(dtype=torch.bool, device=meta)
    m = rollout_metrics(torch.zeros(N, H + 1, 2, **f), torch.zeros(N, H, 1, **f), torch.ones(N, H, **b),
                        torch.zeros(N, H, **b), torch.ones(N, H, **f), torch.ones(N, H, **b),
                        torch.zeros(N, H + 1, **b), t_d=torch.full((N,), 5, device=meta))
    assert "peak_after_switch" in m and {v.device.type for v in m.values()} == {"meta"}
