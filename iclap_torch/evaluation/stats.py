"""Paired comparisons of recognizers: hierarchical bootstrap intervals of rate differences.

A difference between two methods is a finding only when its paired interval
excludes 0. Both methods must have been scored on *identical draws* (the
same test sets of the same held-out explorations of the same worlds);
:func:`leave_one_out` guarantees that for the methods of one run, and
:func:`check_paired` checks it for methods from separate runs (by the
per-draw fingerprints ``EvaluationResult.draw_key``).

The statistic
-------------
At m touches the rate of a method is the mean over worlds (independent
simulated datasets / recording sessions) of the mean over that world's folds
of the fold rate (the fraction of that fold's draws at m recognised
correctly). With one world and equal folds this is exactly
``EvaluationResult.rates()``. The paired difference is rate(a) - rate(b),
which equals the same mean taken over the per-draw differences
correct_a - correct_b (in {-1, 0, 1}), so resampling draws resamples pairs.

The bootstrap (hierarchical, paired)
------------------------------------
Each replicate resamples, with replacement, nested in this order (the
``levels`` argument picks which are resampled; the others are kept as they are):

1. ``"world"``: W worlds out of the W worlds (skipped when W = 1);
2. ``"fold"``: within each chosen world, as many folds as it has, out of its
   folds (the held-out exploration indices);
3. ``"draw"``: within each chosen (world, fold) and each object, as many draws
   as that cell has, out of that cell's draws (the repeated test sets taken
   from one held-out exploration). Every draw keeps its pair (a, b).

The objects are a fixed stratum (the object set is the design, not a sample):
every resampled fold contains every object. Resampling is independent for
each slot, so a world or fold drawn twice gets two independent inner
resamples. Resampling at every level of a nested design is the conservative
choice (it counts the lower-level variance once more at each level; Davison &
Hinkley 1997, Sec. 3.8; Ren et al. 2010, "Nonparametric bootstrapping for
hierarchical data", J. Appl. Stat. 37(9)), so intervals err on the wide side.
The interval is the percentile interval of the replicates at ``level``
(default 95 %); ``p_value`` is the two-sided bootstrap p-value
2 min(P*(d <= 0), P*(d >= 0)), floored at 1/n_boot; ``significant`` means the
interval excludes 0. No correction for multiple comparisons is applied: the
marks are per (pair, m); pre-declare the m of interest (the tables use 5, 10, 20).

Typical use::

    from iclap_torch.evaluation import paired_difference, paired_differences
    d = paired_difference(result, "iclap/zernike", "icp")     # result: EvaluationResult (one or several worlds)
    d.mean, d.ci_low, d.ci_high, d.significant                 # (M,) arrays over d.touches, rates in [-1, 1]
    d.at(10)                                                   # {"m": 10, "mean": ..., "ci_low": ..., ...}
    diffs = paired_differences(result)                         # every Table I pair, one joint bootstrap
    boot = bootstrap_rates(result); boot.interval("icp")       # rate intervals per method
"""

from __future__ import annotations

import os
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import cast

import numpy as np

from .._checks import is_integer
from .naming import parse_method_name
from .result import EvaluationResult

__all__ = [
    "LEVELS",
    "BootstrapRates",
    "PairedDifference",
    "bootstrap_rates",
    "check_bootstrap_settings",
    "paired_difference",
    "paired_differences",
    "table1_pairs",
    "check_paired",
    "format_differences_markdown",
    "write_differences_csv",
    "significance_mark",
    "format_rate_intervals_markdown",
    "write_rate_intervals_csv",
]

LEVELS = ("world", "fold", "draw")
_CHUNK_ELEMENTS = 2_000_000  # resampled draws per bootstrap chunk (bounds the memory to some tens of MB)


def _check_levels(levels) -> tuple[str, ...]:
    if isinstance(levels, str):
        levels = (levels,)
    try:
        levels = tuple(levels)
    except TypeError:
        raise TypeError(
            f"levels: expected a level name or a sequence of them from {LEVELS}, got {type(levels).__name__}"
        ) from None
    bad = [lv for lv in levels if lv not in LEVELS]
    if bad:
        raise ValueError(f"levels: unknown level(s) {bad}; choose from {LEVELS}")
    return levels


def _check_common(n_boot, level) -> tuple[int, float]:
    if not is_integer(n_boot):
        raise TypeError(f"n_boot: expected an integer number of bootstrap replicates, got {n_boot!r}")
    n_boot = int(n_boot)
    if n_boot < 1:
        raise ValueError(f"n_boot: expected >= 1 bootstrap replicates, got {n_boot}")
    if isinstance(level, (bool, np.bool_)) or not isinstance(level, (int, float, np.integer, np.floating)):
        raise TypeError(f"level: expected a confidence level in (0, 1), got {level!r}")
    level = float(level)
    if not 0.0 < level < 1.0:
        raise ValueError(f"level: expected a confidence level in (0, 1), got {level}")
    return n_boot, level


def check_bootstrap_settings(
    n_boot: int, level: float, levels: str | Sequence[str], seed: int
) -> tuple[int, float, tuple[str, ...], int]:
    """The checks :func:`bootstrap_rates` makes on its settings, for callers that want them before evaluating.

    Returns:
        (n_boot, level, levels, seed) normalised.

    Raises:
        TypeError / ValueError: naming ``n_boot``, ``level``, ``levels`` or ``seed``.
    """
    n_boot, level = _check_common(n_boot, level)
    return n_boot, level, _check_levels(levels), _check_seed(seed)


def _check_seed(seed) -> int:
    if not is_integer(seed):
        raise TypeError(f"seed: expected an integer, got {seed!r}")
    return int(seed)


def _check_touches(touches) -> list[int] | None:
    """None, one touch count or a sequence of them -> list of ints (TypeError naming ``touches`` otherwise)."""
    if touches is None:
        return None
    if is_integer(touches):
        return [int(touches)]
    if isinstance(touches, (str, bytes)) or not isinstance(touches, Iterable):
        raise TypeError(f"touches: expected a touch count or a sequence of them (ints), got {touches!r}")
    out = []
    for i, t in enumerate(touches):
        if not is_integer(t):
            raise TypeError(f"touches[{i}]: expected an integer touch count, got {t!r}")
        out.append(int(t))
    return out


def _check_name(value, name: str) -> str:
    if not isinstance(value, str):
        raise TypeError(f"{name}: expected a method name (str), got {type(value).__name__} {value!r}")
    return value


def _check_methods(methods) -> list[str]:
    """One method name (str) or a sequence of names -> list of names."""
    if isinstance(methods, str):
        return [methods]
    if isinstance(methods, (bytes, Mapping)) or not isinstance(methods, Iterable):
        raise TypeError(f"methods: expected a method name or a sequence of names, got {type(methods).__name__}")
    return [_check_name(m, f"methods[{i}]") for i, m in enumerate(methods)]


def _check_pairs(pairs) -> list[tuple[str, str]]:
    """A sequence of (method_a, method_b) -> list of str pairs (TypeError naming ``pairs`` otherwise)."""
    if isinstance(pairs, (str, bytes, Mapping)) or not isinstance(pairs, Iterable):
        raise TypeError(f"pairs: expected a sequence of (method_a, method_b) tuples, got {type(pairs).__name__}")
    out = []
    for i, p in enumerate(pairs):
        if isinstance(p, (str, bytes)) or not isinstance(p, Sequence) or len(p) != 2:
            raise TypeError(
                f"pairs[{i}]: expected a (method_a, method_b) tuple of two method names, got {p!r} "
                "(pass a list of tuples, e.g. [('iclap/zernike', 'icp')])"
            )
        out.append((_check_name(p[0], f"pairs[{i}][0]"), _check_name(p[1], f"pairs[{i}][1]")))
    return out


def _as_result(results, name: str = "results") -> EvaluationResult:
    """An EvaluationResult, or a non-empty list of them (concatenated as worlds 0, 1, ...).

    Raises:
        TypeError naming ``name`` for anything else: a string, a mapping,
        a non-iterable, nested lists or elements that are not EvaluationResult objects.
    """
    if isinstance(results, EvaluationResult):
        return results
    if isinstance(results, (str, bytes, Mapping)) or not isinstance(results, Iterable):
        raise TypeError(f"{name}: expected an EvaluationResult or a list of them, got {type(results).__name__}")
    items = list(results)
    if not items:
        raise ValueError(f"{name}: expected an EvaluationResult or a non-empty list of them, got an empty list")
    for i, item in enumerate(items):
        if not isinstance(item, EvaluationResult):
            raise TypeError(f"{name}[{i}]: expected an EvaluationResult, got {type(item).__name__}")
    if len(items) == 1:
        return items[0]
    return EvaluationResult.concat(items)


@dataclass
class PairedDifference:
    """Rate of ``method_a`` minus rate of ``method_b`` per m, paired over identical draws.

    Attributes:
        method_a, method_b: the compared methods (difference = a - b).
        touches: (M,) the touch counts m.
        mean: (M,) point estimate of the difference (rates in [0, 1], so in [-1, 1]).
        ci_low, ci_high: (M,) bounds of the percentile bootstrap interval at ``level``.
        p_value: (M,) two-sided bootstrap p-value (floored at 1 / n_boot).
        significant: (M,) bool, the interval excludes 0.
        level: confidence level (0.95).
        n_boot: bootstrap replicates.
        levels: resampled levels (see the module docstring).
        n_worlds: independent datasets; n_units: (world, fold) units with draws.
    """

    method_a: str
    method_b: str
    touches: list[int]
    mean: np.ndarray
    ci_low: np.ndarray
    ci_high: np.ndarray
    p_value: np.ndarray
    significant: np.ndarray
    level: float
    n_boot: int
    levels: tuple[str, ...]
    n_worlds: int
    n_units: int
    replicates: np.ndarray | None = field(default=None, repr=False)

    def at(self, m: int) -> dict:
        """{"m", "mean", "ci_low", "ci_high", "p_value", "significant"} at m touches (ValueError if not evaluated)."""
        m = int(m)
        if m not in self.touches:
            raise ValueError(f"m: {m} touches not in this comparison; evaluated: {self.touches}")
        i = self.touches.index(m)
        return {
            "m": m,
            "mean": float(self.mean[i]),
            "ci_low": float(self.ci_low[i]),
            "ci_high": float(self.ci_high[i]),
            "p_value": float(self.p_value[i]),
            "significant": bool(self.significant[i]),
        }

    def rows(self) -> list[dict]:
        """One dict per m (see :meth:`at`) with ``method_a`` and ``method_b``."""
        return [{"method_a": self.method_a, "method_b": self.method_b, **self.at(m)} for m in self.touches]

    def __repr__(self) -> str:
        parts = [
            f"m={m}: {100 * self.mean[i]:+.1f} [{100 * self.ci_low[i]:+.1f}, {100 * self.ci_high[i]:+.1f}]"
            f"{'*' if self.significant[i] else ''}"
            for i, m in enumerate(self.touches[:3])
        ]
        more = ", ..." if len(self.touches) > 3 else ""
        return f"PairedDifference({self.method_a} - {self.method_b}, points: {', '.join(parts)}{more})"


@dataclass
class BootstrapRates:
    """Joint bootstrap replicates of the rates of several methods (same resamples for all).

    Attributes:
        methods: K method names.
        touches: M touch counts.
        estimate: (K, M) rates in [0, 1] (see the module docstring; NaN where a method has no draw).
        replicates: (n_boot, K, M) bootstrap replicates of ``estimate``.
        level, levels, n_worlds, n_units: as in :class:`PairedDifference`.
    """

    methods: list[str]
    touches: list[int]
    estimate: np.ndarray
    replicates: np.ndarray
    level: float
    levels: tuple[str, ...]
    n_worlds: int
    n_units: int

    def _index(self, method: str) -> int:
        if method not in self.methods:
            raise ValueError(f"method: {method!r} not bootstrapped; known: {self.methods}")
        return self.methods.index(method)

    def interval(self, method: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(rate, ci_low, ci_high), each (M,), of one method at ``level``."""
        k = self._index(method)
        lo, hi = _percentile(self.replicates[:, k], self.level)
        return self.estimate[k].copy(), lo, hi

    def difference(self, method_a: str, method_b: str) -> PairedDifference:
        """The paired difference rate(a) - rate(b) from the joint replicates."""
        a, b = self._index(method_a), self._index(method_b)
        if a == b:
            raise ValueError(f"method_b: compare {method_a!r} with another method")
        est = self.estimate[a] - self.estimate[b]
        rep = self.replicates[:, a] - self.replicates[:, b]
        lo, hi = _percentile(rep, self.level)
        n = rep.shape[0]
        le = np.mean(rep <= 0, axis=0)
        ge = np.mean(rep >= 0, axis=0)
        p = np.clip(2.0 * np.minimum(le, ge), 1.0 / n, 1.0)
        sig = (lo > 0) | (hi < 0)
        return PairedDifference(
            method_a,
            method_b,
            list(self.touches),
            est,
            lo,
            hi,
            p,
            sig,
            self.level,
            n,
            self.levels,
            self.n_worlds,
            self.n_units,
            replicates=rep,
        )


def _percentile(rep: np.ndarray, level: float) -> tuple[np.ndarray, np.ndarray]:
    alpha = 1.0 - level
    q = np.quantile(rep, [alpha / 2.0, 1.0 - alpha / 2.0], axis=0)
    # bring the bounds onto the lattice of exact values (quantile interpolation on ties can leave 1e-17 noise)
    return np.round(q[0], 12), np.round(q[1], 12)


def _cells(world, fold, obj, m_sel_values):
    """Pad the draws of one m into cells (world, fold, object): index arrays and counts."""
    wu, wi = np.unique(world, return_inverse=True)
    W = len(wu)
    # folds present per world, numbered 0..F_w-1
    fi = np.zeros(len(fold), dtype=np.int64)
    n_folds = np.zeros(W, dtype=np.int64)
    for w in range(W):
        sel = wi == w
        fu, inv = np.unique(fold[sel], return_inverse=True)
        fi[sel] = inv
        n_folds[w] = len(fu)
    ou, oi = np.unique(obj, return_inverse=True)
    O = len(ou)
    F = int(n_folds.max())
    counts = np.zeros((W, F, O), dtype=np.int64)
    np.add.at(counts, (wi, fi, oi), 1)
    R = int(counts.max())
    # rank of each draw within its cell (stable: order of appearance)
    order = np.lexsort((np.arange(len(wi)), oi, fi, wi))
    key = (wi * F + fi) * O + oi
    ks = key[order]
    starts = np.r_[0, np.flatnonzero(np.diff(ks)) + 1]
    rank = np.empty(len(ks), dtype=np.int64)
    run_len = np.diff(np.r_[starts, len(ks)])
    rank[order] = np.arange(len(ks)) - np.repeat(starts, run_len)
    K = m_sel_values.shape[0]
    vals = np.zeros((W, F, O, R, K), dtype=np.int8)
    vals[wi, fi, oi, rank] = m_sel_values.T.astype(np.int8)
    return vals, counts, n_folds


def _point(vals, counts, n_folds):
    """(K,) estimate: mean over worlds of the mean over folds of the fold rate."""
    sums = vals.sum(axis=(2, 3), dtype=np.int64)  # (W, F, K)
    n = counts.sum(axis=2)  # (W, F)
    with np.errstate(invalid="ignore", divide="ignore"):
        fr = sums / n[..., None]
    F = counts.shape[1]
    mask = np.arange(F)[None, :] < n_folds[:, None]
    world_mean = np.where(mask[..., None], fr, 0.0).sum(1) / n_folds[:, None]
    return world_mean.mean(0)


def _replicates(vals, counts, n_folds, n_boot, levels, rng):
    W, F, O, R, K = vals.shape
    out = np.empty((n_boot, K))
    # one flat table of draws plus a zero row that padded (absent) draws point to; the K correctness
    # bits of a draw are packed into bit fields of uint64 words wide enough for a fold's count, so one
    # gather + one integer sum counts all methods at once
    bits = max(1, int(np.ceil(np.log2(O * R + 1))))
    per_word = max(1, 64 // bits)
    words = -(-K // per_word)
    flat = np.zeros((W * F * O * R + 1, words), dtype=np.uint64)
    v = vals.reshape(W * F * O * R, K).astype(np.uint64)
    for k in range(K):
        flat[:-1, k // per_word] |= v[:, k] << np.uint64(bits * (k % per_word))
    field_mask = np.uint64((1 << bits) - 1)
    zero_row = W * F * O * R
    per_boot = max(W * F * O * R, 1)
    chunk = max(1, min(n_boot, _CHUNK_ELEMENTS // per_boot))
    fslot = np.arange(F)
    rr = np.arange(R)
    valid = fslot[None, :] < n_folds[:, None]  # (W, F) folds with draws
    uniform = bool(np.all(counts[valid] == R))
    flat = np.ascontiguousarray(flat.T).T  # column-major: each word's column is contiguous
    for b0 in range(0, n_boot, chunk):
        b = min(chunk, n_boot - b0)
        if "world" in levels and W > 1:
            ws = rng.integers(0, W, size=(b, W))
        else:
            ws = np.broadcast_to(np.arange(W), (b, W))
        nf = n_folds[ws]  # (b, W)
        fmask = fslot[None, None, :] < nf[..., None]  # (b, W, F)
        if "fold" in levels:
            fs = np.floor(rng.random((b, W, F)) * nf[..., None]).astype(np.int64)
        else:
            fs = np.broadcast_to(fslot, (b, W, F))
        fs = np.where(fmask, np.minimum(fs, nf[..., None] - 1), 0)
        cell = (ws[..., None] * F + fs).astype(np.int32)  # (b, W, F) index of the (world, fold) unit
        cnt = counts.reshape(W * F, O)[cell]  # (b, W, F, O)
        base = (cell[..., None] * O + np.arange(O, dtype=np.int32)) * R  # (b, W, F, O)
        if "draw" in levels:
            if uniform:  # every cell holds R draws: no padding
                u = rng.integers(0, R, size=(b, W, F, O, R), dtype=np.int32)
            else:
                u = (rng.random((b, W, F, O, R)) * cnt[..., None]).astype(np.int32)  # floor (non-negative)
            idx = base[..., None] + u
        else:
            idx = base[..., None] + rr.astype(np.int32)
        if not uniform:
            idx = np.where(rr < cnt[..., None], idx, np.int32(zero_row))
        idx = idx.reshape(-1)
        sums = np.empty((b * W * F, K), dtype=np.int64)
        for w in range(words):  # 1-D gathers are much faster than row gathers
            g = flat[:, w][idx].reshape(b * W * F, O * R).sum(axis=1, dtype=np.uint64)
            for k in range(w * per_word, min(K, (w + 1) * per_word)):
                sums[:, k] = (g >> np.uint64(bits * (k % per_word))) & field_mask
        sums = sums.reshape(b, W, F, K)
        n = cnt.sum(axis=3)  # (b, W, F)
        fr = sums / np.maximum(n, 1)[..., None]
        world_mean = np.where(fmask[..., None], fr, 0.0).sum(2) / nf[..., None]  # (b, W, K)
        out[b0 : b0 + b] = world_mean.mean(1)
    return out


def bootstrap_rates(
    results: EvaluationResult | Sequence[EvaluationResult],
    methods: Sequence[str] | None = None,
    *,
    touches: Iterable[int] | None = None,
    n_boot: int = 2000,
    level: float = 0.95,
    levels: Sequence[str] = LEVELS,
    seed: int = 0,
    correct: dict[str, np.ndarray] | None = None,
) -> BootstrapRates:
    """Joint hierarchical bootstrap of the recognition rates of several methods.

    Args:
        results: an EvaluationResult (one or several worlds, see
            :meth:`EvaluationResult.concat`) or a list of single-world results
            (concatenated, worlds 0, 1, ...).
        methods: methods to bootstrap (default: all of the result); a single
            name (str) bootstraps that one method.
        touches: touch counts, a sequence of ints or one int (default: every m
            with draws); a string is refused (TypeError).
        n_boot: bootstrap replicates (2000 gives 95 % bounds to about +-0.5 points).
        level: confidence level of the intervals.
        levels: resampled levels, a subset of ("world", "fold", "draw").
        seed: seed of the resampling (reproducible).
        correct: optional {name: (N,) bool} correctness arrays on the result's
            draws, for methods that are not in ``results`` (see :func:`paired_difference`).

    Returns:
        :class:`BootstrapRates`; all methods share the same resamples, so
        :meth:`BootstrapRates.difference` is paired.

    Raises:
        TypeError: an argument of the wrong type (``results`` not an
            EvaluationResult or a list of them, a string as ``touches``, ...),
            naming the argument.
        ValueError: a bad value (unknown method or level, m without draws, ...),
            naming the argument.
    """
    result = _as_result(results)
    n_boot, level = _check_common(n_boot, level)
    levels = _check_levels(levels)
    seed = _check_seed(seed)
    touches = _check_touches(touches)
    if correct is not None and not isinstance(correct, Mapping):
        raise TypeError(f"correct: expected a dict {{method: (N,) bool array}}, got {type(correct).__name__}")
    correct = dict(correct or {})
    for k in correct:
        _check_name(k, "correct (a key)")
    if methods is None:
        methods = list(result.methods) + [k for k in correct if k not in result.methods]
    methods = _check_methods(methods)
    if not methods:
        raise ValueError("methods: expected at least one method")
    dup = sorted({k for k in methods if methods.count(k) > 1})
    if dup:
        raise ValueError(f"methods: duplicate method names {dup}")
    cols = []
    for k in methods:
        if k in correct:
            c = np.asarray(correct[k], dtype=bool)
            if c.shape != (result.num_draws,):
                raise ValueError(f"correct[{k!r}]: expected shape ({result.num_draws},), got {c.shape}")
        else:
            c = result.correct(k)
        cols.append(c)
    C = np.stack(cols) if cols else np.zeros((0, result.num_draws), dtype=bool)
    present = sorted({int(t) for t in np.unique(result.m)})
    if touches is None:
        touches = [t for t in result.touches if t in present]
    else:
        missing = [t for t in touches if t not in present]
        if missing:
            raise ValueError(f"touches: no draws with m = {missing}; evaluated: {present}")
    rng = np.random.default_rng(np.random.SeedSequence([seed, 0x57A75]))
    est = np.full((len(methods), len(touches)), np.nan)
    rep = np.full((n_boot, len(methods), len(touches)), np.nan)
    n_units = 0
    for j, t in enumerate(touches):
        sel = result.m == t
        vals, counts, n_folds = _cells(
            cast(np.ndarray, result.world)[sel], result.fold[sel], result.object_id[sel], C[:, sel]
        )
        n_units = max(n_units, int(n_folds.sum()))
        est[:, j] = _point(vals, counts, n_folds)
        rep[:, :, j] = _replicates(vals, counts, n_folds, n_boot, levels, rng)
    return BootstrapRates(methods, touches, est, rep, level, levels, len(result.worlds), n_units)


def check_paired(result_a: EvaluationResult, result_b: EvaluationResult) -> None:
    """Raise ValueError unless the two results were scored on identical draws.

    Compares the draw tables (world, fold, object, m, repeat, size) and, where
    both results carry them, the per-draw fingerprints ``draw_key`` (the drawn
    readings themselves). Results of one :func:`leave_one_out` call are
    always paired.
    """
    if not isinstance(result_a, EvaluationResult) or not isinstance(result_b, EvaluationResult):
        raise ValueError("result_a, result_b: expected EvaluationResult objects")
    if result_a is result_b:
        return
    if result_a.num_draws != result_b.num_draws:
        raise ValueError(f"result_b: not paired: {result_b.num_draws} draws vs {result_a.num_draws}")
    for name in ("world", "fold", "object_id", "m", "repeat", "size"):
        if not np.array_equal(getattr(result_a, name), getattr(result_b, name)):
            raise ValueError(f"result_b: not paired: the draws differ in {name!r} (another protocol, seed or dataset)")
    if result_a.draw_key is not None and result_b.draw_key is not None:
        if not np.array_equal(result_a.draw_key, result_b.draw_key):
            n = int(np.sum(result_a.draw_key != result_b.draw_key))
            raise ValueError(
                f"result_b: not paired: {n} draws hold other readings (draw_key differs; another dataset or draw seed)"
            )


def paired_difference(
    results: EvaluationResult | Sequence[EvaluationResult],
    method_a: str,
    method_b: str,
    *,
    other: EvaluationResult | Sequence[EvaluationResult] | None = None,
    touches: Iterable[int] | None = None,
    n_boot: int = 2000,
    level: float = 0.95,
    levels: Sequence[str] = LEVELS,
    seed: int = 0,
) -> PairedDifference:
    """Rate of ``method_a`` minus ``method_b`` per m, with a paired hierarchical bootstrap interval.

    Args:
        results: EvaluationResult (one or several worlds) or a list of
            single-world results (one per independent dataset seed).
        method_a, method_b: the methods (difference = a - b, rates in [0, 1]).
        other: optional second result (or list) holding ``method_b``, e.g. a
            separate run; it must have identical draws (:func:`check_paired`).
        touches, n_boot, level, levels, seed: see :func:`bootstrap_rates`.

    Returns:
        :class:`PairedDifference` with (M,) ``mean``, ``ci_low``, ``ci_high``,
        ``p_value``, ``significant`` over ``touches``.

    Raises:
        TypeError: ``results`` / ``other`` not an EvaluationResult or a list of
            them, a method name that is not a str, ... (naming the argument).
        ValueError: see :func:`bootstrap_rates`; also ``method_b`` equal to
            ``method_a`` without ``other``.
    """
    result = _as_result(results)
    method_a = _check_name(method_a, "method_a")
    method_b = _check_name(method_b, "method_b")
    if other is None:
        if method_a == method_b:
            raise ValueError(f"method_b: compare {method_a!r} with another method (or pass other=)")
        boot = bootstrap_rates(
            result, [method_a, method_b], touches=touches, n_boot=n_boot, level=level, levels=levels, seed=seed
        )
        return boot.difference(method_a, method_b)
    other = _as_result(other, "other")
    check_paired(result, other)
    name_b = method_b if method_b != method_a else f"{method_b} (other)"
    boot = bootstrap_rates(
        result,
        [method_a, name_b],
        touches=touches,
        n_boot=n_boot,
        level=level,
        levels=levels,
        seed=seed,
        correct={name_b: other.correct(method_b)},
    )
    d = boot.difference(method_a, name_b)
    d.method_b = method_b
    return d


def table1_pairs(methods: Sequence[str]) -> list[tuple[str, str]]:
    """The comparisons of Table I among ``methods``: for every ``iclap/<d>``, (iclap/<d>, icp) when
    a single ``icp`` family method exists, and (iclap/<d>, bow/<d>) when ``bow/<d>`` exists.

    Methods of other families (e.g. learned recognizers) are not paired here;
    pass explicit pairs to :func:`paired_differences` for them. ``methods`` is a
    sequence of names (a single string is refused: TypeError naming ``methods``).
    """
    if isinstance(methods, str):
        raise TypeError(f"methods: expected a sequence of method names, got the string {methods!r}")
    fam = {m: parse_method_name(m) for m in _check_methods(methods)}
    icps = [m for m, (f, _) in fam.items() if f == "icp"]
    bows = {d: m for m, (f, d) in fam.items() if f == "bow" and d is not None}
    pairs = []
    for m, (f, d) in fam.items():
        if f != "iclap" or d is None:
            continue
        if len(icps) == 1:
            pairs.append((m, icps[0]))
        if d in bows:
            pairs.append((m, bows[d]))
    return pairs


def paired_differences(
    results: EvaluationResult | Sequence[EvaluationResult],
    pairs: Sequence[tuple[str, str]] | None = None,
    *,
    touches: Iterable[int] | None = None,
    n_boot: int = 2000,
    level: float = 0.95,
    levels: Sequence[str] = LEVELS,
    seed: int = 0,
) -> dict[tuple[str, str], PairedDifference]:
    """{(a, b): PairedDifference} for several pairs of one result, from one joint bootstrap.

    Args:
        results: EvaluationResult or list of single-world results.
        pairs: a sequence of (method_a, method_b) tuples (default
            :func:`table1_pairs`); a string, or a pair that is not two names, is
            refused (TypeError naming ``pairs``).
        touches, n_boot, level, levels, seed: see :func:`bootstrap_rates`.
    """
    result = _as_result(results)
    pairs = table1_pairs(result.methods) if pairs is None else _check_pairs(pairs)
    if not pairs:
        return {}
    methods = list(dict.fromkeys([x for p in pairs for x in p]))
    boot = bootstrap_rates(result, methods, touches=touches, n_boot=n_boot, level=level, levels=levels, seed=seed)
    return {(a, b): boot.difference(a, b) for a, b in pairs}


def significance_mark(d: PairedDifference, m: int) -> str:
    """ "*" when the interval at m excludes 0, else ""."""
    return "*" if d.at(m)["significant"] else ""


def _fmt(d: PairedDifference, m: int) -> str:
    if m not in d.touches:
        return "—"
    a = d.at(m)
    return (
        f"{100 * a['mean']:+.1f} [{100 * a['ci_low']:+.1f}, {100 * a['ci_high']:+.1f}]{'*' if a['significant'] else ''}"
    )


def format_differences_markdown(
    diffs: dict[tuple[str, str], PairedDifference],
    touches: Iterable[int] = (5, 10, 20),
    labels: dict[str, str] | None = None,
) -> str:
    """Markdown table of paired differences in points: "mean [low, high]" with "*" where the interval excludes 0.

    ``touches``: the columns, touch counts m (ints; a string is refused: TypeError).
    """
    touches = _check_touches(touches) or []
    labels = labels or {}
    first = next(iter(diffs.values()), None)
    lines = ["| comparison | " + " | ".join(f"m={t}" for t in touches) + " |", "|---|" + "---|" * len(touches)]
    for (a, b), d in diffs.items():
        lines.append(f"| {labels.get(a, a)} − {labels.get(b, b)} | " + " | ".join(_fmt(d, t) for t in touches) + " |")
    if first is not None:
        lines.append("")
        lines.append(
            f"Points (rate differences x 100), paired bootstrap {100 * first.level:.0f} % interval over "
            f"{'/'.join(first.levels)} ({first.n_worlds} world(s), {first.n_boot} replicates); "
            "* = interval excludes 0."
        )
    return "\n".join(lines) + "\n"


def write_differences_csv(diffs: dict[tuple[str, str], PairedDifference], path: str | os.PathLike) -> Path:
    """Long CSV: method_a, method_b, m, mean, ci_low, ci_high, p_value, significant (rates in [-1, 1])."""
    import csv
    from pathlib import Path

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["method_a", "method_b", "m", "mean", "ci_low", "ci_high", "p_value", "significant"])
        for d in diffs.values():
            for r in d.rows():
                w.writerow(
                    [
                        r["method_a"],
                        r["method_b"],
                        r["m"],
                        r["mean"],
                        r["ci_low"],
                        r["ci_high"],
                        r["p_value"],
                        int(r["significant"]),
                    ]
                )
    return path


def format_rate_intervals_markdown(
    boot: BootstrapRates, touches: Iterable[int] = (1, 3, 5, 10, 15, 20), labels: dict[str, str] | None = None
) -> str:
    """Markdown table of rates in percent with their bootstrap interval, "mean [low, high]", one row per method.

    ``touches``: the columns, touch counts m (ints; those not bootstrapped are left out, and when none
    was, every bootstrapped m is a column; a string is refused: TypeError).
    """
    touches = [t for t in _check_touches(touches) or [] if t in boot.touches] or list(boot.touches)
    labels = labels or {}
    lines = ["| method | " + " | ".join(f"m={t}" for t in touches) + " |", "|---|" + "---|" * len(touches)]
    for method in boot.methods:
        rate, lo, hi = boot.interval(method)
        cells = []
        for t in touches:
            j = boot.touches.index(t)
            cells.append(f"{100 * rate[j]:.1f} [{100 * lo[j]:.1f}, {100 * hi[j]:.1f}]")
        lines.append(f"| {labels.get(method, method)} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def write_rate_intervals_csv(boot: BootstrapRates, path: str | os.PathLike) -> Path:
    """Long CSV of every method's rate at every bootstrapped m: method, m, rate, ci_low, ci_high (in [0, 1])."""
    import csv
    from pathlib import Path

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["method", "m", "rate", "ci_low", "ci_high"])
        for method in boot.methods:
            rate, lo, hi = boot.interval(method)
            for j, t in enumerate(boot.touches):
                w.writerow([method, int(t), float(rate[j]), float(lo[j]), float(hi[j])])
    return path
