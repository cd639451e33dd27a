"""ORB feature extraction and Hamming matching (the ``features`` crate) on numpy arrays.

The shapes drop into code written for OpenCV's ``cv2.ORB_create().detectAndCompute`` and
``cv2.BFMatcher(cv2.NORM_HAMMING)``::

    from edgeslam2.features import extract, match
    kp1, d1 = extract(gray1)            # float32 (N, 5), uint8 (N, 32)
    kp2, d2 = extract(gray2)
    m = match(d1, d2, ratio=0.8)        # int32 (M, 3) [query index, train index, distance]
    pts1, pts2 = kp1[m[:, 0], :2], kp2[m[:, 1], :2]

The GIL is released while Rust works.
"""

from __future__ import annotations

import numpy as np

from ._native import features as _native_features

__all__ = ["extract", "match"]


def extract(
    gray: np.ndarray,
    n_features: int = 1000,
    scale_factor: float = 1.2,
    n_levels: int = 8,
    fast_threshold: int = 20,
    min_fast_threshold: int = 7,
    adaptive: bool = True,
) -> tuple[np.ndarray, np.ndarray]:
    """Detect ORB keypoints and compute their descriptors (ORB-SLAM's extractor).

    ``gray`` is a uint8 (H, W) image, read in place when its rows are contiguous (any other
    layout is copied once). ``n_features`` keypoints at most, spread over an image pyramid of
    ``n_levels`` levels ``scale_factor`` apart and over a grid of cells; FAST with
    ``fast_threshold``, lowered to ``min_fast_threshold`` in cells where it finds nothing (as
    ORB-SLAM). With ``adaptive``, a frame that yields too few features is extracted again with
    relaxed thresholds, then more levels (low-contrast images), and the best attempt is kept.

    Returns ``(keypoints, descriptors)``: float32 (N, 5) ``[x, y, size, angle, octave]``
    (level-0 pixel coordinates, ``size = 31 * scale_factor**octave``, angle in degrees
    [0, 360)) and uint8 (N, 32) rBRIEF descriptors. Invalid settings raise ``ValueError``; an
    array of another dtype or shape raises ``TypeError`` or ``ValueError``.
    """
    return _native_features.extract(
        gray,
        n_features=n_features,
        scale_factor=scale_factor,
        n_levels=n_levels,
        fast_threshold=fast_threshold,
        min_fast_threshold=min_fast_threshold,
        adaptive=adaptive,
    )


def match(
    d1: np.ndarray, d2: np.ndarray, ratio: float = 0.8, cross_check: bool = False, max_distance: int = 256
) -> np.ndarray:
    """Brute-force Hamming matching of uint8 (N, 32) descriptors ``d1`` (query) against
    ``d2`` (train).

    A query keeps its best match when that is at most ``max_distance`` bits (256 disables the
    limit) and below ``ratio`` times the second best (Lowe's test; ``ratio`` in (0, 1], 1
    disables it); ``cross_check``
    also requires the train descriptor's best match to be the query. Returns int32 (M, 3)
    ``[query index, train index, Hamming distance]`` (OpenCV's ``DMatch.queryIdx``,
    ``trainIdx``, ``distance``). Bad shapes or ``ratio`` raise ``ValueError``.
    """
    return _native_features.match(
        d1, d2, ratio=ratio, cross_check=cross_check, max_distance=max_distance
    )
