"""edgeslam2.codec: encode / decode / stats on plain dicts of numpy arrays."""

import numpy as np
import pytest

codec = pytest.importorskip(
    "edgeslam2.codec",
    reason="edgeslam2.codec is not built (pycore/src/lib.rs must call codec::register)",
)


def rotation_z(angle):
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def make_submap(seed=0, n_keyframes=20, n_points=400, unassociated=60):
    """Points seen by runs of consecutive keyframes, descriptors a few bits off the point's."""
    rng = np.random.default_rng(seed)
    point_ids = np.sort(rng.choice(10_000, size=n_points, replace=False)).astype(np.int64) + 7
    point_desc = rng.integers(0, 256, size=(n_points, 32), dtype=np.uint8)
    first = rng.integers(0, n_keyframes, size=n_points)
    length = rng.integers(2, 8, size=n_points)
    points = [
        {"id": int(pid), "xyz": rng.normal(size=3).astype(np.float32) * 5, "descriptor": d}
        for pid, d in zip(point_ids, point_desc)
    ]
    keyframes = []
    for k in range(n_keyframes):
        seen = np.nonzero((first <= k) & (k < first + length))[0]
        desc = point_desc[seen].copy()
        flips = rng.random(size=(len(seen), 256)) < 0.05
        desc ^= np.packbits(flips, axis=1, bitorder="little")
        kp = rng.integers(0, 640, size=(len(seen), 2)).astype(np.float32)
        ids = point_ids[seen]
        # Features without a map point.
        extra_kp = (rng.random(size=(unassociated, 2)) * 600).astype(np.float32)
        extra_desc = rng.integers(0, 256, size=(unassociated, 32), dtype=np.uint8)
        order = rng.permutation(len(seen) + unassociated)
        pose = np.eye(4)
        pose[:3, :3] = rotation_z(0.05 * k)
        pose[:3, 3] = [0.3 * k, -0.1 * k, 1.0]
        keyframes.append(
            {
                "id": 100 + 2 * k,
                "camera_from_world": pose,
                "keypoints": np.concatenate([kp, extra_kp])[order],
                "descriptors": np.concatenate([desc, extra_desc])[order],
                "point_ids": np.concatenate([ids, np.full(unassociated, -1, np.int64)])[order],
                "covisibility": np.array([[100 + 2 * ((k + 1) % n_keyframes), 17]], np.int64),
            }
        )
    return {"agent": 3, "map": 1, "epoch": 42, "keyframes": keyframes, "points": points}


def features_by_point(kf):
    keep = kf["point_ids"] >= 0
    order = np.argsort(kf["point_ids"][keep], kind="stable")
    return (
        kf["point_ids"][keep][order],
        kf["keypoints"][keep][order],
        kf["descriptors"][keep][order],
    )


def test_round_trip_is_exact_for_everything_kept():
    s = make_submap()
    data = codec.encode(s)
    assert isinstance(data, bytes)
    d = codec.decode(data)
    assert (d["agent"], d["map"], d["epoch"]) == (3, 1, 42)
    assert [k["id"] for k in d["keyframes"]] == [k["id"] for k in s["keyframes"]]
    for original, decoded in zip(s["keyframes"], d["keyframes"]):
        ids, kp, desc = features_by_point(original)
        np.testing.assert_array_equal(decoded["point_ids"], ids)
        assert decoded["keypoints"].dtype == np.float32
        np.testing.assert_array_equal(decoded["keypoints"].view(np.uint32), kp.view(np.uint32))
        assert decoded["descriptors"].dtype == np.uint8
        np.testing.assert_array_equal(decoded["descriptors"], desc)
        np.testing.assert_allclose(decoded["camera_from_world"], original["camera_from_world"], atol=1e-12)
        np.testing.assert_array_equal(decoded["covisibility"], original["covisibility"])
        # Streamlining: features without a map point are gone.
        assert (decoded["point_ids"] >= 0).all()
    assert [p["id"] for p in d["points"]] == [p["id"] for p in s["points"]]
    for original, decoded in zip(s["points"], d["points"]):
        np.testing.assert_array_equal(decoded["xyz"].view(np.uint32), original["xyz"].view(np.uint32))
        np.testing.assert_array_equal(decoded["descriptor"], original["descriptor"])


def test_stats_accounts_for_every_byte_and_the_codec_is_compact():
    s = make_submap(seed=1)
    data = codec.encode(s)
    st = codec.stats(data)
    assert st["total_bytes"] == len(data)
    assert st["header_bytes"] + sum(st["sections"].values()) == len(data)
    assert {"residuals", "root_descriptors", "keypoints", "positions"} <= set(st["sections"])
    observations = sum(int((k["point_ids"] >= 0).sum()) for k in s["keyframes"])
    assert st["observations"] == observations
    assert st["points"] == len(s["points"]) and not st["trimmed"] and not st["quantised"]
    # The raw baseline (map_codec::to_raw_bytes) spends 60 bytes per observation.
    assert len(data) < 30 * observations


def test_trim_keeps_the_floor_per_keyframe_and_shrinks():
    s = make_submap(seed=2, n_points=900)
    full = codec.encode(s)
    trimmed = codec.encode(s, trim=True, min_points_per_keyframe=40)
    assert len(trimmed) < len(full)
    assert codec.stats(trimmed)["trimmed"]
    d = codec.decode(trimmed)
    for original, decoded in zip(s["keyframes"], d["keyframes"]):
        had = int((original["point_ids"] >= 0).sum())
        assert len(decoded["point_ids"]) >= min(40, had)


def test_quantised_mode_stays_within_half_a_step():
    s = make_submap(seed=3)
    q = {"position_m": 1e-3, "translation_m": 1e-4, "quaternion": 1e-5, "keypoint_px": 0.25}
    data = codec.encode(s, quantisation=q)
    assert codec.stats(data)["quantised"]
    d = codec.decode(data)
    for original, decoded in zip(s["points"], d["points"]):
        assert np.abs(decoded["xyz"] - original["xyz"]).max() <= 0.5e-3 + 1e-6
    for original, decoded in zip(s["keyframes"], d["keyframes"]):
        _, kp, _ = features_by_point(original)
        assert np.abs(decoded["keypoints"] - kp).max() <= 0.125 + 1e-4


def test_bad_input_names_the_problem():
    s = make_submap(seed=4, n_keyframes=3, n_points=30)
    bad = make_submap(seed=4, n_keyframes=3, n_points=30)
    bad["keyframes"][1]["keypoints"] = bad["keyframes"][1]["keypoints"].astype(np.float64)
    with pytest.raises(TypeError, match=r"keyframes\[1\]\.keypoints"):
        codec.encode(bad)
    bad = make_submap(seed=4, n_keyframes=3, n_points=30)
    del bad["points"][0]["xyz"]
    with pytest.raises(KeyError, match=r"points\[0\]"):
        codec.encode(bad)
    bad = make_submap(seed=4, n_keyframes=3, n_points=30)
    bad["points"] = bad["points"][1:]  # a feature now names a point that is not there
    with pytest.raises(ValueError, match="not in the submap"):
        codec.encode(bad)
    bad = make_submap(seed=4, n_keyframes=3, n_points=30)
    bad["keyframes"][0]["camera_from_world"] = np.ones((4, 4))
    with pytest.raises(ValueError, match="rigid"):
        codec.encode(bad)
    data = bytearray(codec.encode(s))
    data[len(data) // 2] ^= 0xFF
    with pytest.raises(ValueError, match="checksum"):
        codec.decode(bytes(data))
    with pytest.raises(ValueError):
        codec.decode(b"not a map")
