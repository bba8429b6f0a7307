"""Contact segmentation: which frames of a stream are touches.

Shared by the recorder (live sensor streams) and the simulator, so that a
recorded dataset and a simulated one define a "reading" the same way.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from .._checks import finite_number, integer

__all__ = ["contact_load", "segment_contacts"]


def _counts(name: str, value: Any, shape: tuple[int, ...] | None = None) -> np.ndarray:
    """``value`` as a float64 array of real, finite counts: (T, rows, cols) frames, or a baseline of ``shape``.

    Integer input cannot hold NaN and is not scanned (the recorder's uint16 streams cost one conversion).
    """
    a = np.asarray(value)
    if not (np.issubdtype(a.dtype, np.integer) or np.issubdtype(a.dtype, np.floating) or a.dtype == bool):
        raise ValueError(f"{name}: expected real counts, got dtype {a.dtype}")
    if shape is None and a.ndim != 3:
        raise ValueError(f"{name}: expected shape (T, rows, cols), got {a.shape}")
    if shape is not None and a.shape != shape:
        raise ValueError(f"{name}: expected shape {shape} (rows, cols of the frames), got {a.shape}")
    f = a.astype(np.float64, copy=False)
    if np.issubdtype(a.dtype, np.floating) and f.size and not np.isfinite(f).all():
        raise ValueError(f"{name}: contains NaN or infinite counts")
    return f


def contact_load(frames: np.ndarray, baseline: np.ndarray | None = None) -> np.ndarray:
    """Per-frame contact load: sum of counts above the baseline.

    Args:
        frames: (T, rows, cols) counts (real, finite).
        baseline: (rows, cols) idle-load counts (real, finite), or None (zero).

    Returns:
        (T,) float64 sum over taxels of max(frame - baseline, 0), in counts.

    Raises:
        ValueError: naming ``frames`` or ``baseline`` (shape, dtype, NaN or infinity).
    """
    f = _counts("frames", frames)
    if baseline is not None:
        f = f - _counts("baseline", baseline, f.shape[1:])
    return np.clip(f, 0.0, None).sum(axis=(1, 2))


def segment_contacts(
    frames: np.ndarray,
    baseline: np.ndarray | None = None,
    *,
    threshold: float = 50.0,
    min_taxels: int = 1,
    mode: str = "peak",
) -> np.ndarray:
    """Indices of the frames that are contact readings.

    A frame is *in contact* when at least ``min_taxels`` taxels exceed the
    baseline by more than ``threshold`` counts. Consecutive in-contact frames
    form one contact (a touch).

    Args:
        frames: (T, rows, cols) counts (real, finite).
        baseline: (rows, cols) idle-load counts (real, finite), or None.
        threshold: per-taxel pressure above the baseline, counts (a finite
            number >= 0).
        min_taxels: taxels above threshold needed for contact (an integer >= 1).
        mode: ``"peak"`` keeps one reading per contact (the frame of largest
            total load), ``"all"`` keeps every in-contact frame.

    Returns:
        (n,) int64 frame indices in increasing order.

    Raises:
        ValueError / TypeError naming the bad argument.
    """
    if mode not in ("peak", "all"):
        raise ValueError(f"mode: expected 'peak' or 'all', got {mode!r}")
    threshold = finite_number("threshold", threshold, unit="counts")
    min_taxels = integer("min_taxels", min_taxels, 1)
    f = _counts("frames", frames)
    d = f if baseline is None else f - _counts("baseline", baseline, f.shape[1:])
    active = (d > threshold).sum(axis=(1, 2)) >= min_taxels
    if mode == "all":
        return np.flatnonzero(active).astype(np.int64)
    load = np.clip(d, 0.0, None).sum(axis=(1, 2))
    out = []
    T = len(active)
    i = 0
    while i < T:
        if not active[i]:
            i += 1
            continue
        j = i
        while j < T and active[j]:
            j += 1
        out.append(i + int(np.argmax(load[i:j])))
        i = j
    return np.asarray(out, dtype=np.int64)
