"""Process-level settings for the long per-frame loops (no algorithms here)."""
from __future__ import annotations

import gc
import os
import threading
from contextlib import contextmanager

# Python's cyclic garbage collector, left as it is, walks every object alive (~220k after
# numpy, OpenCV, open3d, scipy and numba are imported) at each full collection. Measured on
# KITTI seq1_51 (`vslam map`, 51 frames): 501 ms in collections (10 ms a frame); with the
# objects that exist before the loop frozen and larger thresholds: 116 ms.
LOOP_THRESHOLDS = (20000, 50, 1000)


@contextmanager
def collector_paused():
    """Inside: the objects alive on entry are left out of garbage collection (``gc.freeze``)
    and collections are rarer. The loops allocate few reference cycles (map data are numpy
    arrays); on exit the thresholds are restored and the frozen objects collectable again."""
    before = gc.get_threshold()
    gc.freeze()
    gc.set_threshold(*LOOP_THRESHOLDS)
    try:
        yield
    finally:
        gc.set_threshold(*before)
        gc.unfreeze()


def lower_thread_priority(by: int) -> None:
    """Make the calling thread ``by`` steps nicer than it is (Linux schedules threads one by
    one; where that is not so, or not allowed, nothing happens). For threads whose work is
    wanted later than other work that waits: given as a thread pool's initializer."""
    if not hasattr(os, "setpriority"):  # (Windows)
        return
    try:
        tid = threading.get_native_id()
        os.setpriority(os.PRIO_PROCESS, tid, min(19, os.getpriority(os.PRIO_PROCESS, tid) + by))
    except OSError:
        pass
