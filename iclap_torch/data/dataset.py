"""In-memory data model: sensor spec, objects, explorations, datasets.

Conventions (shared by real recordings and the simulator):

* A *reading* (one row) is one contact of the pad with the object: a tactile
  image ``frames[i]`` of shape (rows, cols) in raw sensor counts, the 3D
  position ``positions[i]`` of the pad centre in the world frame in mm, the
  optional pad orientation ``orientations[i]`` as a unit quaternion (w, x, y, z)
  mapping pad-frame vectors to the world frame, and a timestamp in s.
* Pad frame: origin at the pad centre, x along the column index (``cols``
  taxels, pitch ``pitch_mm[0]``), y along the row index (``rows`` taxels,
  pitch ``pitch_mm[1]``), z the outward pad normal (towards the object).
  Taxel (r, c) sits at ``((c - (cols-1)/2) * dx, (r - (rows-1)/2) * dy, 0)``.
* ``baseline`` is the idle-load frame recorded before the exploration starts
  (no contact); descriptors subtract it.
"""

from __future__ import annotations

import json
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any, cast

import numpy as np

from .._checks import integer, short_repr

__all__ = [
    "SensorSpec",
    "ObjectInfo",
    "Exploration",
    "TactileDataset",
    "WTS_0614_34A",
    "resolve_full_scale",
    "DEFAULT_FULL_SCALE",
]


_UINT16_MAX = int(np.iinfo(np.uint16).max)  # frames and baselines are stored as uint16


@dataclass(frozen=True)
class SensorSpec:
    """Geometry and range of a tactile array.

    Attributes:
        name: model name, e.g. ``"WTS 0614-34A"``.
        rows: number of taxel rows (14 for the WTS 0614-34A).
        cols: number of taxel columns (6).
        pitch_mm: (dx, dy) taxel pitch in mm along columns and rows.
        full_scale: largest value the sensor reports, in counts (4095: 12 bit).
    """

    name: str = "WTS 0614-34A"
    rows: int = 14
    cols: int = 6
    pitch_mm: tuple[float, float] = (3.4, 3.4)
    full_scale: int = 4095

    def __post_init__(self) -> None:
        if int(self.rows) < 1 or int(self.cols) < 1:
            raise ValueError(f"sensor: rows and cols must be >= 1, got rows={self.rows}, cols={self.cols}")
        pitch = tuple(float(p) for p in self.pitch_mm)
        if len(pitch) != 2 or not all(np.isfinite(p) and p > 0 for p in pitch):
            raise ValueError(f"sensor: pitch_mm must be two positive numbers [dx, dy], got {self.pitch_mm!r}")
        if not 1 <= int(self.full_scale) <= _UINT16_MAX:  # frames are stored as uint16
            raise ValueError(f"sensor: full_scale must be 1..65535 counts (frames are uint16), got {self.full_scale}")
        object.__setattr__(self, "rows", int(self.rows))
        object.__setattr__(self, "cols", int(self.cols))
        object.__setattr__(self, "pitch_mm", pitch)
        object.__setattr__(self, "full_scale", int(self.full_scale))

    @property
    def shape(self) -> tuple[int, int]:
        """(rows, cols) of one frame."""
        return (self.rows, self.cols)

    def taxel_centers(self) -> np.ndarray:
        """Taxel centres in the pad frame, (rows, cols, 2) in mm as (x, y)."""
        dx, dy = self.pitch_mm
        x = (np.arange(self.cols) - (self.cols - 1) / 2.0) * dx
        y = (np.arange(self.rows) - (self.rows - 1) / 2.0) * dy
        xx, yy = np.meshgrid(x, y)
        return np.stack([xx, yy], axis=-1)

    @classmethod
    def parse(cls, text: str, *, full_scale: int = 4095, name: str | None = None) -> SensorSpec:
        """A spec from ``"ROWSxCOLS@PITCH"`` or ``"ROWSxCOLS@DXxDY"`` (mm), e.g. ``"28x50@1"``, ``"16x16@4.7"``.

        ``"wts"`` gives the WTS 0614-34A. An optional ``":FULL_SCALE"`` suffix
        (counts, e.g. ``"16x16@4.7:65535"``) overrides ``full_scale``. The
        name defaults to ``"array ROWSxCOLS"``.
        """
        if not isinstance(text, str):
            raise ValueError(f"sensor: expected a string like '28x50@1.0', got {text!r}")
        t = text.strip().lower().replace(" ", "")
        if t in ("wts", "wts0614-34a"):
            if full_scale != WTS_0614_34A.full_scale:
                raise ValueError(f"sensor: the WTS 0614-34A has full scale {WTS_0614_34A.full_scale}, not {full_scale}")
            return WTS_0614_34A
        fs = full_scale
        if ":" in t:
            t, _, f = t.partition(":")
            try:
                fs = int(f)
            except ValueError:
                raise ValueError(
                    f"sensor: full scale after ':' must be an integer number of counts, got {text!r}"
                ) from None
        shape, at, pitch = t.partition("@")
        try:
            rows, cols = (int(v) for v in shape.split("x"))
            p = [float(v) for v in pitch.split("x")] if at else []
        except ValueError:
            raise ValueError(
                f"sensor: expected 'ROWSxCOLS@PITCH' (e.g. '28x50@1.0' or '16x16@4.7x4.7'), got {text!r}"
            ) from None
        if len(p) not in (1, 2):
            raise ValueError(f"sensor: the taxel pitch in mm is missing in {text!r} (e.g. '28x50@1.0')")
        dx, dy = (p[0], p[0]) if len(p) == 1 else (p[0], p[1])
        return cls(name or f"array {rows}x{cols}", rows, cols, (dx, dy), fs)

    @property
    def size_mm(self) -> tuple[float, float]:
        """(width, height) of the taxel area in mm: (cols * dx, rows * dy)."""
        return (self.cols * self.pitch_mm[0], self.rows * self.pitch_mm[1])

    def to_json(self) -> dict:
        return {
            "name": self.name,
            "rows": self.rows,
            "cols": self.cols,
            "pitch_mm": list(self.pitch_mm),
            "full_scale": self.full_scale,
        }


WTS_0614_34A = SensorSpec()


@dataclass(frozen=True)
class ObjectInfo:
    """One object of a dataset: integer ``id`` and human-readable ``name``."""

    id: int
    name: str


def _array(name: str, value: Any) -> np.ndarray:
    """``np.asarray(value)``; a value that is no array (ragged lists, ...) raises a ValueError naming ``name``."""
    try:
        return np.asarray(value)
    except (ValueError, TypeError) as exc:
        raise ValueError(f"{name}: cannot be read as an array ({exc})") from None


def _is_real_dtype(dtype: np.dtype) -> bool:
    return dtype != np.bool_ and (np.issubdtype(dtype, np.integer) or np.issubdtype(dtype, np.floating))


def _counts(name: str, value: Any, full_scale: int | None = None) -> np.ndarray:
    """``value`` as a uint16 array of counts, refused (ValueError naming ``name``) unless every value is
    a whole number in 0..``full_scale`` (65535 when None): no NaN/inf, no fractions, no complex,
    boolean or non-numeric dtype. Integral-valued floats are accepted; no value is changed."""
    a = _array(name, value)
    if not _is_real_dtype(a.dtype):
        raise ValueError(f"{name}: expected integer counts (an integer or float array), got dtype {a.dtype}")
    if a.size and np.issubdtype(a.dtype, np.floating):
        if not np.all(np.isfinite(a)):
            raise ValueError(f"{name}: contains NaN or infinite values")
        frac = a != np.floor(a)
        if np.any(frac):
            raise ValueError(
                f"{name}: counts must be whole numbers, found {float(a[frac].flat[0])!r}; round the readings first"
            )
    top = _UINT16_MAX if full_scale is None else int(full_scale)
    if a.size and a.min() < 0:
        raise ValueError(f"{name}: counts must be >= 0, found {a.min()}")
    if a.size and a.max() > top:
        where = "fit in uint16 (0..65535)" if full_scale is None else f"be <= the sensor's full scale {top}"
        raise ValueError(f"{name}: counts must {where}, found {a.max()}")
    return np.ascontiguousarray(a, dtype=np.uint16)


def _check_meta(meta: Any) -> None:
    """``meta`` must be a dict that ``json.dumps`` can write (TypeError/ValueError naming ``meta``)."""
    if not isinstance(meta, dict):
        raise TypeError(f"meta: expected a JSON-serialisable dict, got {type(meta).__name__}")
    try:
        json.dumps(meta)
    except TypeError as exc:
        raise TypeError(f"meta: must be JSON-serialisable ({exc})") from None
    except (ValueError, RecursionError) as exc:  # circular reference
        raise ValueError(f"meta: must be JSON-serialisable ({exc})") from None


def _as_array(name: str, value: Any, dtype: Any, shape_tail: tuple[int, ...] | None = None) -> np.ndarray:
    arr = _array(name, value)
    if not _is_real_dtype(arr.dtype):
        raise ValueError(f"{name}: expected real numbers, got dtype {arr.dtype}")
    if shape_tail is not None:
        if arr.ndim != 1 + len(shape_tail) or tuple(arr.shape[1:]) != shape_tail:
            raise ValueError(f"{name}: expected shape (T, {', '.join(map(str, shape_tail))}), got {tuple(arr.shape)}")
    return np.ascontiguousarray(arr, dtype=dtype)


def _object_info(i: int, o: Any) -> ObjectInfo:
    """Entry ``i`` of a dataset's objects as an ObjectInfo with an int id and a str name (else TypeError/ValueError)."""
    if isinstance(o, ObjectInfo):
        oid, name = o.id, o.name
    elif isinstance(o, dict) and "id" in o and "name" in o:
        oid, name = o["id"], o["name"]
    else:
        raise TypeError(f"objects[{i}]: expected an ObjectInfo or {{'id': int, 'name': str}}, got {short_repr(o)}")
    if not isinstance(name, str):
        raise TypeError(f"objects[{i}].name: expected a string, got {type(name).__name__} {short_repr(name)}")
    oid = integer(f"objects[{i}].id", oid)
    return o if isinstance(o, ObjectInfo) and type(o.id) is int else ObjectInfo(oid, name)


@dataclass(eq=False)
class Exploration:
    """One exploration of one object: T contact readings.

    Attributes:
        object_id: id of the explored object (see ``TactileDataset.objects``).
        index: exploration number of this object (0, 1, ...).
        frames: (T, rows, cols) uint16 tactile images in counts (T may be 0;
            rows, cols >= 1).
        positions: (T, 3) float64 pad-centre positions in the world frame, mm.
        timestamps: (T,) float64 time of each reading, s.
        orientations: (T, 4) float64 unit quaternions (w, x, y, z), pad frame to
            world, or None when unknown.
        baseline: (rows, cols) uint16 idle-load frame in counts, or None.
        sensor: the :class:`SensorSpec` the frames come from, or None when
            unknown. A :class:`TactileDataset` (hence ``load_dataset`` and
            the simulator) sets it on its explorations; recognizers take the
            full scale from it and refuse test sets from another sensor.

    The constructor never changes a value: ``frames`` and ``baseline`` may be
    given as any integer or float array whose values are whole counts in
    0..full scale (the sensor's when known, else 65535); fractions, NaN/inf,
    complex, boolean or non-numeric arrays, and frames without taxels raise a
    ValueError naming the field. ``object_id`` and ``index`` must be integers
    (an integral float such as ``2.0`` is accepted; ``1.7``, NaN, strings and
    None are refused).
    """

    object_id: int
    index: int
    frames: np.ndarray
    positions: np.ndarray
    timestamps: np.ndarray | None = None
    orientations: np.ndarray | None = None
    baseline: np.ndarray | None = None
    sensor: SensorSpec | None = None

    def __post_init__(self) -> None:
        self.object_id = integer("object_id", self.object_id)
        self.index = integer("index", self.index)
        if self.sensor is not None and not isinstance(self.sensor, SensorSpec):
            raise ValueError(f"sensor: expected a SensorSpec or None, got {type(self.sensor).__name__}")
        full_scale = None if self.sensor is None else self.sensor.full_scale
        frames = _array("frames", self.frames)
        if frames.ndim != 3:
            raise ValueError(f"frames: expected shape (T, rows, cols), got {tuple(frames.shape)}")
        if frames.shape[1] == 0 or frames.shape[2] == 0:
            raise ValueError(f"frames: a frame needs at least one taxel, got shape {tuple(frames.shape)}")
        if self.sensor is not None and frames.shape[1:] != self.sensor.shape:
            raise ValueError(
                f"frames: (rows, cols) = {frames.shape[1:]}, sensor {self.sensor.name!r} says {self.sensor.shape}"
            )
        self.frames = _counts("frames", frames, full_scale)
        T = self.frames.shape[0]
        self.positions = _as_array("positions", self.positions, np.float64, (3,))
        if self.positions.shape[0] != T:
            raise ValueError(f"positions: expected {T} rows (one per frame), got {self.positions.shape[0]}")
        if not np.all(np.isfinite(self.positions)):
            raise ValueError("positions: contains NaN or infinite values")
        if self.timestamps is None:
            self.timestamps = np.arange(T, dtype=np.float64)
        self.timestamps = _as_array("timestamps", self.timestamps, np.float64)
        if self.timestamps.shape != (T,):
            raise ValueError(f"timestamps: expected shape ({T},), got {self.timestamps.shape}")
        if not np.all(np.isfinite(self.timestamps)):
            raise ValueError("timestamps: contains NaN or infinite values")
        if self.orientations is not None:
            q = _as_array("orientations", self.orientations, np.float64, (4,))
            if q.shape[0] != T:
                raise ValueError(f"orientations: expected {T} rows (one per frame), got {q.shape[0]}")
            if not np.all(np.isfinite(q)):
                raise ValueError("orientations: contains NaN or infinite values")
            norms = np.linalg.norm(q, axis=1)
            if T and np.max(np.abs(norms - 1.0)) > 1e-3:
                raise ValueError("orientations: quaternions must have unit norm (w, x, y, z)")
            self.orientations = q
        if self.baseline is not None:
            b = _array("baseline", self.baseline)
            if b.shape != self.frames.shape[1:]:
                raise ValueError(f"baseline: expected shape {self.frames.shape[1:]}, got {b.shape}")
            self.baseline = _counts("baseline", b, full_scale)

    @property
    def full_scale(self) -> int | None:
        """The sensor's full scale in counts, or None when the sensor is unknown."""
        return None if self.sensor is None else self.sensor.full_scale

    def __len__(self) -> int:
        return int(self.frames.shape[0])

    @property
    def num_readings(self) -> int:
        """Number of readings T."""
        return len(self)

    def subset(self, indices: Sequence[int] | np.ndarray) -> Exploration:
        """A new exploration with the readings ``indices``: (m,) integer positions (any order, negative from the
        end) or a (T,) bool mask. ValueError for other shapes or dtypes (floats are not truncated), IndexError
        naming ``indices`` for positions out of range."""
        idx = np.asarray(indices)
        if idx.dtype == bool:
            if idx.shape != (len(self),):
                raise ValueError(f"indices: boolean mask must have shape ({len(self)},), got {idx.shape}")
            idx = np.flatnonzero(idx)
        if idx.ndim != 1:
            raise ValueError(f"indices: expected (m,) positions or a ({len(self)},) mask, got shape {idx.shape}")
        if idx.dtype.kind not in "iu" and idx.size:
            raise ValueError(f"indices: expected integer positions or a bool mask, got dtype {idx.dtype}")
        idx = idx.astype(np.int64)
        if idx.size and (idx.min() < -len(self) or idx.max() >= len(self)):
            raise IndexError(f"indices: out of range for an exploration of {len(self)} readings")
        # The rows of a validated exploration are valid: build the subset without re-checking them (the
        # protocol draws thousands of test sets per fold).
        sub = object.__new__(Exploration)
        sub.object_id, sub.index = self.object_id, self.index
        sub.frames = self.frames[idx]
        sub.positions = self.positions[idx]
        sub.timestamps = cast(np.ndarray, self.timestamps)[idx]  # set by __post_init__
        sub.orientations = None if self.orientations is None else self.orientations[idx]
        sub.baseline, sub.sensor = self.baseline, self.sensor
        return sub

    def baseline_corrected(self) -> np.ndarray:
        """Frames minus the baseline, clipped at 0: (T, rows, cols) float32 counts."""
        f = self.frames.astype(np.float32)
        if self.baseline is not None:
            f = np.clip(f - self.baseline.astype(np.float32), 0.0, None)
        return f

    def __repr__(self) -> str:
        return (
            f"Exploration(object_id={self.object_id}, index={self.index}, readings={len(self)}, "
            f"orientations={'yes' if self.orientations is not None else 'no'}, "
            f"baseline={'yes' if self.baseline is not None else 'no'})"
        )


@dataclass(eq=False)
class TactileDataset:
    """A set of explorations of several objects with one sensor.

    Attributes:
        sensor: the sensor spec every frame follows.
        objects: list of ``ObjectInfo`` (unique integer ids, string names),
            or ``{"id": int, "name": str}`` dicts (made ObjectInfo).
        explorations: list of ``Exploration`` (unique (object_id, index) pairs).
            Their frames and baselines must lie in 0..``sensor.full_scale``
            counts; the dataset sets the sensor of explorations that have none.
        meta: free-form JSON-serialisable metadata (e.g. simulator settings),
            checked with ``json.dumps`` here and before every save.

    Arguments of the wrong type raise a TypeError naming them (``sensor``,
    ``objects``, ``explorations``, ``meta``).
    """

    sensor: SensorSpec
    objects: list[ObjectInfo]
    explorations: list[Exploration] = field(default_factory=list)
    meta: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        if not isinstance(self.sensor, SensorSpec):
            raise TypeError(
                f"sensor: expected a SensorSpec (e.g. SensorSpec.parse('wts')), got {type(self.sensor).__name__} "
                f"{short_repr(self.sensor)}"
            )
        if isinstance(self.objects, (str, bytes, dict)) or not isinstance(self.objects, Iterable):
            raise TypeError(f"objects: expected a list of ObjectInfo, got {type(self.objects).__name__}")
        self.objects = [_object_info(i, o) for i, o in enumerate(self.objects)]
        ids = [o.id for o in self.objects]
        if len(set(ids)) != len(ids):
            raise ValueError(f"objects: duplicate object ids {sorted(i for i in set(ids) if ids.count(i) > 1)}")
        names = [o.name for o in self.objects]
        blank = [o.id for o in self.objects if not isinstance(o.name, str) or not o.name.strip()]
        if blank:
            raise ValueError(f"objects: object(s) {blank} have no name (a non-empty string)")
        twice = sorted({n for n in names if names.count(n) > 1})
        if twice:  # appends and lookups by name would pick one of them
            raise ValueError(f"objects: duplicate object names {twice}")
        if isinstance(self.explorations, (str, bytes, dict)) or not isinstance(self.explorations, Iterable):
            raise TypeError(f"explorations: expected a list of Exploration, got {type(self.explorations).__name__}")
        self.validate()

    def validate(self) -> None:
        """Check the explorations against the sensor and the object list, and ``meta``.

        Raises TypeError (an entry that is no Exploration, ``meta`` not a
        dict or not JSON-serialisable) or ValueError (unknown object, duplicate
        (object_id, index), frame shape or full scale not the sensor's, counts
        above the full scale).
        """
        for i, e in enumerate(self.explorations):
            if not isinstance(e, Exploration):
                raise TypeError(f"explorations[{i}]: expected an Exploration, got {type(e).__name__} {short_repr(e)}")
        _check_meta(self.meta)
        ids = {o.id for o in self.objects}
        seen: set[tuple[int, int]] = set()
        for e in self.explorations:
            if e.object_id not in ids:
                raise ValueError(f"explorations: object_id {e.object_id} is not in the object list")
            key = (e.object_id, e.index)
            if key in seen:
                raise ValueError(f"explorations: duplicate (object_id, index) = {key}")
            seen.add(key)
            if e.frames.shape[1:] != self.sensor.shape:
                raise ValueError(
                    f"explorations: frames of object {e.object_id} exploration {e.index} have shape "
                    f"{e.frames.shape[1:]}, sensor says (rows, cols) = {self.sensor.shape}"
                )
            if e.sensor is None:
                # an exploration with a sensor was checked against its full scale when built; check this one now
                fs = self.sensor.full_scale
                for what, arr in (("frames", e.frames), ("baseline", e.baseline)):
                    if arr is not None and arr.size and int(arr.max()) > fs:
                        raise ValueError(
                            f"explorations: {what} of object {e.object_id} exploration {e.index} reach "
                            f"{int(arr.max())} counts, above the sensor's full scale {fs}"
                        )
                e.sensor = self.sensor  # the dataset's explorations know their sensor
            elif e.sensor.full_scale != self.sensor.full_scale:
                raise ValueError(
                    f"explorations: object {e.object_id} exploration {e.index} has full scale "
                    f"{e.sensor.full_scale} counts, the dataset's sensor {self.sensor.full_scale}"
                )

    def add(self, exploration: Exploration) -> None:
        """Append an exploration (validated; TypeError when it is no :class:`Exploration`)."""
        if not isinstance(exploration, Exploration):
            raise TypeError(
                f"exploration: expected an Exploration, got {type(exploration).__name__} {short_repr(exploration)}"
            )
        self.explorations.append(exploration)
        try:
            self.validate()
        except ValueError:
            self.explorations.pop()
            raise

    @property
    def object_ids(self) -> list[int]:
        return [o.id for o in self.objects]

    def object_name(self, object_id: int) -> str:
        for o in self.objects:
            if o.id == object_id:
                return o.name
        raise KeyError(f"object_id {object_id} is not in the dataset")

    def object_id(self, name: str) -> int:
        for o in self.objects:
            if o.name == name:
                return o.id
        raise KeyError(f"no object named {name!r}; known: {[o.name for o in self.objects]}")

    def by_object(self) -> dict[int, list[Exploration]]:
        """{object_id: explorations sorted by index}, for every object (possibly empty lists)."""
        out: dict[int, list[Exploration]] = {o.id: [] for o in self.objects}
        for e in self.explorations:
            out[e.object_id].append(e)
        for v in out.values():
            v.sort(key=lambda e: e.index)
        return out

    def exploration_indices(self) -> list[int]:
        """Sorted distinct exploration indices present in the dataset."""
        return sorted({e.index for e in self.explorations})

    @property
    def num_readings(self) -> int:
        return sum(len(e) for e in self.explorations)

    def filter(self, object_ids: Iterable[int] | None = None, indices: Iterable[int] | None = None) -> TactileDataset:
        """A dataset with only the given objects and/or exploration indices."""
        oids = None if object_ids is None else set(int(i) for i in object_ids)
        idxs = None if indices is None else set(int(i) for i in indices)
        objs = [o for o in self.objects if oids is None or o.id in oids]
        exps = [
            e for e in self.explorations if (oids is None or e.object_id in oids) and (idxs is None or e.index in idxs)
        ]
        return TactileDataset(self.sensor, objs, exps, dict(self.meta))

    def summary(self) -> str:
        """A human-readable table: one line per object with readings per exploration."""
        lines = [
            f"TactileDataset: {len(self.objects)} objects, {len(self.explorations)} explorations, "
            f"{self.num_readings} readings; sensor {self.sensor.name} "
            f"{self.sensor.rows}x{self.sensor.cols} taxels, pitch {self.sensor.pitch_mm[0]:g}x"
            f"{self.sensor.pitch_mm[1]:g} mm, full scale {self.sensor.full_scale}",
        ]
        width = max([len(o.name) for o in self.objects] + [6])
        lines.append(f"{'id':>3}  {'object':<{width}}  {'readings':>8}  per exploration")
        groups = self.by_object()
        for o in self.objects:
            exps = groups[o.id]
            n = sum(len(e) for e in exps)
            lines.append(f"{o.id:>3}  {o.name:<{width}}  {n:>8}  {[len(e) for e in exps]}")
        return "\n".join(lines)

    def __repr__(self) -> str:
        return (
            f"TactileDataset(objects={len(self.objects)}, explorations={len(self.explorations)}, "
            f"readings={self.num_readings}, sensor={self.sensor.name!r})"
        )


#: full scale (counts) assumed only when neither a ``full_scale`` parameter
#: nor the explorations' sensor give one (the 12-bit WTS 0614-34A)
DEFAULT_FULL_SCALE = 4095


def resolve_full_scale(
    explorations: Iterable[Any], full_scale: float | None = None, name: str = "explorations"
) -> int | float:
    """Full scale in counts for fitting on ``explorations``.

    The ``full_scale`` parameter if given; else the full scale of the
    explorations' sensor (all must agree); else :data:`DEFAULT_FULL_SCALE`.
    A parameter that disagrees with the data's sensor raises a ValueError.
    """
    known = sorted({int(e.sensor.full_scale) for e in explorations if getattr(e, "sensor", None) is not None})
    if len(known) > 1:
        raise ValueError(f"{name}: explorations come from sensors of different full scales {known} counts")
    if full_scale is not None:
        value = float(full_scale)
        if not (np.isfinite(value) and value > 0):
            raise ValueError(f"full_scale: expected a positive number of counts or None, got {full_scale!r}")
        if known and value != known[0]:
            raise ValueError(
                f"full_scale: the parameter says {full_scale} counts, the explorations' sensor says {known[0]}"
            )
        return int(value) if value == int(value) else value
    return known[0] if known else DEFAULT_FULL_SCALE
