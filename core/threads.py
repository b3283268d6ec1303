"""Torch's CPU thread count for a block of work, restored afterwards.

The fits are chains of small tensor operations: on a 2-core machine one intra-op thread is
faster than two (the second thread costs more in synchronisation than it brings, and it fights
any other process for the other core), while the free-zone network's large batches gain from
both. Each piece of work says what it wants; nothing changes torch's setting for good.
"""
from __future__ import annotations

from contextlib import contextmanager

import torch


@contextmanager
def torch_threads(n: int | None):
    """Run the block with ``n`` torch CPU threads (None or 0: leave the setting as it is)."""
    if not n:
        yield
        return
    old = torch.get_num_threads()
    if old != int(n):
        torch.set_num_threads(int(n))
    try:
        yield
    finally:
        if torch.get_num_threads() != old:
            torch.set_num_threads(old)
