"""Tests of the paired bootstrap (iclap_torch.evaluation.stats) and of multi-world results."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import stats as sps
from test_evaluation import NearestMean, random_dataset

from iclap_torch.evaluation import (
    EvaluationResult,
    bootstrap_rates,
    check_paired,
    format_differences_markdown,
    leave_one_out,
    paired_difference,
    paired_differences,
    table1_pairs,
    write_differences_csv,
)


def hand_result(cells: list[tuple[int, int, list[int], list[int]]], m: int = 1) -> EvaluationResult:
    """A result built by hand: cells (world, fold, correct_a, correct_b) of one object (id 1) at m touches.

    A wrong prediction is object 2.
    """
    world, fold, pa, pb = [], [], [], []
    for w, f, ca, cb in cells:
        assert len(ca) == len(cb)
        world += [w] * len(ca)
        fold += [f] * len(ca)
        pa += [1 if c else 2 for c in ca]
        pb += [1 if c else 2 for c in cb]
    n = len(world)
    return EvaluationResult(
        methods=["a", "b"],
        classes=[1, 2],
        class_names=["one", "two"],
        touches=[m],
        folds=sorted(set(fold)),
        fold=np.array(fold),
        object_id=np.ones(n, int),
        m=np.full(n, m),
        repeat=np.concatenate([np.arange(len(c[2])) for c in cells]),
        size=np.full(n, m),
        predictions={"a": np.array(pa), "b": np.array(pb)},
        world=np.array(world),
    )


def test_fold_level_interval_equals_the_hand_computed_bootstrap_distribution():
    # fold 0: a 6/10, b 5/10 -> +0.1; fold 1: a 8/10, b 5/10 -> +0.3.
    # Resampling 2 folds: means 0.1 (p 1/4), 0.2 (1/2), 0.3 (1/4): the 2.5 % and 97.5 % quantiles are 0.1 and 0.3.
    res = hand_result(
        [
            (0, 0, [1] * 6 + [0] * 4, [1] * 5 + [0] * 5),
            (0, 1, [1] * 8 + [0] * 2, [1] * 5 + [0] * 5),
        ]
    )
    d = paired_difference(res, "a", "b", levels=("fold",), n_boot=4000, seed=1)
    assert d.touches == [1]
    assert d.mean[0] == pytest.approx(0.2)
    assert d.ci_low[0] == pytest.approx(0.1) and d.ci_high[0] == pytest.approx(0.3)
    assert d.significant[0] and d.p_value[0] == pytest.approx(1 / 4000)
    # the replicate distribution itself: 1/4, 1/2, 1/4
    vals, counts = np.unique(np.round(d.replicates[:, 0], 9), return_counts=True)
    np.testing.assert_allclose(vals, [0.1, 0.2, 0.3])
    np.testing.assert_allclose(counts / 4000, [0.25, 0.5, 0.25], atol=0.03)
    assert d.at(1)["significant"] is True
    # rates of each method, same resamples
    boot = bootstrap_rates(res, levels=("fold",), n_boot=4000, seed=1)
    rate, lo, hi = boot.interval("a")
    assert rate[0] == pytest.approx(0.7) and lo[0] == pytest.approx(0.6) and hi[0] == pytest.approx(0.8)


def test_world_level_interval_hand_computed():
    # 3 worlds with one fold each; differences 0, 0.2, 0.4. Mean of 3 picks: min 0 and max 0.4 have
    # probability 1/27 > 2.5 % each, so the 95 % interval is [0, 0.4]: it does not exclude 0.
    res = hand_result(
        [
            (0, 0, [1] * 5, [1] * 5),
            (1, 0, [1] * 5, [1] * 4 + [0]),
            (2, 0, [1] * 5, [1] * 3 + [0] * 2),
        ]
    )
    assert res.worlds == [0, 1, 2]
    d = paired_difference(res, "a", "b", levels=("world",), n_boot=5000)
    assert d.mean[0] == pytest.approx(0.2)
    assert d.ci_low[0] == pytest.approx(0.0) and d.ci_high[0] == pytest.approx(0.4)
    assert not d.significant[0] and d.n_worlds == 3
    assert np.mean(np.isclose(d.replicates[:, 0], 0.0)) == pytest.approx(1 / 27, abs=0.01)


def test_draw_level_interval_is_the_binomial_quantile():
    # one cell of 40 draws; a is right and b wrong on 12, both right on 28: the resampled mean
    # difference is Binomial(40, 0.3) / 40, so the bounds are its 2.5 % / 97.5 % quantiles.
    res = hand_result([(0, 0, [1] * 40, [0] * 12 + [1] * 28)])
    d = paired_difference(res, "a", "b", n_boot=20000, seed=3)
    lo, hi = sps.binom.ppf([0.025, 0.975], 40, 0.3) / 40
    assert d.mean[0] == pytest.approx(0.3)
    assert abs(d.ci_low[0] - lo) <= 1 / 40 + 1e-9 and abs(d.ci_high[0] - hi) <= 1 / 40 + 1e-9
    assert d.significant[0]
    # p-value of a difference centred near 0: 2 of 40 better, 2 worse -> symmetric, p close to 1
    res0 = hand_result([(0, 0, [1, 1, 0, 0] + [1] * 36, [0, 0, 1, 1] + [1] * 36)])
    d0 = paired_difference(res0, "a", "b", n_boot=4000)
    assert d0.mean[0] == 0.0 and not d0.significant[0] and d0.p_value[0] > 0.5


def test_point_estimate_equals_rates_and_identical_methods_give_zero():
    ds = random_dataset(num_objects=4, explorations=3, spread=6.0)
    res = leave_one_out(
        ds,
        {"a": NearestMean(), "b": NearestMean(), "icp": NearestMean()},
        touches=[1, 2, 5],
        repeats=4,
        seed=3,
        progress=False,
    )
    boot = bootstrap_rates(res, n_boot=200)
    for k, method in enumerate(boot.methods):
        np.testing.assert_allclose(boot.estimate[k], [res.rates()[method][m] for m in boot.touches])
    d = res.paired_difference("a", "b", n_boot=200)
    np.testing.assert_array_equal(d.mean, 0.0)
    np.testing.assert_array_equal(d.ci_low, 0.0)
    np.testing.assert_array_equal(d.ci_high, 0.0)
    assert not d.significant.any() and (d.p_value == 1.0).all()
    # reproducible for a seed
    d1 = paired_difference(res, "a", "icp", n_boot=100, seed=5)
    d2 = paired_difference(res, "a", "icp", n_boot=100, seed=5)
    np.testing.assert_array_equal(d1.replicates, d2.replicates)


class ShiftedMean(NearestMean):
    """NearestMean on the x coordinate shifted by ``shift`` mm (a deliberately worse method)."""

    def __init__(self, shift: float = 0.0):
        self.shift = shift

    def decision_function(self, test_sets):
        q = np.stack([t.positions.mean(0) + np.array([self.shift, 0, 0]) for t in test_sets])
        return -np.linalg.norm(q[:, None, :] - self.means_[None], axis=-1)


def test_pairing_over_separate_runs_and_refusal_of_other_draws():
    ds = random_dataset(num_objects=4, explorations=3, spread=5.0)
    kw = dict(touches=[1, 3], repeats=5, seed=2, progress=False)
    joint = leave_one_out(ds, {"good": NearestMean(), "bad": ShiftedMean(4.0)}, **kw)
    run_a = leave_one_out(ds, {"good": NearestMean()}, **kw)
    run_b = leave_one_out(ds, {"bad": ShiftedMean(4.0)}, **kw)
    # the protocol drew the same test sets for both runs and both methods
    np.testing.assert_array_equal(run_a.draw_key, run_b.draw_key)
    np.testing.assert_array_equal(joint.draw_key, run_a.draw_key)
    check_paired(run_a, run_b)
    d_joint = paired_difference(joint, "good", "bad", n_boot=300, seed=4)
    d_sep = paired_difference(run_a, "good", "bad", other=run_b, n_boot=300, seed=4)
    np.testing.assert_allclose(d_sep.mean, d_joint.mean)
    np.testing.assert_allclose(d_sep.ci_low, d_joint.ci_low)
    np.testing.assert_allclose(d_sep.ci_high, d_joint.ci_high)
    assert d_sep.method_b == "bad"
    # another draw seed: same draw table, other readings -> refused
    other_seed = leave_one_out(ds, {"bad": ShiftedMean(4.0)}, **{**kw, "seed": 3})
    with pytest.raises(ValueError, match="not paired"):
        paired_difference(run_a, "good", "bad", other=other_seed)
    # another dataset of the same shape -> refused by the fingerprints
    ds2 = random_dataset(num_objects=4, explorations=3, spread=5.0, seed=1)
    other_ds = leave_one_out(ds2, {"bad": ShiftedMean(4.0)}, **kw)
    with pytest.raises(ValueError, match="draw_key"):
        check_paired(run_a, other_ds)
    with pytest.raises(ValueError, match="not paired"):
        check_paired(run_a, leave_one_out(ds, {"bad": ShiftedMean(4.0)}, **{**kw, "repeats": 4}))


def _check_fold_rates_against_masks(res: EvaluationResult) -> None:
    """fold_rates equals the mean of each (world, fold, m) cell's correct flags, cells in world-major order."""
    got = res.fold_rates()
    for method in res.methods:
        ok = res.correct(method)
        want = {}
        for m in res.touches:
            cells = [(res.world == w) & (res.fold == f) & (res.m == m) for w in res.worlds for f in res.folds]
            vals = [ok[c].mean() for c in cells if c.any()]
            if vals:
                want[m] = np.array(vals)
        assert list(got[method]) == list(want)
        for m in want:
            np.testing.assert_array_equal(got[method][m], want[m])


def test_concat_worlds_rates_json_and_world_result(tmp_path):
    kw = dict(touches=[1, 3], repeats=3, seed=0, progress=False)
    worlds = [
        leave_one_out(
            random_dataset(num_objects=3, explorations=3, spread=6.0, seed=s),
            {"iclap/zernike": NearestMean(), "icp": ShiftedMean(3.0), "bow/zernike": ShiftedMean(6.0)},
            **kw,
        )
        for s in (0, 1, 2)
    ]
    res = EvaluationResult.concat(worlds, worlds=[10, 11, 12])
    assert res.worlds == [10, 11, 12] and res.num_draws == sum(w.num_draws for w in worlds)
    for method in res.methods:
        for m in (1, 3):
            assert res.rates()[method][m] == pytest.approx(np.mean([w.rates()[method][m] for w in worlds]))
        assert len(res.fold_rates()[method][1]) == 9  # 3 worlds x 3 folds
    _check_fold_rates_against_masks(res)
    # a cell without draws (world 11, fold 0, m = 3) is left out, the other cells keep their order
    doc = res.to_dict()
    drop = (res.world == 11) & (res.fold == 0) & (res.m == 3)
    doc["draws"] = {k: [x for x, d in zip(v, drop) if not d] for k, v in doc["draws"].items()}
    doc["predictions"] = {k: [x for x, d in zip(v, drop) if not d] for k, v in doc["predictions"].items()}
    holed = EvaluationResult.from_dict(doc)
    assert len(holed.fold_rates()["icp"][3]) == 8 and len(holed.fold_rates()["icp"][1]) == 9
    _check_fold_rates_against_masks(holed)
    back = EvaluationResult.from_json(res.to_json(tmp_path / "r.json"))
    assert back.to_dict() == res.to_dict()
    np.testing.assert_array_equal(back.world, res.world)
    one = res.world_result(11)
    assert one.worlds == [11] and one.rates() == worlds[1].rates()
    # version-1 documents (no world / draw_key) still load
    doc = worlds[0].to_dict()
    doc["version"] = 1
    del doc["draws"]["world"], doc["draws"]["draw_key"]
    old = EvaluationResult.from_dict(doc)
    assert old.worlds == [0] and old.draw_key is None
    # table I pairs and their differences, from one joint bootstrap over worlds
    assert table1_pairs(res.methods) == [("iclap/zernike", "icp"), ("iclap/zernike", "bow/zernike")]
    diffs = paired_differences(res, n_boot=300)
    assert set(diffs) == {("iclap/zernike", "icp"), ("iclap/zernike", "bow/zernike")}
    d = diffs[("iclap/zernike", "icp")]
    assert d.n_worlds == 3 and d.n_units == 9
    assert np.all(d.ci_low <= d.mean + 1e-12) and np.all(d.mean <= d.ci_high + 1e-12)
    text = format_differences_markdown(diffs, touches=[1, 3])
    assert "iclap/zernike − icp" in text and "m=3" in text
    csv_text = write_differences_csv(diffs, tmp_path / "d.csv").read_text().splitlines()
    assert csv_text[0] == "method_a,method_b,m,mean,ci_low,ci_high,p_value,significant" and len(csv_text) == 5
    with pytest.raises(ValueError, match="methods"):
        EvaluationResult.concat([worlds[0], leave_one_out(random_dataset(num_objects=3), {"icp": NearestMean()}, **kw)])
    with pytest.raises(ValueError, match="worlds"):
        EvaluationResult.concat(worlds, worlds=[1, 1, 2])


def test_more_draws_and_worlds_narrow_the_interval():
    rng = np.random.default_rng(0)

    def make(worlds, draws):
        cells = []
        for w in range(worlds):
            for f in range(3):
                a = rng.random(draws) < 0.7
                b = rng.random(draws) < 0.6
                cells.append((w, f, a.tolist(), b.tolist()))
        return hand_result(cells)

    small = paired_difference(make(1, 10), "a", "b", n_boot=1000)
    large = paired_difference(make(3, 80), "a", "b", n_boot=1000)
    assert (large.ci_high - large.ci_low)[0] < (small.ci_high - small.ci_low)[0]


def test_bad_arguments():
    res = hand_result([(0, 0, [1, 0], [0, 1])])
    with pytest.raises(ValueError, match="levels"):
        paired_difference(res, "a", "b", levels=("object",))
    with pytest.raises(ValueError, match="n_boot"):
        paired_difference(res, "a", "b", n_boot=0)
    with pytest.raises(ValueError, match="level"):
        paired_difference(res, "a", "b", level=95)
    with pytest.raises(ValueError, match="method"):
        paired_difference(res, "a", "zzz")
    with pytest.raises(ValueError, match="method_b"):
        bootstrap_rates(res, n_boot=10).difference("a", "a")
    with pytest.raises(ValueError, match="touches"):
        paired_difference(res, "a", "b", touches=[7])
    with pytest.raises(TypeError, match="results"):
        paired_difference(3, "a", "b")
    with pytest.raises(ValueError, match="m"):
        paired_difference(res, "a", "b", n_boot=10).at(5)
