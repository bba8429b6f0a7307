"""Importers (image folders, CSV, ROS 1 / ROS 2 bags) on files the tests write themselves."""

from __future__ import annotations

import csv

import cv2
import numpy as np
import pytest

from iclap_torch.cli import main as iclap_main
from iclap_torch.data import SensorSpec, load_dataset, segment_contacts
from iclap_torch.data.importers import ImportFormatError, import_csv, import_images, import_rosbag

ROWS, COLS = 5, 4


def _frames(rng, n, rows=ROWS, cols=COLS, top=4000):
    return rng.integers(0, top, (n, rows, cols)).astype(np.uint16)


# ---------------------------------------------------------------------------- images
def _write_images(root, rng):
    """mug: 2 exploration subfolders of 16-bit PNGs (+ baseline); key: a flat folder of NPY frames."""
    truth = {}
    for e in range(2):
        d = root / "mug" / f"run{e}"
        d.mkdir(parents=True)
        f = _frames(rng, 3 + e)
        for i, a in enumerate(f):
            assert cv2.imwrite(str(d / f"frame{i + 1}.png"), a)  # 16-bit PNG
        base = np.full((ROWS, COLS), 7, np.uint16)
        cv2.imwrite(str(d / "baseline.png"), base)
        (d / "notes.txt").write_text("operator: A")
        truth[("mug", e)] = f
    d = root / "key"
    d.mkdir()
    f = _frames(rng, 12)
    for i, a in enumerate(f):  # natural order: f2 before f10
        np.save(d / f"e{i // 6}_f{i % 6 + 1 if i % 6 < 5 else 10}.npy", a)
    truth["key"] = f
    return truth


def test_images_subfolders_flat_grouping_positions_and_report(tmp_path):
    rng = np.random.default_rng(0)
    src = tmp_path / "src"
    truth = _write_images(src, rng)
    # positions for the mug frames only
    pos_csv = tmp_path / "pos.csv"
    with open(pos_csv, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["file", "x", "y", "z", "t"])
        for e in range(2):
            for i in range(3 + e):
                w.writerow([f"mug/run{e}/frame{i + 1}.png", 10 * e + i, 2.0, -1.5, 0.5 * i])
    out = tmp_path / "ds"
    with pytest.raises(ImportFormatError, match=r"pos\.csv.*'file'.*key/"):
        import_images(src, out, pitch_mm=2.0, full_scale=4095, positions=pos_csv, group="prefix")
    assert not out.exists()  # nothing written on a refusal
    rep = import_images(src, out, pitch_mm=2.0, full_scale=4095, group="prefix", objects=["key"])
    ds = load_dataset(out)
    assert ds.sensor == SensorSpec("array 5x4", ROWS, COLS, (2.0, 2.0), 4095)
    key = ds.by_object()[ds.object_id("key")]
    assert [len(e) for e in key] == [6, 6]  # prefix e0_ / e1_
    # natural order f1..f5, f10 within each group
    order = [0, 1, 2, 3, 4, 5]
    np.testing.assert_array_equal(key[0].frames, truth["key"][order])
    np.testing.assert_array_equal(key[1].frames, truth["key"][[6 + i for i in order]])
    assert any("mug" in what and "not selected" in why for what, why in rep.skipped)
    assert "positions" in " ".join(rep.notes) and np.all(key[0].positions == 0)
    # append the mug with positions: same dataset, next object id
    rep2 = import_images(src, out, positions=pos_csv, objects=["mug"])
    ds = load_dataset(out)
    mug = ds.by_object()[ds.object_id("mug")]
    assert [len(e) for e in mug] == [3, 4] and rep2.written == [(2, 0), (2, 1)]
    for e in range(2):
        np.testing.assert_array_equal(mug[e].frames, truth[("mug", e)])
        np.testing.assert_array_equal(mug[e].baseline, np.full((ROWS, COLS), 7))
        np.testing.assert_allclose(mug[e].positions[:, 0], 10 * e + np.arange(3 + e))
        np.testing.assert_allclose(mug[e].timestamps, 0.5 * np.arange(3 + e))
    assert any("notes.txt" in what for what, _ in rep2.skipped)
    assert "sensor taken from the existing dataset" in rep2.summary()
    # appending the same images again gives new exploration indices, nothing overwritten
    import_images(src, out, objects=["mug"], positions=pos_csv)
    assert [e.index for e in load_dataset(out).by_object()[2]] == [0, 1, 2, 3]


def test_images_sensor_from_first_image_8bit_jpeg_and_count_grouping(tmp_path):
    rng = np.random.default_rng(1)
    d = tmp_path / "src" / "cup"
    d.mkdir(parents=True)
    f = rng.integers(0, 255, (6, 8, 3)).astype(np.uint8)
    for i, a in enumerate(f):
        cv2.imwrite(str(d / f"{i}.png" if i % 2 else d / f"{i}.jpg"), a, [cv2.IMWRITE_JPEG_QUALITY, 100])
    rep = import_images(tmp_path / "src", tmp_path / "ds", pitch_mm=(1.0, 1.5), group="count:4")
    ds = load_dataset(tmp_path / "ds")
    assert ds.sensor.shape == (8, 3) and ds.sensor.full_scale == 255 and ds.sensor.pitch_mm == (1.0, 1.5)
    assert [len(e) for e in ds.explorations] == [4, 2]
    png = ds.explorations[0].frames[1]
    np.testing.assert_array_equal(png, f[1])  # lossless PNG exact
    assert np.abs(ds.explorations[0].frames[0].astype(int) - f[0]).max() <= 8  # JPEG q100: close
    assert "first image" in rep.summary()


@pytest.mark.parametrize(
    "make, kwargs, match",
    [
        (
            lambda d: cv2.imwrite(
                str(d / "a.png"), np.dstack([np.zeros((5, 4)), np.ones((5, 4)), np.zeros((5, 4))]).astype(np.uint8)
            ),
            {},
            r"a\.png.*'channels'.*colour",
        ),
        (
            lambda d: (
                np.save(d / "a.npy", np.zeros((5, 4), np.uint16)),
                np.save(d / "b.npy", np.zeros((4, 5), np.uint16)),
            ),
            {},
            r"b\.npy.*'shape'",
        ),
        (
            lambda d: np.save(d / "a.npy", np.full((5, 4), 5000, np.uint16)),
            {"full_scale": 4095},
            r"a\.npy.*'counts'.*4095",
        ),
        (lambda d: np.save(d / "a.npy", np.full((5, 4), 0.5)), {}, r"a\.npy.*'array'.*whole counts"),
        (lambda d: np.save(d / "a.npy", np.zeros((2, 5, 4), np.uint16)), {}, r"a\.npy.*'array'.*2-D"),
        (lambda d: (d / "a.png").write_bytes(b"\x89PNG garbage"), {}, r"a\.png.*cannot decode"),
        (
            lambda d: np.save(d / "a.npy", np.zeros((5, 4), np.uint16)),
            {"sensor": "6x4@2"},
            r"a\.npy.*'shape'.*\(6, 4\)",
        ),
    ],
)
def test_images_refusals_name_file_and_field(tmp_path, make, kwargs, match):
    d = tmp_path / "src" / "obj"
    d.mkdir(parents=True)
    make(d)
    kwargs = {"pitch_mm": 2.0, **kwargs} if "sensor" not in kwargs else kwargs
    with pytest.raises(ImportFormatError, match=match):
        import_images(tmp_path / "src", tmp_path / "ds", **kwargs)
    assert not (tmp_path / "ds").exists()


def test_images_need_pitch_and_refuse_other_full_scale_on_append(tmp_path):
    d = tmp_path / "src" / "obj"
    d.mkdir(parents=True)
    np.save(d / "a.npy", np.zeros((5, 4), np.uint16))
    with pytest.raises(ValueError, match="pitch_mm"):
        import_images(tmp_path / "src", tmp_path / "ds")
    import_images(tmp_path / "src", tmp_path / "ds", sensor="5x4@2", full_scale=4095)
    with pytest.raises(ImportFormatError, match=r"dataset\.json.*'sensor\.full_scale'.*4095.*1023"):
        import_images(tmp_path / "src", tmp_path / "ds", sensor="5x4@2:1023")


# ---------------------------------------------------------------------------- csv
def _write_csv(path, rng, bad_line=None):
    header = (
        ["stamp", "obj", "trial"]
        + [f"t{i}" for i in range(ROWS * COLS)]
        + ["px", "py", "pz", "qw", "qx", "qy", "qz", "idle"]
    )
    truth = {}
    rows = []
    for obj in ("cup", "pen"):
        for trial in ("a", "b"):
            f = _frames(rng, 4)
            p = rng.normal(size=(4, 3))
            truth[(obj, trial)] = (f, p)
            rows.append([0.0, obj, trial] + [5] * (ROWS * COLS) + [0, 0, 0, 1, 0, 0, 0, 1])  # idle row
            for i in range(4):
                rows.append([0.2 * (i + 1), obj, trial] + f[i].ravel().tolist() + p[i].tolist() + [0, 0, 0, 2.0, 0])
    if bad_line is not None:
        rows[bad_line - 2][3 + 7] = "n/a"
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(header)
        w.writerows(rows)
    return truth


def test_csv_roundtrip_with_baseline_orientation_units(tmp_path):
    rng = np.random.default_rng(2)
    truth = _write_csv(tmp_path / "r.csv", rng)
    rep = import_csv(
        tmp_path / "r.csv",
        tmp_path / "ds",
        sensor="5x4@3.4",
        taxels="t0:t19",
        position_columns=("px", "py", "pz"),
        orientation_columns=("qw", "qx", "qy", "qz"),
        timestamp_column="stamp",
        object_column="obj",
        exploration_column="trial",
        baseline_column="idle",
        position_scale=1000.0,
    )
    ds = load_dataset(tmp_path / "ds")
    assert len(ds.explorations) == 4 and rep.num_readings == 16 and not rep.skipped
    for (obj, trial), (f, p) in truth.items():
        e = ds.by_object()[ds.object_id(obj)]["ab".index(trial)]
        np.testing.assert_array_equal(e.frames, f)
        np.testing.assert_allclose(e.positions, 1000 * p)
        np.testing.assert_array_equal(e.baseline, np.full((ROWS, COLS), 5))
        np.testing.assert_allclose(e.orientations, np.tile([0, 0, 0, 1], (4, 1)))  # (0, 0, 0, 2) normalised
        np.testing.assert_allclose(e.timestamps, 0.2 * np.arange(1, 5))


def test_csv_glob_taxels_are_natural_order(tmp_path):
    # columns written in a scrambled order; the glob sorts t2 before t10
    n = ROWS * COLS
    cols = [f"t{i}" for i in np.random.default_rng(3).permutation(n)]
    frame = np.arange(n)
    with open(tmp_path / "g.csv", "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["x", "y", "z"] + cols)
        w.writerow([0, 0, 0] + [int(c[1:]) for c in cols])
    import_csv(tmp_path / "g.csv", tmp_path / "ds", rows=ROWS, cols=COLS, pitch_mm=1.0, object_name="o")
    np.testing.assert_array_equal(load_dataset(tmp_path / "ds").explorations[0].frames[0], frame.reshape(ROWS, COLS))


def test_csv_refusals_and_skip_bad_rows(tmp_path):
    rng = np.random.default_rng(4)
    _write_csv(tmp_path / "r.csv", rng, bad_line=4)
    kw = dict(
        sensor="5x4@3.4",
        taxels="t[0-9]*",
        position_columns=("px", "py", "pz"),
        object_column="obj",
        exploration_column="trial",
    )
    with pytest.raises(ImportFormatError, match=r"r\.csv: line 4: column 't7': 'n/a' is not a number"):
        import_csv(tmp_path / "r.csv", tmp_path / "ds", **kw)
    assert not (tmp_path / "ds").exists()
    rep = import_csv(tmp_path / "r.csv", tmp_path / "ds", skip_bad_rows=True, **kw)
    assert rep.skipped == [(f"{tmp_path / 'r.csv'} line 4", "column 't7': 'n/a' is not a number")]
    assert rep.num_readings == 4 * 5 - 1  # idle rows are readings here (no baseline column)
    with pytest.raises(ImportFormatError, match=r"column 'pz_' \(position\) is not in the header"):
        import_csv(tmp_path / "r.csv", None, **{**kw, "position_columns": ("px", "py", "pz_")})
    with pytest.raises(ImportFormatError, match=r"20 columns match 't\[0-9\]\*', the sensor has 6 x 4 = 24 taxels"):
        import_csv(tmp_path / "r.csv", None, **{**kw, "sensor": "6x4@1"})
    with pytest.raises(ImportFormatError, match=r"line 2: column 't0': 5000 is not a count in 0\.\.4095"):
        p = tmp_path / "big.csv"
        p.write_text("x,y,z," + ",".join(f"t{i}" for i in range(20)) + "\n0,0,0," + ",".join(["5000"] * 20) + "\n")
        import_csv(p, None, sensor="5x4@1", object_name="o")


def test_cli_import_csv_and_error_exit(tmp_path, capsys):
    rng = np.random.default_rng(5)
    _write_csv(tmp_path / "r.csv", rng)
    args = [
        "import",
        "csv",
        str(tmp_path / "r.csv"),
        "--out",
        str(tmp_path / "ds"),
        "--sensor",
        "5x4@3.4",
        "--taxels",
        "t[0-9]*",
        "--position",
        "px,py,pz",
        "--object-column",
        "obj",
        "--exploration-column",
        "trial",
        "--baseline-column",
        "idle",
        "--timestamp",
        "stamp",
    ]
    assert iclap_main(args) == 0
    out = capsys.readouterr().out
    assert (
        "read 4 exploration(s), 16 readings of 2 object(s)" in out
        and "skipped nothing" in out
        and "wrote 4 exploration(s)" in out
    )
    assert iclap_main(args[:-2] + ["--timestamp", "nope"]) == 2
    err = capsys.readouterr().err
    assert "r.csv: column 'nope' (timestamp) is not in the header" in err
    assert len(load_dataset(tmp_path / "ds").explorations) == 4  # the failed run added nothing


# ---------------------------------------------------------------------------- ROS bags
def _stream(rng, n_touches=6, rows=ROWS, cols=COLS):
    """5 idle frames, then touches of 3 rising/falling frames separated by 2 idle frames, at 5 frames/s."""
    idle = lambda: rng.integers(8, 12, (rows, cols))  # noqa: E731
    frames = [idle() for _ in range(5)]
    for _ in range(n_touches):
        peak = rng.integers(200, 3000, (rows, cols))
        frames += [idle() + peak // 3, idle() + peak, idle() + peak // 2, idle(), idle()]
    frames = np.stack(frames).astype(np.uint16)
    times = 100.0 + 0.2 * np.arange(len(frames))
    return frames, times


def _pose_at(t):
    """Pad pose in the 'base' frame, metres: a straight line."""
    s = t - 100.0
    return np.stack([0.01 * s, 0.02 * s, 0.05 + 0 * s], -1)


def _expected(frames, times, world_of):
    base = np.clip(np.rint(frames[:5].mean(0)), 0, 65535)
    rest, rt = frames[5:], times[5:]
    idx = segment_contacts(rest, base)
    return rest[idx], 1000 * world_of(_pose_at(rt[idx])), base


def _stamp(ts, t):
    sec = int(np.floor(t))
    return ts.types["builtin_interfaces/msg/Time"](sec=sec, nanosec=int(round((t - sec) * 1e9)))


def test_rosbag2_multiarray_with_tf_chain(tmp_path):
    from rosbags.rosbag2 import Writer
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS2_HUMBLE)
    T = ts.types
    rng = np.random.default_rng(6)
    frames, times = _stream(rng)
    bag = tmp_path / "bag2"
    with Writer(bag, version=8) as w:
        ct = w.add_connection("/tactile", "std_msgs/msg/UInt16MultiArray", typestore=ts)
        ctf = w.add_connection("/tf", "tf2_msgs/msg/TFMessage", typestore=ts)
        cst = w.add_connection("/tf_static", "tf2_msgs/msg/TFMessage", typestore=ts)
        layout = T["std_msgs/msg/MultiArrayLayout"](
            dim=[
                T["std_msgs/msg/MultiArrayDimension"](label="rows", size=ROWS, stride=ROWS * COLS),
                T["std_msgs/msg/MultiArrayDimension"](label="cols", size=COLS, stride=COLS),
            ],
            data_offset=0,
        )

        def tfm(parent, child, t, xyz, q):
            tr = T["geometry_msgs/msg/Transform"](
                translation=T["geometry_msgs/msg/Vector3"](x=xyz[0], y=xyz[1], z=xyz[2]),
                rotation=T["geometry_msgs/msg/Quaternion"](x=q[1], y=q[2], z=q[3], w=q[0]),
            )
            hdr = T["std_msgs/msg/Header"](stamp=_stamp(ts, t), frame_id=parent)
            return T["tf2_msgs/msg/TFMessage"](
                transforms=[T["geometry_msgs/msg/TransformStamped"](header=hdr, child_frame_id=child, transform=tr)]
            )

        # world -> base: 0.1 m along x, turned 90 degrees about z (static)
        c, s = np.cos(np.pi / 4), np.sin(np.pi / 4)
        w.write(
            cst,
            int(99e9),
            ts.serialize_cdr(tfm("world", "base", 99.0, (0.1, 0.0, 0.0), (c, 0, 0, s)), "tf2_msgs/msg/TFMessage"),
        )
        pose_t = np.arange(99.5, times[-1] + 0.5, 0.01)
        for t in pose_t:
            if 101.9 < t < 103.1:  # a hole in the pose stream: readings there are rejected
                continue
            w.write(
                ctf,
                int(t * 1e9),
                ts.serialize_cdr(tfm("base", "pad", t, _pose_at(t), (1, 0, 0, 0)), "tf2_msgs/msg/TFMessage"),
            )
        for f, t in zip(frames, times):
            msg = T["std_msgs/msg/UInt16MultiArray"](layout=layout, data=f.ravel().astype(np.uint16))
            w.write(ct, int(t * 1e9), ts.serialize_cdr(msg, "std_msgs/msg/UInt16MultiArray"))
    rep = import_rosbag(
        bag,
        tmp_path / "ds",
        object_name="cup",
        tactile_topic="/tactile",
        tf_parent="world",
        tf_child="pad",
        pitch_mm=3.4,
        full_scale=4095,
    )
    e = load_dataset(tmp_path / "ds").explorations[0]

    def world_of(p):  # Rz(90) p + (0.1, 0, 0)
        return np.stack([0.1 - p[:, 1], p[:, 0], p[:, 2]], -1)

    want_f, want_p, base = _expected(frames, times, world_of)
    rt = times[5:][segment_contacts(frames[5:], base)]
    keep = ~((rt > 101.9 - 0.1) & (rt < 103.1 + 0.1))  # no pose sample within 0.1 s
    assert keep.sum() < len(keep)
    np.testing.assert_array_equal(e.frames, want_f[keep])
    np.testing.assert_allclose(e.positions, want_p[keep], atol=1e-6)
    np.testing.assert_array_equal(e.baseline, base)
    np.testing.assert_allclose(e.orientations, np.tile([c, 0, 0, s], (keep.sum(), 1)), atol=1e-9)
    assert any("without" in why or "no pose" in why for _, why in rep.skipped)
    assert f"{int((~keep).sum())} contact reading(s) with no pose sample within 0.1 s" in rep.summary()


def test_rosbag1_image_mono16_with_posestamped(tmp_path):
    from rosbags.rosbag1 import Writer
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS1_NOETIC)
    T = ts.types
    rng = np.random.default_rng(7)
    frames, times = _stream(rng, rows=7, cols=3)
    bag = tmp_path / "run.bag"
    with Writer(bag) as w:
        ci = w.add_connection("/wts/image", "sensor_msgs/msg/Image", typestore=ts)
        cp = w.add_connection("/pad_pose", "geometry_msgs/msg/PoseStamped", typestore=ts)
        for t in np.arange(99.9, times[-1] + 0.2, 0.02):
            p = _pose_at(t)
            hdr = T["std_msgs/msg/Header"](seq=0, stamp=_stamp(ts, t), frame_id="world")
            pose = T["geometry_msgs/msg/Pose"](
                position=T["geometry_msgs/msg/Point"](x=p[0], y=p[1], z=p[2]),
                orientation=T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0),
            )
            w.write(
                cp,
                int(t * 1e9),
                ts.serialize_ros1(
                    T["geometry_msgs/msg/PoseStamped"](header=hdr, pose=pose), "geometry_msgs/msg/PoseStamped"
                ),
            )
        for f, t in zip(frames, times):
            hdr = T["std_msgs/msg/Header"](seq=0, stamp=_stamp(ts, t), frame_id="pad")
            data = np.frombuffer(f.astype(">u2").tobytes(), np.uint8)  # big-endian mono16
            img = T["sensor_msgs/msg/Image"](
                header=hdr, height=7, width=3, encoding="mono16", is_bigendian=1, step=6, data=data
            )
            w.write(
                ci, int((t + 0.05) * 1e9), ts.serialize_ros1(img, "sensor_msgs/msg/Image")
            )  # received late: header time is used
    import_rosbag(
        bag, tmp_path / "ds", object_name="pen", tactile_topic="/wts/image", pose_topic="/pad_pose", sensor="7x3@2.0"
    )
    e = load_dataset(tmp_path / "ds").explorations[0]
    want_f, want_p, base = _expected(frames, times, lambda p: p)
    assert len(e) == 6
    np.testing.assert_array_equal(e.frames, want_f)
    np.testing.assert_allclose(e.positions, want_p, atol=1e-6)
    # bag receive times instead of header stamps shift the poses by 0.05 s * (10, 20) mm/s
    import_rosbag(
        bag, tmp_path / "ds", object_name="pen", tactile_topic="/wts/image", pose_topic="/pad_pose", time_source="bag"
    )
    e2 = load_dataset(tmp_path / "ds").by_object()[1][1]
    np.testing.assert_allclose(e2.positions - e.positions, np.tile([0.5, 1.0, 0.0], (6, 1)), atol=1e-6)


def test_rosbag_refusals(tmp_path):
    from rosbags.rosbag2 import Writer
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS2_HUMBLE)
    T = ts.types
    bag = tmp_path / "b"
    with Writer(bag, version=8) as w:
        c = w.add_connection("/tactile", "std_msgs/msg/Float32MultiArray", typestore=ts)
        layout = T["std_msgs/msg/MultiArrayLayout"](dim=[], data_offset=0)
        for i in range(8):
            w.write(
                c,
                int((1 + i) * 1e8),
                ts.serialize_cdr(
                    T["std_msgs/msg/Float32MultiArray"](
                        layout=layout, data=np.full(20, 10.0 if i != 6 else 10.5, np.float32)
                    ),
                    "std_msgs/msg/Float32MultiArray",
                ),
            )
        cs = w.add_connection("/str", "std_msgs/msg/String", typestore=ts)
        w.write(cs, 1, ts.serialize_cdr(T["std_msgs/msg/String"](data="x"), "std_msgs/msg/String"))
    kw = dict(object_name="o", pose_topic="/pose", sensor="5x4@1")
    with pytest.raises(
        ImportFormatError, match=r"topic '/nope' \(std_msgs/\*MultiArray or sensor_msgs/Image\) is not in the bag"
    ):
        import_rosbag(bag, None, tactile_topic="/nope", **kw)
    with pytest.raises(ImportFormatError, match=r"topic '/str' has type std_msgs/msg/String"):
        import_rosbag(bag, None, tactile_topic="/str", **kw)
    with pytest.raises(ImportFormatError, match=r"message 6: field 'data' holds values that are not whole counts"):
        import_rosbag(bag, None, tactile_topic="/tactile", **kw)
    with pytest.raises(ImportFormatError, match=r"field 'layout\.dim' has 0 dimensions"):
        import_rosbag(bag, None, tactile_topic="/tactile", object_name="o", pose_topic="/pose")
    with pytest.raises(ImportFormatError, match=r"nothere: no such bag"):
        import_rosbag(tmp_path / "nothere", None, tactile_topic="/tactile", **kw)
    (tmp_path / "junk.bag").write_bytes(b"#ROSBAG V2.0\ngarbage")
    with pytest.raises(ImportFormatError, match=r"junk\.bag: cannot open as a ROS bag"):
        import_rosbag(tmp_path / "junk.bag", None, tactile_topic="/tactile", **kw)


# ---------------------------------------------------------------------------- audit cases
def test_csv_refuses_a_column_name_twice_and_names_a_bad_baseline_cell(tmp_path):
    (tmp_path / "dup.csv").write_text("x,y,z,t0,t1,t2,t2\n0,0,0,10,11,12,13\n")
    with pytest.raises(ImportFormatError, match=r"dup\.csv: line 1: column name\(s\) \['t2'\] appear more than once"):
        import_csv(tmp_path / "dup.csv", None, sensor="2x2@1", object_name="a")  # used to read 10, 11, 12, 12
    (tmp_path / "bl.csv").write_text("x,y,z,t0,t1,t2,t3,base\n0,0,0,1,2,3,4,\n")
    with pytest.raises(
        ImportFormatError, match=r"bl\.csv: line 2: column 'base' \(baseline\): expected 0 or 1, got ''"
    ):
        import_csv(tmp_path / "bl.csv", None, sensor="2x2@1", object_name="a", baseline_column="base")


def test_pose_and_position_csvs_with_a_byte_order_mark(tmp_path):
    """Spreadsheets' "CSV UTF-8" starts with a BOM; the readings CSV took it, the pose and position files now too."""
    from iclap_torch.sensors.poses import CsvPoses

    (tmp_path / "p.csv").write_text("t,x,y,z\n0,1,2,3\n0.2,1,2,4\n", encoding="utf-8-sig")
    poses = CsvPoses(tmp_path / "p.csv", clock="device")
    np.testing.assert_allclose(poses.poses_at(np.array([0.1]))[0], [[1, 2, 3.5]])  # halfway, s
    d = tmp_path / "src" / "cup"
    d.mkdir(parents=True)
    for i in range(2):
        np.save(d / f"f{i}.npy", np.full((ROWS, COLS), 100 + i, np.uint16))
    (tmp_path / "pos.csv").write_text("file,x,y,z\ncup/f0.npy,1,2,3\ncup/f1.npy,4,5,6\n", encoding="utf-8-sig")
    rep = import_images(tmp_path / "src", None, sensor=f"{ROWS}x{COLS}@2", positions=tmp_path / "pos.csv")
    np.testing.assert_array_equal(rep.explorations[0].exploration.positions, [[1, 2, 3], [4, 5, 6]])


def test_an_import_with_another_pitch_than_its_dataset_is_refused(tmp_path):
    d = tmp_path / "src" / "obj"
    d.mkdir(parents=True)
    np.save(d / "a.npy", np.zeros((ROWS, COLS), np.uint16))
    import_images(tmp_path / "src", tmp_path / "ds", sensor=f"{ROWS}x{COLS}@2")
    for kw in ({"sensor": f"{ROWS}x{COLS}@4.7"}, {"pitch_mm": 4.7}):  # used to be stored silently as 2 mm
        with pytest.raises(ImportFormatError, match=r"'sensor\.pitch_mm': the dataset says \[2\.0, 2\.0\] mm.*4\.7"):
            import_images(tmp_path / "src", tmp_path / "ds", **kw)
    import_images(tmp_path / "src", tmp_path / "ds", pitch_mm=2.0)  # the dataset's own pitch is fine
    assert len(load_dataset(tmp_path / "ds").explorations) == 2


def _bag_with_orientations(path, w_of, rows=7, cols=3):
    from rosbags.rosbag1 import Writer
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS1_NOETIC)
    T = ts.types
    frames, times = _stream(np.random.default_rng(7), n_touches=4, rows=rows, cols=cols)
    with Writer(path) as w:
        ci = w.add_connection("/wts/image", "sensor_msgs/msg/Image", typestore=ts)
        cp = w.add_connection("/pad_pose", "geometry_msgs/msg/PoseStamped", typestore=ts)
        for n, t in enumerate(np.arange(99.9, times[-1] + 0.2, 0.02)):
            p = _pose_at(t)
            hdr = T["std_msgs/msg/Header"](seq=0, stamp=_stamp(ts, t), frame_id="world")
            pose = T["geometry_msgs/msg/Pose"](
                position=T["geometry_msgs/msg/Point"](x=p[0], y=p[1], z=p[2]),
                orientation=T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=w_of(n)),
            )
            msg = T["geometry_msgs/msg/PoseStamped"](header=hdr, pose=pose)
            w.write(cp, int(t * 1e9), ts.serialize_ros1(msg, "geometry_msgs/msg/PoseStamped"))
        for f, t in zip(frames, times):
            hdr = T["std_msgs/msg/Header"](seq=0, stamp=_stamp(ts, t), frame_id="pad")
            data = np.frombuffer(f.astype("<u2").tobytes(), np.uint8)
            img = T["sensor_msgs/msg/Image"](
                header=hdr, height=rows, width=cols, encoding="mono16", is_bigendian=0, step=2 * cols, data=data
            )
            w.write(ci, int(t * 1e9), ts.serialize_ros1(img, "sensor_msgs/msg/Image"))
    return frames, times


def test_rosbag_position_only_posestamped_imports_positions_without_orientations(tmp_path):
    """A position-only publisher leaves orientation (0, 0, 0, 0): slerp made every pose NaN and the import failed."""
    frames, times = _bag_with_orientations(tmp_path / "zero.bag", lambda n: 0.0)
    kw = dict(object_name="pen", tactile_topic="/wts/image", pose_topic="/pad_pose", sensor="7x3@2.0")
    rep = import_rosbag(tmp_path / "zero.bag", None, **kw)
    e = rep.explorations[0].exploration
    want_f, want_p, _ = _expected(frames, times, lambda p: p)
    np.testing.assert_array_equal(e.frames, want_f)
    np.testing.assert_allclose(e.positions, want_p, atol=1e-6)
    assert e.orientations is None
    assert any("zero quaternion" in why for _, why in rep.skipped)
    _bag_with_orientations(tmp_path / "some.bag", lambda n: 0.0 if n == 3 else 1.0)
    with pytest.raises(ImportFormatError, match=r"some\.bag: topic '/pad_pose': message 3 has the zero quaternion"):
        import_rosbag(tmp_path / "some.bag", None, **kw)


def test_match_poses_refuses_a_zero_quaternion_sample():
    from iclap_torch.sensors.poses import match_poses

    q = np.array([[1.0, 0, 0, 0], [0.0, 0, 0, 0]])
    with pytest.raises(ValueError, match=r"sample_orientations: sample 1 is \[0\.0, 0\.0, 0\.0, 0\.0\]"):
        match_poses([0.5], [0.0, 1.0], np.zeros((2, 3)), q)
    m = match_poses([0.5], [0.0, 1.0], np.zeros((2, 3)), [[2.0, 0, 0, 0], [0.0, 0, 0, 3.0]], max_gap_s=1.0)
    np.testing.assert_allclose(m.orientations, [[np.sqrt(0.5), 0, 0, np.sqrt(0.5)]])
