"""glibc's malloc thresholds, set for the process's workload (Linux with glibc only).

glibc serves a block of at least M_MMAP_THRESHOLD bytes by its own mmap and unmaps it on
free; smaller blocks come from the heap, whose top is given back to the system when more than
M_TRIM_THRESHOLD bytes are free there. By default the mmap threshold starts at 128 kB and
rises (to at most 32 MB) each time a mapped block is freed. Two workloads want opposite
settings:

- the dashboard (`return_large_blocks`): a robot switch frees the old arm's mesh buffers
  (MBs each); with the rising threshold the next arm's land in the heaps of viser's worker
  threads, which fragment and never shrink (RSS grew ~25 MB per iiwa14 ↔ panda round trip).
  A fixed 256 kB threshold maps each large buffer and unmaps it when freed
  (`bench/bench_robot_switches.py`);
- a sweep worker (`reuse_large_blocks`): run after run allocates the same large arrays (the
  log, 12 000 rows × 47 values = 4.5 MB for the course's task; the metrics' temporaries of
  12 000 × 7). Mapped fresh each time, every page of them faults on first touch, which on
  this kind of virtual machine costs ~1 µs per 4 kB page: ~2 ms of a 45 ms run. Served from a
  heap that is not trimmed, they reuse pages already touched. The price: the worker's RSS
  stays at the largest run's peak (blocks over the 32 MB cap are still mapped and unmapped).
"""

from __future__ import annotations

import sys

M_TRIM_THRESHOLD = -1  # mallopt parameter numbers (glibc's malloc.h)
M_MMAP_THRESHOLD = -3
MMAP_THRESHOLD_MAX = 32 * 1024 * 1024  # glibc's cap on M_MMAP_THRESHOLD on 64-bit [bytes]


def mallopt(param: int, value: int) -> bool:
    """glibc's mallopt(param, value); False where it is not glibc or it refuses."""
    if not sys.platform.startswith("linux"):
        return False
    try:
        import ctypes

        libc = ctypes.CDLL("libc.so.6")
        return bool(libc.mallopt(int(param), int(value)))
    except (OSError, AttributeError):  # not glibc (musl, …): leave the allocator alone
        return False


def return_large_blocks(nbytes: int = 256 * 1024) -> bool:
    """Serve every allocation ≥ `nbytes` by its own mmap, so freeing it returns the memory to
    the system (a fixed threshold also turns the rising adjustment off): the dashboard's."""
    return mallopt(M_MMAP_THRESHOLD, nbytes)


def reuse_large_blocks(trim_bytes: int = 256 * 1024 * 1024) -> bool:
    """Serve allocations up to glibc's 32 MB cap from the heap and keep up to `trim_bytes` of
    freed heap, so a worker's next run reuses pages the last one touched: a sweep worker's."""
    return mallopt(M_MMAP_THRESHOLD, MMAP_THRESHOLD_MAX) and mallopt(M_TRIM_THRESHOLD, trim_bytes)


__all__ = ["M_MMAP_THRESHOLD", "M_TRIM_THRESHOLD", "mallopt", "return_large_blocks", "reuse_large_blocks"]
