"""Figures of an evaluation: rates against touches (Figs. 6-8) and confusion matrices.

The functions draw on a given matplotlib ``Axes`` or create a stand-alone
``Figure`` (Agg canvas, no pyplot state, safe in worker processes), and
return the Figure.
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Literal

import numpy as np

from .naming import DESCRIPTOR_TITLES, FAMILY_TITLES, parse_method_name
from .result import EvaluationResult

if TYPE_CHECKING:
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure

__all__ = [
    "plot_rates",
    "plot_confusion",
    "confusion_images",
    "save_figure",
    "render_figure",
    "save_image",
    "method_label",
    "new_figure",
    "figure_of",
]

_FAMILY_STYLE = {"icp": ("tab:green", "s"), "bow": ("tab:blue", "o"), "iclap": ("tab:red", "^")}
_DESC_COLOR = {"tactile_sift": "tab:blue", "zernike": "tab:orange", "hu": "tab:green", "raw": "tab:purple"}


def new_figure(
    figsize: tuple[float, float] = (6.4, 4.2), layout: Literal["constrained"] | None = "constrained"
) -> tuple[Figure, Axes]:
    """A matplotlib Figure with an Agg canvas and one Axes: (fig, ax).

    ``layout``: matplotlib's layout engine (``"constrained"``, default), or None for fixed margins (the caller's
    ``subplots_adjust``; far cheaper to draw for figures with many tick labels).
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=figsize, layout=layout)
    FigureCanvasAgg(fig)
    return fig, fig.add_subplot(1, 1, 1)


def figure_of(ax: Axes) -> Figure:
    """The Figure that ``ax`` is drawn on (the top-level one when ``ax`` is on a sub-figure)."""
    fig = ax.get_figure(root=True)
    if fig is None:
        raise ValueError("ax: the Axes is not on a Figure")
    return fig


def method_label(method: str) -> str:
    """Legend label: ``"iclap/zernike" -> "iCLAP (Zernike moment)"``, ``"icp" -> "ICP"``."""
    family, desc = parse_method_name(method)
    label = FAMILY_TITLES.get(family, family)
    if desc is not None:
        label += f" ({DESCRIPTOR_TITLES.get(desc, desc)})"
    rest = method.split("/")[2:]
    if rest:
        label += " " + "/".join(rest)
    return label


def _style(method: str, methods: list[str]):
    family, desc = parse_method_name(method)
    families = {parse_method_name(m)[0] for m in methods}
    if len(families) == 1 and desc is not None:  # e.g. Fig. 6: BoW with four descriptors
        return _DESC_COLOR.get(desc), "o"
    return _FAMILY_STYLE.get(family, (None, "o"))


_SPARE_COLORS = tuple(f"tab:{c}" for c in ("orange", "purple", "brown", "pink", "olive", "cyan", "gray"))
_SPARE_MARKERS = ("D", "v", "P", "X", "*", "<", ">", "h")


def _styles(methods: list[str]) -> dict[str, tuple[str, str]]:
    """(colour, marker) of every method: the family / descriptor style (:func:`_style`), and a colour and
    marker of their own for methods without one or whose style another method of the figure already has
    (e.g. ``iclap-ordered/zernike`` beside ``iclap/zernike``: one line, one look)."""
    out: dict[str, tuple[str, str]] = {}
    used: set[tuple[str | None, str]] = set()
    spare_c = [c for c in _SPARE_COLORS]
    k = 0
    for method in methods:
        color, marker = _style(method, methods)
        if color is None or (color, marker) in used:
            taken = {c for c, _ in used} | {color}
            free = [c for c in spare_c if c not in taken] or list(_SPARE_COLORS)
            color, marker = free[0], _SPARE_MARKERS[k % len(_SPARE_MARKERS)]
            k += 1
        used.add((color, marker))
        out[method] = (color, marker)
    return out


def plot_rates(
    result: EvaluationResult | Mapping[str, Mapping[int, float]],
    methods: list[str] | None = None,
    *,
    ax: Axes | None = None,
    spread: str | None = "std",
    title: str | None = None,
    percent: bool = True,
    labels: dict[str, str] | None = None,
) -> Figure:
    """Recognition rate against the number of touches, one line per method.

    Args:
        result: an :class:`EvaluationResult`, or {method: {m: rate}} rates (no spread).
        methods: methods to draw (default: all, in run order).
        ax: matplotlib Axes to draw on (default: a new Figure).
        spread: band over the folds: ``"std"`` (mean ± std of the fold rates),
            ``"range"`` (lowest to highest fold), or None.
        title: axes title.
        percent: y axis in percent (else fractions in [0, 1]).
        labels: optional {method: legend label}.

    Returns:
        The matplotlib Figure.
    """
    if spread not in (None, "std", "range"):
        raise ValueError(f"spread: expected 'std', 'range' or None, got {spread!r}")
    if isinstance(result, EvaluationResult):
        rates = result.rates()
        fold_rates = result.fold_rates()
    elif isinstance(result, dict):
        rates, fold_rates, spread = result, None, None
    else:
        raise ValueError(f"result: expected an EvaluationResult or a rates dict, got {type(result).__name__}")
    methods = list(rates) if methods is None else list(methods)
    for m in methods:
        if m not in rates:
            raise ValueError(f"methods: {m!r} is not in the result; known: {list(rates)}")
    if ax is None:
        fig, ax = new_figure()
    else:
        fig = figure_of(ax)
    scale = 100.0 if percent else 1.0
    styles = _styles(methods)
    for method in methods:
        ms = sorted(rates[method])
        y = np.array([rates[method][m] for m in ms]) * scale
        color, marker = styles[method]
        label = (labels or {}).get(method, method_label(method))
        ax.plot(ms, y, marker=marker, ms=4, color=color, label=label)
        if spread is not None and fold_rates is not None:
            fr = [fold_rates[method][m] for m in ms]
            if spread == "std":
                lo = np.array([v.mean() - v.std() for v in fr]) * scale
                hi = np.array([v.mean() + v.std() for v in fr]) * scale
            else:
                lo = np.array([v.min() for v in fr]) * scale
                hi = np.array([v.max() for v in fr]) * scale
            ax.fill_between(ms, lo, hi, color=ax.lines[-1].get_color(), alpha=0.15, linewidth=0)
    ax.set_xlabel("number of touches m")
    ax.set_ylabel("recognition rate (%)" if percent else "recognition rate")
    ax.set_ylim(0, 100 if percent else 1)
    all_ms = sorted({m for k in methods for m in rates[k]})
    if all_ms:
        ax.set_xlim(min(all_ms) - 0.5, max(all_ms) + 0.5)
        if len(all_ms) <= 20:
            ax.set_xticks(all_ms)
    ax.grid(True, alpha=0.3)
    ax.legend(loc="lower right", fontsize="small")
    if title:
        ax.set_title(title)
    return fig


#: above this many objects a confusion matrix is drawn at a fixed size, not one labelled row per object
MAX_LABELLED_CLASSES = 60


def plot_confusion(
    result: EvaluationResult,
    method: str,
    m: int | None = None,
    *,
    ax: Axes | None = None,
    normalize: bool = True,
    names: bool = True,
) -> Figure:
    """Confusion matrix of ``method`` at m touches (default: the largest m) as an image.

    Args:
        result: the evaluation.
        method: method name.
        m: touch count (default ``result.touches[-1]``).
        ax: Axes to draw on (default: a new Figure).
        normalize: show row fractions (each true object sums to 1) instead of counts.
        names: label the axes with object names (else ids).

    With more than ``MAX_LABELLED_CLASSES`` objects the figure has a fixed
    size (11 x 10 in) and every ``ceil(n / 20)``-th id is labelled (999
    objects at 0.32 in each would be a 38,000-pixel square image, several GB);
    ``names`` is then ignored (the sampled ticks show ids).

    Returns:
        The matplotlib Figure.
    """
    m = result.touches[-1] if m is None else int(m)
    cm = _confusion_matrix(result, method, m, normalize)
    n = len(result.classes)
    many = n > MAX_LABELLED_CLASSES  # e.g. the 999 random meshes: a fixed-size image, every k-th id labelled
    at = list(range(0, n, int(np.ceil(n / 20)))) if many else list(range(n))
    ticks = [f"{result.classes[i]}" for i in at]
    if names and not many:
        ticks = [f"{c} {nm}" for c, nm in zip(result.classes, result.class_names)]
    if ax is None and many:
        fig, ax = new_figure((11.0, 10.0), layout=None)  # about 1 pixel per class at 120 dpi, not n x 0.32 in
        fig.subplots_adjust(left=0.1, right=0.95, bottom=0.07, top=0.95)
    elif ax is None:
        # Fixed margins sized from the longest tick label (7 pt: ~0.075 in per character): the constrained
        # layout engine measured every label several times and took most of the main job's figure time.
        size = max(4.0, 0.32 * n + 2.5)
        left_in = 0.45 + 0.06 * max(len(t) for t in ticks)
        width = size + 1.0 + max(0.0, left_in - 1.0)
        fig, ax = new_figure((width, size), layout=None)
        fig.subplots_adjust(left=left_in / width, right=1 - 0.45 / width, bottom=0.55 / size, top=1 - 0.35 / size)
    else:
        fig = figure_of(ax)
    im = ax.imshow(cm, cmap="Blues", vmin=0, vmax=1 if normalize else None)
    ax.set_xticks(at, [str(result.classes[i]) for i in at], fontsize=7, rotation=90 if many else 0)
    ax.set_yticks(at, ticks, fontsize=7)
    ax.set_xlabel("predicted object")
    ax.set_ylabel("true object")
    ax.set_title(_confusion_title(method, m, result.rates()[method].get(m)), fontsize=9)
    fig.colorbar(im, ax=ax, fraction=0.046, pad=0.04)
    return fig


def _confusion_matrix(result: EvaluationResult, method: str, m: int, normalize: bool) -> np.ndarray:
    cm = result.confusion(method, m).astype(np.float64)
    return cm / np.maximum(cm.sum(axis=1, keepdims=True), 1) if normalize else cm


def _confusion_title(method: str, m: int, rate: float | None) -> str:
    return f"{method_label(method)}, m={m}" + ("" if rate is None else f": {100 * rate:.1f}%")


def confusion_images(
    result: EvaluationResult, methods: Sequence[str] | None = None, m: int | None = None, dpi: int = 120
) -> dict[str, np.ndarray]:
    """The normalised confusion matrices of several methods as pixels, drawn fast.

    Every image equals ``render_figure(plot_confusion(result, method, m), dpi)`` pixel for pixel (tested),
    but the tick labels, axis labels and colorbar, which are the same for every method, are drawn once:
    each method then draws only its image, the tick marks, the frame and the title over a copy of that
    background (blitting), about 3x faster for the main job's 13 methods.

    Args:
        result: the evaluation.
        methods: method names (default: all, in ``result.methods`` order).
        m: touch count (default the largest).
        dpi: resolution.

    Returns:
        {method: (H, W, 4) uint8 RGBA pixels}.
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    methods = list(result.methods) if methods is None else [str(x) for x in methods]
    if not methods:
        return {}
    m = result.touches[-1] if m is None else int(m)
    rates = result.rates()
    fig = plot_confusion(result, methods[0], m)
    fig.set_dpi(dpi)
    canvas = fig.canvas if isinstance(fig.canvas, FigureCanvasAgg) else FigureCanvasAgg(fig)
    ax = fig.axes[0]
    (im,) = ax.images
    # what changes per method and what is drawn over it, in the order of a full draw (image, tick marks,
    # frame, title; the tick labels and the colorbar stay in the background, they do not overlap these)
    marks = [
        line for axis in (ax.xaxis, ax.yaxis) for t in axis.get_major_ticks() for line in (t.tick1line, t.tick2line)
    ]
    front = [im, *marks, *ax.spines.values(), ax.title]
    shown = [a.get_visible() for a in front]
    for a in front:
        a.set_visible(False)
    canvas.draw()
    background = canvas.copy_from_bbox(fig.bbox)
    for a, v in zip(front, shown):
        a.set_visible(v)
    out = {}
    for method in methods:
        im.set_data(_confusion_matrix(result, method, m, True))
        ax.set_title(_confusion_title(method, m, rates[method].get(m)), fontsize=9)
        canvas.restore_region(background)
        for a in front:
            ax.draw_artist(a)
        out[method] = np.array(canvas.buffer_rgba(), dtype=np.uint8)
    return out


def render_figure(fig: Figure, dpi: int = 120) -> np.ndarray:
    """The Figure drawn once at ``dpi``: (H, W, 4) uint8 RGBA pixels (for :func:`save_image` and TensorBoard)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    fig.set_dpi(dpi)
    canvas = fig.canvas if isinstance(fig.canvas, FigureCanvasAgg) else FigureCanvasAgg(fig)
    canvas.draw()
    return np.array(canvas.buffer_rgba(), dtype=np.uint8)


def save_image(image: np.ndarray, path: str | os.PathLike) -> Path:
    """Write (H, W, 3 or 4) uint8 pixels (e.g. from :func:`render_figure`) as PNG (parent folders created)."""
    from matplotlib.image import imsave

    img = np.asarray(image)
    if img.ndim != 3 or img.shape[2] not in (3, 4) or img.dtype != np.uint8:
        raise ValueError(f"image: expected (H, W, 3 or 4) uint8 pixels, got {img.shape} {img.dtype}")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    imsave(path, img)
    return path


def save_figure(fig: Figure, path: str | os.PathLike, dpi: int = 120) -> Path:
    """Save a Figure as PNG (parent folders created); returns the Path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=dpi)
    return path
