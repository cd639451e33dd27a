"""Shared helpers of the edgeslam2 Python tests: where the real benchmark data is, and how a test
that needs something absent says so (skip, or fail under the matching EDGESLAM2_REQUIRE_* flag)."""

import os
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
