"""The numba seam: every kernel of the package is decorated with this `njit`, compiled ahead or just in time.

By default `njit` is numba's (`numba.njit`, the kernels compiled on first call and cached next to
their source). An agent process may instead fly with the same kernels compiled ahead of time into
an extension module (`agents.compiled` builds it from these very functions with numba's `pycc`):
`use_compiled` loads it, before any kernel module is imported, and from then on `njit` hands out
the module's compiled functions in place of numba dispatchers, so the process never imports numba
or llvmlite (about 65 MiB of RSS, and the numba runtime's Python objects besides). A kernel the
module does not hold (one the agent's warm-up never calls) runs as plain Python, logged once: the
same arithmetic, far slower; tests/unit/test_compiled.py checks that flying meets none.

The module is kept in a per-user cache folder (`cache_dir`), named by a key of everything it was
built from (`kernel_key`: the package's sources, Python's and numba's versions, the CPU), so a
changed source, another numba or another machine never loads a stale one: the process then runs
numba's kernels, as without it.
"""

from __future__ import annotations

import hashlib
import importlib.util
import logging
import os
import sys
import sysconfig
from collections.abc import Callable
from pathlib import Path
from types import ModuleType
from typing import Any

log = logging.getLogger("swarm.kernels")

PACKAGES = ("swarm", "agents", "sim")  # the sources the key covers: every .py file of these
CACHE_ENV = "SWARM_KERNEL_CACHE"  # a folder for the compiled kernels instead of the per-user one
MODULE_PREFIX = "swarm_kernels_"

_compiled: ModuleType | None = None  # the loaded module, once `use_compiled` succeeded
_imported_kernels = False  # a kernel was decorated already (too late to switch)
fallbacks: dict[str, int] = {}  # kernel -> calls run as plain Python (compiled mode, not in the module)


def export_name(module: str, name: str) -> str:
    """The compiled module's name for kernel `name` of `module` (dots are not allowed in it)."""
    return f"{module}.{name}".replace(".", "__")


def cache_dir() -> Path:
    """Where the compiled kernels are kept: $SWARM_KERNEL_CACHE, else the user's cache folder (XDG)."""
    if os.environ.get(CACHE_ENV):
        return Path(os.environ[CACHE_ENV])
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "zenoh-swarm" / "kernels"


def _cpu_id() -> bytes:
    """What names this machine's CPU for the compiled code: its model and feature flags (Linux), else the arch."""
    try:
        with open("/proc/cpuinfo", "rb") as f:
            head = f.read(1 << 16).split(b"\n\n", 1)[0]
        return b"\n".join(line for line in head.splitlines() if line.startswith((b"model name", b"flags")))
    except OSError:
        import platform

        return f"{platform.machine()} {platform.processor()}".encode()


def _numba_version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("numba")
    except PackageNotFoundError:
        return "none"


def package_root() -> Path:
    """The folder that holds the three packages (site-packages, or a checkout)."""
    return Path(__file__).resolve().parents[2]


def kernel_key() -> str:
    """A hex digest of everything the compiled module depends on.

    Every .py file of the three packages (the kernels, and the warm-up and batch whose calls fix the
    kernels' argument types), Python's version, numba's version and the CPU's model and flags.
    """
    h = hashlib.sha256()
    for part in (sys.version, _numba_version(), sysconfig.get_config_var("EXT_SUFFIX") or ""):
        h.update(part.encode() + b"\0")
    h.update(_cpu_id() + b"\0")
    root = package_root()
    for pkg in PACKAGES:
        for p in sorted((root / pkg).rglob("*.py")):
            h.update(p.relative_to(root).as_posix().encode() + b"\0")
            h.update(p.read_bytes() + b"\0")
    return h.hexdigest()


def module_name(key: str) -> str:
    """The compiled module's import name for `key`."""
    return MODULE_PREFIX + key[:20]


def compiled_path(key: str) -> Path:
    """The compiled module's file for `key` in `cache_dir()`."""
    return cache_dir() / (module_name(key) + (sysconfig.get_config_var("EXT_SUFFIX") or ".so"))


def use_compiled(path: Path) -> bool:
    """Load the compiled kernels at `path` and hand them out from `njit` from now on.

    Call it before any kernel module is imported (False if one was, or if there is no such file, or
    it does not load). Lockstep, hosts of many agents and the tests keep numba's kernels: only the
    one-agent process calls this (`agents.compiled.prefer_compiled`).
    """
    global _compiled
    if _compiled is not None:
        return True
    if _imported_kernels or not path.is_file():
        return False
    name = path.name.split(".", 1)[0]
    try:
        spec = importlib.util.spec_from_file_location(name, path)
        if spec is None or spec.loader is None:
            return False
        mod = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(mod)
    except (ImportError, OSError) as exc:
        log.warning("compiled kernels %s do not load (%s): numba's kernels instead", path, exc)
        return False
    _compiled = mod
    return True


def compiled() -> ModuleType | None:
    """The compiled kernels' module in use (None: numba's kernels)."""
    return _compiled


class PlainKernel:
    """A kernel the compiled module lacks: its Python function, run by the interpreter (logged once)."""

    def __init__(self, fn: Callable[..., Any]) -> None:
        """Wrap `fn` (a kernel's Python function)."""
        self.py_func = fn
        self.name = f"{fn.__module__}.{fn.__qualname__}"
        self.__name__ = fn.__name__
        self.__doc__ = fn.__doc__

    def __call__(self, *args: Any, **kwargs: Any) -> Any:
        """Run the Python function; the first call logs that the compiled module lacks it."""
        if self.name not in fallbacks:
            log.warning("kernel %s is not in the compiled module: it runs as plain Python", self.name)
        fallbacks[self.name] = fallbacks.get(self.name, 0) + 1
        return self.py_func(*args, **kwargs)


def njit(**options: Any) -> Callable[[Callable[..., Any]], Any]:
    """`numba.njit(**options)`, or with compiled kernels in use, the compiled function of the same name."""
    global _imported_kernels
    _imported_kernels = True
    if _compiled is None:
        import numba

        return numba.njit(**options)

    def decorate(fn: Callable[..., Any]) -> Any:
        got = getattr(_compiled, export_name(fn.__module__, fn.__name__), None)
        return got if got is not None else PlainKernel(fn)

    return decorate


def intrinsic(plain: Callable[[], Callable[..., Any]]) -> Callable[[Callable[..., Any]], Any]:
    """`numba.extending.intrinsic`, or with compiled kernels in use, the plain Python function `plain()` gives.

    An intrinsic is code generated for numba's compiler, so it runs only inside numba's kernels: the
    compiled module holds it inlined in every kernel that calls it, and a kernel the module lacks runs
    as Python (`PlainKernel`) with `plain()`, the same terms, in its place. `plain` is called at the
    first use, so it may name a function defined further down its module.
    """

    def decorate(fn: Callable[..., Any]) -> Any:
        if _compiled is None:
            from numba.extending import intrinsic as numba_intrinsic

            return numba_intrinsic(fn)
        return _Deferred(plain)

    return decorate


class _Deferred:
    """A plain function looked up at its first call (`intrinsic` with compiled kernels)."""

    def __init__(self, get: Callable[[], Callable[..., Any]]) -> None:
        """Keep `get`: called at the first call."""
        self._get = get
        self._fn: Callable[..., Any] | None = None

    def __call__(self, *args: Any) -> Any:
        """The plain function's result for `args`."""
        if self._fn is None:
            self._fn = self._get()
        return self._fn(*args)


def __getattr__(name: str) -> Any:
    """`prange`: numba's (numba's kernels) or `range` (compiled: the parallel kernels are not compiled ahead)."""
    if name == "prange":
        if _compiled is None:
            import numba

            return numba.prange
        return range
    raise AttributeError(name)
