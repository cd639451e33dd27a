"""Shared helpers of the edgeslam2 Python tests: where the real benchmark data is, and how a test
that needs something absent says so (skip, or fail under the matching EDGESLAM2_REQUIRE_* flag)."""

import os
import queue
import sys
import threading
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]


def data_dir():
    """``$EDGESLAM2_DATA`` if set, else ``<repo>/../shared/datasets``."""
    return Path(os.environ.get("EDGESLAM2_DATA") or REPO.parent / "shared" / "datasets")


def missing(what, flag):
    """Skip with a message, or fail when the environment variable ``flag`` is ``1``."""
    if os.environ.get(flag) == "1":
        pytest.fail(f"{what} ({flag}=1)")
    pytest.skip(what)


def dataset(relative):
    """Path of a dataset folder under :func:`data_dir`; skips (or fails) when absent."""
    path = data_dir() / relative
    if not path.exists():
        missing(f"real data not found: {path} (set EDGESLAM2_DATA)", "EDGESLAM2_REQUIRE_DATA")
    return path


def runs_other_threads(call, times):
    """Whether another Python thread ran while ``call(i)`` was running, per call.

    With the switch interval raised far above the call's duration, the interpreter does not
    force the GIL away, so an observer thread woken just before the call can only answer
    during it if the call releases the GIL."""
    requests, replies = queue.Queue(), queue.Queue()

    def observer():
        while requests.get() is not None:
            replies.put(True)

    thread = threading.Thread(target=observer)
    thread.start()
    interval = sys.getswitchinterval()
    sys.setswitchinterval(1000.0)
    answered = []
    try:
        for i in range(times):
            requests.put(i)
            call(i)
            answered.append(not replies.empty())
            replies.get()  # waits (releasing the GIL) for the observer's answer
    finally:
        sys.setswitchinterval(interval)
        requests.put(None)
        thread.join()
    return answered
