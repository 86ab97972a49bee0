"""A Stable-Baselines3 agent as a policy of our grid (``policy=sb3:PATH`` or :func:`load`), read
without unpickling anything.

An SB3 model file is a zip: ``data`` (JSON, in which SB3 stores what JSON cannot hold as
cloudpickle under ``:serialized:``, beside a readable copy of its fields), ``policy.pth`` (the
policy's ``state_dict``) and optimizer states. :func:`read_policy` takes only ``policy.pth``, read
with ``torch.load(weights_only=True)``, and the readable JSON fields it needs (the policy class's
module, the activation's name, the action space's bounds), and builds the deterministic policy of
SB3's ``MlpPolicy`` from the known architectures, so a model file someone sends runs no code:

- TD3, DDPG (``td3.policies``): u = unscale(tanh(μ(x))), μ the ``actor.mu`` MLP (ReLU by default);
- SAC (``sac.policies``): u = unscale(tanh(mean(latent_pi(x)))), without gSDE;
- PPO, A2C (``common.policies``' ActorCriticPolicy): u = clip(action_net(policy_net(x)), low, high)
  (Tanh by default), SB3's ``predict`` for an unsquashed Box action;

unscale(a) = low + (a + 1)(high − low)/2. A file outside these (another policy class, a custom
feature extractor, gSDE, an unknown policy keyword) is refused in one line unless the caller trusts
it (``sb3_trusted=true``), which loads it with SB3's own ``load`` and so unpickles it.

The optional extra ``pip install -e '.[sb3]'`` brings Stable-Baselines3 (to train, and for trusted
files); reading a file needs only torch. An agent trained on the Gymnasium plant
(:mod:`rl_vs_aqc.gymnasium_tasks`, observations the true state x(k), action the commanded input u(k)) acts on our
evaluation env the same way, through the quantizer with the trajectory rule, as a learner does, on
the same channel seeds as AQC. ``examples/sb3_td3.py`` trains SB3's TD3 and evaluates it.
"""

from __future__ import annotations

import io
import json
import pickle
import re
import zipfile
from pathlib import Path

import torch
from torch import nn

PREFIX = "sb3:"
ALGOS = ("a2c", "ddpg", "ppo", "sac", "td3")  # Stable-Baselines3's algorithms with a Box action space
ACTIVATIONS = {"ReLU": nn.ReLU, "Tanh": nn.Tanh, "ELU": nn.ELU, "LeakyReLU": nn.LeakyReLU, "SiLU": nn.SiLU,
               "GELU": nn.GELU, "Sigmoid": nn.Sigmoid, "Softplus": nn.Softplus}
# policy keywords that leave MlpPolicy's deterministic forward as built here (shapes come from the weights)
_KNOWN_KWARGS = {"net_arch", "activation_fn", "n_critics", "share_features_extractor", "optimizer_class",
                 "optimizer_kwargs", "log_std_init", "ortho_init", "use_sde", "use_expln", "clip_mean",
                 "normalize_images", "full_std", "squash_output"}
# the layout of each policy module: (its class's module, the MLP's prefix, the head's prefix, squashed)
_LAYOUTS = {"stable_baselines3.td3.policies": ("actor.mu.", None, True),
            "stable_baselines3.sac.policies": ("actor.latent_pi.", "actor.mu.", True),
            "stable_baselines3.common.policies": ("mlp_extractor.policy_net.", "action_net.", False)}


class SB3PolicyError(ValueError):
    """An SB3 model file that cannot be read safely as one of :data:`ALGOS`."""


def model_path(spec: str) -> Path:
    """The model file of ``sb3:PATH`` (PATH or PATH.zip, as SB3's own ``save`` names it)."""
    p = Path(spec[len(PREFIX):] if spec.startswith(PREFIX) else spec)
    return p if p.is_file() or p.suffix == ".zip" else p.with_name(p.name + ".zip")


def _data(path: Path) -> dict:
    try:
        with zipfile.ZipFile(path) as z:
            return json.loads(z.read("data"))
    except (OSError, KeyError, zipfile.BadZipFile, json.JSONDecodeError, UnicodeDecodeError) as e:
        raise SB3PolicyError(f"{path}: not a Stable-Baselines3 model file ({e})") from None


def _module(data: dict) -> str:
    return str((data.get("policy_class") or {}).get("__module__", ""))


def algorithm(path: Path) -> str:
    """The SB3 algorithm family that saved ``path``, from the policy class's module recorded (as
    readable text) in its ``data`` member: td3 (TD3 and DDPG), sac, or ppo (PPO and A2C)."""
    module = _module(_data(path))
    for name in ("td3", "sac"):
        if module == f"stable_baselines3.{name}.policies":
            return name
    if module == "stable_baselines3.common.policies":
        return "ppo"
    raise SB3PolicyError(f"{path}: its policy class {module!r} is not one of {', '.join(ALGOS)}")


def _numbers(text: str, key: str, path: Path) -> list[float]:
    """A numpy array's printed form ('[-100.  2.5]') as floats; an abbreviated one ('...') is refused."""
    if not isinstance(text, str) or "..." in text:
        raise SB3PolicyError(f"{path}: the action space's {key} is not readable")
    try:
        return [float(v) for v in re.sub(r"[\[\],]", " ", text).split()]
    except ValueError:
        raise SB3PolicyError(f"{path}: the action space's {key} {text!r} is not a list of numbers") from None


def _mlp(state: dict[str, torch.Tensor], prefix: str, act: type[nn.Module], last_act: bool) -> nn.Sequential:
    """SB3's ``create_mlp`` layout: Linear layers at even indices with ``act`` between them (and after
    the last one when ``last_act``), weights from ``state``."""
    idx = sorted({int(k[len(prefix):].split(".")[0]) for k in state if k.startswith(prefix)})
    if not idx or idx != list(range(0, 2 * len(idx), 2)):
        raise SB3PolicyError(f"no MLP under {prefix!r}")
    layers: list[nn.Module] = []
    for j, i in enumerate(idx):
        w, b = state[f"{prefix}{i}.weight"], state[f"{prefix}{i}.bias"]
        lin = nn.Linear(w.shape[1], w.shape[0])
        lin.load_state_dict({"weight": w, "bias": b})
        layers += [lin] + ([act()] if last_act or j < len(idx) - 1 else [])
    return nn.Sequential(*layers)


class SB3MlpPolicy(nn.Module):
    """SB3 ``MlpPolicy``'s deterministic action, rebuilt from its weights: ``u = policy(x)``."""

    def __init__(self, net: nn.Module, low: torch.Tensor, high: torch.Tensor, squash: bool):
        super().__init__()
        self.net, self.squash = net.float().eval(), squash
        self.register_buffer("low", low.double())
        self.register_buffer("high", high.double())

    @torch.no_grad()
    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """As SB3's ``predict``: the network in float32, then the bounds in float64."""
        a = self.net(x.detach().float().reshape(x.shape[0], -1))
        a = (torch.tanh(a) if self.squash else a).double()
        a = self.low + 0.5 * (a + 1.0) * (self.high - self.low) if self.squash else torch.clamp(a, self.low, self.high)
        return a.to(x.dtype)


def read_policy(path: str | Path) -> SB3MlpPolicy:
    """The deterministic policy of the SB3 model at ``path``, from ``policy.pth`` (weights only) and
    readable JSON fields; :class:`SB3PolicyError` in one line for anything else, having run nothing."""
    path = model_path(str(path))
    data = _data(path)
    module = _module(data)
    if module not in _LAYOUTS:
        raise SB3PolicyError(f"{path}: its policy class {module!r} is not a known MlpPolicy; pass sb3_trusted=true "
                             "to load it with Stable-Baselines3 (which unpickles it)")
    kwargs = data.get("policy_kwargs") or {}
    unknown = sorted(set(kwargs) - _KNOWN_KWARGS - {":type:", ":serialized:"})
    if unknown or data.get("use_sde") or str(kwargs.get("use_sde", False)) == "True":
        what = f"policy keywords {unknown}" if unknown else "gSDE (use_sde)"
        raise SB3PolicyError(f"{path}: {what} not readable without unpickling; pass sb3_trusted=true to load it "
                             "with Stable-Baselines3")
    prefix, head, squash = _LAYOUTS[module]
    if "activation_fn" in kwargs:  # its readable form: "<class 'torch.nn.modules.activation.ReLU'>"
        name = re.search(r"\.(\w+)'>$", str(kwargs["activation_fn"]))
        act = ACTIVATIONS.get(name.group(1)) if name else None
    else:  # SB3's defaults: Tanh for the on-policy ActorCriticPolicy, ReLU for TD3's and SAC's
        act = nn.Tanh if module.endswith("common.policies") else nn.ReLU
    if act is None:
        raise SB3PolicyError(f"{path}: activation {kwargs.get('activation_fn')!r} is not one of "
                             f"{', '.join(ACTIVATIONS)}")
    try:
        with zipfile.ZipFile(path) as z:
            state = torch.load(io.BytesIO(z.read("policy.pth")), weights_only=True)
    except (KeyError, pickle.UnpicklingError, RuntimeError, EOFError, zipfile.BadZipFile) as e:
        raise SB3PolicyError(f"{path}: policy.pth is not a plain-tensor state dict; refused without unpickling "
                             f"it ({type(e).__name__})") from None
    if not isinstance(state, dict) or not all(isinstance(v, torch.Tensor) for v in state.values()):
        raise SB3PolicyError(f"{path}: policy.pth is not a state dict of tensors")
    space = data.get("action_space") or {}
    low, high = _numbers(space.get("low"), "low", path), _numbers(space.get("high"), "high", path)
    try:
        body = _mlp(state, prefix, act, last_act=head is not None)
        if head is not None:
            lin = nn.Linear(state[f"{head}weight"].shape[1], state[f"{head}weight"].shape[0])
            lin.load_state_dict({"weight": state[f"{head}weight"], "bias": state[f"{head}bias"]})
            body = nn.Sequential(*body, lin)
    except (SB3PolicyError, KeyError, RuntimeError) as e:
        raise SB3PolicyError(f"{path}: policy.pth does not have the {module} MlpPolicy layout ({e})") from None
    m = body[-1].out_features
    if len(low) != m or len(high) != m:
        raise SB3PolicyError(f"{path}: the action space has {len(low)} bounds for {m} actions")
    return SB3MlpPolicy(body, torch.tensor(low), torch.tensor(high), squash)


class SB3Policy:
    """``u = policy(x)``: a trusted SB3 model's own deterministic action for states x (N, n)."""

    def __init__(self, model):
        self.model = model

    def __call__(self, x: torch.Tensor) -> torch.Tensor:
        action, _ = self.model.predict(x.detach().cpu().numpy(), deterministic=True)
        return torch.as_tensor(action, dtype=x.dtype).reshape(x.shape[0], -1)


def load(spec: str | Path, trusted: bool = False):
    """The SB3 agent saved at ``spec`` (``sb3:PATH`` or PATH) as a policy for
    :func:`rl_vs_aqc.evaluate` or the ``extra`` controllers of :func:`rl_vs_aqc.run.evaluate.evaluate`: read
    without unpickling (:func:`read_policy`), or, with ``trusted``, by SB3's own ``load``."""
    if not trusted:
        return read_policy(spec)
    try:
        import stable_baselines3 as sb3
    except ImportError:
        raise SB3PolicyError("Stable-Baselines3 is not installed: pip install -e '.[sb3]'") from None
    path = model_path(str(spec))
    kwargs = _data(path).get("policy_kwargs") or {}
    family = algorithm(path)
    if family == "td3":
        cls = sb3.DDPG if str(kwargs.get("n_critics")) == "1" else sb3.TD3
    elif family == "ppo":
        cls = sb3.A2C if "RMSprop" in str(kwargs.get("optimizer_class", "")) else sb3.PPO
    else:
        cls = sb3.SAC
    return SB3Policy(cls.load(str(path), device="cpu"))
