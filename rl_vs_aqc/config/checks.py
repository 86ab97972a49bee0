"""The checks every group's validation shares: :class:`ConfigError` (one line naming the key, the
value and what is allowed), a group's raw dict read through its schema, numbers, ranges, matrices."""

from __future__ import annotations

import dataclasses
import functools
import math
from collections.abc import Callable, Sequence
from typing import Any, TypeVar

import torch
from omegaconf import OmegaConf
from omegaconf.errors import OmegaConfBaseException

T = TypeVar("T")


class ConfigError(ValueError):
    """A configuration value that is not allowed: ``key=value: what is allowed``."""

    def __init__(self, key: str, value: Any, allowed: str):
        self.key, self.value, self.allowed = key, value, allowed
        super().__init__(f"{key}={value!r}: {allowed}")


@functools.cache
def schema(cls: type) -> type:
    """``cls``'s fields and types in a non-frozen dataclass, every value missing: the schema Hydra
    and OmegaConf check a group's yaml against (the yaml is the one home of the values)."""
    return dataclasses.make_dataclass(f"{cls.__name__}Schema", [(f.name, f.type) for f in dataclasses.fields(cls)])


def structured(group: str, cls: type[T], raw: Any) -> T:
    """Group ``group``'s resolved dict as ``cls``: an unknown key, a missing one or a value of the
    wrong type raises :class:`ConfigError` naming ``group.<key>`` (OmegaConf checks the types)."""
    if not isinstance(raw, dict):
        raise ConfigError(group, raw, f"must be the {group} group's settings (conf/{group}/)")
    try:
        merged = OmegaConf.to_container(OmegaConf.merge(OmegaConf.structured(schema(cls)), raw),
                                        throw_on_missing=True)
    except OmegaConfBaseException as e:
        key = getattr(e, "full_key", None) or getattr(e, "key", None)
        name = str(key).split("[")[0].split(".")[0] if key else None
        raise ConfigError(f"{group}.{key}" if key else group, raw.get(name) if name else sorted(raw),
                          " ".join(str(e).split("\n")[0].split())) from None
    return cls(**merged)


def number(key: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ConfigError(key, value, "must be a finite number")
    return float(value)


def integer(key: str, value: Any) -> int:
    if isinstance(value, bool) or not isinstance(value, int) and not (
            isinstance(value, float) and value.is_integer()):
        raise ConfigError(key, value, "must be an integer")
    return int(value)


def at_least(group: str, obj: Any, keys: Sequence[str], low: float, strict: bool = False, whole: bool = False,
             note: str = "") -> None:
    """Each of ``keys`` of ``obj`` a finite number (an integer with ``whole``) ≥ ``low`` (> with
    ``strict``); ``note`` ends the message."""
    for key in keys:
        name, raw = f"{group}.{key}", getattr(obj, key)
        v = integer(name, raw) if whole else number(name, raw)
        if v < low or strict and v == low:
            kind = "an integer " if whole else ""
            raise ConfigError(name, raw, f"must be {kind}{'>' if strict else '≥'} {low:g}{note}")


def axis(key: str, value: Any) -> list:
    """A number or a list of numbers (a grid axis)."""
    items = list(value) if isinstance(value, Sequence) and not isinstance(value, str) else [value]
    if not items:
        raise ConfigError(key, value, "must be a number or a non-empty list of numbers")
    return items


def interval(key: str, value: list | None, inside: Callable[[float], bool], rule: str) -> None:
    """A training distribution's ``[lo, hi]`` (or null), both ends satisfying ``inside``."""
    if value is None:
        return
    if len(value) != 2:
        raise ConfigError(key, value, "must be a range [lo, hi] (or null)")
    lo, hi = (number(key, v) for v in value)
    if lo > hi:
        raise ConfigError(key, [lo, hi], "must have lo ≤ hi")
    if not (inside(lo) and inside(hi)):
        raise ConfigError(key, [lo, hi], rule)


def matrix(key: str, value: Any, shape: tuple[int, int] | None = None) -> torch.Tensor:
    try:
        t = torch.tensor(value, dtype=torch.float64)
    except (TypeError, ValueError) as e:
        raise ConfigError(key, value, "must be a matrix (a list of equal-length rows)") from e
    if t.dim() != 2 or (shape is not None and tuple(t.shape) != shape):
        want = f"a {shape[0]}×{shape[1]} matrix" if shape else "a matrix (list of rows)"
        raise ConfigError(key, value, f"must be {want}")
    if not torch.isfinite(t).all():
        raise ConfigError(key, value, "must have finite entries")
    return t


def stabilizable(A: torch.Tensor, B: torch.Tensor) -> bool:
    """PBH test: rank [A − λI, B] = n for every eigenvalue with |λ| ≥ 1."""
    n = A.shape[0]
    for lam in torch.linalg.eigvals(A):
        if abs(lam) >= 1 - 1e-12:
            M = torch.cat([A.to(torch.complex128) - lam * torch.eye(n, dtype=torch.complex128),
                           B.to(torch.complex128)], dim=1)
            if torch.linalg.matrix_rank(M) < n:
                return False
    return True
