"""The emulated arm follows suggested touches: the active loop without hardware.

``iclap recognize --suggest`` publishes every suggested touch (world point,
pad normal, in-plane angle) to a small JSON file (:class:`SuggestionFile`);
``iclap emulate-wts --simulate paper20 --object NAME --follow`` serves a
:class:`FollowScript`: a frame source that, whenever the pad is free, reads
the newest suggestion and touches the simulated object there with
:func:`iclap_torch.sim.loop.touch` (the simulator in the loop), then plays
the reading like :class:`~iclap_torch.sensors.emulator.TouchScript` does
(idle, ramp up, peak, ramp down, idle). Before the first suggestion (and
after ``patience_steps`` idle steps without a new one) the arm goes on along
the operator's path of the exploration's own contacts. A suggestion that
misses the object gives idle frames (no contact), like a real missed touch.

The pose timeline grows with the touches; it is rewritten to the emulator's
pose file after each touch, and :class:`ReloadingCsvPoses` (what
``--poses sim`` opens) re-reads it when it changes.
"""

from __future__ import annotations

import json
import os
import tempfile
import threading
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol, cast

import numpy as np
from numpy.typing import ArrayLike

from .poses import CsvPoses, PoseSource

if TYPE_CHECKING:  # names for the hints only; sim.loop is imported where it is used
    from ..active import Touch
    from ..sim import Contacts
    from ..sim.loop import PlacedObject

__all__ = ["SuggestionFile", "FollowScript", "ReloadingCsvPoses", "suggestion_file"]


def suggestion_file(device_path: str) -> Path:
    """Where ``iclap recognize --suggest`` writes suggestions for the emulator on ``device_path``
    (``$TMPDIR/iclap-wts-emulator-<device path with '/' as '_'>.suggest.json``; a path that exists is resolved
    first, so a symlink to the emulator's pty names the same file as the pty)."""
    if os.path.exists(device_path):
        device_path = os.path.realpath(device_path)
    name = str(device_path).strip("/").replace("/", "_").replace(":", "_")
    return Path(tempfile.gettempdir()) / f"iclap-wts-emulator-{name}.suggest.json"


class SuggestionFile:
    """A one-slot channel of suggested touches: ``put(touch)`` writes, ``get()`` reads the newest.

    Args:
        path: the JSON file ({"id", "point", "normal", "angle", "frame", and for a guarded move
            "approach_mm" and "max_travel_mm"}; replaced atomically).
    """

    def __init__(self, path: str | os.PathLike) -> None:
        self.path = Path(path)
        self._id = 0
        self._lock = threading.Lock()

    def put(self, touch: Touch) -> None:
        """Publish a suggestion (an :class:`~iclap_torch.active.Touch`)."""
        with self._lock:
            self._id += 1
            doc = {
                "id": self._id,
                "point": [float(x) for x in touch.point],
                "normal": [float(x) for x in touch.normal],
                "angle": float(touch.angle),
                "frame": str(getattr(touch, "frame", "world")),
            }
            approach = getattr(touch, "approach_mm", None)
            if approach is not None:  # a guarded move (sim.loop.touch(approach_mm=...))
                doc["approach_mm"] = float(approach)
                doc["max_travel_mm"] = float(touch.max_travel_mm)
            tmp = self.path.with_suffix(f".{os.getpid()}.tmp")
            tmp.write_text(json.dumps(doc))
            os.replace(tmp, self.path)

    __call__ = put

    def get(self) -> dict | None:
        """The newest suggestion, or None (no file yet / unreadable)."""
        try:
            doc = json.loads(self.path.read_text())
        except (OSError, ValueError):
            return None
        if not isinstance(doc, dict) or "point" not in doc or "normal" not in doc:
            return None
        return doc

    def clear(self) -> None:
        try:
            self.path.unlink()
        except OSError:
            pass


class SuggestionSource(Protocol):
    """Where :class:`FollowScript` reads suggestions: ``get()`` -> {"point", "normal", "angle"} or None."""

    def get(self) -> dict | None: ...


class FollowScript:
    """A frame source whose touches go where the suggestions say (see the module docstring).

    Args:
        placed: the object on the table (:func:`iclap_torch.sim.loop.place_dataset_object`).
        path: the operator's contacts (:class:`iclap_torch.sim.Contacts`) used before the first suggestion.
        suggestions: ``get() -> dict | None`` (a :class:`SuggestionFile`, or any object with ``get``).
        step_ms, lead_steps, gap_steps, ramp: the timeline, as for ``TouchScript``.
        patience_steps: idle steps to wait for a new suggestion before the next path contact.
        pose_file: rewrite the pose timeline here after each touch (None: only ``poses_at``).
        seed: seed of the touch noise.
    """

    def __init__(
        self,
        placed: PlacedObject,
        path: Contacts,
        suggestions: SuggestionSource,
        *,
        step_ms: int = 200,
        lead_steps: int = 8,
        gap_steps: int = 3,
        ramp: tuple[float, ...] = (0.35, 0.7),
        patience_steps: int = 25,
        pose_file: str | os.PathLike | None = None,
        seed: int = 0,
    ) -> None:
        if int(step_ms) < 1:
            raise ValueError(f"step_ms: must be >= 1 ms, got {step_ms}")
        if int(lead_steps) < 1 or int(gap_steps) < 1 or int(patience_steps) < 1:
            raise ValueError("lead_steps, gap_steps and patience_steps: must be >= 1")
        if not hasattr(suggestions, "get"):
            raise ValueError(f"suggestions: expected an object with get(), got {type(suggestions).__name__}")
        self.placed, self.path, self.suggestions = placed, path, suggestions
        self.step_ms, self.lead_steps, self.gap_steps = int(step_ms), int(lead_steps), int(gap_steps)
        self.ramp = sorted(float(f) for f in ramp)
        self.patience_steps = int(patience_steps)
        self.pose_file = None if pose_file is None else Path(pose_file)
        self.seed = int(seed)
        self.baseline = placed.baseline
        self._lock = threading.RLock()
        self._reset()

    # -- timeline -----------------------------------------------------------------------
    def _reset(self) -> None:
        p0 = np.asarray(self.path.points[0], np.float64) + 30.0 * np.asarray(self.path.normals[0], np.float64)
        self._frames: list[Any] = [self.baseline] * self.lead_steps
        self._pos: list[Any] = [p0] * self.lead_steps
        self._quat: list[Any] = [np.array([1.0, 0.0, 0.0, 0.0])] * self.lead_steps
        self._last_id = None
        self._next_path = 0
        self._waited = 0
        self._last_t = -1.0
        self.touches: list = []  # (source, TouchReading)
        self._rng = np.random.default_rng([self.seed, 0xF011])

    def _touch(
        self, point, normal, angle, depth, source: str, frame: str = "world", guarded: dict | None = None
    ) -> None:
        from ..sim.loop import touch

        r = touch(self.placed, point, normal, angle, depth, self._rng, frame=frame, **(guarded or {}))
        self.touches.append((source, r))
        here = np.asarray(point, np.float64) if not r.contact else r.position
        q = self._quat[-1] if not r.contact else r.orientation
        if r.contact:
            base = self.baseline.astype(np.int64)
            up = np.clip(cast(np.ndarray, r.frame).astype(np.int64) - base, 0, None)
            ramp = [(base + np.floor(f * up).astype(np.int64)).astype(np.uint16) for f in self.ramp]
            press = ramp + [r.frame] + ramp[::-1]
        else:
            press = [self.baseline] * (2 * len(self.ramp) + 1)
        self._frames += press + [self.baseline] * self.gap_steps
        self._pos += [here] * (len(press) + self.gap_steps)
        self._quat += [q] * (len(press) + self.gap_steps)
        self._write_poses()

    def _next_path_touch(self) -> None:
        i = self._next_path % len(self.path.points)
        self._next_path += 1
        self._touch(
            self.path.points[i],
            self.path.pad_normals[i],
            float(self.path.angles[i]),
            float(self.path.depths[i]),
            "path",
        )

    def _extend(self) -> None:
        """Append the next segment: a suggested touch, a path touch, or one idle step of waiting."""
        s = self.suggestions.get()
        if s is not None and s.get("id") != self._last_id:
            self._last_id = s.get("id")
            self._waited = 0
            guarded = None
            if s.get("approach_mm") is not None:  # the suggestion asks for a guarded move
                guarded = {"approach_mm": float(s["approach_mm"]), "max_travel_mm": float(s.get("max_travel_mm", 3.0))}
            self._touch(
                s["point"],
                s["normal"],
                float(s.get("angle", 0.0)),
                None,
                "suggested",
                str(s.get("frame", "world")),
                guarded,
            )
            return
        if not self.touches or self._waited >= self.patience_steps:
            self._waited = 0
            self._next_path_touch()
            return
        self._waited += 1
        self._frames.append(self.baseline)
        self._pos.append(self._pos[-1])
        self._quat.append(self._quat[-1])

    def frame_at(self, t_s: float) -> np.ndarray:
        """(rows, cols) uint16 frame at script time ``t_s``; a time before the last one restarts the script."""
        with self._lock:
            if t_s < self._last_t - 1e-9:
                self._reset()
            self._last_t = float(t_s)
            k = int(np.floor(float(t_s) * 1000.0 / self.step_ms + 1e-6))
            while k >= len(self._frames):
                self._extend()
            return self._frames[k]

    __call__ = frame_at

    def poses_at(self, timestamps: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        """Poses at script times ((T, 3) mm, (T, 4)); after the timeline's end the last pose."""
        with self._lock:
            k = np.floor(np.asarray(timestamps, np.float64).reshape(-1) * 1000.0 / self.step_ms + 1e-6).astype(np.int64)
            k = np.clip(k, 0, len(self._pos) - 1)
            P, Q = np.asarray(self._pos), np.asarray(self._quat)
            return P[k].copy(), Q[k].copy()

    def write_pose_csv(self, path: str | os.PathLike | None = None, sample_ms: int = 10) -> None:
        """The pose timeline so far as ``t,x,y,z,qw,qx,qy,qz`` (device clock), replaced atomically."""
        path = Path(cast("str | os.PathLike[str]", path or self.pose_file))
        with self._lock:
            n = len(self._pos) + 5 * max(1, self.patience_steps)  # hold the last pose a while past the end
            t = np.arange(0, n * self.step_ms, max(1, int(sample_ms))) / 1000.0
            p, q = self.poses_at(t)
        data = np.concatenate([t[:, None], p, q], axis=1)
        tmp = f"{path}.tmp"
        np.savetxt(tmp, data, delimiter=",", header="t,x,y,z,qw,qx,qy,qz", comments="", fmt="%.17g")
        os.replace(tmp, path)

    def _write_poses(self) -> None:
        if self.pose_file is not None:
            self.write_pose_csv(self.pose_file)


class ReloadingCsvPoses(PoseSource):
    """A :class:`CsvPoses` that re-reads its file when it changes (the growing timeline of ``--follow``)."""

    def __init__(self, path: str | os.PathLike, *, max_gap_s: float = 0.1, clock: str = "device") -> None:
        self.path = Path(path)
        self._kw: dict[str, Any] = dict(max_gap_s=max_gap_s, clock=clock)
        self.clock = clock
        self._stamp: tuple[int, int] | None = None
        self._inner: CsvPoses | None = None
        self._load()

    def _load(self) -> None:
        st = self.path.stat()
        stamp = (st.st_mtime_ns, st.st_size)
        if stamp != self._stamp:
            self._inner = CsvPoses(self.path, **self._kw)
            self._stamp = stamp

    def poses_at(self, timestamps: ArrayLike) -> tuple[np.ndarray, np.ndarray | None]:
        try:
            self._load()
        except (OSError, ValueError):
            pass  # keep the last good timeline while the file is being replaced
        assert self._inner is not None  # loaded by __init__
        return self._inner.poses_at(timestamps)

    def close(self) -> None:
        if self._inner is not None and hasattr(self._inner, "close"):
            self._inner.close()
