"""Input validation of the recognizers: word_histograms, constructor parameters, proba_from_scores,
save to a directory, and load_recognizer on inconsistent files."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import test_recognizers
import torch
from sklearn.exceptions import NotFittedError
from test_recognizers import HU

from iclap_torch.recognizers import (
    BoWRecognizer,
    ICLAPRecognizer,
    ICPRecognizer,
    RecognizerFileError,
    load_recognizer,
    word_histograms,
)

world = test_recognizers.world  # the tiny two-shape world of test_recognizers (a module-scoped fixture)


def _iclap(**kw):
    return ICLAPRecognizer(descriptor="hu", descriptor_params=HU, k=3, n_init=2, **kw)


def _bow(**kw):
    return BoWRecognizer(descriptor="hu", descriptor_params=HU, k=3, n_init=2, **kw)


# ------------------------------------------------------------------ word_histograms


def test_word_histograms_counts_each_group():
    words = torch.tensor([0, 2, 2, 1, 0])
    groups = torch.tensor([0, 0, 0, 1, 2])
    h = word_histograms(words, groups, 4, 3)
    expected = np.array([[1 / 3, 0, 2 / 3], [0, 1, 0], [1, 0, 0], [0, 0, 0]])
    np.testing.assert_allclose(h.numpy(), expected)
    assert h.dtype == torch.float64
    h32 = word_histograms(words.to(torch.int32), groups.to(torch.int32), 4, np.int64(3))
    np.testing.assert_array_equal(h32.numpy(), h.numpy())
    empty = word_histograms(torch.zeros(0, dtype=torch.int64), torch.zeros(0, dtype=torch.int64), 2, 3)
    np.testing.assert_array_equal(empty.numpy(), np.zeros((2, 3)))


@pytest.mark.parametrize(
    "words, groups, num_groups, k, error, what",
    [
        # a word >= k used to land in the next group's bins
        ([3, 0], [0, 1], 2, 3, ValueError, r"words: expected word labels in 0\.\.2 \(k = 3\), got values in 0\.\.3"),
        ([-1, 0], [1, 1], 2, 3, ValueError, r"words: expected word labels in 0\.\.2"),
        ([1, 0], [0, 2], 2, 3, ValueError, r"groups: expected group indices in 0\.\.1"),
        ([1, 0], [-1, 0], 2, 3, ValueError, r"groups: expected group indices"),
        ([1, 0], [0, 1], 2, 0, ValueError, r"k: expected an integer >= 1, got 0"),
        ([1, 0], [0, 1], 2, 2.5, TypeError, r"k: expected an integer"),
        ([1, 0], [0, 1], 2, True, TypeError, r"k: expected an integer"),
        ([1, 0], [0, 1], -1, 3, ValueError, r"num_groups: expected an integer >= 0"),
        ([1, 0], [0, 1], 2.0, 3, TypeError, r"num_groups: expected an integer"),
        ([1, 0, 1], [0, 1], 2, 3, ValueError, r"groups: expected one group per word"),
    ],
)
def test_word_histograms_bad_values(words, groups, num_groups, k, error, what):
    with pytest.raises(error, match=what):
        word_histograms(torch.tensor(words), torch.tensor(groups), num_groups, k)


def test_word_histograms_bad_types():
    with pytest.raises(TypeError, match="words: expected a 1-D torch.Tensor"):
        word_histograms([1, 0], torch.tensor([0, 1]), 2, 3)
    with pytest.raises(TypeError, match="groups: expected a 1-D torch.Tensor"):
        word_histograms(torch.tensor([1, 0]), np.array([0, 1]), 2, 3)
    with pytest.raises(TypeError, match="words: expected integer word labels, got dtype torch.float32"):
        word_histograms(torch.tensor([1.0, 0.0]), torch.tensor([0, 1]), 2, 3)
    with pytest.raises(TypeError, match="groups: expected integer group indices, got dtype torch.bool"):
        word_histograms(torch.tensor([1, 0]), torch.tensor([False, True]), 2, 3)
    with pytest.raises(ValueError, match=r"words: expected a 1-D tensor \(N,\), got shape \(1, 2\)"):
        word_histograms(torch.tensor([[1, 0]]), torch.tensor([0, 1]), 2, 3)


# ------------------------------------------------------------------ constructor parameters (checked in fit)


@pytest.mark.parametrize(
    "make, what",
    [
        (lambda: _iclap(label_scale=float("inf")), "label_scale: expected a finite number > 0"),
        (lambda: _iclap(label_scale=0), "label_scale: "),
        (lambda: _iclap(label_scale=-1.0), "label_scale: "),
        (lambda: _iclap(label_scale=True), "label_scale: "),
        (lambda: _iclap(label_scale="big"), "label_scale: "),
        (lambda: _iclap(label_scale="auto", label_scale_draws=0), "label_scale_draws: expected an integer >= 1"),
        (lambda: _iclap(label_scale="auto", label_scale_draws=-1), "label_scale_draws: "),
        (lambda: _iclap(label_scale_draws=2.5), "label_scale_draws: "),
        (lambda: _iclap(label_scale_touches="5"), "label_scale_touches: "),
        (lambda: _iclap(label_scale_touches=()), "label_scale_touches: "),
        (lambda: _iclap(label_scale_touches=(5, 0)), "label_scale_touches: "),
        (lambda: _iclap(label_scale_grid=()), "label_scale_grid: "),
        (lambda: _iclap(label_scale_grid=(1.0, float("nan"))), "label_scale_grid: "),
        (lambda: _iclap(soft_labels=0.0), "soft_labels: "),
        (
            lambda: ICLAPRecognizer(descriptor=None, descriptor_params=HU, k=3),
            "descriptor: expected a descriptor name",
        ),
        (lambda: ICLAPRecognizer(descriptor=3, k=3), "descriptor: expected a descriptor name"),
        (lambda: ICLAPRecognizer(descriptor="nope", k=3), "descriptor: unknown descriptor 'nope'"),
        (lambda: ICLAPRecognizer(descriptor="hu", descriptor_params="fast", k=3), "descriptor_params: "),
        (lambda: ICLAPRecognizer(descriptor="hu", k=2.7), "k: expected an integer >= 1, got 2.7"),
        (lambda: ICLAPRecognizer(descriptor="hu", k=0), "k: "),
        (lambda: ICLAPRecognizer(descriptor="hu", k=3, n_init=0), "n_init: "),
        (lambda: _iclap(temperature=float("inf")), "temperature: expected a finite number > 0"),
        (lambda: ICPRecognizer(init="multi", n_hypotheses=2.7), "n_hypotheses: expected an integer >= 1, got 2.7"),
        (lambda: ICPRecognizer(init="multi", n_hypotheses=0), "n_hypotheses: "),
        (lambda: ICPRecognizer(n_hypotheses=True), "n_hypotheses: "),
        (lambda: ICPRecognizer(temperature=float("inf")), "temperature: expected a finite number > 0"),
        (lambda: ICPRecognizer(temperature=True), "temperature: "),
        (lambda: ICPRecognizer(temperature=0), "temperature: "),
        (lambda: ICPRecognizer(temperature=-0.1), "temperature: "),
        (lambda: ICPRecognizer(temperature=float("nan")), "temperature: "),
        (lambda: ICPRecognizer(temperature="hot"), "temperature: "),
        (lambda: ICPRecognizer(pose_prior_mm=-1.0), "pose_prior_mm: "),
        (lambda: ICPRecognizer(transform=None), "transform: "),
        (lambda: _bow(temperature=True), "temperature: "),
        (lambda: _bow(distance=None), "distance: "),
        (lambda: BoWRecognizer(descriptor=None, k=3), "descriptor: "),
        (lambda: BoWRecognizer(descriptor="hu", k=2.5), "k: "),
    ],
)
def test_bad_parameters_are_named_in_fit(make, what, world):
    with pytest.raises(ValueError, match=what):
        make().fit(world[0])


def test_valid_parameter_types_still_fit(world):
    train, test = world
    rec = ICPRecognizer(init="multi", n_hypotheses=np.int64(4), temperature=np.float64(0.1)).fit(train)
    assert rec.temperature_ == pytest.approx(0.1)
    np.testing.assert_array_equal(rec.predict(test), [1, 2, 3])
    rec = ICLAPRecognizer(descriptor="hu", descriptor_params=HU, k=np.int64(3), n_init=2, label_scale=2)
    rec.fit(train)
    assert rec.label_scale_ == 2.0
    np.testing.assert_array_equal(rec.predict(test), [1, 2, 3])


def test_numpy_parameters_are_saved_as_plain_numbers(world, tmp_path):
    """sklearn searches pass NumPy scalars and arrays: what fit accepts, save must store (as Python values)."""
    train, test = world
    rec = ICLAPRecognizer(
        descriptor="hu",
        descriptor_params=HU,
        k=np.int64(3),
        n_init=2,
        label_scale="auto",
        label_scale_grid=np.array([0.5, 2.0]),
        label_scale_touches=np.array([2]),
    ).fit(train)
    back = load_recognizer(rec.save(tmp_path / "np.npz"))
    assert back.k == 3 and type(back.k) is int
    assert list(back.label_scale_grid) == [0.5, 2.0] and back.label_scale_ == rec.label_scale_
    np.testing.assert_array_equal(back.decision_function(test), rec.decision_function(test))
    with pytest.raises(ValueError, match=r"save: parameter label_scale_grid=.* is not JSON-serialisable \(numbers"):
        rec.set_params(label_scale_grid=(object(),)).save(tmp_path / "bad.npz")


def test_score_takes_a_dataset_like_predict(world):
    from iclap_torch.data import WTS_0614_34A, ObjectInfo, TactileDataset

    train, test = world
    rec = ICPRecognizer().fit(train)
    ds = TactileDataset(WTS_0614_34A, [ObjectInfo(e.object_id, f"o{e.object_id}") for e in test], test)
    assert rec.score(ds) == rec.score(test) == float(np.mean(rec.predict(test) == [e.object_id for e in test]))


# ------------------------------------------------------------------ proba_from_scores


def test_proba_from_scores_before_fit_is_not_fitted():
    with pytest.raises(NotFittedError):
        ICPRecognizer().proba_from_scores(np.zeros((2, 3)))
    with pytest.raises(NotFittedError):
        _bow().proba_from_scores(np.zeros((2, 3)))


def test_proba_from_scores_checks_the_scores(world):
    rec = ICPRecognizer(temperature=0.5).fit(world[0])
    with pytest.raises(ValueError, match=r"scores: expected shape \(B, n_classes\) = \(B, 3\), got \(2, 7\)"):
        rec.proba_from_scores(np.zeros((2, 7)))
    with pytest.raises(ValueError, match=r"scores: expected shape"):
        rec.proba_from_scores(np.zeros(3))
    with pytest.raises(ValueError, match=r"scores: non-finite .* rows \[1\]"):
        rec.proba_from_scores(np.array([[0.0, 1.0, 2.0], [np.nan, 0.0, 0.0]]))
    with pytest.raises(ValueError, match=r"scores: non-finite"):
        rec.proba_from_scores(np.array([[np.inf, 0.0, 0.0]]))
    with pytest.raises(ValueError, match=r"scores: non-finite"):
        rec.proba_from_scores(np.array([[-np.inf, 0.0, 0.0]]))
    with pytest.raises(ValueError, match=r"scores: expected a \(B, n_classes\) array of numbers"):
        rec.proba_from_scores([["a", "b", "c"]])
    with pytest.raises(ValueError, match=r"sizes: expected 2 entries"):
        rec.proba_from_scores(np.zeros((2, 3)), [1, 2, 3])
    s = np.array([[0.0, -0.5, -1.0], [-1.0, -1.0, 0.0]])
    e = np.exp(s / 0.5)
    np.testing.assert_allclose(rec.proba_from_scores(s, [1, 2]), e / e.sum(1, keepdims=True))
    np.testing.assert_allclose(rec.proba_from_scores(torch.tensor(s)), e / e.sum(1, keepdims=True))


# ------------------------------------------------------------------ save


def test_save_to_a_directory_is_refused(world, tmp_path):
    rec = ICPRecognizer().fit(world[0])
    target = tmp_path / "models"
    target.mkdir()
    with pytest.raises(IsADirectoryError, match="path: .*models.* is a directory"):
        rec.save(target)
    assert not (tmp_path / "models.npz").exists()  # used to write a sibling file
    (tmp_path / "taken.npz").mkdir()
    with pytest.raises(IsADirectoryError, match="path: .*taken.npz.* is a directory"):
        rec.save(tmp_path / "taken")
    path = rec.save(target / "icp")
    assert path == target / "icp.npz" and path.is_file()


# ------------------------------------------------------------------ load_recognizer on inconsistent files


@pytest.fixture(scope="module")
def saved(world, tmp_path_factory):
    """{kind: (good file, fitted recognizer)} for ICP, iCLAP and BoW."""
    root = tmp_path_factory.mktemp("saved")
    out = {}
    for kind, make in (("icp", ICPRecognizer), ("iclap", _iclap), ("bow", _bow)):
        rec = make().fit(world[0])
        out[kind] = (rec.save(root / kind), rec)
    return out


def _rewrite(src: Path, dst: Path, meta_fn=None, arrays_fn=None) -> Path:
    """Copy a saved recognizer file with its metadata and / or arrays changed."""
    with np.load(src) as z:
        arrays = {k: z[k] for k in z.files}
    meta = json.loads(arrays.pop("__meta__").tobytes().decode())
    if meta_fn is not None:
        meta_fn(meta)
    if arrays_fn is not None:
        arrays_fn(arrays)
    np.savez_compressed(dst, __meta__=np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8), **arrays)
    return dst


def _set(key, value):
    return lambda meta: meta.__setitem__(key, value)


def _param(key, value):
    return lambda meta: meta["params"].__setitem__(key, value)


def _nan_cloud(arrays):
    clouds = arrays["reference_clouds"].copy()
    clouds[0, 0, 0] = np.nan
    arrays["reference_clouds"] = clouds


def _array(key, fn):
    def edit(arrays):
        arrays[key] = fn(arrays[key])

    return edit


BAD_FILES = [
    ("icp", _set("classes", [1, 2]), None, r"classes: 2 object ids, but reference_clouds holds 3"),
    ("icp", _set("classes", [1, 2, 3, 4]), None, r"classes: 4 object ids, but reference_clouds holds 3"),
    ("icp", _set("classes", [1, 1, 2]), None, r"classes: duplicate object ids \[1\]"),
    ("icp", _set("classes", [3, 2, 1]), None, r"classes: expected object ids in ascending order"),
    ("icp", _set("classes", ["a", "b", "c"]), None, r"classes: expected a list of integer object ids"),
    ("icp", _set("class_names", ["one", "two"]), None, r"class_names: expected 3 names"),
    ("icp", _set("class_names", "abc"), None, r"class_names: expected a list"),
    ("icp", _set("temperature", -1), None, r"temperature: expected a finite number > 0"),
    ("icp", _set("temperature", 0), None, r"temperature: expected a finite number > 0"),
    ("icp", _set("temperature", float("nan")), None, r"temperature: expected a finite number > 0"),
    ("icp", _set("temperature", True), None, r"temperature: expected a finite number > 0"),
    ("icp", _set("temperature", "0.05"), None, r"temperature: expected a finite number > 0"),
    ("icp", None, _nan_cloud, r"reference_clouds: non-finite coordinates"),
    ("icp", None, _array("reference_lengths", lambda a: a[:2]), r"reference_lengths: expected 3 lengths"),
    ("icp", None, _array("reference_lengths", lambda a: a * 0), r"reference_lengths: expected 3 lengths"),
    ("icp", None, _array("reference_clouds", lambda a: a[..., :2]), r"reference_clouds: 2-D points"),
    ("icp", None, _array("pose_prior_mm", lambda a: np.float64(-2.0)), r"pose_prior_mm: "),
    ("icp", _param("transform", "zzz"), None, r"params: transform: expected one of"),
    ("icp", _param("n_hypotheses", 2.7), None, r"params: n_hypotheses: "),
    ("icp", _param("temperature", -1), None, r"params: temperature: "),
    ("icp", _param("zzz", 1), None, r"params: unknown parameter\(s\) \['zzz'\] of ICPRecognizer"),
    ("iclap", _param("label_scale", -1.0), None, r"params: label_scale: "),
    ("iclap", _param("k", 0), None, r"params: k: "),
    ("iclap", _param("descriptor", "nope"), None, r"params: descriptor: unknown descriptor 'nope'"),
    ("iclap", _set("classes", [1, 2]), None, r"classes: 2 object ids, but reference_clouds holds 3"),
    ("iclap", None, _array("label_scale", lambda a: np.float64(np.inf)), r"label_scale: "),
    ("iclap", None, _array("reference_clouds", lambda a: a[..., :3]), r"reference_clouds: 3-D points"),
    ("bow", _set("classes", [1, 2]), None, r"classes: 2 object ids, but histograms holds \(3, 3\)"),
    ("bow", _param("k", 4), None, r"histograms: expected shape \(n_classes, k\) = \(3, 4\)"),
    ("bow", _param("distance", "cosine"), None, r"params: distance: "),
    ("bow", None, _array("histograms", lambda a: -a), r"histograms: expected finite non-negative"),
    ("bow", None, _array("histograms", lambda a: a * np.nan), r"histograms: expected finite non-negative"),
]


@pytest.mark.parametrize("kind, meta_fn, arrays_fn, what", BAD_FILES)
def test_inconsistent_files_are_refused_at_load(kind, meta_fn, arrays_fn, what, saved, tmp_path):
    good, _ = saved[kind]
    bad = _rewrite(good, tmp_path / "bad.npz", meta_fn, arrays_fn)
    with pytest.raises(RecognizerFileError, match=what) as info:
        load_recognizer(bad)
    assert str(bad) in str(info.value) and info.value.path == bad


@pytest.mark.parametrize("kind", ["icp", "iclap", "bow"])
def test_a_rewritten_good_file_still_loads(kind, saved, world, tmp_path):
    """The rewrite itself changes nothing: the failures above come from the edited field."""
    good, rec = saved[kind]
    copy = _rewrite(good, tmp_path / "copy.npz")
    back = load_recognizer(copy)
    np.testing.assert_allclose(back.decision_function(world[1]), rec.decision_function(world[1]), rtol=1e-6)
    np.testing.assert_allclose(back.predict_proba(world[1]), rec.predict_proba(world[1]), rtol=1e-6, atol=1e-12)
    assert back.temperature_ == rec.temperature_


def test_auto_descriptor_params_of_a_parameter_without_candidates_is_an_error(world):
    train, _ = world
    for params in ({"radius": "auto"}, {"degre": "auto"}):  # not varied by Zernike's candidates / misspelt
        with pytest.raises(ValueError, match=r"descriptor_params: no 'auto' candidates for \['.*'\] of zernike"):
            BoWRecognizer(descriptor="zernike", descriptor_params=params, k=3, n_init=1).fit(train)
