"""Recognizers: scikit-learn conventions, known answers, batching, persistence, bad input."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from sklearn.base import clone
from sklearn.exceptions import NotFittedError

from iclap_torch.data import Exploration
from iclap_torch.recognizers import (
    BoWRecognizer,
    ICLAPRecognizer,
    ICPRecognizer,
    histogram_distance,
    load_recognizer,
    word_histograms,
)
from iclap_torch.registration import batched_icp, normalize_errors

# ------------------------------------------------------------------ a tiny synthetic world


def _pattern(kind: str, rng, n: int) -> np.ndarray:
    """(n, 14, 6) counts: a distinct contact pattern per kind, with noise and varying force."""
    f = np.zeros((n, 14, 6))
    force = rng.uniform(800, 2500, size=(n, 1, 1))
    if kind == "bar_rows":
        f[:, 6:8, :] = 1.0
    elif kind == "bar_cols":
        f[:, :, 2:4] = 1.0
    elif kind == "blob":
        f[:, 4:10, 1:5] = 1.0
    elif kind == "dot":
        f[:, 6:8, 2:4] = 1.0
    f = f * force + rng.uniform(0, 40, size=f.shape) + 20
    return np.clip(f, 0, 4095).astype(np.uint16)


_SHAPES = {
    # object id: (point generator, tactile pattern). Curves of different curvature, so that
    # no object is a rigidly moved part of another (point-to-point ICP would fit it exactly).
    1: (lambda r, n: np.c_[40 * np.cos(a := r.uniform(0, 2 * np.pi, n)), 40 * np.sin(a), np.zeros(n)], "bar_rows"),
    2: (lambda r, n: np.c_[r.uniform(0, 150, n), np.full(n, 5.0), np.full(n, 3.0)], "bar_cols"),
    3: (lambda r, n: np.c_[15 * np.cos(a := r.uniform(0, 2 * np.pi, n)), 15 * np.sin(a), np.full(n, 20.0)], "blob"),
}


def _exploration(oid: int, index: int, n: int = 40, pattern: str | None = None, points=None, seed: int = 0):
    rng = np.random.default_rng(1000 * oid + 10 * index + seed)
    gen, pat = _SHAPES.get(oid, _SHAPES[1])
    pos = gen(rng, n) if points is None else points
    return Exploration(
        object_id=oid,
        index=index,
        frames=_pattern(pattern or pat, rng, len(pos)),
        positions=pos,
        baseline=np.full((14, 6), 20, np.uint16),
    )


@pytest.fixture(scope="module")
def world():
    train = [_exploration(o, i) for o in _SHAPES for i in range(3)]
    test = [_exploration(o, 9, n=12) for o in _SHAPES]
    return train, test


HU = {"log_scale": True}  # heavy-tailed raw Hu values cluster poorly

ALL = [
    lambda: ICPRecognizer(),
    lambda: ICLAPRecognizer(descriptor="hu", descriptor_params=HU, k=3, n_init=2),
    lambda: BoWRecognizer(descriptor="hu", descriptor_params=HU, k=3, n_init=2),
]


# ------------------------------------------------------------------ scikit-learn conventions


@pytest.mark.parametrize("make", ALL)
def test_sklearn_conventions(make, world):
    rec = make()
    params = rec.get_params()
    c = clone(rec)
    assert c.get_params() == params and c is not rec
    rec.set_params(temperature=0.1)
    assert rec.temperature == 0.1
    with pytest.raises(NotFittedError):
        rec.predict(world[1])
    assert rec.fit(world[0]) is rec
    np.testing.assert_array_equal(rec.classes_, [1, 2, 3])
    assert not hasattr(clone(rec), "classes_")


@pytest.mark.parametrize("make", ALL)
def test_recognises_held_out_readings(make, world):
    train, test = world
    rec = make().fit(train)
    np.testing.assert_array_equal(rec.predict(test), [1, 2, 3])
    assert rec.score(test) == 1.0
    proba = rec.predict_proba(test)
    assert proba.shape == (3, 3)
    np.testing.assert_allclose(proba.sum(1), 1.0)
    np.testing.assert_array_equal(rec.classes_[proba.argmax(1)], rec.predict(test))


@pytest.mark.parametrize("make", ALL)
def test_batch_equals_one_by_one(make, world):
    train, test = world
    rec = make().fit(train)
    sets = [t.subset(np.arange(m)) for t in test for m in (1, 3, 12)]
    batched = rec.decision_function(sets)
    alone = np.concatenate([rec.decision_function([s]) for s in sets])
    np.testing.assert_allclose(batched, alone, rtol=1e-5, atol=1e-7)


@pytest.mark.parametrize("make", ALL[:2])
@pytest.mark.parametrize("init, prior", [("identity", None), ("multi", None), ("identity", 5.0)])
def test_scores_in_blocks_equal_one_call(make, init, prior, world, monkeypatch):
    """errors() registers the test sets in blocks of score_block_mb: exactly the scores of one block (also
    with a pose prior, whose penalty uses each block's transforms), and every registration call stays within
    the block size."""
    train, test = world
    rec = make().set_params(init=init, n_hypotheses=3, pose_prior_mm=prior).fit(train)
    sets = [t.subset(np.arange(m)) for t in test for m in (1, 3, 12)]
    whole = rec.decision_function(sets)
    M, D = rec.reference_clouds_.shape[0], rec.reference_clouds_.shape[2]
    K = 3 if init == "multi" else 1
    per_test = M * K * ((D * D + D + 1) * 4 + 9)
    assert rec._score_block(len(sets)) == len(sets)  # 64 MB hold these 9 test sets at once
    rec.score_block_mb = 2.5 * per_test / 2**20  # two test sets per block
    assert rec._score_block(len(sets)) == 2
    calls, register = [], rec._register_points
    monkeypatch.setattr(rec, "_register_points", lambda pts, *a: calls.append(len(pts)) or register(pts, *a))
    np.testing.assert_array_equal(rec.decision_function(sets), whole)
    assert calls == [2, 2, 2, 2, 1]
    rec.score_block_mb = 1e-9  # below one test set: one at a time
    assert rec._score_block(len(sets)) == 1


@pytest.mark.parametrize("make", ALL)
def test_save_load_round_trip(make, world, tmp_path):
    train, test = world
    rec = make().fit(train)
    path = rec.save(tmp_path / "model")
    assert path.suffix == ".npz"
    back = load_recognizer(path)
    assert type(back) is type(rec) and back.get_params() == rec.get_params()
    np.testing.assert_allclose(back.decision_function(test), rec.decision_function(test), rtol=1e-6, atol=1e-9)
    assert type(rec).load(path).get_params() == rec.get_params()
    with pytest.raises(ValueError, match="not a"):
        (ICPRecognizer if not isinstance(rec, ICPRecognizer) else BoWRecognizer).load(path)


def test_load_every_saved_class_in_a_fresh_process(world, tmp_path, fresh_load):
    """``load_recognizer`` needs no prior import of the class's module (the lazy class map)."""
    train, test = world
    sets = [t.subset(np.arange(m)) for t in test for m in (1, 5)]
    for make in ALL:
        rec = make().fit(train)
        path = rec.save(tmp_path / f"{type(rec).__name__}.npz")
        name, dec, before = fresh_load(path, sets)
        assert name == type(rec).__name__
        np.testing.assert_allclose(dec, rec.decision_function(sets), rtol=1e-6, atol=1e-9)
        assert "iclap_torch.recognizers.trained" not in before
    with pytest.raises(ValueError, match="unknown recognizer class"):
        from iclap_torch.recognizers.base import recognizer_class

        recognizer_class("NoSuchRecognizer")


# ------------------------------------------------------------------ known answers


def test_iclap_errors_are_normalised_icp_errors_of_labeled_clouds(world):
    train, test = world
    rec = ICLAPRecognizer(descriptor="hu", descriptor_params=HU, k=3, n_init=2, label_scale=2.5, dtype="float64").fit(
        train
    )

    # rebuild the 4D clouds by hand: w = label_scale * (label + 1)
    def cloud(exps):
        pts = []
        for e in exps:
            words = rec.codebook_.predict(rec._features([e])).numpy()
            pts.append(np.c_[e.positions, 2.5 * (words + 1.0)])
        return np.concatenate(pts)

    refs = [cloud([e for e in train if e.object_id == c]) for c in rec.classes_]
    P = max(len(r) for r in refs)
    target = torch.zeros(len(refs), P, 4, dtype=torch.float64)
    for i, r in enumerate(refs):
        target[i, : len(r)] = torch.as_tensor(r)
    tlen = torch.tensor([len(r) for r in refs])
    source = torch.as_tensor(np.stack([cloud([t]) for t in test]))
    expected = normalize_errors(batched_icp(source, target, None, tlen, transform="se3").error)
    np.testing.assert_allclose(rec.errors(test), expected.numpy(), rtol=1e-6, atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(rec.errors(test), axis=1), 1.0)
    np.testing.assert_allclose(rec.decision_function(test), -rec.errors(test))


def test_labels_separate_objects_that_positions_cannot():
    rng = np.random.default_rng(3)
    pts = np.c_[rng.uniform(0, 100, 60), rng.uniform(0, 30, 60), np.zeros(60)]
    # two objects, identical geometry, different touch appearance
    train = [_exploration(1, i, points=pts, pattern="bar_rows", seed=i) for i in range(2)]
    train += [_exploration(2, i, points=pts, pattern="dot", seed=i) for i in range(2)]
    test = [_exploration(1, 5, points=pts[:10], pattern="bar_rows"), _exploration(2, 5, points=pts[:10], pattern="dot")]
    icp = ICPRecognizer().fit(train)
    d = icp.decision_function(test)
    np.testing.assert_allclose(d[:, 0], d[:, 1], rtol=1e-5)  # geometry alone cannot tell them apart
    iclap = ICLAPRecognizer(descriptor="hu", descriptor_params=HU, k=2, n_init=2, label_scale=20.0).fit(train)
    np.testing.assert_array_equal(iclap.predict(test), [1, 2])


def test_auto_label_scale_is_chosen_on_training_data_only():
    rng = np.random.default_rng(3)

    def plate():  # the same kind of geometry for both objects, new points every exploration
        return np.c_[rng.uniform(0, 100, 60), rng.uniform(0, 30, 60), np.zeros(60)]

    train = [
        _exploration(o, i, points=plate(), pattern=p, seed=i)
        for o, p in ((1, "bar_rows"), (2, "dot"))
        for i in range(3)
    ]
    rec = ICLAPRecognizer(
        descriptor="hu",
        descriptor_params=HU,
        k=2,
        n_init=2,
        label_scale="auto",
        label_scale_grid=(1e-6, 20.0),
        label_scale_touches=(5,),
        label_scale_draws=10,
    ).fit(train)
    # geometry cannot tell the objects apart: only a visible label axis separates them in the inner folds
    assert rec.label_scale_ == 20.0
    assert rec.label_scale_scores_[20.0] > rec.label_scale_scores_[1e-6] + 0.2, rec.label_scale_scores_
    np.testing.assert_allclose(np.unique(rec.reference_clouds_[0, :180, 3].numpy()) % 20.0, 0.0, atol=1e-4)
    with pytest.raises(ValueError, match="two different indices"):
        ICLAPRecognizer(descriptor="hu", descriptor_params=HU, k=2, label_scale="auto").fit(
            [e for e in train if e.index == 0]
        )
    with pytest.raises(ValueError, match="label_scale"):
        ICLAPRecognizer(descriptor="hu", descriptor_params=HU, k=2, label_scale=-1.0).fit(train)


def test_multi_init_recovers_a_yaw_turned_object():
    rng = np.random.default_rng(5)
    L = np.r_[
        np.c_[rng.uniform(0, 100, 80), np.zeros(80), np.zeros(80)],
        np.c_[np.zeros(40), rng.uniform(0, 50, 40), np.zeros(40)],
    ]
    other = np.c_[rng.uniform(0, 60, 120), rng.uniform(0, 60, 120), np.zeros(120)]
    train = [_exploration(1, 0, points=L), _exploration(2, 0, points=other)]
    c = L.mean(0)
    turn = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])  # +90 degrees about z
    test = [_exploration(1, 1, points=(L - c) @ turn.T + c)]
    multi = ICPRecognizer(init="multi", n_hypotheses=4, dtype="float64").fit(train)
    res = multi.register(test)
    assert res.error[0, 0] < 1e-8  # the -90 degree hypothesis aligns it exactly
    assert multi.predict(test)[0] == 1
    ident = ICPRecognizer(init="identity", dtype="float64").fit(train)
    assert ident.register(test).error[0, 0] > 1.0


def test_bow_histograms_and_distances_against_numpy():
    words = torch.tensor([0, 1, 1, 2, 2, 2, 0])
    groups = torch.tensor([0, 0, 0, 1, 1, 1, 1])
    h = word_histograms(words, groups, 3, 3)
    np.testing.assert_allclose(h.numpy(), [[1 / 3, 2 / 3, 0], [1 / 4, 0, 3 / 4], [0, 0, 0]])
    a, b = h[:2], h[:2]
    np.testing.assert_allclose(
        histogram_distance(a, b, "l2").numpy(),
        [[0, np.sqrt(1 / 144 + 4 / 9 + 9 / 16)], [np.sqrt(1 / 144 + 4 / 9 + 9 / 16), 0]],
        atol=1e-12,
    )
    chi = (1 / 3 - 1 / 4) ** 2 / (1 / 3 + 1 / 4) + (2 / 3) + (3 / 4)
    assert histogram_distance(a, b, "chi2")[0, 1].item() == pytest.approx(chi)
    assert histogram_distance(a, b, "intersection")[0, 1].item() == pytest.approx(1 - 1 / 4)
    assert histogram_distance(a, b, "intersection")[0, 0].item() == pytest.approx(0.0)


@pytest.mark.parametrize("distance", ["l2", "chi2", "intersection"])
def test_bow_distances_all_work(distance, world):
    train, test = world
    rec = BoWRecognizer(descriptor="hu", descriptor_params=HU, k=3, n_init=2, distance=distance).fit(train)
    np.testing.assert_array_equal(rec.predict(test), [1, 2, 3])


def test_soft_labels_are_expected_label(world):
    train, test = world
    rec = ICLAPRecognizer(descriptor="hu", descriptor_params=HU, k=3, n_init=2, soft_labels=1e-4, dtype="float64").fit(
        train
    )
    hard = ICLAPRecognizer(descriptor="hu", descriptor_params=HU, k=3, n_init=2, dtype="float64").fit(train)
    # at a tiny temperature the expectation equals the hard label
    np.testing.assert_allclose(rec.errors(test), hard.errors(test), rtol=1e-5, atol=1e-9)


# ------------------------------------------------------------------ bad input


def test_bad_input(world):
    train, test = world
    with pytest.raises(ValueError, match="explorations: empty"):
        ICPRecognizer().fit([])
    with pytest.raises(ValueError, match="single Exploration"):
        ICPRecognizer().fit(train[0])
    with pytest.raises(ValueError, match=r"explorations\[1\]"):
        ICPRecognizer().fit([train[0], "nope"])
    with pytest.raises(ValueError, match="init"):
        ICPRecognizer(init="random").fit(train)
    with pytest.raises(ValueError, match="distance"):
        BoWRecognizer(descriptor="hu", k=3, distance="cosine").fit(train)
    with pytest.raises(ValueError, match="dtype"):
        ICPRecognizer(dtype="int8").fit(train)
    with pytest.raises(ValueError, match="device"):
        ICPRecognizer(device="nope").fit(train)
    with pytest.raises(ValueError, match="transform"):
        ICPRecognizer(transform="affine").fit(train)
    with pytest.raises(ValueError, match="max_iterations"):
        ICPRecognizer(max_iterations=-3).fit(train)
    with pytest.raises(ValueError, match="relative_tolerance"):
        ICPRecognizer(relative_tolerance=float("nan")).fit(train)
    rec = ICPRecognizer().fit(train)
    with pytest.raises(ValueError, match=r"test_sets\[0\].*no readings"):
        rec.predict([test[0].subset([])])
    with pytest.raises(ValueError, match="descriptor_params"):
        from iclap_torch.features import get_descriptor

        ICLAPRecognizer(descriptor=get_descriptor("hu"), descriptor_params={"log_scale": True}, k=3).fit(train)


@pytest.mark.parametrize("cls", [ICPRecognizer, BoWRecognizer])
def test_auto_temperature_is_calibrated_on_training_data(cls, world, tmp_path):
    train, test = world
    extra = {} if cls is ICPRecognizer else dict(descriptor="hu", descriptor_params=HU, k=3, n_init=2)
    rec = cls(temperature="auto", **extra).fit(train)
    grid = np.asarray(list(rec.temperature_nll_))
    assert grid.min() <= rec.temperature_ <= grid.max()
    assert rec.temperature_nll_[rec.temperature_] == min(rec.temperature_nll_.values())
    # held-out sets of several sizes: the calibrated temperature is close to the best one in hindsight
    sets = [t.subset(np.arange(m)) for t in test for m in (1, 3, 12)]
    truth = np.searchsorted(rec.classes_, [1, 1, 1, 2, 2, 2, 3, 3, 3])

    def nll(temperature):
        p = rec.set_params(temperature=temperature).fit(train).predict_proba(sets)
        return -np.mean(np.log(np.clip(p[np.arange(len(sets)), truth], 1e-300, None)))

    auto = -np.mean(
        np.log(
            np.clip(
                cls(temperature="auto", **extra).fit(train).predict_proba(sets)[np.arange(len(sets)), truth],
                1e-300,
                None,
            )
        )
    )
    hindsight = {t: nll(t) for t in (1e-3, 1e-2, 0.1, 1.0, 10.0)}
    assert auto <= min(hindsight.values()) + 0.05, (auto, hindsight)
    assert auto < hindsight[10.0] - 0.1
    rec = cls(temperature="auto", **extra).fit(train)
    back = load_recognizer(rec.save(tmp_path / "m"))
    assert back.temperature_ == rec.temperature_
    np.testing.assert_allclose(back.predict_proba(sets), rec.predict_proba(sets), rtol=1e-6)
    with pytest.raises(ValueError, match="two different indices"):
        cls(temperature="auto", **extra).fit([e for e in train if e.index == 0])
    with pytest.raises(ValueError, match="temperature"):
        cls(temperature=0.0, **extra).fit(train)
