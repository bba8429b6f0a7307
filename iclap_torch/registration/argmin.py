"""Exact-argmin fast path of the recognition: the best model of every test set, with losing pairs stopped early.

Recognition needs only the winner ``argmin_m error(b, m)`` of every source b. :func:`batched_icp_argmin`
runs the iteration of :func:`~iclap_torch.registration.batched_icp` (same steps, same stopping rules) and
stops a pair as soon as it provably cannot win:

* **upper bound** of the winner of b: ``U_b`` = the smallest current error over b's pairs. The ICP error
  is monotone non-increasing over the iterations (each alignment minimises the error over the same
  correspondences, which the previous transform was feasible for, over the same transform class, and the new
  nearest neighbours can only lower it), so the final error of every pair is at most its current one, and
  the winner's final error is at most ``U_b``.
* **lower bound** of a pair, valid for every transform the iteration can reach: with ``se3`` and
  ``translation`` the label columns (D > 3) are never moved, so a source point with label ``w_i`` is at
  squared distance at least ``min_j ||w_i - v_j||^2`` from every target point (labels ``v_j``), and
  ``L_bm = mean_i min_j ||w_i - v_j||^2`` bounds the error from below whatever the transform.

A pair with ``L_bm > U_b * (1 + margin)`` is stopped: its final error exceeds the winner's, so the
winners (ties to the lowest model index, as ``argmin``) are those of full registration. ``margin`` (default
1e-4, relative) covers the floating-point rounding of the errors (float32: ~1e-6 relative) and the
rounding-level increases that the stopping rule allows. For ``transform="paper"`` (the label axis rotates
too) and for 3-D clouds there is no such bound: nothing is stopped and the result is the full registration.

Measured on the paper workload (docs/benchmarks.md): the label bound is weak against the errors of the
paper's clouds (most words of a test set occur in most reference models), so it stops a few per cent of the
pairs, mostly 1-touch test sets at large label scales. Only the compiled engine prunes, and by default only
when the ICP iteration does not run whole in C (``icp.WHOLE_LOOP``; there the full registration is faster);
otherwise the full registration runs (same winners).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any, NamedTuple

import torch

from ..profiling import stage
from . import _fused_nn
from . import icp as _icp
from .alignment import check_transform, procrustes_from_moments
from .icp import _check_number, _Problem, _Stopping, _validate, batched_icp, resolve_engine, select_best_hypothesis
from .knn import DEFAULT_MEMORY_BUDGET_MB

__all__ = ["ArgminResult", "batched_icp_argmin", "label_lower_bounds"]


class ArgminResult(NamedTuple):
    """Result of :func:`batched_icp_argmin` for B sources x M targets.

    Attributes:
        best: (B,) int64 index of the target with the smallest error (ties: the lowest index), the same as
            ``batched_icp(...).error.argmin(1)`` (with ``prune=True`` and the whole C loop on, up to float32
            rounding of near-tied models: docs/registration.md).
        error: (B, M) final error where ``bounded`` is False (as :func:`batched_icp`), else a lower bound of
            the pair's full-registration error (the label bound; it exceeds the winner's error).
        bounded: (B, M) bool, True for the pairs stopped because they cannot win.
        iterations: (B, M) int64 alignment steps taken (fewer for stopped pairs).
    """

    best: torch.Tensor
    error: torch.Tensor
    bounded: torch.Tensor
    iterations: torch.Tensor


def label_lower_bounds(
    source: torch.Tensor,
    target: torch.Tensor,
    source_lengths: torch.Tensor,
    target_lengths: torch.Tensor,
    chunk: int = 256,
    memory_budget_mb: float = DEFAULT_MEMORY_BUDGET_MB,
) -> torch.Tensor:
    """(B, M) float64 ``mean_i min_j ||w_i - v_j||^2`` over the label columns 3.. of valid points.

    Args:
        source: (B, N, D) padded sources, D > 3 (x, y, z in mm, then labels).
        target: (M, P, D) padded targets.
        source_lengths: (B,) valid points; target_lengths: (M,).
        chunk: sources per block of the (chunk, N, m, K) distance tensor at most.
        memory_budget_mb: bound, in MB, on those blocks (fewer sources and targets per block as needed;
            K: the most distinct label vectors of a target).

    A lower bound of the ICP error of every pair under any transform that leaves the label columns unchanged
    (``se3``, ``translation``). Zeros for D <= 3.
    """
    B, N, D = source.shape
    M = target.shape[0]
    out = torch.zeros(B, M, dtype=torch.float64, device=source.device)
    if D <= 3 or B == 0 or M == 0:
        return out
    labels = []
    for j in range(M):
        v = target[j, : int(target_lengths[j]), 3:].to(torch.float64)
        labels.append(torch.unique(v, dim=0))
    K = max(len(v) for v in labels)
    # distinct label vectors per target, padded with +inf (never the minimum)
    vt = torch.full((M, K, D - 3), float("inf"), dtype=torch.float64, device=source.device)
    for j, v in enumerate(labels):
        vt[j, : len(v)] = v
    slen = source_lengths.to(source.device)
    # the (c, N, m, K, e) differences, their squares and the (c, N, m, K) sums, float64
    per_pair = 8 * N * K * (2 * (D - 3) + 1)
    pairs = max(1, int(memory_budget_mb * 2**20) // per_pair)
    m_step = max(1, min(M, pairs))
    c_step = max(1, min(int(chunk), pairs // m_step))
    valid_n = torch.arange(N, device=source.device)[None, :]
    for b0 in range(0, B, c_step):
        w = source[b0 : b0 + c_step, :, 3:].to(torch.float64)  # (c, N, e)
        valid = valid_n < slen[b0 : b0 + c_step, None]
        for j0 in range(0, M, m_step):
            diff = w[:, :, None, None, :] - vt[None, None, j0 : j0 + m_step]  # (c, N, m, K, e)
            d2 = torch.nan_to_num((diff * diff).sum(-1), nan=float("inf"), posinf=float("inf")).amin(-1)
            d2 = torch.where(valid[..., None], d2, 0.0)  # (c, N, m)
            out[b0 : b0 + c_step, j0 : j0 + m_step] = d2.sum(1) / slen[b0 : b0 + c_step, None].to(torch.float64)
    return out


def batched_icp_argmin(
    source: torch.Tensor,
    target: torch.Tensor,
    source_lengths: torch.Tensor | Sequence[int] | None = None,
    target_lengths: torch.Tensor | Sequence[int] | None = None,
    *,
    transform: str = "se3",
    init: Any = None,
    hypotheses: int = 1,
    max_iterations: int = 50,
    tolerance: float = 1e-9,
    relative_tolerance: float = 1e-6,
    margin: float = 1e-4,
    memory_budget_mb: float = DEFAULT_MEMORY_BUDGET_MB,
    engine: str = "auto",
    prune: bool | None = None,
) -> ArgminResult:
    """The best target of every source, as full :func:`batched_icp` registration finds it, with losers stopped.

    Args:
        source, target, source_lengths, target_lengths, transform, init, max_iterations, tolerance,
        relative_tolerance, memory_budget_mb, engine: as for :func:`batched_icp`.
        hypotheses: K >= 1; the sources are K consecutive rows per test set (``repeat_interleave``, e.g. the
            yaw hypotheses of ``init``), and a test set's error per target is the best of its K rows
            (:func:`select_best_hypothesis`). B must be a multiple of K; the result has B / K rows.
        margin: relative slack of the stopping test ``L > U (1 + margin)`` (>= 0; see the module docstring).
        prune: stop losing pairs (True), run the full registration (False), or ``None`` (default): prune only
            where the iteration would otherwise not run whole in C (``icp.WHOLE_LOOP`` off), because the full
            registration in the C loop is faster than this Python-driven pruning loop (docs/benchmarks.md).
            The winners are those of the step-by-step loop; the whole C loop's float32 errors differ from it
            by rounding, so ``prune=True`` with it on can differ at near ties (the default never does).

    Returns:
        :class:`ArgminResult` with (B / K, ...) fields.
    """
    prob = _validate(source, target, source_lengths, target_lengths, init)
    check_transform(transform, prob.src.shape[-1])
    rules = _Stopping(
        transform,
        _check_number("max_iterations", max_iterations, integer=True),
        _check_number("tolerance", tolerance),
        _check_number("relative_tolerance", relative_tolerance),
    )
    K = _check_number("hypotheses", hypotheses, integer=True, minimum=1)
    margin = _check_number("margin", margin)
    if prob.batch % K:
        raise ValueError(f"hypotheses: {prob.batch} source rows are not a multiple of hypotheses={K}")
    memory_budget_mb = _check_number("memory_budget_mb", memory_budget_mb, strict=True)
    if math.isinf(memory_budget_mb):  # as batched_icp (the pruned loop sizes its blocks from it)
        raise ValueError("memory_budget_mb: expected a finite number")
    chosen = resolve_engine(engine, prob.tgt)
    dim = prob.src.shape[-1]
    prunable = transform in ("se3", "translation") and dim > 3 and chosen == "compiled" and prob.n_pairs > 0
    if prune is None:
        prune = not _icp.WHOLE_LOOP
    if not prunable or not prune:  # no sound bound, no pruning loop for this engine, or not asked to prune
        res = batched_icp(
            source.detach(),
            target.detach(),
            prob.slen,
            prob.tlen,
            transform=transform,
            init=init,
            max_iterations=max_iterations,
            tolerance=tolerance,
            relative_tolerance=relative_tolerance,
            memory_budget_mb=memory_budget_mb,
            engine=chosen,
        )
        if K > 1:
            res = select_best_hypothesis(res, K)[0]
        err = res.error.detach()
        return ArgminResult(err.argmin(1), err, torch.zeros_like(err, dtype=torch.bool), res.iterations)
    with torch.no_grad(), stage("registration (argmin fast path)"):
        lb = label_lower_bounds(prob.src, prob.tgt, prob.slen, prob.tlen, memory_budget_mb=memory_budget_mb)
        err, bounded, iters = _run_pruned(prob, rules, memory_budget_mb, lb, K, float(margin))
    B = prob.batch // K

    def bm(x):  # target-major (M * B', ...) -> (B', M, ...)
        return x.reshape(prob.models, prob.batch).transpose(0, 1)

    err, bounded, iters = bm(err), bm(bounded), bm(iters)
    if K > 1:
        e3 = err.reshape(B, K, prob.models)
        pick = e3.argmin(1, keepdim=True)  # (B, 1, M): lowest k among equal errors, as select_best_hypothesis
        err = e3.gather(1, pick).squeeze(1)
        bounded = bounded.reshape(B, K, prob.models).gather(1, pick).squeeze(1)
        iters = iters.reshape(B, K, prob.models).gather(1, pick).squeeze(1)
    return ArgminResult(err.argmin(1), err, bounded, iters)


def _run_pruned(prob: _Problem, rules: _Stopping, memory_budget_mb: float, lb: torch.Tensor, K: int, margin: float):
    """The compiled iteration of :func:`batched_icp` with the stopping test of losing pairs (target-major)."""
    dtype, dim = prob.src.dtype, prob.src.shape[-1]
    packed = _icp._packed_targets(prob)
    per_pair = 3 * ((4 * dim * dim + 8 * dim + 8) * prob.src.element_size() + 64)
    block = max(1, int(memory_budget_mb * 2**20 // per_pair))
    n = prob.n_pairs
    err = torch.zeros(n, dtype=torch.float64)
    bounded = torch.zeros(n, dtype=torch.bool)
    iters = torch.zeros(n, dtype=torch.int64)
    ub = torch.full((prob.batch // K,), float("inf"), dtype=torch.float64)  # per test set: U_b
    lb_flat = lb.transpose(0, 1).reshape(-1)  # target-major like the pairs
    for k0 in range(0, n, block):
        kk = torch.arange(k0, min(n, k0 + block))
        e, bd, it = _iterate_pruned_block(prob, rules, packed, kk, lb_flat[kk], ub, K, margin)
        err[kk], bounded[kk], iters[kk] = e, bd, it
    return err.to(dtype), bounded, iters


def _iterate_pruned_block(prob, rules, packed, kk, lb_a, ub, K, margin):
    m_a, b_a = kk // prob.batch, kk % prob.batch
    g_a = b_a // K  # the test set of each source row
    n_a = prob.slen[b_a]
    r_a, t_a = prob.start(b_a, m_a)
    e_a, p_bar, q_bar, cov = _fused_nn.icp_step(prob.src, b_a, n_a, m_a, r_a, t_a, prob.tgt, packed, None, kk)
    A = kk.numel()
    err = e_a.to(torch.float64).clone()
    bounded = torch.zeros(A, dtype=torch.bool)
    iters = torch.zeros(A, dtype=torch.int64)
    act, row_a, ea64 = torch.arange(A), kk, e_a.to(torch.float64)
    ub.scatter_reduce_(0, g_a, ea64, reduce="amin")
    it = 0
    while act.numel() and it < rules.max_iterations:
        lose = lb_a > ub[g_a] * (1.0 + margin)
        if bool(lose.any()):
            pos = act[lose]
            err[pos], bounded[pos], iters[pos] = lb_a[lose], True, it
            keep = (~lose).nonzero().squeeze(1)
            act, row_a, b_a, n_a, m_a, g_a = act[keep], row_a[keep], b_a[keep], n_a[keep], m_a[keep], g_a[keep]
            e_a, ea64, lb_a, p_bar, q_bar, cov = e_a[keep], ea64[keep], lb_a[keep], p_bar[keep], q_bar[keep], cov[keep]
            if not act.numel():
                break
        it += 1
        r_new, t_new = procrustes_from_moments(p_bar, q_bar, cov, rules.transform, method="compiled")
        e_new, _, q_bar, cov = _fused_nn.icp_step(prob.src, b_a, n_a, m_a, r_new, t_new, prob.tgt, packed, None, row_a)
        en64 = e_new.to(torch.float64)
        ub.scatter_reduce_(0, g_a, en64, reduce="amin")
        stop = rules.stop(e_a, e_new)
        done = stop | (it >= rules.max_iterations)
        e_a, ea64 = e_new, en64
        fin = done.nonzero().squeeze(1)
        if fin.numel():
            pos = act[fin]
            err[pos], iters[pos] = en64[fin], it
            keep = (~done).nonzero().squeeze(1)
            act, row_a, b_a, n_a, m_a, g_a = act[keep], row_a[keep], b_a[keep], n_a[keep], m_a[keep], g_a[keep]
            e_a, ea64, lb_a, p_bar, q_bar, cov = e_a[keep], ea64[keep], lb_a[keep], p_bar[keep], q_bar[keep], cov[keep]
    return err, bounded, iters
