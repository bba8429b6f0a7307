"""Shared features and codebooks (iclap_torch.fit_cache) and the stage profile (iclap_torch.profiling)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from iclap_torch import fit_cache
from iclap_torch.data import WTS_0614_34A, Exploration, ObjectInfo, TactileDataset
from iclap_torch.evaluation import leave_one_out, leave_one_out_many
from iclap_torch.profiling import profile, stage
from iclap_torch.recognizers import BoWRecognizer, ICLAPRecognizer


@pytest.fixture(scope="module")
def dataset():
    """4 objects x 3 explorations: positions around distinct centres, smooth random presses."""
    rng = np.random.default_rng(3)
    objs = [ObjectInfo(i + 1, f"obj{i + 1}") for i in range(4)]
    yy, xx = np.mgrid[0:14, 0:6]
    exps = []
    for o in objs:
        for k in range(3):
            T = 10 + int(rng.integers(0, 3))
            pos = rng.normal(0, 3.0, (T, 3)) + np.array([10.0 * o.id, 0, 0])
            cy, cx, s = rng.uniform(2, 12, T), rng.uniform(1, 5, T), rng.uniform(1, 3, T)
            img = np.exp(
                -((yy[None] - cy[:, None, None]) ** 2 + (xx[None] - cx[:, None, None]) ** 2) / s[:, None, None]
            )
            frames = (3000 * img * rng.uniform(0.3, 1.0, (T, 1, 1))).astype(np.uint16)
            exps.append(Exploration(o.id, k, frames, pos, baseline=np.zeros((14, 6), np.uint16)))
    return TactileDataset(WTS_0614_34A, objs, exps)


def _methods():
    return {
        "bow/hu": BoWRecognizer(descriptor="hu", k=6, n_init=1),
        "iclap/hu": ICLAPRecognizer(descriptor="hu", k=6, n_init=1, label_scale="auto", label_scale_grid=(0.5, 2.0)),
        "iclap-ordered/hu": ICLAPRecognizer(descriptor="hu", k=6, n_init=1, labels="ordered"),
        "bow/raw": BoWRecognizer(descriptor="raw", k=6, n_init=1),
    }


def test_shared_fits_give_the_same_results_as_recomputing(dataset, monkeypatch):
    from iclap_torch.codebook import Codebook

    fits = []
    original = Codebook.fit
    monkeypatch.setattr(Codebook, "fit", lambda self, X, y=None: fits.append(1) or original(self, X, y))
    kwargs = dict(touches=[1, 3], repeats=2, seed=1, keep_scores=True, progress=False)
    plain = leave_one_out(dataset, _methods(), share_fits=False, **kwargs)
    n_plain = len(fits)
    fits.clear()
    shared = leave_one_out(dataset, _methods(), **kwargs)
    for name in plain.methods:
        np.testing.assert_array_equal(shared.predictions[name], plain.predictions[name])
        np.testing.assert_array_equal(shared.scores[name], plain.scores[name])  # bit for bit
    # per fold: 4 methods, 3 of them with the hu descriptor -> 2 codebooks (hu, raw) instead of 4
    folds = len(plain.folds)
    assert n_plain == 4 * folds and len(fits) == 2 * folds


def test_cache_keys_separate_what_differs(dataset):
    exps = dataset.explorations[:4]
    a = BoWRecognizer(descriptor="zernike", k=4, n_init=1)
    b = BoWRecognizer(descriptor="zernike", descriptor_params={"degree": 4}, k=4, n_init=1)
    c = BoWRecognizer(descriptor="zernike", k=5, n_init=1)
    with fit_cache.shared_fits() as cache:
        a.fit(exps)
        b.fit(exps)  # other descriptor parameters: other features
        c.fit(exps)  # same features, other k: another codebook
        a2 = BoWRecognizer(descriptor="zernike", k=4, n_init=1).fit(exps)  # all shared
        fa = a._features(dataset.explorations[4:6])  # other readings: computed
    assert cache.misses == {"features": 3, "codebook": 3}
    assert cache.hits["features"] >= 2 and cache.hits["codebook"] == 1
    assert a.codebook_.cluster_centers_.shape[0] == 4 and c.codebook_.cluster_centers_.shape[0] == 5
    assert b.histograms_.shape == (len(a.classes_), 4)
    torch.testing.assert_close(a2.codebook_.cluster_centers_, a.codebook_.cluster_centers_, rtol=0, atol=0)
    assert a2.codebook_ is not a.codebook_  # a copy: changing one changes no other
    a2.codebook_.cluster_centers_ += 1.0
    assert not torch.equal(a2.codebook_.cluster_centers_, a.codebook_.cluster_centers_)
    torch.testing.assert_close(fa, a._features(dataset.explorations[4:6]), rtol=0, atol=0)
    assert fit_cache.active_cache() is None  # nothing outside the block


def test_explorations_digest_sees_frames_and_baselines(dataset):
    e = dataset.explorations[0]
    d0 = fit_cache.explorations_digest([e])
    assert d0 == fit_cache.explorations_digest([e.subset(np.arange(len(e)))])
    f = e.subset(np.arange(len(e)))
    f.frames = f.frames.copy()
    f.frames[0, 0, 0] += 1
    assert fit_cache.explorations_digest([f]) != d0
    g = e.subset(np.arange(len(e)))
    g.baseline = None if e.baseline is not None else np.ones(e.frames.shape[1:], e.frames.dtype)
    assert fit_cache.explorations_digest([g]) != d0
    assert fit_cache.explorations_digest([e, e]) != d0


def test_learned_descriptors_are_not_shared():
    from iclap_torch.features.learned import LearnedDescriptor

    assert LearnedDescriptor.deterministic is False


def test_fit_cache_rejects_bad_arguments():
    with pytest.raises(ValueError, match="^max_mb"):
        fit_cache.FitCache(max_mb=0)
    with pytest.raises(ValueError, match="^cache"):
        with fit_cache.shared_fits(cache="x"):
            pass


def test_profile_nests_stages_and_splits_self_time():
    import time

    with stage("unrecorded"):  # no profile active: nothing happens
        pass
    with profile() as prof:
        for _ in range(2):
            with stage("a"), stage("fit"):
                time.sleep(0.01)
                with stage("k-means"):
                    time.sleep(0.02)
        with stage("b"), stage("fit"), stage("k-means"):
            time.sleep(0.01)
    assert set(prof.totals) == {
        ("a",),
        ("a", "fit"),
        ("a", "fit", "k-means"),
        ("b",),
        ("b", "fit"),
        ("b", "fit", "k-means"),
    }
    assert prof.totals[("a", "fit", "k-means")][1] == 2
    assert prof.self_seconds(("a", "fit")) == pytest.approx(
        prof.totals[("a", "fit")][0] - prof.totals[("a", "fit", "k-means")][0]
    )
    rows = prof.by_stage(skip=1)
    assert rows["fit / k-means"][1] == 3  # both methods' k-means in one row
    assert rows["fit / k-means"][0] >= 0.05
    text = prof.markdown()
    assert "| fit / k-means |" in text and "**total**" in text
    d = prof.to_dict()
    assert d["wall_s"] >= 0.06 and len(d["stages"]) == 6


def test_confusion_drawn_once_for_png_and_tensorboard(dataset, tmp_path, monkeypatch):
    from matplotlib.image import imread
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    from iclap_torch.evaluation import plot_confusion, render_figure, save_image, tensorboard, write_tensorboard
    from iclap_torch.recognizers import ICPRecognizer

    res = leave_one_out(dataset, {"icp": ICPRecognizer()}, touches=[2], repeats=1, progress=False)
    img = render_figure(plot_confusion(res, "icp"), dpi=80)
    assert img.dtype == np.uint8 and img.ndim == 3 and img.shape[2] == 4
    back = imread(save_image(img, tmp_path / "c.png"))
    np.testing.assert_array_equal((back * 255).round().astype(np.uint8), img)
    with pytest.raises(ValueError, match="^image"):
        save_image(img[..., 0], tmp_path / "x.png")

    def no_redraw(*a, **k):
        raise AssertionError("confusion drawn again")

    monkeypatch.setattr(tensorboard, "plot_confusion", no_redraw)
    write_tensorboard(res, tmp_path / "tb", confusion_images={"icp": img})
    ea = EventAccumulator(str(tmp_path / "tb"), size_guidance={"images": 0})
    ea.Reload()
    assert "confusion/icp" in ea.Tags()["images"]
    assert ea.Images("confusion/icp")[0].width == img.shape[1]


def test_confusion_images_equal_drawing_each_figure(dataset):
    """confusion_images (one background, blitted image + frame + title per method) gives every method the
    pixels of render_figure(plot_confusion(...)), also at another m and dpi."""
    from iclap_torch.evaluation import confusion_images, plot_confusion, render_figure

    res = leave_one_out(dataset, _methods(), touches=[1, 3], repeats=2, progress=False)
    for m, dpi in ((None, 120), (1, 80)):
        fast = confusion_images(res, m=m, dpi=dpi)
        assert list(fast) == res.methods
        for method in res.methods:
            slow = render_figure(plot_confusion(res, method, m), dpi=dpi)
            np.testing.assert_array_equal(fast[method], slow)
    assert list(confusion_images(res, ["bow/raw"])) == ["bow/raw"] and confusion_images(res, []) == {}


def test_fit_cache_clear_and_memory_bound():
    cache = fit_cache.FitCache(max_mb=1)
    big = torch.zeros(2**18 + 1)  # just over 1 MB: returned, not kept
    assert cache.features(("a",), lambda: big) is big
    small = torch.arange(10.0)
    cache.features(("b",), lambda: small)
    assert torch.equal(cache.features(("b",), lambda: torch.zeros(1)), small)
    assert cache.hits["features"] == 1 and cache.misses["features"] == 2
    cache.clear()
    assert torch.equal(cache.features(("b",), lambda: torch.ones(1)), torch.ones(1))


def test_folds_in_worker_processes_give_identical_results(dataset):
    """leave_one_out(n_jobs=2): the folds run in two worker processes; draws, predictions and scores are those
    of the one-process run, bit for bit, and the active profile receives the workers' stages and CPU time."""
    kwargs = dict(touches=[1, 3], repeats=2, seed=1, keep_scores=True, progress=False)
    one = leave_one_out(dataset, _methods(), **kwargs)
    with profile() as prof:
        two = leave_one_out(dataset, _methods(), n_jobs=2, **kwargs)
    for col in ("fold", "object_id", "m", "repeat", "size"):
        np.testing.assert_array_equal(getattr(two, col), getattr(one, col))
    for name in one.methods:
        np.testing.assert_array_equal(two.predictions[name], one.predictions[name])
        np.testing.assert_array_equal(two.scores[name], one.scores[name])
        assert len(two.timings[name]["fit_s"]) == len(one.folds)
    # the last round's folds ran as groups of the methods that share features (merged back per fold)
    from iclap_torch.evaluation.protocol import _sharing_groups

    assert _sharing_groups(_methods()) == [["bow/hu", "iclap/hu", "iclap-ordered/hu"], ["bow/raw"]]
    fits = {p: v for p, v in prof.totals.items() if p[-1] == "fit"}
    assert sum(v[1] for v in fits.values()) == len(one.methods) * len(one.folds)  # every fold's fits, merged
    assert prof.worker_cpu_s > 0 and prof.cpu_s >= prof.worker_cpu_s


def test_leave_one_out_many_in_one_pool_equals_each_dataset_alone(dataset):
    """leave_one_out_many: every (dataset, fold) task in one pool of 2 workers; each result is the one-process
    leave_one_out of that dataset (rows, predictions, scores, skipped draws), in the order of the datasets."""
    other = dataset.filter(object_ids=dataset.object_ids[:2])
    kwargs = dict(touches=[1, 3], repeats=2, seed=3, keep_scores=True, progress=False)
    alone = [leave_one_out(ds, _methods(), **kwargs) for ds in (dataset, other)]
    many = leave_one_out_many([dataset, other], _methods(), n_jobs=2, **kwargs)
    assert len(many) == 2
    for a, b in zip(many, alone):
        assert a.folds == b.folds and list(a.classes) == list(b.classes) and a.skipped == b.skipped
        for col in ("fold", "object_id", "m", "repeat", "size", "draw_key"):
            np.testing.assert_array_equal(getattr(a, col), getattr(b, col))
        for name in b.methods:
            np.testing.assert_array_equal(a.predictions[name], b.predictions[name])
            np.testing.assert_array_equal(a.scores[name], b.scores[name])
    assert set(many[1].object_id) == set(other.object_ids)
    sequential = leave_one_out_many([dataset, other], _methods(), n_jobs=1, **kwargs)
    for name in alone[1].methods:
        np.testing.assert_array_equal(sequential[1].predictions[name], alone[1].predictions[name])


def test_leave_one_out_many_rejects_bad_datasets(dataset):
    with pytest.raises(ValueError, match="^datasets: expected a non-empty sequence"):
        leave_one_out_many(dataset, _methods(), touches=[1], repeats=1, progress=False)
    with pytest.raises(ValueError, match="^datasets: expected a non-empty sequence"):
        leave_one_out_many([], _methods(), touches=[1], repeats=1, progress=False)
    with pytest.raises(ValueError, match=r"^datasets\[1\]: expected a TactileDataset"):
        leave_one_out_many([dataset, "x"], _methods(), touches=[1], repeats=1, progress=False)
    with pytest.raises(ValueError, match=r"^folds: exploration indices \[7\] not in datasets\[0\]"):
        leave_one_out_many([dataset], _methods(), touches=[1], repeats=1, folds=[7], progress=False)


@pytest.mark.parametrize("bad", [0, -2, 1.5, True, "2"])
def test_leave_one_out_rejects_bad_n_jobs(dataset, bad):
    with pytest.raises(ValueError, match="^n_jobs: expected a positive integer or -1"):
        leave_one_out(dataset, _methods(), touches=[1], repeats=1, n_jobs=bad, progress=False)


def test_confusion_of_many_objects_has_a_fixed_size():
    """999 objects at one labelled row each would be a 38,000-pixel square image (several GB, it killed the
    999-object study); above MAX_LABELLED_CLASSES the figure has a fixed size, the blitted images still equal
    drawing each figure, and the matrix is the counts' (every true object's row sums to 1)."""
    from iclap_torch.evaluation import EvaluationResult, confusion_images, plot_confusion, render_figure
    from iclap_torch.evaluation.plots import MAX_LABELLED_CLASSES, _confusion_matrix

    n = 300
    assert n > MAX_LABELLED_CLASSES
    rng = np.random.default_rng(0)
    truth = np.repeat(np.arange(n), 2)
    preds = {"a": np.where(rng.random(2 * n) < 0.7, truth, rng.integers(0, n, 2 * n)), "b": truth.copy()}
    res = EvaluationResult(
        methods=["a", "b"],
        classes=np.arange(n),
        class_names=[f"random_{i}" for i in range(n)],
        touches=[5],
        folds=[0],
        fold=np.zeros(2 * n, np.int64),
        object_id=truth,
        m=np.full(2 * n, 5),
        repeat=np.tile([0, 1], n),
        size=np.full(2 * n, 5),
        predictions=preds,
    )
    fast = confusion_images(res, dpi=60)
    for method in ("a", "b"):
        slow = render_figure(plot_confusion(res, method), dpi=60)
        assert slow.shape[:2] == (600, 660)  # 10 x 11 in at 60 dpi, whatever n is
        np.testing.assert_array_equal(fast[method], slow)
    np.testing.assert_allclose(_confusion_matrix(res, "a", 5, True).sum(1), 1.0)
    np.testing.assert_array_equal(_confusion_matrix(res, "b", 5, True), np.eye(n))
