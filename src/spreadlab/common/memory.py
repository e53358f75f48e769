"""Keep freed memory in the process: a training iteration reuses its buffers' pages.

A training iteration allocates and frees the same large tensors every time (a rollout's stacks,
a minibatch's activations and gradients: tens of MB each at ``preset=wide``). glibc's malloc
hands a large block back to the kernel when it is freed (blocks over its mmap threshold, and the
top of the heap once more than its trim threshold is free), so the next iteration's tensors start
on fresh pages, and every page's first touch is a page fault: tens of thousands an iteration at
``preset=wide`` (``benchmarks/profile_iteration.py`` counts them; docs/performance.md).

``keep_freed_memory`` sets the two thresholds once per process, as the environment variables
``MALLOC_MMAP_THRESHOLD_`` and ``MALLOC_TRIM_THRESHOLD_`` would: blocks up to 32 MiB come from
the heap, and the heap keeps what is freed. The process then holds its peak working set until it
ends, as a caching allocator would. Where the user has chosen malloc's behaviour (one of
``USER_CHOICES`` set, a ``glibc.malloc`` tunable, or another allocator preloaded), has turned this
off (``SPREADLAB_KEEP_FREED_MEMORY=0``, that value only: freed memory goes back to the system, as
glibc decides), or the C library is not glibc, nothing is changed. Only where memory comes from
changes, not what is computed in it.

It is a setting of the whole process, so only a process's entry calls it: the ``spreadlab``
commands that train (``cli.TRAINING_COMMANDS``), the local workers they start, and the training
benchmarks. A library function never does (``build_trainer``, eval, render, a Ray worker).
"""

from __future__ import annotations

import ctypes
import logging
import os
import platform
import sys
from collections.abc import Mapping

log = logging.getLogger(__name__)

M_TRIM_THRESHOLD = -1
M_MMAP_THRESHOLD = -3
"""glibc's ``mallopt`` parameters (malloc.h)."""
MMAP_THRESHOLD = 32 * 2**20
"""The largest mmap threshold glibc accepts on 64-bit systems (``DEFAULT_MMAP_THRESHOLD_MAX``)."""
TRIM_THRESHOLD = 2**31 - 1
"""The largest value ``mallopt`` takes (an ``int``): the heap is never trimmed in practice."""
USER_CHOICES = (
    "MALLOC_MMAP_THRESHOLD_", "MALLOC_TRIM_THRESHOLD_", "MALLOC_TOP_PAD_", "MALLOC_MMAP_MAX_",
)  # fmt: skip
OTHER_ALLOCATORS = ("jemalloc", "tcmalloc", "mimalloc")
OPT_OUT = "SPREADLAB_KEEP_FREED_MEMORY"
"""``0`` there: leave malloc as glibc has it."""

_done: bool | None = None


def user_chose_malloc(environ: Mapping[str, str]) -> bool:
    """Whether the environment already says how malloc should behave (or that spreadlab should
    leave it as it is: ``OPT_OUT``)."""
    preload = environ.get("LD_PRELOAD", "")
    return (
        environ.get(OPT_OUT) == "0"
        or any(name in environ for name in USER_CHOICES)
        or "glibc.malloc" in environ.get("GLIBC_TUNABLES", "")
        or any(name in preload for name in OTHER_ALLOCATORS)
    )


def keep_freed_memory() -> bool:
    """Set glibc's thresholds so freed memory stays in the process (once; later calls return
    the first call's answer). True where they were set."""
    global _done
    if _done is None:
        _done = _set_thresholds()
    return _done


def _set_thresholds() -> bool:
    glibc = sys.platform == "linux" and platform.libc_ver()[0] == "glibc"
    if not glibc or user_chose_malloc(os.environ):
        return False
    try:
        libc = ctypes.CDLL(None)  # the process's own C library: glibc's mallopt
        # Both: setting either one turns off glibc's own adjustment of the mmap threshold, so a
        # trim threshold alone would leave the mmap threshold where that adjustment had got to
        # (128 KiB in a fresh process: every tensor mapped afresh). The mmap one first: the trim
        # one is set only where it took.
        done = bool(libc.mallopt(M_MMAP_THRESHOLD, MMAP_THRESHOLD))
        done = done and bool(libc.mallopt(M_TRIM_THRESHOLD, TRIM_THRESHOLD))
    except (OSError, AttributeError) as err:
        log.debug("malloc thresholds left as they are: %s", err)
        return False
    if not done:
        log.debug("malloc thresholds: mallopt refused a value; left as glibc has them")
    return done
