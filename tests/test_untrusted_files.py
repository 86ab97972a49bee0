"""Files someone sends you are data: a run directory's trajectories and an SB3 model file are read
without unpickling (``weights_only=True``), a name that leaves the run directory is refused, and a
payload that would write a marker file when unpickled is refused in one line, having run nothing."""

import json
import os
import pickle
import subprocess
import sys
import zipfile

import numpy as np
import pytest
import torch
from helpers import ROOT
from hypothesis import given, settings
from hypothesis import strategies as st
from tensordict import TensorDict

from rl_vs_aqc.file_formats import UntrustedFileError, load_tensordict, read_trajectories, save_tensordict
from rl_vs_aqc.sb3 import SB3PolicyError, read_policy


class Payload:
    """Unpickling this creates ``path`` (a stand-in for any code a pickle can run)."""

    def __init__(self, path):
        self.path = str(path)

    def __reduce__(self):
        return (open, (self.path, "w"))


def test_trajectories_round_trip_as_plain_tensors(tmp_path):
    td = TensorDict({"x": torch.randn(4, 7, 2, dtype=torch.float64), "eta": torch.rand(4, 7) < 0.5,
                     "K": torch.randn(4, 7, 1, 2)}, batch_size=[4])
    save_tensordict(tmp_path / "trajectories.pt", td)
    torch.load(tmp_path / "trajectories.pt", weights_only=True)  # loadable as weights alone
    back = read_trajectories(tmp_path)
    assert back.batch_size == td.batch_size and set(back.keys()) == set(td.keys())
    assert all(torch.equal(back[k], td[k]) and back[k].dtype == td[k].dtype for k in td.keys())


def test_a_malicious_run_directory_runs_no_code_and_reads_nothing_outside(tmp_path):
    marker = tmp_path / "pwned"
    run = tmp_path / "run"
    run.mkdir()
    torch.save(Payload(marker), run / "trajectories.pt")
    with pytest.raises(UntrustedFileError) as e:
        read_trajectories(run)
    assert "\n" not in str(e.value) and "refused" in str(e.value) and not marker.exists()
    with pytest.raises(UntrustedFileError):
        load_tensordict(run / "trajectories.pt")
    assert not marker.exists()
    # parts named by index.json: one outside the run directory, one through a link out of it
    secret = tmp_path / "secret.pt"
    save_tensordict(secret, TensorDict({"x": torch.zeros(1, 2)}, batch_size=[1]))
    (run / "trajectories.pt").unlink()
    parts = run / "trajectories"
    parts.mkdir()
    for name in ("../../secret.pt", "/etc/passwd", "..", "link.pt"):
        if name == "link.pt":
            os.symlink(secret, parts / "link.pt")
        (parts / "index.json").write_text(json.dumps({"parts": [{"file": name, "rows": [0, 1]}]}))
        with pytest.raises(UntrustedFileError, match="leaves its directory"):
            read_trajectories(run)


def test_the_loader_stays_safe_when_the_environment_asks_torch_for_unsafe_loads(tmp_path, monkeypatch):
    """TORCH_FORCE_NO_WEIGHTS_ONLY_LOAD=1 turns torch.load's *default* into unpickling; the loader
    asks for weights_only=True itself, which that variable cannot override."""
    marker = tmp_path / "pwned"
    torch.save(Payload(marker), tmp_path / "t.pt")
    monkeypatch.setenv("TORCH_FORCE_NO_WEIGHTS_ONLY_LOAD", "1")
    with pytest.raises(UntrustedFileError):
        load_tensordict(tmp_path / "t.pt")
    assert not marker.exists()


def _td3_zip(tmp_path, **kw):
    sb3 = pytest.importorskip("stable_baselines3")
    import gymnasium as gym

    import rl_vs_aqc.gymnasium_tasks  # noqa: F401

    model = sb3.TD3("MlpPolicy", gym.make("rl_vs_aqc/QuantizedPlant-v0"), seed=0, device="cpu",
                    policy_kwargs={"net_arch": [16, 8]}, **kw)
    path = tmp_path / "td3.zip"
    model.save(path)
    return model, path


def _rewrite(src, dst, **members):
    """A copy of the zip ``src`` with the given members replaced."""
    with zipfile.ZipFile(src) as z, zipfile.ZipFile(dst, "w") as out:
        for item in z.namelist():
            out.writestr(item, members.get(item.replace(".", "_"), z.read(item)))


@pytest.mark.parametrize("algo, kw", [
    ("TD3", {"policy_kwargs": {"net_arch": [16, 8]}}), ("DDPG", {}), ("SAC", {"policy_kwargs": {"net_arch": [32]}}),
    ("PPO", {"policy_kwargs": {"net_arch": [16], "activation_fn": torch.nn.ReLU}}), ("A2C", {})])
def test_an_sb3_file_read_as_data_acts_as_sb3s_own_predict(tmp_path, algo, kw):
    """The policy rebuilt from policy.pth and the readable JSON equals SB3's deterministic
    ``predict`` (loaded by SB3, i.e. unpickled) on states large enough to saturate the action."""
    sb3 = pytest.importorskip("stable_baselines3")
    import gymnasium as gym

    import rl_vs_aqc.gymnasium_tasks  # noqa: F401

    model = getattr(sb3, algo)("MlpPolicy", gym.make("rl_vs_aqc/QuantizedPlant-v0"), seed=1, device="cpu", **kw)
    with torch.no_grad():  # weights large enough that tanh saturates and PPO's clip at ±100 binds
        for p in model.policy.parameters():
            p.mul_(8.0)
        if hasattr(model.policy, "action_net"):  # PPO's and A2C's head starts at gain 0.01
            model.policy.action_net.weight.mul_(1000.0)
    model.save(tmp_path / "m.zip")
    x = np.random.default_rng(0).normal(scale=300.0, size=(300, 2))
    want, _ = getattr(sb3, algo).load(tmp_path / "m.zip", device="cpu").predict(x, deterministic=True)
    got = read_policy(tmp_path / "m.zip")(torch.as_tensor(x)).numpy()
    np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12)
    assert np.abs(want).max() > 50  # the saturated or clipped range is exercised


def _evil_sb3_zip(tmp_path):
    """A real TD3 zip whose policy.pth is a pickle that creates ``pwned`` when unpickled."""
    _, good = _td3_zip(tmp_path)
    torch.save(Payload(tmp_path / "pwned"), tmp_path / "evil.pth")
    evil = tmp_path / "evil.zip"
    _rewrite(good, evil, policy_pth=(tmp_path / "evil.pth").read_bytes())
    return good, evil, tmp_path / "pwned"


def test_a_malicious_sb3_zip_is_refused_in_one_line_and_runs_nothing(tmp_path):
    # 1. policy.pth is a pickle whose loading would run code: refused, nothing run
    good, evil, marker = _evil_sb3_zip(tmp_path)
    with pytest.raises(SB3PolicyError) as e:
        read_policy(evil)
    assert "\n" not in str(e.value) and "without unpickling" in str(e.value) and not marker.exists()
    # 2. the JSON's cloudpickled fields carry the payload: never unpickled, the weights read as data
    import base64
    import pickle

    data = json.loads(zipfile.ZipFile(good).read("data"))
    for key in ("policy_class", "observation_space", "action_space"):
        data[key][":serialized:"] = base64.b64encode(pickle.dumps(Payload(marker))).decode()
    sneaky = tmp_path / "sneaky.zip"
    _rewrite(good, sneaky, data=json.dumps(data).encode())
    assert read_policy(sneaky)(torch.ones(2, 2)).shape == (2, 1) and not marker.exists()
    # 3. a policy class outside the known MlpPolicies is refused, naming the trust flag
    data["policy_class"]["__module__"] = "somebody.policies"
    _rewrite(good, tmp_path / "other.zip", data=json.dumps(data).encode())
    with pytest.raises(SB3PolicyError, match="sb3_trusted=true"):
        read_policy(tmp_path / "other.zip")
    assert not marker.exists()


def test_part_names_must_be_plain_names_inside_the_directory(tmp_path):
    from rl_vs_aqc.file_formats import inside_dir

    (tmp_path / "part-00000.pt").write_bytes(b"")
    assert inside_dir(tmp_path, "part-00000.pt") == tmp_path / "part-00000.pt"
    assert inside_dir(tmp_path, "not-there-yet.pt") == tmp_path / "not-there-yet.pt"
    for name in ("", ".", "..", "../x.pt", "sub/../part-00000.pt", "/etc/passwd", str(tmp_path / "part-00000.pt"),
                 5, None, ["part-00000.pt"]):
        with pytest.raises(UntrustedFileError) as e:
            inside_dir(tmp_path, name)
        assert str(e.value) == f"{tmp_path}: the file name {name!r} leaves its directory; refused"


def test_a_file_that_is_not_plain_tensors_is_refused_with_its_reason(tmp_path):
    torch.save({"batch_size": [2]}, tmp_path / "no_tensors.pt")        # no "tensors" entry
    torch.save({"tensors": {"x": torch.zeros(2)}}, tmp_path / "no_size.pt")
    torch.save([1, 2], tmp_path / "a_list.pt")
    (tmp_path / "empty.pt").write_bytes(b"")
    torch.save({"batch_size": [3], "tensors": {"x": torch.zeros(2)}}, tmp_path / "bad_size.pt")
    for name in ("no_tensors.pt", "no_size.pt", "a_list.pt", "empty.pt", "bad_size.pt"):
        with pytest.raises(UntrustedFileError) as e:
            load_tensordict(tmp_path / name)
        msg = str(e.value)
        assert msg.startswith(f"{tmp_path / name}: not a plain-tensor trajectory file; refused without unpickling it (")
        assert msg.endswith("Error)") and "\n" not in msg
    torch.save(Payload(tmp_path / "m"), tmp_path / "evil.pt")
    with pytest.raises(UntrustedFileError, match="UnpicklingError"):
        load_tensordict(tmp_path / "evil.pt")
    save_tensordict(tmp_path / "ok.pt", TensorDict({"a": {"b": torch.ones(2, 3)}}, batch_size=[2, 3]))
    raw = torch.load(tmp_path / "ok.pt", weights_only=True)
    assert raw["batch_size"] == [2, 3] and torch.equal(raw["tensors"]["a"]["b"], torch.ones(2, 3))
    back = load_tensordict(tmp_path / "ok.pt")
    assert back.batch_size == (2, 3) and torch.equal(back["a", "b"], torch.ones(2, 3))
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".")] == []  # no temporary file left


def test_a_runs_trajectory_parts_read_back_in_order(tmp_path):
    """index.json names the parts; read_trajectories joins them in its order, each read as data; the
    refusal of a pickle quotes the first line of torch's own reason, cut at 160 characters."""
    parts = tmp_path / "trajectories"
    parts.mkdir()
    a = TensorDict({"x": torch.zeros(2, 3)}, batch_size=[2])
    b = TensorDict({"x": torch.ones(1, 3)}, batch_size=[1])
    save_tensordict(parts / "part-00001.pt", b)
    save_tensordict(parts / "part-00000.pt", a)
    (parts / "index.json").write_text(json.dumps({"parts": [{"file": "part-00000.pt"}, {"file": "part-00001.pt"}]}))
    got = read_trajectories(tmp_path)
    assert got.batch_size == (3,) and got["x"].tolist() == [[0.0] * 3, [0.0] * 3, [1.0] * 3]
    torch.save(Payload(tmp_path / "m"), tmp_path / "evil.pt")
    with pytest.raises(UntrustedFileError) as e:
        load_tensordict(tmp_path / "evil.pt")
    assert str(e.value) == (f"{tmp_path / 'evil.pt'}: not a plain-tensor trajectory file; refused without "
                            "unpickling it (UnpicklingError)") and not (tmp_path / "m").exists()


@pytest.mark.slow  # a train.py process: .ci/run runs it after make test
def test_the_cli_refuses_a_malicious_sb3_zip_in_one_line_and_runs_nothing(tmp_path):
    _, evil, marker = _evil_sb3_zip(tmp_path)
    p = subprocess.run([sys.executable, "train.py", "scenario=aqc", f"policy=sb3:{evil}", "t_d=[10]",
                        f"hydra.run.dir={tmp_path / 'run'}"], cwd=ROOT, capture_output=True, text=True)
    lines = p.stderr.strip().splitlines()
    assert p.returncode == 2 and len(lines) == 1 and lines[0].startswith("error: policy="), p.stderr[-800:]
    assert not marker.exists() and not (tmp_path / "run" / "metrics.json").exists()


def _rewritten(src, dst, replace=None, add=None):
    """A copy of the zip ``src`` with the members whose names end as a key of ``replace`` holding its
    bytes instead, and the members of ``add`` appended."""
    with zipfile.ZipFile(src) as a, zipfile.ZipFile(dst, "w") as b:
        for name in a.namelist():
            data = next((v for k, v in (replace or {}).items() if name.endswith(k)), a.read(name))
            b.writestr(name, data)
        for name, data in (add or {}).items():
            b.writestr(name, data)


@pytest.mark.parametrize("tamper", ["prefetch", "tensordict_pickle", "torch_file", "leaves"])
def test_a_checkpoint_that_would_run_code_when_resumed_is_refused_and_runs_nothing(tmp_path, tamper):
    """A received policy cache's unfinished training (``<key>.partial/checkpoint.zip``) is resumed by
    whoever trains that config. TorchRL unpickles each replay buffer's ``prefetch.pkl`` and tensordict
    a memmap's ``pickle.pkl``: a checkpoint whose member would run code (here, write a marker) is
    refused naming the member, and the marker is never written; an untouched one resumes
    (``test_resume_continues_exactly``)."""
    import pickle

    from helpers import TINY_TRAIN, compose_cfg
    from test_ddpg_training import _design

    from rl_vs_aqc.training.loop import CheckpointDamaged, train

    cfg, _ = compose_cfg(tmp_path, *TINY_TRAIN)
    train(cfg, _design(cfg), tmp_path / "w", progress_bar=False, stop_after_batches=1)
    ckpt, marker = tmp_path / "w" / "checkpoint.zip", tmp_path / "marker"
    evil = pickle.dumps(Payload(marker))
    names = zipfile.ZipFile(ckpt).namelist()
    prefetch = next(n for n in names if n.endswith("prefetch.pkl"))
    change = {"prefetch": ({"prefetch.pkl": evil}, None, "prefetch.pkl"),
              "tensordict_pickle": (None, {prefetch.replace("prefetch.pkl", "storage/pickle.pkl"): evil}, "pickle.pkl"),
              "torch_file": (None, {prefetch.replace("prefetch.pkl", "0_transform.pt"): evil}, "0_transform.pt"),
              "leaves": (None, {"../outside.json": b"{}"}, "leaves the archive")}[tamper]
    _rewritten(ckpt, tmp_path / "t.zip", *change[:2])
    os.replace(tmp_path / "t.zip", ckpt)
    resumed, _ = compose_cfg(tmp_path, *TINY_TRAIN, "train.resume=true")
    with pytest.raises(CheckpointDamaged, match=change[2]):
        train(resumed, _design(cfg), tmp_path / "w", progress_bar=False)
    assert not marker.exists()


def test_plain_data_pickles_are_told_from_object_pickles_without_unpickling(tmp_path):
    """The opcode reading accepts what TorchRL writes for an unused prefetch queue and other plain
    data, at every protocol, and refuses a pickle that calls (or is no pickle), running nothing."""
    import pickle

    from rl_vs_aqc.file_formats import plain_data_pickle

    for proto in range(pickle.HIGHEST_PROTOCOL + 1):
        assert plain_data_pickle(pickle.dumps({"version": 1, "capacity": 0, "queue": ()}, protocol=proto))
        assert plain_data_pickle(pickle.dumps([1, 2.5, "x", None, True, (3,), {"k": []}], protocol=proto))
        assert not plain_data_pickle(pickle.dumps(Payload(tmp_path / "m"), protocol=proto))
        assert not plain_data_pickle(pickle.dumps(complex(1, 2), protocol=proto))  # a class, called
    shared = ["memoized"]  # written once, then fetched from the memo (BINGET)
    for proto in (4, 5):  # sets, bytes and bytearrays are plain data from protocol 4 on
        assert plain_data_pickle(pickle.dumps([{1, 2}, frozenset({3}), b"xy", 2**100, -2**70, "é" * 300,
                                               1.5, shared, shared, (), (1,), (1, 2, 3, 4)], protocol=proto))
    assert plain_data_pickle(pickle.dumps(bytearray(b"z"), protocol=5))
    assert not plain_data_pickle(b"not a pickle") and not (tmp_path / "m").exists()


_SCALARS = st.none() | st.booleans() | st.integers() | st.floats(allow_nan=False) | st.text(max_size=8)


def _plain(with_bytes_and_sets: bool):
    """Plain data: what the opcode reading must accept (bytes and sets only from protocol 4 on: below
    it pickle writes them as calls of ``_codecs.encode`` and ``builtins.set``)."""
    leaves = _SCALARS | st.binary(max_size=8) if with_bytes_and_sets else _SCALARS
    keys = st.integers() | st.text(max_size=4)
    def nest(inner):
        more = [st.lists(inner, max_size=4), st.tuples(inner, inner), st.dictionaries(keys, inner, max_size=4)]
        if with_bytes_and_sets:
            more += [st.sets(keys, max_size=4), st.frozensets(keys, max_size=4)]
        return st.one_of(*more)
    return st.recursive(leaves, nest, max_leaves=12)


@settings(max_examples=60, deadline=None)
@given(st.data(), st.integers(0, pickle.HIGHEST_PROTOCOL))
def test_plain_data_is_accepted_and_any_object_inside_it_refused(data, proto):
    """A second method against the opcode list: whatever plain data pickle writes at a protocol is
    accepted (and unpickles to itself), and the same data held with one object in a list, a tuple or a
    dict (an instance of a class, a class, a function: each pickled by importing a name) is refused."""
    import collections
    import datetime
    import fractions

    from rl_vs_aqc.file_formats import plain_data_pickle

    value = data.draw(_plain(proto >= 4))
    blob = pickle.dumps(value, protocol=proto)
    assert plain_data_pickle(blob) and pickle.loads(blob) == value
    thing = data.draw(st.sampled_from([complex(1, 2), datetime.date(2026, 12, 24), fractions.Fraction(1, 3),
                                       collections.OrderedDict(a=1), range(3), int, os.getcwd]))
    holder = data.draw(st.sampled_from([lambda v: [v, thing], lambda v: (thing, v), lambda v: {"k": thing, "v": v}]))
    assert not plain_data_pickle(pickle.dumps(holder(value), protocol=proto))
