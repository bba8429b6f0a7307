"""Label geometries (LabelMap, ICLAPRecognizer(labels=...)): known answers, shapes, determinism,
training-only fitting, save/load."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from sklearn.decomposition import PCA
from test_recognizers import _SHAPES, HU, _exploration

from iclap_torch.codebook import Codebook
from iclap_torch.codebook_labels import LabelMap
from iclap_torch.recognizers import ICLAPRecognizer, load_recognizer


def _line_codebook(k=6, seed=0):
    """A codebook whose centres lie on a 1-D curve in 3-D (known order), in shuffled word order."""
    rng = np.random.default_rng(seed)
    t = np.linspace(0.0, 10.0, k)
    pts = np.c_[t, 0.3 * np.sin(t / 3.0), 0.1 * t]
    feats = np.concatenate([p + 0.01 * rng.standard_normal((30, 3)) for p in pts])
    return Codebook(k=k, seed=seed, n_init=2).fit(feats), t


@pytest.mark.parametrize("ordering", ["spectral", "pc"])
def test_ordered_labels_follow_the_curve(ordering):
    cb, _ = _line_codebook()
    lm = LabelMap("ordered", ordering=ordering).fit(cb)
    v = lm.values_[:, 0].numpy()
    assert sorted(v.tolist()) == list(range(1, 7))  # a permutation of 1..k
    # words in the order of their centres along the curve get consecutive numbers
    along = cb.cluster_centers_[:, 0].numpy()
    ranks = v[np.argsort(along)]
    assert np.all(np.diff(ranks) == 1) or np.all(np.diff(ranks) == -1)


def test_index_labels_are_the_papers():
    cb, _ = _line_codebook()
    lm = LabelMap("index").fit(cb)
    np.testing.assert_array_equal(lm(torch.tensor([0, 5, 2])).numpy(), [[1.0], [6.0], [3.0]])


def test_pca_labels_match_sklearn_up_to_sign_and_scale():
    rng = np.random.default_rng(1)
    cb = Codebook(k=8, seed=0, n_init=2).fit(rng.standard_normal((400, 5)) * [5, 2, 1, 0.5, 0.1])
    lm = LabelMap("pca", dim=3).fit(cb)
    v = lm.values_.numpy()
    assert v.shape == (8, 3) and lm.label_dim == 3
    z = ((cb.cluster_centers_ - cb.mean_) / cb.scale_).numpy()
    ref = PCA(3).fit_transform(z)
    for j in range(3):  # same axes: |correlation| 1
        assert abs(np.corrcoef(v[:, j], ref[:, j])[0, 1]) > 1 - 1e-9
    # scaled to the RMS spread of the paper's labels 1..k
    rms = np.sqrt(((v[:, None] - v[None]) ** 2).sum(-1).mean())
    np.testing.assert_allclose(rms, np.sqrt((8 * 8 - 1) / 6.0))
    # deterministic, and a state_dict round trip is exact
    again = LabelMap("pca", dim=3).fit(cb)
    np.testing.assert_array_equal(v, again.values_.numpy())
    np.testing.assert_array_equal(LabelMap.from_state_dict(lm.state_dict()).values_.numpy(), v)
    # expectation under one-hot probabilities = the word's coordinates
    p = torch.eye(8, dtype=torch.float64)[[3, 0]]
    np.testing.assert_allclose(lm.expectation(p).numpy(), v[[3, 0]])


def test_label_map_bad_input():
    cb, _ = _line_codebook()
    with pytest.raises(ValueError, match="labels"):
        LabelMap("random").fit(cb)
    with pytest.raises(ValueError, match="label_dim"):
        LabelMap("pca", dim=0).fit(cb)
    with pytest.raises(ValueError, match="label_ordering"):
        LabelMap("ordered", ordering="tsp").fit(cb)
    with pytest.raises(ValueError, match="codebook"):
        LabelMap("pca").fit(Codebook(k=3))
    lm = LabelMap("index").fit(cb)
    with pytest.raises(ValueError, match="words"):
        lm(torch.tensor([6]))
    with pytest.raises(ValueError, match="probabilities"):
        lm.expectation(torch.ones(2, 5))
    with pytest.raises(ValueError, match="state"):
        LabelMap.from_state_dict({"kind": "pca"})


@pytest.fixture(scope="module")
def world():
    train = [_exploration(o, i) for o in _SHAPES for i in range(3)]
    test = [_exploration(o, 9, n=12) for o in _SHAPES]
    return train, test


def _rec(**kw):
    return ICLAPRecognizer(descriptor="hu", descriptor_params=HU, k=4, n_init=2, label_scale=2.0, dtype="float64", **kw)


def test_index_default_is_unchanged(world):
    train, test = world
    a = _rec().fit(train)
    b = _rec(labels="index").fit(train)
    np.testing.assert_array_equal(a.errors(test), b.errors(test))
    # the fourth coordinate is label_scale * (word + 1), as in the paper
    words = a.codebook_.predict(a._features(train[:1])).numpy()
    pts = a.reference_clouds_[0, : len(train[0])].numpy()
    np.testing.assert_allclose(pts[:, 3], 2.0 * (words + 1.0))


@pytest.mark.parametrize(
    "kw,dim",
    [
        ({"labels": "ordered"}, 4),
        ({"labels": "ordered", "label_ordering": "pc"}, 4),
        ({"labels": "pca", "label_dim": 3}, 6),
        ({"labels": "pca", "label_dim": 2, "soft_labels": 0.5}, 5),
    ],
)
def test_label_geometries_shapes_determinism_save_load(world, tmp_path, kw, dim):
    train, test = world
    rec = _rec(**kw).fit(train)
    assert rec.reference_clouds_.shape[2] == dim
    again = _rec(**kw).fit(train)
    np.testing.assert_array_equal(rec.errors(test), again.errors(test))
    path = rec.save(tmp_path / "r.npz")
    loaded = load_recognizer(path)
    assert loaded.labels == kw["labels"]
    np.testing.assert_array_equal(loaded.label_map_.values_.numpy(), rec.label_map_.values_.numpy())
    np.testing.assert_allclose(loaded.errors(test), rec.errors(test), rtol=1e-12, atol=1e-12)
    # the label coordinates of the reference points are the map's values of their words
    words = rec.codebook_.predict(rec._features(train[:1]))
    pts = rec.reference_clouds_[0, : len(train[0])].numpy()
    if rec.soft_labels is None:
        np.testing.assert_allclose(pts[:, 3:], 2.0 * rec.label_map_(words).numpy())


def test_label_map_fitted_on_training_folds_only(world):
    train, test = world
    rec = _rec(labels="pca", label_dim=2).fit(train)
    # the map is the LabelMap of a codebook fitted on the training readings alone
    cb = Codebook(k=4, seed=0, n_init=2).fit(rec._features(train))
    np.testing.assert_allclose(rec.label_map_.values_.numpy(), LabelMap("pca", 2).fit(cb).values_.numpy())
    before = rec.label_map_.values_.clone()
    rec.errors(test)  # using it on test data changes nothing
    np.testing.assert_array_equal(rec.label_map_.values_.numpy(), before.numpy())
    # and a different test set gives the same map after refitting on the same training data
    other = _rec(labels="pca", label_dim=2).fit(train)
    other.errors([_exploration(2, 7, n=5)])
    np.testing.assert_array_equal(other.label_map_.values_.numpy(), before.numpy())


def test_bad_label_options(world):
    train, _ = world
    with pytest.raises(ValueError, match="labels"):
        _rec(labels="learned").fit(train)
    with pytest.raises(ValueError, match="label_dim"):
        _rec(labels="pca", label_dim=0).fit(train)
