"""Simulated manual explorations with the WTS 0614-34A on a Phantom Omni stylus.

One exploration (``simulate_exploration``), like the paper's data collection:

1. the object is put on the table with a small random rigid pose change about
   the vertical (``pose_jitter_mm``, ``pose_jitter_deg``) and a small tilt
   (``errors.placement_tilt_deg``, :mod:`iclap_torch.sim.errors`);
2. an idle-load frame (no contact) is recorded: the exploration's ``baseline``;
3. touch points are drawn uniformly over the *reachable* surface (faces seen
   from above and the sides; not the underside resting on the table, not where
   the pad would hit the table) and ordered into a path by a nearest-neighbour
   walk, as an operator sweeps the object;
4. at each point the pad is pressed with its normal along the surface normal
   (a few degrees of tilt error), a per-touch indentation (the contact force,
   log-normal) and an in-plane rotation that drifts along the path (on the
   sides the pad's long axis is held roughly horizontal);
5. the frame is the peak reading of the touch; the position is the pad centre
   measured by the arm (the calibration, stylus-tip and pad-mounting errors of
   :class:`~iclap_torch.sim.errors.PositioningErrors`, then Gaussian noise and
   the 0.055 mm encoder resolution), the
   orientation the pad frame (w, x, y, z), timestamps on the 5 frames/s
   clock with a few idle frames between touches.

A touch that gives no contact reading (no taxel ``contact_threshold`` counts
above the baseline) or that would press the pad into the table is re-drawn,
so every stored reading is a contact in the sense of
:func:`iclap_torch.data.segment_contacts`.

The number of readings of an exploration is proportional to the reachable
surface area (``touches_per_cm2``) times a per-exploration factor
``1 +- count_jitter``, clipped to ``[min_readings, max_readings]``.
"""

from __future__ import annotations

import logging
import zlib
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from typing import Any, NamedTuple

import numpy as np
from numpy.typing import ArrayLike

from .._checks import finite_number, integer, seed32
from ..data.dataset import WTS_0614_34A, Exploration, ObjectInfo, SensorSpec, TactileDataset
from .errors import (
    NO_ERRORS,
    PositioningErrors,
    RigCalibration,
    draw_calibration,
    measure_positions,
    measure_rotations,
    tilt_rotation,
)
from .objects import PAPER20_NAMES, SimObject, make_object, paper20_objects
from .sdf import SDF, Transformed, rotation_z, sdf_normals
from .sensor_model import FoamPad, SensorModel, matrix_to_quaternion, press_pad

log = logging.getLogger(__name__)

__all__ = [
    "ExplorationConfig",
    "Contacts",
    "simulate_exploration",
    "simulate_dataset",
    "simulated_object_ids",
    "sample_surface",
    "reachable_area",
    "object_rng",
    "contact_offset_mm",
]

FRAME_PERIOD_S = 0.2  # 5 frames/s, as in the paper
ARM_RESOLUTION_MM = 0.055  # Phantom Omni nominal position resolution


@dataclass
class Contacts:
    """The commanded contacts of T touches, world frame (what the arm was asked to do).

    Attributes:
        points: (T, 3) surface points touched, mm.
        normals: (T, 3) outward unit surface normals there.
        pad_normals: (T, 3) commanded pad normals (surface normal with the tilt error).
        angles: (T,) in-plane pad rotation, rad (see ``pad_frames_from_normals``).
        depths: (T,) foam indentation, mm (commanded under ``press="depth"``;
            the largest taxel compression the commanded force produced under
            ``press="force"``).
        forces: (T,) commanded normal force, N, under ``press="force"``; None
            under ``press="depth"``.
    """

    points: np.ndarray
    normals: np.ndarray
    pad_normals: np.ndarray
    angles: np.ndarray
    depths: np.ndarray
    forces: np.ndarray | None = None

    def __len__(self) -> int:
        return int(len(self.points))

    def subset(self, indices: ArrayLike) -> Contacts:
        idx = np.asarray(indices, dtype=np.int64)
        forces = None if self.forces is None else self.forces[idx]
        return Contacts(
            self.points[idx], self.normals[idx], self.pad_normals[idx], self.angles[idx], self.depths[idx], forces
        )


@dataclass(frozen=True)
class ExplorationConfig:
    """Parameters of the simulated manual exploration (mm, degrees, s).

    Attributes:
        touches_per_cm2: readings per cm^2 of reachable surface.
        min_readings, max_readings: hard bounds on readings per exploration.
        count_jitter: relative spread of the readings count between explorations
            (uniform, applied before the bounds).
        press: ``"force"`` (the operator presses with a force, the compliant
            foam of ``foam`` decides the indentation; default) or ``"depth"``
            (indentation control with a rigid pad: the earlier model, kept
            for the ablation in docs/simulator.md).
        force_median_n: median normal force of a touch, N (log-normal).
        force_log_std: log-normal spread of the force.
        force_range_n: (lo, hi) clip of the force, N.
        foam: the compliant foam layer (``FoamPad``) of force control.
        depth_median_mm: median foam indentation of a touch (``press="depth"``).
        depth_log_std: log-normal spread of the indentation.
        depth_range_mm: (lo, hi) clip of the indentation.
        tilt_std_deg: error of the pad normal w.r.t. the surface normal.
        rotation_step_deg: std of the in-plane rotation change between touches.
        rotation_start_deg: in-plane angle of the first touch on top faces, deg
            (None: uniform at random per exploration).
        side_rotation_std_deg: spread of the in-plane rotation on side faces.
        position_noise_mm: std of the arm position noise per axis.
        orientation_noise_deg: std of the reported orientation error.
        side_normal_z: faces with normal z below this count as sides.
        min_normal_z: faces with normal z below this (undersides) are not touched.
        max_contact_offset_mm: None (default: every contact is kept) or the
            largest distance, mm, in the pad plane from the pad centre to the
            centroid of the (noise-free) foam compression; touches further
            off-centre, i.e. *partial contacts* where the pad hangs over an
            edge or an end of the object, are re-drawn (the ablation's
            "no partial contacts", docs/simulator.md). The test uses no
            random draws: a bound that rejects nothing gives exactly the
            default readings.
    """

    touches_per_cm2: float = 1.05
    min_readings: int = 30
    max_readings: int = 200
    count_jitter: float = 0.08
    press: str = "force"
    force_median_n: float = 6.0
    force_log_std: float = 0.5
    force_range_n: tuple[float, float] = (1.0, 20.0)
    foam: FoamPad = FoamPad()
    depth_median_mm: float = 1.1
    depth_log_std: float = 0.35
    depth_range_mm: tuple[float, float] = (0.35, 2.8)
    tilt_std_deg: float = 3.0
    rotation_step_deg: float = 20.0
    rotation_start_deg: float | None = None
    side_rotation_std_deg: float = 10.0
    position_noise_mm: float = 0.3
    orientation_noise_deg: float = 0.5
    side_normal_z: float = 0.5
    min_normal_z: float = -0.3
    max_contact_offset_mm: float | None = None

    def __post_init__(self):
        if isinstance(self.foam, dict):  # from a config file / dataset meta
            object.__setattr__(self, "foam", FoamPad(**self.foam))
        if not isinstance(self.foam, FoamPad):
            raise ValueError(f"foam: expected a FoamPad or a dict of its fields, got {self.foam!r}")
        if self.press not in ("force", "depth"):
            raise ValueError(f"press: expected 'force' or 'depth', got {self.press!r}")
        lo, hi = self.force_range_n
        if not (0 < lo <= hi) or not self.force_median_n > 0 or self.force_log_std < 0:
            raise ValueError(
                f"force_median_n, force_log_std, force_range_n: need 0 < lo <= hi, median > 0, std >= 0; got "
                f"{self.force_median_n}, {self.force_log_std}, {self.force_range_n}"
            )
        if self.max_contact_offset_mm is not None and not float(self.max_contact_offset_mm) >= 0:
            raise ValueError(f"max_contact_offset_mm: expected None or >= 0 mm, got {self.max_contact_offset_mm!r}")


def object_rng(seed: int, object_id: int, exploration: int) -> np.random.Generator:
    """The Generator of one exploration: seeded from (seed, object_id, exploration)."""
    return np.random.default_rng([seed32("seed", seed), int(object_id), int(exploration), 0x1C1A9])


def contact_offset_mm(compression: np.ndarray, sensor: SensorSpec = WTS_0614_34A) -> np.ndarray:
    """Distance in the pad plane from the pad centre to the compression centroid of each touch.

    Args:
        compression: (N, rows, cols) foam compression per taxel, mm (``PressResult.compression``).
        sensor: the array (rows, cols, pitch).

    Returns:
        (N,) distances, mm; NaN where a touch has no compression at all.
        0 for a contact centred on the pad (a flat face under the whole pad,
        a bar through the centre), up to about half the pad's length for a
        partial contact where only one end of the pad is loaded.
    """
    c = np.asarray(compression, dtype=np.float64)
    if c.ndim != 3 or c.shape[1:] != (sensor.rows, sensor.cols):
        raise ValueError(f"compression: expected shape (N, {sensor.rows}, {sensor.cols}), got {c.shape}")
    dx, dy = sensor.pitch_mm
    y = (np.arange(sensor.rows) - 0.5 * (sensor.rows - 1)) * dy
    x = (np.arange(sensor.cols) - 0.5 * (sensor.cols - 1)) * dx
    w = c.sum(axis=(1, 2))
    with np.errstate(invalid="ignore", divide="ignore"):
        cy = (c.sum(axis=2) @ y) / w
        cx = (c.sum(axis=1) @ x) / w
    return np.hypot(cx, cy)


def _random_unit(rng, n):
    v = rng.standard_normal((n, 3))
    return v / np.linalg.norm(v, axis=1, keepdims=True)


def sample_surface(
    sdf: SDF,
    lo: np.ndarray,
    hi: np.ndarray,
    n: int,
    rng: np.random.Generator,
    shell_mm: float = 1.0,
    min_normal_z: float = -0.3,
    min_z: float = 0.3,
    max_batches: int = 200,
) -> tuple[np.ndarray, np.ndarray]:
    """Points uniformly distributed over the reachable surface of a solid.

    Uniform points of the bounding box that fall in the shell |sdf| < shell_mm
    are projected onto the zero level set (uniform in area up to curvature);
    points with a downward normal (normal z < ``min_normal_z``) or on the
    table line (z < ``min_z``) are dropped.

    Args:
        sdf: the solid, (M, 3) mm -> (M,) mm.
        lo, hi: (3,) bounding box of the solid, mm.
        n: number of points.
        rng: numpy Generator.

    Returns:
        points (n, 3) mm and outward unit normals (n, 3).
    """
    if n < 0:
        raise ValueError(f"n: must be >= 0, got {n}")
    lo = np.asarray(lo, dtype=np.float64) - 2.0 * shell_mm
    hi = np.asarray(hi, dtype=np.float64) + 2.0 * shell_mm
    lo[2] = max(lo[2], 0.0)
    pts, nrm = [], []
    have = 0
    batch = 20000
    for _ in range(max_batches):
        if have >= n:
            break
        x = lo + (hi - lo) * rng.random((batch, 3))
        d = sdf(x)
        x = x[np.abs(d) < shell_mm]
        if len(x) == 0:
            continue
        for _ in range(3):
            g = sdf_normals(sdf, x)
            x = x - sdf(x)[:, None] * g
        g = sdf_normals(sdf, x)
        ok = (np.abs(sdf(x)) < 0.02) & (g[:, 2] >= min_normal_z) & (x[:, 2] >= min_z)
        ok &= np.abs(np.linalg.norm(g, axis=1) - 1.0) < 1e-6  # a well-defined normal (not a crease of zero gradient)
        pts.append(x[ok])
        nrm.append(g[ok])
        have += int(ok.sum())
    if have < n:
        raise RuntimeError(f"sample_surface: found only {have} of {n} surface points; check the SDF and bounds")
    P = np.concatenate(pts)[:n]
    N = np.concatenate(nrm)[:n]
    return P, N


def reachable_area(obj: SimObject, samples: int = 40000, min_normal_z: float = -0.3, seed: int = 12345) -> float:
    """Monte-Carlo estimate of the reachable surface area of ``obj`` in cm^2 (fixed seed)."""
    rng = np.random.default_rng([seed, zlib.crc32(obj.name.encode())])
    h = 0.5
    lo = obj.lo - 1.0
    hi = obj.hi + 1.0
    lo[2] = 0.0
    x = lo + (hi - lo) * rng.random((samples, 3))
    d = obj.sdf(x)
    shell = np.abs(d) < h
    if not np.any(shell):
        return 0.0
    g = sdf_normals(obj.sdf, x[shell])
    reach = (g[:, 2] >= min_normal_z) & (x[shell][:, 2] >= 0.3)
    vol = float(np.prod(hi - lo))
    return float(reach.sum()) / samples * vol / (2 * h) / 100.0


def _placed(
    obj: SimObject, rng: np.random.Generator, jitter_mm: float, jitter_deg: float, tilt: np.ndarray | None = None
):
    """The object moved by a random rigid pose about the vertical (then ``tilt`` (3, 3), resting on its
    lowest bounding-box corner); returns (sdf, lo, hi, R, t)."""
    theta = np.deg2rad(jitter_deg) * rng.uniform(-1.0, 1.0) if jitter_deg > 0 else 0.0
    if jitter_mm > 0:
        r = jitter_mm * np.sqrt(rng.random())
        phi = rng.uniform(0, 2 * np.pi)
        t = np.array([r * np.cos(phi), r * np.sin(phi), 0.0])
    else:
        t = np.zeros(3)
    R = rotation_z(theta)
    if tilt is None and theta == 0.0 and not np.any(t):
        return obj.sdf, obj.lo.copy(), obj.hi.copy(), R, t
    corners = np.array(
        [[x, y, z] for x in (obj.lo[0], obj.hi[0]) for y in (obj.lo[1], obj.hi[1]) for z in (obj.lo[2], obj.hi[2])]
    )
    if tilt is not None:
        R = tilt @ R
        t = t + np.array([0.0, 0.0, obj.lo[2] - (corners @ R.T)[:, 2].min()])  # back onto the table
    wc = corners @ R.T + t
    return Transformed(obj.sdf, R, t), wc.min(0), wc.max(0), R, t


def _rodrigues(axes: np.ndarray, angles: np.ndarray) -> np.ndarray:
    """(N, 3) unit axes, (N,) radians -> (N, 3, 3) rotations."""
    k = axes
    K = np.zeros((len(k), 3, 3))
    K[:, 0, 1], K[:, 0, 2], K[:, 1, 2] = -k[:, 2], k[:, 1], -k[:, 0]
    K[:, 1, 0], K[:, 2, 0], K[:, 2, 1] = k[:, 2], -k[:, 1], k[:, 0]
    s, c = np.sin(angles)[:, None, None], np.cos(angles)[:, None, None]
    return np.eye(3)[None] + s * K + (1 - c) * K @ K


def _tilt(normals: np.ndarray, angles: np.ndarray, rand_dirs: np.ndarray) -> np.ndarray:
    """Tilt unit normals (N, 3) by angles (N,) radians about axes orthogonal to them."""
    axes = np.cross(normals, rand_dirs)
    nrm = np.linalg.norm(axes, axis=1, keepdims=True)
    axes = np.where(nrm > 1e-9, axes / np.maximum(nrm, 1e-12), np.array([1.0, 0.0, 0.0]))
    angles = np.where(nrm[:, 0] > 1e-9, angles, 0.0)
    return np.einsum("nij,nj->ni", _rodrigues(axes, angles), normals)


def _nearest_neighbour_order(points: np.ndarray, start: int) -> np.ndarray:
    n = len(points)
    order = np.empty(n, dtype=np.int64)
    used = np.zeros(n, dtype=bool)
    cur = start
    D = np.linalg.norm(points[:, None, :] - points[None, :, :], axis=2)
    for i in range(n):
        order[i] = cur
        used[cur] = True
        if i == n - 1:
            break
        d = np.where(used, np.inf, D[cur])
        cur = int(np.argmin(d))
    return order


def _idle(idle: Any, sensor: SensorSpec) -> np.ndarray:
    """``idle`` as a (rows, cols) float64 array of finite counts >= 0 (else a ValueError naming ``idle``)."""
    a = np.asarray(idle)
    if not (np.issubdtype(a.dtype, np.integer) or np.issubdtype(a.dtype, np.floating)):
        raise ValueError(f"idle: expected real counts, got dtype {a.dtype}")
    if a.shape != tuple(sensor.shape):
        raise ValueError(f"idle: expected shape {tuple(sensor.shape)} (the sensor's rows, cols), got {a.shape}")
    a = a.astype(np.float64, copy=False)
    if not np.isfinite(a).all() or (a.size and a.min() < 0):
        raise ValueError("idle: expected finite idle-load counts >= 0")
    return a


class _ExplorationSetup(NamedTuple):
    rng: np.random.Generator  # the exploration's Generator after the set-up draws
    idle: np.ndarray  # (rows, cols) idle load, counts
    num_readings: int  # readings to record
    sdf: Any  # the placed solid
    lo: np.ndarray  # (3,) its bounds, mm
    hi: np.ndarray
    R: np.ndarray  # (3, 3) placement pose, object -> world
    t: np.ndarray  # (3,) mm
    baseline: np.ndarray  # (rows, cols) idle baseline frame
    calibration: RigCalibration | None  # the arm's measurement errors of this exploration


def _setup_exploration(
    obj: SimObject,
    object_id: int,
    index: int,
    seed: int,
    *,
    num_readings: int | None,
    pose_jitter_mm: float,
    pose_jitter_deg: float,
    config: ExplorationConfig,
    sensor_model: SensorModel,
    sensor: SensorSpec,
    idle: np.ndarray | None,
    area_cm2: float | None,
    errors: PositioningErrors,
    calibration: RigCalibration | None,
) -> _ExplorationSetup:
    """The draws of an exploration before its first touch (shared with :mod:`iclap_torch.sim.loop`).

    The placement tilt comes from ``errors`` (its own stream); ``calibration``
    None is drawn from ``errors`` for this exploration unless the errors are
    measurement-free (then it stays None).

    Validates the arguments it shares with its callers (ValueError / TypeError naming them).
    """
    if not isinstance(obj, SimObject):
        hint = f" (build it with make_object({obj!r}))" if isinstance(obj, str) else ""
        raise ValueError(f"obj: expected a SimObject, got {type(obj).__name__}{hint}")
    seed = integer("seed", seed)
    integer("object_id", object_id, 0)  # both seed the exploration's Generator
    integer("index", index, 0)
    pose_jitter_mm = finite_number("pose_jitter_mm", pose_jitter_mm, unit="mm")
    pose_jitter_deg = finite_number("pose_jitter_deg", pose_jitter_deg, unit="degrees")
    if area_cm2 is not None:
        area_cm2 = finite_number("area_cm2", area_cm2, strict=True, unit="cm^2")
    if num_readings is not None:
        num_readings = integer("num_readings", num_readings, 1)
    if idle is not None:
        idle = _idle(idle, sensor)
    rng = object_rng(seed, object_id, index)
    if idle is None:
        idle = sensor_model.idle_offsets(np.random.default_rng([seed32("seed", seed), 7]), sensor)
    idle = np.clip(idle + sensor_model.idle_drift_std * rng.standard_normal(idle.shape), 0.0, None)
    if num_readings is None:
        if area_cm2 is None:
            area_cm2 = reachable_area(obj, min_normal_z=config.min_normal_z)
        n = area_cm2 * config.touches_per_cm2 * (1.0 + config.count_jitter * rng.uniform(-1.0, 1.0))
        num_readings = int(np.clip(round(n), config.min_readings, config.max_readings))
    tilt = tilt_rotation(errors, seed, object_id, index)
    sdf, lo, hi, Rpose, tpose = _placed(obj, rng, pose_jitter_mm, pose_jitter_deg, tilt)
    baseline = sensor_model.idle_frame(idle, rng, sensor)
    if calibration is None and not errors.measurement_free:
        calibration = draw_calibration(errors, seed, object_id, index)
    return _ExplorationSetup(rng, idle, num_readings, sdf, lo, hi, Rpose, tpose, baseline, calibration)


def _press(sdf, lo, hi, points, pad_normals, angles, depths, sensor_model, sensor, forces=None, foam=None):
    """Press the pad at N commanded contacts; returns (PressResult, contact (N,) bool).

    ``contact``: the pad stayed above the table and the noise-free peak is
    over twice the contact threshold (the simulator's definition of a touch
    that gives a reading). Shared by :func:`simulate_exploration` and
    :func:`iclap_torch.sim.loop.touch`.
    """
    extra = {} if forces is None else dict(forces=forces, foam=foam if foam is not None else FoamPad())
    res = press_pad(
        sdf,
        points,
        pad_normals,
        angles,
        depths,
        sensor,
        subsamples=sensor_model.subsamples,
        bounds=(lo - 0.5, hi + 0.5),
        **extra,
    )
    peak = sensor_model.gain_counts_per_mm * res.compression.max(axis=(1, 2))
    ok = (~res.table_hit) & (peak > 2.0 * sensor_model.contact_threshold)
    return res, ok


def _measure(comp, centers, R, idle, baseline, rng, config, sensor_model, sensor, name="object", calibration=None):
    """Readings of N pressed contacts: frames (N, rows, cols) uint16, positions (N, 3) mm, quaternions (N, 4).

    The sensor model's counts (noise redrawn until every frame is a contact
    over ``baseline``), then the arm's measurement of the pad centre
    ``centers`` (N, 3) mm and rotation ``R`` (N, 3, 3). Shared by
    :func:`simulate_exploration` and :func:`iclap_torch.sim.loop.touch`.
    """
    frames = sensor_model.to_counts(comp, idle, rng, sensor)
    # guarantee the contact definition on the final (noisy) frames; redraw noise where needed
    above = (frames.astype(np.float64) - baseline.astype(np.float64)) > sensor_model.contact_threshold
    bad = ~above.any(axis=(1, 2))
    for _ in range(10):
        if not bad.any():
            break
        frames[bad] = sensor_model.to_counts(comp[bad], idle, rng, sensor)
        above = (frames.astype(np.float64) - baseline.astype(np.float64)) > sensor_model.contact_threshold
        bad = ~above.any(axis=(1, 2))
    if bad.any():  # pragma: no cover - the 2x threshold margin makes this practically impossible
        raise RuntimeError(f"simulate_exploration: {name}: {int(bad.sum())} frames without contact")

    # arm measurements: systematic errors (``calibration``, iclap_torch.sim.errors), then noise and resolution
    measured = centers
    if calibration is not None:
        measured = measure_positions(centers, R, calibration)
        R = measure_rotations(R, calibration)
    pos = measured + config.position_noise_mm * rng.standard_normal(centers.shape)
    pos = np.round(pos / ARM_RESOLUTION_MM) * ARM_RESOLUTION_MM
    if config.orientation_noise_deg > 0:
        ax = _random_unit(rng, len(R))
        ang = np.deg2rad(config.orientation_noise_deg) * rng.standard_normal(len(R))
        R = _rodrigues(ax, ang) @ R
    quats = matrix_to_quaternion(R)
    return frames, pos, quats


def simulate_exploration(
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
    surface_pool: tuple[np.ndarray, np.ndarray] | None = None,
    return_contacts: bool = False,
    errors: PositioningErrors = NO_ERRORS,
    calibration: RigCalibration | None = None,
) -> Exploration:
    """Simulate one exploration of ``obj`` (see the module docstring).

    Args:
        obj: the object model, a :class:`SimObject` (``make_object(name)``
            builds one from a paper20 name).
        object_id: id stored in the exploration (integer >= 0; also seeds the Generator).
        index: exploration number (integer >= 0; also seeds the Generator).
        seed: global seed (an integer).
        num_readings: readings to record (an integer >= 1); default from the reachable area.
        pose_jitter_mm: radius of the random placement offset on the table, mm (finite, >= 0; 0: none).
        pose_jitter_deg: largest random rotation about the vertical, degrees (finite, >= 0; 0: none).
        config: exploration parameters.
        sensor_model: transduction parameters.
        sensor: pad geometry.
        idle: (rows, cols) per-taxel idle load in counts (the pad's offsets;
            finite, >= 0, the sensor's shape); default drawn from ``seed``.
        area_cm2: reachable area, cm^2 (finite, > 0; default estimated with
            ``reachable_area``).
        surface_pool: optional (points (M, 3) mm, normals (M, 3)) uniform samples
            of the reachable surface in the object's own frame (see
            ``sample_surface``); touch points are drawn from it (then moved by
            the placement pose) instead of sampling the surface anew.
        return_contacts: also return the commanded :class:`Contacts` of the
            readings (world frame), e.g. to touch them again with
            :func:`iclap_torch.sim.loop.touch`.
        errors: positioning error parameters (:mod:`iclap_torch.sim.errors`);
            default ``NO_ERRORS`` (none) for this low-level function;
            :func:`simulate_dataset` passes its own (realistic by default).
        calibration: the session's drawn measurement errors (default: drawn
            from ``errors`` and ``seed``, per dataset or per exploration as
            ``errors.calibration_per`` says).

    Returns:
        Exploration with frames (T, rows, cols) uint16, positions (T, 3) mm,
        orientations (T, 4), timestamps (T,) s and the idle-load baseline;
        with ``return_contacts`` the pair (Exploration, Contacts).
    """
    if not isinstance(errors, PositioningErrors):
        raise ValueError(f"errors: expected a PositioningErrors, got {type(errors).__name__}")
    rng, idle, num_readings, sdf, lo, hi, Rpose, tpose, baseline, calibration = _setup_exploration(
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
        errors=errors,
        calibration=calibration,
    )

    pts_all, R_all, c_all, comp_all, contact_all = [], [], [], [], []
    have = 0
    last_point = None
    angle = rng.uniform(0, 2 * np.pi)
    if config.rotation_start_deg is not None:  # drawn anyway: the other draws stay the same
        angle = float(np.deg2rad(config.rotation_start_deg))
    acceptance = 0.8  # running estimate of the fraction of tried touches that are kept
    pool_used: Any = None if surface_pool is None else np.zeros(len(surface_pool[0]), dtype=bool)
    pool: Any = surface_pool  # not None where pool_used is not None
    for _attempt in range(100):  # ends as soon as enough touches gave a contact
        need = num_readings - have
        if need <= 0:
            break
        m = int(np.ceil(need * 1.15 / max(acceptance, 0.15))) + 4
        free = None if surface_pool is None else np.flatnonzero(~pool_used)
        if free is None or len(free) < max(8, need):
            P, Nrm = sample_surface(sdf, lo, hi, m, rng, min_normal_z=config.min_normal_z)
        else:  # each pool point is used at most once
            pick = rng.choice(free, size=min(m, len(free)), replace=False)
            pool_used[pick] = True
            P = pool[0][pick] @ Rpose.T + tpose
            Nrm = pool[1][pick] @ Rpose.T
            m = len(P)
        start = int(rng.integers(m)) if last_point is None else int(np.argmin(np.linalg.norm(P - last_point, axis=1)))
        order = _nearest_neighbour_order(P, start)
        P, Nrm = P[order], Nrm[order]
        # pad normal = surface normal with a small tilt error
        tilt = np.deg2rad(config.tilt_std_deg) * rng.standard_normal(m)
        Npad = _tilt(Nrm, tilt, _random_unit(rng, m))
        # in-plane rotation: drifting on top faces, long axis ~horizontal on sides
        steps = np.deg2rad(config.rotation_step_deg) * rng.standard_normal(m)
        top_angles = angle + np.cumsum(steps)
        angle = float(top_angles[-1])
        side = Nrm[:, 2] < config.side_normal_z
        # an operator does not try side touches where the pad cannot fit above the table
        half_w = 0.5 * sensor.cols * sensor.pitch_mm[0]
        fits = P[:, 2] - half_w * np.sqrt(np.clip(1.0 - Npad[:, 2] ** 2, 0.0, 1.0)) > -0.5
        P, Nrm, Npad, side, top_angles = P[fits], Nrm[fits], Npad[fits], side[fits], top_angles[fits]
        m = len(P)
        if m == 0:
            continue
        side_angles = np.deg2rad(config.side_rotation_std_deg) * rng.standard_normal(m) + np.pi * rng.integers(0, 2, m)
        angles = np.where(side, side_angles, top_angles)
        forces = None
        if config.press == "force":
            forces = np.clip(
                config.force_median_n * np.exp(config.force_log_std * rng.standard_normal(m)), *config.force_range_n
            )
            depths = None
        else:
            depths = np.clip(
                config.depth_median_mm * np.exp(config.depth_log_std * rng.standard_normal(m)), *config.depth_range_mm
            )
        # contact test on the noise-free signal; the stored frame then gets noise
        res, ok = _press(sdf, lo, hi, P, Npad, angles, depths, sensor_model, sensor, forces=forces, foam=config.foam)
        if depths is None:  # force control: record the indentation the force produced
            depths = res.compression.max(axis=(1, 2))
        if config.max_contact_offset_mm is not None:  # no partial contacts (ablation); same draws either way
            ok = ok & (contact_offset_mm(res.compression, sensor) <= config.max_contact_offset_mm)
        idx = np.flatnonzero(ok)
        acceptance = max(len(idx) / max(len(ok), 1), 0.05)
        if len(idx) > need:  # keep a random subset, in path order
            idx = np.sort(rng.choice(idx, need, replace=False))
        pts_all.append(P[idx])
        contact_all.append(
            (
                P[idx],
                Nrm[idx],
                Npad[idx],
                angles[idx],
                depths[idx],
                forces[idx] if forces is not None else np.full(len(idx), np.nan),
            )
        )
        R_all.append(res.rotations[idx])
        c_all.append(res.centers[idx])
        comp_all.append(res.compression[idx])
        have += len(idx)
        if len(idx):
            last_point = P[idx[-1]]
    if have == 0:
        raise RuntimeError(f"simulate_exploration: {obj.name}: none of the tried touches gave a contact")
    if have < num_readings:  # an operator who finds no more contacts stops with what the object gave
        log.warning(
            "simulate_exploration: %s (exploration %d): only %d of %d touches gave a contact in 100 rounds; "
            "the exploration keeps %d readings",
            obj.name,
            index,
            have,
            num_readings,
            have,
        )
        num_readings = have

    centers = np.concatenate(c_all)
    R = np.concatenate(R_all)
    comp = np.concatenate(comp_all)
    frames, pos, quats = _measure(
        comp, centers, R, idle, baseline, rng, config, sensor_model, sensor, obj.name, calibration=calibration
    )
    # timestamps: a touch every few frames, more for longer moves along the path
    step = np.r_[0.0, np.linalg.norm(np.diff(centers, axis=0), axis=1)]
    gaps = 2 + np.ceil(step / 15.0) + rng.poisson(1.0, len(step))
    timestamps = np.cumsum(gaps) * FRAME_PERIOD_S
    exploration = Exploration(
        object_id=object_id,
        index=index,
        frames=frames,
        positions=pos,
        timestamps=timestamps,
        orientations=quats,
        baseline=baseline,
    )
    if not return_contacts:
        return exploration
    contacts = Contacts(
        *(np.concatenate([c[k] for c in contact_all]) for k in range(5)),  # type: ignore[misc]  # the 5 array fields
        forces=np.concatenate([c[5] for c in contact_all]) if config.press == "force" else None,
    )
    return exploration, contacts  # type: ignore[return-value]  # return_contacts=True: (exploration, Contacts)


def _resolve_objects(objects, num_objects, seed) -> list:
    objs: list[Any]
    if isinstance(objects, str):
        if objects == "paper20":
            objs = paper20_objects()
            if num_objects is not None:
                if int(num_objects) > len(objs):  # random1000 refuses too many as well
                    raise ValueError(f"num_objects: must be in 1..{len(objs)} for paper20, got {num_objects}")
                objs = objs[: int(num_objects)]
            return objs
        if objects == "random1000":
            from .meshes import random1000_specs

            return random1000_specs(num_objects=None if num_objects is None else int(num_objects))  # built lazily
        raise ValueError(f"objects: expected 'paper20', 'random1000' or a list of SimObject, got {objects!r}")
    objs = list(objects)
    if objs and all(isinstance(o, str) for o in objs):
        return [make_object(o) for o in objs]
    if not objs or not all(isinstance(o, SimObject) for o in objs):
        raise ValueError("objects: expected a non-empty list of SimObject or of paper20 object names")
    return objs


def _ids_of(objects, objs) -> list[int]:
    if not isinstance(objects, str) and all(isinstance(o, str) for o in objects):
        ids = [PAPER20_NAMES.index(o.name) + 1 for o in objs]  # keep the paper's ids
        if len(set(ids)) != len(ids):
            raise ValueError("objects: duplicate object names")
        return ids
    return list(range(1, len(objs) + 1))


def simulated_object_ids(
    objects: str | Sequence[SimObject] = "paper20", num_objects: int | None = None, seed: int = 0
) -> list[int]:
    """The object ids that :func:`simulate_dataset` gives ``objects`` (and ``num_objects``), in its order.

    Every object of a simulated dataset depends only on (seed, object id) and the settings, so
    ``simulate_dataset(..., object_ids=chunk)`` over chunks of these ids, concatenated in this order,
    is the whole dataset (how :func:`iclap_torch.sim.cache.cache_simulations` simulates in parallel).
    """
    return _ids_of(objects, _resolve_objects(objects, num_objects, seed))


def _object_pool(obj, oid, seed, explorations, config):
    """(reachable area cm^2, pool points (M, 3), pool normals (M, 3)) of one object of ``simulate_dataset``.

    One pool of uniform surface samples per object (object frame), enough for
    all explorations; exploration e uses ``pool[e::explorations]``.
    """
    area = reachable_area(obj, min_normal_z=config.min_normal_z)
    expected = np.clip(
        area * config.touches_per_cm2 * (1 + config.count_jitter), config.min_readings, config.max_readings
    )
    pool_rng = np.random.default_rng([seed32("seed", seed), int(oid), 0x9001])
    n_e = int(2.5 * expected) + 40
    pool_p, pool_n = sample_surface(
        obj.sdf, obj.lo, obj.hi, n_e * int(explorations), pool_rng, min_normal_z=config.min_normal_z
    )
    return area, pool_p, pool_n


def simulate_dataset(
    objects: str | Sequence[SimObject] = "paper20",
    explorations: int = 5,
    seed: int = 0,
    *,
    pose_jitter_mm: float = 3.0,
    pose_jitter_deg: float = 5.0,
    num_objects: int | None = None,
    object_ids: Sequence[int] | None = None,
    config: ExplorationConfig = ExplorationConfig(),
    sensor_model: SensorModel = SensorModel(),
    sensor: SensorSpec = WTS_0614_34A,
    errors: PositioningErrors | dict | None = None,
) -> TactileDataset:
    """Simulate a tactile dataset of the WTS + Phantom Omni rig.

    Args:
        objects: ``"paper20"`` (the paper's 20 objects, ids 1..20 in Fig. 4
            order), ``"random1000"`` (pybullet's procedural meshes, needs the
            ``meshes`` extra), a list of paper20 names (they keep their paper
            ids) or a list of ``SimObject`` (ids 1..n).
        explorations: explorations per object (indices 0..explorations-1).
        seed: global seed; each exploration's Generator is seeded from
            (seed, object_id, exploration).
        pose_jitter_mm: placement offset radius per exploration, mm (0 disables).
        pose_jitter_deg: largest rotation about the vertical per exploration, deg (0 disables).
        num_objects: use only the first N objects (paper20) / N meshes (random1000).
        object_ids: restrict to these ids (after ``num_objects``).
        config, sensor_model, sensor: simulator parameters.

        errors: positioning errors (:class:`~iclap_torch.sim.errors.PositioningErrors`
            or a dict of its fields; default None = ``NO_ERRORS``, so that the
            active-touch loop can re-create the dataset; ``PositioningErrors()``
            is the project's estimate for the real rig, used by conf/dataset/*.yaml):
            calibration bias and scale, stylus-tip offset, pad orientation error
            and the placement tilt. With ``calibration_per="dataset"`` one
            calibration is drawn for the whole dataset.

    Returns:
        TactileDataset; ``meta`` records the simulator settings.
    """
    if errors is None:
        errors = NO_ERRORS
    elif isinstance(errors, dict):
        try:
            errors = PositioningErrors(**errors)
        except TypeError as exc:
            raise ValueError(f"errors: {exc}") from exc
    elif not isinstance(errors, PositioningErrors):
        raise ValueError(f"errors: expected a PositioningErrors or a dict, got {type(errors).__name__}")
    seed = seed32("seed", seed)
    session = None
    if errors.calibration_per == "dataset" and not errors.measurement_free:
        session = draw_calibration(errors, seed)
    if int(explorations) < 1:
        raise ValueError(f"explorations: must be >= 1, got {explorations}")
    if num_objects is not None and int(num_objects) < 1:
        raise ValueError(f"num_objects: must be >= 1, got {num_objects}")
    objs = _resolve_objects(objects, num_objects, seed)
    ids = _ids_of(objects, objs)
    if object_ids is not None:
        keep = set(int(i) for i in object_ids)
        bad = keep - set(ids)
        if bad:
            raise ValueError(f"object_ids: unknown ids {sorted(bad)}; valid {ids}")
        pairs = [(i, o) for i, o in zip(ids, objs) if i in keep]
    else:
        pairs = list(zip(ids, objs))
    idle = sensor_model.idle_offsets(np.random.default_rng([seed32("seed", seed), 7]), sensor)
    exps = []
    for oid, obj in pairs:
        if not isinstance(obj, SimObject):
            obj = obj.build()  # a lazily built mesh object
        area, pool_p, pool_n = _object_pool(obj, oid, seed, explorations, config)
        for e in range(int(explorations)):
            exps.append(
                simulate_exploration(
                    obj,
                    oid,
                    e,
                    seed,
                    pose_jitter_mm=pose_jitter_mm,
                    pose_jitter_deg=pose_jitter_deg,
                    config=config,
                    sensor_model=sensor_model,
                    sensor=sensor,
                    idle=idle,
                    area_cm2=area,
                    surface_pool=(pool_p[e :: int(explorations)], pool_n[e :: int(explorations)]),
                    errors=errors,
                    calibration=session,
                )
            )
    meta = {
        "simulator": "iclap_torch.sim",
        "objects": objects if isinstance(objects, str) else [o.name for o in objs],
        "seed": int(seed),
        "explorations": int(explorations),
        "pose_jitter_mm": float(pose_jitter_mm),
        "pose_jitter_deg": float(pose_jitter_deg),
        "errors": errors.to_dict(),
        "config": {k: (list(v) if isinstance(v, tuple) else v) for k, v in asdict(config).items()},
        "sensor_model": asdict(sensor_model),
    }
    return TactileDataset(sensor, [ObjectInfo(i, o.name) for i, o in pairs], exps, meta)
