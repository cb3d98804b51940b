"""The one-agent process's kernels compiled ahead of time, so that it never imports numba.

numba costs an agent process about 65 MiB of RSS on import (llvmlite's compiler and numba's
modules) and more of its own Python objects: half of what the process holds. The kernels an agent
calls are fixed (those its warm-up calls, `agents.warmup`), so they can be compiled once, ahead of
time, into an extension module that loads without numba (numba's `pycc`, which this numba still
ships), and the process then holds only the machine code it runs (`swarm.kernels.use_compiled`).

`prefer_compiled`, called by the agent's entry before anything imports a kernel, loads the module
from the per-user cache when it is there for this very code (`swarm.kernels.kernel_key`). When it
is not (a first run, a changed source, another numba), the agent flies with numba's kernels as
before and, once its warm-up has filled numba's cache, starts `build` in a child of its own, in the
background at low priority, so that the next start finds it; one build at a time (a lock file),
and a build that failed is not retried for the same key (its log stays in the cache). The wheel
stays pure Python and a first run works wherever numba does; a machine without a C compiler simply
keeps numba's kernels.

`build` fills numba's cache by a warm-up in a child of its own (as an agent's would), then runs the
warm-up again loading from that cache: loaded, a kernel that only other kernels call is not loaded
on its own, so the kernels with a signature are exactly those called from Python, with the
argument types Python passed (`entry_signatures`). It compiles exactly those functions, with
everything they call, for this machine's CPU. The parallel kernels (`prange`) of lockstep and of
hosts of many agents are not among them: those processes keep numba. As numba's `nogil` kernels,
the compiled ones release the GIL while they run (`_releasing_the_gil`).

    python -m agents.compiled build   # compile now (what the background child runs)
    python -m agents.compiled status  # the key, the file, and whether it is there
"""

from __future__ import annotations

import argparse
import contextlib
import logging
import os
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import swarm.kernels as kernels

log = logging.getLogger("swarm.agent")

OFF_ENV = "SWARM_COMPILED_KERNELS"  # "0": never load nor build them (numba's kernels, as before)


def _paths(key: str) -> tuple[Path, Path, Path]:
    """The module, its build's lock and its failure's log for `key`."""
    mod = kernels.compiled_path(key)
    stem = kernels.module_name(key)
    return mod, mod.with_name(stem + ".lock"), mod.with_name(stem + ".failed.log")


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def _take_lock(lock: Path) -> bool:
    """Create `lock` holding this process's pid; False if a live process holds it (a stale one is taken over)."""
    for _ in range(2):
        try:
            fd = os.open(lock, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
        except FileExistsError:
            try:
                holder = int(lock.read_text().strip() or "0")
            except (OSError, ValueError):
                holder = 0
            if holder and _alive(holder):
                return False
            lock.unlink(missing_ok=True)  # its builder died
            continue
        with os.fdopen(fd, "w") as f:
            f.write(str(os.getpid()))
        return True
    return False


def prefer_compiled() -> str:
    """Use the compiled kernels if the cache holds them for this code; else start their build.

    Call before anything imports a kernel module. Returns what the process flies with: "compiled",
    "numba" (none yet: a build was started, or one is running, or it failed before, see the log)
    or "numba (off)" ($SWARM_COMPILED_KERNELS=0). Never raises: a cache that cannot be read or
    written leaves numba's kernels in use.
    """
    if os.environ.get(OFF_ENV, "1") == "0":
        return "numba (off)"
    try:
        key = kernels.kernel_key()
        mod, lock, failed = _paths(key)
        if kernels.use_compiled(mod):
            return "compiled"
        if failed.exists() or lock.exists() and _lock_alive(lock):
            return "numba"
        mod.parent.mkdir(parents=True, exist_ok=True)
        _pending.append(mod.parent)  # started once numba's cache is filled (`start_pending_build`)
    except OSError as exc:
        log.debug("compiled kernels unavailable: %s", exc)
    return "numba"


_pending: list[Path] = []  # the cache folder of a build `prefer_compiled` found missing


def start_pending_build() -> None:
    """Start the build `prefer_compiled` found missing, if any; call after the agent's warm-up.

    By then the agent has filled numba's cache (a first run compiles every kernel, for seconds):
    the build loads the kernels from it instead of compiling them a second time beside the agent.
    """
    while _pending:
        folder = _pending.pop()
        try:
            start_build(folder)
        except OSError as exc:
            log.debug("compiled kernels not built: %s", exc)


def _lock_alive(lock: Path) -> bool:
    try:
        return _alive(int(lock.read_text().strip() or "0"))
    except (OSError, ValueError):
        return False


WARM_UP = (
    "import sys; sys.modules.setdefault('scipy', None); from agents.config import AgentConfig; "
    "from agents.warmup import warm_up; warm_up(AgentConfig(id='compile'))"
)


def _tree_env() -> dict[str, str]:
    """This environment with this very code first: `python -P` with PYTHONPATH = the packages' folder first."""
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(kernels.package_root()), *filter(None, [env.get("PYTHONPATH")])])
    return env


def start_build(folder: Path) -> subprocess.Popen[bytes]:
    """Start `python -m agents.compiled build` detached, at low priority, its output in `folder`."""
    out = open(folder / "build.log", "ab")  # noqa: SIM115 (the child owns it)
    env = _tree_env()
    env[kernels.CACHE_ENV] = str(folder)
    try:
        return subprocess.Popen(
            [sys.executable, "-P", "-m", "agents.compiled", "build", "--nice"],
            stdin=subprocess.DEVNULL,
            stdout=out,
            stderr=subprocess.STDOUT,
            env=env,
            start_new_session=True,  # not in the agent's process group: a stop of the fleet does not end it
        )
    finally:
        out.close()


class BuildRunning(RuntimeError):
    """Another process is building the module for this key."""


def entry_signatures() -> dict[tuple[str, str], Any]:
    """After a warm-up that loaded numba's kernels from its cache: each kernel called from Python, one signature.

    Loaded from the cache, a kernel called from other kernels is not loaded on its own (its code is
    in theirs): the dispatchers with a signature are exactly those Python called, with the types it
    passed. A signature with an omitted argument (a call that left a default out) is dropped: the
    callers pass every argument. A kernel left with more than one is not compiled ahead (a call from
    Python would run it as plain Python, which the test of the compiled kernels would see); nor are
    the parallel ones (more than one agent only).
    """
    from numba.core import types
    from numba.core.registry import CPUDispatcher

    out: dict[tuple[str, str], Any] = {}
    for mname in sorted(sys.modules):
        m = sys.modules[mname]
        if m is None or mname.split(".")[0] not in kernels.PACKAGES:
            continue
        for name, obj in vars(m).items():
            if not isinstance(obj, CPUDispatcher) or obj.__module__ != mname or obj.targetoptions.get("parallel"):
                continue
            sigs = [s for s in obj.signatures if not any(isinstance(a, types.Omitted) for a in s)]
            if len(sigs) == 1:
                out[(mname, name)] = obj.overloads[sigs[0]].signature
            elif sigs:
                log.warning("%s.%s: %d signatures, not compiled ahead", mname, name, len(sigs))
    return out


def build(folder: Path | None = None) -> Path:
    """Compile the one-agent process's kernels into the cache (`folder`, default `kernels.cache_dir()`).

    Run in a process of its own (numba is imported, its cache filled and loaded). Returns the
    module's path; an existing module for this key is kept. The file appears atomically (written
    aside, then renamed), so an agent starting meanwhile sees it whole or not at all.
    """
    if folder is not None:
        os.environ[kernels.CACHE_ENV] = str(folder)
    key = kernels.kernel_key()
    mod, lock, failed = _paths(key)
    if mod.exists():
        return mod
    mod.parent.mkdir(parents=True, exist_ok=True)
    if not _take_lock(lock):
        raise BuildRunning(f"another build holds {lock}")
    try:
        with tempfile.TemporaryDirectory(prefix="build-", dir=mod.parent) as tmp:
            t0 = time.monotonic()
            # numba's cache filled by a warm-up of its own (as an agent's), then loaded by this one's
            subprocess.run([sys.executable, "-P", "-c", WARM_UP], check=True, env=_tree_env(), timeout=1800)
            sys.modules.setdefault("scipy", None)  # type: ignore[arg-type]  (as the agent: numba's BLAS hooks)
            from llvmlite import binding as ll
            from numba.pycc import CC

            from agents.config import AgentConfig
            from agents.warmup import warm_up

            warm_up(AgentConfig(id="compile"))
            entries = entry_signatures()
            cc = CC(kernels.module_name(key))
            cc.output_dir = tmp
            cc.target_cpu = ll.get_host_cpu_name()
            nogil = True
            for (mname, name), sig in sorted(entries.items()):
                kernel = getattr(sys.modules[mname], name)
                nogil = nogil and bool(kernel.targetoptions.get("nogil"))
                cc.export(kernels.export_name(mname, name), sig)(kernel.py_func)
            with _releasing_the_gil(nogil):
                cc.compile()
            built = Path(tmp) / mod.name
            os.replace(built, mod)
        prune(mod.parent)
        print(f"compiled {len(entries)} kernels in {time.monotonic() - t0:.1f} s: {mod}", flush=True)
        return mod
    except Exception as exc:
        failed.write_text(f"{type(exc).__name__}: {exc}\n")  # not retried for this key (an interruption is)
        raise
    finally:
        lock.unlink(missing_ok=True)


@contextlib.contextmanager
def _releasing_the_gil(on: bool) -> Iterator[None]:
    """While pycc compiles: its Python wrappers release the GIL around the compiled call, as `nogil` does.

    pycc takes numba's default compiler flags, which hold the GIL; every kernel an agent calls from
    Python is `nogil` (its state callback may run meanwhile), so its wrapper is made as numba's is.
    """
    if not on:
        yield
        return
    import numba.pycc.compiler as pycc_compiler

    plain = pycc_compiler.Flags

    class NoGilFlags(plain):  # type: ignore[misc, valid-type]
        def __init__(self, *args: Any, **kwargs: Any) -> None:
            super().__init__(*args, **kwargs)
            self.release_gil = True

    pycc_compiler.Flags = NoGilFlags
    try:
        yield
    finally:
        pycc_compiler.Flags = plain


KEEP = 8  # modules kept in the cache: other checkouts, versions or Pythons of this user may use theirs


def prune(folder: Path, keep: int = KEEP) -> None:
    """Remove all but the `keep` most recently built modules from `folder` (and their failure logs)."""
    mods = sorted(folder.glob(kernels.MODULE_PREFIX + "*.so"), key=lambda p: p.stat().st_mtime, reverse=True)
    for old in mods[keep:]:
        old.unlink(missing_ok=True)
    for log_file in folder.glob(kernels.MODULE_PREFIX + "*.failed.log"):
        if time.time() - log_file.stat().st_mtime > 30 * 86400:  # a month on: worth another try
            log_file.unlink(missing_ok=True)


def main(argv: list[str] | None = None) -> int:
    """`python -m agents.compiled build|status`."""
    ap = argparse.ArgumentParser(prog="python -m agents.compiled", description=__doc__.splitlines()[0])
    ap.add_argument("what", choices=("build", "status"))
    ap.add_argument("--nice", action="store_true", help="lower this process's priority first (a background build)")
    ap.add_argument("--cache", type=Path, default=None, help=f"the cache folder (default ${kernels.CACHE_ENV} or XDG)")
    a = ap.parse_args(argv)
    if a.cache is not None:
        os.environ[kernels.CACHE_ENV] = str(a.cache)
    key = kernels.kernel_key()
    mod, lock, failed = _paths(key)
    if a.what == "status":
        state = "built" if mod.exists() else "failed" if failed.exists() else "building" if lock.exists() else "absent"
        print(f"{state} {mod}")
        return 0
    if a.nice:
        os.nice(10)
    try:
        build()
    except BuildRunning as exc:
        print(exc)
        return 0
    except Exception as exc:  # noqa: BLE001 (reported; the agents keep numba's kernels)
        print(f"build failed: {type(exc).__name__}: {exc}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
