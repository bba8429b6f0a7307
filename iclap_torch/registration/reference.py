"""Per-pair reference ICP in numpy + scipy (cKDTree), for tests and benchmarks.

Deliberately small and literal: the alignment follows the paper's text
(``H = sum p' q'^T = U S V^T``, ``R = V U^T``, ``t = q_bar - R p_bar``) and
the iteration/stopping rules are those of
:func:`iclap_torch.registration.batched_icp`.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from scipy.spatial import cKDTree

from .alignment import check_transform
from .icp import _check_number

__all__ = ["ReferenceICPResult", "reference_icp", "reference_alignment"]


class ReferenceICPResult(NamedTuple):
    """error (float, mean squared NN distance), rotation (D, D), translation (D,),
    converged (bool), iterations (int)."""

    error: float
    rotation: np.ndarray
    translation: np.ndarray
    converged: bool
    iterations: int


def _orthogonal_maximiser(h: np.ndarray, special: bool) -> np.ndarray:
    """R maximising tr(R H) over O(n) (or SO(n) when ``special``), H = U S V^T.

    Published solution R = V U^T (with diag(1, .., det(V U^T)) inserted for
    SO(n)). When H is rank deficient (singular values <= sqrt(eps) * s_1) the
    maximiser is not unique; we take, among the maximisers, the one with the
    largest trace (closest to the identity), as ``batched_icp`` does.
    """
    n = h.shape[0]
    u, s, vt = np.linalg.svd(h)
    v = vt.T
    k = int(np.sum(s <= np.sqrt(np.finfo(np.float64).eps) * s[0]))
    if k:
        # Maximisers: V_r U_r^T + V_0 Q U_0^T; tr(V_0 Q U_0^T) = tr(Q (V_0^T U_0)^T) is largest for
        # Q = polar factor of V_0^T U_0. Rotate the null bases so that Q = I there.
        x, _, yt = np.linalg.svd(v[:, n - k :].T @ u[:, n - k :])
        v[:, n - k :] = v[:, n - k :] @ x
        u[:, n - k :] = u[:, n - k :] @ yt.T
    fix = np.ones(n)
    if special and np.linalg.det(v @ u.T) < 0:
        fix[-1] = -1.0
    return v @ np.diag(fix) @ u.T


def reference_alignment(p: np.ndarray, q: np.ndarray, transform: str) -> tuple[np.ndarray, np.ndarray]:
    """Closed-form (R (D, D), t (D,)) minimising ``sum ||R p_i + t - q_i||^2`` for N >= 1 matches.

    Args:
        p, q: (N, D) matched points (row i of ``p`` to row i of ``q``; mm, then label columns).
        transform: ``"paper"`` (D x D orthogonal R = V U^T of the paper, all columns), ``"se3"`` (a rotation of
            x, y, z, labels untouched; D >= 3) or ``"translation"`` (x, y, z only; D >= 3).

    Returns:
        ``(R (D, D), t (D,))`` in float64 (t in the points' unit).
    """
    p = np.asarray(p, dtype=np.float64)
    q = np.asarray(q, dtype=np.float64)
    if p.ndim != 2 or p.shape[0] < 1:
        raise ValueError(f"p: expected (N >= 1, D), got shape {p.shape}")
    if q.shape != p.shape:
        raise ValueError(f"q: expected the shape of p {p.shape}, got {q.shape}")
    dim = p.shape[1]
    check_transform(transform, dim)
    rot, trans = np.eye(dim), np.zeros(dim)
    if transform == "paper":
        p_bar, q_bar = p.mean(0), q.mean(0)
        h = (p - p_bar).T @ (q - q_bar)  # sum_i p'_i q'_i^T
        rot = _orthogonal_maximiser(h, special=False)
        return rot, q_bar - rot @ p_bar
    p_bar, q_bar = p[:, :3].mean(0), q[:, :3].mean(0)
    if transform == "translation":
        trans[:3] = q_bar - p_bar
        return rot, trans
    h = (p[:, :3] - p_bar).T @ (q[:, :3] - q_bar)
    r3 = _orthogonal_maximiser(h, special=True)
    rot[:3, :3] = r3
    trans[:3] = q_bar - r3 @ p_bar
    return rot, trans


def reference_icp(
    source: np.ndarray,
    target: np.ndarray,
    *,
    transform: str = "se3",
    init: tuple[np.ndarray, np.ndarray] | np.ndarray | None = None,
    max_iterations: int = 50,
    tolerance: float = 1e-9,
    relative_tolerance: float = 1e-6,
) -> ReferenceICPResult:
    """ICP of one (N, D) source against one (P, D) target, in float64.

    Args:
        source: (N, D) points (mm, then label columns), N >= 1.
        target: (P, D) points, P >= 1.
        transform: ``"paper"``, ``"se3"`` or ``"translation"``.
        init: None, a (D+1, D+1) homogeneous matrix or a pair (R (D, D), t (D,)).
        max_iterations, tolerance, relative_tolerance: as in ``batched_icp`` (an integer >= 0; numbers
            >= 0, mm^2 and relative; checked by its rules).

    Returns:
        :class:`ReferenceICPResult`.
    """
    src = np.asarray(source, dtype=np.float64)
    tgt = np.asarray(target, dtype=np.float64)
    if src.ndim != 2 or src.shape[0] < 1:
        raise ValueError(f"source: expected (N >= 1, D), got shape {src.shape}")
    if tgt.ndim != 2 or tgt.shape[0] < 1 or tgt.shape[1] != src.shape[1]:
        raise ValueError(f"target: expected (P >= 1, D={src.shape[1]}), got shape {tgt.shape}")
    check_transform(transform, src.shape[1])
    for name, x in (("source", src), ("target", tgt)):
        if not np.isfinite(x).all():
            raise ValueError(f"{name}: points contain NaN or Inf")
    max_iterations = _check_number("max_iterations", max_iterations, integer=True)  # batched_icp's rules
    tolerance = _check_number("tolerance", tolerance)
    relative_tolerance = _check_number("relative_tolerance", relative_tolerance)
    dim = src.shape[1]
    if init is None:
        rot, trans = np.eye(dim), np.zeros(dim)
    elif isinstance(init, (tuple, list)):
        if len(init) != 2:
            raise ValueError(f"init: expected a pair (R (D, D), t (D,)), got {len(init)} items")
        rot, trans = (np.asarray(v, dtype=np.float64) for v in init)
        if rot.shape != (dim, dim) or trans.shape != (dim,):
            raise ValueError(f"init: expected R ({dim}, {dim}) and t ({dim},), got {rot.shape} and {trans.shape}")
    else:
        init = np.asarray(init, dtype=np.float64)
        if init.shape != (dim + 1, dim + 1):
            raise ValueError(f"init: expected a ({dim + 1}, {dim + 1}) homogeneous matrix, got shape {init.shape}")
        rot, trans = init[:dim, :dim], init[:dim, dim]
    if not (np.isfinite(rot).all() and np.isfinite(trans).all()):
        raise ValueError("init: contains NaN or Inf")
    tree = cKDTree(tgt)

    def correspond(rot, trans):
        x = src @ rot.T + trans
        _, idx = tree.query(x, k=1)
        return idx, float(np.mean(np.sum((x - tgt[idx]) ** 2, axis=1)))

    idx, err = correspond(rot, trans)
    iterations, converged = 0, False
    while iterations < max_iterations:
        rot, trans = reference_alignment(src, tgt[idx], transform)
        idx, new_err = correspond(rot, trans)
        iterations += 1
        converged = new_err < tolerance or (err - new_err) <= relative_tolerance * err
        err = new_err
        if converged:
            break
    return ReferenceICPResult(err, rot, trans, converged, iterations)
