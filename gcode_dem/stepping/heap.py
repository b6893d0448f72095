"""glibc's heap held while a big part steps.

A big part's steps make and drop numpy temporaries of megabytes each, many per step.
glibc gives the top of its heap back to the system whenever more than its trim threshold
is free there, and maps each block above its mmap threshold afresh, so the next step
faults the same pages in again, 4 KiB at a time when no huge page is at hand: resumed at
450,000 elements, the 100 x 100 x 100 block spent 19-32 s of 200 in the kernel, on 4-8
million page faults, against 7-8 s and 0.3 million with the heap held, and stepped 12-42 %
further (docs/performance.md). Held means: blocks up to glibc's largest mmap threshold
come from the heap, and nothing is trimmed until the stepping ends, when both thresholds
go back to glibc's defaults and the free top of the heap is returned. Elsewhere (no glibc:
macOS, Windows) nothing changes.
"""

from __future__ import annotations

import contextlib
import ctypes
import ctypes.util
import functools
from collections.abc import Iterator

M_TRIM_THRESHOLD, M_MMAP_THRESHOLD = -1, -3  # (glibc's malloc.h)
#: Held: the ceiling of glibc's own dynamic mmap threshold on 64 bits, 32 MiB (a million
#: elements' temporaries are below it), and a trim threshold of 2 GiB (a C int's most),
#: which the stepping's free blocks do not reach.
HELD_MMAP, HELD_TRIM = 32 << 20, (1 << 31) - 1
#: glibc's defaults, restored after (its dynamic thresholds stay off from then on).
DEFAULT_MMAP, DEFAULT_TRIM = 128 << 10, 128 << 10


@functools.cache
def _glibc() -> ctypes.CDLL | None:
    name = ctypes.util.find_library("c")
    try:
        libc = ctypes.CDLL(name)
        libc.mallopt.argtypes = (ctypes.c_int, ctypes.c_int)
        libc.malloc_trim.argtypes = (ctypes.c_size_t,)
    except (OSError, AttributeError, TypeError):
        return None
    return libc


@contextlib.contextmanager
def held(active: bool = True) -> Iterator[bool]:
    """The heap held (see the module docstring) inside the block, if ``active`` and the
    process runs on glibc; yields whether it is."""
    libc = _glibc() if active else None
    if libc is None or not libc.mallopt(M_MMAP_THRESHOLD, HELD_MMAP):
        yield False
        return
    libc.mallopt(M_TRIM_THRESHOLD, HELD_TRIM)
    try:
        yield True
    finally:
        libc.mallopt(M_TRIM_THRESHOLD, DEFAULT_TRIM)
        libc.mallopt(M_MMAP_THRESHOLD, DEFAULT_MMAP)
        libc.malloc_trim(0)
