"""Keep freed heap memory in the process while the CIR pipeline runs (glibc only).

Every block of the CIR pipeline (:data:`uwbml.sim.simulator.BLOCK_ROWS` rows)
allocates and frees ~20 MB of numpy temporaries (ray arrays, the pulse
contributions, magnitudes).  glibc returns a freed heap top larger than its trim
threshold (by default twice the dynamic mmap threshold, a few MB) to the
operating system, so the next block touches fresh pages again: ~2500 minor page
faults per block, 3-8 ms of system time against ~25 ms of user time on a
DW1000 block (measured on the 2-vCPU KVM box of issue 18).  Raising the trim
threshold to :data:`TRIM_THRESHOLD_BYTES` keeps up to that much freed memory
mapped; the faults drop to ~50 per block.  The mmap threshold has to be set
with it (any ``mallopt`` call freezes glibc's dynamic mmap threshold at its
current value); :data:`MMAP_THRESHOLD_BYTES` is glibc's own upper bound of the
dynamic threshold, i.e. the value it reaches by itself after the first block.

The settings are process-wide and affect only how much freed memory stays
mapped (at most :data:`TRIM_THRESHOLD_BYTES` per malloc arena), never a
computed value.  They are applied once, the first time the CIR pipeline runs;
``UWBML_RETAIN_HEAP=0`` in the environment leaves the allocator alone.  On a
non-glibc C library nothing is done.
"""

from __future__ import annotations

import ctypes
import os
import platform
import threading

__all__ = ["TRIM_THRESHOLD_BYTES", "MMAP_THRESHOLD_BYTES", "retain_freed_heap"]

#: freed memory at the top of a malloc arena kept mapped (bytes)
TRIM_THRESHOLD_BYTES = 64 << 20
#: allocations from this size on are mmapped (glibc's DEFAULT_MMAP_THRESHOLD_MAX on 64-bit)
MMAP_THRESHOLD_BYTES = 32 << 20

# glibc <malloc.h>
_M_TRIM_THRESHOLD = -1
_M_MMAP_THRESHOLD = -3

_lock = threading.Lock()
_state: dict[str, bool] = {}


def retain_freed_heap() -> bool:
    """Apply the allocator settings of this module once per process; return whether they are in force.

    False on a non-glibc platform, with ``UWBML_RETAIN_HEAP=0``, or when
    ``mallopt`` refuses a value.
    """
    with _lock:
        if "applied" not in _state:
            _state["applied"] = _apply()
        return _state["applied"]


def _apply() -> bool:
    if os.environ.get("UWBML_RETAIN_HEAP", "1") == "0":
        return False
    if platform.system() != "Linux" or platform.libc_ver()[0] != "glibc":
        return False
    try:
        mallopt = ctypes.CDLL(None).mallopt
    except (OSError, AttributeError):  # pragma: no cover - glibc always has it
        return False
    mallopt.argtypes = [ctypes.c_int, ctypes.c_int]
    mallopt.restype = ctypes.c_int
    # mmap threshold first: glibc derives nothing from it once set, and the trim threshold
    # must not fall below it
    return bool(mallopt(_M_MMAP_THRESHOLD, MMAP_THRESHOLD_BYTES)) and bool(mallopt(_M_TRIM_THRESHOLD, TRIM_THRESHOLD_BYTES))
