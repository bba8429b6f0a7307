"""experiments/bench_acceleration.py: plain ICP there is the reference, Besl-McKay's jump is right on known
paths, and the comparison runs (issue 18, item 2: the acceleration was measured and not adopted)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from iclap_torch.registration import reference_icp
from iclap_torch.runtime import load_script

ROOT = Path(__file__).resolve().parents[1]
accel = load_script(ROOT / "experiments" / "bench_acceleration.py", "bench_acceleration")


@pytest.mark.parametrize("dim", [3, 4])
def test_plain_loop_is_the_reference(dim):
    rng = np.random.default_rng(dim)
    for _ in range(10):
        tgt = rng.normal(scale=20.0, size=(int(rng.integers(5, 80)), dim))
        if dim == 4:
            tgt[:, 3] = rng.integers(1, 6, size=len(tgt))
        src = tgt[rng.choice(len(tgt), size=int(rng.integers(1, 5)), replace=False)] + rng.normal(size=(1, dim))
        ref = reference_icp(src, tgt, transform="se3")
        run = accel.accelerated_icp(src, tgt, dtheta_deg=None)
        assert run.error == ref.error and run.iterations == ref.iterations
        assert run.searches == ref.iterations + 1  # the initial search, then one per alignment step


def _line(errors):
    """States q_0..q_3 on a straight line (unit steps along u) and the residuals d_1..d_3."""
    u = np.array([1.0, 2.0, 0.0, 0.0, 2.0, 0.0, 0.0]) / 3.0
    q0 = np.array([0.0, 0.0, 0.0, 1.0, 5.0, -1.0, 2.0])
    return [q0 + k * u for k in range(4)], list(errors), u


def test_jump_goes_to_the_parabola_minimum_or_the_line_zero():
    # d(v) = (v - 1)^2 + 10 at v = -2, -1, 0: parabola minimum v2 = 1 before the line's zero v1 = 11 / 4
    qs, ds, u = _line([19.0, 14.0, 11.0])
    np.testing.assert_allclose(accel._jump(qs, ds, math.radians(10), 25.0), qs[-1] + 1.0 * u, atol=1e-9)
    # d(v) = (v - 2)^2 + 1: line zero v1 = 5 / 6 before the parabola minimum v2 = 2 -> the line's
    qs, ds, u = _line([17.0, 10.0, 5.0])
    np.testing.assert_allclose(accel._jump(qs, ds, math.radians(10), 25.0), qs[-1] + 5.0 / 6.0 * u, atol=1e-9)
    # both beyond vmax = 0.5 x the last update: capped there
    np.testing.assert_allclose(accel._jump(qs, [19.0, 14.0, 11.0], math.radians(10), 0.5), qs[-1] + 0.5 * u, atol=1e-9)


def test_no_jump_off_a_straight_path_or_with_too_little_history():
    qs, ds, _ = _line([19.0, 14.0, 11.0])
    assert accel._jump(qs[:3], ds[1:], math.radians(10), 25.0) is None  # three states: two updates only
    bent = [q.copy() for q in qs]
    bent[-1][4] += 1.0  # the last update turns by ~ 24 degrees
    assert accel._jump(bent, ds, math.radians(10), 25.0) is None
    assert accel._jump(bent, ds, math.radians(60), 25.0) is not None
    assert accel._jump(qs, [11.0, 14.0, 19.0], math.radians(10), 25.0) is None  # error rising along the path


def test_comparison_counts_searches_and_agreement():
    work = accel.synthetic(2, 3)
    sets, models = work.sets, work.models
    assert len(models) == 20 and all(s.shape[1] == 3 for s in sets) and work.truth.shape == (2,)
    rows = accel.compare(
        work, settings=((10.0, True, "identity"), (180.0, False, "identity"), (None, True, "centroid"))
    )
    plain, published, loose, centroid = rows
    assert plain["setting"] == "plain" and plain["searches_per_pair"] >= 2
    for row in (published, loose, centroid):
        assert 0.0 <= row["same_matches"] <= 1.0 and row["lower"] + row["higher"] <= 1.0
        assert row["search_ratio"] == pytest.approx(row["searches_per_pair"] / plain["searches_per_pair"])
    assert loose["search_ratio"] != 1.0  # the jump fires on this workload (every turn accepted)
    assert centroid["same_matches"] < 1.0  # another start, other local minima
    for row in rows:
        assert 0.0 <= row["rate"] <= 1.0
    d, lo, hi = centroid["rate_difference"]
    assert d == pytest.approx(centroid["rate"] - plain["rate"]) and lo <= d <= hi
    with pytest.raises(ValueError, match="dtheta_deg"):
        accel.accelerated_icp(sets[0], models[0], dtheta_deg=0.0)
    with pytest.raises(ValueError, match="start"):
        accel.accelerated_icp(sets[0], models[0], start="moments")


def test_centroid_start_puts_the_centroids_together():
    rng = np.random.default_rng(3)
    tgt = rng.normal(scale=10.0, size=(50, 3))
    src = tgt + np.array([40.0, -25.0, 10.0])  # the whole model, shifted: the centroid start solves it at once
    run = accel.accelerated_icp(src, tgt, dtheta_deg=None, start="centroid")
    assert run.error < 1e-20 and np.array_equal(run.matches, np.arange(50)) and run.iterations == 1


def test_paired_interval_known_answers():
    cluster = np.repeat(np.arange(10), 5)
    a = np.zeros(50, dtype=bool)
    assert accel.paired_interval(a, a, cluster) == (0.0, 0.0, 0.0)
    assert accel.paired_interval(a, ~a, cluster) == (1.0, 1.0, 1.0)
    b = a.copy()
    b[cluster < 3] = True  # 3 of 10 clusters all right under b: +30 points, the interval from resampled clusters
    d, lo, hi = accel.paired_interval(a, b, cluster)
    assert d == pytest.approx(0.3) and 0.0 <= lo < 0.3 < hi <= 0.8
    rng = np.random.default_rng(0)  # the same resample, written out: cluster means of b - a
    pick = rng.integers(10, size=(2000, 10))
    per = np.array([(b[cluster == c].astype(float) - a[cluster == c]).mean() for c in range(10)])
    np.testing.assert_allclose((lo, hi), np.percentile(per[pick].mean(1), [2.5, 97.5]))
