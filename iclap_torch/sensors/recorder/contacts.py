"""Contact readings: picking the readings of a frame stream, live (:class:`ContactTracker`) or afterwards."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from ...data import Exploration, segment_contacts
from .journal import JournalContents

__all__ = ["Readings", "select_readings", "readings_from_journal", "ContactTracker"]


@dataclass
class Readings:
    """Contact readings picked from a frame stream (not yet tied to an object)."""

    frames: np.ndarray  # (T, rows, cols) uint16
    positions: np.ndarray  # (T, 3) mm
    timestamps: np.ndarray  # (T,) s since the first frame of the acquisition
    orientations: np.ndarray | None
    baseline: np.ndarray | None
    frame_indices: np.ndarray  # (T,) indices into the journal's frames
    rejected: int  # contact readings without a pose

    def to_exploration(self, object_id: int, index: int) -> Exploration:
        return Exploration(
            object_id, index, self.frames, self.positions, self.timestamps, self.orientations, self.baseline
        )


def select_readings(
    frames: np.ndarray,
    positions: np.ndarray,
    orientations: np.ndarray | None,
    rel_s: np.ndarray,
    baseline: np.ndarray | None,
    *,
    threshold: float,
    min_taxels: int,
    mode: str,
) -> Readings:
    rows, cols = frames.shape[1:] if frames.ndim == 3 else (0, 0)
    if len(frames):
        idx = segment_contacts(frames, baseline, threshold=threshold, min_taxels=min_taxels, mode=mode)
    else:
        idx = np.zeros(0, np.int64)
    ok = np.all(np.isfinite(positions[idx]), axis=1) if len(idx) else np.zeros(0, bool)
    q = None
    if orientations is not None and len(idx):
        ok &= np.all(np.isfinite(orientations[idx]), axis=1)
    keep = idx[ok]
    if orientations is not None:
        q = orientations[keep]
    return Readings(
        frames=frames[keep].reshape(-1, rows, cols) if len(frames) else frames,
        positions=positions[keep],
        timestamps=rel_s[keep],
        orientations=q,
        baseline=baseline,
        frame_indices=keep,
        rejected=int(len(idx) - len(keep)),
    )


def readings_from_journal(contents: JournalContents) -> Readings:
    """The contact readings of a journal, as the recorder selects them (module docstring, step 5)."""
    h = contents.header
    t0 = h.get("t0_ms")
    ts = contents.timestamps_ms
    if t0 is None:
        t0 = int(ts[0]) if len(ts) else 0
    rel = (ts - int(t0)) / 1000.0
    return select_readings(
        contents.frames,
        contents.positions,
        contents.orientations,
        rel,
        contents.baseline,
        threshold=float(h.get("threshold", 50.0)),
        min_taxels=int(h.get("min_taxels", 1)),
        mode=str(h.get("mode", "peak")),
    )


class ContactTracker:
    """Live contact segmentation, consistent with ``segment_contacts`` over the whole stream.

    ``update(frame)`` returns the indices (into all frames seen) of the
    readings of a contact that just ended (empty array otherwise): a frame is
    in contact per ``segment_contacts(frame[None], baseline, threshold,
    min_taxels, mode="all")`` and the readings of a finished run are
    ``segment_contacts(run, baseline, ..., mode=mode)``.
    """

    def __init__(
        self, baseline: np.ndarray, *, threshold: float = 50.0, min_taxels: int = 1, mode: str = "peak"
    ) -> None:
        segment_contacts(
            np.zeros((0,) + np.asarray(baseline).shape), baseline, threshold=threshold, min_taxels=min_taxels, mode=mode
        )
        self.baseline = np.asarray(baseline)
        self.kw: dict[str, Any] = dict(threshold=threshold, min_taxels=min_taxels)
        self.mode = mode
        self._run: list[np.ndarray] = []
        self._run_start = 0
        self._n = 0
        self.contacts = 0

    def update(self, frame: np.ndarray) -> np.ndarray:
        active = len(segment_contacts(np.asarray(frame)[None], self.baseline, mode="all", **self.kw)) == 1
        i = self._n
        self._n += 1
        if active:
            if not self._run:
                self._run_start = i
            self._run.append(np.asarray(frame))
            return np.zeros(0, np.int64)
        return self.flush()

    def flush(self) -> np.ndarray:
        """End an open contact (end of stream); its reading indices, or empty."""
        if not self._run:
            return np.zeros(0, np.int64)
        idx = self._run_start + segment_contacts(np.stack(self._run), self.baseline, mode=self.mode, **self.kw)
        self._run = []
        self.contacts += 1
        return idx
