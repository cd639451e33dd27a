"""edgeslam2.load_sequence / synthetic / Sequence on the generator and the real benchmark data."""

import numpy as np
import pytest

import edgeslam2
from support import dataset

# A small, fast synthetic sequence: the loop at quarter resolution, 40 frames.
SMALL = dict(frames=40, width=160, height=120)

CAMERA_KEYS = {"fx", "fy", "cx", "cy", "width", "height", "k1", "k2", "p1", "p2", "k3"}


def assert_rigid(poses, atol=1e-9):
    """Every (4, 4) matrix is [R t; 0 1] with R a rotation."""
    r = poses[:, :3, :3]
    np.testing.assert_allclose(np.einsum("nji,njk->nik", r, r), np.broadcast_to(np.eye(3), r.shape), atol=atol)
    np.testing.assert_allclose(np.linalg.det(r), 1.0, atol=atol)
    np.testing.assert_array_equal(poses[:, 3, :], np.broadcast_to([0.0, 0.0, 0.0, 1.0], (len(poses), 4)))


def test_synthetic_sequence_has_camera_timestamps_and_exact_ground_truth():
    seq = edgeslam2.synthetic("warehouse-loop", **SMALL)
    assert isinstance(seq, edgeslam2.Sequence) and isinstance(seq, edgeslam2.SyntheticSequence)
    assert len(seq) == 40
    assert seq.name == "synthetic:warehouse-loop?frames=40&width=160&height=120"
    assert seq.spec == "warehouse-loop?frames=40&width=160&height=120"
    cam = seq.camera
    assert set(cam) == CAMERA_KEYS
    assert (cam["width"], cam["height"]) == (160, 120)
    assert cam["fx"] == cam["fy"] == pytest.approx(500.0 * 160 / 640)
    assert (cam["cx"], cam["cy"]) == (79.5, 59.5)
    assert seq.frame_rate_hz == 30.0
    ts = seq.timestamps
    assert ts.dtype == np.float64 and ts.shape == (40,)
    np.testing.assert_allclose(ts, np.arange(40) / 30.0)
    gt = seq.ground_truth
    assert gt.dtype == np.float64 and gt.shape == (40, 4, 4)
    assert_rigid(gt)
    for i in (0, 17, 39, -1):
        np.testing.assert_array_equal(seq.world_from_camera(i), gt[i])
    steps = np.linalg.norm(np.diff(gt[:, :3, 3], axis=0), axis=1)
    assert seq.path_length == pytest.approx(steps.sum(), rel=1e-12)
    # 40 frames traverse the whole loop, so its end passes over its start again.
    assert seq.revisits and all(revisit > first for revisit, first in seq.revisits)


def test_frames_are_uint8_images_deterministic_per_spec():
    seq = edgeslam2.synthetic("warehouse-loop", **SMALL)
    image = seq.frame(3)
    assert image.dtype == np.uint8 and image.shape == (120, 160) and image.flags["C_CONTIGUOUS"]
    assert image.std() > 10, "textured scene"
    again = edgeslam2.load_sequence("synthetic:warehouse-loop?frames=40&width=160&height=120")
    np.testing.assert_array_equal(again.frame(3), image)
    np.testing.assert_array_equal(seq.frame(-1), seq.frame(39))
    other_seed = edgeslam2.synthetic("warehouse-loop", seed=2, **SMALL)
    assert (other_seed.frame(3) != image).mean() > 0.5
    noiseless = edgeslam2.synthetic("warehouse-loop", noise=0, **SMALL)
    noisy_diff = np.abs(noiseless.frame(3).astype(int) - image.astype(int))
    assert 0 < noisy_diff.mean() < 5, "sensor noise is a couple of grey levels"


def test_iteration_yields_timestamp_and_image():
    seq = edgeslam2.synthetic("warehouse-loop", **SMALL).truncated(0, 6)
    items = list(seq)
    assert len(items) == 6
    for i, (t, image) in enumerate(items):
        assert t == seq.timestamps[i]
        np.testing.assert_array_equal(image, seq.frame(i))


def test_truncated_is_a_renumbered_view():
    seq = edgeslam2.synthetic("warehouse-loop", **SMALL)
    part = seq.truncated(10, 35)
    assert isinstance(part, edgeslam2.SyntheticSequence)
    assert len(part) == 25 and len(seq) == 40
    np.testing.assert_array_equal(part.timestamps, seq.timestamps[10:35])
    np.testing.assert_array_equal(part.ground_truth, seq.ground_truth[10:35])
    np.testing.assert_array_equal(part.frame(0), seq.frame(10))
    np.testing.assert_array_equal(part.world_from_camera(-1), seq.world_from_camera(34))
    assert part.revisits == [(r - 10, f - 10) for r, f in seq.revisits if 10 <= f and r < 35]
    nested = part.truncated(5, 7)
    np.testing.assert_array_equal(nested.frame(1), seq.frame(16))
    assert len(part.truncated(3, 3)) == 0
    with pytest.raises(ValueError, match="not inside"):
        seq.truncated(30, 41)
    with pytest.raises(ValueError):
        seq.truncated(20, 10)
    with pytest.raises(ValueError):
        seq.truncated(-1, 10)


def test_frame_index_out_of_range_is_index_error():
    seq = edgeslam2.synthetic("warehouse-loop", **SMALL)
    for index in (40, -41, 10**6):
        with pytest.raises(IndexError, match="out of range"):
            seq.frame(index)
        with pytest.raises(IndexError):
            seq.world_from_camera(index)


def test_write_synthetic_tum_reads_back_as_tum(tmp_path):
    spec = "yard-drive?frames=12&width=160&height=120"
    edgeslam2.write_synthetic_tum(spec, tmp_path)
    assert (tmp_path / "rgb.txt").is_file() and len(list((tmp_path / "rgb").glob("*.png"))) == 12
    written = edgeslam2.load_sequence(f"tum:{tmp_path}")
    original = edgeslam2.synthetic(spec)
    assert len(written) == 12
    assert written.camera == pytest.approx(original.camera)
    np.testing.assert_allclose(written.timestamps, original.timestamps, atol=1e-6)
    np.testing.assert_allclose(written.ground_truth, original.ground_truth, atol=1e-8)
    for i in (0, 11):
        np.testing.assert_array_equal(written.frame(i), original.frame(i))  # PNG is lossless
    # The same through keyword options.
    edgeslam2.write_synthetic_tum("yard-drive", tmp_path / "kw", frames=12, width=160, height=120)
    np.testing.assert_array_equal(edgeslam2.load_sequence(f"tum:{tmp_path / 'kw'}").frame(5), original.frame(5))


def test_bad_specs_are_value_errors():
    for spec, message in [
        ("warehouse-loop", "expected KIND:PATH"),
        ("nonsense:/x", "unknown sequence kind"),
        ("synthetic:warehouse-nowhere", "unknown synthetic trajectory"),
        ("synthetic:castle-loop", "unknown synthetic scene"),
        ("synthetic:warehouse-loop?frames=1", "frames"),
        ("synthetic:warehouse-loop?bogus=1", "unknown synthetic option"),
    ]:
        with pytest.raises(ValueError, match=message):
            edgeslam2.load_sequence(spec)
    with pytest.raises(ValueError, match="unknown synthetic option"):
        edgeslam2.synthetic("warehouse-loop", bogus=3)
    with pytest.raises(ValueError, match="given twice"):
        edgeslam2.synthetic("warehouse-loop?frames=10", frames=20)
    with pytest.raises(ValueError, match="fps"):
        edgeslam2.synthetic("warehouse-loop", fps=-5)
    with pytest.raises(ValueError, match="take no calibration"):
        edgeslam2.load_sequence("synthetic:warehouse-loop", fps=10)


def test_missing_files_are_file_not_found(tmp_path):
    for kind in ("tum", "euroc", "kitti", "images"):
        with pytest.raises(FileNotFoundError):
            edgeslam2.load_sequence(f"{kind}:{tmp_path / 'nowhere'}")
    edgeslam2.write_synthetic_tum("warehouse-loop?frames=3&width=64&height=48", tmp_path / "seq")
    with pytest.raises(FileNotFoundError):
        edgeslam2.load_sequence(f"tum:{tmp_path / 'seq'}", calibration=tmp_path / "missing.yaml")
    with pytest.raises(FileNotFoundError):
        edgeslam2.load_sequence(f"tum:{tmp_path / 'seq'}", ground_truth=tmp_path / "missing.txt")
    (tmp_path / "seq" / "rgb" / "000001.png").unlink()
    with pytest.raises(FileNotFoundError, match="000001.png"):
        edgeslam2.load_sequence(f"tum:{tmp_path / 'seq'}")
    # Writing under a regular file is an OSError, not a panic.
    (tmp_path / "plain").write_text("x")
    with pytest.raises(OSError):
        edgeslam2.write_synthetic_tum("warehouse-loop?frames=3&width=64&height=48", tmp_path / "plain" / "out")


def test_corrupt_files_are_value_errors_naming_the_file(tmp_path):
    edgeslam2.write_synthetic_tum("warehouse-loop?frames=4&width=64&height=48", tmp_path)
    lines = (tmp_path / "rgb.txt").read_text().splitlines()
    (tmp_path / "rgb.txt").write_text("\n".join(lines[:4] + ["0.1 rgb/000001.png extra"] + lines[5:]) + "\n")
    with pytest.raises(ValueError, match="rgb.txt:5"):
        edgeslam2.load_sequence(f"tum:{tmp_path}")
    (tmp_path / "rgb.txt").write_text("\n".join(lines) + "\n")
    (tmp_path / "rgb" / "000002.png").write_bytes(b"\x89PNG\r\n\x1a\n not a png")
    seq = edgeslam2.load_sequence(f"tum:{tmp_path}")
    seq.frame(1)
    with pytest.raises(ValueError, match="000002.png"):
        seq.frame(2)
    with pytest.raises(ValueError, match="000002.png"):
        list(seq)


def test_options_that_do_not_apply_are_rejected(tmp_path):
    kitti = tmp_path / "sequences" / "00"
    with pytest.raises(ValueError, match="`calibration` does not apply to `kitti`"):
        edgeslam2.load_sequence(f"kitti:{kitti}", calibration=tmp_path / "calib.yaml")
    with pytest.raises(ValueError, match="does not apply to `euroc`"):
        edgeslam2.load_sequence(f"euroc:{tmp_path}", fps=20)


def test_kitti_07_first_160_frames():
    path = dataset("kitti-07-first160/sequences/07")
    seq = edgeslam2.load_sequence(f"kitti:{path}")
    assert len(seq) == 160 and seq.name == "kitti:07"
    assert seq.frame_rate_hz == 10.0
    assert (seq.camera["width"], seq.camera["height"]) == (1226, 370)
    assert seq.camera["fx"] == pytest.approx(707.0912)
    gt = seq.ground_truth
    assert gt.shape == (160, 4, 4) and np.isfinite(gt).all()
    assert_rigid(gt, atol=1e-6)
    np.testing.assert_allclose(gt[0], np.eye(4), atol=1e-6)  # KITTI poses start at the origin
    assert 80 < np.linalg.norm(np.diff(gt[:, :3, 3], axis=0), axis=1).sum() < 100  # ~91 m
    image = seq.frame(159)
    assert image.shape == (370, 1226) and image.dtype == np.uint8
    assert np.all(np.diff(seq.timestamps) > 0)


def test_icl_nuim_200_frames_frame_zero_has_no_ground_truth():
    path = dataset("icl-nuim-livingroom-kt3-noisy-first200")
    seq = edgeslam2.load_sequence(f"tum:{path}")
    assert len(seq) == 200
    assert (seq.camera["width"], seq.camera["height"]) == (640, 480)
    assert seq.camera["fy"] == 480.0  # the y-flip of ICL-NUIM's convention undone (README)
    np.testing.assert_array_equal(seq.timestamps, np.arange(200.0))  # frame-index stamps
    gt = seq.ground_truth
    assert np.isnan(gt[0]).all() and np.isfinite(gt[1:]).all()
    assert_rigid(gt[1:], atol=1e-6)
    assert seq.frame(0).shape == (480, 640)


def test_euroc_sample_has_no_ground_truth():
    path = dataset("euroc-v101-layout-sample")
    seq = edgeslam2.load_sequence(f"euroc:{path}")
    assert len(seq) == 10 and seq.ground_truth is None
    assert seq.camera["k1"] == pytest.approx(-0.28340811)
    assert seq.frame(9).shape == (480, 752)
