"""Exact nearest-neighbour search by chunked matrix products.

Squared distances are evaluated as ``||q||^2 - 2 x.q`` (+ ``||x||^2``, which
does not change the arg-min) with one ``addmm`` per chunk of query rows, on
coordinates centred at the target cloud's centroid to limit cancellation.
The squared distance to the chosen point is then recomputed exactly as
``||x - q||^2``. Ties (equal expanded distances) go to the lowest target
index, as ``torch.argmin`` does. The only large temporary is one
(rows, P) block whose size is bounded by ``memory_budget_mb``.
"""

from __future__ import annotations

from dataclasses import dataclass
from numbers import Real

import torch

from . import _fused_nn
from .alignment import check_float_tensor

__all__ = ["nearest_neighbors", "PreparedTarget", "prepare_target", "nearest_indices"]

DEFAULT_MEMORY_BUDGET_MB = 512.0
# Distance blocks are also kept about cache-sized: the block is written by addmm and read back by argmin,
# which is several times faster from cache than from main memory (measured on the 2-core CI machine).
CACHE_BLOCK_BYTES = 1 << 20


@dataclass
class PreparedTarget:
    """A target cloud ready for repeated queries.

    Attributes:
        center: (D,) centroid the coordinates are taken relative to.
        neg2_qt: (D, P) ``-2 (q - center)^T``.
        sq_norm: (1, P) ``||q - center||^2``.
    """

    center: torch.Tensor
    neg2_qt: torch.Tensor
    sq_norm: torch.Tensor

    @property
    def size(self) -> int:
        return self.neg2_qt.shape[1]


def prepare_target(points: torch.Tensor) -> PreparedTarget:
    """Precompute the terms of the distance expansion for a (P, D) cloud."""
    center = points.mean(0)
    qc = points - center
    return PreparedTarget(center, (-2.0 * qc).T.contiguous(), (qc * qc).sum(1).unsqueeze(0))


def rows_per_chunk(num_points: int, itemsize: int, memory_budget_mb: float) -> int:
    """Query rows whose (rows, P) distance block fits in ``memory_budget_mb`` (and about 1 MB of cache)."""
    budget = min(memory_budget_mb * 2**20, CACHE_BLOCK_BYTES)
    return max(1, int(budget // max(1, num_points * itemsize)))


def nearest_indices(
    queries: torch.Tensor, target: PreparedTarget, memory_budget_mb: float, fused: bool | None = None
) -> torch.Tensor:
    """Index (Q,) int64 of the nearest target point for each (Q, D) query row.

    ``fused``: use the compiled kernel of :mod:`._fused_nn` (None: when
    available, i.e. CPU tensors with D <= 5 and a C compiler); False: the
    chunked ``addmm`` + ``argmin`` torch path.
    """
    xc = queries - target.center
    if (fused is None or fused) and _fused_nn.supports(xc):
        return _fused_nn.nearest_indices_fused(xc, target.neg2_qt, target.sq_norm)
    if fused:
        raise ValueError("fused: the compiled nearest-neighbour kernel is not available here")
    rows = rows_per_chunk(target.size, queries.element_size(), memory_budget_mb)
    if xc.shape[0] <= rows:
        return torch.addmm(target.sq_norm, xc, target.neg2_qt).argmin(1)
    out = torch.empty(xc.shape[0], dtype=torch.int64, device=queries.device)
    for start in range(0, xc.shape[0], rows):
        block = torch.addmm(target.sq_norm, xc[start : start + rows], target.neg2_qt)
        out[start : start + rows] = block.argmin(1)
    return out


def nearest_neighbors(
    query: torch.Tensor, target: torch.Tensor, *, memory_budget_mb: float = DEFAULT_MEMORY_BUDGET_MB
) -> tuple[torch.Tensor, torch.Tensor]:
    """Exact nearest target point of every query point.

    Args:
        query: (Q, D) float32 / float64 points (any unit: mm for positions, label units in extra columns).
        target: (P, D) points of the same dtype and device, P >= 1.
        memory_budget_mb: bound on the (rows, P) distance block, in MB (> 0).

    Returns:
        ``(squared_distance (Q,), index (Q,) int64)``: squared distances in the points' unit squared,
        recomputed exactly as ``||x - q||^2`` for the chosen point. The choice is the arg-min of the expanded
        value ``||q||^2 - 2 x.q`` on centred coordinates (ties of that value: the lowest index), so two points
        at exactly the same distance can round apart and the higher index win (integer lattices); the
        distance returned is the minimum all the same. ValueError on NaN or Inf in either cloud.
    """
    check_float_tensor("query", query)
    check_float_tensor("target", target)
    if query.ndim != 2:
        raise ValueError(f"query: expected (Q, D), got shape {tuple(query.shape)}")
    if target.ndim != 2 or target.shape[0] < 1 or target.shape[1] != query.shape[1]:
        raise ValueError(f"target: expected (P >= 1, D={query.shape[1]}), got shape {tuple(target.shape)}")
    if target.dtype != query.dtype or target.device != query.device:
        raise ValueError(
            f"target: expected query's dtype and device ({query.dtype}, {query.device}), "
            f"got ({target.dtype}, {target.device})"
        )
    if isinstance(memory_budget_mb, bool) or not isinstance(memory_budget_mb, Real) or not memory_budget_mb > 0:
        raise ValueError(f"memory_budget_mb: expected a number > 0, got {memory_budget_mb!r}")
    for name, x in (("query", query), ("target", target)):
        if not bool(torch.isfinite(x).all()):
            raise ValueError(f"{name}: points contain NaN or Inf")
    idx = nearest_indices(query, prepare_target(target), memory_budget_mb)
    diff = query - target[idx]
    return (diff * diff).sum(1), idx
