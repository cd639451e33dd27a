"""edgeslam2.features: ORB extraction and Hamming matching from numpy (pycore/src/features.rs)."""

import numpy as np
import pytest

import edgeslam2
from edgeslam2 import _native
from support import missing

# The submodule exists once pycore/src/lib.rs registers features::register; until then these
# tests say why they do not run instead of failing on an import.
features = getattr(edgeslam2, "features", None) or getattr(_native, "features", None)
pytestmark = pytest.mark.skipif(features is None, reason="edgeslam2 built without the features submodule")


def textured_frame(h=480, w=640, seed=0):
    rng = np.random.default_rng(seed)
    img = np.full((h, w), 128, np.uint8)
    for _ in range(400):
        x, y, r = rng.integers(0, w), rng.integers(0, h), int(rng.integers(4, 40))
        img[max(0, y - r):y + r, max(0, x - r):x + r] = rng.integers(0, 256)
    return np.clip(img.astype(np.int16) + rng.integers(0, 5, img.shape), 0, 255).astype(np.uint8)


def test_extract_shapes_like_opencv():
    img = textured_frame()
    kp, desc = features.extract(img)
    assert kp.dtype == np.float32 and kp.ndim == 2 and kp.shape[1] == 5
    assert desc.dtype == np.uint8 and desc.shape == (kp.shape[0], 32)
    assert 900 <= len(kp) <= 1000
    x, y, size, angle, octave = kp.T
    assert (x >= 0).all() and (x < 640).all() and (y >= 0).all() and (y < 480).all()
    assert ((angle >= 0) & (angle < 360)).all()
    assert set(np.unique(octave)) <= set(range(8))
    np.testing.assert_allclose(size, 31.0 * 1.2 ** octave, rtol=1e-5)
    kp2, _ = features.extract(img, n_features=300, n_levels=4)
    assert len(kp2) <= 300 and kp2[:, 4].max() <= 3


def test_views_and_copies_give_the_same_features():
    big = textured_frame(600, 800)
    view = big[50:530, 80:720]  # not contiguous
    kp_v, d_v = features.extract(view)
    kp_c, d_c = features.extract(np.ascontiguousarray(view))
    np.testing.assert_array_equal(kp_v, kp_c)
    np.testing.assert_array_equal(d_v, d_c)


def test_match_recovers_planted_pairs():
    rng = np.random.default_rng(1)
    train = rng.integers(0, 256, (500, 32), dtype=np.uint8)
    order = rng.permutation(500)[:200]
    query = train[order].copy()
    query[:, 0] ^= 0b101  # two bits of noise
    m = features.match(query, train, ratio=0.8, cross_check=True)
    assert m.dtype == np.int32 and m.shape == (200, 3)
    np.testing.assert_array_equal(m[:, 1], order[m[:, 0]])
    assert (m[:, 2] == 2).all()


def test_bad_input_is_rejected():
    with pytest.raises((TypeError, ValueError)):
        features.extract(np.zeros((480, 640), np.float32))
    with pytest.raises(ValueError):
        features.extract(textured_frame(), scale_factor=1.0)
    with pytest.raises(ValueError):
        features.match(np.zeros((3, 16), np.uint8), np.zeros((3, 32), np.uint8))


def test_keypoints_overlap_opencvs():
    try:
        import cv2
    except ImportError as error:
        missing(
            f"OpenCV is not installed ({error}); pip install opencv-python-headless",
            "EDGESLAM2_REQUIRE_OPENCV",
        )
    img = textured_frame()
    orb = cv2.ORB_create(1000)
    kps, theirs = orb.detectAndCompute(img, None)
    ours_kp, _ = features.extract(img)
    assert abs(len(ours_kp) - len(kps)) < 200
    # Our extractor on the same frame finds mostly the same corners (within a pixel).
    theirs_xy = np.array([k.pt for k in kps])
    d = np.abs(ours_kp[:, None, :2] - theirs_xy[None]).max(axis=2).min(axis=1)
    assert (d <= 1.0).mean() > 0.5
