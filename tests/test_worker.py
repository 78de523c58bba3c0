"""occ_msgs_py.worker.NewestWork: the newest items are worked on, the others counted as skipped,
nothing is queued without bound, and a blocking put loses nothing."""

import threading

import pytest

from occ_msgs_py.worker import NewestWork


class Gate:
    """A work function that records its items and blocks until released."""

    def __init__(self):
        self.items = []
        self.started = threading.Event()
        self.release = threading.Event()

    def __call__(self, item):
        self.items.append(item)
        self.started.set()
        assert self.release.wait(10)


def test_a_full_queue_skips_its_oldest_item_and_the_newest_is_worked_on():
    gate = Gate()
    skipped = []
    work = NewestWork(gate, size=1, on_skip=skipped.append)
    try:
        work.put(0)
        assert gate.started.wait(5)          # 0 is being worked on
        for i in range(1, 6):
            assert work.put(i)
        assert work.waiting == 1
        gate.release.set()
        assert work.wait_idle(5)
    finally:
        work.close()
    assert gate.items == [0, 5]
    assert skipped == [1, 2, 3, 4]
    assert work.skipped == 4 and work.done == 2
    assert work.done + work.skipped == 6     # every item worked on or counted


def test_a_bigger_queue_keeps_the_newest_few_in_order():
    gate = Gate()
    work = NewestWork(gate, size=3)
    try:
        work.put('a')
        assert gate.started.wait(5)
        for item in 'bcdef':
            work.put(item)
        gate.release.set()
        assert work.wait_idle(5)
    finally:
        work.close()
    assert gate.items == ['a', 'd', 'e', 'f']
    assert work.skipped == 2


def test_a_blocking_put_waits_for_room_and_skips_nothing():
    seen = []
    done = threading.Event()

    def slow(item):
        seen.append(item)
        if item == 19:
            done.set()

    work = NewestWork(slow, size=1)
    try:
        for i in range(20):
            assert work.put(i, block=True, timeout=5)
        assert done.wait(5)
    finally:
        work.close()
    assert seen == list(range(20))
    assert work.skipped == 0


def test_a_blocking_put_times_out_when_the_worker_is_stuck():
    gate = Gate()
    work = NewestWork(gate, size=1)
    try:
        work.put(0)
        assert gate.started.wait(5)
        assert work.put(1, block=True, timeout=1)      # room: the queue was empty
        assert not work.put(2, block=True, timeout=0.05)
        assert work.skipped == 0
    finally:
        gate.release.set()
        work.close()


def test_size_zero_works_in_the_callers_thread_in_order():
    threads = []
    work = NewestWork(lambda item: threads.append((item, threading.current_thread())), size=0)
    for i in range(3):
        work.put(i)
    assert [i for i, _ in threads] == [0, 1, 2]
    assert {t for _, t in threads} == {threading.current_thread()}
    assert work.wait_idle(0) and work.skipped == 0 and work.done == 3


def test_an_error_in_the_work_is_reported_and_the_worker_goes_on():
    errors, seen = [], []

    def work_fn(item):
        if item == 1:
            raise RuntimeError('boom')
        seen.append(item)

    work = NewestWork(work_fn, size=5, on_error=errors.append)
    try:
        for i in range(3):
            work.put(i)
        assert work.wait_idle(5)
    finally:
        work.close()
    assert seen == [0, 2]
    assert [str(e) for e in errors] == ['boom']
    assert work.done == 3


def test_close_stops_the_thread_and_refuses_new_items():
    gate = Gate()
    work = NewestWork(gate, size=2)
    work.put(0)
    assert gate.started.wait(5)
    work.put(1)
    gate.release.set()
    assert work.close(timeout=5)
    assert not work._thread.is_alive()
    assert not work.put(2)
    assert 2 not in gate.items


def test_a_negative_size_is_refused():
    with pytest.raises(ValueError, match='queue size'):
        NewestWork(lambda item: None, size=-1)


def test_a_closed_gate_holds_the_worker_back_and_the_newest_item_goes_when_it_opens():
    import time

    seen = []
    is_open = [False]
    work = NewestWork(seen.append, size=1, gate=lambda: is_open[0], gate_timeout=10)
    try:
        for i in range(5):
            work.put(i)
        time.sleep(0.2)
        assert seen == [] and work.waiting == 1 and work.skipped == 4
        is_open[0] = True
        work.poke()
        assert work.wait_idle(5)
    finally:
        work.close()
    assert seen == [4] and work.gate_timeouts == 0


def test_a_gate_that_stays_closed_holds_back_only_until_its_timeout():
    seen = []
    work = NewestWork(seen.append, size=1, gate=lambda: False, gate_timeout=0.1)
    try:
        work.put('a')
        assert work.wait_idle(5)
    finally:
        work.close()
    assert seen == ['a'] and work.gate_timeouts == 1
