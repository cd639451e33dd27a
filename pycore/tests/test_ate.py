"""edgeslam2.ate against evo's Python API on the same arrays, and its input checks."""

import numpy as np
import pytest

import edgeslam2
from support import dataset, missing

# Agreement asked of the ATE statistics (relative); the Rust side reproduces evo to ~1e-12.
RTOL = 1e-6

STATS = ("rmse", "mean", "median", "std", "min", "max")


@pytest.fixture(scope="module")
def evo():
    try:
        import evo.main_ape as main_ape
        from evo.core import metrics, sync
        from evo.core.trajectory import PosePath3D, PoseTrajectory3D
    except ImportError as error:
        missing(f"evo is not installed ({error}); pip install evo", "EDGESLAM2_REQUIRE_EVO")
    return dict(
        main_ape=main_ape, metrics=metrics, sync=sync, PosePath3D=PosePath3D, PoseTrajectory3D=PoseTrajectory3D
    )


def evo_trajectory(evo, rows):
    return evo["PoseTrajectory3D"](
        positions_xyz=rows[:, 1:4], orientations_quat_wxyz=rows[:, [7, 4, 5, 6]], timestamps=rows[:, 0]
    )


def evo_ape(evo, ref, est, align):
    result = evo["main_ape"].ape(
        ref,
        est,
        evo["metrics"].PoseRelation.translation_part,
        align=align != "none",
        correct_scale=align == "sim3",
    )
    return result


def assert_same_as_evo(ours, theirs):
    for key in STATS:
        assert ours[key] == pytest.approx(theirs.stats[key], rel=RTOL, abs=1e-12), key
    errors = theirs.np_arrays["error_array"]
    assert ours["matched"] == len(errors)
    np.testing.assert_allclose(ours["errors"], errors, rtol=RTOL, atol=1e-12)


def ground_truth_rows(n=120):
    seq = edgeslam2.synthetic("yard-figure8", frames=n, width=64, height=48)
    return edgeslam2.tum_rows(seq.timestamps, seq.ground_truth)


def noisy_estimate(gt_rows, seed=0, scale=0.37, every=2, jitter=0.004):
    """A monocular-looking estimate: subsampled, stamps jittered inside evo's 0.01 window, in
    another frame at another scale, with position noise."""
    rng = np.random.default_rng(seed)
    est = gt_rows[::every].copy()
    est[:, 0] += rng.uniform(-jitter, jitter, len(est))
    angle = 0.7
    c, s = np.cos(angle), np.sin(angle)
    rotation = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
    est[:, 1:4] = scale * est[:, 1:4] @ rotation.T + [3.0, -1.0, 0.5] + rng.normal(0, 0.02, (len(est), 3))
    return est


@pytest.mark.parametrize("align", ["sim3", "se3", "none"])
def test_tum_rows_match_evo(evo, align):
    gt = ground_truth_rows()
    est = noisy_estimate(gt)
    ours = edgeslam2.ate(est, gt, align=align)
    ref, est_synced = evo["sync"].associate_trajectories(evo_trajectory(evo, gt), evo_trajectory(evo, est), max_diff=0.01)
    theirs = evo_ape(evo, ref, est_synced, align)
    assert_same_as_evo(ours, theirs)
    if align == "sim3":
        assert ours["scale"] == pytest.approx(1 / 0.37, rel=0.05)
        assert ours["rmse"] < 0.2
    else:
        assert ours["scale"] == 1.0


def test_longer_estimate_is_associated_as_evo_does(evo):
    """evo walks the shorter trajectory: here the ground truth."""
    gt = ground_truth_rows()[::3]
    est = noisy_estimate(ground_truth_rows(), every=1, jitter=0.0)
    ours = edgeslam2.ate(est, gt)
    ref, est_synced = evo["sync"].associate_trajectories(evo_trajectory(evo, gt), evo_trajectory(evo, est), max_diff=0.01)
    assert_same_as_evo(ours, evo_ape(evo, ref, est_synced, "sim3"))
    assert ours["matched"] == len(gt)


def test_pose_matrices_match_evo_by_index(evo):
    seq = edgeslam2.synthetic("warehouse-loop", frames=90, width=64, height=48)
    gt = seq.ground_truth
    rng = np.random.default_rng(3)
    est = gt.copy()
    est[:, :3, 3] = 2.5 * est[:, :3, 3] + rng.normal(0, 0.03, (len(est), 3)) - [1.0, 0.0, 2.0]
    for align in ("sim3", "se3", "none"):
        ours = edgeslam2.ate(est, gt, align=align)
        theirs = evo_ape(evo, evo["PosePath3D"](poses_se3=list(gt)), evo["PosePath3D"](poses_se3=list(est)), align)
        assert_same_as_evo(ours, theirs)
        np.testing.assert_array_equal(ours["pairs"], np.column_stack([np.arange(90), np.arange(90)]))


def test_kitti_ground_truth_against_a_perturbed_copy_matches_evo(evo):
    path = dataset("kitti-07-first160/groundtruth.tum")
    from evo.tools import file_interface

    traj = file_interface.read_tum_trajectory_file(str(path))
    gt = np.column_stack([traj.timestamps, traj.positions_xyz, traj.orientations_quat_wxyz[:, [1, 2, 3, 0]]])
    est = noisy_estimate(gt, seed=5, scale=0.05, jitter=0.003)
    ours = edgeslam2.ate(est, gt)
    ref, est_synced = evo["sync"].associate_trajectories(evo_trajectory(evo, gt), evo_trajectory(evo, est), max_diff=0.01)
    assert_same_as_evo(ours, evo_ape(evo, ref, est_synced, "sim3"))


def test_exact_similarity_is_recovered():
    gt = ground_truth_rows(60)
    est = gt.copy()
    c, s = np.cos(-1.1), np.sin(-1.1)
    rotation = np.array([[1, 0, 0], [0, c, -s], [0, s, c]])
    est[:, 1:4] = 0.25 * gt[:, 1:4] @ rotation.T + [10.0, 0.0, -2.0]
    result = edgeslam2.ate(est, gt)
    assert result["rmse"] < 1e-9 and result["matched"] == 60
    assert result["scale"] == pytest.approx(4.0, rel=1e-9)
    alignment = result["alignment"]
    assert alignment.shape == (4, 4)
    aligned = est[:, 1:4] @ alignment[:3, :3].T + alignment[:3, 3]
    np.testing.assert_allclose(aligned, gt[:, 1:4], atol=1e-9)
    assert result["errors"].dtype == np.float64 and result["errors"].shape == (60,)


def test_all_nan_matrices_are_skipped():
    seq = edgeslam2.synthetic("warehouse-loop", frames=30, width=64, height=48)
    gt = seq.ground_truth
    est = gt.copy()
    est[[0, 7, 8]] = np.nan
    gt_missing = gt.copy()
    gt_missing[20] = np.nan
    result = edgeslam2.ate(est, gt_missing)
    assert result["matched"] == 26 and result["rmse"] < 1e-9
    assert not {0, 7, 8, 20} & set(result["pairs"][:, 0])


def test_tum_rows_round_trip_through_evo_quaternions(evo):
    seq = edgeslam2.synthetic("yard-loop", frames=25, width=64, height=48)
    poses = seq.ground_truth
    poses[4] = np.nan
    rows = edgeslam2.tum_rows(seq.timestamps, poses)
    assert rows.shape == (24, 8)
    keep = np.arange(25) != 4
    np.testing.assert_array_equal(rows[:, 0], seq.timestamps[keep])
    theirs = evo["PoseTrajectory3D"](poses_se3=list(poses[keep]), timestamps=seq.timestamps[keep])
    np.testing.assert_allclose(rows[:, 1:4], theirs.positions_xyz, atol=1e-12)
    ours_wxyz = rows[:, [7, 4, 5, 6]]
    sign = np.sign(np.sum(ours_wxyz * theirs.orientations_quat_wxyz, axis=1, keepdims=True))
    np.testing.assert_allclose(ours_wxyz, sign * theirs.orientations_quat_wxyz, atol=1e-12)


def test_bad_input_is_value_error():
    gt = ground_truth_rows(30)
    cases = [
        (gt[:, :7], gt, "expected \\(N, 8\\) TUM rows"),
        (gt, gt.reshape(-1), "shape"),
        (gt, np.zeros((30, 4, 4)), "same layout"),
        (np.tile(np.eye(4), (5, 1, 1)), np.tile(np.eye(4), (6, 1, 1)), "matched by index"),
        (gt[:2], gt, "only 2 poses matched"),
    ]
    for est, ref, message in cases:
        with pytest.raises(ValueError, match=message):
            edgeslam2.ate(est, ref)
    with pytest.raises(ValueError, match="align"):
        edgeslam2.ate(gt, gt, align="sim2")
    zero_quaternion = gt.copy()
    zero_quaternion[3, 4:] = 0
    with pytest.raises(ValueError, match=r"est\[3\]: quaternion"):
        edgeslam2.ate(zero_quaternion, gt)
    nan_row = gt.copy()
    nan_row[5, 2] = np.nan
    with pytest.raises(ValueError, match="non-finite"):
        edgeslam2.ate(gt, nan_row)
    sheared = np.tile(np.eye(4), (10, 1, 1))
    sheared[:, :3, 3] = np.random.default_rng(0).normal(size=(10, 3))
    bad = sheared.copy()
    bad[2, 0, 1] = 0.1
    with pytest.raises(ValueError, match=r"gt\[2\]: the 3x3 block is not a rotation"):
        edgeslam2.ate(sheared, bad)
    bottom = sheared.copy()
    bottom[1, 3, 0] = 1
    with pytest.raises(ValueError, match="bottom row"):
        edgeslam2.ate(bottom, sheared)
    collinear = gt.copy()
    collinear[:, 1:4] = np.outer(np.arange(30.0), [1.0, 2.0, 3.0])
    with pytest.raises(ValueError, match="degenerate|collinear"):
        edgeslam2.ate(collinear, collinear)
    with pytest.raises(ValueError, match="timestamps must be"):
        edgeslam2.tum_rows(np.zeros((4, 1)), np.tile(np.eye(4), (4, 1, 1)))
    with pytest.raises(ValueError, match="timestamps but"):
        edgeslam2.tum_rows(np.arange(3.0), np.tile(np.eye(4), (4, 1, 1)))
