"""Ctrl-C and SIGTERM during a threaded kd-tree query (mrpca.core.interrupts): held until
the query's threads have ended, then raised as they would have been; never a
segmentation fault of a query whose arrays an interrupt freed under its threads."""

from __future__ import annotations

import os
import signal
import threading
import time

import numpy as np
import pytest
from mrpca.core.interrupts import held_signals, tree_query
from scipy.spatial import cKDTree


def test_an_interrupt_in_the_block_is_raised_when_the_block_has_ended():
    done = []
    with pytest.raises(KeyboardInterrupt):
        with held_signals():
            signal.raise_signal(signal.SIGINT)
            done.append("the block ran on")
    assert done == ["the block ran on"]
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler


def test_each_signal_goes_to_the_handler_it_had_once_and_the_handlers_come_back():
    seen = []
    before = signal.signal(signal.SIGTERM, lambda s, f: seen.append(s))
    try:
        with held_signals():
            os.kill(os.getpid(), signal.SIGTERM)
            os.kill(os.getpid(), signal.SIGTERM)
            assert seen == []
        assert seen == [signal.SIGTERM]
        os.kill(os.getpid(), signal.SIGTERM)  # the handler is back
        assert seen == [signal.SIGTERM, signal.SIGTERM]
    finally:
        signal.signal(signal.SIGTERM, before)


def test_off_the_main_thread_it_is_the_call_itself():
    rng = np.random.default_rng(0)
    pts = rng.random((2000, 3))
    tree = cKDTree(pts)
    got = {}

    def query():
        got["d"], got["i"] = tree_query(tree, pts[:100], k=8, workers=2)

    t = threading.Thread(target=query)
    t.start()
    t.join()
    d, i = tree.query(pts[:100], k=8, workers=2)
    np.testing.assert_array_equal(got["i"], i)
    np.testing.assert_array_equal(got["d"], d)
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler


def test_an_interrupt_during_a_threaded_query_comes_after_its_result():
    """The query's threads run to their end; the interrupt is raised after (the query
    here is long enough for the signal to arrive while they run)."""
    rng = np.random.default_rng(1)
    pts = rng.random((200_000, 3))
    tree = cKDTree(pts)
    timer = threading.Timer(0.05, lambda: os.kill(os.getpid(), signal.SIGINT))
    out = []
    timer.start()
    try:
        with pytest.raises(KeyboardInterrupt):
            with held_signals():
                out.append(tree.query(pts, k=16, workers=2)[1])
            time.sleep(5)  # a machine fast enough to end the query first: it comes here
    finally:
        timer.cancel()
    assert len(out) == 1 and out[0].shape == (200_000, 16)
