"""edgeslam2.DirectTracker: the direct (photometric) odometry fed from Python with renderer depth."""

import numpy as np
import pytest

import edgeslam2

# First frames of the synthetic warehouse loop (a prefix: 2 s, ~2.4 m of path).
FRAMES = 60
# Measured while this test was written (2026-12-25, the same frames through the same Rust
# odometry as `mobile run synthetic:warehouse-loop --frames 0..60 --tracking direct`): every
# frame OK, 6 keyframes, ATE without alignment 0.73 mm (anchored at the true first pose, metric
# renderer depth; after Sim(3) 0.48 mm, the mobile run's figure to the last digit). About seven
# times that: a wrong depth scale or a drifting pose gives centimetres.
MAX_ATE_M = 0.005


@pytest.fixture(scope="module")
def loop():
    return edgeslam2.synthetic("warehouse-loop").truncated(0, FRAMES)


@pytest.fixture(scope="module")
def direct_run(loop):
    """Depth only when the tracker asks (`wants_keyframe` → `promote`), first pose the truth's."""
    tracker = edgeslam2.DirectTracker(loop.camera)
    results = []
    for i, (_, image) in enumerate(loop):
        if i == 0:
            result = tracker.track(image, loop.depth(0), pose=loop.ground_truth[0])
        else:
            result = tracker.track(image)
            if result.wants_keyframe:
                tracker.promote(loop.depth(i))
        results.append(result)
    return tracker, results


def test_tracks_the_loop_with_renderer_depth(loop, direct_run):
    tracker, results = direct_run
    assert len(results) == FRAMES
    assert results[0].state == "OK" and results[0].keyframe
    np.testing.assert_allclose(results[0].pose, loop.ground_truth[0], atol=1e-12)
    assert [r.state for r in results] == ["OK"] * FRAMES
    assert all(r.pose.shape == (4, 4) and r.pose.dtype == np.float64 for r in results)
    aligned = results[1:]
    assert all(r.iterations > 0 and 0.0 < r.valid_fraction <= 1.0 for r in aligned)
    # A keyframe at least every max_keyframe_age frames: the first plus one per 10 frames.
    asked = sum(r.wants_keyframe for r in aligned)
    assert tracker.keyframes == 1 + asked
    assert asked >= (FRAMES - 1) // tracker.max_keyframe_age
    poses = np.array([r.pose for r in results])
    ate = edgeslam2.ate(poses, loop.ground_truth, align="none")
    assert ate["matched"] == FRAMES
    assert ate["rmse"] < MAX_ATE_M, ate["rmse"]
    np.testing.assert_allclose(tracker.pose, results[-1].pose)


def test_timings_are_per_part_milliseconds(direct_run):
    _, results = direct_run
    for r in results:
        t = r.timings
        assert set(t) == {"pyramid_ms", "alignment_ms", "keyframe_ms", "total_ms"}
        assert all(v >= 0.0 for v in t.values())
        assert t["total_ms"] == pytest.approx(t["pyramid_ms"] + t["alignment_ms"] + t["keyframe_ms"])
    assert results[0].timings["alignment_ms"] == 0.0 and results[0].timings["keyframe_ms"] > 0.0
    assert all(r.timings["alignment_ms"] > 0.0 for r in results[1:])


def test_depth_given_every_frame_is_the_same_run(loop, direct_run):
    """Depth passed to every `track` call is used only where a keyframe is due: same poses."""
    _, lazy = direct_run
    tracker = edgeslam2.DirectTracker(loop.camera)
    for i, (_, image) in enumerate(loop.truncated(0, 25)):
        pose = loop.ground_truth[0] if i == 0 else None
        result = tracker.track(image, loop.depth(i), pose=pose)
        assert result.keyframe == (i == 0 or lazy[i].wants_keyframe)
        assert not result.wants_keyframe
        np.testing.assert_allclose(result.pose, lazy[i].pose, atol=1e-12)


def test_without_depth_nothing_is_tracked(loop):
    tracker = edgeslam2.DirectTracker(loop.camera)
    for _, image in loop.truncated(0, 3):
        result = tracker.track(image)
        assert result.state == "NOT_INITIALISED" and result.pose is None and result.wants_keyframe
    assert tracker.pose is None and tracker.keyframes == 0


def test_bad_input_raises(loop):
    tracker = edgeslam2.DirectTracker(loop.camera)
    image = loop.frame(0)
    depth = loop.depth(0)
    with pytest.raises(RuntimeError, match="track first"):
        tracker.promote(depth)
    with pytest.raises(ValueError, match="shape"):
        tracker.track(image, depth[:-1])
    with pytest.raises(ValueError, match="not the camera"):
        tracker.track(image[:-1])
    bad = depth.copy()
    bad[3, 4] = np.nan
    with pytest.raises(ValueError):
        tracker.track(image, bad)
    with pytest.raises(TypeError):
        tracker.track(image, [[1.0]])
    with pytest.raises(ValueError):
        tracker.track(image, depth.astype(np.int32))
    with pytest.raises(ValueError, match="max_keyframe_age"):
        edgeslam2.DirectTracker(loop.camera, max_keyframe_age=0)
    camera = dict(loop.camera, k1=0.1)
    with pytest.raises(ValueError, match="distortion"):
        edgeslam2.DirectTracker(camera)
    # The tracker is still usable after refusing bad input.
    assert tracker.track(image, depth).state == "OK"


def test_synthetic_depth_is_metric(loop):
    depth = loop.depth(0)
    camera = loop.camera
    assert depth.dtype == np.float32 and depth.shape == (camera["height"], camera["width"])
    finite = depth[np.isfinite(depth)]
    assert finite.size > 0.9 * depth.size and finite.min() > 0.0
    assert np.array_equal(loop.truncated(5, 10).depth(0), loop.depth(5))
