"""Process-level settings of the per-frame loops (vslam.runtime)."""
import gc
import os
import sys
import threading
from concurrent.futures import ThreadPoolExecutor
from functools import partial

import pytest

from vslam.runtime import LOOP_THRESHOLDS, collector_paused, lower_thread_priority


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="per-thread niceness is Linux's")
def test_a_thread_made_nicer_is_so_and_the_others_are_not():
    me = os.getpriority(os.PRIO_PROCESS, threading.get_native_id())

    def niceness():
        return os.getpriority(os.PRIO_PROCESS, threading.get_native_id())
    with ThreadPoolExecutor(1, initializer=partial(lower_thread_priority, 5)) as pool:
        assert pool.submit(niceness).result() == min(19, me + 5)
    with ThreadPoolExecutor(1) as pool:  # a thread started afterwards, without it
        assert pool.submit(niceness).result() == me
    assert niceness() == me  # the calling thread's own priority is untouched


def test_the_collector_is_restored_after_the_loop():
    before = gc.get_threshold()
    with collector_paused():
        assert gc.get_threshold() == LOOP_THRESHOLDS
        assert gc.get_freeze_count() > 0
    assert gc.get_threshold() == before
