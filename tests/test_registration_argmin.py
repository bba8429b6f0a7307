"""Exact-argmin fast path (iclap_torch.registration.argmin): the winners of full registration, losers stopped."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from iclap_torch.registration import _fused_nn, batched_icp, select_best_hypothesis, yaw_hypotheses
from iclap_torch.registration import icp as icp_module
from iclap_torch.registration.argmin import batched_icp_argmin, label_lower_bounds

pytestmark = pytest.mark.skipif(not _fused_nn.available(), reason="the pruning loop runs in the compiled engine")


@pytest.fixture(autouse=True)
def step_loop(monkeypatch):
    """The pruning loop is the per-step compiled loop plus the stopping test: compare it bit for bit with the
    full registration of that same loop (the whole-loop C iteration agrees with it to rounding,
    tests/test_registration_loop.py)."""
    monkeypatch.setattr(icp_module, "WHOLE_LOOP", False)


@pytest.mark.parametrize("seed", [0, 1])
def test_default_runs_the_full_registration_in_the_c_loop(seed, monkeypatch):
    """prune=None with the whole loop in C: the full registration (nothing bounded), the same winners."""
    monkeypatch.setattr(icp_module, "WHOLE_LOOP", True)
    src, tgt, slen, tlen = labelled_clouds(seed)
    full = batched_icp(src, tgt, slen, tlen)
    fast = batched_icp_argmin(src, tgt, slen, tlen)
    assert not fast.bounded.any()
    assert torch.equal(fast.best, full.error.argmin(1))
    assert torch.equal(fast.error, full.error)
    pruned = batched_icp_argmin(src, tgt, slen, tlen, prune=True)
    assert pruned.bounded.any()
    assert torch.equal(pruned.best, fast.best)


def labelled_clouds(seed, batch=30, models=6, n=8, p=60, label_scale=3.0, words=12, dtype=torch.float32, label_dim=1):
    """Models of random points with random word labels; sources = noisy subsets of a model, 70 % right words."""
    g = np.random.default_rng(seed)
    tgt = np.zeros((models, p, 3 + label_dim))
    tlen = g.integers(p // 2, p + 1, models)
    for m in range(models):
        tgt[m, :, :3] = g.normal(0, 10, (p, 3))
        tgt[m, :, 3:] = label_scale * g.integers(2 * m, 2 * m + words // 2, (p, label_dim))  # models differ in words
    src = np.zeros((batch, n, 3 + label_dim))
    slen = g.integers(1, n + 1, batch)
    for b in range(batch):
        m = b % models
        idx = g.integers(0, tlen[m], n)
        src[b] = tgt[m, idx]
        src[b, :, :3] += g.normal(0, 0.5, (n, 3)) + g.normal(0, 1.0, 3)
        wrong = g.random(n) > 0.7
        src[b, wrong, 3:] = label_scale * g.integers(0, words + 2 * models, (int(wrong.sum()), label_dim))
    return (
        torch.as_tensor(src, dtype=dtype),
        torch.as_tensor(tgt, dtype=dtype),
        torch.as_tensor(slen),
        torch.as_tensor(tlen),
    )


@pytest.mark.parametrize("transform", ["se3", "translation", "paper"])
@pytest.mark.parametrize("seed", [0, 1, 2])
@pytest.mark.parametrize("label_dim", [1, 2])
def test_same_winners_as_full_registration(transform, seed, label_dim):
    src, tgt, slen, tlen = labelled_clouds(seed, label_dim=label_dim)
    full = batched_icp(src, tgt, slen, tlen, transform=transform)
    fast = batched_icp_argmin(src, tgt, slen, tlen, transform=transform, prune=True)
    assert torch.equal(fast.best, full.error.argmin(1))
    free = ~fast.bounded
    assert torch.equal(fast.error[free], full.error[free])  # pairs that ran to the end: bit for bit
    assert torch.equal(fast.iterations[free], full.iterations[free])
    winner = full.error.gather(1, full.error.argmin(1, keepdim=True))
    # stopped pairs: a lower bound of their full error that exceeds the winner's
    assert (fast.error[fast.bounded] <= full.error[fast.bounded] * (1 + 1e-5)).all()
    assert (fast.error > winner)[fast.bounded].all()
    assert (fast.iterations[fast.bounded] <= full.iterations[fast.bounded]).all()
    if transform == "paper":
        assert not fast.bounded.any()  # the label axis rotates: no sound bound, nothing stopped
    else:
        assert fast.bounded.float().mean() > 0.3  # far-apart words: the bound stops many losing pairs
        assert fast.iterations.sum() < full.iterations.sum()


def test_ties_go_to_the_lowest_index_and_are_never_stopped():
    src, tgt, slen, tlen = labelled_clouds(4, models=4)
    tgt = torch.cat([tgt, tgt])  # models 4..7 duplicate 0..3: every error ties with its copy
    tlen = torch.cat([tlen, tlen])
    full = batched_icp(src, tgt, slen, tlen)
    fast = batched_icp_argmin(src, tgt, slen, tlen, prune=True)
    assert torch.equal(fast.best, full.error.argmin(1))
    assert (fast.best < 4).all()
    win = fast.best
    assert not fast.bounded.gather(1, win[:, None]).any() and not fast.bounded.gather(1, (win + 4)[:, None]).any()
    # identical sources: identical answers
    s2 = torch.cat([src[:5], src[:5]])
    f2 = batched_icp_argmin(s2, tgt, torch.cat([slen[:5], slen[:5]]), tlen, prune=True)
    assert torch.equal(f2.best[:5], f2.best[5:]) and torch.equal(f2.error[:5], f2.error[5:])


def test_hypotheses_match_select_best_hypothesis():
    src, tgt, slen, tlen = labelled_clouds(5, batch=12)
    B, N, D = src.shape
    K = 4
    mask = (torch.arange(N)[None] < slen[:, None]).float()
    cent = (src[..., :3] * mask[..., None]).sum(1) / slen[:, None].float()
    R, t = yaw_hypotheses(cent, K, D)
    init = (R.reshape(B * K, 1, D, D), t.reshape(B * K, 1, D))
    srck, slenk = src.repeat_interleave(K, 0), slen.repeat_interleave(K)
    full = select_best_hypothesis(batched_icp(srck, tgt, slenk, tlen, init=init), K)[0]
    fast = batched_icp_argmin(srck, tgt, slenk, tlen, init=init, hypotheses=K, prune=True)
    assert fast.best.shape == (B,)
    assert torch.equal(fast.best, full.error.argmin(1))
    free = ~fast.bounded
    assert torch.equal(fast.error[free], full.error[free])


def test_label_lower_bound_is_a_bound_under_any_label_preserving_transform():
    src, tgt, slen, tlen = labelled_clouds(6, label_dim=2)
    lb = label_lower_bounds(src, tgt, slen, tlen)
    for transform in ("se3", "translation"):
        res = batched_icp(src.double(), tgt.double(), slen, tlen, transform=transform)
        assert (lb <= res.error * (1 + 1e-12) + 1e-12).all()
    # brute force on one pair
    b, m = 3, 2
    w = src[b, : slen[b], 3:].double()
    v = tgt[m, : tlen[m], 3:].double()
    assert lb[b, m].item() == pytest.approx(torch.cdist(w, v).pow(2).amin(1).mean().item())
    assert label_lower_bounds(src[..., :3], tgt[..., :3], slen, tlen).abs().max() == 0  # 3-D: no labels
    # the budget shrinks the blocks (sources and targets), never the answer; it used to be ignored (195 MB)
    for budget in (1e-6, 0.01, 1e3):
        assert torch.equal(label_lower_bounds(src, tgt, slen, tlen, memory_budget_mb=budget), lb)


@pytest.mark.parametrize("transform", ["se3", "translation", "paper"])
def test_icp_error_is_monotone_over_iterations(transform):
    """The upper-bound half of the argument: the error never increases from one iteration to the next."""
    src, tgt, slen, tlen = labelled_clouds(7, batch=20)
    prev = None
    for k in range(0, 12):
        e = batched_icp(src.double(), tgt.double(), slen, tlen, transform=transform, max_iterations=k).error
        if prev is not None:
            assert (e <= prev * (1 + 1e-12) + 1e-12).all(), k
        prev = e


def test_bad_arguments():
    src, tgt, slen, tlen = labelled_clouds(0, batch=6)
    with pytest.raises(ValueError, match="^memory_budget_mb: expected a finite number"):  # was a NaN-to-int error
        batched_icp_argmin(src, tgt, slen, tlen, memory_budget_mb=float("inf"), prune=True)
    with pytest.raises(ValueError, match="^hypotheses"):
        batched_icp_argmin(src, tgt, slen, tlen, hypotheses=4, prune=True)
    with pytest.raises(ValueError, match="^margin"):
        batched_icp_argmin(src, tgt, slen, tlen, margin=-1.0, prune=True)


def test_recognizer_predict_equals_decision_function_argmax():
    from iclap_torch.data import WTS_0614_34A, Exploration, ObjectInfo, TactileDataset
    from iclap_torch.recognizers import ICLAPRecognizer, ICPRecognizer

    rng = np.random.default_rng(3)
    objs = [ObjectInfo(i + 1, f"obj{i + 1}") for i in range(5)]
    yy, xx = np.mgrid[0:14, 0:6]
    exps = []
    for o in objs:
        for k in range(3):
            T = 12
            pos = rng.normal(0, 4.0, (T, 3)) + np.array([3.0 * o.id, 0, 0])
            cy, cx, s = rng.uniform(2, 12, T), rng.uniform(1, 5, T), rng.uniform(1, 3, T)
            img = np.exp(
                -((yy[None] - cy[:, None, None]) ** 2 + (xx[None] - cx[:, None, None]) ** 2) / s[:, None, None]
            )
            frames = (3000 * img).astype(np.uint16)
            exps.append(Exploration(o.id, k, frames, pos, baseline=np.zeros((14, 6), np.uint16)))
    ds = TactileDataset(WTS_0614_34A, objs, exps)
    train = [e for e in ds.explorations if e.index != 0]
    tests = [e.subset(rng.choice(len(e), m, replace=False)) for e in ds.explorations if e.index == 0 for m in (1, 3, 6)]
    for est in (ICLAPRecognizer(descriptor="hu", k=6, n_init=1, label_scale=2.0), ICPRecognizer()):
        est.fit(train)
        np.testing.assert_array_equal(est.predict(tests), est.classes_[np.argmax(est.decision_function(tests), 1)])
