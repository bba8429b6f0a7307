"""Label geometries for iCLAP: where each codebook word sits on the label axis (or axes).

iCLAP puts each reading at (x, y, z, w) with ``w`` a function of its word. The
paper uses the k-means index, ``w = word + 1``: the numbers are arbitrary, so
``|w_i - w_j|`` means nothing except for equal words. A :class:`LabelMap` gives
the words a position with a geometry, computed from the word centres of a
fitted :class:`~iclap_torch.codebook.Codebook` (in its standardised descriptor
space) and nothing else; since the codebook is fitted on training readings
only, so is the map.

Kinds:

* ``"index"``: the paper's labels 1..k (k, 1).
* ``"ordered"``: the words renumbered 1..k along a 1-D ordering of their
  centres, ``ordering="spectral"`` (the Fiedler vector of a Gaussian affinity
  graph of the centres, median-distance bandwidth) or ``"pc"`` (the first
  principal component); similar words get near numbers (k, 1).
* ``"pca"``: ``dim`` principal-component coordinates of the centres (k, dim),
  scaled so the root-mean-square distance between two words drawn uniformly
  and independently equals that of the paper's labels 1..k
  (``sqrt((k^2 - 1) / 6)``), so that one ``label_scale``
  (mm per label unit) means a comparable weight for every kind.

Signs of eigenvectors are fixed (largest-magnitude loading positive), so the
map is a deterministic function of the centres.
"""

from __future__ import annotations

import numpy as np
import torch

from .codebook import Codebook

__all__ = ["LabelMap", "LABEL_KINDS", "ORDERINGS"]

LABEL_KINDS = ("index", "ordered", "pca")
ORDERINGS = ("spectral", "pc")


def _fix_sign(v: np.ndarray) -> np.ndarray:
    """Flip each column of (k, e) so its largest-magnitude entry is positive."""
    idx = np.argmax(np.abs(v), axis=0)
    s = np.sign(v[idx, np.arange(v.shape[1])])
    return v * np.where(s == 0, 1.0, s)


def _pca_coords(z: np.ndarray, dim: int) -> np.ndarray:
    """(k, D) points -> (k, dim) principal-component coordinates (zero-padded if rank < dim)."""
    zc = z - z.mean(axis=0)
    u, s, _ = np.linalg.svd(zc, full_matrices=False)
    coords = np.zeros((len(z), dim))
    r = min(dim, len(s))
    coords[:, :r] = u[:, :r] * s[:r]
    return _fix_sign(coords)


def _spectral_order_values(z: np.ndarray) -> np.ndarray:
    """(k, D) points -> (k,) Fiedler vector of a Gaussian affinity graph (median bandwidth)."""
    d2 = ((z[:, None, :] - z[None, :, :]) ** 2).sum(-1)
    off = d2[~np.eye(len(z), dtype=bool)]
    sigma2 = float(np.median(off)) if off.size and np.median(off) > 0 else 1.0
    W = np.exp(-d2 / sigma2)
    np.fill_diagonal(W, 0.0)
    deg = W.sum(1)
    dinv = 1.0 / np.sqrt(np.maximum(deg, 1e-300))
    L = np.eye(len(z)) - dinv[:, None] * W * dinv[None, :]  # normalised Laplacian
    _, vecs = np.linalg.eigh(L)
    f = vecs[:, 1] * dinv if len(z) > 1 else np.zeros(len(z))
    return _fix_sign(f[:, None])[:, 0]


class LabelMap:
    """Word -> label coordinates, fitted on a codebook's centres.

    Args:
        kind: ``"index"`` | ``"ordered"`` | ``"pca"`` (see the module docstring).
        dim: label dimensions e of ``"pca"`` (>= 1); the others have e = 1.
        ordering: ``"spectral"`` | ``"pc"``, the 1-D ordering of ``"ordered"``.

    Attributes (after ``fit``):
        values_: (k, e) float64 tensor, the label coordinates of word j in row j.
    """

    def __init__(self, kind: str = "index", dim: int = 2, ordering: str = "spectral") -> None:
        self.kind = kind
        self.dim = dim
        self.ordering = ordering

    def _check_params(self) -> None:
        if self.kind not in LABEL_KINDS:
            raise ValueError(f"labels: expected one of {LABEL_KINDS}, got {self.kind!r}")
        if isinstance(self.dim, bool) or not isinstance(self.dim, (int, np.integer)) or self.dim < 1:
            raise ValueError(f"label_dim: expected an integer >= 1, got {self.dim!r}")
        if self.ordering not in ORDERINGS:
            raise ValueError(f"label_ordering: expected one of {ORDERINGS}, got {self.ordering!r}")

    @property
    def label_dim(self) -> int:
        """e, the number of label coordinates per reading."""
        return int(self.dim) if self.kind == "pca" else 1

    def fit(self, codebook: Codebook) -> LabelMap:
        """Compute the label coordinates of the k words of a fitted ``codebook``."""
        self._check_params()
        if not isinstance(codebook, Codebook) or not hasattr(codebook, "cluster_centers_"):
            raise ValueError("codebook: expected a fitted Codebook")
        c = codebook.cluster_centers_.detach().to(torch.float64).cpu().numpy()
        z = (c - codebook.mean_.numpy()) / codebook.scale_.numpy()  # standardised space, as k-means saw it
        k = len(z)
        if self.kind == "index":
            v = np.arange(1, k + 1, dtype=np.float64)[:, None]
        elif self.kind == "ordered":
            f = _spectral_order_values(z) if self.ordering == "spectral" else _pca_coords(z, 1)[:, 0]
            order = np.lexsort((np.arange(k), f))  # ties broken by word index
            v = np.empty((k, 1))
            v[order, 0] = np.arange(1, k + 1, dtype=np.float64)
        else:
            v = _pca_coords(z, int(self.dim))
            rms = np.sqrt(((v[:, None, :] - v[None, :, :]) ** 2).sum(-1).mean())
            target = np.sqrt((k * k - 1) / 6.0)  # RMS distance of two independent uniform labels of 1..k
            v = v * (target / rms if rms > 0 else 1.0)
        self.values_ = torch.from_numpy(np.ascontiguousarray(v))
        return self

    def _check_fitted(self) -> None:
        if not hasattr(self, "values_"):
            raise RuntimeError("This LabelMap is not fitted yet; call fit(codebook) first.")

    def __call__(self, words: torch.Tensor) -> torch.Tensor:
        """(N,) int64 words in 0..k-1 -> (N, e) float64 label coordinates."""
        self._check_fitted()
        w = torch.as_tensor(words)
        if w.ndim != 1 or w.dtype not in (torch.int64, torch.int32):
            raise ValueError(f"words: expected a (N,) integer tensor, got {tuple(w.shape)} {w.dtype}")
        if w.numel() and (int(w.min()) < 0 or int(w.max()) >= len(self.values_)):
            raise ValueError(f"words: expected values in 0..{len(self.values_) - 1}")
        return self.values_[w.long()]

    def expectation(self, probabilities: torch.Tensor) -> torch.Tensor:
        """(N, k) word probabilities -> (N, e) expected label coordinates (differentiable)."""
        self._check_fitted()
        p = torch.as_tensor(probabilities)
        if p.ndim != 2 or p.shape[1] != len(self.values_):
            raise ValueError(f"probabilities: expected shape (N, {len(self.values_)}), got {tuple(p.shape)}")
        return p @ self.values_.to(p.dtype)

    # -- persistence ------------------------------------------------------------
    def state_dict(self) -> dict:
        self._check_fitted()
        return {"kind": self.kind, "dim": int(self.dim), "ordering": self.ordering, "values": self.values_.tolist()}

    @classmethod
    def from_state_dict(cls, state: dict) -> LabelMap:
        try:
            lm = cls(state["kind"], int(state["dim"]), state["ordering"])
            v = torch.tensor(state["values"], dtype=torch.float64)
        except (KeyError, TypeError) as exc:
            raise ValueError(f"state: not a LabelMap state_dict ({exc!r})") from exc
        lm._check_params()
        if v.ndim != 2 or v.shape[1] != lm.label_dim:
            raise ValueError(f"state: values of shape {tuple(v.shape)} do not match kind {lm.kind!r} with dim {lm.dim}")
        lm.values_ = v
        return lm
