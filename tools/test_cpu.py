"""A pytest plugin: the CPU time of each test and each test module, for docs/benchmarks.md.

    python -m pytest -p tools.test_cpu --cpu-tsv cpu.tsv tests/test_fit.py tests/test_soft.py

CPU time (user + system, every thread of the process, plus the subprocesses a test waited for)
rather than wall time, because the suite runs on machines that other jobs load: a module's CPU
time barely moves with the load, its wall time does. Run it without ``-n`` (one process); the
per-module totals are printed at the end and, with ``--cpu-tsv``, written one line per test
(``cpu_s``, ``children_cpu_s``, ``wall_s``, node id) as each test ends.
"""

from __future__ import annotations

import collections
import resource
import time

import pytest

_rows: list[tuple[str, float, float, float]] = []


def pytest_addoption(parser):
    parser.addoption("--cpu-tsv", default=None, help="write the CPU time of each test to this file")


def _cpu() -> tuple[float, float]:
    own = resource.getrusage(resource.RUSAGE_SELF)
    children = resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime, children.ru_utime + children.ru_stime


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_protocol(item, nextitem):
    (own0, kids0), wall0 = _cpu(), time.perf_counter()
    yield
    (own1, kids1), wall1 = _cpu(), time.perf_counter()
    row = (item.nodeid, own1 - own0, kids1 - kids0, wall1 - wall0)
    _rows.append(row)
    path = item.config.getoption("--cpu-tsv")
    if path:
        with open(path, "a", encoding="utf-8") as f:
            f.write(f"{row[1]:.3f}\t{row[2]:.3f}\t{row[3]:.3f}\t{row[0]}\n")


def pytest_terminal_summary(terminalreporter):
    per_module: dict = collections.defaultdict(lambda: [0, 0.0, 0.0, 0.0])
    for nodeid, own, kids, wall in _rows:
        m = per_module[nodeid.split("::", 1)[0]]
        m[0] += 1
        m[1] += own
        m[2] += kids
        m[3] += wall
    if not per_module:
        return
    tr = terminalreporter
    tr.write_sep("-", "CPU seconds per module (own + subprocesses; wall)")
    for name, (n, own, kids, wall) in sorted(per_module.items(), key=lambda kv: -(kv[1][1] + kv[1][2])):
        tr.write_line(f"{own + kids:8.1f} {own:8.1f} {kids:8.1f} {wall:8.1f} {n:4d}  {name}")
