"""edgeslam2: edge-assisted monocular visual SLAM, from Python.

The heavy lifting is in Rust (``edgeslam2._native``); this package gives it Python names.

* Data: :func:`load_sequence` opens ``synthetic:``, ``tum:``, ``euroc:``, ``kitti:`` and
  ``images:`` specs as a :class:`Sequence` (camera, timestamps, ground truth, frames decoded on
  demand); :func:`synthetic` is the built-in generator; :func:`write_synthetic_tum` writes one to
  disk in the TUM RGB-D layout.
* SLAM: :class:`Tracker` runs tracking plus local mapping on one grey frame at a time and
  returns a :class:`TrackResult` per frame; ``Tracker.finish()`` gives the refined trajectory.
  :class:`DirectTracker` is the direct (photometric) odometry: ``track(gray, depth)`` returns a
  :class:`DirectResult` with the pose; keyframes take a metric depth image (e.g.
  ``SyntheticSequence.depth(i)``).
* Evaluation: :func:`ate` is the absolute trajectory error with evo's association and Umeyama
  alignment (``evo_ape tum GT EST -as``); :func:`tum_rows` turns pose matrices into TUM rows.
* :mod:`edgeslam2.features`: ORB extraction and Hamming matching.

Errors raised by Rust carry its message: ``ValueError`` for bad input, ``FileNotFoundError`` /
``OSError`` for files, ``IndexError`` for frame indices.
"""

from __future__ import annotations

import importlib.util as _importlib_util
import os as _os
import sys as _sys

import numpy as _np
import numpy.typing as _npt

from . import _native
from ._native import (
    DirectResult,
    DirectTracker,
    Sequence,
    SyntheticSequence,
    TrackResult,
    Tracker,
    __version__,
)

__all__ = [
    "__version__",
    "DirectResult",
    "DirectTracker",
    "Sequence",
    "SyntheticSequence",
    "Tracker",
    "TrackResult",
    "ate",
    "features",
    "load_sequence",
    "read_recording",
    "synthetic",
    "tum_rows",
    "write_synthetic_tum",
]

def read_recording(path: str | _os.PathLike) -> dict:
    """Read a run's MCAP recording (``mobile run --record``, default ``out/run.mcap``) into
    numpy arrays: ``frame_index``, ``timestamp``, ``state`` (list), ``tracked_points``,
    ``keyframe`` (-1 where none), ``latency_ms``, ``stages_ms`` (dict of arrays), ``poses``
    and ``ground_truth`` ((N, 4, 4) ``world_from_camera``, NaN where missing), ``keyframes``
    ((K, 4, 4), the last recorded), ``points`` ((M, 3), the last recorded map), ``logs``,
    ``channels`` (messages per topic), ``images``, ``camera``, ``sequence``, and ``damage``
    (None, or where a truncated or corrupted file stopped being readable).

    Raises FileNotFoundError for a missing file and ValueError for a file that is not a
    recording.
    """
    return _native.read_recording(_os.fspath(path))


_SYNTHETIC_PREFIX = "synthetic:"


def load_sequence(
    spec: str,
    calibration: str | _os.PathLike | None = None,
    ground_truth: str | _os.PathLike | None = None,
    fps: float | None = None,
) -> Sequence:
    """Open a sequence by spec and return a :class:`Sequence`.

    ``spec`` is ``KIND:PATH``:

    * ``synthetic:<scene>-<trajectory>[?key=value&...]``, e.g. ``synthetic:warehouse-loop`` or
      ``synthetic:yard-figure8?frames=300&seed=7`` (returns a :class:`SyntheticSequence`);
    * ``tum:DIR`` (TUM RGB-D: ``rgb.txt``, ``rgb/``, calibration file in DIR, optional
      ``groundtruth.txt``), ``euroc:DIR`` (``mav0/cam0``), ``kitti:DIR``
      (``sequences/XX``, ground truth from ``../../poses/XX.txt``), ``images:DIR`` (a folder
      of images, natural name order).

    ``calibration`` (tum, images) and ``ground_truth`` (tum, kitti) are file paths overriding
    what the folder has; ``fps`` (images) sets the frame rate when file names are not
    timestamps. An option that does not apply to the kind raises ``ValueError``, as does a
    malformed spec or file; a missing file or folder raises ``FileNotFoundError``.
    """
    return _native.load_sequence(spec, calibration, ground_truth, fps)


def _synthetic_spec(spec: str, options: dict) -> str:
    spec = str(spec)
    if spec.startswith(_SYNTHETIC_PREFIX):
        spec = spec[len(_SYNTHETIC_PREFIX):]
    if not options:
        return spec
    pairs = []
    for key, value in options.items():
        if isinstance(value, (bool, _np.bool_)):
            value = int(value)
        pairs.append(f"{key}={value}")
    return spec + ("&" if "?" in spec else "?") + "&".join(pairs)


def synthetic(spec: str = "warehouse-loop", **options: int | float | bool) -> SyntheticSequence:
    """Generate a synthetic sequence and return it as a :class:`SyntheticSequence`.

    ``spec`` is ``<scene>-<trajectory>[?key=value&...]``: scenes ``warehouse`` and ``yard``;
    trajectories ``loop``, ``drive``, ``figure8``, ``fastrot`` and ``agents``. ``options`` are
    the same keys as keyword arguments: ``frames``, ``seed``, ``width``, ``height``, ``fps``,
    ``noise`` (grey levels), ``blur`` and ``distortion`` (bools), ``agent`` and ``agents``.
    Equal specs give identical images. Frames are rendered when asked for; ground truth is
    exact. Unknown or invalid options raise ``ValueError``.

    >>> seq = synthetic("warehouse-loop", frames=150, noise=0)  # doctest: +SKIP
    """
    return _native.load_sequence(_SYNTHETIC_PREFIX + _synthetic_spec(spec, options))


def write_synthetic_tum(spec: str, directory: str | _os.PathLike, **options: int | float | bool) -> None:
    """Render a synthetic sequence (``spec`` and ``options`` as :func:`synthetic`) into
    ``directory`` in the TUM RGB-D layout: ``rgb/NNNNNN.png``, ``rgb.txt``,
    ``groundtruth.txt``, ``camera.yaml`` and ``synthetic.txt`` (the spec). Read it back with
    ``load_sequence("tum:" + directory)``.
    """
    _native.write_synthetic_tum(_synthetic_spec(spec, options), _os.fspath(directory))


def ate(est: _npt.ArrayLike, gt: _npt.ArrayLike, align: str = "sim3") -> dict:
    """Absolute trajectory error (translation part) of ``est`` against ``gt``.

    Both are float arrays of one of two layouts:

    * ``(N, 8)`` TUM rows ``[t tx ty tz qx qy qz qw]`` (``world_from_camera``), associated by
      timestamp exactly as evo does (nearest stamp within 0.01, walking the shorter
      trajectory);
    * ``(N, 4, 4)`` ``world_from_camera`` matrices of equal length, matched by index; pairs
      where either matrix is all NaN (no pose, as in ``Sequence.ground_truth``) are skipped.

    ``align``: ``"sim3"`` (rotation, translation and scale; monocular, ``evo_ape -as``),
    ``"se3"`` (``-a``) or ``"none"``.

    Returns a dict: ``rmse``, ``mean``, ``median``, ``std``, ``min``, ``max`` (metres, evo's
    definitions), ``matched`` (pairs used), ``scale``, ``alignment`` (float64 (4, 4)
    ``[sR t; 0 1]`` from the estimate's world to the ground truth's), ``errors`` (float64 per
    pair) and ``pairs`` (int64 (matched, 2) ``[est index, gt index]``). Fewer than three pairs,
    or collinear positions under alignment, raise ``ValueError``.
    """
    est = _np.asarray(est, dtype=_np.float64)
    gt = _np.asarray(gt, dtype=_np.float64)
    return _native.ate(est, gt, align)


def tum_rows(timestamps: _npt.ArrayLike, poses: _npt.ArrayLike) -> _np.ndarray:
    """Turn ``(N,)`` timestamps and ``(N, 4, 4)`` ``world_from_camera`` matrices into
    ``(M, 8)`` TUM rows ``[t tx ty tz qx qy qz qw]``, leaving out all-NaN matrices (frames
    without a pose). ``tum_rows(seq.timestamps, seq.ground_truth)`` is a sequence's ground
    truth ready for :func:`ate` against ``Tracker.finish()``.
    """
    timestamps = _np.asarray(timestamps, dtype=_np.float64)
    if timestamps.ndim != 1:
        raise ValueError(f"timestamps must be a 1-D array, got shape {timestamps.shape}")
    poses = _np.asarray(poses, dtype=_np.float64)
    return _native.tum_rows(timestamps, poses)


def _expose_native_submodules():
    """Make ``import edgeslam2.<name>`` work for native submodules that have no Python
    wrapper file (a wrapper file, when there is one, takes precedence)."""
    for name in dir(_native):
        module = getattr(_native, name)
        if not isinstance(module, type(_native)):
            continue
        full = f"{__name__}.{name}"
        if full in _sys.modules or _importlib_util.find_spec(full) is not None:
            continue
        _sys.modules[full] = module
        globals()[name] = module


_expose_native_submodules()

from . import features  # noqa: E402  (after the native submodules are exposed)
