"""Pose sources: where the pad was when a frame was taken.

Every source has ``poses_at(timestamps) -> (positions, orientations)``:

* ``timestamps``: (T,) float s on the source's ``clock``: ``"host"`` (Unix time,
  ``time.time()``; Phantom Omni, ROS bags) or ``"device"`` (s since the start
  of periodic acquisition, i.e. since the recording's first frame).
* ``positions``: (T, 3) float64 pad-centre positions in mm; a row is NaN when
  no pose sample lies within ``max_gap_s`` of that time (the recorder rejects
  and counts such readings).
* ``orientations``: (T, 4) float64 unit quaternions (w, x, y, z), pad frame to
  world, or None when the source has none.

:func:`match_poses` is the shared timestamp matcher: linear interpolation of
positions, slerp of quaternions, rejection beyond ``max_gap_s``.
"""

from __future__ import annotations

import csv
import os
import threading
import time
from pathlib import Path
from typing import Any, NamedTuple, Protocol

import numpy as np
from numpy.typing import ArrayLike

__all__ = [
    "PoseMatch",
    "match_poses",
    "slerp",
    "PoseSource",
    "CsvPoses",
    "FixedPose",
    "SimulatedPoses",
    "PhantomOmni",
    "parse_pose_spec",
    "sim_pose_file",
]


class PoseMatch(NamedTuple):
    """Result of :func:`match_poses`.

    Attributes:
        positions: (T, 3) mm, NaN rows where rejected.
        orientations: (T, 4) (w, x, y, z) (NaN rows where rejected) or None.
        valid: (T,) bool, False where the nearest pose sample is further than max_gap_s.
        rejected: number of rejected timestamps.
    """

    positions: np.ndarray
    orientations: np.ndarray | None
    valid: np.ndarray
    rejected: int


def slerp(q0: np.ndarray, q1: np.ndarray, w: np.ndarray) -> np.ndarray:
    """Spherical linear interpolation of unit quaternions.

    Args:
        q0, q1: (T, 4) quaternions (w, x, y, z); q1 is sign-flipped where needed
            so the shorter arc is taken.
        w: (T,) weights in [0, 1] (0 gives q0).

    Returns:
        (T, 4) unit quaternions.
    """
    q0 = np.asarray(q0, np.float64)
    q1 = np.asarray(q1, np.float64).copy()
    w = np.asarray(w, np.float64)
    if q0.ndim != 2 or q0.shape[1] != 4:
        raise ValueError(f"q0: expected (T, 4) quaternions, got shape {q0.shape}")
    if q1.shape != q0.shape:
        raise ValueError(f"q1: expected the shape of q0 {q0.shape}, got {q1.shape}")
    if w.shape != (q0.shape[0],) or not (np.isfinite(w).all() and ((w >= 0) & (w <= 1)).all()):
        raise ValueError(f"w: expected ({q0.shape[0]},) weights in [0, 1], got shape {w.shape}")
    w = w[:, None]
    dot = np.sum(q0 * q1, axis=1, keepdims=True)
    q1 = np.where(dot < 0, -q1, q1)
    dot = np.abs(dot)
    close = dot > 0.9995
    theta = np.arccos(np.clip(dot, -1.0, 1.0))
    s = np.sin(theta)
    s = np.where(close, 1.0, s)
    a = np.where(close, 1.0 - w, np.sin((1.0 - w) * theta) / s)
    b = np.where(close, w, np.sin(w * theta) / s)
    q = a * q0 + b * q1
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def match_poses(
    timestamps: ArrayLike,
    sample_times: ArrayLike,
    sample_positions: ArrayLike,
    sample_orientations: ArrayLike | None = None,
    *,
    max_gap_s: float = 0.1,
) -> PoseMatch:
    """Poses at ``timestamps`` from pose samples, by timestamp.

    Between two samples the position is interpolated linearly and the
    orientation by slerp; outside the sampled span the end sample is used.
    A timestamp whose nearest sample is more than ``max_gap_s`` away is
    rejected (NaN row, ``valid`` False, counted in ``rejected``).

    Args:
        timestamps: (T,) query times, s.
        sample_times: (P,) pose sample times, s (any order; sorted here).
        sample_positions: (P, 3) mm.
        sample_orientations: (P, 4) (w, x, y, z) or None.
        max_gap_s: largest allowed distance to the nearest sample, s (>= 0).

    Returns:
        :class:`PoseMatch`.
    """
    t = np.asarray(timestamps, dtype=np.float64).reshape(-1)
    st = np.asarray(sample_times, dtype=np.float64).reshape(-1)
    sp = np.asarray(sample_positions, dtype=np.float64)
    if not (np.isfinite(max_gap_s) and max_gap_s >= 0):
        raise ValueError(f"max_gap_s: must be a finite number >= 0 s, got {max_gap_s!r}")
    if sp.ndim != 2 or sp.shape[1] != 3 or sp.shape[0] != st.shape[0]:
        raise ValueError(f"sample_positions: expected shape ({st.shape[0]}, 3), got {sp.shape}")
    sq = None
    if sample_orientations is not None:
        sq = np.asarray(sample_orientations, dtype=np.float64)
        if sq.shape != (st.shape[0], 4):
            raise ValueError(f"sample_orientations: expected shape ({st.shape[0]}, 4), got {sq.shape}")
        norm = np.linalg.norm(sq, axis=1, keepdims=True)
        if not np.all(np.isfinite(norm) & (norm > 1e-12)):  # slerp would turn these into NaN
            bad = int(np.flatnonzero(~(np.isfinite(norm[:, 0]) & (norm[:, 0] > 1e-12)))[0])
            raise ValueError(f"sample_orientations: sample {bad} is {sq[bad].tolist()}, not a quaternion")
        sq = sq / norm
    if not np.all(np.isfinite(t)):
        raise ValueError("timestamps: contains NaN or infinite values")
    T = t.shape[0]
    pos = np.full((T, 3), np.nan)
    quat: Any = None if sq is None else np.full((T, 4), np.nan)
    if st.shape[0] == 0 or T == 0:
        valid = np.zeros(T, bool)
        return PoseMatch(pos, quat, valid, int(T))
    order = np.argsort(st, kind="stable")
    st, sp = st[order], sp[order]
    if sq is not None:
        sq = sq[order]
    P = st.shape[0]
    j = np.searchsorted(st, t, side="right")  # st[j-1] <= t < st[j]
    lo = np.clip(j - 1, 0, P - 1)
    hi = np.clip(j, 0, P - 1)
    gap = np.minimum(np.abs(t - st[lo]), np.abs(st[hi] - t))
    valid = gap <= max_gap_s
    span = st[hi] - st[lo]
    w = np.where(span > 0, (t - st[lo]) / np.where(span > 0, span, 1.0), 0.0)
    w = np.clip(w, 0.0, 1.0)
    p = (1.0 - w)[:, None] * sp[lo] + w[:, None] * sp[hi]
    pos[valid] = p[valid]
    if sq is not None:
        q = slerp(sq[lo], sq[hi], w)
        quat[valid] = q[valid]
    return PoseMatch(pos, quat, valid, int(T - valid.sum()))


class PoseTimeline(Protocol):
    """Anything with ``poses_at(timestamps)`` -> ((T, 3) mm, (T, 4) (w, x, y, z) or None): a touch script."""

    def poses_at(self, timestamps: ArrayLike) -> tuple[np.ndarray, np.ndarray | None]: ...


class PoseSource:
    """Base class: ``clock`` ("host" or "device") and ``poses_at(timestamps)``."""

    clock = "host"

    def poses_at(self, timestamps: ArrayLike) -> tuple[np.ndarray, np.ndarray | None]:  # pragma: no cover - interface
        raise NotImplementedError

    def close(self) -> None:
        """Release hardware (no-op for offline sources)."""


class _SampledPoses(PoseSource):
    """Pose samples (times, positions, orientations) matched with :func:`match_poses`."""

    def __init__(
        self,
        times: ArrayLike,
        positions: ArrayLike,
        orientations: ArrayLike | None = None,
        *,
        max_gap_s: float = 0.1,
        clock: str = "host",
    ) -> None:
        if clock not in ("host", "device"):
            raise ValueError(f"clock: expected 'host' or 'device', got {clock!r}")
        self.times = np.asarray(times, np.float64)
        self.positions = np.asarray(positions, np.float64)
        self.orientations = None if orientations is None else np.asarray(orientations, np.float64)
        self.max_gap_s = float(max_gap_s)
        self.clock = clock

    def poses_at(self, timestamps: ArrayLike) -> tuple[np.ndarray, np.ndarray | None]:
        m = match_poses(timestamps, self.times, self.positions, self.orientations, max_gap_s=self.max_gap_s)
        return m.positions, m.orientations

    def __len__(self) -> int:
        return int(self.times.shape[0])


_ROS_FIELDS = ("field.pose.position.x", "field.pose.position.y", "field.pose.position.z")
_ROS_QUAT = (
    "field.pose.orientation.w",
    "field.pose.orientation.x",
    "field.pose.orientation.y",
    "field.pose.orientation.z",
)


class CsvPoses(_SampledPoses):
    """Poses from a CSV file.

    Two layouts are read:

    * ``rostopic echo -p`` of a ``geometry_msgs/PoseStamped`` topic: header
      ``%time,field.header.seq,field.header.stamp,field.header.frame_id,
      field.pose.position.x,...,field.pose.orientation.w``; the message stamp
      (``field.header.stamp``, integer ns; ``%time`` if the stamp is 0) gives
      the time, positions are metres (converted to mm), orientation (x, y, z, w)
      is reordered to (w, x, y, z).
    * plain ``t,x,y,z`` (optionally ``,qw,qx,qy,qz``): t in s, positions in mm.

    Args:
        path: the CSV file.
        max_gap_s: see :func:`match_poses`.
        clock: ``"host"`` (Unix time), ``"device"`` (s since acquisition start)
            or ``"auto"``: host when the first time is after 1973 (> 1e8 s).
    """

    def __init__(self, path: str | os.PathLike, *, max_gap_s: float = 0.1, clock: str = "auto") -> None:
        path = Path(path)
        if not path.is_file():
            raise ValueError(f"path: pose CSV {str(path)!r} does not exist")
        times, pos, quat = _read_pose_csv(path)
        if clock == "auto":
            clock = "host" if times.size and times[0] > 1e8 else "device"
        self.path = path
        super().__init__(times, pos, quat, max_gap_s=max_gap_s, clock=clock)


def _read_pose_csv(path: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    with open(path, newline="", encoding="utf-8-sig") as fh:  # "CSV UTF-8" of spreadsheets starts with a BOM
        reader = csv.reader(fh)
        try:
            header = [h.strip() for h in next(reader)]
        except StopIteration:
            raise ValueError(f"path: pose CSV {str(path)!r} is empty") from None
        rows = [r for r in reader if r and any(c.strip() for c in r)]
    col = {h: i for i, h in enumerate(header)}
    try:
        if header and header[0] == "%time":
            missing = [f for f in _ROS_FIELDS if f not in col]
            if missing:
                raise ValueError(f"path: {str(path)!r} looks like rostopic CSV but lacks columns {missing}")
            ts_col = col.get("field.header.stamp")
            times: Any = []
            for r in rows:
                ns = int(r[ts_col]) if ts_col is not None else 0
                if ns == 0:
                    ns = int(r[col["%time"]])
                times.append(ns / 1e9)
            pos = np.array([[float(r[col[f]]) * 1000.0 for f in _ROS_FIELDS] for r in rows]).reshape(-1, 3)
            quat = None
            if all(f in col for f in _ROS_QUAT):
                quat = np.array([[float(r[col[f]]) for f in _ROS_QUAT] for r in rows]).reshape(-1, 4)
        else:
            names = [h.lower().lstrip("#").strip() for h in header]
            col = {h: i for i, h in enumerate(names)}
            tcol = col.get("t", col.get("time"))
            if tcol is None or not all(k in col for k in ("x", "y", "z")):
                raise ValueError(
                    f"path: {str(path)!r}: expected a rostopic PoseStamped header (%time,...) or 't,x,y,z[,qw,qx,qy,qz]', "
                    f"got {header!r}"
                )
            times = [float(r[tcol]) for r in rows]
            pos = np.array([[float(r[col[k]]) for k in ("x", "y", "z")] for r in rows]).reshape(-1, 3)
            quat = None
            if all(k in col for k in ("qw", "qx", "qy", "qz")):
                quat = np.array([[float(r[col[k]]) for k in ("qw", "qx", "qy", "qz")] for r in rows]).reshape(-1, 4)
    except (IndexError, KeyError) as exc:
        raise ValueError(f"path: {str(path)!r}: a row has too few columns ({exc})") from None
    except ValueError as exc:
        if str(exc).startswith("path:"):
            raise
        raise ValueError(f"path: {str(path)!r}: unparsable number ({exc})") from None
    times = np.asarray(times, np.float64)
    if quat is not None:
        n = np.linalg.norm(quat, axis=1, keepdims=True)
        if np.any(n == 0):
            raise ValueError(f"path: {str(path)!r}: zero quaternion in the orientation columns")
        quat = quat / n
    return times, pos, quat


class FixedPose(PoseSource):
    """A sensor mounted at a fixed place, objects pressed onto it.

    Args:
        position: (3,) pad-centre position, mm.
        orientation: (4,) unit quaternion (w, x, y, z) or None.
    """

    def __init__(self, position: ArrayLike = (0.0, 0.0, 0.0), orientation: ArrayLike | None = None) -> None:
        p = np.asarray(position, np.float64).reshape(-1)
        if p.shape != (3,) or not np.all(np.isfinite(p)):
            raise ValueError(f"position: expected 3 finite numbers (mm), got {position!r}")
        self.position = p
        self.orientation = None
        if orientation is not None:
            q = np.asarray(orientation, np.float64).reshape(-1)
            if q.shape != (4,) or not np.isclose(np.linalg.norm(q), 1.0, atol=1e-3):
                raise ValueError(f"orientation: expected a unit quaternion (w, x, y, z), got {orientation!r}")
            self.orientation = q

    def poses_at(self, timestamps: ArrayLike) -> tuple[np.ndarray, np.ndarray | None]:
        T = np.asarray(timestamps).reshape(-1).shape[0]
        q = None if self.orientation is None else np.tile(self.orientation, (T, 1))
        return np.tile(self.position, (T, 1)), q


class SimulatedPoses(PoseSource):
    """Poses of a :class:`~iclap_torch.sensors.emulator.TouchScript` (pairs with the emulator).

    Device clock: ``timestamps`` are s since the start of periodic
    acquisition, which is when the emulator restarts its script.
    """

    clock = "device"

    def __init__(self, script: PoseTimeline) -> None:
        if not hasattr(script, "poses_at"):
            raise ValueError(f"script: expected a TouchScript, got {type(script).__name__}")
        self.script = script

    def poses_at(self, timestamps: ArrayLike) -> tuple[np.ndarray, np.ndarray | None]:
        return self.script.poses_at(timestamps)


class PhantomOmni(PoseSource):
    """Live poses of a SensAble/3D Systems Phantom Omni through OpenHaptics.

    A servo-loop callback (pyOpenHaptics, imported here, lazily: it loads the
    vendor library at import) stores the stylus transform with host time
    stamps in a ring buffer; ``poses_at`` matches host times of the last few
    seconds against it (it is meant for live recording).

    Args:
        device_name: OpenHaptics device name (None: the default device).
        offset_mm: (3,) added to the Omni position (pad centre relative to the
            stylus tip, in the Omni base frame).
        max_gap_s: see :func:`match_poses`.
        buffer: samples kept (about ``buffer`` ms at 1 kHz).
    """

    clock = "host"

    def __init__(
        self,
        device_name: str | None = None,
        *,
        offset_mm: ArrayLike = (0.0, 0.0, 0.0),
        max_gap_s: float = 0.05,
        buffer: int = 120_000,
    ) -> None:
        try:
            import pyOpenHaptics.hd as hd
            from pyOpenHaptics.hd_callback import hd_callback
            from pyOpenHaptics.hd_device import HapticDevice
        except Exception as exc:  # ImportError or the vendor library failing to load
            raise RuntimeError(
                "PhantomOmni needs pyOpenHaptics and the OpenHaptics runtime (pip install pyOpenHaptics; "
                f"install the vendor driver): {exc}"
            ) from exc
        self.offset = np.asarray(offset_mm, np.float64).reshape(3)
        self.max_gap_s = float(max_gap_s)
        self._t = np.zeros(buffer)
        self._m = np.zeros((buffer, 4, 4))
        self._n = 0
        self._lock = threading.Lock()

        @hd_callback
        def _state():
            m = np.asarray(hd.get_transform(), np.float64).reshape(4, 4)
            with self._lock:
                i = self._n % buffer
                self._t[i] = time.time()
                self._m[i] = m
                self._n += 1

        self._callback = _state
        kwargs = {"callback": _state, "scheduler_type": "async"}
        if device_name is not None:
            kwargs["device_name"] = device_name
        self._device = HapticDevice(**kwargs)

    def _samples(self, window: int = 4000):
        """The latest ``window`` samples (about 4 s at 1 kHz): live queries need no more."""
        with self._lock:
            n = min(self._n, self._t.shape[0], window)
            start = self._n - n
            idx = (np.arange(start, self._n) % self._t.shape[0]) if n else np.zeros(0, int)
            return self._t[idx].copy(), self._m[idx].copy()

    def poses_at(self, timestamps: ArrayLike) -> tuple[np.ndarray, np.ndarray | None]:
        t, m = self._samples()
        # OpenHaptics transforms are column-major 4x4: row 3 holds the translation (mm)
        pos = m[:, 3, :3] + self.offset
        rot = np.transpose(m[:, :3, :3], (0, 2, 1))  # rotation matrix, column vectors = axes
        quat = _matrix_to_quat(rot) if len(t) else np.zeros((0, 4))
        r = match_poses(timestamps, t, pos, quat, max_gap_s=self.max_gap_s)
        return r.positions, r.orientations

    def close(self) -> None:
        try:
            self._device.close()
        except Exception:  # noqa: BLE001
            pass


def _matrix_to_quat(R: np.ndarray) -> np.ndarray:
    """(N, 3, 3) rotation matrices -> (N, 4) unit quaternions (w, x, y, z)."""
    R = np.asarray(R, np.float64)
    w = np.sqrt(np.clip(1.0 + R[:, 0, 0] + R[:, 1, 1] + R[:, 2, 2], 0.0, None)) / 2.0
    x = np.sqrt(np.clip(1.0 + R[:, 0, 0] - R[:, 1, 1] - R[:, 2, 2], 0.0, None)) / 2.0
    y = np.sqrt(np.clip(1.0 - R[:, 0, 0] + R[:, 1, 1] - R[:, 2, 2], 0.0, None)) / 2.0
    z = np.sqrt(np.clip(1.0 - R[:, 0, 0] - R[:, 1, 1] + R[:, 2, 2], 0.0, None)) / 2.0
    x = np.copysign(x, R[:, 2, 1] - R[:, 1, 2])
    y = np.copysign(y, R[:, 0, 2] - R[:, 2, 0])
    z = np.copysign(z, R[:, 1, 0] - R[:, 0, 1])
    q = np.stack([w, x, y, z], axis=1)
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def sim_pose_file(device_path: str) -> Path:
    """Where ``iclap emulate-wts`` writes the pose timeline of the emulator on ``device_path``.

    ``$TMPDIR/iclap-wts-emulator-<device path with '/' as '_'>.poses.csv``.
    """
    import tempfile

    safe = str(device_path).strip("/").replace("/", "_")
    return Path(tempfile.gettempdir()) / f"iclap-wts-emulator-{safe}.poses.csv"


def parse_pose_spec(spec: str, *, sensor_port: str | None = None, max_gap_s: float = 0.1) -> PoseSource:
    """A pose source from a command-line SPEC.

    * ``phantom`` or ``phantom:DEVICE_NAME``: :class:`PhantomOmni`.
    * ``csv:PATH``: :class:`CsvPoses` (rostopic or plain CSV, clock auto).
    * ``fixed:x,y,z``: :class:`FixedPose` at (x, y, z) mm.
    * ``sim``: the pose timeline written by ``iclap emulate-wts`` for the
      emulator on ``sensor_port`` (:func:`sim_pose_file`); ``sim:PATH`` names
      the file. Device clock.
    """
    if not isinstance(spec, str) or not spec:
        raise ValueError(f"poses: expected a SPEC such as 'phantom', 'csv:PATH', 'fixed:x,y,z' or 'sim', got {spec!r}")
    kind, _, arg = spec.partition(":")
    if kind == "phantom":
        return PhantomOmni(arg or None, max_gap_s=min(max_gap_s, 0.05))
    if kind == "csv":
        if not arg:
            raise ValueError("poses: 'csv:' needs a file path, e.g. csv:poses.csv")
        return CsvPoses(arg, max_gap_s=max_gap_s)
    if kind == "fixed":
        try:
            xyz = [float(v) for v in arg.split(",")] if arg else [0.0, 0.0, 0.0]
        except ValueError:
            raise ValueError(f"poses: 'fixed:x,y,z' needs three numbers in mm, got {arg!r}") from None
        if len(xyz) != 3:
            raise ValueError(f"poses: 'fixed:x,y,z' needs three numbers in mm, got {arg!r}")
        return FixedPose(xyz)
    if kind == "sim":
        if arg:
            path = Path(arg)
        elif sensor_port is not None:
            path = sim_pose_file(os.path.realpath(sensor_port) if os.path.exists(sensor_port) else sensor_port)
        else:
            raise ValueError("poses: 'sim' needs the emulator's device path (--sensor) or 'sim:PATH'")
        if not path.is_file():
            raise ValueError(
                f"poses: no emulator pose file {str(path)!r}; is `iclap emulate-wts` running on that port?"
            )
        from .follow import ReloadingCsvPoses  # the timeline grows with `emulate-wts --follow`

        return ReloadingCsvPoses(path, max_gap_s=max_gap_s, clock="device")
    raise ValueError(f"poses: unknown SPEC kind {kind!r}; expected phantom, csv:PATH, fixed:x,y,z or sim[:PATH]")
