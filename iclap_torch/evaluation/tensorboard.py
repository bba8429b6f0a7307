"""TensorBoard output of an evaluation (``torch.utils.tensorboard``).

Written into one run folder (``log_dir``), so that ``tensorboard --logdir
SWEEP_DIR`` shows one run per sweep job:

* scalars ``recognition_rate/<method>`` at step = m (rates in [0, 1]) and
  ``recognition_rate_std/<method>`` (spread over folds);
* one hparams record (HParams dashboard) with the flattened run settings and
  the final metrics ``hparam/<key>_rate@<m_max>`` and ``hparam/<key>_best_rate``,
  where ``<key>`` is the method family (``bow``, ``icp``, ``iclap``) when the run
  has one method of that family, so the metric names are the same in every job
  of a sweep, else the tag-safe method name (``iclap_zernike``);
* with ``differences`` (:func:`~iclap_torch.evaluation.stats.paired_differences`):
  scalars ``paired_difference/<a>_vs_<b>`` (rate difference a - b at step = m)
  with ``.../ci_low`` and ``.../ci_high``, shown as a band (a "Margin" chart of
  the Custom Scalars dashboard, category "paired differences"); with
  ``intervals`` (:func:`~iclap_torch.evaluation.stats.bootstrap_rates`) the rates
  get ``recognition_rate_ci/<method>/ci_low|ci_high`` and a band chart too;
* images ``confusion/<method>`` (confusion matrix at the largest m);
* a projector embedding of tactile descriptors with object labels (optional).
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from .naming import parse_method_name, tag_safe
from .plots import plot_confusion
from .result import EvaluationResult

if TYPE_CHECKING:
    from .stats import BootstrapRates

__all__ = ["write_tensorboard", "flatten_hparams", "hparam_metrics", "metric_keys"]


def flatten_hparams(params: Mapping, prefix: str = "", sep: str = ".") -> dict:
    """Flatten nested settings into {"a.b.c": value} with TensorBoard-friendly values.

    ints, floats, bools and strings stay; None becomes ``"None"``; lists and
    other values become their ``str``.
    """
    out: dict = {}
    for key, value in params.items():
        name = f"{prefix}{sep}{key}" if prefix else str(key)
        if isinstance(value, Mapping):
            out.update(flatten_hparams(value, name, sep))
        elif isinstance(value, (bool, int, float, str)):
            out[name] = value
        elif isinstance(value, np.generic):
            out[name] = value.item()
        else:
            out[name] = str(value)
    return out


def metric_keys(methods: list[str]) -> dict[str, str]:
    """{method: metric key}: the family when unique in ``methods``, else the tag-safe name."""
    families = [parse_method_name(m)[0] for m in methods]
    return {m: (f if families.count(f) == 1 else tag_safe(m)) for m, f in zip(methods, families)}


def hparam_metrics(result: EvaluationResult) -> dict[str, float]:
    """Final metrics: ``hparam/<key>_rate@<m_max>`` and ``hparam/<key>_best_rate`` (in [0, 1])."""
    rates = result.rates()
    out = {}
    for method, key in metric_keys(result.methods).items():
        r = rates.get(method) or {}
        if not r:
            continue
        m_max = max(r)
        out[f"hparam/{key}_rate@{m_max}"] = float(r[m_max])
        out[f"hparam/{key}_best_rate"] = float(max(r.values()))
    return out


def _pad_square(images):
    """Zero-pad (N, C, H, W) images to square (the projector's sprites must be square)."""
    import torch.nn.functional as F

    h, w = images.shape[-2:]
    s = max(h, w)
    left, top = (s - w) // 2, (s - h) // 2
    return F.pad(images, (left, s - w - left, top, s - h - top))


def write_tensorboard(
    result: EvaluationResult,
    log_dir: str | os.PathLike,
    hparams: Mapping | None = None,
    *,
    confusion: bool = True,
    embedding: tuple | None = None,
    embedding_tag: str = "descriptors",
    differences: Mapping | None = None,
    intervals: BootstrapRates | None = None,
    confusion_images: Mapping | None = None,
) -> Path:
    """Write the scalars, hparams, confusion images and embedding of ``result``.

    Args:
        result: the evaluation.
        log_dir: run folder for the events file (created).
        hparams: run settings (nested dicts are flattened, see :func:`flatten_hparams`).
        confusion: add ``confusion/<method>`` images at the largest m.
        embedding: optional ``(features, labels)`` or ``(features, labels,
            images)``: features (N, D) float, labels N strings (object names),
            images (N, 1, H, W) floats in [0, 1] shown as sprites (padded square); or a dict
            {projector tag: such a tuple} for several embeddings.
        embedding_tag: projector tag of a single (tuple) embedding.
        differences: optional {(a, b): PairedDifference} written as difference
            curves with their interval bands.
        intervals: optional BootstrapRates; rate interval bands per method.
        confusion_images: optional {method: (H, W, 3 or 4) uint8 pixels} of confusion matrices already
            drawn at the largest m (e.g. by :func:`~iclap_torch.evaluation.plots.render_figure` for the
            PNGs); those methods' matrices are not drawn again.

    Returns:
        ``log_dir`` as a Path.
    """
    from torch.utils.tensorboard import SummaryWriter
    from torch.utils.tensorboard.summary import hparams as hparams_summary

    log_dir = Path(log_dir)
    log_dir.mkdir(parents=True, exist_ok=True)
    rates, std = result.rates(), result.rate_std()
    writer = SummaryWriter(log_dir=str(log_dir))
    try:
        for method in result.methods:
            for m, r in sorted(rates.get(method, {}).items()):
                writer.add_scalar(f"recognition_rate/{method}", r, global_step=m)
                writer.add_scalar(f"recognition_rate_std/{method}", std[method][m], global_step=m)
        layout: dict = {}
        if differences:
            charts = {}
            for (a, b), d in differences.items():
                tag = f"paired_difference/{tag_safe(a)}_vs_{tag_safe(b)}"
                for i, m in enumerate(d.touches):
                    writer.add_scalar(tag, float(d.mean[i]), global_step=m)
                    writer.add_scalar(f"{tag}/ci_low", float(d.ci_low[i]), global_step=m)
                    writer.add_scalar(f"{tag}/ci_high", float(d.ci_high[i]), global_step=m)
                charts[f"{a} - {b} ({100 * d.level:.0f} % paired bootstrap)"] = [
                    "Margin",
                    [tag, f"{tag}/ci_low", f"{tag}/ci_high"],
                ]
            layout["paired differences"] = charts
        if intervals is not None:
            charts = {}
            for method in intervals.methods:
                rate, lo, hi = intervals.interval(method)
                tag = f"recognition_rate_ci/{tag_safe(method)}"
                for i, m in enumerate(intervals.touches):
                    writer.add_scalar(tag, float(rate[i]), global_step=m)
                    writer.add_scalar(f"{tag}/ci_low", float(lo[i]), global_step=m)
                    writer.add_scalar(f"{tag}/ci_high", float(hi[i]), global_step=m)
                charts[f"{method} ({100 * intervals.level:.0f} % bootstrap)"] = [
                    "Margin",
                    [tag, f"{tag}/ci_low", f"{tag}/ci_high"],
                ]
            layout["recognition rate with interval"] = charts
        if layout:
            writer.add_custom_scalars(layout)
        metrics = hparam_metrics(result)
        if hparams is not None:
            flat = flatten_hparams(hparams)
            exp, ssi, sei = hparams_summary(flat, metrics)
            fw = writer._get_file_writer()
            fw.add_summary(exp)
            fw.add_summary(ssi)
            fw.add_summary(sei)
        for k, v in metrics.items():
            writer.add_scalar(k, v)
        if confusion:
            drawn = dict(confusion_images or {})
            for method in result.methods:
                if method in drawn:
                    img = np.asarray(drawn[method])
                    writer.add_image(
                        f"confusion/{method}", img[..., :3], global_step=result.touches[-1], dataformats="HWC"
                    )
                    continue
                fig = plot_confusion(result, method)
                writer.add_figure(f"confusion/{method}", fig, global_step=result.touches[-1], close=False)
        if embedding is not None:
            import torch

            items = embedding.items() if isinstance(embedding, Mapping) else [(embedding_tag, embedding)]
            for tag, emb in items:
                if not isinstance(emb, (tuple, list)) or len(emb) not in (2, 3):
                    raise ValueError("embedding: expected (features, labels) or (features, labels, images)")
                feats = torch.as_tensor(np.asarray(emb[0], dtype=np.float32))
                labels = [str(x) for x in emb[1]]
                if feats.ndim != 2 or feats.shape[0] != len(labels):
                    raise ValueError(
                        f"embedding: features must be (N, D) with N labels, got {tuple(feats.shape)} and {len(labels)}"
                    )
                images = None
                if len(emb) == 3 and emb[2] is not None:
                    images = torch.as_tensor(np.asarray(emb[2], dtype=np.float32))
                    if images.ndim != 4 or images.shape[0] != feats.shape[0]:
                        raise ValueError(f"embedding: images must be (N, C, H, W), got {tuple(images.shape)}")
                    images = _pad_square(images)
                writer.add_embedding(feats, metadata=labels, label_img=images, tag=tag)
        writer.flush()
    finally:
        writer.close()
    return log_dir
