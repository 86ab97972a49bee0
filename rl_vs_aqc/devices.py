"""Where a run computes: the ``device`` key (``cpu``, ``cuda``, ``cuda:<index>`` or ``auto``) resolved
to a torch device, and the dataclasses of tensors the env path is built from moved onto it.

Random draws stay on the CPU's generators whatever the device (the training box's x0, the episode
conditions, the replay indices, TD3's and SAC's noise; the channel is counter-based), so a run on a
GPU draws the numbers its CPU twin draws and differs from it by floating-point rounding alone.
"""

from __future__ import annotations

import dataclasses
import re
from typing import TypeVar

import torch
from torch import Tensor

DEVICE_NAMES = "cpu, cuda, cuda:<index> or auto"
T = TypeVar("T")


def resolve(name: str) -> str:
    """``name`` as the device a run uses: ``auto`` is ``cuda`` when torch sees one, else ``cpu``.
    Raises ValueError (with what is allowed) for another name or a CUDA device torch does not see."""
    if not isinstance(name, str) or not re.fullmatch(r"cpu|auto|cuda(:\d+)?", name):
        raise ValueError(f"must be {DEVICE_NAMES}")
    if name == "cpu":
        return name
    count = torch.cuda.device_count() if torch.cuda.is_available() else 0
    if name == "auto":
        return "cuda" if count else "cpu"
    index = int(name.partition(":")[2] or 0)
    if index >= count:
        raise ValueError(f"needs a CUDA device torch sees, and it sees {count} "
                         f"(torch.cuda.is_available() is {count > 0}): use cpu or auto")
    return name


def moved(obj: T, device: torch.device | str) -> T:
    """A frozen dataclass with its tensor fields on ``device`` (``obj`` itself when all are there)."""
    device = torch.device(device)
    changes = {f.name: v.to(device) for f in dataclasses.fields(obj)
               if isinstance(v := getattr(obj, f.name), Tensor) and v.device != device}
    return dataclasses.replace(obj, **changes) if changes else obj
