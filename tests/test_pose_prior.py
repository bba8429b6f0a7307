"""The pose prior: the displacement of a reference cloud under a transform, and recognizers that use it."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from iclap_torch.data import Exploration
from iclap_torch.recognizers import ICLAPRecognizer, ICPRecognizer, load_recognizer
from iclap_torch.registration.pose_prior import cloud_moments, pose_penalized_errors, reference_displacement


def _rotation(rng, D=3) -> np.ndarray:
    q, r = np.linalg.qr(rng.normal(size=(D, D)))
    q = q * np.sign(np.diag(r))
    if np.linalg.det(q) < 0:
        q[:, 0] = -q[:, 0]
    return q


def _naive_displacement(R, t, cloud) -> float:
    """RMS over the points of |R x + t - x| (the definition, one point at a time)."""
    return float(np.sqrt(np.mean([np.sum((R @ x + t - x) ** 2) for x in cloud])))


@pytest.mark.parametrize("D", [3, 4])
def test_displacement_equals_the_mean_over_the_cloud(D):
    rng = np.random.default_rng(0)
    lengths = [7, 1, 30]
    clouds = [rng.normal(size=(n, D)) * 40 + rng.normal(size=D) * 100 for n in lengths]
    P = max(lengths)
    padded = np.full((3, P, D), np.nan)  # NaN padding must not leak in
    for j, c in enumerate(clouds):
        padded[j, : len(c)] = c
    c, S = cloud_moments(torch.as_tensor(padded), torch.as_tensor(lengths))
    for j, cl in enumerate(clouds):
        np.testing.assert_allclose(c[j].numpy(), cl.mean(0), rtol=1e-12, atol=1e-9)
        np.testing.assert_allclose(S[j].numpy(), np.cov(cl.T, bias=True).reshape(D, D), rtol=1e-10, atol=1e-9)
    B = 4
    R = np.stack([[_rotation(rng, D) for _ in range(3)] for _ in range(B)])
    t = rng.normal(size=(B, 3, D)) * 20
    d = reference_displacement(torch.as_tensor(R), torch.as_tensor(t), c, S).numpy()
    want = np.array([[_naive_displacement(R[b, j], t[b, j], clouds[j]) for j in range(3)] for b in range(B)])
    np.testing.assert_allclose(d, want, rtol=1e-9)


def test_displacement_is_frame_free_and_the_same_for_the_inverse():
    rng = np.random.default_rng(1)
    cloud = rng.normal(size=(50, 3)) * 30
    R, t = _rotation(rng), rng.normal(size=3) * 10
    G, g = _rotation(rng), rng.normal(size=3) * 500  # another world frame: x' = G x + g

    def disp(R, t, cl):
        c, S = cloud_moments(torch.as_tensor(cl[None]), torch.tensor([len(cl)]))
        return float(reference_displacement(torch.as_tensor(R[None, None]), torch.as_tensor(t[None, None]), c, S))

    base = disp(R, t, cloud)
    # the same physical motion written in the other frame: R' = G R G^T, t' = G t + g - R' g
    R2 = G @ R @ G.T
    np.testing.assert_allclose(disp(R2, G @ t + g - R2 @ g, cloud @ G.T + g), base, rtol=1e-9)
    np.testing.assert_allclose(disp(R.T, -R.T @ t, cloud), base, rtol=1e-9)  # the inverse moves it as far
    assert disp(np.eye(3), np.zeros(3), cloud) == 0.0
    # a pure translation moves every point by |t|; a rotation about the centroid by its RMS radius * |R - I|
    np.testing.assert_allclose(disp(np.eye(3), t, cloud), np.linalg.norm(t), rtol=1e-12)


def test_penalised_errors_by_hand():
    err = torch.tensor([[1.0, 2.0], [0.5, 0.25]])
    d = torch.tensor([[0.0, 3.0], [4.0, 1.0]])
    out = pose_penalized_errors(err, torch.tensor([2, 4]), d, 2.0)
    # error + d^2 / (n s^2)
    np.testing.assert_allclose(out.numpy(), [[1.0, 2.0 + 9 / 8], [0.5 + 16 / 16, 0.25 + 1 / 16]])
    assert torch.equal(pose_penalized_errors(err, torch.tensor([2, 4]), d, None), err.double())
    with pytest.raises(ValueError, match="scale_mm"):
        pose_penalized_errors(err, torch.tensor([2, 4]), d, 0.0)
    with pytest.raises(ValueError, match="sizes"):
        pose_penalized_errors(err, torch.tensor([0, 4]), d, 1.0)
    with pytest.raises(ValueError, match="displacement"):
        pose_penalized_errors(err, torch.tensor([2, 4]), d[:1], 1.0)
    with pytest.raises(ValueError, match="lengths"):
        cloud_moments(torch.zeros(2, 5, 3), torch.tensor([0, 5]))


# ------------------------------------------------------------------ recognizers


def _exp(oid, index, pos, rng, pattern):
    frames = np.full((len(pos), 14, 6), 20.0)
    if pattern == "rows":
        frames[:, 6:8, :] = 1500
    else:
        frames[:, :, 2:4] = 1500
    frames += rng.uniform(0, 40, frames.shape)
    return Exploration(
        object_id=oid,
        index=index,
        frames=np.clip(frames, 0, 4095).astype(np.uint16),
        positions=pos,
        baseline=np.full((14, 6), 20, np.uint16),
    )


def _curve(rng, n, offset):
    """Points on an arc (not a line: no sliding symmetry), moved by ``offset`` (3,) mm."""
    a = rng.uniform(0.0, 2.0, n)
    return np.c_[60 * np.cos(a), 60 * np.sin(a), np.zeros(n)] + offset


def _twins(jitter_mm: float, seed: int = 0, explorations: int = 4, n: int = 40):
    """Two objects of the same shape, 10 mm apart on the table, put back within ``jitter_mm`` each exploration."""
    rng = np.random.default_rng(seed)
    spots = {1: np.array([0.0, 0.0, 0.0]), 2: np.array([0.0, 10.0, 0.0])}
    exps = []
    for i in range(explorations):
        for oid, spot in spots.items():
            shift = np.r_[rng.uniform(-jitter_mm, jitter_mm, 2), 0.0]
            exps.append(_exp(oid, i, _curve(rng, n, spot + shift), rng, "rows"))
    return exps


def test_a_prior_tells_apart_same_shaped_objects_at_their_spots():
    exps = _twins(jitter_mm=1.0)
    train = [e for e in exps if e.index < 3]
    test = [e.subset(np.arange(8)) for e in exps if e.index == 3]
    plain = ICPRecognizer().fit(train)
    res = plain.register(test)
    # same shape: ICP slides the touches onto either model, and fits both within the noise (< 1 mm^2)
    assert (res.error < 1.0).all(), res.error
    moved = torch.linalg.vector_norm(res.translation[[0, 1], [1, 0]], dim=1)  # test i against the other model
    np.testing.assert_allclose(moved.numpy(), 10.0, atol=1.0)
    prior = ICPRecognizer(pose_prior_mm=3.0).fit(train)
    np.testing.assert_array_equal(prior.predict(test), [1, 2])
    s = prior.decision_function(test)
    assert (s[[0, 1], [0, 1]] > s[[0, 1], [1, 0]] + 0.5).all(), s
    np.testing.assert_array_equal(prior.predict(test), prior.classes_[s.argmax(1)])
    p = prior.predict_proba(test)
    np.testing.assert_allclose(p.sum(1), 1.0)
    # the 4D recognizer the same way (the labels are alike too)
    iclap = ICLAPRecognizer(descriptor="raw", k=2, n_init=2, label_scale=1.0, pose_prior_mm=3.0).fit(train)
    np.testing.assert_array_equal(iclap.predict(test), [1, 2])


def test_auto_prior_follows_how_the_objects_are_put_back():
    # a repeatable spot: the inner folds find that a prior helps
    exps = _twins(jitter_mm=1.0, seed=2)
    rec = ICPRecognizer(pose_prior_mm="auto").fit(exps)
    assert rec.pose_prior_mm_ is not None
    assert rec.pose_prior_scores_[rec.pose_prior_mm_] > rec.pose_prior_scores_["none"] + 0.3, rec.pose_prior_scores_
    # objects put down anywhere within 60 mm, of different shapes: the prior would pull to the wrong one
    rng = np.random.default_rng(3)
    loose = []
    for i in range(4):
        for oid, radius, pattern in ((1, 60.0, "rows"), (2, 25.0, "cols")):
            shift = np.r_[rng.uniform(-60, 60, 2), 0.0]
            a = rng.uniform(0.0, 2.0, 40)
            loose.append(
                _exp(oid, i, np.c_[radius * np.cos(a), radius * np.sin(a), np.zeros(40)] + shift, rng, pattern)
            )
    rec = ICPRecognizer(pose_prior_mm="auto").fit(loose)
    scores = rec.pose_prior_scores_
    assert scores["none"] >= max(scores.values()) - 1e-12, scores  # no prior is (one of) the best
    assert rec.pose_prior_mm_ is None or rec.pose_prior_mm_ >= 13.0, scores


def test_prior_is_saved_checked_and_calibrated(tmp_path):
    exps = _twins(jitter_mm=1.0, seed=4)
    train = [e for e in exps if e.index < 3]
    test = [e.subset(np.arange(6)) for e in exps if e.index == 3]
    rec = ICPRecognizer(pose_prior_mm=2.0, temperature="auto").fit(train)
    back = load_recognizer(rec.save(tmp_path / "icp.npz"))
    assert back.pose_prior_mm_ == 2.0
    np.testing.assert_allclose(back.decision_function(test), rec.decision_function(test), rtol=1e-6)
    assert back.temperature_ == rec.temperature_
    none = load_recognizer(ICPRecognizer().fit(train).save(tmp_path / "plain.npz"))
    assert none.pose_prior_mm_ is None
    for bad in (0.0, -1.0, "wide", True, float("nan")):
        with pytest.raises(ValueError, match="pose_prior_mm"):
            ICPRecognizer(pose_prior_mm=bad).fit(train)
    with pytest.raises(ValueError, match="pose_prior_grid"):
        rec2 = ICPRecognizer(pose_prior_mm="auto")
        rec2.pose_prior_grid = (0.0,)
        rec2.fit(train)
