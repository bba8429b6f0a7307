"""Fuzzed importers and recognizer files: hostile input raises the library's error class naming the file.

Same settings as tests/test_fuzz_loaders.py (derandomized, no deadline,
``ICLAP_FUZZ_EXAMPLES`` per test, 30 by default in CI); the full run is
``ICLAP_FUZZ_EXAMPLES=2000 python -m pytest -m slow tests/test_fuzz_importers.py``.
"""

from __future__ import annotations

import csv
import io
import tempfile
import tracemalloc
import warnings
import zipfile
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from test_fuzz_loaders import FUZZ, MEMORY_LIMIT

from iclap_torch.data.importers import ImportFormatError, import_csv, import_images, import_rosbag

pytestmark = pytest.mark.slow

ROWS, COLS = 5, 4


class _Bounded:
    """tracemalloc peak of the block stays under MEMORY_LIMIT."""

    def __enter__(self):
        tracemalloc.start()
        return self

    def __exit__(self, *exc):
        peak = tracemalloc.get_traced_memory()[1]
        tracemalloc.stop()
        assert peak < MEMORY_LIMIT, f"allocated {peak / 2**20:.0f} MiB"


def _expect_import_error(call, names):
    with _Bounded(), warnings.catch_warnings():
        warnings.simplefilter("ignore")
        try:
            return call()
        except ImportFormatError as exc:
            assert any(n in str(exc) for n in names), str(exc)
            return None


def _flip(raw: bytes, cut, flips, junk=b"") -> bytes:
    b = bytearray(raw)
    if cut is not None:
        b = b[: cut % (len(b) + 1)]
    b += junk
    for pos, bit in flips:
        if b:
            b[pos % len(b)] ^= 1 << bit
    return bytes(b)


flips = st.lists(st.tuples(st.integers(0, 1 << 20), st.integers(0, 7)), max_size=6)
cuts = st.one_of(st.none(), st.integers(0, 1 << 20))


# ---------------------------------------------------------------- CSV


@pytest.fixture(scope="module")
def good_csv() -> bytes:
    rng = np.random.default_rng(0)
    buf = io.StringIO()
    w = csv.writer(buf)
    w.writerow(["stamp", "obj", "trial"] + [f"t{i}" for i in range(ROWS * COLS)] + ["px", "py", "pz"])
    for obj in ("cup", "pen"):
        for i in range(4):
            w.writerow(
                [0.2 * i, obj, "a"] + rng.integers(0, 4000, ROWS * COLS).tolist() + rng.normal(size=3).round(4).tolist()
            )
    return buf.getvalue().encode()


CSV_KW = dict(
    sensor="5x4@3.4",
    taxels="t0:t19",
    position_columns=("px", "py", "pz"),
    timestamp_column="stamp",
    object_column="obj",
    exploration_column="trial",
)


@FUZZ
@given(cut=cuts, flips=flips, junk=st.binary(max_size=30))
def test_fuzz_import_csv_bytes(good_csv, cut, flips, junk):
    with tempfile.TemporaryDirectory() as d:
        p = Path(d) / "r.csv"
        p.write_bytes(_flip(good_csv, cut, flips, junk))
        _expect_import_error(lambda: import_csv(p, Path(d) / "ds", **CSV_KW), (p.name,))


def test_import_csv_not_utf8_names_the_file(good_csv, tmp_path):
    p = tmp_path / "latin1.csv"
    p.write_bytes(good_csv.replace(b"cup", "caf\u00e9".encode("latin-1")))
    with pytest.raises(ImportFormatError, match=r"latin1\.csv.*not UTF-8"):
        import_csv(p, None, **CSV_KW)


def test_import_csv_utf8_bom_header(good_csv, tmp_path):
    """A leading BOM (as Excel writes) is not part of the first column name."""
    p = tmp_path / "bom.csv"
    p.write_bytes(b"\xef\xbb\xbf" + good_csv)
    report = import_csv(p, None, **CSV_KW)
    assert report.num_readings == 8 and sorted(e.object_name for e in report.explorations) == ["cup", "pen"]


cells = st.one_of(
    st.text(max_size=8), st.sampled_from(["nan", "inf", "-1", "1e300", "65536", "", "4.5", "0x10", "  3 "])
)


@FUZZ
@given(data=st.data())
def test_fuzz_import_csv_cells(good_csv, data):
    rows = list(csv.reader(io.StringIO(good_csv.decode())))
    for _ in range(data.draw(st.integers(1, 4))):
        r = data.draw(st.integers(0, len(rows) - 1))
        c = data.draw(st.integers(0, len(rows[r]) - 1))
        rows[r][c] = data.draw(cells)
    buf = io.StringIO()
    csv.writer(buf).writerows(rows)
    with tempfile.TemporaryDirectory() as d:
        p = Path(d) / "r.csv"
        p.write_text(buf.getvalue())
        _expect_import_error(lambda: import_csv(p, Path(d) / "ds", **CSV_KW), (p.name,))


# ---------------------------------------------------------------- image folders


@FUZZ
@given(kind=st.sampled_from(["png", "npy"]), which=st.integers(0, 3), cut=cuts, flips=flips)
def test_fuzz_import_images_bytes(kind, which, cut, flips):
    import cv2

    rng = np.random.default_rng(1)
    with tempfile.TemporaryDirectory() as d:
        src = Path(d) / "src" / "mug" / "run0"
        src.mkdir(parents=True)
        files = []
        for i in range(4):
            f = rng.integers(0, 4000, (ROWS, COLS)).astype(np.uint16)
            path = src / f"frame{i + 1}.{kind}"
            if kind == "png":
                assert cv2.imwrite(str(path), f)
            else:
                np.save(path, f)
            files.append(path)
        target = files[which]
        target.write_bytes(_flip(target.read_bytes(), cut, flips))
        _expect_import_error(
            lambda: import_images(Path(d) / "src", Path(d) / "ds", pitch_mm=2.0, full_scale=4095), (target.name, "src")
        )


def test_import_images_huge_npy_header_does_not_allocate():
    from numpy.lib import format as npformat

    with tempfile.TemporaryDirectory() as d:
        src = Path(d) / "src" / "mug"
        src.mkdir(parents=True)
        np.save(src / "frame1.npy", np.zeros((ROWS, COLS), np.uint16))
        buf = io.BytesIO()
        npformat.write_array_header_1_0(buf, {"descr": "<u2", "fortran_order": False, "shape": (200_000, 100_000)})
        (src / "frame2.npy").write_bytes(buf.getvalue() + b"\0" * 64)
        assert (
            _expect_import_error(
                lambda: import_images(Path(d) / "src", Path(d) / "ds", pitch_mm=2.0, full_scale=4095), ("frame2.npy",)
            )
            is None
        )


# ---------------------------------------------------------------- ROS 1 bags


@pytest.fixture(scope="module")
def good_bag(tmp_path_factory) -> bytes:
    from rosbags.rosbag1 import Writer
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS1_NOETIC)
    T = ts.types
    rng = np.random.default_rng(7)
    bag = tmp_path_factory.mktemp("bag") / "run.bag"

    def stamp(t):
        sec = int(np.floor(t))
        return T["builtin_interfaces/msg/Time"](sec=sec, nanosec=int(round((t - sec) * 1e9)))

    with Writer(bag) as w:
        ci = w.add_connection("/wts/image", "sensor_msgs/msg/Image", typestore=ts)
        cp = w.add_connection("/pad_pose", "geometry_msgs/msg/PoseStamped", typestore=ts)
        for t in np.arange(100.0, 103.0, 0.05):
            hdr = T["std_msgs/msg/Header"](seq=0, stamp=stamp(t), frame_id="world")
            pose = T["geometry_msgs/msg/Pose"](
                position=T["geometry_msgs/msg/Point"](x=0.01 * t, y=0.0, z=0.0),
                orientation=T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0),
            )
            w.write(
                cp,
                int(t * 1e9),
                ts.serialize_ros1(
                    T["geometry_msgs/msg/PoseStamped"](header=hdr, pose=pose), "geometry_msgs/msg/PoseStamped"
                ),
            )
        for k, t in enumerate(np.arange(100.0, 103.0, 0.2)):
            f = rng.integers(8, 12, (ROWS, COLS)) + (1000 if k >= 5 and k % 3 == 1 else 0)
            hdr = T["std_msgs/msg/Header"](seq=0, stamp=stamp(t), frame_id="pad")
            img = T["sensor_msgs/msg/Image"](
                header=hdr,
                height=ROWS,
                width=COLS,
                encoding="mono16",
                is_bigendian=0,
                step=2 * COLS,
                data=np.frombuffer(f.astype("<u2").tobytes(), np.uint8),
            )
            w.write(ci, int(t * 1e9), ts.serialize_ros1(img, "sensor_msgs/msg/Image"))
    return bag.read_bytes()


@FUZZ
@given(cut=cuts, flips=flips)
def test_fuzz_import_rosbag1_bytes(good_bag, cut, flips):
    with tempfile.TemporaryDirectory() as d:
        p = Path(d) / "run.bag"
        p.write_bytes(_flip(good_bag, cut, flips))
        _expect_import_error(
            lambda: import_rosbag(
                p,
                Path(d) / "ds",
                object_name="pen",
                tactile_topic="/wts/image",
                pose_topic="/pad_pose",
                sensor="5x4@2.0",
            ),
            (p.name,),
        )


# ---------------------------------------------------------------- recognizer files


@pytest.fixture(scope="module")
def good_model(tmp_path_factory) -> bytes:
    from iclap_torch.recognizers import BoWRecognizer
    from iclap_torch.sim import simulate_dataset

    ds = simulate_dataset("paper20", explorations=2, seed=0, object_ids=[1, 2])
    rec = BoWRecognizer(descriptor="hu", k=4).fit(ds.explorations)
    return rec.save(tmp_path_factory.mktemp("model") / "bow.npz").read_bytes()


def _expect_recognizer_error(path: Path):
    from iclap_torch.recognizers import load_recognizer
    from iclap_torch.recognizers.base import RecognizerFileError

    with _Bounded():
        try:
            return load_recognizer(path)
        except RecognizerFileError as exc:
            assert str(path) in str(exc), str(exc)
            return None


@FUZZ
@given(cut=cuts, flips=flips)
def test_fuzz_load_recognizer_bytes(good_model, cut, flips):
    with tempfile.TemporaryDirectory() as d:
        p = Path(d) / "m.npz"
        p.write_bytes(_flip(good_model, cut, flips))
        _expect_recognizer_error(p)


@FUZZ
@given(data=st.data())
def test_fuzz_load_recognizer_metadata(good_model, data):
    import json

    from test_fuzz_loaders import mutated_index

    with zipfile.ZipFile(io.BytesIO(good_model)) as zf:
        members = {n: zf.read(n) for n in zf.namelist()}
    meta_npy = io.BytesIO(members["__meta__.npy"])
    meta = json.loads(np.load(meta_npy).tobytes().decode())
    bad = data.draw(mutated_index(meta))
    buf = io.BytesIO()
    np.save(buf, np.frombuffer(json.dumps(bad).encode(), dtype=np.uint8))
    members["__meta__.npy"] = buf.getvalue()
    with tempfile.TemporaryDirectory() as d:
        p = Path(d) / "m.npz"
        with zipfile.ZipFile(p, "w") as zf:
            for n, b in members.items():
                zf.writestr(n, b)
        _expect_recognizer_error(p)
