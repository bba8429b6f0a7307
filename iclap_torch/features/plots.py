"""Figures of descriptors and codebooks (matplotlib; the backend is the caller's: no ``matplotlib.use``)."""

from __future__ import annotations

import math
import os
from typing import TYPE_CHECKING

import numpy as np
import torch
from numpy.typing import ArrayLike

if TYPE_CHECKING:
    from matplotlib.figure import Figure

__all__ = ["pca_2d", "plot_descriptor_pca", "codeword_images", "plot_codeword_images"]


def pca_2d(features: np.ndarray | torch.Tensor) -> np.ndarray:
    """First two principal components of standardised features: (N, D) -> (N, 2)."""
    X = np.asarray(
        features.detach().cpu().numpy() if isinstance(features, torch.Tensor) else features, dtype=np.float64
    )
    if X.ndim != 2 or X.shape[0] < 2:
        raise ValueError(f"features: expected shape (N >= 2, D), got {X.shape}")
    sd = X.std(0)
    Z = (X - X.mean(0)) / np.where(sd > 0, sd, 1.0)
    _, _, vt = np.linalg.svd(Z, full_matrices=False)
    P = Z @ vt[:2].T
    return P if P.shape[1] == 2 else np.pad(P, ((0, 0), (0, 2 - P.shape[1])))


def plot_descriptor_pca(
    features: np.ndarray | torch.Tensor,
    object_ids: ArrayLike,
    names: dict | None = None,
    title: str = "",
    path: str | os.PathLike | None = None,
    max_points: int = 4000,
    seed: int = 0,
) -> Figure:
    """Scatter of the 2D PCA of descriptors coloured by object.

    Args:
        features: (N, D) descriptors; object_ids: (N,) ints;
        names: {object_id: name} for the legend; path: save here if given.

    Returns:
        the matplotlib Figure.
    """
    import matplotlib.pyplot as plt

    ids = np.asarray(object_ids)
    P = pca_2d(features)
    rng = np.random.default_rng(seed)
    sel = rng.permutation(len(ids))[:max_points]
    fig, ax = plt.subplots(figsize=(8, 6.5))
    uniq = sorted(set(ids.tolist()))
    cmap = plt.get_cmap("tab20", max(len(uniq), 1))
    for c, oid in enumerate(uniq):
        m = sel[ids[sel] == oid]
        ax.scatter(P[m, 0], P[m, 1], s=5, alpha=0.6, color=cmap(c), label=(names or {}).get(oid, str(oid)))
    ax.set_xlabel("PC 1")
    ax.set_ylabel("PC 2")
    ax.set_title(title)
    ax.legend(fontsize=6, markerscale=2.5, ncol=2, loc="best")
    fig.tight_layout()
    if path is not None:
        fig.savefig(path, dpi=120)
    return fig


def codeword_images(
    images: np.ndarray | torch.Tensor, labels: np.ndarray | torch.Tensor, k: int
) -> tuple[torch.Tensor, torch.Tensor]:
    """Mean image per word: images (N, H, W), labels (N,) in 0..k-1 -> ((k, H, W), counts (k,)).

    Words with no reading give an all-zero image.
    """
    imgs = torch.as_tensor(images, dtype=torch.float64)
    lab = torch.as_tensor(labels, dtype=torch.int64)
    if imgs.ndim != 3 or lab.shape != (imgs.shape[0],):
        raise ValueError(f"images/labels: expected (N, H, W) and (N,), got {tuple(imgs.shape)} and {tuple(lab.shape)}")
    N, H, W = imgs.shape
    sums = torch.zeros(k, H * W, dtype=torch.float64).index_add_(0, lab, imgs.reshape(N, H * W))
    counts = torch.bincount(lab, minlength=k).to(torch.float64)
    return (sums / counts.clamp(min=1)[:, None]).reshape(k, H, W), counts


def plot_codeword_images(
    mean_images: np.ndarray | torch.Tensor,
    counts: np.ndarray | torch.Tensor,
    title: str = "",
    path: str | os.PathLike | None = None,
) -> Figure:
    """Grid of the k codeword average tactile images (shared colour scale)."""
    import matplotlib.pyplot as plt

    M = np.asarray(mean_images)
    k = M.shape[0]
    cols = min(10, k)
    rows = math.ceil(k / cols)
    fig, axes = plt.subplots(rows, cols, figsize=(cols * 0.9, rows * 1.8), squeeze=False)
    vmax = float(M.max()) if M.size and M.max() > 0 else 1.0
    for i, ax in enumerate(axes.ravel()):
        ax.axis("off")
        if i < k:
            ax.imshow(M[i], cmap="inferno", vmin=0, vmax=vmax, interpolation="nearest")
            ax.set_title(f"w{i} ({int(counts[i])})", fontsize=6)
    fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    if path is not None:
        fig.savefig(path, dpi=120)
    return fig
