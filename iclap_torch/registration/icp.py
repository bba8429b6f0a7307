"""Batched, differentiable ICP: every (source, target) pair of two padded batches.

The iteration (identical in :func:`iclap_torch.registration.reference_icp`):

1. correspondences under the current transform (initially ``init`` or the
   identity): the exact nearest valid target point of every valid source
   point; ``e`` = mean squared distance to it;
2. repeat: closed-form alignment (:func:`procrustes`) of the ORIGINAL source
   points to their current correspondences; new correspondences and error
   ``e_new`` under that transform; ``iterations += 1``; stop when
   ``e_new < tolerance`` or ``e - e_new <= relative_tolerance * e`` (the
   relative decrease; converged) or ``iterations == max_iterations`` (not
   converged).

Each pair stops on its own: finished pairs are frozen and only active pairs
are transformed, searched and aligned. Pairs are processed target-major in
blocks sized from ``memory_budget_mb``. On the CPU (D <= 5, with a C
compiler) each step of all active pairs is one call of the compiled
:func:`._fused_nn.icp_step`, which returns per-pair moments the alignment is
solved from (:func:`_icp_fused`); otherwise the torch path keeps (pairs, N, D)
state and runs one chunked matrix product per target cloud over all active
query rows.
"""

from __future__ import annotations

import math
import threading
import warnings
from collections import OrderedDict
from collections.abc import Sequence
from dataclasses import dataclass
from numbers import Integral, Real
from typing import Any, NamedTuple, cast

import torch

from ..profiling import stage
from . import _fused_nn
from .alignment import (
    FLOAT_DTYPES,
    NEWTON_STEPS,
    apply_transform,
    check_transform,
    procrustes,
    procrustes_from_moments,
)
from .index_tuning import index_min_points, tree_leaf
from .knn import DEFAULT_MEMORY_BUDGET_MB, nearest_indices, prepare_target

__all__ = [
    "ICPResult",
    "ENGINES",
    "CompiledKernelUnavailableWarning",
    "batched_icp",
    "resolve_engine",
    "yaw_hypotheses",
    "select_best_hypothesis",
]


class ICPResult(NamedTuple):
    """Result of :func:`batched_icp` for B sources x M targets.

    Attributes:
        error: (B, M) mean squared nearest-neighbour distance of the valid
            source points under the returned transform (mm^2 for positions;
            label units squared for the label column).
        rotation: (B, M, D, D) ``R``; a transformed point is ``R p + t``.
        translation: (B, M, D) ``t``.
        converged: (B, M) bool, True when stopped by a tolerance test.
        iterations: (B, M) int64 alignment steps taken.
        correspondences: (B, M, N) int64 index of the nearest target point of
            every source point under the returned transform (-1 for padded
            source points), only with ``return_correspondences=True``.
    """

    error: torch.Tensor
    rotation: torch.Tensor
    translation: torch.Tensor
    converged: torch.Tensor
    iterations: torch.Tensor
    correspondences: torch.Tensor | None = None


# ----------------------------------------------------------------------------- validation


def _check_cloud(name: str, x: torch.Tensor) -> None:
    if not isinstance(x, torch.Tensor):
        raise ValueError(f"{name}: expected a torch.Tensor, got {type(x).__name__}")
    if x.ndim != 3:
        raise ValueError(f"{name}: expected a padded batch of shape (batch, points, D), got shape {tuple(x.shape)}")
    if x.dtype not in FLOAT_DTYPES:
        hint = " (convert with .float())" if x.is_floating_point() else ""
        raise ValueError(f"{name}: expected a float32 or float64 tensor, got dtype {x.dtype}{hint}")
    if x.shape[1] < 1:
        raise ValueError(f"{name}: empty point clouds (padded size 0) in shape {tuple(x.shape)}")


def _check_lengths(name: str, lengths, batch: int, size: int, device) -> torch.Tensor:
    if lengths is None:
        return torch.full((batch,), size, dtype=torch.int64, device=device)
    if not isinstance(lengths, torch.Tensor):
        try:
            lengths = torch.as_tensor(lengths)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"{name}: expected a (batch,) integer tensor, got {lengths!r}") from exc
    if lengths.is_floating_point() or lengths.is_complex() or lengths.dtype == torch.bool:
        raise ValueError(f"{name}: expected an integer tensor, got dtype {lengths.dtype}")
    if lengths.shape != (batch,):
        raise ValueError(f"{name}: expected shape ({batch},), got {tuple(lengths.shape)}")
    lengths = lengths.to(device=device, dtype=torch.int64)
    if batch and (int(lengths.min()) < 1 or int(lengths.max()) > size):
        raise ValueError(
            f"{name}: every length must be in 1..{size} (the padded size), got min {int(lengths.min())}, "
            f"max {int(lengths.max())}"
        )
    return lengths


def _check_number(name: str, value, *, integer: bool = False, minimum: float = 0.0, strict: bool = False):
    if isinstance(value, bool) or not isinstance(value, Integral if integer else Real):
        kind = "an integer" if integer else "a real number"
        raise ValueError(f"{name}: expected {kind}, got {value!r}")
    value = int(cast(Integral, value)) if integer else float(value)
    bad = (value <= minimum) if strict else (value < minimum)
    if math.isnan(value) or bad:
        raise ValueError(f"{name}: expected a number {'>' if strict else '>='} {minimum}, got {value!r}")
    return value


def _parse_init(init, batch: int, models: int, dim: int, dtype, device):
    """(R, t) initial transforms broadcast to (B, M, D, D), (B, M, D), or None."""
    if init is None:
        return None
    if isinstance(init, (tuple, list)):
        if len(init) != 2:
            raise ValueError(f"init: expected (rotation, translation), got a sequence of length {len(init)}")
        rot, trans = (torch.as_tensor(v, device=device) for v in init)
        if rot.ndim < 2 or rot.shape[-2:] != (dim, dim) or trans.ndim < 1 or trans.shape[-1] != dim:
            raise ValueError(
                f"init: expected rotation (..., {dim}, {dim}) and translation (..., {dim}), got shapes "
                f"{tuple(rot.shape)} and {tuple(trans.shape)}"
            )
    elif isinstance(init, torch.Tensor):
        if init.ndim < 2 or init.shape[-2:] != (dim + 1, dim + 1):
            raise ValueError(
                f"init: expected homogeneous matrices (..., {dim + 1}, {dim + 1}), got {tuple(init.shape)}"
            )
        rot, trans = init[..., :dim, :dim], init[..., :dim, dim]
    else:
        raise ValueError(f"init: expected None, a (..., D+1, D+1) tensor or an (R, t) pair, got {type(init).__name__}")
    try:
        rot = rot.detach().to(dtype).broadcast_to((batch, models, dim, dim))
        trans = trans.detach().to(dtype).broadcast_to((batch, models, dim))
    except RuntimeError as exc:
        raise ValueError(
            f"init: shapes {tuple(rot.shape)}, {tuple(trans.shape)} do not broadcast to "
            f"({batch}, {models}, {dim}, {dim}), ({batch}, {models}, {dim})"
        ) from exc
    if not (torch.isfinite(rot).all() and torch.isfinite(trans).all()):
        raise ValueError("init: contains NaN or Inf")
    return rot, trans


# ----------------------------------------------------------------------------- engine choice

ENGINES = ("auto", "compiled", "torch")
#: the compiled engine runs the whole iteration of ``se3`` / ``translation`` pairs in C
#: (:func:`._fused_nn.icp_run`); False: one C step per iteration with the rotation solved in torch between
#: them (the earlier loop, kept for ``transform="paper"`` and for side-by-side benchmarks)
WHOLE_LOOP = True


class CompiledKernelUnavailableWarning(RuntimeWarning):
    """``engine="auto"`` fell back to the (several times slower) torch engine because the compiled kernel of
    :mod:`._fused_nn` could not be built or loaded (issued once per process)."""


_fallback_warned = False


def resolve_engine(engine: str, like: torch.Tensor) -> str:
    """The engine ``"compiled"`` or ``"torch"`` that :func:`batched_icp` runs for tensors like ``like`` (..., D).

    ``"auto"`` picks the compiled kernel for CPU float32/float64 tensors with D <= 5 and the torch engine for
    anything else (another device, dtype or D, where the torch engine is the implementation). If the kernel
    would apply but cannot be built or loaded, ``"auto"`` falls back to torch and warns once per process
    (:class:`CompiledKernelUnavailableWarning`, saying why). ``"compiled"`` raises instead of falling back.
    """
    global _fallback_warned
    if not isinstance(engine, str) or engine not in ENGINES:
        raise ValueError(f"engine: expected one of {ENGINES}, got {engine!r}")
    if engine == "torch":
        return "torch"
    reason = _fused_nn.unsupported_reason(like)
    if reason is None:
        return "compiled"
    if engine == "compiled":
        raise ValueError(f"engine: 'compiled' is not available: {reason}")
    kernel_reason = _fused_nn.unavailable_reason()
    if reason == kernel_reason and not _fallback_warned:
        _fallback_warned = True
        warnings.warn(
            f"batched_icp(engine='auto'): the compiled kernel is unavailable ({reason}); using the torch engine, "
            "which gives the same results several times more slowly. Pass engine='torch' to silence this.",
            CompiledKernelUnavailableWarning,
            stacklevel=3,
        )
    return "torch"


# ----------------------------------------------------------------------------- problem and outputs


@dataclass
class _Problem:
    """Validated inputs of :func:`batched_icp`: detached clouds with zeroed padding, lengths and masks."""

    src: torch.Tensor  # (B, N, D)
    tgt: torch.Tensor  # (M, P, D)
    slen: torch.Tensor  # (B,) int64
    tlen: torch.Tensor  # (M,) int64
    smask: torch.Tensor  # (B, N) bool
    tmask: torch.Tensor  # (M, P) bool
    init: tuple[torch.Tensor, torch.Tensor] | None  # (B, M, D, D), (B, M, D)
    entry: _TargetEntry  # tgt and what the engines derive from it (cached: :data:`PACKED_CACHE_SIZE`)

    @property
    def batch(self) -> int:
        return self.src.shape[0]

    @property
    def models(self) -> int:
        return self.tgt.shape[0]

    @property
    def n_pairs(self) -> int:
        return self.batch * self.models

    def start(self, b: torch.Tensor, m: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Initial (R (A, D, D), t (A, D)) of the pairs (b, m) (fresh tensors)."""
        dim, n = self.src.shape[-1], b.numel()
        if self.init is None:
            eye = torch.eye(dim, dtype=self.src.dtype, device=self.src.device)
            return eye.repeat(n, 1, 1), torch.zeros(n, dim, dtype=self.src.dtype, device=self.src.device)
        return self.init[0][b, m].clone().contiguous(), self.init[1][b, m].clone().contiguous()


class _Stopping(NamedTuple):
    transform: str
    max_iterations: int
    tolerance: float
    relative_tolerance: float

    def stop(self, err: torch.Tensor, err_new: torch.Tensor) -> torch.Tensor:
        """Converged pairs: the error is below the tolerance or decreased by at most the relative tolerance."""
        return (err_new < self.tolerance) | ((err - err_new) <= self.relative_tolerance * err)


class _Flat(NamedTuple):
    """Target-major (k = m * B + b) results of an engine; idx / prev: final / previous correspondences."""

    err: torch.Tensor  # (K,)
    rot: torch.Tensor  # (K, D, D)
    trans: torch.Tensor  # (K, D)
    conv: torch.Tensor  # (K,) bool
    iters: torch.Tensor  # (K,) int64
    idx: torch.Tensor | None  # (K, N) int64
    prev: torch.Tensor | None  # (K, N) int64


def _validate(source, target, source_lengths, target_lengths, init) -> _Problem:
    _check_cloud("source", source)
    _check_cloud("target", target)
    if target.dtype != source.dtype or target.device != source.device:
        raise ValueError(
            f"target: expected the dtype/device of source ({source.dtype}, {source.device}), "
            f"got ({target.dtype}, {target.device})"
        )
    batch, n_max, dim = source.shape
    models, p_max, tdim = target.shape
    if tdim != dim:
        raise ValueError(f"target: point dimension D={tdim} does not match source D={dim}")
    device = source.device
    slen = _check_lengths("source_lengths", source_lengths, batch, n_max, device)
    tlen = _check_lengths("target_lengths", target_lengths, models, p_max, device)
    smask = torch.arange(n_max, device=device) < slen.unsqueeze(1)
    tmask = torch.arange(p_max, device=device) < tlen.unsqueeze(1)
    with torch.no_grad():
        src = torch.where(smask.unsqueeze(-1), source.detach(), 0.0).contiguous()
        if not torch.isfinite(src).all():
            raise ValueError("source: valid points contain NaN or Inf")
    entry = _target_entry(target, tlen, tmask)
    init_ = _parse_init(init, batch, models, dim, source.dtype, device)
    return _Problem(src, entry.tgt, slen, tlen, smask, tmask, init_, entry)


PACKED_CACHE_SIZE = 4
"""How many targets the engine keeps ready for reuse (validated and zero-padded, prepared for the search and, for
the compiled engine, packed with their k-d trees, :class:`._fused_nn.PackedTargets`): a call with the same target
tensor as a recent one (unchanged since: same version counter, same lengths) skips checking, padding, packing and
indexing it again. That is most of a call with one test set (the live and active loops; docs/benchmarks.md). 0
turns the cache off."""


class _TargetEntry:
    """A target of one call (cached or not): the caller's tensor (held while cached, so that its id is not reused),
    its validated zero-padded copy, and what the engines derive from it, each made once: the prepared targets
    of the search and the packed forms of the compiled kernel by index settings."""

    def __init__(self, origin: torch.Tensor, tgt: torch.Tensor) -> None:
        self.origin, self.tgt = origin, tgt
        self.prepared: list | None = None
        self.packed: dict[tuple, Any] = {}


_TARGETS: OrderedDict[tuple, _TargetEntry] = OrderedDict()
_TARGETS_LOCK = threading.Lock()


def _target_key(target: torch.Tensor, tlen: torch.Tensor) -> tuple | None:
    """The cache key of a target, None for one that is not cached: the cache is off, the target requires grad (a
    fresh tensor of a training step, whose graph the cache would keep alive) or has no version counter (an
    inference-mode tensor, whose changes the cache could not see)."""
    if PACKED_CACHE_SIZE <= 0 or target.requires_grad:
        return None
    try:
        version = target._version
    except RuntimeError:
        return None
    return (id(target), version, tuple(target.shape), target.dtype, str(target.device), tuple(tlen.tolist()))


def _forget_target(target: torch.Tensor) -> None:
    """Drop the cached entries of ``target`` (e.g. the synthetic targets of a calibration, which would otherwise
    push the caller's targets out of the cache)."""
    with _TARGETS_LOCK:
        for key in [k for k, e in _TARGETS.items() if e.origin is target]:
            del _TARGETS[key]


def _target_entry(target: torch.Tensor, tlen: torch.Tensor, tmask: torch.Tensor) -> _TargetEntry:
    """The :class:`_TargetEntry` of ``target`` with valid rows ``tlen`` (mask ``tmask``): the cached one when the
    same unchanged tensor came recently, else a new one, checked (ValueError on NaN / Inf) and cached."""
    key = _target_key(target, tlen)
    if key is not None:
        with _TARGETS_LOCK:
            entry = _TARGETS.get(key)
            if entry is not None and entry.origin is target:
                _TARGETS.move_to_end(key)
                return entry
    with torch.no_grad():
        tgt = torch.where(tmask.unsqueeze(-1), target.detach(), 0.0).contiguous()
        if not torch.isfinite(tgt).all():
            raise ValueError("target: valid points contain NaN or Inf")
    entry = _TargetEntry(target, tgt)
    if key is not None:
        with _TARGETS_LOCK:
            _TARGETS[key] = entry
            while len(_TARGETS) > PACKED_CACHE_SIZE:
                _TARGETS.popitem(last=False)
    return entry


def _prepared_targets(prob: _Problem) -> list:
    """The :func:`~.knn.prepare_target` of each of ``prob``'s targets (its valid rows), made once per entry."""
    entry = prob.entry
    if entry.prepared is None:
        entry.prepared = [prepare_target(prob.tgt[j, : int(prob.tlen[j])]) for j in range(prob.models)]
    return entry.prepared


def _packed_targets(prob: _Problem):
    """The :class:`._fused_nn.PackedTargets` of ``prob``'s targets, made once per entry and index setting (the
    threshold in effect, :func:`.index_tuning.index_min_points`, and the leaf size)."""
    lim = index_min_points(int(prob.tlen.max()) if prob.models else 0)
    leaf = tree_leaf() if lim is not None and prob.models and int(prob.tlen.max()) >= lim else None
    settings = (lim, leaf)
    packed = prob.entry.packed.get(settings)
    if packed is None:
        packed = prob.entry.packed[settings] = _fused_nn.PackedTargets(
            _prepared_targets(prob), min_points=lim, leaf=leaf
        )
    return packed


# ----------------------------------------------------------------------------- compiled engine


def _run_compiled(prob: _Problem, rules: _Stopping, memory_budget_mb: float, keep_idx: bool, need_prev: bool) -> _Flat:
    """The iteration with the per-pair work in the compiled kernel (:func:`._fused_nn.icp_step`).

    Each step moves, matches and sums the points of every active pair in C, returning only per-pair moments
    (error, centroids, cross-covariance); the closed-form alignment is solved from them
    (:func:`procrustes_from_moments`), so no (pairs, N, D) state is kept. With ``keep_idx`` iteration ``i``
    writes its correspondences to buffer ``i % 2`` of two (K, N) buffers.
    """
    dtype, dim, n_max = prob.src.dtype, prob.src.shape[-1], prob.src.shape[1]
    packed = _packed_targets(prob)
    # Per-pair state: a few (D, D) and (D,) tensors (x 3 for the temporaries of the alignment).
    per_pair = 3 * ((4 * dim * dim + 8 * dim + 8) * prob.src.element_size() + 64)
    block = max(1, int(memory_budget_mb * 2**20 // per_pair))
    out = _empty_flat(prob.n_pairs, dim, dtype, prob.src.device)
    bufs: tuple[Any, ...] = (None, None)
    if keep_idx:
        bufs = tuple(torch.zeros(prob.n_pairs, n_max, dtype=torch.int64) for _ in range(2))
    iterate = _run_compiled_block if WHOLE_LOOP and rules.transform in _fused_nn.run_transforms() else None
    for k0 in range(0, prob.n_pairs, block):
        kk = torch.arange(k0, min(prob.n_pairs, k0 + block))
        err, rot, trans, conv, iters = (iterate or _iterate_compiled_block)(prob, rules, packed, kk, bufs)
        out.err[kk], out.rot[kk], out.trans[kk], out.conv[kk], out.iters[kk] = err, rot, trans, conv, iters
    if not keep_idx:
        return out
    odd = (out.iters % 2 == 1).unsqueeze(1)
    idx = torch.where(odd, bufs[1], bufs[0])
    prev = torch.where(odd, bufs[0], bufs[1]) if need_prev else None
    return out._replace(idx=idx, prev=prev)


def _run_compiled_block(prob: _Problem, rules: _Stopping, packed, kk: torch.Tensor, bufs):
    """:func:`_iterate_compiled_block` with the whole iteration in C (:func:`._fused_nn.icp_run`).

    Each pair runs to its end in the kernel; only the pairs whose rotation solve needs the SVD (rank-deficient
    or near-reflection cross-covariances, where the Newton solve of :func:`procrustes_from_moments` falls back
    to it) come back to Python, get the SVD rotation, and continue in C. Same steps and stopping rules; the
    results agree with the per-step loop to float rounding (tested).
    """
    m_a, b_a = kk // prob.batch, kk % prob.batch
    n_a = prob.slen[b_a]
    rot, trans = prob.start(b_a, m_a)
    a, dim, dtype = kk.numel(), prob.src.shape[-1], prob.src.dtype
    st = _fused_nn.RunState(
        rot,
        trans,
        torch.zeros(a, dtype=dtype),
        torch.zeros(a, dtype=torch.int64),
        torch.zeros(a, dim, dtype=dtype),
        torch.zeros(a, dim, dtype=dtype),
        torch.zeros(a, dim, dim, dtype=dtype),
        torch.zeros(a, dtype=torch.uint8),
    )
    keep_idx = bufs[0] is not None
    settings: dict[str, Any] = dict(
        transform=rules.transform,
        max_iterations=rules.max_iterations,
        tolerance=rules.tolerance,
        relative_tolerance=rules.relative_tolerance,
        newton_steps=NEWTON_STEPS,
        idx_bufs=bufs if keep_idx else None,
    )
    _fused_nn.icp_run(prob.src, b_a, n_a, m_a, st, prob.tgt, packed, idx_row=kk if keep_idx else None, **settings)
    while True:
        sel = (st.status == _fused_nn.NEEDS_SVD).nonzero().squeeze(1)
        if not sel.numel():
            break
        r_new, t_new = procrustes_from_moments(st.p_bar[sel], st.q_bar[sel], st.cov[sel], rules.transform, "svd")
        sub = _fused_nn.RunState(
            r_new.contiguous(),
            t_new.contiguous(),
            st.err[sel],
            st.iters[sel] + 1,
            st.p_bar[sel],
            st.q_bar[sel],
            st.cov[sel],
            torch.zeros(sel.numel(), dtype=torch.uint8),
        )
        _fused_nn.icp_run(
            prob.src,
            b_a[sel],
            n_a[sel],
            m_a[sel],
            sub,
            prob.tgt,
            packed,
            idx_row=kk[sel] if keep_idx else None,
            **settings,
        )
        st.rot[sel], st.trans[sel], st.err[sel], st.iters[sel], st.status[sel] = (
            sub.rot,
            sub.trans,
            sub.err,
            sub.iters,
            sub.status,
        )
        st.p_bar[sel], st.q_bar[sel], st.cov[sel] = sub.p_bar, sub.q_bar, sub.cov
    return st.err, st.rot, st.trans, st.status == _fused_nn.CONVERGED, st.iters


def _iterate_compiled_block(prob: _Problem, rules: _Stopping, packed, kk: torch.Tensor, bufs):
    """ICP of the pairs ``kk`` (target-major indices) in the compiled kernel: (err, rot, trans, conv, iters)."""
    m_a, b_a = kk // prob.batch, kk % prob.batch
    n_a = prob.slen[b_a]
    rot, trans = prob.start(b_a, m_a)
    err, p_bar, q_bar, cov = _fused_nn.icp_step(prob.src, b_a, n_a, m_a, rot, trans, prob.tgt, packed, bufs[0], kk)
    iters = torch.zeros(kk.numel(), dtype=torch.int64)
    conv = torch.zeros(kk.numel(), dtype=torch.bool)
    act, row_a, err_a = torch.arange(kk.numel()), kk, err.clone()
    it = 0
    while act.numel() and it < rules.max_iterations:
        it += 1
        r_new, t_new = procrustes_from_moments(p_bar, q_bar, cov, rules.transform, method="compiled")
        e_new, _, q_bar, cov = _fused_nn.icp_step(
            prob.src, b_a, n_a, m_a, r_new, t_new, prob.tgt, packed, bufs[it % 2], row_a
        )
        stop = rules.stop(err_a, e_new)
        done = stop | (it >= rules.max_iterations)
        err_a = e_new
        fin = done.nonzero().squeeze(1)
        if fin.numel():
            pos = act[fin]
            rot[pos], trans[pos], err[pos], iters[pos], conv[pos] = r_new[fin], t_new[fin], e_new[fin], it, stop[fin]
            keep = (~done).nonzero().squeeze(1)
            act, row_a, b_a, n_a, m_a = act[keep], row_a[keep], b_a[keep], n_a[keep], m_a[keep]
            err_a, p_bar, q_bar, cov = err_a[keep], p_bar[keep], q_bar[keep], cov[keep]
    return err, rot, trans, conv, iters


# ----------------------------------------------------------------------------- torch engine


def _correspond(x, valid, n_points, m_act, tgt_s, prepared, budget_mb):
    """Nearest target points of the transformed points ``x`` (A, N, D) of pairs whose
    target indices ``m_act`` (A,) are sorted (torch engine). Returns idx (A, N), matched q (A, N, D),
    error (A,)."""
    xv = x[valid]
    models, pairs = torch.unique_consecutive(m_act, return_counts=True)
    row_end = n_points.cumsum(0)[pairs.cumsum(0) - 1]
    idx_v = torch.empty(xv.shape[0], dtype=torch.int64, device=x.device)
    start = 0
    for model, end in zip(models.tolist(), row_end.tolist()):
        idx_v[start:end] = nearest_indices(xv[start:end], prepared[model], budget_mb, fused=False)
        start = end
    idx = torch.zeros(valid.shape, dtype=torch.int64, device=x.device)
    idx[valid] = idx_v
    q = tgt_s[m_act.unsqueeze(1), idx]
    diff = x - q
    sq = torch.where(valid, (diff * diff).sum(-1), 0.0)
    return idx, q, sq.sum(1) / n_points.to(x.dtype)


def _run_torch(prob: _Problem, rules: _Stopping, memory_budget_mb: float, keep_idx: bool, need_prev: bool) -> _Flat:
    """The iteration in torch (any device): (pairs, N, D) state per block of pairs, one chunked ``addmm`` +
    ``argmin`` search per target cloud over all active query rows, the Newton rotation solve in torch.

    Half the budget holds the iteration state of a block of pairs, half the distance blocks. Pairs are processed
    target-major (k = m * B + b) in blocks, each trimmed to its longest source. (Bucketing the sources by length
    was tried: more, smaller blocks cost more than the padding.)
    """
    device, dtype = prob.src.device, prob.src.dtype
    n_max, dim = prob.src.shape[1], prob.src.shape[-1]
    prepared = _prepared_targets(prob)
    per_pair = n_max * (dim * prob.src.element_size() * 12 + 8 * 4) + dim * dim * prob.src.element_size() * 4 + 64
    block = max(1, int(memory_budget_mb * 2**19 // per_pair))
    out = _empty_flat(prob.n_pairs, dim, dtype, device)
    idx_all: Any = torch.zeros(prob.n_pairs, n_max, dtype=torch.int64, device=device) if keep_idx else None
    prev_all: Any = torch.zeros(prob.n_pairs, n_max, dtype=torch.int64, device=device) if need_prev else None
    for k0 in range(0, prob.n_pairs, block):
        kk = torch.arange(k0, min(prob.n_pairs, k0 + block), device=device)
        err, rot, trans, conv, iters, idx, prev = _iterate_torch_block(
            prob, rules, prepared, kk, memory_budget_mb / 2, need_prev
        )
        out.err[kk], out.rot[kk], out.trans[kk], out.conv[kk], out.iters[kk] = err, rot, trans, conv, iters
        n_trim = idx.shape[1]
        if keep_idx:
            idx_all[kk, :n_trim] = idx
        if need_prev:
            prev_all[kk, :n_trim] = prev
    return out._replace(idx=idx_all, prev=prev_all)


def _iterate_torch_block(
    prob: _Problem, rules: _Stopping, prepared, kk: torch.Tensor, dist_budget: float, need_prev: bool
):
    """ICP of the pairs ``kk`` in torch: (err, rot, trans, conv, iters, idx, prev) with (A, N') indices."""
    m_blk, b_blk = kk // prob.batch, kk % prob.batch
    n_blk = prob.slen[b_blk]
    n_trim = int(n_blk.max())
    rot, trans = prob.start(b_blk, m_blk)
    src_blk = prob.src[b_blk, :n_trim]
    valid_blk = prob.smask[b_blk, :n_trim]
    w_blk = valid_blk.to(prob.src.dtype)
    x = apply_transform(src_blk, rot, trans)
    idx, q_blk, err = _correspond(x, valid_blk, n_blk, m_blk, prob.tgt, prepared, dist_budget)
    prev: Any = idx.clone() if need_prev else None
    iters = torch.zeros(kk.numel(), dtype=torch.int64, device=kk.device)
    conv = torch.zeros(kk.numel(), dtype=torch.bool, device=kk.device)
    # Compacted state of the active pairs; a pair's results are written back when it stops.
    act = torch.arange(kk.numel(), device=kk.device)
    p_a, q_a, w_a, valid_a, n_a, m_a = src_blk, q_blk, w_blk, valid_blk, n_blk, m_blk
    err_a, idx_a = err, idx
    it = 0
    while act.numel() and it < rules.max_iterations:
        it += 1
        r_new, t_new = procrustes(p_a, q_a, w_a, transform=rules.transform, method="newton")
        x = apply_transform(p_a, r_new, t_new)
        idx_new, q_new, e_new = _correspond(x, valid_a, n_a, m_a, prob.tgt, prepared, dist_budget)
        stop = rules.stop(err_a, e_new)
        done = stop | (it >= rules.max_iterations)
        fin = done.nonzero().squeeze(1)
        if fin.numel():
            pos = act[fin]
            rot[pos], trans[pos], idx[pos], err[pos] = r_new[fin], t_new[fin], idx_new[fin], e_new[fin]
            iters[pos], conv[pos] = it, stop[fin]
            if need_prev:
                prev[pos] = idx_a[fin]
            keep = (~done).nonzero().squeeze(1)
            act = act[keep]
            p_a, w_a, valid_a, n_a, m_a = p_a[keep], w_a[keep], valid_a[keep], n_a[keep], m_a[keep]
            q_a, err_a, idx_a = q_new[keep], e_new[keep], idx_new[keep]
        else:
            q_a, err_a, idx_a = q_new, e_new, idx_new
    return err, rot, trans, conv, iters, idx, prev


def _empty_flat(n_pairs: int, dim: int, dtype, device) -> _Flat:
    return _Flat(
        torch.zeros(n_pairs, dtype=dtype, device=device),
        torch.eye(dim, dtype=dtype, device=device).repeat(n_pairs, 1, 1),
        torch.zeros(n_pairs, dim, dtype=dtype, device=device),
        torch.zeros(n_pairs, dtype=torch.bool, device=device),
        torch.zeros(n_pairs, dtype=torch.int64, device=device),
        None,
        None,
    )


# ----------------------------------------------------------------------------- differentiable re-solve


def _differentiable_resolve(source, target, prob: _Problem, flat: _Flat, transform: str):
    """(err, rot, trans) with autograd: the final alignment re-solved (SVD, custom backward) from the
    correspondences it was solved from (``flat.prev``), the error from the final ones (``flat.idx``).

    Nearest-neighbour indices are piecewise constant, so this equals the engine's result in value. Pairs with 0
    iterations keep their (constant) initial transform.
    """
    m_all = torch.arange(prob.models, device=source.device).repeat_interleave(prob.batch)
    b_all = torch.arange(prob.batch, device=source.device).repeat(prob.models)
    src_g = torch.where(prob.smask.unsqueeze(-1), source, 0.0)
    tgt_g = torch.where(prob.tmask.unsqueeze(-1), target, 0.0)
    # index_select / flat gathers, not advanced indexing: the backward of x[idx] with repeated indices adds
    # in a thread-dependent order on CPU (gradients differed run to run with 2 threads), index_select's does not
    p = src_g.index_select(0, b_all)
    n_tgt, p_max, dim = tgt_g.shape
    flat_tgt = tgt_g.reshape(n_tgt * p_max, dim)

    def matched(idx: torch.Tensor) -> torch.Tensor:  # tgt_g[m_all[:, None], idx], (K, N, D)
        rows = (m_all.unsqueeze(1) * p_max + idx).reshape(-1)
        return flat_tgt.index_select(0, rows).reshape(idx.shape + (dim,))

    w = prob.smask[b_all].to(source.dtype)
    r_g, t_g = procrustes(p, matched(cast(torch.Tensor, flat.prev)), w, transform=transform, method="svd")
    fixed = (flat.iters == 0).view(-1, 1)
    if bool(fixed.any()):
        r_g = torch.where(fixed.unsqueeze(-1), flat.rot, r_g)
        t_g = torch.where(fixed, flat.trans, t_g)
    diff = apply_transform(p, r_g, t_g) - matched(cast(torch.Tensor, flat.idx))
    err = ((diff * diff).sum(-1) * w).sum(1) / prob.slen[b_all].to(source.dtype)
    return err, r_g, t_g


# ----------------------------------------------------------------------------- entry point


def batched_icp(
    source: torch.Tensor,
    target: torch.Tensor,
    source_lengths: torch.Tensor | Sequence[int] | None = None,
    target_lengths: torch.Tensor | Sequence[int] | None = None,
    *,
    transform: str = "se3",
    init: torch.Tensor | tuple[torch.Tensor, torch.Tensor] | None = None,
    max_iterations: int = 50,
    tolerance: float = 1e-9,
    relative_tolerance: float = 1e-6,
    memory_budget_mb: float = DEFAULT_MEMORY_BUDGET_MB,
    return_correspondences: bool = False,
    engine: str = "auto",
) -> ICPResult:
    """Register every source cloud against every target cloud with ICP.

    Args:
        source: (B, N, D) padded source (test) clouds: x, y, z in mm, then any
            label columns.
        target: (M, P, D) padded target (reference) clouds, same dtype/device.
        source_lengths: (B,) valid points per source, 1..N (None: all N).
        target_lengths: (M,) valid points per target, 1..P (None: all P).
            Padded entries are ignored whatever they hold (even NaN).
        transform: ``"se3"`` (rigid on x, y, z, labels untouched; needs
            D >= 3), ``"paper"`` (full D x D orthogonal R = V U^T of the
            paper, no reflection fix) or ``"translation"`` (x, y, z only).
        init: initial transforms used for the first correspondence search:
            None (identity), a tensor (..., D+1, D+1) of homogeneous matrices
            or a pair ``(R (..., D, D), t (..., D))``, broadcastable to
            (B, M, ...) (e.g. (M, D+1, D+1) per target or (B, 1, ...) per
            source; see :func:`yaw_hypotheses`). No gradient flows into it.
        max_iterations: >= 0 alignment steps at most (0: evaluate ``init``).
        tolerance: stop (converged) when the error drops below this (mm^2).
        relative_tolerance: stop (converged) when ``(e_prev - e) / e_prev``
            is at most this.
        memory_budget_mb: bound, in MB, on the temporary memory of the
            distance blocks and the per-block iteration state (the inputs,
            the (B, M, ...) outputs and, when differentiating, the autograd
            graph of the final alignment are not counted; nor, with
            ``return_correspondences`` or when differentiating, the int64
            correspondence buffers of every pair: up to ~2x the (B, M, N)
            output).
        return_correspondences: also return the (B, M, N) final indices.
        engine: ``"auto"`` (default: the compiled CPU kernel where it applies,
            else torch; warns once if the kernel cannot be built, see
            :func:`resolve_engine`), ``"compiled"`` (CPU, float32/float64,
            D <= 5; raises ``ValueError`` if unavailable) or ``"torch"`` (any
            device). Both engines give the same results (same iterations,
            errors equal to rounding); a near tie of two target points can
            fall the other way in the torch engine's summation order
            (float32: 1 pair in 40,000 at the paper's size; float64: only
            with exact ties, e.g. integer lattice clouds; docs/registration.md).

    Returns:
        :class:`ICPResult`. When ``source`` or ``target`` requires grad (and
        grad mode is on), ``error``, ``rotation`` and ``translation`` are
        differentiable: the final alignment is recomputed with autograd from
        the correspondences it was solved from, and the error from the final
        correspondences (nearest-neighbour indices are piecewise constant).
    """
    prob = _validate(source, target, source_lengths, target_lengths, init)
    check_transform(transform, prob.src.shape[-1])
    rules = _Stopping(
        transform,
        _check_number("max_iterations", max_iterations, integer=True),
        _check_number("tolerance", tolerance),
        _check_number("relative_tolerance", relative_tolerance),
    )
    memory_budget_mb = _check_number("memory_budget_mb", memory_budget_mb, strict=True)
    if math.isinf(memory_budget_mb):
        raise ValueError("memory_budget_mb: expected a finite number")
    chosen = resolve_engine(engine, prob.tgt)
    need_grad = torch.is_grad_enabled() and (source.requires_grad or target.requires_grad)
    keep_idx = need_grad or return_correspondences
    if prob.n_pairs == 0:
        flat = _empty_flat(0, prob.src.shape[-1], prob.src.dtype, prob.src.device)
        flat = flat._replace(idx=torch.zeros(0, prob.src.shape[1], dtype=torch.int64, device=prob.src.device))
    else:
        run = _run_compiled if chosen == "compiled" else _run_torch
        with torch.no_grad(), stage("registration"):
            flat = run(prob, rules, memory_budget_mb, keep_idx, need_grad)
    err, rot, trans = flat.err, flat.rot, flat.trans
    if need_grad and prob.n_pairs:
        err, rot, trans = _differentiable_resolve(source, target, prob, flat, transform)

    def bm(x):  # target-major (M * B, ...) -> (B, M, ...)
        return x.reshape((prob.models, prob.batch) + x.shape[1:]).transpose(0, 1)

    corr = None
    if return_correspondences:
        valid = prob.smask[torch.arange(prob.batch, device=prob.src.device).repeat(prob.models)]
        corr = bm(torch.where(valid, cast(torch.Tensor, flat.idx), -1)).contiguous()  # kept for correspondences
    return ICPResult(bm(err), bm(rot), bm(trans), bm(flat.conv).contiguous(), bm(flat.iters).contiguous(), corr)


# ----------------------------------------------------------------------------- hypotheses


def yaw_hypotheses(centroids: torch.Tensor, num: int, dim: int | None = None) -> tuple[torch.Tensor, torch.Tensor]:
    """Initial transforms rotating a cloud about the vertical (z) axis through its centroid.

    Hypothesis k turns by ``2 pi k / num`` (k = 0 is the identity):
    ``x -> Rz (x - c) + c`` on x, y, z; label coordinates untouched.

    Args:
        centroids: (B, C) centroids, C >= 3 (only x, y, z are used; mm).
        num: number of hypotheses K >= 1.
        dim: point dimension D of the returned transforms (default C).

    Returns:
        ``(R (B, K, D, D), t (B, K, D))``. To register every hypothesis,
        repeat the sources with ``source.repeat_interleave(K, 0)`` (and the
        lengths likewise) and pass ``init=(R.reshape(B * K, 1, D, D),
        t.reshape(B * K, 1, D))``; then :func:`select_best_hypothesis`.
    """
    if not isinstance(centroids, torch.Tensor) or centroids.ndim != 2 or centroids.shape[1] < 3:
        raise ValueError(f"centroids: expected a (B, C >= 3) tensor, got {getattr(centroids, 'shape', centroids)!r}")
    num = _check_number("num", num, integer=True, minimum=1)
    dim = centroids.shape[1] if dim is None else _check_number("dim", dim, integer=True, minimum=3)
    batch = centroids.shape[0]
    angle = torch.arange(num, dtype=centroids.dtype, device=centroids.device) * (2 * math.pi / num)
    cos, sin = torch.cos(angle), torch.sin(angle)
    rot = torch.eye(dim, dtype=centroids.dtype, device=centroids.device).repeat(num, 1, 1)
    rot[:, 0, 0], rot[:, 0, 1], rot[:, 1, 0], rot[:, 1, 1] = cos, -sin, sin, cos
    c = centroids[:, :3]
    t3 = c.unsqueeze(1) - torch.einsum("kij,bj->bki", rot[:, :3, :3], c)
    trans = torch.zeros(batch, num, dim, dtype=centroids.dtype, device=centroids.device)
    trans[..., :3] = t3
    return rot.expand(batch, num, dim, dim).clone(), trans


def select_best_hypothesis(result: ICPResult, num: int) -> tuple[ICPResult, torch.Tensor]:
    """Keep, per (source, target), the hypothesis with the lowest error.

    Args:
        result: :class:`ICPResult` of B * K sources laid out as
            ``source.repeat_interleave(K, 0)`` (hypotheses of source b at
            rows b*K .. b*K+K-1).
        num: K.

    Returns:
        ``(best ICPResult with (B, M, ...) fields, index (B, M) int64 of the
        chosen hypothesis)``; ties go to the lowest k. Differentiable in the
        error (through the chosen hypothesis).
    """
    num = _check_number("num", num, integer=True, minimum=1)
    rows, models = result.error.shape
    if rows % num:
        raise ValueError(f"num: {rows} result rows are not a multiple of num={num}")
    batch = rows // num
    err = result.error.reshape(batch, num, models)
    best = err.detach().argmin(1)  # (B, M)

    def pick(x):
        if x is None:
            return None
        x = x.reshape((batch, num, models) + x.shape[2:])
        index = best.view(batch, 1, models, *([1] * (x.ndim - 3))).expand((batch, 1, models) + x.shape[3:])
        return x.gather(1, index).squeeze(1)

    return ICPResult(*(pick(f) for f in result)), best
