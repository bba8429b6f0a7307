"""Touch policies (iclap_torch.active), calibration metrics, the active leave-one-out."""

import numpy as np
import pytest

from iclap_torch.active import CRITERIA, ActiveTouches, PathTouches, RandomTouches, entropy
from iclap_torch.data import Exploration
from iclap_torch.evaluation.calibration import (
    expected_calibration_error,
    reliability_table,
    stopping_rule,
    stopping_summary,
)
from iclap_torch.recognizers import BoWRecognizer, ICPRecognizer
from iclap_torch.sim import Contacts

# pad facing down onto a horizontal face: R = diag(1, -1, -1) (pad z = -up), quaternion (0, 1, 0, 0)
DOWN = np.array([0.0, 1.0, 0.0, 0.0])


def _plate(xs, ys, z=10.0, oid=1, index=0):
    X, Y = np.meshgrid(xs, ys, indexing="ij")
    pos = np.stack([X.ravel(), Y.ravel(), np.full(X.size, z)], 1)
    T = len(pos)
    return Exploration(
        object_id=oid,
        index=index,
        frames=np.zeros((T, 14, 6), np.uint16),
        positions=pos,
        timestamps=np.arange(T, dtype=float),
        orientations=np.tile(DOWN, (T, 1)),
    )


@pytest.fixture(scope="module")
def two_models():
    """Object 1: a 40 x 40 mm plate. Object 2: the same plate with a 20 mm extension at x > 40."""
    grid = np.arange(0.0, 41.0, 4.0)
    ext = np.arange(44.0, 61.0, 4.0)
    exps = []
    for index in (0, 1):
        exps.append(_plate(grid, grid, oid=1, index=index))
        both = np.concatenate([grid, ext])
        exps.append(_plate(both, grid, oid=2, index=index))
    return ICPRecognizer(temperature=0.05).fit(exps)


def test_the_touch_that_separates_the_two_models_is_chosen(two_models):
    # candidates from both clouds: only object 2 has the extension
    # three readings on the shared plate: both models fit them perfectly
    readings = _plate(np.array([8.0, 20.0]), np.array([12.0, 24.0]), oid=-1)
    policy = ActiveTouches(
        two_models, top_k=2, candidates_per_model=200, candidates_from="all", criterion="entropy", seed=0
    ).reset(0)
    hyp = policy.hypotheses(readings)
    assert sorted(hyp.ids.tolist()) == [1, 2] and np.all(hyp.prior > 0.2)  # ambiguous
    t = policy.propose(readings)
    assert t.point[0] > 42.0, t  # on the extension only object 2 has
    assert t.model == 2 and t.score > 0.1
    np.testing.assert_allclose(t.normal, [0, 0, 1], atol=1e-6)  # pressed onto the top face
    # a touch on the shared plate tells nothing; one on the extension is the most informative
    gains = policy.expected_information_gain(hyp, np.array([[20.0, 20.0, 10.0], [52.0, 20.0, 10.0]]))
    assert gains[0] == pytest.approx(0.0, abs=1e-9) and gains[1] > 0.1
    assert gains[1] <= entropy(hyp.prior) + 1e-12  # never more than the entropy


def test_policies_are_deterministic_for_a_seed(two_models):
    rng = np.random.default_rng(1)
    pool = Contacts(
        rng.uniform(0, 40, (30, 3)),
        np.tile([0, 0, 1.0], (30, 1)),
        np.tile([0, 0, 1.0], (30, 1)),
        rng.uniform(0, 3, 30),
        np.full(30, 1.0),
    )

    def seq(policy, episode):
        policy.reset(episode, pool)
        return [policy.propose().pool_index for _ in range(8)]

    for cls in (RandomTouches, PathTouches):
        assert seq(cls(3), 5) == seq(cls(3), 5)
        assert seq(cls(3), 5) != seq(cls(3), 6)
    path = seq(PathTouches(0), 2)
    assert all((b - a) % 30 == 1 for a, b in zip(path, path[1:]))  # consecutive contacts
    assert len(set(seq(RandomTouches(0), 2))) == 8  # without replacement
    readings = _plate(np.array([8.0, 20.0]), np.array([12.0]), oid=-1)
    a = ActiveTouches(two_models, seed=4).reset(1, pool)
    b = ActiveTouches(two_models, seed=4).reset(1, pool)
    ta, tb = a.propose(readings), b.propose(readings)
    np.testing.assert_array_equal(ta.point, tb.point)
    assert ta.angle == tb.angle
    assert a.propose(None).pool_index == b.propose(None).pool_index  # the initial policy too
    extra = {"surface": {"surfaces": _plate_surfaces(two_models)}, "probe": {"approach_mm": 10.0}}
    for criterion in CRITERIA:  # planned touches (warmup=1: from the first reading on) of every criterion
        kw = extra.get(criterion, {})
        a = ActiveTouches(two_models, criterion=criterion, warmup=1, seed=4, **kw).reset(1, pool)
        b = ActiveTouches(two_models, criterion=criterion, warmup=1, seed=4, **kw).reset(1, pool)
        ta, tb = a.propose(readings), b.propose(readings)
        assert ta.pool_index is None and ta.model in (1, 2)
        np.testing.assert_array_equal(ta.point, tb.point)
        assert (ta.angle, ta.model) == (tb.angle, tb.model)


def test_active_touches_rejects_what_it_cannot_use(two_models):
    with pytest.raises(ValueError, match="recognizer"):
        ActiveTouches(BoWRecognizer(k=2))
    with pytest.raises(ValueError, match="top_k"):
        ActiveTouches(two_models, top_k=1)
    with pytest.raises(ValueError, match="pool"):
        RandomTouches(0).reset(0).propose()


def test_expected_calibration_error_matches_a_hand_computed_case():
    conf = np.array([0.95, 0.85, 0.55, 0.45])
    correct = np.array([1, 0, 1, 0], bool)
    # 10 bins: one value per bin, |acc - conf| = .05, .85, .45, .45
    assert expected_calibration_error(conf, correct, 10) == pytest.approx((0.05 + 0.85 + 0.45 + 0.45) / 4)
    # 2 bins: (0, .5] holds .45 (acc 0); (.5, 1] holds .95, .85, .55 (acc 2/3, conf .7833)
    assert expected_calibration_error(conf, correct, 2) == pytest.approx(0.25 * 0.45 + 0.75 * abs(2 / 3 - 2.35 / 3))
    rows = reliability_table(conf, correct, 2)
    assert [r["count"] for r in rows] == [1, 3]
    assert expected_calibration_error([1.0, 1.0], [True, True]) == 0.0
    with pytest.raises(ValueError, match="confidence"):
        expected_calibration_error([1.5], [True])


def test_stopping_rule_by_hand():
    p = [0.3, 0.6, 0.92, 0.95]
    assert stopping_rule(p, [2, 1, 1, 1], truth=1) == {
        "stopped": True,
        "touches": 3,
        "wrong": False,
        "correct_at_end": True,
    }
    assert stopping_rule(p, [2, 1, 3, 1], truth=1)["wrong"]
    assert stopping_rule(p, [2, 1, 1, 1], truth=1, min_touches=4)["touches"] == 4
    never = stopping_rule([0.2, 0.3], [1, 2], truth=2)
    assert not never["stopped"] and never["correct_at_end"]
    s = stopping_summary([stopping_rule(p, [2, 1, 3, 1], truth=1), never])
    assert s["stop_rate"] == 0.5 and s["wrong_of_stops"] == 1.0 and s["mean_touches_at_stop"] == 3


def test_active_leave_one_out_small_run(tmp_path):
    from iclap_torch.evaluation.active import active_leave_one_out
    from iclap_torch.recognizers import ICLAPRecognizer
    from iclap_torch.sim import simulate_dataset

    ds = simulate_dataset("paper20", explorations=2, seed=0, object_ids=[11, 13, 16])
    res = active_leave_one_out(
        ds, {"iclap": ICLAPRecognizer(k=6), "bow": BoWRecognizer(k=6)}, touches=3, repeats=1, folds=[0], progress=False
    )
    assert res.pairs() == [
        ("random", "iclap"),
        ("path", "iclap"),
        ("active", "iclap"),
        ("random", "bow"),
        ("path", "bow"),
    ]
    rates = res.rates()
    assert {(r["policy"], r["m"]) for r in rates if r["method"] == "iclap"} == {
        (p, m) for p in ("random", "path", "active") for m in (1, 2, 3)
    }
    assert all(r["ci_low"] <= r["rate"] <= r["ci_high"] for r in rates)
    assert np.all((res.p_top >= res.p_true - 1e-12) & (res.p_top <= 1 + 1e-12))
    assert np.all(res.attempts >= res.m)
    assert len(res.stopping()) == 5 and len(res.calibration()) == 5
    with pytest.raises(ValueError, match="policies"):
        active_leave_one_out(ds, {"bow": BoWRecognizer(k=6)}, policies=["greedy"])


def test_power_calibration_is_cross_fitted_and_fixes_overconfidence():
    from iclap_torch.evaluation.calibration import power_calibrate

    rng = np.random.default_rng(0)
    N, C = 4000, 5
    m = rng.integers(1, 3, N)
    truth = rng.integers(0, C, N)
    # overconfident at m = 1 (sharp, often wrong), honest at m = 2
    logits = rng.normal(0, 1, (N, C))
    right = rng.random(N) < np.where(m == 1, 0.4, 0.8)
    logits[np.arange(N), np.where(right, truth, (truth + 1) % C)] += np.where(m == 1, 6.0, 2.0)
    p = np.exp(logits) / np.exp(logits).sum(1, keepdims=True)
    groups = np.arange(N) % 4
    q = power_calibrate(p, truth, m, groups, per_m=True)
    np.testing.assert_array_equal(q.argmax(1), p.argmax(1))
    np.testing.assert_allclose(q.sum(1), 1.0)
    correct = p.argmax(1) == truth
    before = expected_calibration_error(p.max(1), correct)
    after = expected_calibration_error(q.max(1), correct)
    assert after < 0.5 * before
    with pytest.raises(ValueError, match="groups"):
        power_calibrate(p, truth, m, np.zeros(N))


def test_a_miss_where_the_favourite_expects_a_surface_dethrones_it(two_models):
    from iclap_torch.active import Touch
    from iclap_torch.sim.loop import TouchReading

    """Regression (issue 13): the recognizers see contact readings only, so a policy that ignores misses keeps
    proposing from a wrong favourite's cloud (into the air) until it runs out of tries. With miss_evidence the
    models that put a surface where a touch found none lose weight."""
    readings = _plate(np.array([8.0, 20.0]), np.array([12.0, 24.0]), oid=-1)
    for evidence, expect_drop in ((True, True), (False, False)):
        policy = ActiveTouches(
            two_models, top_k=2, miss_evidence=evidence, touch_evidence=None, prior_mixing=0.0, seed=0
        ).reset(0)
        before = dict(zip(policy.hypotheses(readings).ids.tolist(), policy.hypotheses(readings).prior))
        miss = Touch(np.array([52.0, 20.0, 10.0]), np.array([0.0, 0.0, 1.0]), frame="arm")  # on 2s extension only
        policy.observe(miss, TouchReading(False, "no contact"))
        after = dict(zip(policy.hypotheses(readings).ids.tolist(), policy.hypotheses(readings).prior))
        assert before[2] == pytest.approx(0.5, abs=0.01)  # both models fit the plate readings
        assert (after[2] < 0.1) == expect_drop  # 0.5 * miss_likelihood / (0.5 + 0.5 * miss_likelihood)
        assert after[1] >= before[1] - 1e-12


def test_touch_evidence_counts_contacts_and_misses_where_the_models_disagree(two_models):
    """touch_evidence q: an outcome a model expects has probability q, the other 1 - q (hits and misses alike);
    touches where both models expect the same outcome change nothing."""
    from iclap_torch.active import Touch
    from iclap_torch.sim.loop import TouchReading

    readings = _plate(np.array([8.0, 20.0]), np.array([12.0, 24.0]), oid=-1)
    up = np.array([0.0, 0.0, 1.0])
    on_ext, on_plate = (
        Touch(np.array([52.0, 20.0, 10.0]), up, frame="arm"),
        Touch(np.array([20, 20, 10.0]), up, frame="arm"),
    )
    for outcome, expect2 in ((TouchReading(False, "no contact"), 0.2), (TouchReading(True, "contact"), 0.8)):
        policy = ActiveTouches(two_models, top_k=2, touch_evidence=0.8, prior_mixing=0.0, seed=0).reset(0)
        policy.observe(on_plate, TouchReading(True, "contact"))  # both models expect it: no evidence
        policy.observe(on_ext, outcome)
        post = dict(zip(policy.hypotheses(readings).ids.tolist(), policy.hypotheses(readings).prior))
        assert post[2] == pytest.approx(expect2, abs=0.01)  # 0.5 q / (0.5 q + 0.5 (1 - q)) and its complement
        # a world-frame touch (e.g. an operator's pool contact before planning) is not planning evidence
        policy.observe(Touch(np.array([52.0, 20.0, 10.0]), up, frame="world"), TouchReading(False, "no contact"))
        assert dict(zip(policy.hypotheses(readings).ids.tolist(), policy.hypotheses(readings).prior))[
            2
        ] == pytest.approx(post[2])


def test_replay_draws_from_the_cloud_of_the_most_probable_model(two_models):
    """criterion='replay': the next touch is a reference reading of the MAP model (evidence included), away from
    the readings, deterministic for a seed."""
    from iclap_torch.active import Touch
    from iclap_torch.sim.loop import TouchReading

    readings = _plate(np.array([8.0, 20.0]), np.array([12.0, 24.0]), oid=-1)
    on_ext = Touch(np.array([52.0, 20.0, 10.0]), np.array([0.0, 0.0, 1.0]), frame="arm")
    for outcome, favourite in ((TouchReading(False, "no contact"), 1), (TouchReading(True, "contact"), 2)):
        touches = []
        for _ in range(2):
            policy = ActiveTouches(two_models, top_k=2, criterion="replay", seed=3).reset(4)
            policy.observe(on_ext, outcome)
            touches.append(policy.propose(readings))
        t = touches[0]
        assert t.model == favourite and t.frame == "arm"
        np.testing.assert_array_equal(t.point, touches[1].point)  # deterministic
        cloud = two_models.reference_clouds_[favourite - 1, : int(two_models.reference_lengths_[favourite - 1])]
        assert np.min(np.linalg.norm(cloud.numpy()[:, :3] - t.point, axis=1)) < 1e-4  # one of its readings
        assert np.min(np.linalg.norm(readings.positions - t.point, axis=1)) >= 3.0  # min_separation_mm
        np.testing.assert_allclose(t.normal, [0, 0, 1], atol=1e-6)


def test_warmup_touches_come_from_the_pool_then_the_policy_plans(two_models):
    """With a pool, the first `warmup` contact readings are the initial policy's (the operator's random
    contacts); from then on the policy plans. Without a pool (live), it plans from the first reading."""
    rng = np.random.default_rng(1)
    pool = Contacts(
        rng.uniform(0, 40, (30, 3)),
        np.tile([0, 0, 1.0], (30, 1)),
        np.tile([0, 0, 1.0], (30, 1)),
        rng.uniform(0, 3, 30),
        np.full(30, 1.0),
    )
    readings = _plate(np.array([8.0, 20.0, 32.0]), np.array([12.0]), oid=-1)  # 3 readings
    policy = ActiveTouches(two_models, top_k=2, warmup=4, seed=0).reset(0, pool)
    assert policy.propose(readings).pool_index is not None  # 3 < warmup: the pool's
    policy = ActiveTouches(two_models, top_k=2, warmup=3, seed=0).reset(0, pool)
    t = policy.propose(readings)
    assert t.pool_index is None and t.model in (1, 2)
    live = ActiveTouches(two_models, top_k=2, warmup=4, initial=None, seed=0).reset(0)
    assert live.propose(readings).model in (1, 2)
    with pytest.raises(ValueError, match="warmup"):
        ActiveTouches(two_models, warmup=0)
    with pytest.raises(ValueError, match="touch_evidence"):
        ActiveTouches(two_models, touch_evidence=0.3)
    with pytest.raises(ValueError, match="criterion"):
        ActiveTouches(two_models, criterion="greedy")


def test_recognizer_scored_criterion_picks_the_separating_touch(two_models):
    """criterion='recognizer': the expected log-probability gain of the true model under the recognizer's own
    posterior (predicted reading appended, models re-scored). On the shared plate both models predict the same
    reading (gain 0); on the extension only object 2 predicts a contact, which raises it (gain > 0)."""
    readings = _plate(np.array([8.0, 20.0]), np.array([12.0, 24.0]), oid=-1)
    policy = ActiveTouches(
        two_models, top_k=2, candidates_per_model=200, criterion="recognizer", prior_mixing=0.0, seed=0
    ).reset(0)
    hyp = policy.hypotheses(readings)
    gains = policy.expected_truth_gain(hyp, np.array([[20.0, 20.0, 10.0], [52.0, 20.0, 10.0]]), readings)
    assert gains[0] == pytest.approx(0.0, abs=1e-6) and gains[1] > 0.05
    # by hand: under object 2 the reading at (52, 20, 10) fits 2 exactly and 1 at 12 mm (its nearest x = 40)
    res = two_models.register([readings])
    n, err = len(readings), res.error[0].double().numpy()
    new = (n * err + np.array([12.0**2, 0.0])) / (n + 1)
    p_after = two_models.proba_from_scores(-(new / np.linalg.norm(new))[None], [n + 1])[0]
    p_now = two_models.proba_from_registration(res, [n])[0]
    by_hand = hyp.prior[list(hyp.ids).index(2)] * (np.log(p_after[1]) - np.log(p_now[1]))
    assert gains[1] == pytest.approx(by_hand, rel=1e-6)
    t = policy.propose(readings)
    assert t.point[0] > 42.0 and t.model == 2


def test_recognizer_scored_criterion_scores_with_the_pose_prior(two_models):
    """With a pose prior the criterion re-scores the models as the recognizer does: penalised errors,
    ``e'_g + D_g^2 / ((n + 1) s^2)`` against ``e_g + D_g^2 / (n s^2)`` (transforms fixed)."""
    from iclap_torch.registration.pose_prior import reference_displacement

    train = [_plate(np.arange(0.0, 41.0, 4.0), np.arange(0.0, 41.0, 4.0), oid=1, index=i) for i in (0, 1)]
    both = np.concatenate([np.arange(0.0, 41.0, 4.0), np.arange(44.0, 61.0, 4.0)])
    train += [_plate(both, np.arange(0.0, 41.0, 4.0), oid=2, index=i) for i in (0, 1)]
    rec = ICPRecognizer(temperature=0.05, pose_prior_mm=0.5).fit(train)
    readings = _plate(np.array([9.0, 21.0]), np.array([13.0, 25.0]), oid=-1)  # 1 mm off the grid: ICP moves them
    policy = ActiveTouches(rec, top_k=2, candidates_per_model=200, criterion="recognizer", prior_mixing=0.0, seed=0)
    policy.reset(0)
    hyp = policy.hypotheses(readings)
    gains = policy.expected_truth_gain(hyp, np.array([[52.0, 20.0, 10.0]]), readings)
    res = rec.register([readings])
    n, err = len(readings), res.error[0].double().numpy()
    D = reference_displacement(res.rotation, res.translation, rec.reference_centroids_, rec.reference_covariances_)
    D = D[0].numpy()
    assert (D > 0.5).all(), D  # the prior's cost is not negligible here
    # under object 2 the touch lands on the extension: the nearest point of model 2 (transform fixed)
    local = (
        np.array([52.0, 20.0, 10.0]) @ res.rotation[0, 1].double().numpy().T + res.translation[0, 1].double().numpy()
    )
    cloud2 = rec.reference_clouds_[1].double().numpy()
    d2 = ((cloud2 - local) ** 2).sum(1).min()
    local1 = (
        np.array([52.0, 20.0, 10.0]) @ res.rotation[0, 0].double().numpy().T + res.translation[0, 0].double().numpy()
    )
    L1 = int(rec.reference_lengths_[0])
    d1 = ((rec.reference_clouds_[0, :L1].double().numpy() - local1) ** 2).sum(1).min()
    new = (n * err + np.array([d1, d2])) / (n + 1) + D**2 / ((n + 1) * 0.25)
    now = err + D**2 / (n * 0.25)
    p_after = rec.proba_from_scores(-(new / np.linalg.norm(new))[None], [n + 1])[0]
    p_now = rec.proba_from_scores(-(now / np.linalg.norm(now))[None], [n])[0]
    np.testing.assert_allclose(p_now, rec.proba_from_registration(res, [n])[0], rtol=1e-9)
    by_hand = hyp.prior[list(hyp.ids).index(2)] * (np.log(p_after[1]) - np.log(p_now[1]))
    assert gains[0] == pytest.approx(by_hand, rel=1e-6)


def test_oracle_candidates_from_the_true_cloud_land_on_the_object():
    """Oracle case (issue 13): candidates from the true object's reference cloud under its true transform
    (the exploration the model was fitted on: identity), commanded in the arm frame, touch the object and give
    readings where the reference readings are. Commanded as world points they would be off by the arm's
    calibration error."""
    from iclap_torch.active import Hypotheses
    from iclap_torch.active.policies import _in_plane_angle
    from iclap_torch.sim import simulate_dataset
    from iclap_torch.sim.errors import PositioningErrors
    from iclap_torch.sim.loop import dataset_exploration, settings_from_meta, touch

    errors = PositioningErrors(calibration_bias_mm=3.0)
    ds = simulate_dataset("paper20", explorations=1, seed=4, object_ids=[11], errors=errors)
    rec = ICPRecognizer().fit(ds.explorations)
    _, _, placed = dataset_exploration(11, 0, sensor=ds.sensor, **settings_from_meta(ds.meta))
    policy = ActiveTouches(rec, top_k=2, candidates_per_model=12, seed=0).reset(0)
    hyp = Hypotheses(
        np.array([11, 11]), np.array([0, 0]), np.array([0.5, 0.5]), np.stack([np.eye(3)] * 2), np.zeros((2, 3))
    )
    pts, nrm, rots, _ = policy._candidates(hyp)
    rng = np.random.default_rng(0)
    near = {"arm": 0, "world": 0}
    for p, n, R in zip(pts, nrm, rots):
        for frame in near:
            r = touch(placed, p, n, _in_plane_angle(n, R), rng=rng, frame=frame)
            if r.contact and np.linalg.norm(r.position - p) < 1.5:
                near[frame] += 1
    assert near["arm"] >= 0.75 * len(pts) > near["world"]


def test_active_result_round_trips_and_concatenates(tmp_path):
    """save/load keep every per-row column, posteriors and metadata; concatenate stacks parts in order."""
    from iclap_torch.evaluation.active import ROW_COLUMNS, ActiveResult

    def part(fold, n):
        rng = np.random.default_rng(fold)
        return ActiveResult(
            policy=np.array(["random", "active"] * (n // 2)),
            method=np.array(["iclap/zernike"] * n),
            fold=np.full(n, fold),
            object_id=rng.integers(1, 4, n),
            repeat=np.zeros(n, np.int64),
            m=np.arange(1, n + 1),
            prediction=rng.integers(1, 4, n),
            p_top=rng.random(n),
            p_true=rng.random(n),
            attempts=np.arange(1, n + 1) + 1,
            proba=rng.random((n, 3)).astype(np.float32),
            classes=np.array([1, 2, 3]),
            timings={"active/iclap/zernike": {"propose_s": [0.1 * fold]}},
            settings={"fold": fold},
            class_names={1: "a", 2: "b", 3: "c"},
        )

    a, b = part(0, 4), part(1, 6)
    back = ActiveResult.load(a.save(tmp_path / "a.npz"))
    for k in ROW_COLUMNS:
        np.testing.assert_array_equal(getattr(back, k), getattr(a, k))
    np.testing.assert_array_equal(back.proba, a.proba)
    assert back.class_names == a.class_names and back.settings == a.settings and back.timings == a.timings
    d = a.to_dict()
    assert [d[k] for k in ROW_COLUMNS] == [getattr(a, k).tolist() for k in ROW_COLUMNS]
    both = ActiveResult.concatenate([a, b])
    for k in ROW_COLUMNS:
        np.testing.assert_array_equal(getattr(both, k), np.concatenate([getattr(a, k), getattr(b, k)]))
    np.testing.assert_array_equal(both.proba, np.concatenate([a.proba, b.proba]))


@pytest.fixture(scope="module")
def step_models():
    """Object 1: a 40 x 40 mm plate at z = 10. Object 2: the same plate with its half x > 22 raised to z = 15."""
    grid = np.arange(0.0, 41.0, 4.0)
    low, high = grid[grid < 22], grid[grid > 22]
    exps = []
    for index in (0, 1):
        exps.append(_plate(grid, grid, oid=1, index=index))
        lo = _plate(low, grid, oid=2, index=index)
        hi = _plate(high, grid, z=15.0, oid=2, index=index)
        exps.append(
            Exploration(
                object_id=2,
                index=index,
                frames=np.concatenate([lo.frames, hi.frames]),
                positions=np.concatenate([lo.positions, hi.positions]),
                timestamps=np.arange(len(lo) + len(hi), dtype=float),
                orientations=np.concatenate([lo.orientations, hi.orientations]),
            )
        )
    return ICPRecognizer(temperature=0.05).fit(exps)


def _probe_policy(rec, **kw):
    return ActiveTouches(
        rec, top_k=2, criterion="probe", approach_mm=15.0, max_travel_mm=15.0, candidates_per_model=300, seed=0, **kw
    ).reset(0)


def test_guarded_probe_depths_and_the_separating_probe(step_models):
    """criterion='probe': each model predicts where a guarded touch meets it along the commanded line (its
    reference pads as discs of probe_radius_mm); the probe where the models put the surface at different
    depths is chosen, and one where they agree scores 0."""
    policy = _probe_policy(step_models, probe_radius_mm=3.0)
    readings = _plate(np.array([4.0, 12.0]), np.array([12.0, 24.0]), oid=-1)  # on the shared low half
    hyp = policy.hypotheses(readings)
    assert sorted(hyp.ids.tolist()) == [1, 2]
    R, t = np.tile(np.eye(3), (2, 1, 1)), np.zeros((2, 3))
    up = np.tile([0.0, 0.0, 1.0], (4, 1))
    pts = np.array([[12.0, 20.0, 12.0], [32.0, 20.0, 12.0], [32.0, 20.0, 40.0], [80.0, 20.0, 12.0]])
    d = policy.predicted_depths(R, t, pts, up)
    # from 2 mm above the low plate: -2 for both; above the step: -2 (object 1) and +3 (object 2)
    np.testing.assert_allclose(d[:, 0], [-2.0, -2.0], atol=1e-9)
    np.testing.assert_allclose(d[:, 1], [-2.0, 3.0], atol=1e-9)
    assert np.all(np.isnan(d[:, 2:]))  # 30 mm above (beyond the 15 mm travel) and off the plates: no prediction
    gains = policy.expected_probe_gain(hyp, pts[:2], up[:2])
    # by hand: h's outcome is its own depth; L(o_h | g) = q N(d_h - d_g; sigma) + (1 - q) / W
    q, sig, W = 0.8, 3.0, 30.0
    dens = [q * np.exp(-0.5 * (x / sig) ** 2) / (np.sqrt(2 * np.pi) * sig) + (1 - q) / W for x in (0.0, 5.0)]
    L = np.array([[dens[0], dens[1]], [dens[1], dens[0]]])
    post = hyp.prior[None, :] * L
    post /= post.sum(1, keepdims=True)
    by_hand = entropy(hyp.prior) - (hyp.prior * entropy(post, axis=1)).sum()
    assert gains[0] == pytest.approx(0.0, abs=1e-12) and gains[1] == pytest.approx(by_hand, rel=1e-12)
    assert by_hand > 0.1
    t = policy.propose(readings)
    assert t.point[0] > 22.0 and t.approach_mm == 15.0 and t.max_travel_mm == 15.0, t
    np.testing.assert_allclose(t.normal, [0, 0, 1], atol=1e-6)


def test_probe_evidence_is_the_depth_likelihood_by_hand(step_models):
    """A guarded touch at x = 32 from z = 12 that meets the surface at z = 15 (depth +3): object 2 predicts it,
    object 1 predicts -2: the log-likelihood ratio is log(q N(0) + (1-q)/W) - log(q N(5) + (1-q)/W)."""
    from iclap_torch.active import Touch
    from iclap_torch.sim.loop import TouchReading

    q, sig, W = 0.8, 3.0, 30.0
    policy = _probe_policy(step_models, probe_radius_mm=3.0, touch_evidence=q, position_sigma_mm=sig)
    probe = Touch(
        np.array([32.0, 20.0, 12.0]), np.array([0.0, 0.0, 1.0]), frame="arm", approach_mm=15.0, max_travel_mm=15.0
    )
    policy.observe(probe, TouchReading(True, "contact", position=np.array([32.0, 20.0, 15.0])))
    ll = policy._touch_log_likelihood(np.tile(np.eye(3), (2, 1, 1)), np.zeros((2, 3)))
    j1, j2 = (int(np.flatnonzero(step_models.classes_ == c)[0]) for c in (1, 2))

    def dens(delta):
        return q * np.exp(-0.5 * (delta / sig) ** 2) / (np.sqrt(2 * np.pi) * sig) + (1 - q) / W

    assert ll[j2] == pytest.approx(0.0) and ll[j2] - ll[j1] == pytest.approx(np.log(dens(0.0)) - np.log(dens(5.0)))
    # a guarded miss there: both models expect a contact, so it tells them apart by nothing
    policy.reset(1)
    policy.observe(probe, TouchReading(False, "no contact"))
    ll = policy._touch_log_likelihood(np.tile(np.eye(3), (2, 1, 1)), np.zeros((2, 3)))
    np.testing.assert_allclose(ll, [0.0, 0.0])
    with pytest.raises(ValueError, match="approach_mm"):
        ActiveTouches(step_models, approach_mm=-1.0)
    with pytest.raises(ValueError, match="probe_radius_mm"):
        ActiveTouches(step_models, probe_radius_mm=0.0)
    with pytest.raises(ValueError, match="confident"):
        ActiveTouches(step_models, confident=1.5)


def test_active_leave_one_out_executes_guarded_probes(monkeypatch):
    """The evaluation touches with the policy's guarded-move settings (approach_mm, max_travel_mm)."""
    import iclap_torch.sim.loop as loop
    from iclap_torch.evaluation.active import active_leave_one_out
    from iclap_torch.recognizers import ICLAPRecognizer
    from iclap_torch.sim import simulate_dataset

    seen = []
    real = loop.touch

    def spy(*args, **kwargs):
        seen.append((kwargs.get("frame"), kwargs.get("approach_mm"), kwargs.get("max_travel_mm")))
        return real(*args, **kwargs)

    monkeypatch.setattr(loop, "touch", spy)
    ds = simulate_dataset("paper20", explorations=2, seed=0, object_ids=[11, 13])
    params = {"criterion": "probe", "approach_mm": 15.0, "max_travel_mm": 15.0, "warmup": 1}
    res = active_leave_one_out(
        ds,
        {"iclap": ICLAPRecognizer(k=6)},
        policies=["active"],
        touches=3,
        folds=[0],
        active_params=params,
        progress=False,
    )
    assert res.pairs() == [("active", "iclap")] and set(res.m.tolist()) == {1, 2, 3}
    assert ("world", None, 3.0) in seen  # the warm-up contact of the pool: a plain touch
    assert ("arm", 15.0, 15.0) in seen  # planned probes: guarded moves in the arm frame


def test_contact_points_are_the_pressed_taxels_on_the_pad_face():
    from iclap_torch.active import ObjectSurfaces, contact_points
    from iclap_torch.data.dataset import WTS_0614_34A

    frames = np.full((2, 14, 6), 100, np.uint16)
    frames[0, 3, 2] = frames[0, 10, 5] = 400  # two taxels of reading 0 pressed
    frames[1, 0, 0] = 151  # just over the threshold (50 above the baseline of 100)
    e = Exploration(
        object_id=4,
        index=0,
        frames=frames,
        positions=np.array([[10.0, 20.0, 5.0], [0.0, 0.0, 0.0]]),
        timestamps=np.arange(2, dtype=float),
        orientations=np.tile(DOWN, (2, 1)),  # R = diag(1, -1, -1)
        baseline=np.full((14, 6), 100, np.uint16),
    )
    pts, nrm, idx = contact_points(e)
    tc = WTS_0614_34A.taxel_centers()
    want = [[10.0 + tc[3, 2, 0], 20.0 - tc[3, 2, 1], 5.0], [10.0 + tc[10, 5, 0], 20.0 - tc[10, 5, 1], 5.0]]
    want.append([tc[0, 0, 0], -tc[0, 0, 1], 0.0])
    np.testing.assert_allclose(pts, want, atol=1e-12)
    np.testing.assert_allclose(nrm, np.tile([0.0, 0.0, 1.0], (3, 1)), atol=1e-12)
    assert idx.tolist() == [0, 0, 1]
    surf = ObjectSurfaces.from_explorations([e], [4])
    q = np.random.default_rng(0).uniform(-30, 30, (50, 3))
    brute = np.sqrt(((q[:, None] - pts[None]) ** 2).sum(-1)).min(1)
    np.testing.assert_allclose(surf.distance(0, q), brute, rtol=1e-12)
    np.testing.assert_allclose(surf.pad_rotations(0, np.array([2])), [np.diag([1.0, -1.0, -1.0])], atol=1e-12)
    with pytest.raises(ValueError, match="explorations"):
        ObjectSurfaces.from_explorations([e], [4, 5])


def _plate_surfaces(rec):
    """Dense surfaces of the two_models fixture: a 2 mm grid over each plate, pads facing down."""
    from iclap_torch.active import ObjectSurfaces

    fine = np.arange(0.0, 40.1, 2.0)
    pts, rots, idx = [], [], []
    for xs in (fine, np.arange(0.0, 60.1, 2.0)):  # object 1, object 2 (with the extension)
        X, Y = np.meshgrid(xs, fine, indexing="ij")
        P = np.stack([X.ravel(), Y.ravel(), np.full(X.size, 10.0)], 1)
        pts.append(P)
        rots.append(np.tile(np.diag([1.0, -1.0, -1.0]), (len(P), 1, 1)))
        idx.append(np.arange(len(P)))
    nrm = [np.tile([0.0, 0.0, 1.0], (len(P), 1)) for P in pts]
    return ObjectSurfaces(pts, nrm, rec.classes_, rots, idx)


def test_surface_criterion_plans_the_separating_touch_and_weighs_misses(two_models):
    from iclap_torch.sim.loop import TouchReading

    q = 0.8
    surf = _plate_surfaces(two_models)
    policy = ActiveTouches(
        two_models, criterion="surface", surfaces=surf, top_k=2, candidates_per_model=400, touch_evidence=q, seed=0
    ).reset(0)
    readings = _plate(np.array([8.0, 20.0]), np.array([12.0, 24.0]), oid=-1)
    hyp = policy.hypotheses(readings)
    I, z = np.tile(np.eye(3), (2, 1, 1)), np.zeros((2, 3))
    pc = policy.contact_probability(
        hyp.index, I, z, np.array([[20.0, 20.0, 10.0], [52.0, 20.0, 10.0], [50.0, 20.0, 14.5]])
    )
    j2 = int(np.flatnonzero(hyp.ids == 2)[0])
    np.testing.assert_allclose(pc[:, 0], [q, q])  # both have the plate there
    np.testing.assert_allclose(pc[j2, 1], q)  # the extension: only object 2
    np.testing.assert_allclose(pc[1 - j2, 1], 1 - q)
    np.testing.assert_allclose(pc[j2, 2], q + (1 - 2 * q) * (4.5 - 3.0) / 3.0)  # 4.5 mm off: between the radii
    gain = policy.expected_contact_gain(hyp, np.array([[20.0, 20.0, 10.0], [52.0, 20.0, 10.0]]))
    p = hyp.prior
    pcon = p[j2] * q + p[1 - j2] * (1 - q)
    post_c = np.array([p[j2] * q, p[1 - j2] * (1 - q)]) / pcon
    post_m = np.array([p[j2] * (1 - q), p[1 - j2] * q]) / (1 - pcon)
    by_hand = entropy(p) - pcon * entropy(post_c) - (1 - pcon) * entropy(post_m)
    assert gain[0] == pytest.approx(0.0, abs=1e-12) and gain[1] == pytest.approx(by_hand, rel=1e-12)
    t = policy.propose(readings)
    assert t.point[0] > 41.0 and t.model == 2, t  # on the extension only object 2 has
    # a miss there: object 2 expected a contact (q), object 1 did not (1 - q): odds move by q / (1 - q)
    before = policy.posterior(readings)
    policy.observe(t, TouchReading(False, "no contact"))
    after = policy.posterior(readings)
    j1 = 1 - j2
    odds = (after[hyp.index[j1]] / after[hyp.index[j2]]) / (before[hyp.index[j1]] / before[hyp.index[j2]])
    assert odds == pytest.approx(q / (1 - q), rel=1e-9)
    with pytest.raises(ValueError, match="surfaces"):
        ActiveTouches(two_models, criterion="surface")
    with pytest.raises(ValueError, match="surface_margin_mm"):
        ActiveTouches(two_models, criterion="surface", surfaces=surf, surface_margin_mm=0.0)


def test_touch_posterior_rows_for_every_policy():
    from iclap_torch.evaluation.active import active_leave_one_out
    from iclap_torch.recognizers import ICLAPRecognizer
    from iclap_torch.sim import simulate_dataset

    ds = simulate_dataset("paper20", explorations=2, seed=0, object_ids=[11, 13])
    params = {"criterion": "surface", "surfaces": "train", "warmup": 1}
    res = active_leave_one_out(
        ds,
        {"iclap": ICLAPRecognizer(k=6)},
        policies=["random", "active"],
        touches=3,
        folds=[0],
        active_params=params,
        progress=False,
        touch_posterior=True,
    )
    assert res.pairs() == [
        ("random", "iclap"),
        ("random", "iclap+touches"),
        ("active", "iclap"),
        ("active", "iclap+touches"),
    ]
    for pol in ("random", "active"):
        a, b = (res.policy == pol) & (res.method == "iclap"), (res.policy == pol) & (res.method == "iclap+touches")
        assert a.sum() == b.sum() and np.all(res.m[a] == res.m[b])
        np.testing.assert_allclose(res.proba[b].sum(1), 1.0, atol=1e-5)
    with pytest.raises(ValueError, match="surfaces"):
        active_leave_one_out(
            ds,
            {"iclap": ICLAPRecognizer(k=6)},
            policies=["active"],
            touches=1,
            folds=[0],
            active_params={"surfaces": "test"},
            progress=False,
        )
