"""Contact and transduction model of the WTS 0614-34A pad pressed on an SDF.

Pressing (``press_pad``): the rigid sensor backing, covered by a compliant
foam layer, approaches a surface point along the inward surface normal (pad
z = -n, the pad's outward normal points at the object). The foam compression
at a point of the pad surface is the depth of that point inside the solid,
``max(0, -sdf)`` (a Winkler foundation: each foam column is compressed by the
object locally); each taxel integrates the compression over its area
(``subsamples`` x ``subsamples`` points per taxel). Two ways to stop pushing:

* ``depths`` (indentation control): until the deepest point of the object
  reaches the commanded compression (the earlier "rigid pad" model);
* ``forces`` (force control, the compliant pad of :class:`FoamPad`): from first
  contact, until the foam's total reaction ``stiffness * sum(compression *
  area)`` equals the commanded force, or until the foam bottoms out (largest
  compression = ``FoamPad.max_compression_mm``). Here each foam column is
  compressed by how far the object's surface, seen along the pad normal,
  passes the undeformed pad surface (found by sphere tracing), so thin parts
  and slanted faces are handled exactly. At one force, a broad flat contact is
  shallow and faint, a thin edge or a sharp bump deep and strong, and a curved
  surface of radius R gives a blob whose size grows with R and with the force
  (for a sphere, ``F = pi R k d^2``: depth ``d = sqrt(F / (pi R k))``).

Transduction (``SensorModel.to_counts``): the compression is spread by the
foam (a Gaussian blur over taxels), turned into counts by a linear gain with
hard saturation at full scale, added to the idle load (per-taxel offsets),
with Gaussian read noise and 12-bit quantisation.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.ndimage import gaussian_filter

from ..data.dataset import WTS_0614_34A, SensorSpec
from ..data.geometry import quaternion_to_matrix  # noqa: F401  (re-exported)
from .sdf import SDF

__all__ = [
    "SensorModel",
    "FoamPad",
    "PressResult",
    "press_pad",
    "pad_frames_from_normals",
    "matrix_to_quaternion",
    "quaternion_to_matrix",
]


@dataclass(frozen=True)
class SensorModel:
    """Transduction parameters (counts, mm).

    Attributes:
        gain_counts_per_mm: counts per mm of foam compression at a taxel.
        foam_sigma_taxels: std of the foam's spread, in taxel pitches.
        idle_mean: mean idle load (baseline) per taxel, counts.
        idle_std: std of the per-taxel idle offsets across the pad, counts.
        idle_drift_std: std of the per-exploration drift of the idle load, counts.
        noise_std: read noise per taxel and frame, counts.
        subsamples: integration points per taxel side.
        contact_threshold: counts above the baseline that make a taxel "in
            contact" (``iclap_torch.data.segment_contacts`` default, 50).
    """

    gain_counts_per_mm: float = 1500.0
    foam_sigma_taxels: float = 0.45
    idle_mean: float = 12.0
    idle_std: float = 4.0
    idle_drift_std: float = 1.0
    noise_std: float = 2.5
    subsamples: int = 2
    contact_threshold: float = 50.0

    def idle_offsets(self, rng: np.random.Generator, sensor: SensorSpec = WTS_0614_34A) -> np.ndarray:
        """Per-taxel idle load (rows, cols) float64 counts (one physical pad)."""
        return np.clip(self.idle_mean + self.idle_std * rng.standard_normal(sensor.shape), 0.0, None)

    def to_counts(
        self,
        compression: np.ndarray,
        idle: np.ndarray,
        rng: np.random.Generator,
        sensor: SensorSpec = WTS_0614_34A,
    ) -> np.ndarray:
        """Compression (N, rows, cols) mm -> frames (N, rows, cols) uint16 counts in 0..full_scale.

        ``idle`` (rows, cols) is the idle load in counts.
        """
        c = np.asarray(compression, dtype=np.float64)
        if c.ndim != 3 or c.shape[1:] != sensor.shape:
            raise ValueError(f"compression: expected shape (N, {sensor.rows}, {sensor.cols}), got {c.shape}")
        if self.foam_sigma_taxels > 0:
            c = gaussian_filter(
                c, sigma=(0.0, self.foam_sigma_taxels, self.foam_sigma_taxels), mode="constant", truncate=3.0
            )
        v = idle[None] + self.gain_counts_per_mm * c + self.noise_std * rng.standard_normal(c.shape)
        return np.clip(np.rint(v), 0, sensor.full_scale).astype(np.uint16)

    def idle_frame(self, idle: np.ndarray, rng: np.random.Generator, sensor: SensorSpec = WTS_0614_34A) -> np.ndarray:
        """One idle-load frame (rows, cols) uint16 (no contact)."""
        return self.to_counts(np.zeros((1,) + sensor.shape), idle, rng, sensor)[0]


@dataclass(frozen=True)
class FoamPad:
    """The compliant foam layer on the taxels (force-controlled pressing).

    Attributes:
        stiffness_kpa_per_mm: foam pressure per mm of local compression, kPa/mm
            (Winkler modulus; 90 kPa/mm: a 3 mm layer of rubber foam with a
            Young's modulus of about 0.27 MPa, so that the transduction gain of
            :class:`SensorModel` (1500 counts/mm) puts full scale near 250 kPa).
        thickness_mm: foam thickness, mm.
        max_compression_ratio: the foam bottoms out at this fraction of its
            thickness (the backing then takes the rest of the force).

    These are a-priori physical values (not fitted to any recognition result).
    """

    stiffness_kpa_per_mm: float = 90.0
    thickness_mm: float = 3.0
    max_compression_ratio: float = 0.8

    @property
    def max_compression_mm(self) -> float:
        return self.thickness_mm * self.max_compression_ratio

    def __post_init__(self):
        for name in ("stiffness_kpa_per_mm", "thickness_mm", "max_compression_ratio"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v > 0):
                raise ValueError(f"{name}: must be > 0, got {v}")
        if self.max_compression_ratio > 1:
            raise ValueError(f"max_compression_ratio: must be <= 1, got {self.max_compression_ratio}")

    def force(self, compression: np.ndarray, sensor: SensorSpec = WTS_0614_34A) -> np.ndarray:
        """Total normal force (N) of per-taxel compressions (..., rows, cols) mm -> (...)."""
        area = sensor.pitch_mm[0] * sensor.pitch_mm[1]  # mm^2 per taxel
        return 1e-3 * self.stiffness_kpa_per_mm * area * np.asarray(compression).sum(axis=(-2, -1))


@dataclass
class PressResult:
    """Result of ``press_pad`` for N touches.

    Attributes:
        compression: (N, rows, cols) mean foam compression per taxel, mm.
        centers: (N, 3) pad-surface centre after pressing, mm (world).
        rotations: (N, 3, 3) pad frame -> world (columns: pad x, y, z).
        table_hit: (N,) bool, the pad would have gone into the table.
        forces: (N,) total normal force of the foam, N (force control; NaN
            under indentation control).
    """

    compression: np.ndarray
    centers: np.ndarray
    rotations: np.ndarray
    table_hit: np.ndarray
    forces: np.ndarray | None = None


def pad_frames_from_normals(normals: np.ndarray, angles: np.ndarray) -> np.ndarray:
    """Pad rotations for outward surface normals and in-plane angles.

    Args:
        normals: (N, 3) outward surface normals (world), finite and non-zero
            (normalised here; unit normals are expected).
        angles: (N,) finite in-plane rotations of the pad about its normal,
            radians (one per normal, no broadcasting);
            angle 0 puts the pad's y axis (the 14-taxel rows direction) along the
            horizontal tangent ``z_world x n`` (or world y for a horizontal face).

    Returns:
        (N, 3, 3) rotations pad -> world; column 2 (pad z) is ``-normals``.

    Raises:
        ValueError: naming ``normals`` (shape, zero, NaN or infinite rows) or
            ``angles`` (shape, NaN or infinity).
    """
    n = np.asarray(normals, dtype=np.float64)
    if n.ndim != 2 or n.shape[1] != 3:
        raise ValueError(f"normals: expected shape (N, 3), got {n.shape}")
    angles = np.asarray(angles, dtype=np.float64)
    if angles.shape != (len(n),):
        raise ValueError(f"angles: expected shape ({len(n)},) (one per normal), got {angles.shape}")
    if not np.isfinite(angles).all():
        raise ValueError("angles: contains NaN or infinite values")
    nn = np.linalg.norm(n, axis=1, keepdims=True)
    if not np.all((nn > 1e-12) & (nn < np.inf)):  # NaN fails both
        bad = int(np.flatnonzero(~((nn[:, 0] > 1e-12) & (nn[:, 0] < np.inf)))[0])
        raise ValueError(f"normals: row {bad} is zero, NaN or infinite ({n[bad].tolist()}); expected unit normals")
    z = -n / nn
    up = np.array([0.0, 0.0, 1.0])
    t = np.cross(up, n)
    tn = np.linalg.norm(t, axis=1)
    flat = tn < 1e-6
    t[flat] = np.array([0.0, 1.0, 0.0])
    t /= np.linalg.norm(t, axis=1, keepdims=True)
    # make t orthogonal to z exactly
    t = t - (t * z).sum(1, keepdims=True) * z
    t /= np.linalg.norm(t, axis=1, keepdims=True)
    y0 = t
    x0 = np.cross(y0, z)
    ca, sa = np.cos(angles)[:, None], np.sin(angles)[:, None]
    x = ca * x0 + sa * y0
    y = -sa * x0 + ca * y0
    return np.stack([x, y, z], axis=2)


def press_pad(
    sdf: SDF,
    points: np.ndarray,
    normals: np.ndarray,
    angles: np.ndarray,
    depths: np.ndarray | None = None,
    sensor: SensorSpec = WTS_0614_34A,
    subsamples: int = 3,
    iterations: int = 12,
    rotations: np.ndarray | None = None,
    bounds: tuple[np.ndarray, np.ndarray] | None = None,
    forces: np.ndarray | None = None,
    foam: FoamPad = FoamPad(),
    force_iterations: int = 24,
) -> PressResult:
    """Press the pad on surface ``points`` along ``-normals`` to ``depths`` or ``forces``.

    Args:
        sdf: the object (world frame), (M, 3) mm -> (M,) mm.
        points: (N, 3) surface points, mm.
        normals: (N, 3) outward unit normals at the points.
        angles: (N,) in-plane pad rotation, radians (see ``pad_frames_from_normals``).
        depths: (N,) largest foam compression of the touch, mm (indentation
            control); give exactly one of ``depths`` and ``forces``.
        sensor: pad geometry (rows x cols taxels, pitch).
        subsamples: integration points per taxel side.
        iterations: rigid-pad corrections (the pad backs off where another part
            of the object protrudes deeper than ``depths``).
        rotations: optional (N, 3, 3) pad rotations overriding normals/angles.
        bounds: optional (lo, hi) bounding box of the solid in mm; pad points
            outside it are not evaluated (the SDF is positive there).
        forces: (N,) commanded normal force, N (force control with ``foam``):
            the pad goes in until the foam's reaction equals it, or until the
            foam bottoms out at ``foam.max_compression_mm``.
        foam: the compliant layer of force control.
        force_iterations: sphere-tracing steps of the foam columns (force control).

    Returns:
        PressResult.
    """
    p = np.asarray(points, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3:
        raise ValueError(f"points: expected shape (N, 3) mm, got {p.shape}")
    N = len(p)
    if (depths is None) == (forces is None):
        raise ValueError("depths, forces: give exactly one (indentation control or force control)")
    if forces is not None:
        f_target = np.broadcast_to(np.asarray(forces, dtype=np.float64), (N,))
        if np.any(~np.isfinite(f_target)) or np.any(f_target <= 0):
            raise ValueError("forces: the commanded force must be > 0 N")
        depths = np.full(N, _FIRST_CONTACT_MM)  # first contact; _settle_force pushes on
    d = np.broadcast_to(np.asarray(depths, dtype=np.float64), (N,))
    if np.any(d <= 0):
        raise ValueError("depths: indentation must be > 0 mm")
    R = (
        pad_frames_from_normals(normals, np.broadcast_to(np.asarray(angles, dtype=np.float64), (N,)))
        if rotations is None
        else np.asarray(rotations, dtype=np.float64)
    )
    s = int(subsamples)
    dx, dy = sensor.pitch_mm
    off = (np.arange(s) - (s - 1) / 2.0) / s
    tc = sensor.taxel_centers()  # (rows, cols, 2)
    gx = tc[:, :, 0][:, :, None, None] + off[None, None, None, :] * dx  # (rows, cols, 1, s)
    gy = tc[:, :, 1][:, :, None, None] + off[None, None, :, None] * dy  # (rows, cols, s, 1)
    gx, gy = np.broadcast_arrays(gx, gy)
    local = np.stack([gx, gy], axis=-1).reshape(-1, 2)  # (rows*cols*s*s, 2)
    rel = local[None, :, 0:1] * R[:, None, :, 0] + local[None, :, 1:2] * R[:, None, :, 1]  # (N, K, 3)
    z = R[:, :, 2]
    c = p + d[:, None] * z  # pad surface starts d into the object at the contact point
    box = None if bounds is None else (np.asarray(bounds[0], dtype=np.float64), np.asarray(bounds[1], dtype=np.float64))

    def depth_at(cc: np.ndarray, rr: np.ndarray) -> np.ndarray:
        q = (cc[:, None, :] + rr).reshape(-1, 3)
        out = np.zeros(len(q))
        if box is None:
            sel: Any = slice(None)
        else:  # the SDF is positive outside the bounding box: no compression there
            sel = _in_box(q, box[0], box[1])
        if np.any(sel):
            out[sel] = np.maximum(0.0, -sdf(q[sel]))
        return out.reshape(len(cc), -1)

    # rigid pad: find the back-off offset s along -z with max depth(s) = d. max depth
    # decreases with s; the measured excess is a lower bound of the remaining
    # back-off (slope <= 1 for thin features), so grow the step while the sign
    # stays and bisect once the root is bracketed.
    depth = depth_at(c, rel)
    c0 = c.copy()
    s_cur = np.zeros(N)
    lo_b = np.full(N, -np.inf)  # offsets known to press too deep (excess > 0)
    hi_b = np.full(N, np.inf)  # offsets known to press too little (excess < 0)
    grow = np.ones(N)
    active = np.arange(N)
    for _ in range(max(1, iterations)):
        excess = depth[active].max(axis=1) - d[active]
        move = np.abs(excess) >= 1e-3
        if not np.any(move):
            break
        active, excess = active[move], excess[move]
        sc = s_cur[active]
        pos = excess > 0
        lo_b[active[pos]] = np.maximum(lo_b[active[pos]], sc[pos])
        hi_b[active[~pos]] = np.minimum(hi_b[active[~pos]], sc[~pos])
        g = grow[active]
        new = sc + np.where(pos, excess * g, excess)  # push in by the deficit (exact on flat faces)
        lo_a, hi_a = lo_b[active], hi_b[active]
        bracketed = np.isfinite(lo_a) & np.isfinite(hi_a)
        new = np.where(bracketed & ((new <= lo_a) | (new >= hi_a)), 0.5 * (lo_a + hi_a), new)
        grow[active] = np.where(pos, g * 2.0, 1.0)
        s_cur[active] = new
        c[active] = c0[active] - new[:, None] * z[active]
        depth[active] = depth_at(c[active], rel[active])
    f_out = np.full(N, np.nan)
    if forces is not None:
        c, depth, f_out = _settle_force(sdf, box, c, rel, z, f_target, foam, sensor, s, force_iterations)
    q = c[:, None, :] + rel
    table_hit = q[:, :, 2].min(axis=1) < 0.0
    comp = depth.reshape(N, sensor.rows, sensor.cols, s * s).mean(axis=3)
    return PressResult(comp, c, R, table_hit, f_out)


def _in_box(q: np.ndarray, lo, hi) -> np.ndarray:
    """(M,) bool: lo <= q <= hi in every coordinate of q (M, 3) (columns: faster than all(axis=1))."""
    lo, hi = np.broadcast_to(lo, (3,)), np.broadcast_to(hi, (3,))
    return (
        (q[:, 0] >= lo[0])
        & (q[:, 0] <= hi[0])
        & (q[:, 1] >= lo[1])
        & (q[:, 1] <= hi[1])
        & (q[:, 2] >= lo[2])
        & (q[:, 2] <= hi[2])
    )


def _settle_force(sdf, box, c_first, rel, z, f_target, foam, sensor, s, iterations):
    """Push the pad in from first contact until the foam force equals ``f_target`` (or it bottoms out).

    Each foam column (one integration point of the pad) is compressed by
    ``max(0, u - gap)``, u the push-in along the pad z from the first-contact
    pose and ``gap`` the distance along z from the pad surface to the object
    there, found once by sphere tracing from 1 mm behind the pad (a Winkler
    foundation of columns). Force ``F(u) = k a sum(max(0, u - gap))`` and the
    largest compression ``u - min(gap)`` are monotone in u: bisection for
    ``F = f_target``, capped where the foam bottoms out (``c_max``); there the
    rest of the force is carried by the bottomed columns (their pressure
    rises, as on the rigid backing, and can saturate the taxels).
    Returns (centres (N, 3), point compressions (N, K), forces (N,)).
    """
    N, K = rel.shape[:2]
    area = sensor.pitch_mm[0] * sensor.pitch_mm[1] / (s * s)  # mm^2 per integration point
    k = 1e-3 * foam.stiffness_kpa_per_mm  # N / mm^3
    cmax = foam.max_compression_mm
    back, t_max = 1.0, 1.0 + cmax + 0.5
    q0 = (c_first - back * z)[:, None, :] + rel  # (N, K, 3), outside the solid
    zz = np.broadcast_to(z[:, None, :], q0.shape).reshape(-1, 3)
    q0 = q0.reshape(-1, 3)
    t = np.zeros(len(q0))
    live = np.arange(len(q0))
    if box is not None:  # columns outside the bounding box (seen along z) never meet the solid
        lo, hi = box
        a = q0[live]
        b = a + t_max * zz[live]
        inside = _in_box(np.maximum(a, b), lo, np.inf) & _in_box(np.minimum(a, b), -np.inf, hi)
        t[live[~inside]] = np.inf
        live = live[inside]
    for _ in range(max(1, iterations)):
        if len(live) == 0:
            break
        d = sdf(q0[live] + t[live, None] * zz[live])
        hit = d < 0.01
        t[live[~hit]] += d[~hit]
        far = t[live] > t_max
        t[live[far]] = np.inf
        live = live[~hit & ~far]
    gap = (t - back).reshape(N, K)
    gmin = gap.min(axis=1)
    u_cap = np.where(np.isfinite(gmin), gmin + cmax, 0.0)  # the foam bottoms out

    def force(u):
        return k * area * np.maximum(0.0, u[:, None] - gap).sum(axis=1)

    lo_u = np.where(np.isfinite(gmin), gmin, 0.0)
    hi_u = u_cap.copy()
    ok = force(hi_u) > f_target
    for _ in range(30):  # bisection where the target force comes before bottoming out
        mid = 0.5 * (lo_u + hi_u)
        over = force(mid) > f_target
        hi_u = np.where(ok & over, mid, hi_u)
        lo_u = np.where(ok & ~over, mid, lo_u)
        if np.all(~ok | (hi_u - lo_u < 1e-6)):
            break
    u = np.where(ok, hi_u, u_cap)
    comp = np.maximum(0.0, u[:, None] - gap)
    # bottomed out: the rest of the force goes through the bottomed columns onto the backing,
    # i.e. their pressure rises (expressed as the equivalent foam compression, as the gain expects)
    rest = np.where(ok | ~np.isfinite(gmin), 0.0, f_target - k * area * comp.sum(axis=1))
    bottom = comp >= cmax - 0.05
    nb = bottom.sum(axis=1)
    add = np.where((rest > 0) & (nb > 0), rest / (k * area * np.maximum(nb, 1)), 0.0)
    comp = comp + bottom * add[:, None]
    return c_first + u[:, None] * z, comp, k * area * comp.sum(axis=1)


_FIRST_CONTACT_MM = 0.05


#: largest |R^T R - I| entry and |det R - 1| that :func:`matrix_to_quaternion` accepts as a rotation
ROTATION_TOLERANCE = 1e-6


def matrix_to_quaternion(R: np.ndarray) -> np.ndarray:
    """Rotation matrices (N, 3, 3) -> unit quaternions (N, 4) as (w, x, y, z), w >= 0.

    Raises:
        ValueError: naming ``R``: not of shape (N, 3, 3), NaN or infinite
            entries, or a matrix that is no rotation (orthonormal with
            determinant +1 to :data:`ROTATION_TOLERANCE`; a reflection or a
            scaled matrix is refused).
    """
    R = np.asarray(R, dtype=np.float64)
    if R.ndim != 3 or R.shape[1:] != (3, 3):
        raise ValueError(f"R: expected shape (N, 3, 3) rotation matrices, got {R.shape}")
    if len(R):
        if not np.isfinite(R).all():
            raise ValueError("R: contains NaN or infinite values")
        off = np.abs(np.einsum("nki,nkj->nij", R, R) - np.eye(3)).max(axis=(1, 2))
        det = np.linalg.det(R)
        bad = (off > ROTATION_TOLERANCE) | (np.abs(det - 1.0) > ROTATION_TOLERANCE)
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            raise ValueError(
                f"R: matrix {i} is no rotation (max |R^T R - I| = {off[i]:.3g}, det = {det[i]:.6g}); "
                "expected orthonormal matrices with determinant +1"
            )
    m = R
    t = np.stack(
        [
            1 + m[:, 0, 0] + m[:, 1, 1] + m[:, 2, 2],
            1 + m[:, 0, 0] - m[:, 1, 1] - m[:, 2, 2],
            1 - m[:, 0, 0] + m[:, 1, 1] - m[:, 2, 2],
            1 - m[:, 0, 0] - m[:, 1, 1] + m[:, 2, 2],
        ],
        axis=1,
    )
    k = np.argmax(t, axis=1)
    q = np.zeros((len(R), 4))
    for i in range(4):
        sel = k == i
        if not np.any(sel):
            continue
        mm = m[sel]
        r = np.sqrt(np.maximum(t[sel, i], 1e-12))
        s = 0.5 / r
        if i == 0:
            q[sel] = np.stack(
                [
                    0.5 * r,
                    (mm[:, 2, 1] - mm[:, 1, 2]) * s,
                    (mm[:, 0, 2] - mm[:, 2, 0]) * s,
                    (mm[:, 1, 0] - mm[:, 0, 1]) * s,
                ],
                1,
            )
        elif i == 1:
            q[sel] = np.stack(
                [
                    (mm[:, 2, 1] - mm[:, 1, 2]) * s,
                    0.5 * r,
                    (mm[:, 0, 1] + mm[:, 1, 0]) * s,
                    (mm[:, 0, 2] + mm[:, 2, 0]) * s,
                ],
                1,
            )
        elif i == 2:
            q[sel] = np.stack(
                [
                    (mm[:, 0, 2] - mm[:, 2, 0]) * s,
                    (mm[:, 0, 1] + mm[:, 1, 0]) * s,
                    0.5 * r,
                    (mm[:, 1, 2] + mm[:, 2, 1]) * s,
                ],
                1,
            )
        else:
            q[sel] = np.stack(
                [
                    (mm[:, 1, 0] - mm[:, 0, 1]) * s,
                    (mm[:, 0, 2] + mm[:, 2, 0]) * s,
                    (mm[:, 1, 2] + mm[:, 2, 1]) * s,
                    0.5 * r,
                ],
                1,
            )
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    q[q[:, 0] < 0] *= -1
    return q
