"""CPU time from /proc (Linux): of a process, or of each of its threads. No other I/O."""

from __future__ import annotations

import os
from pathlib import Path


def stat_cpu_s(stat_path: Path) -> tuple[str, float]:
    """The command name and utime + stime (s) in a /proc `stat` file: a process's
    (`/proc/<pid>/stat`, every thread) or one thread's (`/proc/<pid>/task/<tid>/stat`)."""
    stat = stat_path.read_text()
    name = stat[stat.index("(") + 1 : stat.rindex(")")]  # a name may hold spaces, ")"
    fields = stat[stat.rindex(")") + 1 :].split()
    # after the command name: state is field 3, utime 14 and stime 15 (1-based)
    return name, (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def cpu_time_s(pid: int) -> float:
    """utime + stime of a process (every thread), from /proc/<pid>/stat."""
    return stat_cpu_s(Path(f"/proc/{pid}/stat"))[1]


def threads_cpu_s(pid: int | str = "self") -> dict[str, float]:
    """Each thread name's CPU time in a process (threads of one name summed); empty where
    /proc is not there."""
    by_name: dict[str, float] = {}
    try:
        tasks = list(Path(f"/proc/{pid}/task").iterdir())
    except OSError:
        return by_name
    for task in tasks:
        try:
            name, cpu_s = stat_cpu_s(task / "stat")
        except OSError:
            continue  # a thread that ended meanwhile
        by_name[name] = by_name.get(name, 0.0) + cpu_s
    return by_name
