"""A Stable-Baselines3 agent as a policy of our grid (``policy=sb3:PATH`` or :func:`load`).

The optional extra ``pip install -e '.[sb3]'`` brings Stable-Baselines3. An agent trained on the
Gymnasium plant (:mod:`rl_vs_aqc.gym`, whose observations are the true state x(k) and whose action is
the commanded input u(k)) acts on our evaluation env the same way: u = model.predict(x,
deterministic=True), through the quantizer with the trajectory rule, as a learner does, on the same
channel seeds as AQC. ``examples/sb3_td3.py`` trains SB3's TD3 and evaluates it.
"""

from __future__ import annotations

import json
import zipfile
from pathlib import Path

import torch

PREFIX = "sb3:"
ALGOS = ("a2c", "ddpg", "ppo", "sac", "td3")  # Stable-Baselines3's algorithms with a Box action space


class SB3PolicyError(ValueError):
    """An SB3 model file that cannot be read as one of :data:`ALGOS`."""


def model_path(spec: str) -> Path:
    """The model file of ``sb3:PATH`` (PATH or PATH.zip, as SB3's own ``save`` names it)."""
    p = Path(spec[len(PREFIX):] if spec.startswith(PREFIX) else spec)
    return p if p.is_file() or p.suffix == ".zip" else p.with_name(p.name + ".zip")


def algorithm(path: Path) -> str:
    """The SB3 algorithm that saved ``path``, from the policy class recorded in its ``data`` member
    (``stable_baselines3.td3.policies`` → td3)."""
    try:
        with zipfile.ZipFile(path) as z:
            data = json.loads(z.read("data"))
    except (OSError, KeyError, zipfile.BadZipFile, json.JSONDecodeError) as e:
        raise SB3PolicyError(f"{path}: not a Stable-Baselines3 model file ({e})") from None
    module = str((data.get("policy_class") or {}).get("__module__", ""))
    for name in ALGOS:
        if module.startswith(f"stable_baselines3.{name}."):
            return name
    raise SB3PolicyError(f"{path}: its policy class {module!r} is not one of {', '.join(ALGOS)}")


class SB3Policy:
    """``u = policy(x)``: the model's deterministic action for states x (N, n), in x's dtype."""

    def __init__(self, model):
        self.model = model

    def __call__(self, x: torch.Tensor) -> torch.Tensor:
        action, _ = self.model.predict(x.detach().cpu().numpy(), deterministic=True)
        return torch.as_tensor(action, dtype=x.dtype).reshape(x.shape[0], -1)


def load(spec: str | Path) -> SB3Policy:
    """The SB3 agent saved at ``spec`` (``sb3:PATH`` or PATH) as a policy for
    :func:`rl_vs_aqc.evaluate` or the ``extra`` controllers of :func:`rl_vs_aqc.app.evaluate`."""
    try:
        import stable_baselines3 as sb3
    except ImportError:
        raise SB3PolicyError("Stable-Baselines3 is not installed: pip install -e '.[sb3]'") from None
    path = model_path(str(spec))
    name = algorithm(path)
    return SB3Policy(getattr(sb3, name.upper()).load(str(path), device="cpu"))
