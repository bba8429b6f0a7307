"""Input validation of the data layer: every bad argument raises a TypeError/ValueError naming it,
before anything is written (the folder on disk is unchanged), and no value is silently changed."""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest

from iclap_torch.data import (
    DatasetFormatError,
    Exploration,
    ObjectInfo,
    SensorSpec,
    TactileDataset,
    load_dataset,
    save_dataset,
)
from iclap_torch.data.importers import import_csv
from iclap_torch.data.io import append_exploration, save_exploration

ROWS, COLS = 14, 6


def _frames(T=4, seed=0, top=4096):
    return np.random.default_rng(seed).integers(0, top, (T, ROWS, COLS)).astype(np.uint16)


def _exploration(T=4, seed=0, **kw):
    args = dict(object_id=1, index=0, frames=_frames(T, seed), positions=np.zeros((T, 3)))
    args.update(kw)
    return Exploration(**args)


def _snapshot(root):
    """{file name: bytes} of a dataset folder (the lock file's holder text aside)."""
    return {p.name: p.read_bytes() for p in sorted(root.iterdir()) if p.name != ".iclap.lock"}


@pytest.fixture
def saved(tmp_path):
    """A dataset folder with one object ("mug") and one exploration, WTS sensor (full scale 4095)."""
    root = tmp_path / "ds"
    assert append_exploration(root, _exploration(seed=1), "mug") == (1, 0)
    return root


def _assert_unchanged(root, before):
    assert _snapshot(root) == before
    ds = load_dataset(root)  # still loads, nothing added
    assert [o.name for o in ds.objects] == ["mug"] and len(ds.explorations) == 1


# ---------------------------------------------------------------------------- 1. append_exploration


@pytest.mark.parametrize("bad", [5, ["x"], None, b"mug"])
def test_append_refuses_an_object_name_that_is_no_string(tmp_path, saved, bad):
    before = _snapshot(saved)
    with pytest.raises(TypeError, match="^object_name: expected a non-empty string"):
        append_exploration(saved, _exploration(), bad)
    _assert_unchanged(saved, before)
    fresh = tmp_path / "new"
    with pytest.raises(TypeError, match="^object_name"):
        append_exploration(fresh, _exploration(), bad)
    assert not fresh.exists()  # not even the folder (or its lock file) is created


def test_append_refuses_an_empty_object_name(saved):
    before = _snapshot(saved)
    with pytest.raises(ValueError, match="^object_name: must be a non-empty string"):
        append_exploration(saved, _exploration(), "")
    _assert_unchanged(saved, before)


def test_import_csv_refuses_an_object_name_that_is_no_string(tmp_path, saved):
    src = tmp_path / "r.csv"
    with open(src, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["x", "y", "z"] + [f"t{i}" for i in range(ROWS * COLS)])
        w.writerow([1.0, 2.0, 3.0] + list(range(ROWS * COLS)))
    before = _snapshot(saved)
    with pytest.raises(TypeError, match="^object_name"):
        import_csv(src, saved, sensor="wts", object_name=5)
    _assert_unchanged(saved, before)
    # the same import with a name goes in as object 2, frame as written
    rep = import_csv(src, saved, sensor="wts", object_name="pen")
    assert rep.written == [(2, 0)]
    ds = load_dataset(saved)
    np.testing.assert_array_equal(ds.by_object()[2][0].frames[0], np.arange(ROWS * COLS).reshape(ROWS, COLS))


@pytest.mark.parametrize("bad", ["wts", (14, 6), {"rows": 14}])
def test_append_refuses_a_sensor_that_is_no_sensorspec(tmp_path, saved, bad):
    before = _snapshot(saved)
    with pytest.raises(TypeError, match="^sensor: expected a SensorSpec or None"):
        append_exploration(saved, _exploration(), "mug", bad)
    _assert_unchanged(saved, before)
    with pytest.raises(TypeError, match="^sensor"):
        append_exploration(tmp_path / "new", _exploration(), "mug", bad)
    assert not (tmp_path / "new").exists()


@pytest.mark.parametrize(
    "sensor, match",
    [
        (SensorSpec(full_scale=65535), r"^sensor: .*full scale 65535 counts, not 4095"),
        (SensorSpec(pitch_mm=(3.4, 3.5)), r"^sensor: .*pitch \[3\.4, 3\.5\] mm, not \[3\.4, 3\.4\]"),
        (SensorSpec(rows=16, cols=16), r"^sensor: .* says"),
    ],
)
def test_append_checks_the_whole_sensor_against_the_dataset(saved, sensor, match):
    before = _snapshot(saved)
    with pytest.raises(ValueError, match=match):
        append_exploration(saved, _exploration(), "mug", sensor)
    _assert_unchanged(saved, before)


def test_append_accepts_the_same_sensor_under_another_name(saved):
    # a device reports its model as "WTS0614-34A", the default spec says "WTS 0614-34A": same sensor
    assert append_exploration(saved, _exploration(), "mug", SensorSpec("WTS0614-34A")) == (1, 1)
    assert append_exploration(saved, _exploration(), "pen", SensorSpec()) == (2, 0)
    ds = load_dataset(saved)
    assert ds.sensor == SensorSpec() and len(ds.explorations) == 3


def test_append_refuses_an_exploration_of_another_sensor_or_above_the_full_scale(saved):
    before = _snapshot(saved)
    other = _exploration(sensor=SensorSpec(full_scale=65535))
    with pytest.raises(ValueError, match="^exploration: its sensor .*full scale 65535 counts, not 4095"):
        append_exploration(saved, other, "mug")
    _assert_unchanged(saved, before)
    hot = _exploration()
    hot.frames[0, 0, 0] = 4096  # one count above the 12-bit full scale of the dataset
    with pytest.raises(ValueError, match=r"^exploration: frames: counts must be <= the sensor's full scale 4095"):
        append_exploration(saved, hot, "mug")
    _assert_unchanged(saved, before)


def test_append_into_a_new_folder_checks_the_full_scale_of_its_sensor(tmp_path):
    e = _exploration(frames=_frames(top=1000))
    e.frames[1, 2, 3] = 2000
    with pytest.raises(ValueError, match="full scale 1023, found 2000"):
        append_exploration(tmp_path / "new", e, "mug", SensorSpec(full_scale=1023))
    assert not (tmp_path / "new" / "dataset.json").exists()
    assert not list((tmp_path / "new").glob("*.npz"))
    # the same readings with a sensor that can hold them go in unchanged
    assert append_exploration(tmp_path / "ok", e, "mug", SensorSpec(full_scale=4095)) == (1, 0)
    np.testing.assert_array_equal(load_dataset(tmp_path / "ok").explorations[0].frames, e.frames)


# ---------------------------------------------------------------------------- 2. meta


def test_dataset_refuses_meta_that_json_cannot_write():
    with pytest.raises(TypeError, match="^meta: must be JSON-serialisable"):
        TactileDataset(SensorSpec(), [ObjectInfo(1, "a")], [_exploration()], meta={"x": object()})
    with pytest.raises(TypeError, match="^meta: expected a JSON-serialisable dict"):
        TactileDataset(SensorSpec(), [ObjectInfo(1, "a")], [], meta=["not", "a", "dict"])
    loop: dict = {}
    loop["self"] = loop
    with pytest.raises(ValueError, match="^meta: must be JSON-serialisable"):
        TactileDataset(SensorSpec(), [ObjectInfo(1, "a")], [], meta=loop)


def test_save_checks_meta_before_writing_anything(tmp_path, saved):
    ds = TactileDataset(SensorSpec(), [ObjectInfo(1, "a")], [_exploration()], meta={"ok": 1})
    ds.meta["x"] = object()  # edited after construction
    with pytest.raises(TypeError, match="^meta: must be JSON-serialisable"):
        save_dataset(ds, tmp_path / "new")
    assert not (tmp_path / "new").exists()
    before = _snapshot(saved)
    with pytest.raises(TypeError, match="^meta"):
        save_dataset(ds, saved, overwrite=True)
    _assert_unchanged(saved, before)  # no orphan .npz, the old dataset intact
    # a good meta round-trips exactly
    del ds.meta["x"]
    ds.meta["settings"] = {"seed": 3, "noise": [0.5, 1.0], "name": "sim"}
    save_dataset(ds, tmp_path / "good")
    assert load_dataset(tmp_path / "good").meta == {
        "ok": 1,
        "settings": {"seed": 3, "noise": [0.5, 1.0], "name": "sim"},
    }


# ---------------------------------------------------------------------------- 3. Exploration never changes data

BAD_FRAMES = [
    (_frames() + 0.7, ValueError, r"^frames: counts must be whole numbers, found \d+\.7"),
    (_frames() + 1j, ValueError, "^frames: expected integer counts.*complex"),
    (np.full((4, ROWS, COLS), np.nan), ValueError, "^frames: contains NaN or infinite"),
    (np.full((4, ROWS, COLS), np.inf), ValueError, "^frames: contains NaN or infinite"),
    (-np.ones((4, ROWS, COLS)), ValueError, "^frames: counts must be >= 0, found -1"),
    (np.full((4, ROWS, COLS), 70000), ValueError, r"^frames: counts must fit in uint16 \(0..65535\), found 70000"),
    (np.full((4, ROWS, COLS), "a"), ValueError, "^frames: expected integer counts.*<U1"),
    (np.ones((4, ROWS, COLS), bool), ValueError, "^frames: expected integer counts.*bool"),
    (np.ones((4, 0, COLS)), ValueError, r"^frames: a frame needs at least one taxel, got shape \(4, 0, 6\)"),
    (np.ones((4, ROWS, 0)), ValueError, "^frames: a frame needs at least one taxel"),
    ([[[1, 2]], [[1]]], ValueError, "^frames: cannot be read as an array"),
]


@pytest.mark.parametrize("frames, exc, match", BAD_FRAMES)
def test_exploration_refuses_frames_that_are_no_counts(frames, exc, match):
    T = len(frames)
    with pytest.raises(exc, match=match):
        Exploration(1, 0, frames, np.zeros((T, 3)))


@pytest.mark.parametrize(
    "baseline, match",
    [
        (np.full((ROWS, COLS), np.nan), "^baseline: contains NaN or infinite"),
        (np.full((ROWS, COLS), 2.9), "^baseline: counts must be whole numbers, found 2.9"),
        (np.full((ROWS, COLS), 2 + 1j), "^baseline: expected integer counts.*complex"),
        (np.full((ROWS, COLS), -3), "^baseline: counts must be >= 0"),
        (np.full((ROWS, COLS), "x"), "^baseline: expected integer counts"),
    ],
)
def test_exploration_refuses_a_baseline_that_is_no_counts(baseline, match):
    with pytest.raises(ValueError, match=match):
        _exploration(baseline=baseline)


def test_exploration_checks_counts_against_a_known_full_scale():
    s1023 = SensorSpec("10 bit", ROWS, COLS, (3.4, 3.4), 1023)
    f = np.full((2, ROWS, COLS), 1023)
    assert _exploration(T=2, frames=f, sensor=s1023).frames.max() == 1023  # the full scale itself is a count
    f[1, 5, 5] = 1024
    with pytest.raises(ValueError, match="^frames: counts must be <= the sensor's full scale 1023, found 1024"):
        _exploration(T=2, frames=f, sensor=s1023)
    with pytest.raises(ValueError, match="^baseline: counts must be <= the sensor's full scale 1023, found 2000"):
        _exploration(T=2, frames=f - 1, baseline=np.full((ROWS, COLS), 2000), sensor=s1023)
    # a dataset knows its sensor: it refuses explorations above its full scale
    with pytest.raises(ValueError, match="^explorations: frames of object 1 exploration 0 reach 1024 counts"):
        TactileDataset(s1023, [ObjectInfo(1, "a")], [_exploration(T=2, frames=f)])


def test_load_refuses_counts_above_the_full_scale(tmp_path, saved):
    path = saved / "dataset.json"
    doc = json.loads(path.read_text())
    doc["sensor"]["full_scale"] = 100
    path.write_text(json.dumps(doc))
    with pytest.raises(DatasetFormatError, match=r"o001_e00\.npz: array 'frames' has values up to \d+, above .* 100"):
        load_dataset(saved)


@pytest.mark.parametrize(
    "field, value, exc, match",
    [
        ("object_id", "abc", TypeError, "^object_id: expected an integer, got str 'abc'"),
        ("object_id", None, TypeError, "^object_id: expected an integer, got NoneType"),
        ("object_id", True, TypeError, "^object_id: expected an integer, got the bool"),
        ("object_id", float("nan"), ValueError, "^object_id: expected an integer, got nan"),
        ("object_id", 1.7, ValueError, "^object_id: expected an integer, got 1.7"),
        ("index", 0.5, ValueError, "^index: expected an integer, got 0.5"),
        ("index", "0", TypeError, "^index: expected an integer"),
    ],
)
def test_exploration_refuses_ids_that_are_no_integers(field, value, exc, match):
    with pytest.raises(exc, match=match):
        _exploration(**{field: value})


@pytest.mark.parametrize(
    "field, value, match",
    [
        ("positions", np.zeros((4, 3)) + 1j, "^positions: expected real numbers, got dtype complex128"),
        ("positions", np.full((4, 3), "a"), "^positions: expected real numbers"),
        ("timestamps", np.arange(4) + 0j, "^timestamps: expected real numbers"),
    ],
)
def test_exploration_refuses_complex_or_text_positions_and_times(field, value, match):
    with pytest.raises(ValueError, match=match):
        _exploration(**{field: value})


def test_exploration_keeps_valid_inputs_exactly():
    f = _frames(seed=5)
    e = Exploration(np.int64(3), 2.0, f.astype(np.float64), np.ones((4, 3)), baseline=np.full((ROWS, COLS), 7.0))
    assert (e.object_id, e.index) == (3, 2) and type(e.object_id) is int and type(e.index) is int
    assert e.frames.dtype == np.uint16 and e.baseline.dtype == np.uint16
    np.testing.assert_array_equal(e.frames, f)  # integral floats: the same counts
    assert int(e.baseline[0, 0]) == 7
    big = Exploration(1, 0, np.full((1, ROWS, COLS), 65535, np.int64), np.zeros((1, 3)))
    assert int(big.frames.max()) == 65535
    empty = Exploration(1, 0, np.zeros((0, ROWS, COLS)), np.zeros((0, 3)))  # no readings is allowed
    assert len(empty) == 0 and empty.frames.shape == (0, ROWS, COLS)
    assert Exploration(-1, -1, f, np.zeros((4, 3))).object_id == -1  # placeholder ids stay allowed


# ---------------------------------------------------------------------------- 4. arguments of the wrong type


def test_save_dataset_refuses_what_is_no_dataset(tmp_path):
    with pytest.raises(TypeError, match="^dataset: expected a TactileDataset"):
        save_dataset([_exploration()], tmp_path / "d")
    assert not (tmp_path / "d").exists()


def test_save_exploration_refuses_what_is_no_exploration(tmp_path):
    with pytest.raises(TypeError, match="^exploration: expected an Exploration, got str 'x'"):
        save_exploration("x", tmp_path / "sub" / "x.npz")
    assert not (tmp_path / "sub").exists()
    save_exploration(_exploration(), tmp_path / "ok.npz")
    assert (tmp_path / "ok.npz").is_file()


def test_dataset_refuses_arguments_of_the_wrong_type():
    with pytest.raises(TypeError, match="^sensor: expected a SensorSpec"):
        TactileDataset(sensor="wts", objects=[])
    with pytest.raises(TypeError, match=r"^explorations\[1\]: expected an Exploration, got str 'x'"):
        TactileDataset(SensorSpec(), [ObjectInfo(1, "a")], [_exploration(), "x"])
    with pytest.raises(TypeError, match="^explorations: expected a list of Exploration"):
        TactileDataset(SensorSpec(), [ObjectInfo(1, "a")], 5)
    with pytest.raises(TypeError, match="^objects: expected a list of ObjectInfo"):
        TactileDataset(SensorSpec(), "mug")
    with pytest.raises(TypeError, match=r"^objects\[0\]: expected an ObjectInfo"):
        TactileDataset(SensorSpec(), ["mug"])
    with pytest.raises(TypeError, match=r"^objects\[0\]\.name: expected a string, got int 5"):
        TactileDataset(SensorSpec(), [ObjectInfo(1, 5)])  # type: ignore[arg-type]
    with pytest.raises(ValueError, match=r"^objects\[1\]\.id: expected an integer, got 1.5"):
        TactileDataset(SensorSpec(), [{"id": 1, "name": "a"}, {"id": 1.5, "name": "b"}])


def test_dataset_add_refuses_what_is_no_exploration():
    ds = TactileDataset(SensorSpec(), [ObjectInfo(1, "a")])
    with pytest.raises(TypeError, match="^exploration: expected an Exploration, got str 'x'"):
        ds.add("x")  # type: ignore[arg-type]
    assert ds.explorations == []
    ds.add(_exploration())
    assert len(ds.explorations) == 1 and ds.explorations[0].sensor == SensorSpec()


def test_dataset_objects_as_dicts_and_numpy_ids_still_work(tmp_path):
    ds = TactileDataset(SensorSpec(), [{"id": np.int64(4), "name": "mug"}], [_exploration(object_id=4)])
    assert ds.objects == [ObjectInfo(4, "mug")] and type(ds.objects[0].id) is int
    save_dataset(ds, tmp_path / "d")
    assert load_dataset(tmp_path / "d").objects == [ObjectInfo(4, "mug")]


# --------------------------------------------------------------------------- CSV importer: column specs, scales


def _csv_file(tmp_path):
    rows = ["t0,t1,t2,t3,t4,t5,px,py,pz,time"]
    for i in range(4):
        rows.append(",".join([str(100 * (i + 1))] * 6 + [f"{i}.0", "2.0", "3.0", f"{0.2 * i:.1f}"]))
    path = tmp_path / "r.csv"
    path.write_text("\n".join(rows) + "\n")
    return path


@pytest.mark.parametrize("spec", ["px,py,pz", "px:pz", "p?", ["px", "py", "pz"], ("px", "py", "pz")])
def test_import_csv_position_columns_in_every_documented_form(tmp_path, spec):
    from iclap_torch.data.importers import import_csv

    rep = import_csv(_csv_file(tmp_path), taxels="t0:t5", sensor="2x3@3.4", position_columns=spec, object_name="mug")
    (e,) = rep.explorations
    assert e.exploration.positions.tolist() == [[float(i), 2.0, 3.0] for i in range(4)]


@pytest.mark.parametrize(
    ("kwargs", "name"),
    [
        ({"position_scale": 0}, "position_scale"),
        ({"position_scale": -1.0}, "position_scale"),
        ({"position_scale": "mm"}, "position_scale"),
        ({"split_gap_s": -1}, "split_gap_s"),
        ({"split_gap_s": "x"}, "split_gap_s"),
    ],
)
def test_import_csv_rejects_bad_scales(tmp_path, kwargs, name):
    from iclap_torch.data.importers import import_csv

    with pytest.raises(ValueError, match=name):
        import_csv(
            _csv_file(tmp_path),
            taxels="t0:t5",
            sensor="2x3@3.4",
            position_columns="px,py,pz",
            object_name="mug",
            **kwargs,
        )


# --------------------------------------------------------------------------- Exploration.subset


def _five_readings():
    frames = np.arange(5 * 14 * 6, dtype=np.uint16).reshape(5, 14, 6) % 4000
    return Exploration(1, 0, frames, np.arange(15, dtype=float).reshape(5, 3))


@pytest.mark.parametrize(
    ("indices", "exc", "match"),
    [
        (np.array([0.0, 2.7]), ValueError, "indices: expected integer positions"),
        (np.array([[0, 1], [2, 3]]), ValueError, r"indices: expected \(m,\) positions"),
        (None, ValueError, "indices"),
        (np.array([True, False]), ValueError, "indices: boolean mask must have shape"),
        ([5], IndexError, "indices: out of range"),
        ([-6], IndexError, "indices: out of range"),
    ],
)
def test_subset_rejects(indices, exc, match):
    with pytest.raises(exc, match=match):
        _five_readings().subset(indices)


def test_subset_known_answers():
    e = _five_readings()
    assert e.subset([3, 0, -1]).positions[:, 0].tolist() == [9.0, 0.0, 12.0]
    assert len(e.subset([])) == 0 and len(e.subset(np.array([], dtype=np.int64))) == 0
    assert e.subset(np.array([True, False, True, False, False])).positions[:, 0].tolist() == [0.0, 6.0]
    assert np.array_equal(e.subset(np.array([1, 2], dtype=np.uint8)).frames, e.frames[1:3])


@pytest.mark.parametrize(
    "objects, what",
    [
        ([ObjectInfo(1, "a"), ObjectInfo(2, "a")], r"duplicate object names \['a'\]"),
        ([ObjectInfo(1, "")], r"object\(s\) \[1\] have no name"),
        ([ObjectInfo(1, "  ")], r"object\(s\) \[1\] have no name"),
    ],
)
def test_datasets_refuse_blank_and_duplicate_object_names(objects, what, tmp_path):
    """An append by name would pick one of two objects of the same name: refused before anything is written."""
    with pytest.raises(ValueError, match=what):
        TactileDataset(SensorSpec("s", 2, 2), objects, [])


def test_sensor_full_scale_fits_uint16_and_the_wts_keeps_its_own():
    with pytest.raises(ValueError, match=r"full_scale must be 1\.\.65535 counts \(frames are uint16\), got 70000"):
        SensorSpec("s", 2, 2, (1.0, 1.0), 70000)  # a saturated taxel would wrap around in uint16
    assert SensorSpec("s", 2, 2, (1.0, 1.0), 65535).full_scale == 65535
    with pytest.raises(ValueError, match="the WTS 0614-34A has full scale 4095, not 1000"):
        SensorSpec.parse("wts", full_scale=1000)  # used to return the 4095-count WTS silently
    assert SensorSpec.parse("wts").full_scale == 4095
