"""Pose sources and timestamp matching."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation, Slerp

from iclap_torch.sensors import CsvPoses, FixedPose, match_poses, parse_pose_spec, slerp

# a real `rostopic echo -p /phantom/pose` header (geometry_msgs/PoseStamped)
ROS_HEADER = (
    "%time,field.header.seq,field.header.stamp,field.header.frame_id,field.pose.position.x,"
    "field.pose.position.y,field.pose.position.z,field.pose.orientation.x,field.pose.orientation.y,"
    "field.pose.orientation.z,field.pose.orientation.w"
)


def write_ros_csv(path, stamps_ns, pos_m, quat_xyzw, time_ns=None):
    lines = [ROS_HEADER]
    for i, (ns, p, q) in enumerate(zip(stamps_ns, pos_m, quat_xyzw)):
        t = ns + 1234 if time_ns is None else time_ns[i]
        lines.append(f"{t},{i},{ns},base," + ",".join(repr(float(v)) for v in (*p, *q)))
    path.write_text("\n".join(lines) + "\n")


def test_rostopic_csv_ns_and_metres(tmp_path):
    rng = np.random.default_rng(0)
    stamps = 1_702_000_000_000_000_000 + np.arange(20) * 10_000_000  # 100 Hz, ns since 1970
    pos_m = rng.normal(scale=0.1, size=(20, 3))
    quat = Rotation.random(20, random_state=1).as_quat()  # (x, y, z, w)
    f = tmp_path / "pose.csv"
    write_ros_csv(f, stamps, pos_m, quat)
    src = CsvPoses(f, max_gap_s=0.02)
    assert src.clock == "host" and len(src) == 20
    np.testing.assert_allclose(src.times, stamps / 1e9, rtol=0, atol=1e-6)
    np.testing.assert_allclose(src.positions, pos_m * 1000.0)
    np.testing.assert_allclose(src.orientations, quat[:, [3, 0, 1, 2]])
    # at the sample times the poses come back exactly; halfway they interpolate
    p, q = src.poses_at(stamps[[3, 7]] / 1e9)
    np.testing.assert_allclose(p, pos_m[[3, 7]] * 1000.0, atol=1e-6)
    mid = (stamps[4] + stamps[5]) / 2e9
    p, q = src.poses_at([mid])
    # epoch seconds in float64 resolve ~0.2 us: 0.01 mm is far below the Omni's 0.055 mm
    np.testing.assert_allclose(p[0], 500.0 * (pos_m[4] + pos_m[5]), atol=1e-2)
    ref = Slerp([0, 1], Rotation.from_quat(quat[4:6]))([0.5]).as_quat()[0]
    ref = ref[[3, 0, 1, 2]]
    assert min(np.abs(q[0] - ref).max(), np.abs(q[0] + ref).max()) < 1e-4


def test_rostopic_zero_stamp_falls_back_to_receive_time(tmp_path):
    f = tmp_path / "p.csv"
    write_ros_csv(f, [0, 0], [[0, 0, 0], [0.001, 0, 0]], [[0, 0, 0, 1]] * 2, time_ns=[5_000_000_000, 6_000_000_000])
    src = CsvPoses(f)
    np.testing.assert_allclose(src.times, [5.0, 6.0])
    assert src.clock == "device"  # small times: relative to the recording


def test_plain_csv_s_mm(tmp_path):
    f = tmp_path / "p.csv"
    f.write_text("t,x,y,z\n0.0,0,0,0\n1.0,10,20,-30\n2.0,10,20,-30\n")
    src = CsvPoses(f, max_gap_s=0.6)
    p, q = src.poses_at([0.25, 1.5, 2.4, 2.7, -0.7])
    assert q is None
    np.testing.assert_allclose(p[:3], [[2.5, 5, -7.5], [10, 20, -30], [10, 20, -30]])
    assert np.all(np.isnan(p[3:]))  # further than 0.6 s from any sample


def test_csv_errors(tmp_path):
    with pytest.raises(ValueError, match="does not exist"):
        CsvPoses(tmp_path / "nope.csv")
    bad = tmp_path / "bad.csv"
    bad.write_text("a,b,c\n1,2,3\n")
    with pytest.raises(ValueError, match="t,x,y,z"):
        CsvPoses(bad)
    bad.write_text("t,x,y,z\n0,1,2\n")
    with pytest.raises(ValueError, match="too few columns"):
        CsvPoses(bad)
    bad.write_text("t,x,y,z\n0,1,2,abc\n")
    with pytest.raises(ValueError, match="unparsable"):
        CsvPoses(bad)


def test_match_poses_against_np_interp_and_gaps():
    rng = np.random.default_rng(2)
    st = np.sort(rng.uniform(0, 10, 50))
    st = np.concatenate([st[st < 4], st[st > 6]])  # a 2 s hole in the pose stream
    sp = rng.normal(size=(len(st), 3)) * 100
    q = np.linspace(-1, 11, 300)
    m = match_poses(q, st[::-1], sp[::-1], max_gap_s=0.3)  # unsorted input is fine
    nearest = np.min(np.abs(q[:, None] - st[None, :]), axis=1)
    np.testing.assert_array_equal(m.valid, nearest <= 0.3)
    assert m.rejected == int((nearest > 0.3).sum()) > 0
    ref = np.stack([np.interp(q, st, sp[:, k]) for k in range(3)], axis=1)
    np.testing.assert_allclose(m.positions[m.valid], ref[m.valid], atol=1e-9)
    assert np.all(np.isnan(m.positions[~m.valid]))
    hole = (q > 4.3) & (q < 5.7)
    assert hole.any() and not m.valid[hole].any()


def test_slerp_matches_scipy():
    r = Rotation.random(2 * 40, random_state=3).as_quat()[:, [3, 0, 1, 2]]
    q0, q1 = r[:40], r[40:]
    w = np.linspace(0, 1, 40)
    out = slerp(q0, q1, w)
    for i in range(40):
        ref = Slerp([0, 1], Rotation.from_quat(np.stack([q0[i], q1[i]])[:, [1, 2, 3, 0]]))([w[i]]).as_quat()[0]
        ref = ref[[3, 0, 1, 2]]
        assert min(np.abs(out[i] - ref).max(), np.abs(out[i] + ref).max()) < 1e-6
    np.testing.assert_allclose(np.linalg.norm(out, axis=1), 1.0)


def test_match_poses_errors():
    with pytest.raises(ValueError, match="max_gap_s"):
        match_poses([0.0], [0.0], [[0, 0, 0]], max_gap_s=-1)
    with pytest.raises(ValueError, match="sample_positions"):
        match_poses([0.0], [0.0, 1.0], [[0, 0, 0]])
    with pytest.raises(ValueError, match="sample_orientations"):
        match_poses([0.0], [0.0], [[0, 0, 0]], [[1, 0, 0]])
    m = match_poses([1.0, 2.0], [], np.zeros((0, 3)))
    assert m.rejected == 2 and not m.valid.any()


def test_fixed_pose_and_specs(tmp_path):
    p, q = FixedPose((1, 2, 3)).poses_at(np.arange(4.0))
    np.testing.assert_array_equal(p, [[1, 2, 3]] * 4)
    assert q is None
    p, q = FixedPose((0, 0, 0), (1, 0, 0, 0)).poses_at([0.0])
    np.testing.assert_array_equal(q, [[1, 0, 0, 0]])
    with pytest.raises(ValueError, match="position"):
        FixedPose((1, 2))
    with pytest.raises(ValueError, match="orientation"):
        FixedPose((1, 2, 3), (2, 0, 0, 0))
    src = parse_pose_spec("fixed:1.5,-2,30")
    np.testing.assert_array_equal(src.poses_at([0.0])[0], [[1.5, -2, 30]])
    f = tmp_path / "p.csv"
    f.write_text("t,x,y,z\n0,0,0,0\n")
    assert isinstance(parse_pose_spec(f"csv:{f}"), CsvPoses)
    assert parse_pose_spec(f"sim:{f}").clock == "device"
    for bad, msg in [
        ("", "SPEC"),
        ("fixed:1,2", "three numbers"),
        ("csv:", "file path"),
        ("warp", "unknown"),
        ("sim", "device path"),
        (f"sim:{tmp_path}/none.csv", "no emulator pose file"),
    ]:
        with pytest.raises(ValueError, match=msg):
            parse_pose_spec(bad)
    with pytest.raises(RuntimeError, match="pyOpenHaptics"):
        parse_pose_spec("phantom")  # not installed here: a clear error, no import at module load
