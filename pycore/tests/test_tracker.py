"""edgeslam2.Tracker: the monocular pipeline fed from Python."""

import numpy as np
import pytest

import edgeslam2
from support import runs_other_threads

STATES = {"NOT_INITIALISED", "OK", "RECENTLY_LOST", "LOST"}
TIMING_KEYS = {"extraction_ms", "matching_ms", "pose_estimation_ms", "pose_optimisation_ms", "total_ms",
               "local_map_ms", "initialisation_ms", "relocalisation_ms", "init_check_ms",
               "keyframe_ms"}
KINDS = {"initialisation", "relocalisation", "init_check", "keyframe", "normal"}

# First frames of the synthetic warehouse loop (150 frames = 5 s, ~6 m of path).
LOOP_FRAMES = 150
# Bounds with margin over what sequential mode gave while this test was written (two tracker
# revisions): tracked fraction 0.987-0.993 (initialised at frame 1-2), refined ATE (Sim3)
# 3.7-6.4 mm, online ATE 6.6-9.8 mm. The refined trajectory equals the `mobile` binary's
# trajectory.tum on the same frames bit for bit.
MIN_TRACKED_FRACTION = 0.95
MAX_REFINED_ATE_M = 0.015
MAX_ONLINE_ATE_M = 0.025


@pytest.fixture(scope="module")
def loop():
    return edgeslam2.synthetic("warehouse-loop").truncated(0, LOOP_FRAMES)


def run(sequence, frames=None, **settings):
    tracker = edgeslam2.Tracker(sequence.camera, fps=sequence.frame_rate_hz, **settings)
    results = []
    for i, (t, image) in enumerate(sequence):
        if frames is not None and i >= frames:
            break
        results.append(tracker.track(t, image))
    return tracker, results


def online_poses(results):
    return np.array([r.pose if r.pose is not None else np.full((4, 4), np.nan) for r in results])


@pytest.fixture(scope="module")
def sequential_run(loop):
    tracker, results = run(loop)
    return results, tracker.finish()


def test_tracks_the_synthetic_loop(loop, sequential_run):
    results, refined = sequential_run
    assert len(results) == LOOP_FRAMES
    assert all(r.state in STATES for r in results)
    tracked = [r.state == "OK" for r in results]
    assert np.mean(tracked) >= MIN_TRACKED_FRACTION
    assert not tracked[0] and results[0].state == "NOT_INITIALISED" and results[0].pose is None
    for r in results:
        assert (r.pose is not None) == (r.state == "OK") or r.state == "RECENTLY_LOST"
    ok = [r for r in results if r.state == "OK"]
    assert all(r.pose.shape == (4, 4) and r.pose.dtype == np.float64 for r in ok)
    assert min(r.tracked_points for r in ok) > 30
    keyframes = [r.keyframe for r in results if r.keyframe is not None]
    assert len(keyframes) >= 5 and keyframes == sorted(set(keyframes))
    assert [r.frame_index for r in results] == list(range(LOOP_FRAMES))

    gt = edgeslam2.tum_rows(loop.timestamps, loop.ground_truth)
    assert refined.dtype == np.float64 and refined.ndim == 2 and refined.shape[1] == 8
    assert len(refined) >= MIN_TRACKED_FRACTION * LOOP_FRAMES
    refined_ate = edgeslam2.ate(refined, gt)
    assert refined_ate["rmse"] < MAX_REFINED_ATE_M, refined_ate["rmse"]
    online_ate = edgeslam2.ate(online_poses(results), loop.ground_truth)
    assert online_ate["rmse"] < MAX_ONLINE_ATE_M, online_ate["rmse"]
    assert online_ate["matched"] == sum(tracked)


def test_timings_are_per_stage_milliseconds(sequential_run):
    results, _ = sequential_run
    for r in results:
        t = r.timings
        assert set(t) == TIMING_KEYS
        assert all(v >= 0 for v in t.values())
        assert t["total_ms"] >= t["extraction_ms"] > 0


def test_frame_kinds_and_stage_parts(sequential_run):
    """Each frame says what it did; the parts of a stage are within the stage."""
    results, _ = sequential_run
    assert all(r.kind in KINDS for r in results)
    assert results[0].kind == "initialisation"
    for r in results:
        t = r.timings
        assert (r.kind == "keyframe") == (r.keyframe is not None and t["initialisation_ms"] == 0
                                          and t["relocalisation_ms"] == 0
                                          and t["init_check_ms"] == 0)
        assert t["local_map_ms"] <= t["matching_ms"]
        assert t["initialisation_ms"] + t["relocalisation_ms"] <= t["pose_estimation_ms"] + 1e-9
    assert any(r.kind == "keyframe" for r in results)
    assert any(r.kind == "normal" for r in results)


def test_poses_past_the_deadline_are_marked_and_counted(loop):
    """`missed_deadline` is the frame's time over `deadline_ms`; `Tracker.missed_deadlines`
    counts those and the frames posed only by a later frame (`late`)."""
    frames = 20
    for deadline_ms in (0.0, 1e9):
        tracker, results = run(loop, frames, background_init=True, deadline_ms=deadline_ms)
        for r in results:
            assert r.missed_deadline == (r.timings["total_ms"] > deadline_ms)
        placed_late = sum(len(r.late) for r in results)
        assert placed_late >= 1
        assert tracker.missed_deadlines == sum(r.missed_deadline for r in results) + placed_late
        if deadline_ms == 0.0:
            assert all(r.missed_deadline for r in results)
        if deadline_ms == 1e9:
            assert tracker.missed_deadlines == placed_late
    with pytest.raises(ValueError, match="deadline"):
        edgeslam2.Tracker(loop.camera, deadline_ms=-1.0)
    with pytest.raises(ValueError, match="deadline"):
        edgeslam2.Tracker(loop.camera, deadline_ms=float("nan"))


def test_sequential_mode_is_deterministic_and_views_equal_copies(loop):
    """Same frames, same poses — whether the array is contiguous (read in place) or a strided
    view (copied)."""
    frames = 30
    _, contiguous = run(loop, frames)
    tracker = edgeslam2.Tracker(loop.camera, fps=loop.frame_rate_hz)
    strided = []
    for i in range(frames):
        image = loop.frame(i)
        padded = np.zeros((image.shape[0] + 4, image.shape[1] + 8), np.uint8)
        padded[2:-2, 4:-4] = image
        view = padded[2:-2, 4:-4]
        assert not view.flags["C_CONTIGUOUS"]
        strided.append(tracker.track(loop.timestamps[i], view))
    fortran = np.asfortranarray(loop.frame(frames))
    tracker.track(loop.timestamps[frames], fortran)
    assert [r.state for r in contiguous] == [r.state for r in strided[:frames]]
    for a, b in zip(contiguous, strided):
        assert a.tracked_points == b.tracked_points
        if a.pose is not None:
            np.testing.assert_array_equal(a.pose, b.pose)


def test_background_initialisation_places_the_second_keyframe_late(loop):
    """With two-view initialisation on a worker thread, the frame that completes it is posed by
    a later frame's result (`late`), and every pose is the inline run's, bit for bit."""
    frames = 30
    _, inline = run(loop, frames)
    tracker, background = run(loop, frames, background_init=True)
    assert tracker.background_init
    late = [(r.frame_index, placed) for r in background for placed in r.late]
    assert late, "no frame was placed late"
    poses = {r.frame_index: r.pose for r in background if r.pose is not None}
    for by, (index, stamp, pose) in late:
        assert index < by and stamp == loop.timestamps[index]
        assert index not in poses
        assert pose.shape == (4, 4) and pose.dtype == np.float64
        poses[index] = pose
    expected = {r.frame_index: r.pose for r in inline if r.pose is not None}
    assert sorted(poses) == sorted(expected)
    for index, pose in expected.items():
        np.testing.assert_array_equal(poses[index], pose)
    assert all(not r.late for r in inline)


def test_concurrent_mode_tracks_too(loop):
    frames = 90
    tracker, results = run(loop, frames, mode="concurrent", features=800)
    assert tracker.mode == "concurrent" and tracker.features == 800
    assert np.mean([r.state == "OK" for r in results]) >= MIN_TRACKED_FRACTION
    refined = tracker.finish()
    sub = loop.truncated(0, frames)
    result = edgeslam2.ate(refined, edgeslam2.tum_rows(sub.timestamps, sub.ground_truth))
    assert result["rmse"] < MAX_REFINED_ATE_M


def test_calibration_from_a_file(tmp_path):
    edgeslam2.write_synthetic_tum("warehouse-loop?frames=2&width=64&height=48&fps=20", tmp_path)
    tracker = edgeslam2.Tracker(tmp_path / "camera.yaml")
    assert tracker.frame_rate_hz == 20.0
    assert tracker.camera == pytest.approx(edgeslam2.synthetic("warehouse-loop", width=64, height=48).camera)
    assert edgeslam2.Tracker(str(tmp_path / "camera.yaml"), fps=7).frame_rate_hz == 7.0
    assert edgeslam2.Tracker(tracker.camera).frame_rate_hz == 30.0  # dicts carry no rate


def test_bad_images_are_rejected():
    camera = dict(fx=500.0, fy=500.0, cx=319.5, cy=239.5, width=640, height=480)
    tracker = edgeslam2.Tracker(camera)
    with pytest.raises(ValueError, match="641x480 but the calibration says 640x480"):
        tracker.track(0.0, np.zeros((480, 641), np.uint8))
    with pytest.raises(ValueError, match="uint8"):
        tracker.track(0.0, np.zeros((480, 640), np.float32))
    with pytest.raises(ValueError, match=r"\(480, 640, 3\)"):
        tracker.track(0.0, np.zeros((480, 640, 3), np.uint8))
    with pytest.raises(ValueError):
        tracker.track(0.0, np.zeros(640 * 480, np.uint8))
    with pytest.raises(TypeError):
        tracker.track(0.0, [[0] * 640] * 480)
    with pytest.raises(ValueError, match="finite"):
        tracker.track(float("nan"), np.zeros((480, 640), np.uint8))
    # The tracker still works after rejected input.
    assert tracker.track(0.0, np.zeros((480, 640), np.uint8)).frame_index == 0


def test_bad_settings_are_rejected(tmp_path):
    camera = dict(fx=500.0, fy=500.0, cx=319.5, cy=239.5, width=640, height=480)
    with pytest.raises(ValueError, match="fx"):
        edgeslam2.Tracker(dict(camera, fx=-1.0))
    with pytest.raises(ValueError, match='missing key "cy"'):
        edgeslam2.Tracker({k: v for k, v in camera.items() if k != "cy"})
    with pytest.raises(ValueError, match='unknown key "k4"'):
        edgeslam2.Tracker(dict(camera, k4=0.1))
    with pytest.raises(ValueError, match="width"):
        edgeslam2.Tracker(dict(camera, width=640.5))
    with pytest.raises(FileNotFoundError):
        edgeslam2.Tracker(tmp_path / "missing.yaml")
    (tmp_path / "broken.yaml").write_text("Camera.fx: abc\n")
    with pytest.raises(ValueError, match="broken.yaml"):
        edgeslam2.Tracker(tmp_path / "broken.yaml")
    with pytest.raises(TypeError):
        edgeslam2.Tracker(42)
    with pytest.raises(ValueError, match="mapping mode"):
        edgeslam2.Tracker(camera, mode="parallel")
    for features in (0, -1, 10**7):
        with pytest.raises(ValueError, match="features"):
            edgeslam2.Tracker(camera, features=features)
    with pytest.raises(ValueError, match="frame rate"):
        edgeslam2.Tracker(camera, fps=0)
    with pytest.raises(TypeError):
        edgeslam2.Tracker(camera, orb_features=500)


def test_finish_ends_the_run():
    camera = dict(fx=50.0, fy=50.0, cx=31.5, cy=23.5, width=64, height=48)
    tracker = edgeslam2.Tracker(camera)
    tracker.track(0.0, np.zeros((48, 64), np.uint8))
    assert tracker.finish().shape == (0, 8)
    with pytest.raises(RuntimeError, match="finish"):
        tracker.track(0.1, np.zeros((48, 64), np.uint8))
    with pytest.raises(RuntimeError, match="finish"):
        tracker.finish()


def test_tracking_releases_the_gil(loop):
    frames = [loop.frame(i) for i in range(10)]
    tracker = edgeslam2.Tracker(loop.camera, fps=loop.frame_rate_hz)
    assert any(runs_other_threads(lambda i: tracker.track(loop.timestamps[i], frames[i]), 10))
    assert any(runs_other_threads(lambda i: loop.frame(i), 5))
    assert any(runs_other_threads(lambda i: edgeslam2.features.extract(frames[i]), 5))
    # The probe itself: a builtin that holds the GIL lets no other thread run.
    assert not any(runs_other_threads(lambda i: sum(range(10**6)), 3))
