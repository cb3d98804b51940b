"""What an agent process keeps once it is warm: not the compiler's code, and few Zenoh threads.

An agent compiles nothing after `warm_up` has loaded its kernels from numba's cache, yet getting
there touches ~67 MiB of libllvmlite (numba compiles its runtime, the NRT, on first use), and those
pages stay resident for the life of the process: 40 % of an idle agent's RSS. They are clean copies
of the file, so this process can drop them from its page tables (`MADV_DONTNEED`); should numba
ever compile again (a new signature), they fault back in from the page cache. Nothing is lost but
the residency. Mappings with a dirty or copied page (relocations, .data, .bss) are left alone:
dropping those would lose their contents.

On a host running many agents the file pages are shared, so the machine saves them once, not per
agent; what each agent owns alone is its anonymous memory (Python objects, mostly numba's).
"""

from __future__ import annotations

import ctypes
import os
import sys
from pathlib import Path

MADV_DONTNEED = 4  # <sys/mman.h> on Linux
COMPILER_LIBS = ("libllvmlite",)


def _clean_mappings(smaps: str, names: tuple[str, ...]) -> list[tuple[int, int]]:
    """(start, end) of the read-only file mappings of `names` with no dirty or anonymous page."""
    out: list[tuple[int, int]] = []
    span: tuple[int, int] | None = None
    clean = False
    for line in smaps.splitlines():
        head, _, rest = line.partition(" ")
        if "-" in head and not head.endswith(":"):  # a mapping's header: start-end perms offset dev inode path
            if span is not None and clean:
                out.append(span)
            fields = rest.split()
            path = fields[4] if len(fields) > 4 else ""
            start, end = (int(x, 16) for x in head.split("-"))
            span = (start, end)
            clean = "w" not in fields[0] and any(n in Path(path).name for n in names)
        elif clean and head in ("Private_Dirty:", "Shared_Dirty:", "Anonymous:") and int(rest.split()[0]) > 0:
            clean = False
    if span is not None and clean:
        out.append(span)
    return out


def release_compiler_pages(names: tuple[str, ...] = COMPILER_LIBS) -> int:
    """Drop this process's clean pages of the compiler libraries; returns the bytes of mappings advised.

    Never blocks for long (one read of /proc/self/smaps). A no-op returning 0 where there is no
    /proc (not Linux). Call it after `warm_up`, once numba has nothing left to compile.
    """
    if not sys.platform.startswith("linux"):
        return 0
    try:
        smaps = Path("/proc/self/smaps").read_text()
    except OSError:
        return 0
    libc = ctypes.CDLL(None, use_errno=True)
    libc.madvise.argtypes = [ctypes.c_void_p, ctypes.c_size_t, ctypes.c_int]
    released = 0
    for start, end in _clean_mappings(smaps, names):
        if libc.madvise(start, end - start, MADV_DONTNEED) == 0:
            released += end - start
    return released


# One worker thread in each of Zenoh's runtime pools instead of one per core: an agent's traffic is
# a few hundred small samples a second, and fewer threads mean fewer hand-offs per sample. Measured
# with 20 agent processes on 2 cores: 12-15 % less CPU per agent (benchmarks/scale.py, 2 paired runs).
_ONE = "(worker_threads: 1, max_blocking_threads: 1)"
LEAN_ZENOH_RUNTIME = f"(rx: {_ONE}, tx: {_ONE}, app: {_ONE}, acc: {_ONE}, net: {_ONE})"


def lean_zenoh_runtime() -> None:
    """Use LEAN_ZENOH_RUNTIME unless the user set ZENOH_RUNTIME; call before the first session opens."""
    os.environ.setdefault("ZENOH_RUNTIME", LEAN_ZENOH_RUNTIME)
