"""CPU time and memory of running processes, read from /proc (Linux) by pid.

The benchmarks read these counters at the two ends of a measurement window and report the
difference over the window's length, in % of one core. /proc/<pid>/stat counts in clock ticks
(sampled, cheap, per process or per thread); /proc/<pid>/task/*/schedstat counts run time in
nanoseconds (not sampled). A process or thread that ends between two reads is skipped, never an error.
"""

from __future__ import annotations

import os
from pathlib import Path

TICK_HZ = os.sysconf("SC_CLK_TCK")


def stat_cpu_s(stat: str) -> float:
    """utime + stime in seconds from a /proc/<pid>[/task/<tid>]/stat line."""
    f = stat.rsplit(")", 1)[1].split()
    return (int(f[11]) + int(f[12])) / TICK_HZ


def proc_cpu_s(pid: int) -> float | None:
    """utime + stime of the process `pid` in seconds (all its threads), None if it is gone."""
    try:
        return stat_cpu_s(Path(f"/proc/{pid}/stat").read_text())
    except OSError:
        return None


def threads_cpu_s(pids: list[int]) -> dict[tuple[int, str], tuple[str, float]]:
    """utime + stime of every thread of `pids`, by (pid, tid), with the thread's name.

    The name is "python" for the interpreter's threads (the agents' loop), "rx", "tx", "net" ... for
    Zenoh's runtime. Python callbacks Zenoh runs on its own threads (liveliness, commands, queries)
    count as Zenoh's; with `state_delivery = "tick"` the states are taken on the loop's thread.
    """
    out = {}
    for pid in pids:
        try:
            tids = os.listdir(f"/proc/{pid}/task")
        except OSError:
            continue
        for tid in tids:
            try:
                st = Path(f"/proc/{pid}/task/{tid}/stat").read_text()
            except OSError:
                continue
            name = st[st.index("(") + 1 : st.rindex(")")].rstrip("0123456789").rstrip("-_")
            name = "python" if name.startswith("python") else name  # python3.11 -> python3. (15 chars)
            out[(pid, tid)] = (name, stat_cpu_s(st))
    return out


def cpu_split(
    t0: dict[tuple[int, str], tuple[str, float]], t1: dict[tuple[int, str], tuple[str, float]], dt_s: float
) -> dict[str, float]:
    """% of one core by thread name between two `threads_cpu_s` reads `dt_s` apart, largest first.

    Threads that ended between the reads are not counted; threads that began count from zero.
    """
    split: dict[str, float] = {}
    for k, (name, cpu) in t1.items():
        split[name] = split.get(name, 0.0) + cpu - (t0[k][1] if k in t0 else 0.0)
    return {name: round(100 * v / dt_s, 1) for name, v in sorted(split.items(), key=lambda x: -x[1]) if v > 0}


def sched_ns(pid: int) -> int:
    """Run time of all threads of `pid` from /proc/<pid>/task/*/schedstat (ns, not tick-sampled)."""
    total = 0
    for f in Path(f"/proc/{pid}/task").glob("*/schedstat"):
        try:
            total += int(f.read_text().split()[0])
        except (OSError, ValueError, IndexError):  # a thread ended meanwhile
            pass
    return total


def proc_mem_mib(pid: int) -> tuple[float | None, float | None]:
    """(VmRSS, Pss) of the process `pid` in MiB; None for what could not be read."""
    rss = pss = None
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                rss = int(line.split()[1]) / 1024
        for line in Path(f"/proc/{pid}/smaps_rollup").read_text().splitlines():
            if line.startswith("Pss:"):
                pss = int(line.split()[1]) / 1024
    except OSError:
        pass
    return rss, pss
