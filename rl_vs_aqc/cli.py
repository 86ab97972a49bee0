"""What the entry points (``train.py``, ``report.py``) share: interrupts and faults end a run in one
line, with nothing half-written.

Every output is written to a temporary name and renamed (:func:`rl_vs_aqc.file_formats.atomic_write`, the
cache's entry directories, torchrl's checkpoints), and the temporary file is removed when the write
is interrupted, so stopping a run at any point leaves complete files or none under the final names;
a training keeps its last checkpoint in ``<cache>/<key>.partial/``, which ``train.resume=true``
continues.
"""

from __future__ import annotations

import errno
import signal
import sys
from collections.abc import Callable
from typing import Any

INTERRUPTED = 130  # the shell's code for a SIGINT'd command


def _interrupt(signum: int, frame: Any) -> None:
    raise KeyboardInterrupt(signal.Signals(signum).name)


def _close_progress_bars() -> None:
    """Close open tqdm bars now, so their last refresh comes before the one line, not after it."""
    from tqdm import tqdm

    for bar in list(getattr(tqdm, "_instances", ())):
        bar.close()


# what an interrupted training leaves (a single seed's or an ensemble's), and how to go on
RESUME = "a training keeps its last checkpoint: rerun with train.resume=true to continue it"


def guarded(fn: Callable[[], Any], hint: str = RESUME) -> int:
    """Run ``fn``; SIGTERM is handled as Ctrl-C. An interrupt prints ``interrupted: …`` with ``hint``
    (how to continue an interrupted training) and returns 130; a full disk prints ``error: no space
    left on device …`` and returns 1; no traceback."""
    previous = signal.signal(signal.SIGTERM, _interrupt)
    try:
        out = fn()
        return out if isinstance(out, int) else 0
    except KeyboardInterrupt as e:
        _close_progress_bars()
        how = str(e) or "SIGINT"
        print(f"interrupted: {how}; every output written so far is complete, none half-written ({hint})",
              file=sys.stderr)
        return INTERRUPTED
    except OSError as e:
        if e.errno != errno.ENOSPC:
            raise
        print(f"error: no space left on device writing {e.filename or 'the outputs'}; nothing half-written "
              "was left under the final names", file=sys.stderr)
        return 1
    finally:
        signal.signal(signal.SIGTERM, previous)
