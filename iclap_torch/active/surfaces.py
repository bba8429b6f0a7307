"""Dense contact surfaces of the reference objects, from the taxels that touched.

A reference cloud of iCLAP holds one point per reading: the pad centre. For
planning touches and weighing their outcomes that is sparse (a 47.6 x 20.4 mm
pad, readings several mm apart), so "no reference reading within r" often
means "not sampled", not "no surface". Every taxel that is in contact in a
reading, however, lies on the object: the pad face is the plane through the
measured pad centre spanned by the pad's x and y axes, so a pressed taxel at
pad coordinates (x, y) is the surface point ``c + x R[:, 0] + y R[:, 1]`` (mm,
the arm's frame of that exploration, which is the frame of the reference
cloud). :class:`ObjectSurfaces` keeps these points per object with the pad
normal of their reading, and answers nearest-surface distances.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from scipy.spatial import cKDTree

from ..data import Exploration
from ..data.dataset import WTS_0614_34A, SensorSpec
from ..data.geometry import quaternion_to_matrix

__all__ = ["contact_points", "ObjectSurfaces"]


def contact_points(
    exploration: Exploration, sensor: SensorSpec = WTS_0614_34A, threshold_counts: float = 50.0
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Surface points of one exploration: every taxel over ``threshold_counts`` above the baseline.

    Args:
        exploration: readings with positions (T, 3) mm and orientations (T, 4) (w, x, y, z) pad -> arm frame.
        sensor: the pad (taxel centres, pitch).
        threshold_counts: counts above the exploration's baseline that make a taxel "in contact".

    Returns:
        points (P, 3) mm, outward normals (P, 3) (of the reading's pad), reading index (P,) int64.
        Pad rotations of the readings: ``quaternion_to_matrix(exploration.orientations)``.
    """
    if not isinstance(exploration, Exploration):
        raise ValueError(f"exploration: expected an Exploration, got {type(exploration).__name__}")
    if exploration.orientations is None:
        raise ValueError("exploration: contact points need pad orientations")
    frames = np.asarray(exploration.frames, np.float64)
    if frames.shape[1:] != (sensor.rows, sensor.cols):
        raise ValueError(f"sensor: frames are {frames.shape[1:]}, the sensor is {sensor.rows} x {sensor.cols}")
    base = 0.0 if exploration.baseline is None else np.asarray(exploration.baseline, np.float64)
    on = (frames - base) > float(threshold_counts)  # (T, rows, cols)
    t, r, c = np.nonzero(on)
    xy = sensor.taxel_centers()[r, c]  # (P, 2) pad frame, mm
    R = quaternion_to_matrix(np.asarray(exploration.orientations, np.float64))  # (T, 3, 3) pad -> arm
    pos = np.asarray(exploration.positions, np.float64)
    pts = pos[t] + xy[:, 0:1] * R[t, :, 0] + xy[:, 1:2] * R[t, :, 1]
    return pts, -R[t, :, 2], t.astype(np.int64)


class ObjectSurfaces:
    """Per object, the contact surface points of its training explorations (see the module).

    Args:
        points: one (P_j, 3) array per object, mm (the frame of that object's reference cloud).
        normals: one (P_j, 3) array of outward pad normals per object.
        ids: object ids, in the order of ``points`` (e.g. a recognizer's ``classes_``).
        rotations: optional, one (T_j, 3, 3) array of pad rotations per object (its readings), with
        reading: one (P_j,) index into it per object (the reading of every point).
    """

    def __init__(
        self,
        points: Sequence[np.ndarray],
        normals: Sequence[np.ndarray],
        ids: Sequence[int],
        rotations: Sequence[np.ndarray] | None = None,
        reading: Sequence[np.ndarray] | None = None,
    ) -> None:
        if not (len(points) == len(normals) == len(ids)) or len(ids) == 0:
            raise ValueError("points, normals, ids: need one entry per object, at least one object")
        self.ids = np.asarray(ids, np.int64)
        self.points = [np.asarray(p, np.float64).reshape(-1, 3) for p in points]
        self.normals = [np.asarray(n, np.float64).reshape(-1, 3) for n in normals]
        for i, (p, n) in enumerate(zip(self.points, self.normals, strict=True)):
            if len(p) == 0:
                raise ValueError(f"points: object {int(self.ids[i])} has no contact point")
            if len(n) != len(p):
                raise ValueError(f"normals: object {int(self.ids[i])} has {len(n)} normals for {len(p)} points")
        if (rotations is None) != (reading is None):
            raise ValueError("rotations, reading: give both or neither")
        self.rotations = None if rotations is None else [np.asarray(r, np.float64) for r in rotations]
        self.reading = None if reading is None else [np.asarray(r, np.int64) for r in reading]
        self._trees = [cKDTree(p) for p in self.points]

    @classmethod
    def from_explorations(
        cls,
        explorations: Sequence[Exploration],
        ids: Sequence[int],
        sensor: SensorSpec = WTS_0614_34A,
        threshold_counts: float = 50.0,
    ) -> ObjectSurfaces:
        """The surfaces of ``ids`` (in that order) from the explorations of those objects (:func:`contact_points`)."""
        got: dict[int, list[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]]] = {int(i): [] for i in ids}
        for e in explorations:
            if int(e.object_id) in got:
                p, n, t = contact_points(e, sensor, threshold_counts)
                R = quaternion_to_matrix(np.asarray(e.orientations, np.float64))
                got[int(e.object_id)].append((p, n, t, R))
        missing = [i for i, v in got.items() if not v]
        if missing:
            raise ValueError(f"explorations: no exploration of object(s) {missing}")
        pts, nrm, rots, idx = [], [], [], []
        for i in ids:
            parts = got[int(i)]
            offsets = np.cumsum([0] + [len(R) for *_, R in parts[:-1]])
            pts.append(np.concatenate([p for p, *_ in parts]))
            nrm.append(np.concatenate([n for _, n, *_ in parts]))
            idx.append(np.concatenate([t + o for (_, _, t, _), o in zip(parts, offsets, strict=True)]))
            rots.append(np.concatenate([R for *_, R in parts]))
        return cls(pts, nrm, ids, rots, idx)

    def __len__(self) -> int:
        return len(self.ids)

    def distance(self, j: int, points: np.ndarray) -> np.ndarray:
        """(N,) distance (mm) from ``points`` (N, 3) mm, in object ``j``'s frame, to its nearest surface point."""
        d, _ = self._trees[j].query(np.asarray(points, np.float64).reshape(-1, 3))
        return np.asarray(d, np.float64)

    def pad_rotations(self, j: int, index: np.ndarray) -> np.ndarray:
        """(N, 3, 3) pad rotations (pad -> object j's frame) of the readings of surface points ``index`` of object j."""
        if self.rotations is None or self.reading is None:
            raise ValueError("ObjectSurfaces: built without pad rotations (use from_explorations)")
        return self.rotations[j][self.reading[j][np.asarray(index, np.int64)]]
