"""Counter-based random numbers: u = H(stream, counter) ∈ [0, 1).

Each plant draws from its own stream, indexed by the step counter, so a plant's channel does not
depend on which other plants share its batch, and the same (stream, counter) always gives the same
number. H is SplitMix64's finaliser (Steele, Lea & Flood 2014) applied to a mix of both integers.
"""

from __future__ import annotations

import torch
from torch import Tensor

_MASK64 = (1 << 64) - 1
_GOLDEN = 0x9E3779B97F4A7C15
_M1 = 0xBF58476D1CE4E5B9
_M2 = 0x94D049BB133111EB


def _signed(c: int) -> int:
    return c - (1 << 64) if c >= 1 << 63 else c


def _shr(z: Tensor, s: int) -> Tensor:
    """Logical right shift of int64 (torch's >> is arithmetic)."""
    return (z >> s) & ((1 << (64 - s)) - 1)


def mix64(z: Tensor) -> Tensor:
    """SplitMix64 finaliser on int64 tensors (wrapping arithmetic, two's complement)."""
    z = (z ^ _shr(z, 30)) * _signed(_M1)
    z = (z ^ _shr(z, 27)) * _signed(_M2)
    return z ^ _shr(z, 31)


def stream_keys(seed: int, index: Tensor) -> Tensor:
    """One 64-bit key per stream from the run's seed and a stream index."""
    z = torch.as_tensor(index, dtype=torch.int64) + _signed((seed * _GOLDEN) & _MASK64)
    return mix64(mix64(z) + _signed(_GOLDEN))


def uniform(keys: Tensor, counter: Tensor, dtype: torch.dtype = torch.float64) -> Tensor:
    """u ∈ [0, 1) from the top 53 bits of H(key, counter); broadcasts ``keys`` against ``counter``."""
    z = mix64(keys + torch.as_tensor(counter, dtype=torch.int64) * _signed(_GOLDEN))
    return _shr(z, 11).to(dtype) * (2.0**-53)


def reference_uniform(key: int, counter: int) -> float:
    """Pure-Python twin of :func:`uniform` (unbounded ints mod 2⁶⁴), the independent check."""
    def mix(z: int) -> int:
        z &= _MASK64
        z = ((z ^ (z >> 30)) * _M1) & _MASK64
        z = ((z ^ (z >> 27)) * _M2) & _MASK64
        return z ^ (z >> 31)
    z = mix((key & _MASK64) + counter * _GOLDEN)
    return (z >> 11) * 2.0**-53
