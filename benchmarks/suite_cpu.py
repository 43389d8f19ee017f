"""A pytest plugin: each test's CPU, its own and that of the child processes it reaped,
written to a file, the dearest first; to see where the suite's time goes on a machine
that is CPU-bound (as three times slower it is):

    uv run pytest -p benchmarks.suite_cpu --suite-cpu-out cpu.tsv

A child reaped by another process (an agent its `fleet sim` parent waited for, then that
parent reaped by the test) is counted too; one never reaped (killed and left to init) is
not, so the total is a lower bound.
"""

from __future__ import annotations

import resource
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

_rows: list[tuple[float, str]] = []


def pytest_addoption(parser: Any) -> None:
    parser.addoption("--suite-cpu-out", metavar="PATH", help="where to write each test's CPU")


def _cpu_s() -> float:
    own = resource.getrusage(resource.RUSAGE_SELF)
    children = resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + children.ru_utime + children.ru_stime


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_protocol(item: pytest.Item, nextitem: pytest.Item | None) -> Iterator[None]:
    start_s = _cpu_s()
    yield
    _rows.append((_cpu_s() - start_s, item.nodeid))


def pytest_sessionfinish(session: pytest.Session) -> None:
    out = session.config.getoption("--suite-cpu-out")
    if out is None:
        return
    lines = [f"{cpu_s:.2f}\t{node}\n" for cpu_s, node in sorted(_rows, reverse=True)]
    Path(out).write_text(f"# {sum(cpu for cpu, _ in _rows):.2f} s in all\n" + "".join(lines))
