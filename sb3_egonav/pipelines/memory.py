"""Keep freed memory in a training process instead of handing it back to the OS.

glibc's ``malloc`` serves every block above its mmap threshold (32 MB at most) with a fresh
mapping and unmaps it on ``free``. A training step that allocates a large batch and its
activations then has the kernel zero and fault in every page again at the next step: at large
frames the odometer's training spends a large share of its CPU time in the kernel that way.
:func:`keep_freed_memory` turns that off for the process (no mmap for large blocks, no trimming
of the heap), so freed blocks are reused; the resident size then stays at the peak of the
working set instead of shrinking between steps. ``benchmarks/train_memory.py`` measures it.
"""

from __future__ import annotations

import ctypes
import sys

__all__ = ["keep_freed_memory"]

#: ``mallopt`` parameters (glibc's ``malloc.h``).
_M_TRIM_THRESHOLD = -1
_M_MMAP_MAX = -4


def keep_freed_memory() -> bool:
    """Make glibc's allocator keep freed memory for reuse in this process.

    Returns:
        Whether it applied: ``False`` where the C library is not glibc (macOS, musl, Windows),
        which is left as it is.
    """
    if not sys.platform.startswith("linux"):
        return False
    try:
        mallopt = ctypes.CDLL(None).mallopt
    except (OSError, AttributeError):
        return False
    mallopt.argtypes = [ctypes.c_int, ctypes.c_int]
    mallopt.restype = ctypes.c_int
    return bool(mallopt(_M_MMAP_MAX, 0)) and bool(mallopt(_M_TRIM_THRESHOLD, 2**31 - 1))
