"""Lockstep on one CPU (runner.shared_cpu): the server's thread and what it starts share one CPU for
the run, the thread gets its CPUs back after it, and the trace worker spreads itself again."""

from __future__ import annotations

import ast
import os
import subprocess
import sys

from mmr_server.runner import shared_cpu
from mmr_server.trace_worker import _spread_cpus

CHILD_AFFINITY = [sys.executable, "-c", "import os; print(sorted(os.sched_getaffinity(0)))"]


def _child_cpus() -> list[int]:
    return ast.literal_eval(subprocess.run(CHILD_AFFINITY, capture_output=True, text=True, check=True).stdout)


def test_a_lockstep_run_and_its_children_share_one_cpu_and_the_thread_gets_its_cpus_back():
    before = os.sched_getaffinity(0)
    with shared_cpu(True):
        inside = os.sched_getaffinity(0)
        child = _child_cpus()
        if len(before) >= 2:
            assert inside == {max(before)} and child == [max(before)]
            _spread_cpus()  # what the trace worker does first: every CPU again (for this thread)
            assert os.sched_getaffinity(0) >= before
            os.sched_setaffinity(0, inside)
        else:  # one CPU: nothing to share, nothing changed
            assert inside == before
    assert os.sched_getaffinity(0) == before


def test_disabled_it_changes_nothing():
    before = os.sched_getaffinity(0)
    with shared_cpu(False):
        assert os.sched_getaffinity(0) == before and set(_child_cpus()) == before
    assert os.sched_getaffinity(0) == before


def test_the_cpus_come_back_when_the_run_fails():
    before = os.sched_getaffinity(0)
    try:
        with shared_cpu(True):
            raise RuntimeError("the run failed")
    except RuntimeError:
        pass
    assert os.sched_getaffinity(0) == before
