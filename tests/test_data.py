"""The data model and the iclap-tactile on-disk format: round trip and every bad-input case."""

from __future__ import annotations

import json

import numpy as np
import pytest

import iclap_torch
from iclap_torch.data import (
    DatasetFormatError,
    Exploration,
    ObjectInfo,
    OrphanFilesWarning,
    SensorSpec,
    TactileDataset,
    contact_load,
    load_dataset,
    save_dataset,
    segment_contacts,
)


def _exploration(
    object_id: int, index: int, T: int = 7, seed: int = 0, orientations: bool = True, baseline: bool = True
):
    rng = np.random.default_rng(seed + 100 * object_id + index)
    q = rng.normal(size=(T, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    return Exploration(
        object_id=object_id,
        index=index,
        frames=rng.integers(0, 4096, size=(T, 14, 6)).astype(np.uint16),
        positions=rng.normal(scale=50.0, size=(T, 3)),
        timestamps=np.arange(T) * 0.2,
        orientations=q if orientations else None,
        baseline=rng.integers(0, 30, size=(14, 6)).astype(np.uint16) if baseline else None,
    )


@pytest.fixture
def dataset():
    objects = [ObjectInfo(1, "plier 1"), ObjectInfo(2, "plier 2"), ObjectInfo(5, "fixed wrench 1")]
    exps = [
        _exploration(1, 0),
        _exploration(1, 1, T=3),
        _exploration(2, 0, orientations=False),
        _exploration(5, 0, baseline=False),
    ]
    return TactileDataset(SensorSpec(), objects, exps, meta={"source": "unit test"})


def test_reexports():
    for name in ("Exploration", "TactileDataset", "SensorSpec", "load_dataset", "save_dataset"):
        assert hasattr(iclap_torch, name)


def test_round_trip_is_exact(tmp_path, dataset):
    save_dataset(dataset, tmp_path / "ds")
    doc = json.loads((tmp_path / "ds" / "dataset.json").read_text())
    assert doc["format"] == "iclap-tactile" and doc["version"] == 1
    assert doc["sensor"] == {"name": "WTS 0614-34A", "rows": 14, "cols": 6, "pitch_mm": [3.4, 3.4], "full_scale": 4095}
    back = load_dataset(tmp_path / "ds")
    assert back.sensor == dataset.sensor
    assert back.objects == dataset.objects
    assert back.meta == dataset.meta
    assert len(back.explorations) == len(dataset.explorations)
    for a, b in zip(dataset.explorations, back.explorations):
        assert (a.object_id, a.index) == (b.object_id, b.index)
        np.testing.assert_array_equal(a.frames, b.frames)
        assert b.frames.dtype == np.uint16
        np.testing.assert_array_equal(a.positions, b.positions)
        np.testing.assert_array_equal(a.timestamps, b.timestamps)
        for attr in ("orientations", "baseline"):
            x, y = getattr(a, attr), getattr(b, attr)
            assert (x is None) == (y is None)
            if x is not None:
                np.testing.assert_array_equal(x, y)
    assert back.num_readings == dataset.num_readings == 7 + 3 + 7 + 7


def test_save_refuses_to_overwrite(tmp_path, dataset):
    save_dataset(dataset, tmp_path)
    with pytest.raises(FileExistsError, match="overwrite"):
        save_dataset(dataset, tmp_path)
    small = dataset.filter(object_ids=[1])
    save_dataset(small, tmp_path, overwrite=True)
    assert len(load_dataset(tmp_path).explorations) == 2  # old files removed, no "extra files" error


def test_by_object_subset_filter(dataset):
    groups = dataset.by_object()
    assert sorted(groups) == [1, 2, 5]
    assert [e.index for e in groups[1]] == [0, 1]
    e = dataset.explorations[0]
    s = e.subset([4, 0, 2])
    np.testing.assert_array_equal(s.frames, e.frames[[4, 0, 2]])
    np.testing.assert_array_equal(s.positions, e.positions[[4, 0, 2]])
    np.testing.assert_array_equal(s.orientations, e.orientations[[4, 0, 2]])
    np.testing.assert_array_equal(s.baseline, e.baseline)
    mask = np.zeros(len(e), bool)
    mask[[1, 3]] = True
    assert len(e.subset(mask)) == 2
    with pytest.raises(IndexError, match="indices"):
        e.subset([7])
    # the unchecked fast construction gives what the validating constructor gives
    idx = [4, 0, 2, 2]
    full = Exploration(
        e.object_id,
        e.index,
        e.frames[idx],
        e.positions[idx],
        e.timestamps[idx],
        e.orientations[idx],
        e.baseline,
        e.sensor,
    )
    fast = e.subset(idx)
    for field in ("object_id", "index", "frames", "positions", "timestamps", "orientations", "baseline", "sensor"):
        a, b = getattr(fast, field), getattr(full, field)
        if isinstance(a, np.ndarray):
            assert a.dtype == b.dtype and a.shape == b.shape and a.flags.c_contiguous
            np.testing.assert_array_equal(a, b)
        else:
            assert a == b
    assert len(fast.subset([3, 0])) == 2 and np.array_equal(fast.subset([3]).frames, e.frames[[2]])
    assert dataset.filter(indices=[1]).num_readings == 3
    assert dataset.object_id("plier 2") == 2 and dataset.object_name(5) == "fixed wrench 1"
    assert "plier 1" in dataset.summary()


def test_baseline_corrected(dataset):
    e = dataset.explorations[0]
    expected = np.clip(e.frames.astype(np.float64) - e.baseline, 0, None)
    np.testing.assert_allclose(e.baseline_corrected(), expected)


# ---------------------------------------------------------------- bad input, in memory


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(frames=np.zeros((3, 14)), positions=np.zeros((3, 3))), "frames"),
        (dict(frames=np.zeros((3, 14, 6)), positions=np.zeros((2, 3))), "positions"),
        (dict(frames=np.zeros((3, 14, 6)), positions=np.zeros((3, 2))), "positions"),
        (dict(frames=np.zeros((3, 14, 6)), positions=np.full((3, 3), np.nan)), "positions"),
        (dict(frames=-np.ones((3, 14, 6)), positions=np.zeros((3, 3))), "frames"),
        (dict(frames=np.zeros((3, 14, 6)), positions=np.zeros((3, 3)), timestamps=np.zeros(2)), "timestamps"),
        (dict(frames=np.zeros((3, 14, 6)), positions=np.zeros((3, 3)), orientations=np.ones((3, 4))), "orientations"),
        (dict(frames=np.zeros((3, 14, 6)), positions=np.zeros((3, 3)), baseline=np.zeros((6, 14))), "baseline"),
    ],
)
def test_exploration_bad_input(kwargs, match):
    with pytest.raises(ValueError, match=match):
        Exploration(object_id=1, index=0, **kwargs)


def test_dataset_bad_input():
    e = _exploration(1, 0)
    with pytest.raises(ValueError, match="not in the object list"):
        TactileDataset(SensorSpec(), [ObjectInfo(2, "x")], [e])
    with pytest.raises(ValueError, match="duplicate"):
        TactileDataset(SensorSpec(), [ObjectInfo(1, "x")], [e, _exploration(1, 0)])
    with pytest.raises(ValueError, match="sensor"):
        TactileDataset(SensorSpec(rows=16, cols=16), [ObjectInfo(1, "x")], [e])
    with pytest.raises(ValueError, match="duplicate object ids"):
        TactileDataset(SensorSpec(), [ObjectInfo(1, "x"), ObjectInfo(1, "y")], [])
    with pytest.raises(ValueError, match="pitch_mm"):
        SensorSpec(pitch_mm=(3.4, -1.0))


# ---------------------------------------------------------------- bad input, on disk


def _edit_index(root, fn):
    path = root / "dataset.json"
    doc = json.loads(path.read_text())
    fn(doc)
    path.write_text(json.dumps(doc))


def _edit_npz(path, fn):
    with np.load(path) as z:
        arrays = {k: z[k] for k in z.files}
    fn(arrays)
    np.savez(path, **arrays)


@pytest.fixture
def saved(tmp_path, dataset):
    save_dataset(dataset, tmp_path)
    return tmp_path


def _first_file(root):
    return root / json.loads((root / "dataset.json").read_text())["explorations"][0]["file"]


@pytest.mark.parametrize(
    "edit, match",
    [
        (lambda d: d.update(version=2), "version"),
        (lambda d: d.update(format="something"), "format"),
        (lambda d: d["sensor"].pop("rows"), r"sensor\.rows"),
        (lambda d: d["sensor"].update(pitch_mm=[3.4]), r"sensor\.pitch_mm"),
        (lambda d: d["explorations"][0].update(object_id=99), r"explorations\[0\]\.object_id"),
        (lambda d: d["explorations"][1].update(index=0), "duplicate"),
        (lambda d: d["explorations"][0].update(file="missing.npz"), "missing.npz: file is missing"),
        (lambda d: d["explorations"][0].pop("index"), r"explorations\[0\]\.index"),
        (lambda d: d["objects"].append({"id": 1, "name": "again"}), "duplicate object ids"),
        (lambda d: d["sensor"].update(rows=16), "sensor spec says"),
    ],
)
def test_load_index_errors_name_file_and_field(saved, edit, match):
    _edit_index(saved, edit)
    with pytest.raises(DatasetFormatError, match=match) as info:
        load_dataset(saved)
    assert "dataset.json" in str(info.value) or ".npz" in str(info.value)


@pytest.mark.parametrize(
    "edit, match",
    [
        (lambda a: a.update(frames=a["frames"][:, :, :5]), "frames"),
        (lambda a: a.update(positions=a["positions"][:-1]), "positions"),
        (
            lambda a: a.update(positions=np.where(np.eye(len(a["positions"]), 3, dtype=bool), np.nan, a["positions"])),
            "positions.*NaN",
        ),
        (lambda a: a.update(positions=np.full_like(a["positions"], np.inf)), "positions.*infinite"),
        (lambda a: a.pop("timestamps"), "timestamps.*missing"),
        (lambda a: a.update(timestamps=a["timestamps"][:2]), "timestamps"),
        (lambda a: a.update(orientations=a["orientations"][:, :3]), "orientations"),
        (lambda a: a.update(baseline=np.zeros((6, 14), np.uint16)), "baseline"),
        (lambda a: a.update(junk=np.zeros(3)), "unknown arrays"),
        (lambda a: a.update(frames=a["frames"].astype(np.float32)), "frames.*integer"),
    ],
)
def test_load_npz_errors_name_file_and_field(saved, edit, match):
    path = _first_file(saved)
    _edit_npz(path, edit)
    with pytest.raises(DatasetFormatError, match=match) as info:
        load_dataset(saved)
    assert path.name in str(info.value)


def test_extra_and_missing_files(saved):
    np.savez(saved / "stray.npz", frames=np.zeros((1, 14, 6), np.uint16))
    with pytest.warns(OrphanFilesWarning, match="1 .npz file.*stray.npz.*iclap check"):  # reported, not fatal
        assert len(load_dataset(saved).explorations) == 4
    with pytest.raises(DatasetFormatError, match="extra files.*stray.npz"):
        load_dataset(saved, strict_files=True)
    (saved / "stray.npz").unlink()
    _first_file(saved).unlink()
    with pytest.raises(DatasetFormatError, match="file is missing"):
        load_dataset(saved)
    with pytest.raises(DatasetFormatError, match="dataset.json: file is missing"):
        load_dataset(saved / "nowhere")


def test_invalid_json(saved):
    (saved / "dataset.json").write_text("{not json")
    with pytest.raises(DatasetFormatError, match="invalid JSON"):
        load_dataset(saved)


# ---------------------------------------------------------------- contact segmentation


def test_segment_contacts_known_answer():
    base = np.full((14, 6), 10, np.uint16)
    loads = [0, 0, 80, 200, 120, 0, 0, 300, 0, 60]
    frames = np.stack([base + (np.eye(14, 6, dtype=np.uint16) * v) for v in loads])
    np.testing.assert_array_equal(segment_contacts(frames, base, threshold=50, mode="all"), [2, 3, 4, 7, 9])
    np.testing.assert_array_equal(segment_contacts(frames, base, threshold=50, mode="peak"), [3, 7, 9])
    np.testing.assert_array_equal(segment_contacts(frames, base, threshold=50, min_taxels=7), [])
    np.testing.assert_allclose(contact_load(frames, base), np.asarray(loads) * 6)
    with pytest.raises(ValueError, match="mode"):
        segment_contacts(frames, base, mode="first")
    with pytest.raises(ValueError, match="baseline"):
        contact_load(frames, np.zeros((6, 14)))
