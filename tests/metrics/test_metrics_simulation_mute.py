"""V-HACD's stdout muting is safe for overlapping callers (the service's worker threads)."""

from __future__ import annotations

import os
import threading

from model.metrics.simulation import _silence_stdout


def test_overlapping_mutes_restore_stdout() -> None:
    before = os.fstat(1)
    inside = threading.Event()
    release = threading.Event()

    def worker() -> None:
        with _silence_stdout():
            inside.set()
            release.wait(5)

    t = threading.Thread(target=worker)
    with _silence_stdout():  # the outer caller enters first, the thread overlaps it
        t.start()
        assert inside.wait(5)
        muted = os.fstat(1)
    release.set()
    t.join(5)
    after = os.fstat(1)
    assert (muted.st_dev, muted.st_ino) != (before.st_dev, before.st_ino) or before.st_ino == 0
    assert (after.st_dev, after.st_ino) == (before.st_dev, before.st_ino)
