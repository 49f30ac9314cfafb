"""Host allocator setting for the per-frame work on the CPU: rendering workers, training, fusion (glibc; a
no-op elsewhere).

By default glibc hands memory back to the kernel once enough of it is free at the top of the heap, and
serves large blocks with fresh mappings; either way the next use of that memory page-faults and is zeroed
again. A DA-RNN training step holds a 3-frame graph, so its peak lies above what stays allocated between
steps and every step paid for its activations that way (at 320x240: ~93,000 page faults and ~0.17 s of
system time per step, where the FCN's one-frame steps reuse their memory and paid none); a render worker's
depth noise, a hundred 640x480 numpy temporaries a frame, ran 1.5x slower for the same reason. Keeping freed
memory mapped, as PyTorch's CUDA caching allocator, jemalloc and tcmalloc do, removes that cost; the
price is that the process keeps its peak resident size. Blocks over 32 MiB, which glibc would map on their
own whatever the threshold, come from the heap as well (no mmap at all): FCN-8s's fc6 gradient (411 MB)
was mapped and page-faulted anew every step, 36-46% of its bf16 training step at 160x120. The heap then also
keeps a few freed large blocks that fit no later request exactly (FCN-8s's peak 2.0 -> 2.4 GB). Fusion
asks for ``map_large``: its blocks over 32 MiB are the map's storage, which grows by doubling, and kept in
the heap each old copy stayed resident (a 60-frame 4 x 4 x 3 m room at 5 mm peaked at 3.93-4.00 GiB
against 3.52 with them mapped); its per-frame temporaries are smaller and still come from the heap.
"""
from __future__ import annotations

import ctypes
import ctypes.util
import functools

_M_TRIM_THRESHOLD = -1
_M_MMAP_THRESHOLD = -3
_M_MMAP_MAX = -4
_MMAP_MAX_THRESHOLD = 32 << 20  # glibc's upper limit for M_MMAP_THRESHOLD on 64-bit systems
_MMAP_MAX_DEFAULT = 65536  # glibc's default M_MMAP_MAX
_TRIM_NEVER = 2**31 - 1  # the largest value mallopt takes: keep up to 2 GiB free at the top of the heap


@functools.cache
def _mallopt():
    """glibc's mallopt, or None where there is none."""
    name = ctypes.util.find_library("c")
    if name is None:
        return None
    try:
        mallopt = ctypes.CDLL(name).mallopt
    except (OSError, AttributeError):  # not glibc (musl, macOS)
        return None
    mallopt.argtypes, mallopt.restype = [ctypes.c_int, ctypes.c_int], ctypes.c_int
    return mallopt


def retain_freed_memory(map_large: bool = False) -> bool:
    """Ask glibc's malloc to keep freed memory for reuse: blocks up to 32 MiB from the heap, no trimming
    below 2 GiB free, and larger blocks from the heap too (``map_large`` False: a training step's large
    gradients reused) or mapped on their own and given back when freed (True: a map that grows by
    doubling). Returns whether it took effect; may be called again to switch."""
    mallopt = _mallopt()
    if mallopt is None:
        return False
    # (where the heap cannot grow, glibc still falls back to a mapping: no allocation fails for this)
    return (bool(mallopt(_M_MMAP_THRESHOLD, _MMAP_MAX_THRESHOLD))
            and bool(mallopt(_M_MMAP_MAX, _MMAP_MAX_DEFAULT if map_large else 0))
            and bool(mallopt(_M_TRIM_THRESHOLD, _TRIM_NEVER)))
