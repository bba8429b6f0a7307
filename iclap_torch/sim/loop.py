"""The simulator in the loop: touch a placed object where a policy asks.

An exploration of :func:`~iclap_torch.sim.simulate_exploration` is an
operator's sweep; a robot (or an active-touch policy) instead asks for one
touch at a time: "press the pad at this world point, with this pad normal,
in-plane rotation and force". :func:`touch` answers with the reading the rig
would give, computed by the very functions ``simulate_exploration`` uses
(``_press``: pad, foam and contact test; ``_measure``: sensor counts, noise,
the arm's position and orientation error), so a loop touch at the contact
of a simulated reading is that reading (exactly, up to the random draws of
the noise; :func:`iclap_torch.sim.simulate_exploration` with
``return_contacts=True`` gives the contacts).

:func:`place_object` puts an object on the table at the pose that
``simulate_exploration`` / ``simulate_dataset`` gave exploration ``index``
(same seed, same draws), with that exploration's idle load and baseline.

When the requested point is in the air farther than ``max_travel_mm`` from
the object, when the press gives no contact reading, or when the pad would
hit the table, the touch gives no reading (``contact=False``), as on the
real rig.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any, cast

import numpy as np
from numpy.typing import ArrayLike

from .._checks import seed32
from ..data.dataset import WTS_0614_34A, Exploration, SensorSpec
from .errors import NO_ERRORS, PositioningErrors, RigCalibration, draw_calibration
from .objects import PAPER20_NAMES, SimObject, make_object
from .sensor_model import SensorModel
from .simulator import (
    FRAME_PERIOD_S,
    Contacts,
    ExplorationConfig,
    _measure,
    _object_pool,
    _press,
    _setup_exploration,
    simulate_exploration,
)

__all__ = [
    "PlacedObject",
    "TouchReading",
    "place_object",
    "place_dataset_object",
    "dataset_exploration",
    "settings_from_meta",
    "touch",
    "arm_to_world",
    "touches_to_exploration",
]


@dataclass
class PlacedObject:
    """An object on the table at an exploration's pose, with the pad's idle state.

    Attributes:
        obj: the object model (own frame).
        object_id, index, seed: the exploration this placement reproduces.
        sdf: the placed solid (world frame), (M, 3) mm -> (M,) mm.
        lo, hi: (3,) world bounding box, mm.
        rotation, translation: (3, 3), (3,) mm placement pose, object -> world.
        idle: (rows, cols) idle load of the pad, counts.
        baseline: (rows, cols) uint16 idle frame of the exploration.
        config, sensor_model, sensor: simulator parameters.
        calibration: the arm's systematic measurement errors of this exploration
            (:mod:`iclap_torch.sim.errors`; None: none).
    """

    obj: SimObject
    object_id: int
    index: int
    seed: int
    sdf: Callable[[np.ndarray], np.ndarray]
    lo: np.ndarray
    hi: np.ndarray
    rotation: np.ndarray
    translation: np.ndarray
    idle: np.ndarray
    baseline: np.ndarray
    config: ExplorationConfig = field(default_factory=ExplorationConfig)
    sensor_model: SensorModel = field(default_factory=SensorModel)
    sensor: SensorSpec = WTS_0614_34A
    calibration: RigCalibration | None = None

    @property
    def name(self) -> str:
        return self.obj.name


@dataclass
class TouchReading:
    """The outcome of one :func:`touch`.

    Attributes:
        contact: True when the touch gave a reading.
        reason: ``"contact"``, ``"no contact"`` (nothing within reach of the
            requested point) or ``"table"`` (the pad would press into the table).
        frame: (rows, cols) uint16 counts, or None without contact.
        position: (3,) measured pad centre, mm (None without contact).
        orientation: (4,) measured pad orientation (w, x, y, z) (None without contact).
        center: (3,) true pad centre after pressing, mm (None without contact).
    """

    contact: bool
    reason: str
    frame: np.ndarray | None = None
    position: np.ndarray | None = None
    orientation: np.ndarray | None = None
    center: np.ndarray | None = None


def place_object(
    obj: SimObject,
    object_id: int,
    index: int,
    seed: int = 0,
    *,
    num_readings: int | None = None,
    pose_jitter_mm: float = 3.0,
    pose_jitter_deg: float = 5.0,
    config: ExplorationConfig = ExplorationConfig(),
    sensor_model: SensorModel = SensorModel(),
    sensor: SensorSpec = WTS_0614_34A,
    idle: np.ndarray | None = None,
    area_cm2: float | None = None,
    errors: PositioningErrors = NO_ERRORS,
    calibration: RigCalibration | None = None,
) -> PlacedObject:
    """Place ``obj`` as :func:`~iclap_torch.sim.simulate_exploration` (same arguments) does.

    ``errors`` / ``calibration`` as for ``simulate_exploration``: the placement
    tilt and the arm's measurement errors of this exploration.

    Pass the same ``num_readings`` as that call (None: drawn from the area, as
    ``simulate_dataset`` does): it decides which draws come before the pose.

    Returns:
        PlacedObject with the exploration's pose, idle load and baseline.
    """
    if not isinstance(obj, SimObject):
        raise ValueError(f"obj: expected a SimObject, got {type(obj).__name__}")
    s = _setup_exploration(
        obj,
        object_id,
        index,
        seed,
        num_readings=num_readings,
        pose_jitter_mm=pose_jitter_mm,
        pose_jitter_deg=pose_jitter_deg,
        config=config,
        sensor_model=sensor_model,
        sensor=sensor,
        idle=idle,
        area_cm2=area_cm2,
        errors=_errors(errors),
        calibration=calibration,
    )
    return PlacedObject(
        obj,
        int(object_id),
        int(index),
        int(seed),
        s.sdf,
        s.lo,
        s.hi,
        s.R,
        s.t,
        s.idle,
        s.baseline,
        config,
        sensor_model,
        sensor,
        s.calibration,
    )


def _errors(errors) -> PositioningErrors:
    if errors is None:
        return NO_ERRORS
    if isinstance(errors, dict):
        try:
            return PositioningErrors(**errors)
        except TypeError as exc:
            raise ValueError(f"errors: {exc}") from exc
    if not isinstance(errors, PositioningErrors):
        raise ValueError(f"errors: expected a PositioningErrors or a dict, got {type(errors).__name__}")
    return errors


def _session_calibration(errors: PositioningErrors, seed: int) -> RigCalibration | None:
    """The calibration ``simulate_dataset`` draws once per dataset (``calibration_per="dataset"``), else None."""
    if errors.calibration_per == "dataset" and not errors.measurement_free:
        return draw_calibration(errors, seed)
    return None


def place_dataset_object(
    object_id: int,
    index: int,
    seed: int = 0,
    *,
    objects: str | Sequence[str] | Sequence[SimObject] = "paper20",
    pose_jitter_mm: float = 3.0,
    pose_jitter_deg: float = 5.0,
    config: ExplorationConfig = ExplorationConfig(),
    sensor_model: SensorModel = SensorModel(),
    sensor: SensorSpec = WTS_0614_34A,
    errors: PositioningErrors = NO_ERRORS,
) -> PlacedObject:
    """The object of exploration ``index`` of ``object_id`` placed as ``simulate_dataset(objects, seed=seed, ...)`` did.

    Args:
        object_id: paper20 id (1..20) or 1-based index into a list of SimObject / names.
        index: exploration index.
        objects: ``"paper20"``, a list of paper20 names or of SimObject (as for ``simulate_dataset``).
    """
    obj = _resolve_object(objects, object_id)
    if not isinstance(obj, SimObject):
        obj = obj.build()  # a lazily built mesh object
    idle = sensor_model.idle_offsets(np.random.default_rng([seed32("seed", seed), 7]), sensor)
    errors = _errors(errors)
    return place_object(
        obj,
        object_id,
        index,
        seed,
        pose_jitter_mm=pose_jitter_mm,
        pose_jitter_deg=pose_jitter_deg,
        config=config,
        sensor_model=sensor_model,
        sensor=sensor,
        idle=idle,
        errors=errors,
        calibration=_session_calibration(errors, seed),
    )


def _resolve_object(objects, object_id: int) -> SimObject:
    if isinstance(objects, str):
        if objects != "paper20":
            raise ValueError(f"objects: only 'paper20' or a list of objects can be placed by id, got {objects!r}")
        if not 1 <= int(object_id) <= len(PAPER20_NAMES):
            raise ValueError(f"object_id: paper20 ids are 1..{len(PAPER20_NAMES)}, got {object_id}")
        return make_object(PAPER20_NAMES[int(object_id) - 1])
    objs = list(objects)
    if objs and all(isinstance(o, str) for o in objs):
        names = {PAPER20_NAMES.index(o) + 1: o for o in objs}
        if int(object_id) not in names:
            raise ValueError(f"object_id: {object_id} is not one of the ids {sorted(names)}")
        return make_object(names[int(object_id)])
    if not 1 <= int(object_id) <= len(objs):
        raise ValueError(f"object_id: expected 1..{len(objs)}, got {object_id}")
    return objs[int(object_id) - 1]


def settings_from_meta(meta: dict) -> dict:
    """``simulate_dataset`` keyword arguments recorded in a simulated dataset's ``meta``.

    Returns {objects, seed, explorations, pose_jitter_mm, pose_jitter_deg, config, sensor_model, errors}
    (``errors``: the positioning error model, NO_ERRORS for a dataset simulated without it).
    Raises ValueError for a dataset that was not simulated by ``iclap_torch.sim``.
    """
    if not isinstance(meta, dict) or meta.get("simulator") != "iclap_torch.sim":
        raise ValueError(
            "dataset: not simulated by iclap_torch.sim (its meta has no simulator settings); "
            "touching in the loop needs the simulated objects"
        )
    cfg: dict[str, Any] = {k: (tuple(v) if isinstance(v, list) else v) for k, v in meta.get("config", {}).items()}
    return {
        "objects": meta["objects"],
        "seed": int(meta["seed"]),
        "explorations": int(meta["explorations"]),
        "pose_jitter_mm": float(meta.get("pose_jitter_mm", 3.0)),
        "pose_jitter_deg": float(meta.get("pose_jitter_deg", 5.0)),
        "config": ExplorationConfig(**cfg),
        "sensor_model": SensorModel(**meta.get("sensor_model", {})),
        "errors": _errors(meta.get("errors")),
    }


def dataset_exploration(
    object_id: int,
    index: int,
    *,
    objects: str | Sequence[str] | Sequence[SimObject] = "paper20",
    explorations: int = 5,
    seed: int = 0,
    pose_jitter_mm: float = 3.0,
    pose_jitter_deg: float = 5.0,
    config: ExplorationConfig = ExplorationConfig(),
    sensor_model: SensorModel = SensorModel(),
    sensor: SensorSpec = WTS_0614_34A,
    errors: PositioningErrors = NO_ERRORS,
) -> tuple[Exploration, Contacts, PlacedObject]:
    """Exploration ``index`` of ``object_id`` exactly as ``simulate_dataset`` (same arguments) makes it,
    with its commanded contacts and its placement.

    Returns:
        (Exploration, Contacts (T touches), PlacedObject).
    """
    obj = _resolve_object(objects, object_id)
    if not isinstance(obj, SimObject):
        obj = obj.build()
    if not 0 <= int(index) < int(explorations):
        raise ValueError(f"index: expected 0..{int(explorations) - 1}, got {index}")
    area, pool_p, pool_n = _object_pool(obj, object_id, seed, explorations, config)
    idle = sensor_model.idle_offsets(np.random.default_rng([seed32("seed", seed), 7]), sensor)
    E = int(explorations)
    errors = _errors(errors)
    kwargs = dict(
        pose_jitter_mm=pose_jitter_mm,
        pose_jitter_deg=pose_jitter_deg,
        config=config,
        sensor_model=sensor_model,
        sensor=sensor,
        idle=idle,
        area_cm2=area,
        errors=errors,
        calibration=_session_calibration(errors, seed),
    )
    exp, contacts = cast(Any, simulate_exploration)(
        obj, object_id, index, seed, surface_pool=(pool_p[index::E], pool_n[index::E]), return_contacts=True, **kwargs
    )
    placed = place_object(obj, object_id, index, seed, **kwargs)
    return exp, contacts, placed


def _vec3(x, name: str) -> np.ndarray:
    v = np.asarray(x, dtype=np.float64).reshape(-1)
    if v.shape != (3,) or not np.all(np.isfinite(v)):
        raise ValueError(f"{name}: expected 3 finite numbers, got {x!r}")
    return v


def touch(
    placed: PlacedObject,
    point: ArrayLike,
    normal: ArrayLike,
    angle: float = 0.0,
    depth_mm: float | None = None,
    rng: np.random.Generator | None = None,
    *,
    force_n: float | None = None,
    max_travel_mm: float = 3.0,
    frame: str = "world",
    approach_mm: float | None = None,
) -> TouchReading:
    """Touch the placed object at a world point with a commanded pad pose and force.

    Args:
        placed: from :func:`place_object` / :func:`place_dataset_object`.
        point: (3,) requested contact point, world mm.
        normal: (3,) pad normal: the outward surface normal the pad is pressed
            against (the pad approaches along ``-normal``); normalised here.
        angle: in-plane pad rotation, rad (see ``pad_frames_from_normals``).
        depth_mm: commanded foam indentation, mm (a depth-controlled press).
            None: the press follows the placed object's ``config.press``:
            under ``"force"`` the pad is pressed with ``force_n``, under
            ``"depth"`` with the median ``config.depth_median_mm``.
        force_n: normal force of a force-controlled press, N (default the
            simulator's median ``config.force_median_n``); only used when
            ``depth_mm`` is None and ``config.press == "force"``.
        rng: Generator of the sensor and arm noise (default: seeded 0).
        max_travel_mm: a point farther than this from the object's surface
            (in the air) is a miss: the arm reaches it without touching anything.
        approach_mm: None (default): the pad goes to the requested point (a
            point farther than ``max_travel_mm`` in the air is a miss; the
            reading is where the pad was sent, up to the pad's settling along
            the normal). A distance, mm: a **guarded move**, as a robot probes:
            the pad starts ``approach_mm`` out along ``normal`` from the
            requested point and moves along ``-normal`` until its face first
            meets the object (or the table, ``reason="table"``), at most
            ``max_travel_mm`` beyond the requested point (else "no contact"),
            then presses there. The reading is then where the surface really
            is along that line, whatever the requested depth was.
        frame: ``"world"`` (default): ``point``, ``normal`` and ``angle`` are
            true world coordinates (e.g. the simulated operator's contacts);
            ``"arm"``: they are in the arm's own, measured frame, the frame of
            its readings (a pad centre and pad orientation the arm reported, or
            a point of a reference cloud built from such readings): the arm
            goes where it would *report* that pose, so the placement's
            calibration errors (bias, scale, tip offset, mounting rotation) are
            undone first (:func:`arm_to_world`). A real rig is commanded in its
            own frame; without this, a touch planned from readings lands off
            by the calibration error (several mm).

    Returns:
        TouchReading; with contact, frame/position/orientation are exactly what
        ``simulate_exploration`` would store for that contact and noise draw.
    """
    if not isinstance(placed, PlacedObject):
        raise ValueError(f"placed: expected a PlacedObject, got {type(placed).__name__}")
    p = _vec3(point, "point")
    n = _vec3(normal, "normal")
    nn = np.linalg.norm(n)
    if nn < 1e-9:
        raise ValueError("normal: must be a non-zero vector")
    n = n / nn
    d = float(placed.config.depth_median_mm if depth_mm is None else depth_mm)
    if not d > 0:
        raise ValueError(f"depth_mm: must be > 0 mm, got {depth_mm}")
    by_force = depth_mm is None and placed.config.press == "force"
    f = float(placed.config.force_median_n if force_n is None else force_n)
    if not (np.isfinite(f) and f > 0):
        raise ValueError(f"force_n: must be a finite force > 0 N, got {force_n}")
    if not np.isfinite(float(angle)):
        raise ValueError(f"angle: expected a finite number (rad), got {angle!r}")
    if not float(max_travel_mm) >= 0:
        raise ValueError(f"max_travel_mm: must be >= 0, got {max_travel_mm}")
    if frame not in ("world", "arm"):
        raise ValueError(f"frame: expected 'world' or 'arm', got {frame!r}")
    if rng is None:
        rng = np.random.default_rng(0)
    if approach_mm is not None and not (np.isfinite(float(approach_mm)) and float(approach_mm) >= 0):
        raise ValueError(f"approach_mm: expected None or a finite distance >= 0 mm, got {approach_mm!r}")
    if frame == "arm":
        p, n, angle = arm_to_world(placed, p, n, float(angle))
    if approach_mm is not None:
        s_hit, what = _first_contact(placed, p, n, float(angle), float(approach_mm), float(max_travel_mm))
        if what != "contact":
            return TouchReading(False, what)
        p = p + s_hit * n  # where the pad face first meets the object (on the pad's axis)
    if by_force:
        res, ok = _press(
            placed.sdf,
            placed.lo,
            placed.hi,
            p[None],
            n[None],
            np.array([float(angle)]),
            None,
            placed.sensor_model,
            placed.sensor,
            forces=np.array([f]),
            foam=placed.config.foam,
        )
    else:
        res, ok = _press(
            placed.sdf,
            placed.lo,
            placed.hi,
            p[None],
            n[None],
            np.array([float(angle)]),
            np.array([d]),
            placed.sensor_model,
            placed.sensor,
        )
    if bool(res.table_hit[0]):
        return TouchReading(False, "table")
    if not bool(ok[0]) or (approach_mm is None and float(placed.sdf(p[None])[0]) > float(max_travel_mm)):
        return TouchReading(False, "no contact")
    frames, pos, quats = _measure(
        res.compression,
        res.centers,
        res.rotations,
        placed.idle,
        placed.baseline,
        rng,
        placed.config,
        placed.sensor_model,
        placed.sensor,
        placed.name,
        calibration=placed.calibration,
    )
    return TouchReading(True, "contact", frames[0], pos[0], quats[0], res.centers[0].copy())


def _first_contact(
    placed: PlacedObject, p: np.ndarray, n: np.ndarray, angle: float, start_mm: float, reach_mm: float
) -> tuple[float, str]:
    """Guarded move of the pad face along ``-n`` from ``p + start_mm n`` down to ``p - reach_mm n``.

    Every taxel centre of the pad face is sphere-traced against the placed
    solid (its SDF), and the table plane z = 0 is intersected exactly.
    Returns ``(s, "contact")`` with ``p + s n`` the pad centre at first
    contact (s in mm along ``n``), or ``(nan, "table")`` / ``(nan, "no contact")``.
    """
    from .sensor_model import pad_frames_from_normals

    R = pad_frames_from_normals(n[None], np.array([angle]))[0]
    tc = placed.sensor.taxel_centers().reshape(-1, 2)
    hx, hy = 0.5 * placed.sensor.cols * placed.sensor.pitch_mm[0], 0.5 * placed.sensor.rows * placed.sensor.pitch_mm[1]
    face = np.concatenate([tc, [[hx, hy], [hx, -hy], [-hx, hy], [-hx, -hy]]])  # taxel centres and pad corners
    rel = face[:, 0:1] * R[:, 0] + face[:, 1:2] * R[:, 1]  # (K, 3) offsets on the pad face, world mm
    q0 = p + start_mm * n + rel
    s = np.full(len(q0), start_mm)  # per column: the pad centre's offset along n
    live = np.arange(len(q0))
    for _ in range(200):
        if len(live) == 0:
            break
        d = placed.sdf(q0[live] + (s[live] - start_mm)[:, None] * n)
        hit = d < 0.01
        s[live[~hit]] -= np.maximum(d[~hit], 0.01)
        done = hit | (s[live] < -reach_mm)
        live = live[~done]
    s_obj = float(s.max()) if s.max() >= -reach_mm else -np.inf
    # the table: face point z + (s - 0) n_z = 0 ... column k reaches z = 0 at s = -(p + rel_k)_z / n_z
    s_table = -np.inf
    if n[2] > 1e-9:
        s_table = float((-(p[2] + rel[:, 2]) / n[2]).max())
    elif float((p[2] + rel[:, 2]).min()) < 0.0:
        s_table = np.inf  # the face starts below the table plane
    if s_table > s_obj and s_table >= -reach_mm:
        return float("nan"), "table"
    if not np.isfinite(s_obj):
        return float("nan"), "no contact"
    return min(s_obj, start_mm), "contact"


def arm_to_world(
    placed: PlacedObject, point: ArrayLike, normal: ArrayLike, angle: float = 0.0
) -> tuple[np.ndarray, np.ndarray, float]:
    """The true world pose of a pad pose commanded in the arm's measured frame.

    Inverts :func:`iclap_torch.sim.errors.measure_positions` /
    ``measure_rotations`` for the placement's calibration (exactly: for a fixed
    pad rotation the measurement is affine in the pad centre): the arm reports
    ``point`` and the pad orientation of (``normal``, ``angle``) for the
    returned true pose (up to its random noise).

    Args:
        placed: the placement (its ``calibration``; None: no errors, returned unchanged).
        point: (3,) pad position in the arm frame, mm.
        normal: (3,) outward unit normal the pad is pressed against (arm frame).
        angle: in-plane pad rotation, rad (arm frame).

    Returns:
        (point (3,) mm, unit normal (3,), angle rad), true world frame.
    """
    from .sensor_model import pad_frames_from_normals

    p = _vec3(point, "point")
    n = _vec3(normal, "normal")
    n = n / np.linalg.norm(n)
    cal = placed.calibration
    if cal is None:
        return p, n, float(angle)
    R_meas = pad_frames_from_normals(n[None], np.array([float(angle)]))[0]
    R = R_meas @ cal.mount.T  # measured = true @ mount
    out = p - cal.bias
    out = cal.center + (out - cal.center) / (1.0 + cal.scale)
    out = out - R @ cal.tip - R @ ((cal.mount - np.eye(3)) @ np.array([0.0, 0.0, cal.lever_mm]))
    n_true = -R[:, 2]
    F0 = pad_frames_from_normals(n_true[None], np.zeros(1))[0]
    a = float(np.arctan2(R[:, 0] @ F0[:, 1], R[:, 0] @ F0[:, 0]))
    return out, n_true, a


def touches_to_exploration(
    readings: Sequence[TouchReading], placed: PlacedObject, *, object_id: int | None = None, index: int = 0
) -> Exploration:
    """An Exploration of the contact readings among ``readings`` (TouchReading list), 5 frames/s timestamps.

    Args:
        readings: TouchReading list (those without contact are left out).
        placed: the placement (baseline, sensor).
        object_id: stored id (default ``placed.object_id``; -1 hides it).
    """
    got = [r for r in readings if r.contact]
    rows, cols = placed.sensor.shape
    # a contact reading has a frame, a position and an orientation
    frames = np.stack([cast(np.ndarray, r.frame) for r in got]) if got else np.zeros((0, rows, cols), np.uint16)
    pos = np.stack([cast(np.ndarray, r.position) for r in got]) if got else np.zeros((0, 3))
    quat = np.stack([cast(np.ndarray, r.orientation) for r in got]) if got else np.zeros((0, 4))
    return Exploration(
        object_id=placed.object_id if object_id is None else int(object_id),
        index=int(index),
        frames=frames,
        positions=pos,
        timestamps=np.arange(1, len(got) + 1) * 5 * FRAME_PERIOD_S,
        orientations=quat,
        baseline=placed.baseline,
    )
