"""Torch's thread count for the small networks here.

torch starts one intra-op thread per core. The networks of this project are tiny (tens of
units a layer), so those threads spend their time waking each other: on a 2-core machine that
is busy with anything else, PPO with an `SNNPolicy` ran several times slower with torch's
default than on one thread (``benchmarks/torch_threads.py``; docs/benchmarks.md, "Torch
threads"). The command line and the examples therefore
run torch on one thread unless told otherwise; call :func:`set_torch_threads` (or
``torch.set_num_threads(1)``) in your own SB3 scripts for the same speed.
"""

from __future__ import annotations

import torch

#: torch threads the command line and the examples use unless told otherwise
DEFAULT_TORCH_THREADS = 1


def set_torch_threads(threads: int = DEFAULT_TORCH_THREADS) -> int:
    """Run torch's intra-op work of this process on ``threads`` threads; return the count before.

    Raises:
        ValueError: ``threads`` is not an integer >= 1.
    """
    if isinstance(threads, bool) or not isinstance(threads, int) or threads < 1:
        raise ValueError(f"torch threads must be an integer >= 1, got {threads!r}")
    before = torch.get_num_threads()
    torch.set_num_threads(threads)
    return before
