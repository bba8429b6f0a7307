"""Contact segmentation: which frames of a stream are touches.

Shared by the recorder (live sensor streams) and the simulator, so that a
recorded dataset and a simulated one define a "reading" the same way.
"""

from __future__ import annotations

import numpy as np

__all__ = ["contact_load", "segment_contacts"]


def contact_load(frames: np.ndarray, baseline: np.ndarray | None = None) -> np.ndarray:
    """Per-frame contact load: sum of counts above the baseline.

    Args:
        frames: (T, rows, cols) counts.
        baseline: (rows, cols) idle-load counts, or None (zero).

    Returns:
        (T,) float64 sum over taxels of max(frame - baseline, 0), in counts.
    """
    f = np.asarray(frames, dtype=np.float64)
    if f.ndim != 3:
        raise ValueError(f"frames: expected shape (T, rows, cols), got {f.shape}")
    if baseline is not None:
        b = np.asarray(baseline, dtype=np.float64)
        if b.shape != f.shape[1:]:
            raise ValueError(f"baseline: expected shape {f.shape[1:]}, got {b.shape}")
        f = f - b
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
        frames: (T, rows, cols) counts.
        baseline: (rows, cols) idle-load counts, or None.
        threshold: per-taxel pressure above the baseline, counts.
        min_taxels: taxels above threshold needed for contact.
        mode: ``"peak"`` keeps one reading per contact (the frame of largest
            total load), ``"all"`` keeps every in-contact frame.

    Returns:
        (n,) int64 frame indices in increasing order.
    """
    if mode not in ("peak", "all"):
        raise ValueError(f"mode: expected 'peak' or 'all', got {mode!r}")
    if threshold < 0:
        raise ValueError(f"threshold: must be >= 0 counts, got {threshold}")
    if min_taxels < 1:
        raise ValueError(f"min_taxels: must be >= 1, got {min_taxels}")
    f = np.asarray(frames, dtype=np.float64)
    if f.ndim != 3:
        raise ValueError(f"frames: expected shape (T, rows, cols), got {f.shape}")
    d = f if baseline is None else f - np.asarray(baseline, dtype=np.float64)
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
