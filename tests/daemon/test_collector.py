"""`CycleCollector`: garbage collection after the cycles instead of inside them, and everything as it was after."""

from __future__ import annotations

import gc
import weakref
from collections.abc import Iterator

import pytest

from daemon.service.collector import SAFETY_THRESHOLD, CycleCollector


class Node:
    def __init__(self) -> None:
        self.other: Node | None = None


def _garbage_cycle() -> weakref.ref[Node]:
    a, b = Node(), Node()
    a.other, b.other = b, a
    return weakref.ref(a)


@pytest.fixture
def collector() -> Iterator[CycleCollector]:
    made = CycleCollector()
    yield made
    made.stop()


def test_start_freezes_start_up_and_leaves_only_a_safety_net_of_automatic_collection(
        collector: CycleCollector) -> None:
    before = gc.get_threshold()
    kept = Node()  # alive at start-up: frozen
    collector.start()
    assert collector.active and gc.get_freeze_count() > 0
    assert gc.get_threshold() == (SAFETY_THRESHOLD, before[1], before[2])
    collector.stop()
    assert not collector.active and gc.get_threshold() == before and gc.get_freeze_count() == 0
    collector.stop()  # idempotent
    assert gc.get_threshold() == before and kept.other is None


def test_after_cycle_collects_what_the_counts_call_for_and_frees_reference_cycles(
        collector: CycleCollector) -> None:
    young = gc.get_threshold()[0]
    collector.start()
    assert collector.after_cycle() is None  # just collected: nothing due
    garbage = _garbage_cycle()
    assert garbage() is not None  # a cycle: only the collector frees it
    alive = []  # the count is allocations less deallocations: keep them
    while gc.get_count()[0] < young:
        alive.append(Node())
    generation = collector.after_cycle()
    assert generation is not None and garbage() is None
    assert gc.get_count()[0] < young


def test_after_cycle_does_nothing_unless_started(collector: CycleCollector) -> None:
    alive = []
    while gc.get_count()[0] < gc.get_threshold()[0] // 2:
        alive.append(Node())
    assert collector.after_cycle() is None and alive
