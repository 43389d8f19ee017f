"""Keep freed memory in the process, so that numpy's large temporaries do not page-fault.

glibc hands a freed block above `M_MMAP_THRESHOLD` back to the kernel, and trims the
top of its heap once more than `M_TRIM_THRESHOLD` is free there (both adjust themselves
as blocks come and go, from 128 KiB and 256 KiB). A Monte-Carlo step allocates dozens of
temporaries of a few hundred kilobytes (one (5, 8, 1000) complex array of robot-repeller
offsets is 640 KB) and frees them a moment later, so the heap's top keeps being trimmed
and each new temporary comes back as fresh pages that fault in when first written: on
the development VM that was about 40 % of a (1000 × 5) batch step. Fixing both
thresholds keeps up to `retained_bytes` of freed memory for the next temporaries.

glibc only (Linux); elsewhere `retain_freed_memory` does nothing and says so. It changes
the whole process, so the commands that step large batches call it, not the library.
"""

from __future__ import annotations

import ctypes

_M_TRIM_THRESHOLD = -1
_M_MMAP_THRESHOLD = -3
# glibc refuses an mmap threshold above HEAP_MAX_SIZE / 2: 32 MiB on 64-bit systems
MMAP_THRESHOLD_MAX_BYTES = 32 * 2**20
RETAINED_BYTES = 64 * 2**20


def retain_freed_memory(retained_bytes: int = RETAINED_BYTES) -> bool:
    """Serve blocks up to 32 MiB from the heap and keep up to `retained_bytes` of it
    free rather than trim it; True if the C library took both settings."""
    try:
        mallopt = ctypes.CDLL(None).mallopt  # the C library this process runs on
    except (OSError, AttributeError):
        return False  # not glibc (macOS, musl without mallopt): nothing to tune
    mallopt.argtypes = (ctypes.c_int, ctypes.c_int)
    mmap_ok = mallopt(_M_MMAP_THRESHOLD, min(retained_bytes, MMAP_THRESHOLD_MAX_BYTES))
    trim_ok = mallopt(_M_TRIM_THRESHOLD, retained_bytes)
    return bool(mmap_ok) and bool(trim_ok)
