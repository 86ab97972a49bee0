"""The evaluation grid: one plant per cell of α2 × p̄ × t_d × x0 × channel seed."""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor


@dataclass(frozen=True)
class Grid:
    """Per-plant values, each (N,) (``x0`` (N, n)); cells ordered α2, p̄, t_d, x0, seed."""

    alpha2: Tensor
    p_bar: Tensor
    t_d: Tensor
    x0_index: Tensor
    x0: Tensor
    seed: Tensor

    def __len__(self) -> int:
        return int(self.t_d.shape[0])

    def subset(self, idx: Tensor) -> Grid:
        return Grid(**{f: getattr(self, f)[idx] for f in self.__dataclass_fields__})


def make_grid(alpha2: list[float], p_bar: list[float], t_d: list[int], x0: list[list[float]],
              n_seeds: int, dtype: torch.dtype = torch.float64) -> Grid:
    """Cartesian product of the axes; ``seed`` is the channel-stream index 0..n_seeds−1, shared by
    every cell with that index (common random numbers across α2, t_d, x0 and controllers).
    A cell with p̄ = 0 loses no packet whatever its stream, so it keeps seed 0 only (its other
    seeds would repeat the same rollout)."""
    sizes = (len(alpha2), len(p_bar), len(t_d), len(x0), n_seeds)
    a, p, t, i, s = (c.reshape(-1) for c in torch.meshgrid(*(torch.arange(n) for n in sizes), indexing="ij"))
    keep = (s == 0) | (torch.tensor(p_bar, dtype=torch.float64)[p] > 0)  # in the product's order
    a, p, t, i, s = (c[keep] for c in (a, p, t, i, s))
    x0_t = torch.tensor(x0, dtype=dtype)
    return Grid(alpha2=torch.tensor(alpha2, dtype=dtype)[a], p_bar=torch.tensor(p_bar, dtype=dtype)[p],
                t_d=torch.tensor(t_d, dtype=torch.int64)[t], x0_index=i, x0=x0_t[i], seed=s)
