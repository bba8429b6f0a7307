"""Codebook: k-means words, soft assignment, errors, sklearn API, persistence."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from sklearn.base import clone
from sklearn.cluster import KMeans
from sklearn.exceptions import NotFittedError

from iclap_torch.codebook import Codebook


def clusters(n_per: int = 60, k: int = 5, d: int = 4, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Well separated Gaussian clusters with very different per-dimension scales."""
    rng = np.random.default_rng(seed)
    centres = rng.normal(size=(k, d)) * 10
    X = np.concatenate([c + rng.normal(scale=0.3, size=(n_per, d)) for c in centres])
    X *= np.array([1.0, 1000.0, 0.01, 5.0])[:d]
    return X, np.repeat(np.arange(k), n_per)


def test_fit_predict_recovers_clusters():
    X, y = clusters()
    cb = Codebook(k=5, seed=0).fit(X)
    labels = cb.predict(X)
    assert labels.dtype == torch.int64 and labels.shape == (len(X),)
    assert int(labels.min()) >= 0 and int(labels.max()) < 5
    # same partition as the truth (up to renaming)
    pairs = set(zip(y.tolist(), labels.tolist()))
    assert len(pairs) == 5
    assert cb.cluster_centers_.shape == (5, 4)
    # centres are in input units: each is the mean of its members
    for j in range(5):
        np.testing.assert_allclose(cb.cluster_centers_[j].numpy(), X[labels.numpy() == j].mean(0), rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(cb.mean_.numpy(), X.mean(0))
    np.testing.assert_allclose(cb.scale_.numpy(), X.std(0))


def test_matches_sklearn_kmeans_on_standardised_data():
    X, _ = clusters(seed=3)
    X = X + np.random.default_rng(1).normal(size=X.shape) * X.std(0) * 0.5  # overlapping clusters
    cb = Codebook(k=7, seed=4, n_init=3).fit(X)
    Z = (X - X.mean(0)) / X.std(0)
    km = KMeans(n_clusters=7, n_init=3, random_state=4, max_iter=100, tol=1e-4).fit(Z)
    np.testing.assert_array_equal(cb.predict(X).numpy(), km.predict(Z))
    assert cb.inertia_ == pytest.approx(km.inertia_)
    # nearest centre by brute force in the standardised space
    cz = (cb.cluster_centers_.numpy() - X.mean(0)) / X.std(0)
    brute = np.argmin(((Z[:, None, :] - cz[None]) ** 2).sum(-1), axis=1)
    np.testing.assert_array_equal(cb.predict(X).numpy(), brute)


def test_no_standardize_uses_raw_euclidean():
    X, _ = clusters(seed=5)
    cb = Codebook(k=5, seed=0, standardize=False).fit(X)
    c = cb.cluster_centers_.numpy()
    brute = np.argmin(((X[:, None, :] - c[None]) ** 2).sum(-1), axis=1)
    np.testing.assert_array_equal(cb.predict(X).numpy(), brute)
    np.testing.assert_array_equal(cb.mean_.numpy(), 0)
    np.testing.assert_array_equal(cb.scale_.numpy(), 1)


def test_deterministic_for_seed():
    X, _ = clusters(seed=6)
    X = X + np.random.default_rng(0).normal(size=X.shape) * X.std(0)
    a = Codebook(k=8, seed=1).fit(X)
    b = Codebook(k=8, seed=1).fit(torch.tensor(X))
    torch.testing.assert_close(a.cluster_centers_, b.cluster_centers_)
    c = Codebook(k=8, seed=2, n_init=1).fit(X)
    assert not torch.allclose(a.cluster_centers_, c.cluster_centers_)


def test_soft_assign_rows_and_low_temperature():
    X, _ = clusters(seed=7)
    cb = Codebook(k=5, seed=0).fit(X)
    Xt = torch.tensor(X)
    p = cb.soft_assign(Xt, temperature=1.0)
    assert p.shape == (len(X), 5) and p.dtype == torch.float64
    torch.testing.assert_close(p.sum(1), torch.ones(len(X), dtype=torch.float64))
    Xn = Xt + torch.randn_like(Xt, generator=torch.Generator().manual_seed(0)) * Xt.std(0) * 0.3
    cold = cb.soft_assign(Xn, temperature=1e-3)
    assert torch.equal(cold.argmax(1), cb.predict(Xn))
    # higher temperature -> flatter
    assert float(cb.soft_assign(Xn, 100.0).max(1).values.mean()) < float(cold.max(1).values.mean())
    # float32 features give float32 probabilities
    assert cb.soft_assign(Xt.float()).dtype == torch.float32
    with pytest.raises(ValueError, match="temperature"):
        cb.soft_assign(Xt, temperature=0)


def test_soft_assign_gradcheck_features_and_centers():
    X, _ = clusters(n_per=10, k=3, d=3, seed=8)
    cb = Codebook(k=3, seed=0).fit(X)
    f = torch.tensor(X[:6], requires_grad=True)
    assert torch.autograd.gradcheck(lambda x: cb.soft_assign(x, temperature=2.0), (f,))
    c = cb.cluster_centers_.clone().requires_grad_(True)
    assert torch.autograd.gradcheck(lambda cc: cb.soft_assign(f.detach(), 2.0, centers=cc), (c,))
    # centres stored as an nn.Parameter are optimised through soft_assign
    cb.cluster_centers_ = torch.nn.Parameter(cb.cluster_centers_.clone())
    loss = -torch.log(cb.soft_assign(torch.tensor(X), 1.0)[:, 0]).mean()
    loss.backward()
    assert cb.cluster_centers_.grad is not None and float(cb.cluster_centers_.grad.abs().sum()) > 0
    assert cb.predict(X).shape == (len(X),)


def test_distinct_row_count_stops_early_but_never_misses_a_late_row():
    from iclap_torch.codebook import _distinct_rows_up_to

    rng = np.random.default_rng(3)
    for n, d, k, late in [(50_000, 3, 5, True), (50_000, 3, 5, False), (7, 2, 3, False), (0, 2, 1, False)]:
        X = np.repeat(rng.normal(size=(2, d)), n // 2 + 1, axis=0)[:n]  # 2 distinct rows (none where n = 0)
        if late and n:
            X[-3:] = rng.normal(size=(3, d))  # 3 more, only in the last rows: 5 in all
        full = np.unique(X, axis=0).shape[0] if n else 0
        got = _distinct_rows_up_to(X, k)
        assert (got >= k) == (full >= k)  # the same decision as counting everything
        if full < k:
            assert got == full  # exact where it is too few (the error message reports it)
    with pytest.raises(ValueError, match="k: 6 words.*got 5"):
        Codebook(k=6).fit(np.r_[np.zeros((5000, 2)), rng.normal(size=(4, 2))])  # 1 + 4 distinct, 4 at the end


def test_errors():
    X, _ = clusters(seed=9)
    with pytest.raises(NotFittedError):
        Codebook(k=3).predict(X)
    with pytest.raises(NotFittedError):
        Codebook(k=3).soft_assign(X)
    dup = np.repeat(X[:4], 10, axis=0)
    with pytest.raises(ValueError, match="k: 5 words.*got 4"):
        Codebook(k=5).fit(dup)
    Codebook(k=4).fit(dup)  # exactly as many distinct descriptors as words is fine
    bad = X.copy()
    bad[3, 1] = np.nan
    with pytest.raises(ValueError, match="features.*NaN"):
        Codebook(k=3).fit(bad)
    bad[3, 1] = np.inf
    with pytest.raises(ValueError, match="features.*NaN or infinite"):
        Codebook(k=3).fit(bad)
    with pytest.raises(ValueError, match="features.*shape"):
        Codebook(k=3).fit(X[:, 0])
    cb = Codebook(k=3).fit(X)
    with pytest.raises(ValueError, match="features.*D = 4"):
        cb.predict(X[:, :3])
    with pytest.raises(ValueError, match="features.*NaN"):
        cb.predict(bad)
    with pytest.raises(ValueError, match="centers"):
        cb.soft_assign(X, centers=np.zeros((3, 2)))
    for kw, name in (
        (dict(k=0), "k"),
        (dict(k=2.5), "k"),
        (dict(n_init=0), "n_init"),
        (dict(max_iter=0), "max_iter"),
        (dict(tol=-1.0), "tol"),
        (dict(standardize="y"), "standardize"),
    ):
        with pytest.raises(ValueError, match=name):
            Codebook(**kw).fit(X)


def test_sklearn_api_and_state_dict():
    X, _ = clusters(seed=10)
    cb = Codebook(k=4, seed=3, n_init=2)
    assert cb.get_params() == dict(k=4, seed=3, standardize=True, n_init=2, max_iter=100, tol=1e-4)
    cb.set_params(k=5)
    assert cb.k == 5
    cb.fit(X)
    cl = clone(cb)
    assert cl.get_params() == cb.get_params() and not hasattr(cl, "cluster_centers_")
    torch.testing.assert_close(cl.fit(X).cluster_centers_, cb.cluster_centers_)
    state = cb.state_dict()
    import json

    back = Codebook.from_state_dict(json.loads(json.dumps(state)))  # plain JSON types only
    torch.testing.assert_close(back.cluster_centers_, cb.cluster_centers_)
    assert torch.equal(back.predict(X), cb.predict(X)) and back.inertia_ == cb.inertia_
    with pytest.raises(ValueError, match="state"):
        Codebook.from_state_dict({"params": {"k": 5}})
    h = cb.histogram(X)
    assert h.shape == (5,) and float(h.sum()) == pytest.approx(1.0)
    np.testing.assert_allclose(h.numpy(), np.bincount(cb.predict(X).numpy(), minlength=5) / len(X))


def test_on_descriptors_of_blobs():
    from test_features import blobs

    from iclap_torch.features import get_descriptor

    f = get_descriptor("zernike")(blobs(200, seed=11))
    cb = Codebook(k=10, seed=0).fit(f)
    lab = cb.predict(f)
    assert len(torch.unique(lab)) == 10
    np.testing.assert_allclose(cb.soft_assign(f, 1e-4).argmax(1).numpy(), lab.numpy())


@pytest.mark.parametrize(
    ("kwargs", "name"), [({"seed": -1}, "seed"), ({"seed": 2**40}, "seed"), ({"tol": True}, "tol")]
)
def test_bad_seed_or_tol_names_the_parameter(kwargs, name):
    X, _ = clusters()
    with pytest.raises(ValueError, match=name):
        Codebook(k=3, **kwargs).fit(X)


def test_numpy_scalar_tolerance_is_accepted():
    X, _ = clusters()
    a = Codebook(k=5, seed=0, tol=np.float32(1e-4)).fit(X)
    b = Codebook(k=5, seed=0, tol=float(np.float32(1e-4))).fit(X)
    assert np.array_equal(a.predict(X), b.predict(X))
