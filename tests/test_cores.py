"""`usable_cores`: the cores a process may run on, as its default thread count."""

import os

from mirrorfdi._core import cores


def test_counts_the_process_affinity_not_the_machine(monkeypatch):
    # a container or `taskset` can leave a process fewer cores than the machine has
    monkeypatch.setattr(os, "sched_getaffinity", lambda pid: {3, 5}, raising=False)
    monkeypatch.setattr(os, "cpu_count", lambda: 64)
    assert cores.usable_cores() == 2


def test_falls_back_to_the_machine_count_where_affinity_is_unknown(monkeypatch):
    monkeypatch.delattr(os, "sched_getaffinity", raising=False)  # macOS, Windows
    monkeypatch.setattr(os, "cpu_count", lambda: 6)
    assert cores.usable_cores() == 6
    monkeypatch.setattr(os, "cpu_count", lambda: None)  # the count itself unknown
    assert cores.usable_cores() == 1
