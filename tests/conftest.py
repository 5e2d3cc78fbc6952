"""Suite-wide settings.

Hypothesis: no per-example deadline (the suite runs on loaded 2-core
machines, beside a running demo: a timing bound belongs in ``bench/``, not
in a property test), derandomized and without an example database, so a run
is repeatable and leaves nothing behind.
"""

import pytest
from hypothesis import settings

PROCESS_LINES = 40  # of each process, in a failed test's report

settings.register_profile("racbot", deadline=None, derandomize=True, database=None)
settings.load_profile("racbot")


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item, call):
    """A failed test's report carries the last lines of every ``racbot`` process it used.

    A live test fails on what a process saw (a warning, a traceback, a stalled render):
    without its lines the failure says only that a wait ran out.
    """
    outcome = yield
    report = outcome.get_result()
    if report.when != "call" or not report.failed:
        return
    from harness import Network, Process

    seen: set[int] = set()
    for name, value in getattr(item, "funcargs", {}).items():
        procs = value.processes if isinstance(value, Network) else [value] if isinstance(value, Process) else []
        for proc in procs:
            if id(proc) in seen:
                continue
            seen.add(id(proc))
            tail = "\n".join(proc.lines[-PROCESS_LINES:]) or "(nothing printed)"
            report.sections.append((f"last lines of {name}: racbot {' '.join(proc.args[:3])}", tail))
