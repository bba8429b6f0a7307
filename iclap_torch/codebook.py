"""k-means dictionary of tactile descriptors ("codebook" of the BoW / iCLAP).

``Codebook(k=50).fit(features)`` clusters (N, D) descriptors with k-means++
and ``n_init`` restarts (scikit-learn's ``KMeans``, deterministic for a seed),
optionally after standardising each feature dimension. Word labels are the
nearest centre in Euclidean distance (in the standardised space when
``standardize``), and :meth:`Codebook.soft_assign` gives differentiable
probabilities softmax(-||f - c||^2 / temperature).

The centres are stored as a torch tensor ``cluster_centers_`` (k, D) in input
feature units; a trainer may replace it by an ``nn.Parameter`` or pass
``centers=`` to :meth:`soft_assign` / :meth:`predict` to optimise them.
"""

from __future__ import annotations

import math

import numpy as np
import torch
from sklearn.base import BaseEstimator
from sklearn.exceptions import NotFittedError

__all__ = ["Codebook"]


def _distinct_rows_up_to(X: np.ndarray, k: int) -> int:
    """The number of distinct rows of (N, D) ``X`` if it is below ``k``, else some count >= ``k``.

    Counts the distinct rows of growing prefixes (4 k rows, then 4x more) and stops at the first with ``k`` of
    them: a sort of a few thousand rows instead of all N (0.8 s for N = 480,000, D = 25); the whole of ``X``
    only where it has fewer than ``k`` distinct rows (the count in the error message is then exact).
    """
    n = X.shape[0]
    m = min(n, max(4 * k, 1024))
    while True:
        distinct = np.unique(X[:m], axis=0).shape[0] if m else 0
        if distinct >= k or m >= n:
            return distinct
        m = min(n, 4 * m)


def _features(X, name: str = "features", dtype=None) -> torch.Tensor:
    t = X if isinstance(X, torch.Tensor) else torch.as_tensor(np.asarray(X))
    if t.is_complex() or not (
        t.is_floating_point() or t.dtype in (torch.int16, torch.int32, torch.int64, torch.uint8, torch.int8)
    ):
        raise ValueError(f"{name}: expected a real numeric array, got dtype {t.dtype}")
    if t.ndim != 2:
        raise ValueError(f"{name}: expected shape (N, D), got {tuple(t.shape)}")
    if not t.is_floating_point():
        t = t.to(torch.float64)
    if dtype is not None:
        t = t.to(dtype)
    if t.numel() and not bool(torch.isfinite(t.detach()).all()):
        raise ValueError(f"{name}: contains NaN or infinite values")
    return t


class Codebook(BaseEstimator):
    """k-means codebook of descriptors.

    Args:
        k: number of words (clusters), >= 1 (the paper uses 50).
        seed: random seed of k-means++ initialisation (deterministic).
        standardize: cluster and measure distances after subtracting the
            per-dimension mean and dividing by the standard deviation of
            the training features (dimensions with zero spread: scale 1).
        n_init: number of k-means++ restarts; the lowest inertia wins.
        max_iter: Lloyd iterations per restart.
        tol: relative tolerance of k-means convergence (scikit-learn's).

    Attributes (after ``fit``):
        cluster_centers_: (k, D) float64 tensor, centres in input units.
        mean_, scale_: (D,) float64 tensors of the standardisation (zeros /
            ones when ``standardize`` is False).
        inertia_: sum of squared distances of the training features to their
            nearest centre, in the (standardised) clustering space.
        n_features_in_: D.
    """

    def __init__(
        self,
        k: int = 50,
        seed: int = 0,
        standardize: bool = True,
        n_init: int = 4,
        max_iter: int = 100,
        tol: float = 1e-4,
    ) -> None:
        self.k = k
        self.seed = seed
        self.standardize = standardize
        self.n_init = n_init
        self.max_iter = max_iter
        self.tol = tol

    # -- fitting ------------------------------------------------------------
    def _check_params(self) -> None:
        for nm, v, lo in (("k", self.k, 1), ("n_init", self.n_init, 1), ("max_iter", self.max_iter, 1)):
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < lo:
                raise ValueError(f"{nm}: expected an integer >= {lo}, got {v!r}")
        if isinstance(self.seed, bool) or not isinstance(self.seed, (int, np.integer)) or not 0 <= self.seed < 2**32:
            raise ValueError(f"seed: expected an integer in [0, 2**32) (k-means' random_state), got {self.seed!r}")
        if not isinstance(self.standardize, (bool, np.bool_)):
            raise ValueError(f"standardize: expected True or False, got {self.standardize!r}")
        tol_ok = isinstance(self.tol, (int, float, np.integer, np.floating)) and not isinstance(self.tol, bool)
        if not (tol_ok and math.isfinite(self.tol) and self.tol >= 0):
            raise ValueError(f"tol: expected a number >= 0, got {self.tol!r}")

    def fit(self, features: torch.Tensor | np.ndarray, y: object = None) -> Codebook:
        """Cluster descriptors into k words.

        Args:
            features: (N, D) descriptors (numpy or torch), finite.
            y: ignored (scikit-learn API).

        Returns:
            self.
        """
        from sklearn.cluster import KMeans

        self._check_params()
        X = _features(features).detach().to(torch.float64).cpu().numpy()
        n, d = X.shape
        if d < 1:
            raise ValueError("features: expected at least one feature dimension (D >= 1)")
        distinct = _distinct_rows_up_to(X, int(self.k))
        if self.k > distinct:
            raise ValueError(
                f"k: {self.k} words need at least {self.k} distinct training descriptors, got {distinct} (of N = {n})"
            )
        if self.standardize:
            mean = X.mean(axis=0)
            scale = X.std(axis=0)
            scale = np.where(scale > 1e-12 * np.maximum(np.abs(mean), 1.0), scale, 1.0)
        else:
            mean, scale = np.zeros(d), np.ones(d)
        Z = (X - mean) / scale
        km = KMeans(
            n_clusters=int(self.k),
            init="k-means++",
            n_init=int(self.n_init),
            max_iter=int(self.max_iter),
            tol=float(self.tol),
            random_state=int(self.seed),
        )
        km.fit(Z)
        self.mean_ = torch.from_numpy(mean.astype(np.float64))
        self.scale_ = torch.from_numpy(scale.astype(np.float64))
        self.cluster_centers_ = torch.from_numpy(km.cluster_centers_ * scale + mean)
        self.inertia_ = float(km.inertia_)
        self.n_features_in_ = int(d)
        return self

    # -- using --------------------------------------------------------------
    def _check_fitted(self) -> None:
        if not hasattr(self, "cluster_centers_"):
            raise NotFittedError("This Codebook is not fitted yet; call fit(features) first.")

    def _centers(self, centers, dtype) -> torch.Tensor:
        c = self.cluster_centers_ if centers is None else centers
        c = c if isinstance(c, torch.Tensor) else torch.as_tensor(np.asarray(c))
        if c.ndim != 2 or c.shape[1] != self.n_features_in_:
            raise ValueError(f"centers: expected shape (k, {self.n_features_in_}), got {tuple(c.shape)}")
        return c.to(dtype)

    def _standardized_sq_dist(self, features, centers) -> torch.Tensor:
        self._check_fitted()
        f = _features(features)
        if f.shape[1] != self.n_features_in_:
            raise ValueError(f"features: expected D = {self.n_features_in_} columns (as in fit), got {f.shape[1]}")
        dt = f.dtype
        c = self._centers(centers, dt)
        mean, scale = self.mean_.to(dt), self.scale_.to(dt)
        fz = (f - mean) / scale
        cz = (c - mean) / scale
        # ||f||^2 - 2 f.c + ||c||^2, clamped at 0 against rounding
        d2 = (fz * fz).sum(1, keepdim=True) - 2.0 * fz @ cz.T + (cz * cz).sum(1)[None, :]
        return torch.clamp(d2, min=0.0)

    def transform(
        self, features: torch.Tensor | np.ndarray, centers: torch.Tensor | np.ndarray | None = None
    ) -> torch.Tensor:
        """Squared distances to every centre: (N, D) -> (N, k), standardised space."""
        return self._standardized_sq_dist(features, centers)

    def predict(
        self, features: torch.Tensor | np.ndarray, centers: torch.Tensor | np.ndarray | None = None
    ) -> torch.Tensor:
        """Word labels: (N, D) descriptors -> (N,) int64 tensor in 0..k-1 (nearest centre).

        Args:
            features: (N, D) descriptors.
            centers: optional (k, D) centres in input units (default
                ``cluster_centers_``).
        """
        f = _features(features, dtype=torch.float64)
        with torch.no_grad():
            return (
                self._standardized_sq_dist(f, None if centers is None else torch.as_tensor(centers).detach())
                .argmin(dim=1)
                .to(torch.int64)
            )

    def soft_assign(
        self,
        features: torch.Tensor | np.ndarray,
        temperature: float = 1.0,
        centers: torch.Tensor | np.ndarray | None = None,
    ) -> torch.Tensor:
        """Differentiable word probabilities softmax(-||f - c_j||^2 / temperature).

        Args:
            features: (N, D) descriptors (gradients flow to them).
            temperature: > 0, in squared (standardised) distance units.
            centers: optional (k, D) centres in input units, e.g. an
                ``nn.Parameter`` being optimised (default ``cluster_centers_``,
                which may itself be set to a tensor requiring grad).

        Returns:
            (N, k) tensor, rows sum to 1, in the dtype of ``features``.
        """
        t = float(temperature)
        if not (math.isfinite(t) and t > 0):
            raise ValueError(f"temperature: expected a positive number, got {temperature!r}")
        return torch.softmax(-self._standardized_sq_dist(features, centers) / t, dim=1)

    def histogram(self, features: torch.Tensor | np.ndarray, normalize: bool = True) -> torch.Tensor:
        """Bag-of-words histogram of a set of descriptors: (N, D) -> (k,) float64.

        Word counts, divided by N when ``normalize`` (N >= 1).
        """
        labels = self.predict(features)
        h = torch.bincount(labels, minlength=int(self.k)).to(torch.float64)
        if normalize:
            if labels.numel() == 0:
                raise ValueError("features: need at least one descriptor for a normalised histogram")
            h = h / labels.numel()
        return h

    # -- persistence ----------------------------------------------------------
    def state_dict(self) -> dict:
        """Plain-Python state (lists, numbers): constructor params and fitted arrays."""
        self._check_fitted()
        return {
            "params": {k: (v.item() if isinstance(v, np.generic) else v) for k, v in self.get_params().items()},
            "cluster_centers": self.cluster_centers_.detach().to(torch.float64).tolist(),
            "mean": self.mean_.tolist(),
            "scale": self.scale_.tolist(),
            "inertia": float(self.inertia_),
            "n_features_in": int(self.n_features_in_),
        }

    @classmethod
    def from_state_dict(cls, state: dict) -> Codebook:
        """Rebuild a fitted Codebook from :meth:`state_dict` output."""
        try:
            cb = cls(**state["params"])
            c = torch.tensor(state["cluster_centers"], dtype=torch.float64)
            mean = torch.tensor(state["mean"], dtype=torch.float64)
            scale = torch.tensor(state["scale"], dtype=torch.float64)
            d = int(state["n_features_in"])
            inertia = float(state["inertia"])
        except (KeyError, TypeError) as exc:
            raise ValueError(f"state: not a Codebook state_dict ({exc!r})") from exc
        if c.shape != (cb.k, d) or mean.shape != (d,) or scale.shape != (d,):
            raise ValueError(
                f"state: inconsistent shapes centers {tuple(c.shape)}, mean {tuple(mean.shape)}, scale {tuple(scale.shape)} for k={cb.k}, D={d}"
            )
        cb.cluster_centers_, cb.mean_, cb.scale_, cb.inertia_, cb.n_features_in_ = c, mean, scale, inertia, d
        return cb
