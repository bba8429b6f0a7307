"""Are the probabilities honest? Calibration of the top class and the live stopping rule.

* :func:`expected_calibration_error`: ECE of the top-class probability
  against correctness, with equal-width confidence bins (Guo et al. 2017):
  ``ECE = sum_b (n_b / N) |acc_b - conf_b|``.
* :func:`reliability_table` / :func:`plot_reliability`: the reliability diagram.
* :func:`stopping_rule`: what ``iclap recognize --threshold`` does on a
  sequence of posteriors: where it stops and whether it is right.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike

if TYPE_CHECKING:
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure

__all__ = ["expected_calibration_error", "reliability_table", "plot_reliability", "stopping_rule", "stopping_summary"]


def _conf_correct(confidence: ArrayLike, correct: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
    c = np.asarray(confidence, dtype=np.float64).reshape(-1)
    y = np.asarray(correct).reshape(-1)
    if c.shape != y.shape:
        raise ValueError(f"correct: expected {c.shape[0]} values (one per confidence), got {y.shape[0]}")
    if c.size and (np.any(~np.isfinite(c)) or c.min() < 0 or c.max() > 1):
        raise ValueError("confidence: expected probabilities in [0, 1]")
    return c, y.astype(np.float64)


def reliability_table(confidence: ArrayLike, correct: ArrayLike, n_bins: int = 10) -> list[dict]:
    """Per equal-width bin of [0, 1]: lo, hi, count, mean confidence, accuracy (NaN when empty).

    Args:
        confidence: (N,) top-class probabilities.
        correct: (N,) bool, the top class was the true object.
        n_bins: number of bins (>= 1); bin b is (b/n, (b+1)/n], the first one includes 0.
    """
    if int(n_bins) < 1:
        raise ValueError(f"n_bins: expected >= 1, got {n_bins}")
    c, y = _conf_correct(confidence, correct)
    n = int(n_bins)
    b = np.clip(np.ceil(c * n).astype(np.int64) - 1, 0, n - 1)
    rows = []
    for i in range(n):
        sel = b == i
        k = int(sel.sum())
        rows.append(
            {
                "lo": i / n,
                "hi": (i + 1) / n,
                "count": k,
                "confidence": float(c[sel].mean()) if k else float("nan"),
                "accuracy": float(y[sel].mean()) if k else float("nan"),
            }
        )
    return rows


def expected_calibration_error(confidence: ArrayLike, correct: ArrayLike, n_bins: int = 10) -> float:
    """ECE in [0, 1]: count-weighted mean |accuracy - confidence| over equal-width bins (see :func:`reliability_table`)."""
    rows = reliability_table(confidence, correct, n_bins)
    total = sum(r["count"] for r in rows)
    if total == 0:
        raise ValueError("confidence: no values")
    return float(sum(r["count"] * abs(r["accuracy"] - r["confidence"]) for r in rows if r["count"]) / total)


def plot_reliability(curves: dict, n_bins: int = 10, ax: Axes | None = None, title: str | None = None) -> Figure:
    """Reliability diagram: accuracy against confidence per method (ECE in the legend).

    Args:
        curves: {label: (confidence (N,), correct (N,))}.
        n_bins: bins of :func:`reliability_table`.
        ax: matplotlib Axes (default: a new Figure with an Agg canvas; no pyplot state, no backend switch).

    Returns:
        The matplotlib Figure.
    """
    from .plots import figure_of, new_figure

    if ax is None:
        fig, ax = new_figure((4.5, 4.5))
    else:
        fig = figure_of(ax)
    ax.plot([0, 1], [0, 1], color="0.6", lw=1, ls="--", label="calibrated")
    for label, (conf, corr) in curves.items():
        rows = [r for r in reliability_table(conf, corr, n_bins) if r["count"]]
        ece = expected_calibration_error(conf, corr, n_bins)
        ax.plot(
            [r["confidence"] for r in rows], [r["accuracy"] for r in rows], marker="o", label=f"{label} (ECE {ece:.3f})"
        )
    ax.set_xlim(0, 1)
    ax.set_ylim(0, 1)
    ax.set_xlabel("top-class probability")
    ax.set_ylabel("accuracy")
    if title:
        ax.set_title(title)
    ax.legend(fontsize=7, loc="upper left")
    return fig


def stopping_rule(
    top_probability: ArrayLike, predicted: ArrayLike, truth: int, threshold: float = 0.9, min_touches: int = 1
) -> dict:
    """The live stopping rule on one touch-by-touch sequence.

    Args:
        top_probability: (T,) top-class probability after touch 1..T.
        predicted: (T,) predicted object id after touch 1..T.
        truth: the true object id.
        threshold: stop at the first touch with top probability >= threshold.
        min_touches: never stop before this touch.

    Returns:
        {"stopped": bool, "touches": touch it stopped at (T if not), "wrong": stopped on a wrong object,
        "correct_at_end": the prediction at the last touch (stopped or not) is right}.
    """
    p = np.asarray(top_probability, dtype=np.float64).reshape(-1)
    q = np.asarray(predicted).reshape(-1)
    if p.shape != q.shape or p.size == 0:
        raise ValueError("predicted: expected one prediction per top probability (T >= 1)")
    if not 0 < float(threshold) <= 1:
        raise ValueError(f"threshold: must be in (0, 1], got {threshold}")
    hit = np.flatnonzero((p >= float(threshold)) & (np.arange(1, p.size + 1) >= int(min_touches)))
    if hit.size:
        i = int(hit[0])
        return {"stopped": True, "touches": i + 1, "wrong": bool(q[i] != truth), "correct_at_end": bool(q[i] == truth)}
    return {"stopped": False, "touches": int(p.size), "wrong": False, "correct_at_end": bool(q[-1] == truth)}


def stopping_summary(outcomes: list[dict]) -> dict:
    """Aggregate :func:`stopping_rule` outcomes: runs, stop rate, mean touches at a stop,
    wrong-stop rate (of the stops) and of all runs, accuracy at the end."""
    n = len(outcomes)
    if n == 0:
        raise ValueError("outcomes: empty")
    stops = [o for o in outcomes if o["stopped"]]
    wrong = sum(o["wrong"] for o in stops)
    return {
        "runs": n,
        "stop_rate": len(stops) / n,
        "mean_touches_at_stop": float(np.mean([o["touches"] for o in stops])) if stops else float("nan"),
        "wrong_of_stops": wrong / len(stops) if stops else float("nan"),
        "wrong_of_runs": wrong / n,
        "accuracy_at_end": float(np.mean([o["correct_at_end"] for o in outcomes])),
    }


def power_calibrate(
    proba: ArrayLike,
    truth: ArrayLike,
    m: ArrayLike,
    groups: ArrayLike,
    per_m: bool = True,
    grid: ArrayLike | None = None,
) -> np.ndarray:
    """Cross-fitted re-tempering of posteriors: ``p' ∝ p ** a`` (a per touch count m, or one a).

    Raising a softmax posterior to the power ``a`` is the same as dividing its
    temperature by ``a``. For every group g (e.g. a fold), ``a`` is the value
    of ``grid`` with the lowest negative log-likelihood of the true objects on
    the rows of the *other* groups (so no row calibrates itself), per m with
    ``per_m`` (m values not seen elsewhere use the pooled a).

    Args:
        proba: (N, C) posteriors.
        truth: (N,) column of the true object in ``proba``.
        m: (N,) touch count of each row.
        groups: (N,) group of each row (>= 2 distinct groups).
        per_m: one a per m (True) or one a overall.
        grid: candidate exponents (default 30 values, log-spaced 0.05..20).

    Returns:
        (N, C) re-tempered posteriors (the argmax, i.e. the predictions, is unchanged).
    """
    P = np.clip(np.asarray(proba, np.float64), 1e-300, None)
    L = np.log(P)
    truth = np.asarray(truth, np.int64)
    m = np.asarray(m)
    groups = np.asarray(groups)
    if L.ndim != 2 or truth.shape[0] != L.shape[0] or m.shape[0] != L.shape[0] or groups.shape[0] != L.shape[0]:
        raise ValueError("proba: expected (N, C) with truth, m and groups of length N")
    ug = np.unique(groups)
    if len(ug) < 2:
        raise ValueError("groups: cross-fitting needs at least two groups")
    grid = np.logspace(np.log10(0.05), np.log10(20.0), 30) if grid is None else np.asarray(grid, np.float64)
    rows = np.arange(L.shape[0])
    # NLL of every row for every exponent: (G, N)
    z = grid[:, None, None] * L[None]
    lse = np.logaddexp.reduce(z, axis=2)
    nll = lse - z[:, rows, truth]
    out = np.empty_like(P)

    def best(sel):
        return grid[int(np.argmin(nll[:, sel].sum(axis=1)))]

    for g in ug:
        test, fit = groups == g, groups != g
        a_all = best(fit)
        a = np.full(L.shape[0], a_all)
        if per_m:
            for mm in np.unique(m[test]):
                s = fit & (m == mm)
                if s.any():
                    a[test & (m == mm)] = best(s)
        zt = a[test, None] * L[test]
        out[test] = np.exp(zt - np.logaddexp.reduce(zt, axis=1, keepdims=True))
    return out
