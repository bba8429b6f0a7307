"""Positioning errors of the simulated rig: arm calibration, stylus tip, pad mounting, object placement.

The Phantom Omni's 0.055 mm is its nominal *resolution*, not its accuracy.
This module models the systematic errors that make two explorations of the
same object disagree in the kinesthetic channel (defaults and sources:
docs/simulator.md, "Positioning errors"):

* **calibration bias and scale** over the workspace: the measured position is
  ``c + (1 + s) * (p - c) + b`` per axis, with a constant offset ``b``
  (std ``calibration_bias_mm`` per axis) and relative scale errors ``s`` (std
  ``calibration_scale`` per axis) about the workspace centre ``c``
  (``workspace_center_mm``, the arm's calibration pose);
* **stylus-tip offset**: the calibrated pad centre differs from the true one
  by a constant vector in the pad frame (std ``tip_offset_mm`` per axis), so
  the world error turns with the pad (differs between top and side touches);
* **pad orientation error**: the pad is mounted on the stylus rotated by a
  constant small rotation (angle ~ |N(0, ``pad_orientation_deg``)|, random
  axis). The reported orientation is off by it and, since the arm computes
  the pad centre from the gimbal through a lever of ``lever_mm`` along the
  pad normal, the position is off by R (dR - I) (0, 0, lever);
* **placement by a person** between explorations: besides the offset and the
  rotation about the vertical (``simulate_dataset``'s ``pose_jitter_mm``,
  ``pose_jitter_deg``), a small tilt about a random horizontal axis (angle
  ~ N(0, ``placement_tilt_deg``)), the object resting on its lowest
  bounding-box corner.

The calibration, tip and mounting errors are drawn once per dataset (one arm
calibration and one sensor mounting per recording session) from their own
random stream, ``calibration_per="exploration"`` redraws them per
exploration (a recalibration before every exploration). All errors draw from
streams separate from the rest of the simulation, so with every error at 0
the simulated dataset is exactly the one without the error model.
"""

from __future__ import annotations

import dataclasses
from dataclasses import asdict, dataclass
from typing import TYPE_CHECKING

import numpy as np

from .._checks import seed32

if TYPE_CHECKING:  # imported where it is used at run time
    from ..data.dataset import TactileDataset

__all__ = [
    "PositioningErrors",
    "RigCalibration",
    "draw_calibration",
    "measure_positions",
    "measure_rotations",
    "add_position_noise",
    "tilt_rotation",
    "NO_ERRORS",
]

_CAL_STREAM = 0xCA11B
_TILT_STREAM = 0x7117


@dataclass(frozen=True)
class PositioningErrors:
    """Parameters of the positioning error model (mm, fractions, degrees; all >= 0).

    The defaults are the project's estimate for a hand-guided Phantom Omni with
    a stylus-mounted pad (docs/simulator.md gives the reasoning and sources);
    :data:`NO_ERRORS` switches every error off.

    Attributes:
        calibration_bias_mm: std per axis of the constant calibration offset, mm.
        calibration_scale: std per axis of the relative scale error (0.01 = 1 %).
        workspace_center_mm: (3,) centre of the scale error in the world frame, mm
            (the arm's calibration pose relative to the table origin).
        tip_offset_mm: std per axis (pad frame) of the constant stylus-tip / pad-centre offset, mm.
        pad_orientation_deg: std of the constant pad mounting rotation, degrees.
        lever_mm: distance from the gimbal centre to the pad centre along the pad normal, mm.
        placement_tilt_deg: std of the tilt of a placed object about a random horizontal axis, degrees.
        calibration_per: ``"dataset"`` (one calibration per session) or ``"exploration"``.
    """

    calibration_bias_mm: float = 2.0
    calibration_scale: float = 0.01
    workspace_center_mm: tuple[float, float, float] = (0.0, -100.0, 60.0)
    tip_offset_mm: float = 0.5
    pad_orientation_deg: float = 1.0
    lever_mm: float = 40.0
    placement_tilt_deg: float = 1.0
    calibration_per: str = "dataset"

    def __post_init__(self) -> None:
        for name in (
            "calibration_bias_mm",
            "calibration_scale",
            "tip_offset_mm",
            "pad_orientation_deg",
            "lever_mm",
            "placement_tilt_deg",
        ):
            v = getattr(self, name)
            if not np.isfinite(v) or v < 0:
                raise ValueError(f"{name}: expected a finite value >= 0, got {v}")
        c = tuple(float(x) for x in self.workspace_center_mm)
        if len(c) != 3 or not all(np.isfinite(c)):
            raise ValueError(f"workspace_center_mm: expected 3 finite numbers (mm), got {self.workspace_center_mm}")
        object.__setattr__(self, "workspace_center_mm", c)
        if self.calibration_per not in ("dataset", "exploration"):
            raise ValueError(f"calibration_per: expected 'dataset' or 'exploration', got {self.calibration_per!r}")

    @property
    def measurement_free(self) -> bool:
        """True when the arm measurement has no calibration, tip or mounting error."""
        return (
            self.calibration_bias_mm == 0
            and self.calibration_scale == 0
            and self.tip_offset_mm == 0
            and self.pad_orientation_deg == 0
        )

    def to_dict(self) -> dict:
        d = asdict(self)
        d["workspace_center_mm"] = list(self.workspace_center_mm)
        return d


#: Every error off: the dataset equals the one simulated without the error model.
NO_ERRORS = PositioningErrors(
    calibration_bias_mm=0.0, calibration_scale=0.0, tip_offset_mm=0.0, pad_orientation_deg=0.0, placement_tilt_deg=0.0
)


@dataclass(frozen=True)
class RigCalibration:
    """One drawn realisation of the measurement errors.

    Attributes:
        bias: (3,) world offset, mm.
        scale: (3,) relative scale errors per axis.
        center: (3,) centre of the scale error, mm.
        tip: (3,) pad-frame offset of the calibrated pad centre, mm.
        mount: (3, 3) pad mounting rotation error (pad frame).
        lever_mm: gimbal-to-pad-centre distance, mm.
    """

    bias: np.ndarray
    scale: np.ndarray
    center: np.ndarray
    tip: np.ndarray
    mount: np.ndarray
    lever_mm: float


def _axis_angle(axis: np.ndarray, angle: float) -> np.ndarray:
    k = axis / np.linalg.norm(axis)
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * K @ K


def draw_calibration(
    errors: PositioningErrors, seed: int, object_id: int | None = None, exploration: int | None = None
) -> RigCalibration:
    """Draw the calibration, tip and mounting errors of a session (or of one exploration).

    Args:
        errors: the error parameters.
        seed: the dataset seed.
        object_id, exploration: with ``errors.calibration_per == "exploration"``
            the draw is keyed by them too (ignored for "dataset").
    """
    key = [seed32("seed", seed), _CAL_STREAM]
    if errors.calibration_per == "exploration":
        if object_id is None or exploration is None:
            raise ValueError("object_id, exploration: needed when calibration_per='exploration'")
        key += [int(object_id), int(exploration)]
    rng = np.random.default_rng(key)
    bias = errors.calibration_bias_mm * rng.standard_normal(3)
    scale = errors.calibration_scale * rng.standard_normal(3)
    tip = errors.tip_offset_mm * rng.standard_normal(3)
    axis = rng.standard_normal(3)
    angle = np.deg2rad(errors.pad_orientation_deg) * abs(rng.standard_normal())
    mount = _axis_angle(axis, angle) if angle > 0 else np.eye(3)
    return RigCalibration(
        bias, scale, np.asarray(errors.workspace_center_mm, dtype=np.float64), tip, mount, float(errors.lever_mm)
    )


def measure_positions(centers: np.ndarray, rotations: np.ndarray, cal: RigCalibration) -> np.ndarray:
    """Positions the arm reports for true pad centres.

    Args:
        centers: (T, 3) true pad centres in the world frame, mm.
        rotations: (T, 3, 3) true pad orientations (pad frame -> world).
        cal: a drawn :class:`RigCalibration`.

    Returns:
        (T, 3) measured positions, mm (before the arm's random noise and
        resolution, which the simulator adds afterwards). Equal to ``centers``
        (bitwise) when every error of ``cal`` is zero.
    """
    centers = np.asarray(centers, dtype=np.float64)
    rotations = np.asarray(rotations, dtype=np.float64)
    if centers.ndim != 2 or centers.shape[1] != 3:
        raise ValueError(f"centers: expected shape (T, 3), got {centers.shape}")
    if rotations.shape != (len(centers), 3, 3):
        raise ValueError(f"rotations: expected shape ({len(centers)}, 3, 3), got {rotations.shape}")
    out = centers
    if np.any(cal.tip):
        out = out + np.einsum("tij,j->ti", rotations, cal.tip)
    if not np.array_equal(cal.mount, np.eye(3)):
        # the gimbal sits behind the pad: centre = gimbal + R (0, 0, lever). The arm uses the reported
        # orientation R dR, so the centre it computes is off by R (dR - I) (0, 0, lever)
        lever = np.array([0.0, 0.0, cal.lever_mm])
        out = out + np.einsum("tij,j->ti", rotations, (cal.mount - np.eye(3)) @ lever)
    if np.any(cal.scale):
        out = cal.center + (1.0 + cal.scale) * (out - cal.center)
    if np.any(cal.bias):
        out = out + cal.bias
    return out


def measure_rotations(rotations: np.ndarray, cal: RigCalibration) -> np.ndarray:
    """(T, 3, 3) reported orientations: the true ones times the mounting error (pad frame)."""
    rotations = np.asarray(rotations, dtype=np.float64)
    if np.array_equal(cal.mount, np.eye(3)):
        return rotations
    return rotations @ cal.mount


def tilt_rotation(errors: PositioningErrors, seed: int, object_id: int, exploration: int) -> np.ndarray | None:
    """(3, 3) tilt of one placement about a random horizontal axis, or None without tilt.

    The angle is N(0, ``placement_tilt_deg``) degrees; drawn from its own stream
    keyed by (seed, object_id, exploration).
    """
    if errors.placement_tilt_deg == 0:
        return None
    rng = np.random.default_rng([seed32("seed", seed), int(object_id), int(exploration), _TILT_STREAM])
    phi = rng.uniform(0, 2 * np.pi)
    angle = np.deg2rad(errors.placement_tilt_deg) * rng.standard_normal()
    return _axis_angle(np.array([np.cos(phi), np.sin(phi), 0.0]), angle)


_NOISE_STREAM = 0x9015E


def add_position_noise(
    dataset: TactileDataset, std_mm: float, seed: int = 0, resolution_mm: float | None = 0.055
) -> TactileDataset:
    """A copy of ``dataset`` with extra Gaussian arm noise on every position.

    Used by the sensitivity study to vary the per-touch position error
    without re-simulating the tactile frames (the frames do not depend on it).
    The noise is N(0, ``std_mm``) per axis from a stream keyed by (seed, object
    id, exploration index); positions are then put back on the arm's
    ``resolution_mm`` grid (None: not quantised).

    Args:
        dataset: a TactileDataset.
        std_mm: noise std per axis, mm (>= 0; 0 returns identical positions).
        seed: seed of the noise.
        resolution_mm: grid of the reported positions, mm.

    Returns:
        A new TactileDataset (frames, orientations, timestamps shared with the input);
        ``meta["added_position_noise_mm"]`` records ``std_mm``.
    """
    from ..data.dataset import TactileDataset

    std_mm = float(std_mm)
    if not np.isfinite(std_mm) or std_mm < 0:
        raise ValueError(f"std_mm: expected a finite value >= 0, got {std_mm}")
    if resolution_mm is not None and not resolution_mm > 0:
        raise ValueError(f"resolution_mm: expected > 0 or None, got {resolution_mm}")
    exps = []
    for e in dataset.explorations:
        pos = np.asarray(e.positions, dtype=np.float64)
        if std_mm > 0:
            rng = np.random.default_rng([seed32("seed", seed), int(e.object_id), int(e.index), _NOISE_STREAM])
            pos = pos + std_mm * rng.standard_normal(pos.shape)
            if resolution_mm is not None:
                pos = np.round(pos / resolution_mm) * resolution_mm
        exps.append(dataclasses.replace(e, positions=pos))
    meta = dict(dataset.meta)
    meta["added_position_noise_mm"] = std_mm
    return TactileDataset(dataset.sensor, list(dataset.objects), exps, meta)
