"""Small builders shared by the tests."""

import importlib.util
import sys
from pathlib import Path

import torch
from torchrl.envs import Compose, StepCounter, TransformedEnv

from rl_vs_aqc.config import RunConfig, validate
from rl_vs_aqc.config import compose as config_compose
from rl_vs_aqc.controllers import AQCPolicy
from rl_vs_aqc.design import design_aqc
from rl_vs_aqc.envs import DynamicsSwitch, PacketLoss, QuantizedPlantEnv
from rl_vs_aqc.plant import second_order
from rl_vs_aqc.quantizer import sector_levels

ROOT = Path(__file__).resolve().parents[1]
F64 = torch.float64
# a DDPG training of a few seconds, for tests that need a policy rather than a good one
TINY_TRAIN = ["train.frames=800", "train.n_envs=4", "train.episode_len=50", "train.eval_every=400",
              "train.checkpoint_every=200",
              "train.batch_size=32", "train.buffer_size=5000"]
PAPER_X0 = [[1.0, -1.0], [-1.5, 0.5], [2.0, 1.0]]
LEVELS = sector_levels(3.0, 1.3, 10.0, -30)


def paper_setup(alpha2, t_d, x0, p_bar=0.0, controller="aqc", seeds=None, horizon=300,
                channel="bernoulli", burst_len=4.0, seed=0):
    """An env + policy over N plants: nominal α1 = 1.5, perturbed alpha2, one t_d, x0, p̄ each."""
    alpha2 = torch.as_tensor(alpha2, dtype=F64).reshape(-1)
    N = alpha2.shape[0]
    A, B = second_order(torch.full((N,), 1.5), -0.5, 0.4)
    A_w, B_w = second_order(alpha2, -0.5, 0.4)
    d = design_aqc(A[:1], B[:1])
    quantized = controller == "aqc"
    base = QuantizedPlantEnv(A, B, torch.as_tensor(x0, dtype=F64).expand(N, 2),
                             levels=LEVELS if controller != "ac" else None, P=d.P, T_h=20.0, psi=0.1)
    env = TransformedEnv(base, Compose(
        PacketLoss(torch.as_tensor(p_bar, dtype=F64).expand(N), seeds, model=channel,
                   burst_len=burst_len, seed=seed),
        DynamicsSwitch(A_w, B_w, torch.as_tensor(t_d).expand(N), A, B),
        StepCounter(max_steps=horizon)))
    policy = AQCPolicy(d.A_s.expand(N, 2, 2), B, d.P.expand(N, 2, 2), d.Q, d.R, 0.5,
                       levels=LEVELS if quantized else None, quantized=quantized)
    env.append_transform(policy.make_tensordict_primer())
    return env, policy, d


def compose_raw(*overrides: str) -> dict:
    """The composed config (``conf/``, with Hydra overrides) as a plain dict."""
    return config_compose.compose_raw(list(overrides))


def compose_cfg(tmp_path: Path, *overrides: str) -> tuple[RunConfig, dict]:
    """Validated config and its dict, with the policy cache under ``tmp_path``."""
    raw = compose_raw(*overrides)
    raw["policy_cache"] = str(tmp_path / "policies")
    return validate(raw), raw


def linear_actor(K, a=0.01, bias=0.0):
    """The paper's actor made μ(x) ≈ K x near 0 (one hidden unit used, small pre-activations):
    v₁ = aKx, μ = u_max tanh(tanh(v₁)/(a u_max) + bias)."""
    from rl_vs_aqc.controllers.networks import Actor

    actor = Actor(2, 1, last_init=None)
    with torch.no_grad():
        for p in actor.parameters():
            p.zero_()
        actor.hidden.weight[0] = torch.tensor(K, dtype=torch.float32) * a / actor.obs_scale
        actor.out.weight[0, 0] = 1.0 / (a * actor.u_max)
        actor.out.bias[0] = bias
    return actor


class _GlobalStream:
    """The global RNG as a member's stream (one member alone draws from it)."""

    @staticmethod
    def run(fn):
        return fn()


STACKED_KEYS = {"observation": "observation", "action": "action", "next_observation": ("next", "observation"),
                "reward": ("next", "reward"), "terminated": ("next", "terminated")}


def transition_batch(g: torch.Generator, N: int = 64, n: int = 2):
    """N random replay transitions of an n-state plant (10 % terminal), as the buffer holds them."""
    from tensordict import TensorDict

    td = TensorDict({"observation": torch.randn(N, n, generator=g) * 5, "action": torch.randn(N, 1, generator=g) * 30,
                     ("next", "observation"): torch.randn(N, n, generator=g) * 5,
                     ("next", "reward"): torch.rand(N, 1, generator=g),
                     ("next", "terminated"): torch.rand(N, 1, generator=g) < 0.1}, batch_size=[N])
    td["next", "done"] = td["next", "terminated"].clone()
    return td


def stacked_batch(tds) -> dict:
    """One transition batch per member, stacked as the loop hands them to ``Update.update``."""
    return {name: torch.stack([td[k] for td in tds]) for name, k in STACKED_KEYS.items()}


def single_update(cfg: RunConfig, agent):
    """The learner's stacked update for this one agent (S = 1) as ``update(tensordict, i)`` →
    its losses, its random draws on the global RNG."""
    from rl_vs_aqc.training.loop import learner

    upd = learner(cfg).Update([agent], cfg)

    def update(td, i: int) -> dict:
        batch = stacked_batch([td])
        return {k: v[0] for k, v in upd.update(batch, i, [_GlobalStream]).items()}
    return update


def load_script(name: str, relpath: str):
    """A script of the repository (``report.py``, ``bench/run.py``) imported as module ``name``."""
    spec = importlib.util.spec_from_file_location(name, ROOT / relpath)
    mod = importlib.util.module_from_spec(spec)
    sys.modules[name] = mod  # as importlib's recipe: a dataclass looks its module up there
    spec.loader.exec_module(mod)
    return mod
