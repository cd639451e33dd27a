"""MAVLink from a real multi-process run, decoded with pymavlink as a ground station would (issue
25): `mobile run synthetic:warehouse-drive --processes --mavlink ...` with the synthetic camera's
mount, the tracker killed mid-run (the supervisor restarts it, it relocalises). scripts/test.sh
names the binary in EDGESLAM2_MOBILE."""

import csv
import json
import math
import os
import socket
import subprocess
import threading

import numpy as np
from pymavlink.dialects.v20 import common as mavlink2

import edgeslam2
from support import missing

SPEC = "synthetic:warehouse-drive"
FRAMES = 300
KILL_FRAME = 150
# The synthetic camera looks 8 degrees down (synth layout `pitch_down_degrees`).
MOUNT = "0,-8,0"


def mobile():
    path = os.environ.get("EDGESLAM2_MOBILE")
    if not path:
        missing("SKIPPED: no mobile binary (scripts/test.sh sets EDGESLAM2_MOBILE)", "EDGESLAM2_REQUIRE_MOBILE")
    return path


def listen(sock, stop, datagrams):
    sock.settimeout(0.2)
    while not stop.is_set():
        try:
            datagrams.append(sock.recv(2048))
        except socket.timeout:
            pass


def run_with_listener(tmp_path):
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4 << 20)
    sock.bind(("127.0.0.1", 0))
    port = sock.getsockname()[1]
    datagrams, stop = [], threading.Event()
    thread = threading.Thread(target=listen, args=(sock, stop, datagrams))
    thread.start()
    out = tmp_path / "run"
    try:
        done = subprocess.run(
            [mobile(), "run", SPEC, "--frames", f"0..{FRAMES}", "--processes", "--pacing", "lockstep",
             "--isolation", "shared", "--mavlink", f"127.0.0.1:{port}", "--camera-mount", MOUNT,
             "--kill", f"tracker@{KILL_FRAME}", "--instance", f"pymav{os.getpid()}", "--quiet",
             "--out", str(out)],
            capture_output=True, text=True, timeout=600)
    finally:
        stop.set()
        thread.join()
        sock.close()
    assert done.returncode == 0, done.stderr[-3000:]
    return datagrams, out, done.stderr


def decode(datagrams):
    mav = mavlink2.MAVLink(None)
    messages = []
    for d in datagrams:
        parsed = mav.parse_buffer(d)
        assert parsed is not None and len(parsed) == 1, f"one message per datagram, got {parsed}"
        messages.extend(parsed)
    return messages


def test_a_real_run_decodes_with_pymavlink_in_ned(tmp_path):
    datagrams, out, stderr = run_with_listener(tmp_path)
    assert "UNSCALED" in stderr, "control warns that positions are not metres"
    messages = decode(datagrams)
    beats = [m for m in messages if m.get_type() == "HEARTBEAT"]
    vpe = [m for m in messages if m.get_type() == "VISION_POSITION_ESTIMATE"]
    assert all(m.get_type() in ("HEARTBEAT", "VISION_POSITION_ESTIMATE") for m in messages)
    assert beats and all(b.type == mavlink2.MAV_TYPE_ONBOARD_CONTROLLER
                         and b.autopilot == mavlink2.MAV_AUTOPILOT_INVALID for b in beats)
    assert all(m.get_srcComponent() == 197 and m.get_srcSystem() == 1 for m in messages)

    report = json.loads((out / "report.json").read_text())
    summary = report["mavlink"]
    assert summary["scaled"] is False
    assert summary["vision_position_estimates_sent"] == len(vpe), "loopback loses nothing"
    assert summary["heartbeats_sent"] == len(beats)

    # The k-th estimate is the k-th tracked pose control logged.
    with open(out / "control_poses.csv") as f:
        rows = [r for r in csv.DictReader(f) if r["state"] == "1"]
    assert len(rows) == len(vpe)
    frames = np.array([int(r["frame"]) for r in rows])
    usec = np.array([m.usec for m in vpe])
    assert np.all(np.diff(usec) > 0), "capture times increase"
    assert all(math.isnan(m.covariance[0]) for m in vpe), "covariance unknown: NaN first"

    # reset_counter: 0 until the tracker is killed, then up by one at its relocalisation (or
    # new map), and equal to what the report counts.
    counter = np.array([m.reset_counter for m in vpe])
    assert np.all(np.diff(counter.astype(int)) >= 0)
    before = frames <= KILL_FRAME
    assert before.sum() > 100 and np.all(counter[before] == 0)
    assert counter[-1] >= 1 and counter[-1] == summary["reset_counter"]
    resets = summary["resets"]
    assert resets["relocalisations"] + resets["new_maps"] + resets["corrections"] == counter[-1]

    # Against the ground truth of the first map: unscaled but in NED. Truth in the z-up world,
    # re-expressed along the first heading (north), to its right (east) and down.
    gt = edgeslam2.synthetic("warehouse-drive").ground_truth[:FRAMES]
    first = frames[0]
    forward = gt[first, :3, 2]
    heading0 = math.atan2(forward[1], forward[0])
    north = np.array([math.cos(heading0), math.sin(heading0), 0.0])
    east = np.array([math.sin(heading0), -math.cos(heading0), 0.0])
    d = gt[frames[before], :3, 3] - gt[first, :3, 3]
    truth = np.stack([d @ north, d @ east, -d[:, 2]], axis=1)
    ned = np.array([[m.x, m.y, m.z] for m in vpe])[before]
    ned -= ned[0]
    scale = float(np.sum(ned * truth) / np.sum(truth * truth))
    assert scale > 0, "forward is north"
    assert truth[-1, 0] > 2.0 and ned[-1, 0] > 0.9 * scale * truth[-1, 0]
    residual = np.linalg.norm(ned / scale - truth, axis=1)
    assert residual.max() < 0.1 * truth[-1, 0], f"max {residual.max():.3f} m after scale {scale:.3f}"
    # z is down: a level drive keeps it level (the hand-framed camera axes had it move most).
    assert np.ptp(ned[:, 2]) < 0.1 * np.ptp(ned[:, 0])
    # Yaw follows the turns: NED yaw is clockwise from above, the z-up world's heading not.
    fwd = gt[frames[before], :3, 2]
    heading = np.arctan2(fwd[:, 1], fwd[:, 0])
    expected = -(np.angle(np.exp(1j * (heading - heading0))))
    yaw = np.array([m.yaw for m in vpe])[before]
    error = np.angle(np.exp(1j * (yaw - yaw[0] - expected)))
    assert np.ptp(expected) > math.radians(10), "the drive turns"
    assert np.abs(error).max() < math.radians(5), f"yaw off by {math.degrees(np.abs(error).max()):.1f} deg"
