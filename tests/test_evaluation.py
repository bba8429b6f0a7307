"""Tests of the leave-one-out protocol, EvaluationResult, Table I, plots and TensorBoard output.

Stand-in recognizers (defined here) follow the recognizers' protocol:
fit(list[Exploration]) -> self, decision_function(list[Exploration]) ->
(B, n_classes) higher-is-better, classes_.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from sklearn.base import BaseEstimator, ClassifierMixin

from iclap_torch.data import WTS_0614_34A, Exploration, ObjectInfo, TactileDataset
from iclap_torch.evaluation import (
    EvaluationResult,
    draw_rng,
    draw_test_sets,
    format_table1_markdown,
    leave_one_out,
    plot_confusion,
    plot_rates,
    write_tensorboard,
)


# -- stand-in recognizers ---------------------------------------------------------------
class NearestMean(ClassifierMixin, BaseEstimator):
    """Predicts the object whose mean training position is nearest to the test set's mean."""

    def __init__(self, scale: float = 1.0):
        self.scale = scale

    def fit(self, explorations, y=None):
        ids = sorted({e.object_id for e in explorations})
        self.classes_ = np.array(ids)
        self.means_ = np.stack(
            [np.concatenate([e.positions for e in explorations if e.object_id == i]).mean(0) for i in ids]
        )
        return self

    def decision_function(self, test_sets):
        q = np.stack([t.positions.mean(0) for t in test_sets])
        return -self.scale * np.linalg.norm(q[:, None, :] - self.means_[None], axis=-1)


def _key(frame, pos):
    return frame.tobytes() + np.asarray(pos).tobytes()


class Memoriser(ClassifierMixin, BaseEstimator):
    """Stores the exact training readings; votes by exact match (no match: all zero -> classes_[0]).

    With ``cheat`` set to a dataset it memorises *all* readings of that dataset
    (a leak of the test readings), which must give 100 %.
    """

    def __init__(self, cheat=None):
        self.cheat = cheat

    def fit(self, explorations, y=None):
        self.classes_ = np.array(sorted({e.object_id for e in explorations}))
        source = explorations if self.cheat is None else self.cheat.explorations
        self.table_ = {_key(f, p): e.object_id for e in source for f, p in zip(e.frames, e.positions)}
        return self

    def decision_function(self, test_sets):
        index = {c: j for j, c in enumerate(self.classes_)}
        out = np.zeros((len(test_sets), len(self.classes_)))
        for b, t in enumerate(test_sets):
            for f, p in zip(t.frames, t.positions):
                oid = self.table_.get(_key(f, p))
                if oid is not None:
                    out[b, index[oid]] += 1
        return out


class MeanXThreshold(ClassifierMixin, BaseEstimator):
    """Object 1 if the mean x of the test set is < 1.5 mm, else object 2 (fit only sets classes_)."""

    def fit(self, explorations, y=None):
        self.classes_ = np.array([1, 2])
        return self

    def decision_function(self, test_sets):
        x = np.array([t.positions[:, 0].mean() for t in test_sets])
        return np.stack([(x < 1.5).astype(float), (x >= 1.5).astype(float)], axis=1)


_SEEN: dict[str, list] = {}


class Recorder(ClassifierMixin, BaseEstimator):
    """Records a fingerprint of every test set it is given under ``tag``; predicts classes_[0]."""

    def __init__(self, tag: str = "a"):
        self.tag = tag

    def fit(self, explorations, y=None):
        self.classes_ = np.array(sorted({e.object_id for e in explorations}))
        _SEEN.setdefault(self.tag + "/fit", []).append(sorted({(e.object_id, e.index) for e in explorations}))
        return self

    def decision_function(self, test_sets):
        _SEEN.setdefault(self.tag, []).extend(
            (t.object_id, t.index, t.positions.tobytes(), t.frames.tobytes()) for t in test_sets
        )
        return np.zeros((len(test_sets), len(self.classes_)))


# -- datasets ----------------------------------------------------------------------------
def random_dataset(num_objects=4, explorations=3, readings=12, seed=0, spread=3.0):
    """Objects at distinct centres (10 mm apart on x) with Gaussian positions and random frames."""
    rng = np.random.default_rng(seed)
    objs = [ObjectInfo(i + 1, f"obj{i + 1}") for i in range(num_objects)]
    exps = []
    for o in objs:
        for k in range(explorations):
            T = readings + int(rng.integers(0, 3))
            pos = rng.normal(0, spread, (T, 3)) + np.array([10.0 * o.id, 0, 0])
            frames = rng.integers(0, 4096, (T, 14, 6))
            exps.append(Exploration(o.id, k, frames, pos, baseline=np.zeros((14, 6))))
    return TactileDataset(WTS_0614_34A, objs, exps)


def threshold_dataset():
    """The hand-computed case: 2 objects, 3 explorations of 3 readings, x chosen per reading."""
    xs = {
        (1, 0): [1, 1, 1],
        (1, 1): [1, 2, 2],
        (1, 2): [1, 1, 1],
        (2, 0): [2, 2, 2],
        (2, 1): [2, 2, 2],
        (2, 2): [1, 1, 2],
    }
    rng = np.random.default_rng(1)
    exps = []
    for (oid, k), x in xs.items():
        pos = np.zeros((3, 3))
        pos[:, 0] = x
        exps.append(Exploration(oid, k, rng.integers(0, 4096, (3, 14, 6)), pos))
    return TactileDataset(WTS_0614_34A, [ObjectInfo(1, "one"), ObjectInfo(2, "two")], exps)


# -- protocol ----------------------------------------------------------------------------
def test_no_leakage_memoriser_is_at_chance_on_held_out_folds():
    ds = random_dataset(num_objects=5, explorations=3)
    res = leave_one_out(ds, {"memo": Memoriser()}, touches=[1, 3, 8], repeats=4, seed=0, progress=False)
    # No held-out reading was seen in training: no match, constant prediction classes_[0]
    assert np.all(res.predictions["memo"] == 1)
    for _m, r in res.rates()["memo"].items():
        assert r == pytest.approx(1 / 5)
    # Positive control: if the test readings leak into the memory, it is perfect.
    leak = leave_one_out(ds, {"memo": Memoriser(cheat=ds)}, touches=[1, 3, 8], repeats=4, seed=0, progress=False)
    assert all(r == 1.0 for r in leak.rates()["memo"].values())


def test_training_excludes_held_out_exploration_and_labels_are_hidden():
    ds = random_dataset(num_objects=3, explorations=4)
    _SEEN.clear()
    leave_one_out(ds, {"rec": Recorder("x")}, touches=[2], repeats=3, seed=0, progress=False)
    seen = _SEEN["x"]
    assert len(seen) == 4 * 3 * 3  # folds x objects x repeats
    assert {(s[0], s[1]) for s in seen} == {(-1, -1)}
    # fold f trains on every exploration except index f of every object
    fits = _SEEN["x/fit"]
    assert fits == [sorted((o, k) for o in (1, 2, 3) for k in range(4) if k != f) for f in range(4)]
    # and its test readings are those of exploration f
    held = {f: {p.tobytes() for e in ds.explorations if e.index == f for p in e.positions} for f in range(4)}
    per_fold = len(seen) // 4
    for f in range(4):
        for s in seen[f * per_fold : (f + 1) * per_fold]:
            rows = np.frombuffer(s[2]).reshape(-1, 3)
            assert all(r.tobytes() in held[f] for r in rows)


def test_estimators_are_cloned_not_fitted_in_place():
    ds = random_dataset()
    est = NearestMean()
    res = leave_one_out(ds, {"nm": est}, touches=[1, 2], repeats=2, progress=False)
    assert not hasattr(est, "classes_")
    assert res.methods == ["nm"] and res.folds == [0, 1, 2]
    assert len(res.timings["nm"]["fit_s"]) == 3 and len(res.timings["nm"]["predict_s"]) == 3
    assert all(t >= 0 for t in res.timings["nm"]["fit_s"])


def test_same_draws_for_every_method_and_reproducible():
    ds = random_dataset(num_objects=3, explorations=3, readings=15)
    _SEEN.clear()
    leave_one_out(ds, {"a": Recorder("a"), "b": Recorder("b")}, touches=[1, 4], repeats=3, seed=7, progress=False)
    assert _SEEN["a"] == _SEEN["b"]
    first = list(_SEEN["a"])
    _SEEN.clear()
    leave_one_out(ds, {"a": Recorder("a")}, touches=[1, 4], repeats=3, seed=7, progress=False)
    assert _SEEN["a"] == first
    _SEEN.clear()
    leave_one_out(ds, {"a": Recorder("a")}, touches=[1, 4], repeats=3, seed=8, progress=False)
    assert _SEEN["a"] != first
    # draws of one m do not depend on the other touch counts evaluated
    r1 = leave_one_out(ds, {"nm": NearestMean()}, touches=[4], repeats=3, seed=7, progress=False)
    r2 = leave_one_out(ds, {"nm": NearestMean()}, touches=[1, 4], repeats=3, seed=7, progress=False)
    sel = r2.m == 4
    np.testing.assert_array_equal(r1.predictions["nm"], r2.predictions["nm"][sel])
    np.testing.assert_array_equal(r1.object_id, r2.object_id[sel])


def test_rates_equal_hand_computed_case():
    ds = threshold_dataset()
    res = leave_one_out(ds, {"thr": MeanXThreshold()}, touches=[3, 4], repeats=2, seed=0, progress=False)
    # m=3 takes the whole exploration: fold 0 -> 2/2, fold 1 -> 1/2 (obj 1: mean x 5/3), fold 2 -> 1/2 (obj 2: 4/3)
    fr = res.fold_rates()["thr"][3]
    np.testing.assert_allclose(fr, [1.0, 0.5, 0.5])
    assert res.rates()["thr"] == {3: pytest.approx(2 / 3)}  # m=4 is skipped: explorations have 3 readings
    assert res.rate_std()["thr"][3] == pytest.approx(math.sqrt(1 / 18))
    assert res.rate_range()["thr"][3] == (0.5, 1.0)
    assert len(res.skipped) == 6 and {s["m"] for s in res.skipped} == {4}
    np.testing.assert_array_equal(res.confusion("thr", 3), [[4, 2], [2, 4]])  # 2 repeats each
    # clip: m=4 uses the 3 readings, so it equals m=3
    clip = leave_one_out(ds, {"thr": MeanXThreshold()}, touches=[3, 4], repeats=2, too_short="clip", progress=False)
    assert clip.rates()["thr"][4] == pytest.approx(2 / 3) and not clip.skipped
    assert set(clip.size[clip.m == 4].tolist()) == {3}


def test_rates_match_a_naive_count():
    ds = random_dataset(num_objects=4, explorations=3, spread=8.0)
    res = leave_one_out(ds, {"nm": NearestMean()}, touches=[1, 2, 5], repeats=5, seed=3, progress=False)
    assert res.num_draws == 3 * 4 * 3 * 5
    for m in (1, 2, 5):
        per_fold = []
        for f in (0, 1, 2):
            rows = [i for i in range(res.num_draws) if res.fold[i] == f and res.m[i] == m]
            per_fold.append(sum(res.predictions["nm"][i] == res.object_id[i] for i in rows) / len(rows))
        assert res.rates()["nm"][m] == pytest.approx(np.mean(per_fold))
    rates = res.rates()["nm"]
    assert 0.0 < rates[1] < rates[5] <= 1.0  # more touches, better mean estimate


def test_predictions_match_predict_of_a_fitted_clone():
    ds = random_dataset(num_objects=3, explorations=3, spread=8.0)
    res = leave_one_out(
        ds, {"nm": NearestMean()}, touches=[2], repeats=4, seed=5, folds=[1], keep_scores=True, progress=False
    )
    est = NearestMean().fit([e for e in ds.explorations if e.index != 1])
    test = sorted((e for e in ds.explorations if e.index == 1), key=lambda e: e.object_id)
    sets = [e.subset(i) for e in test for i in draw_test_sets(len(e), 2, 4, draw_rng(5, 1, e.object_id, 2))]
    np.testing.assert_allclose(res.scores["nm"], est.decision_function(sets))
    np.testing.assert_array_equal(res.predictions["nm"], est.classes_[np.argmax(est.decision_function(sets), 1)])


def test_leave_one_out_bad_arguments():
    ds = random_dataset()
    with pytest.raises(ValueError, match="recognizers"):
        leave_one_out(ds, {}, progress=False)
    with pytest.raises(ValueError, match="touches"):
        leave_one_out(ds, {"nm": NearestMean()}, touches=[0, 1], progress=False)
    with pytest.raises(ValueError, match="repeats"):
        leave_one_out(ds, {"nm": NearestMean()}, repeats=0, progress=False)
    with pytest.raises(ValueError, match="sampling"):
        leave_one_out(ds, {"nm": NearestMean()}, sampling="all", progress=False)
    with pytest.raises(ValueError, match="too_short"):
        leave_one_out(ds, {"nm": NearestMean()}, too_short="pad", progress=False)
    with pytest.raises(ValueError, match="folds"):
        leave_one_out(ds, {"nm": NearestMean()}, folds=[7], progress=False)
    with pytest.raises(ValueError, match="dataset"):
        leave_one_out(ds.filter(indices=[0]), {"nm": NearestMean()}, progress=False)
    with pytest.raises(ValueError, match="dataset"):
        leave_one_out([1, 2], {"nm": NearestMean()}, progress=False)


# -- EvaluationResult --------------------------------------------------------------------
def test_json_round_trip_is_exact(tmp_path):
    ds = random_dataset(num_objects=3, explorations=3)
    res = leave_one_out(
        ds,
        {"bow/zernike": NearestMean(), "icp": NearestMean(2.0)},
        touches=[1, 3],
        repeats=2,
        keep_scores=True,
        progress=False,
    )
    res.meta["note"] = {"x": [1, 2.5, None]}
    path = res.to_json(tmp_path / "results.json")
    back = EvaluationResult.from_json(path)
    assert back.to_dict() == res.to_dict()
    for name in ("fold", "object_id", "m", "repeat", "size", "classes"):
        a, b = getattr(res, name), getattr(back, name)
        assert a.dtype == b.dtype and np.array_equal(a, b)
    assert np.array_equal(back.scores["icp"], res.scores["icp"])
    assert back.rates() == res.rates()
    with pytest.raises(ValueError, match="doc"):
        EvaluationResult.from_dict({"format": "something else"})
    for key, bad in (("folds", [2, 1, 0]), ("touches", [3, 1]), ("touches", [1, 1, 3])):
        d = res.to_dict()
        d[key] = bad
        with pytest.raises(ValueError, match=f"{key}: expected strictly increasing"):  # rates() used to be {}
            EvaluationResult.from_dict(d)


def make_result(rates: dict[str, dict[int, float]], draws: int = 10) -> EvaluationResult:
    """One fold, ``draws`` draws per m (true id 1; the first round(rate*draws) are correct)."""
    touches = sorted({m for d in rates.values() for m in d})
    m = np.repeat(touches, draws)
    preds = {}
    for method, d in rates.items():
        p = []
        for t in touches:
            k = int(round(d[t] * draws))
            p += [1] * k + [2] * (draws - k)
        preds[method] = np.array(p)
    n = len(m)
    return EvaluationResult(
        methods=list(rates),
        classes=[1, 2],
        class_names=["a", "b"],
        touches=touches,
        folds=[0],
        fold=np.zeros(n, int),
        object_id=np.ones(n, int),
        m=m,
        repeat=np.tile(np.arange(draws), len(touches)),
        size=m,
        predictions=preds,
    )


def test_table1_on_a_hand_made_result():
    res = make_result(
        {
            "bow/zernike": {1: 0.5, 2: 0.7, 3: 0.8},
            "icp": {1: 0.2, 2: 0.6, 3: 0.9},
            "iclap/zernike": {1: 0.5, 2: 0.9, 3: 0.9},
            "bow/hu": {1: 0.1, 2: 0.3, 3: 0.4},
        }
    )
    assert res.rates()["icp"] == {1: pytest.approx(0.2), 2: pytest.approx(0.6), 3: pytest.approx(0.9)}
    rows = {r["descriptor"]: r for r in res.table1()}
    z = rows["zernike"]
    assert (z["bow"], z["bow_m"]) == (pytest.approx(0.8), 3)
    assert (z["iclap"], z["iclap_m"]) == (pytest.approx(0.9), 2)  # tie at m=2 and 3: the smaller m
    assert (z["icp"], z["icp_m"]) == (pytest.approx(0.9), 3)
    assert (z["improvement"], z["improvement_m"]) == (pytest.approx(0.2), 2)
    assert (z["improvement_vs_bow"], z["improvement_vs_bow_m"]) == (pytest.approx(0.2), 2)
    assert (z["improvement_vs_icp"], z["improvement_vs_icp_m"]) == (pytest.approx(0.3), 1)
    h = rows["hu"]
    assert h["bow"] == pytest.approx(0.4) and h["iclap"] is None and h["improvement"] is None
    md = format_table1_markdown(res.table1(), paper={"zernike": (73.40, 85.36, 18.00)})
    assert "| Zernike moment | 80.00% (m=3) | 90.00% (m=2) | 90.00% (m=3) | +20.00 (m=2)" in md
    assert "85.36%" in md and "Hu's moment" in md
    # descriptor_of_method regroups methods
    rows = res.table1(descriptor_of_method={"bow/hu": "zernike_b", "iclap/zernike": "zernike_b"})
    assert {r["descriptor"] for r in rows} == {"zernike", "zernike_b"}
    two_icp = make_result({"bow/a": {1: 0.5}, "icp/x": {1: 0.5}, "icp/y": {1: 0.5}})
    with pytest.raises(ValueError, match="icp_method"):
        two_icp.table1()
    assert two_icp.table1(icp_method="icp/y")[0]["icp_method"] == "icp/y"


def test_confusion_and_bad_method():
    res = make_result({"bow/zernike": {1: 0.3, 2: 0.8}})
    np.testing.assert_array_equal(res.confusion("bow/zernike"), [[8, 2], [0, 0]])
    np.testing.assert_array_equal(res.confusion("bow/zernike", 1), [[3, 7], [0, 0]])
    with pytest.raises(ValueError, match="method"):
        res.confusion("iclap/zernike")
    with pytest.raises(ValueError, match="m:"):
        res.confusion("bow/zernike", 5)
    md = res.rates_markdown()
    assert "| bow/zernike | 30.0 ± 0.0 | 80.0 ± 0.0 |" in md


def test_plots_and_tensorboard(tmp_path):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator
    from tensorboard.plugins.hparams import plugin_data_pb2

    ds = random_dataset(num_objects=3, explorations=3)
    res = leave_one_out(
        ds,
        {"bow/zernike": NearestMean(), "icp": NearestMean(), "iclap/zernike": NearestMean()},
        touches=[1, 2, 4],
        repeats=2,
        progress=False,
    )
    fig = plot_rates(res, spread="range", title="t")
    ax = fig.axes[0]
    assert [l.get_label() for l in ax.lines] == ["BoW (Zernike moment)", "ICP", "iCLAP (Zernike moment)"]
    np.testing.assert_allclose(ax.lines[1].get_ydata(), [100 * res.rates()["icp"][m] for m in (1, 2, 4)])
    fig = plot_confusion(res, "icp")
    assert fig.axes[0].images[0].get_array().shape == (3, 3)
    write_tensorboard(
        res,
        tmp_path,
        {"descriptor": {"name": "zernike"}, "codebook": {"k": 5}, "x": None},
        embedding=(np.random.rand(6, 4), ["a"] * 6),
    )
    ea = EventAccumulator(str(tmp_path), size_guidance={"images": 0, "scalars": 0, "tensors": 0})
    ea.Reload()
    tags = ea.Tags()
    assert {"recognition_rate/icp", "recognition_rate/bow/zernike", "hparam/iclap_rate@4"} <= set(tags["scalars"])
    assert [e.step for e in ea.Scalars("recognition_rate/icp")] == [1, 2, 4]
    assert ea.Scalars("recognition_rate/icp")[-1].value == pytest.approx(res.rates()["icp"][4])
    assert "confusion/iclap/zernike" in tags["images"]
    content = ea.PluginTagToContent("hparams")
    ssi = plugin_data_pb2.HParamsPluginData.FromString(content["_hparams_/session_start_info"]).session_start_info
    assert ssi.hparams["codebook.k"].number_value == 5 and ssi.hparams["x"].string_value == "None"
    assert ssi.hparams["descriptor.name"].string_value == "zernike"
    assert (tmp_path / "projector_config.pbtxt").exists()


def test_plot_rates_gives_every_line_its_own_look():
    """Methods of families without a fixed style (label geometries, learned) and two methods of one family
    get distinct colour/marker pairs (they used to fall back to the colour cycle and repeat BoW's blue)."""
    methods = ["icp", "bow/zernike", "bow/tactile_sift", "iclap/zernike", "iclap-ordered/zernike", "iclap-pca/zernike"]
    rates = {m: {1: 0.1 + 0.1 * i, 5: 0.2 + 0.1 * i} for i, m in enumerate(methods)}
    fig = plot_rates(rates, methods)
    looks = [(line.get_color(), line.get_marker()) for line in fig.axes[0].lines]
    assert len(looks) == len(methods) and len(set(looks)) == len(methods)
    colors = [c for c, _ in looks]
    assert colors[:2] == ["tab:green", "tab:blue"] and colors[3] == "tab:red"  # the paper's families keep theirs
