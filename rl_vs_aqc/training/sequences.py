"""The sequences a recurrent learner's update samples from its member's buffer (``algo.recurrent``):
L = ``algo.seq_len`` consecutive steps of one plant's row of a collector batch (the buffer stores
each batch's rows end to end, ``train.episode_len`` steps each), with the memory's state stored
before each step and where an episode starts."""

from __future__ import annotations

import math

import torch
from torch import Tensor

from rl_vs_aqc.controllers.recurrent import MEMORY


def count(batch_size: int, seq_len: int, burn_in: int) -> int:
    """How many sequences an update samples: about ``batch_size`` loss steps in all."""
    return math.ceil(batch_size / (seq_len - burn_in))


def sample_starts(n_rows: int, row_len: int, seq_len: int, burn_in: int, n: int,
                  generator: torch.Generator) -> tuple[Tensor, Tensor]:
    """``n`` sequences of the stored rows (``n_rows`` rows of ``row_len`` steps, end to end): the
    L − b loss steps from t0 ~ U{0, …, row_len − (L − b)} in a row ~ U{rows}, the sequence from
    max(t0 − b, 0) → (each sequence's first index in the storage, where its loss steps begin in it).
    A step is a loss step in as many windows as hold it: the first and last L − b − 1 of a row less often."""
    rows = torch.randint(0, n_rows, (n,), generator=generator)
    t0 = torch.randint(0, row_len - (seq_len - burn_in) + 1, (n,), generator=generator)
    start = (t0 - burn_in).clamp(min=0)
    return rows * row_len + start, t0 - start


STORED = (*MEMORY, "is_init")  # what a recurrent learner's buffer keeps beside the transitions
AT_START = ("h0", "c0")  # a sequence's stored state: read at its first step only
