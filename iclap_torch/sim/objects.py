"""Parametric 3D models (mm) of the paper's 20 objects (Fig. 4 order).

Every object lies on a table (the plane z = 0, solid below), its footprint
roughly centred on the origin, and is described by a signed distance
function composed of primitives (see :mod:`iclap_torch.sim.sdf`).

The paper's deliberate confusions are kept:

* plier 1 and plier 2 share the same handles and pivot (same frame, nearly the
  same length) but have different jaws (flat serrated combination jaws vs.
  long tapered needle-nose jaws);
* fixed wrenches 1-3 share the same local shape (5 mm thick stadium handle of
  14 mm width, the same head profile with a 15 degree open jaw) but differ in
  length and head size.

Surface detail can be switched off for the simulator ablation
(docs/simulator.md): ``detail=False`` (the pliers) removes the issue-12
joint detail (lap-joint seam, domed rivet, pipe-grip opening);
``relief=False`` removes the fine surface relief that the real objects have
(grooves, slots and rings 0.5-2.5 mm deep or high, narrower than a few
taxels): the plier jaws' serrations, cutter slot and slit, the scissors'
blade-overlap line, the plug's grip rings, the screwdriver's flutes and the
key's groove. The shapes that make
an object what it is stay: the letter E, the point array's bumps, the key's
bitting, the wrench openings, holes and loops. Defaults: everything on.
"""

from __future__ import annotations

import functools
import inspect
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from .sdf import (
    SDF,
    Bounded,
    Box,
    Capsule,
    CylinderZ,
    Difference,
    Ellipsoid,
    Extrusion,
    FuncSDF,
    HalfSpaceZ,
    Intersection,
    Plane,
    Rounded,
    Sphere,
    Transformed,
    Union,
    box_sdf2d,
    polygon_sdf2d,
    polyline_sdf2d,
    rotation_z,
)

__all__ = ["SimObject", "PAPER20_NAMES", "PAPER20_BUILDERS", "paper20_objects", "make_object"]


@dataclass
class SimObject:
    """A simulated object.

    Attributes:
        name: human-readable name (e.g. ``"scissors 1"``).
        sdf: signed distance function, (N, 3) mm -> (N,) mm.
        lo, hi: (3,) axis-aligned bounds of the solid in mm (z from 0).
    """

    name: str
    sdf: SDF
    lo: Any  # (3,) mm: any array-like; a float64 np.ndarray after __post_init__
    hi: Any

    def __post_init__(self) -> None:
        self.lo = np.asarray(self.lo, dtype=np.float64)
        self.hi = np.asarray(self.hi, dtype=np.float64)

    @property
    def size(self) -> np.ndarray:
        """(3,) extents in mm."""
        return self.hi - self.lo


# ----------------------------------------------------------------------------- helpers


def slab(poly: ArrayLike, z0: float, z1: float, r: float = 0.0) -> SDF:
    """Extruded polygon (vertices (V, 2) mm) over z in [z0, z1], edges rounded by r."""
    v = np.asarray(poly, dtype=np.float64)
    s: SDF = Extrusion(lambda q: polygon_sdf2d(q, v) + r, z0 + r, z1 - r)
    s = Rounded(s, r) if r > 0 else s
    return Bounded(s, (*v.min(0), z0), (*v.max(0), z1))


def band(line: ArrayLike, half_width: float, z0: float, z1: float, r: float = 0.0) -> SDF:
    """Extruded thick polyline (round ends) over z in [z0, z1], edges rounded by r."""
    v = np.asarray(line, dtype=np.float64)
    s: SDF = Extrusion(lambda q: polyline_sdf2d(q, v, half_width - r), z0 + r, z1 - r)
    s = Rounded(s, r) if r > 0 else s
    return Bounded(s, (*(v.min(0) - half_width), z0), (*(v.max(0) + half_width), z1))


def ring(
    center: ArrayLike,
    r_out: float,
    r_in: float,
    z0: float,
    z1: float,
    r: float = 0.0,
    scale: tuple[float, float] = (1.0, 1.0),
) -> SDF:
    """Extruded annulus (possibly elliptical via ``scale``), edges rounded by r."""
    c = np.asarray(center, dtype=np.float64)
    sc = np.asarray(scale, dtype=np.float64)
    k = sc.min()

    def f(q):
        u = (q - c) / sc
        rr = np.linalg.norm(u, axis=1)
        return np.maximum(rr - r_out, r_in - rr) * k + r

    s: SDF = Extrusion(f, z0 + r, z1 - r)
    s = Rounded(s, r) if r > 0 else s
    e = r_out * sc
    return Bounded(s, (c[0] - e[0], c[1] - e[1], z0), (c[0] + e[0], c[1] + e[1], z1))


def rounded_box(lo: ArrayLike, hi: ArrayLike, r: float) -> SDF:
    lo_ = np.asarray(lo, dtype=np.float64)
    hi_ = np.asarray(hi, dtype=np.float64)
    return Rounded(Box((lo_ + hi_) / 2, (hi_ - lo_) / 2 - r), r)


def cylinder_x(x0: float, x1: float, r: float, y: float = 0.0, z: float | None = None) -> SDF:
    """Cylinder along x from x0 to x1, radius r, axis at (y, z) (z defaults to r: on the table)."""
    z = r if z is None else z
    base = CylinderZ((0.0, 0.0), r, x0, x1)  # axis along local z
    R = np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]])  # local z -> world x
    # local (x, y, z) -> world (z, y, -x); place axis at (y, z)
    return Transformed(base, R, (0.0, y, z))


def cylinder_y(y0: float, y1: float, r: float, x: float = 0.0, z: float | None = None) -> SDF:
    z = r if z is None else z
    base = CylinderZ((0.0, 0.0), r, y0, y1)
    R = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])  # local z -> world y
    return Transformed(base, R, (x, 0.0, z))


def _bounds(obj_sdf: SDF, lo, hi) -> tuple[np.ndarray, np.ndarray]:
    return np.asarray(lo, dtype=np.float64), np.asarray(hi, dtype=np.float64)


# ----------------------------------------------------------------------------- pliers


def _plier_frame(handle_len: float, detail: bool = True) -> SDF:
    """Handles and joint shared by both pliers (jaws point to +x).

    The joint is a lap joint: the two halves cross in a 13 mm thick boss whose
    top shows the parting line between the halves (a 0.8 mm seam at 35 deg)
    and the domed rivet head (4.2 mm base radius, 1.5 mm high). ``detail=False``
    gives the earlier flat boss with a cylindrical rivet (the ablation's
    "no surface detail").
    """
    a = [(-6.0, 6.0), (-30.0, 11.0), (-handle_len, 24.0)]
    b = [(x, -y) for x, y in a]
    grips = Union(band(a, 6.5, 0.0, 12.0, r=2.0), band(b, 6.5, 0.0, 12.0, r=2.0))
    if not detail:
        return Union(grips, CylinderZ((0.0, 0.0), 12.0, 0.0, 13.0), CylinderZ((0.0, 0.0), 4.0, 13.0, 14.5))
    boss = CylinderZ((0.0, 0.0), 12.0, 0.0, 13.0)
    t = np.deg2rad(35.0)
    seam = Transformed(Box((0.0, 0.0, 13.0), (13.0, 0.4, 0.8)), rotation_z(t), (0.0, 0.0, 0.0))
    rivet = Sphere((0.0, 0.0, 13.0 - 5.1), 6.6)  # the dome above the boss top
    return Union(grips, Difference(boss, seam), rivet)


def plier_1(detail: bool = True, relief: bool = True) -> SimObject:
    """Combination plier: broad flat jaws with transverse serrations and a side cutter.

    With ``detail`` (default) the closed jaws also leave the pipe-grip opening
    between them (an 11 x 6 mm oval through the jaws; its fine teeth, under
    the taxel pitch, are left out) and the joint of :func:`_plier_frame`.
    ``relief=False``: no serrations and no cutter slot (the ablation).
    """
    jaw = slab(
        [(6.0, -11.0), (48.0, -7.5), (56.0, -4.0), (58.0, 0.0), (56.0, 4.0), (48.0, 7.5), (6.0, 11.0)], 0.5, 12.5, r=1.0
    )
    grooves = [Box((22.0 + 3.5 * i, 0.0, 12.5), (0.7, 12.0, 1.0)) for i in range(9)]
    cutter = Box((16.0, 0.0, 6.5), (3.0, 12.0, 0.6))  # the cutting slot between the jaws
    cuts: list[SDF] = [*grooves, cutter] if relief else []
    if detail:
        grip = Extrusion(lambda q: (np.hypot((q[:, 0] - 33.0) / 5.5, q[:, 1] / 3.0) - 1.0) * 3.0, -1.0, 14.0)
        cuts.append(grip)
    s = Union(_plier_frame(120.0, detail), Difference(jaw, *cuts) if cuts else jaw)
    return SimObject("plier 1", s, (-127.0, -31.0, 0.0), (58.0, 31.0, 14.5))


def plier_2(detail: bool = True, relief: bool = True) -> SimObject:
    """Needle-nose plier: long thin jaws tapering in width and height, same frame as plier 1.

    ``relief=False``: the two jaws without the slit between them (the ablation).
    """
    jaw = slab(
        [(6.0, -9.0), (30.0, -5.0), (62.0, -1.8), (64.0, 0.0), (62.0, 1.8), (30.0, 5.0), (6.0, 9.0)], 0.5, 12.5, r=1.0
    )
    taper = Plane((0.11, 0.0, 1.0), 12.5 + 0.11 * 14.0)  # height falls off towards the tip
    slit = Box((40.0, 0.0, 6.5), (30.0, 0.5, 10.0))  # the gap between the two jaws
    jaws = Intersection(jaw, taper)
    s = Union(_plier_frame(116.0, detail), Difference(jaws, slit) if relief else jaws)
    return SimObject("plier 2", s, (-123.0, -31.0, 0.0), (64.0, 31.0, 14.5))


# ----------------------------------------------------------------------------- scissors


def scissors_1(relief: bool = True) -> SimObject:
    """Two round finger loops, shanks, pivot screw, 100 mm blades (``relief=False``: no overlap line)."""
    blades = slab([(6.0, -7.0), (60.0, -4.0), (98.0, -0.5), (100.0, 0.5), (60.0, 4.0), (6.0, 7.0)], 0.0, 4.0, r=0.8)
    edge_line = Box((55.0, 0.0, 4.0), (45.0, 0.35, 0.6))  # where the blades overlap
    loops = Union(ring((-48.0, 13.0), 15.0, 10.0, 0.0, 7.0, r=1.5), ring((-48.0, -13.0), 15.0, 10.0, 0.0, 7.0, r=1.5))
    shanks = Union(
        band([(0.0, 3.0), (-34.0, 11.0)], 4.0, 0.0, 6.0, r=1.5),
        band([(0.0, -3.0), (-34.0, -11.0)], 4.0, 0.0, 6.0, r=1.5),
    )
    screw = CylinderZ((0.0, 0.0), 4.5, 0.0, 6.0)
    s = Union(Difference(blades, edge_line) if relief else blades, loops, shanks, screw)
    return SimObject("scissors 1", s, (-63.0, -28.0, 0.0), (100.0, 28.0, 7.0))


def scissors_2(relief: bool = True) -> SimObject:
    """Longer blades, one small round loop and one large oval loop (``relief=False``: no overlap line)."""
    blades = slab([(6.0, -8.0), (80.0, -4.0), (128.0, -0.6), (130.0, 0.6), (80.0, 4.0), (6.0, 8.0)], 0.0, 4.5, r=0.8)
    edge_line = Box((70.0, 0.0, 4.5), (58.0, 0.35, 0.6))
    loops = Union(
        ring((-42.0, 12.0), 11.0, 7.0, 0.0, 7.5, r=1.5),
        ring((-58.0, -16.0), 16.0, 11.0, 0.0, 7.5, r=1.5, scale=(1.6, 1.0)),
    )
    shanks = Union(
        band([(0.0, 3.0), (-31.0, 10.0)], 4.0, 0.0, 6.5, r=1.5),
        band([(0.0, -3.0), (-36.0, -14.0)], 4.5, 0.0, 6.5, r=1.5),
    )
    screw = CylinderZ((0.0, 0.0), 5.0, 0.0, 6.5)
    s = Union(Difference(blades, edge_line) if relief else blades, loops, shanks, screw)
    return SimObject("scissors 2", s, (-85.0, -33.0, 0.0), (130.0, 24.0, 7.5))


# ----------------------------------------------------------------------------- wrenches


def _wrench_head(center_x: float, head_r: float, opening: float, outward: float, angle_deg: float) -> SDF:
    """Open-end head: a disc with a jaw slot opening towards ``outward`` (+1 / -1 along x)."""
    head = CylinderZ((0.0, 0.0), head_r, 0.0, 5.0)
    slot_len = head_r * 1.1
    slot = Union(
        Box((outward * slot_len / 2 + outward * head_r * 0.35, 0.0, 2.5), (slot_len / 2, opening / 2, 4.0)),
        CylinderZ((outward * head_r * 0.35, 0.0), opening / 2, -1.0, 6.0),
    )
    s = Rounded(Difference(Transformed(head, np.eye(3), (0, 0, 0)), slot), 0.0)
    return Transformed(s, rotation_z(np.deg2rad(angle_deg)), (center_x, 0.0, 0.0))


def fixed_wrench(k: int) -> SimObject:
    """Double open-end wrench number k (1, 2, 3): same cross-section and head profile, growing size.

    The "centre rib" (z 4.0-4.6 mm) lies inside the rounded 5 mm handle, so the
    handle top is plain: no relief to switch off (kept as it is, so that the
    simulated datasets stay the same).
    """
    length = {1: 110.0, 2: 150.0, 3: 190.0}[k]
    head_r = {1: 13.0, 2: 15.0, 3: 17.0}[k]
    opening = {1: 10.0, 2: 12.0, 3: 14.0}[k]
    hx = length / 2 - head_r
    handle = Rounded(Extrusion(lambda q: box_sdf2d(q, (hx, 6.0)), 1.0, 4.0), 1.0)  # 14 x 5 mm stadium-ish
    ridge = Extrusion(lambda q: box_sdf2d(q, (hx * 0.7, 2.0)), 4.0, 4.6)  # the pressed centre rib
    heads = Union(
        _wrench_head(hx, head_r, opening, +1.0, 15.0),
        _wrench_head(-hx, head_r * 0.9, opening * 0.85, -1.0, -15.0),
    )
    s = Union(handle, ridge, heads)
    return SimObject(f"fixed wrench {k}", s, (-length / 2 - 2, -head_r - 2, 0.0), (length / 2 + 2, head_r + 2, 5.0))


def adjustable_wrench() -> SimObject:
    """Tapered handle with a hole, body, fixed and movable jaws, knurled worm.

    The worm (radius 5 mm about z = 6 mm) lies inside the 12 mm body, so its
    knurl never shows: no relief to switch off (kept as it is, so that the
    simulated datasets stay the same).
    """
    handle = slab([(-100.0, -8.0), (-20.0, -11.0), (-20.0, 11.0), (-100.0, 8.0)], 0.0, 9.0, r=1.5)
    hole = CylinderZ((-92.0, 0.0), 5.0, -1.0, 10.0)
    body = slab([(-25.0, -14.0), (10.0, -20.0), (22.0, -10.0), (22.0, 14.0), (-25.0, 14.0)], 0.0, 12.0, r=1.5)
    fixed_jaw = slab([(10.0, 14.0), (34.0, 20.0), (42.0, 12.0), (22.0, 6.0)], 0.0, 12.0, r=1.0)
    movable_jaw = slab([(22.0, -10.0), (44.0, -14.0), (44.0, -4.0), (22.0, -2.0)], 0.5, 11.5, r=1.0)
    worm = cylinder_y(-14.0, -2.0, 5.0, x=6.0, z=6.0)
    knurl = [Box((6.0, -13.0 + 2.0 * i, 6.0), (6.0, 0.3, 6.0)) for i in range(6)]
    s = Union(Difference(handle, hole), body, fixed_jaw, movable_jaw, Difference(worm, *knurl))
    return SimObject("adjustable wrench", s, (-102.0, -22.0, 0.0), (46.0, 22.0, 12.0))


def allen_key() -> SimObject:
    """L-shaped hexagonal key (6 mm across flats) lying on a flat face."""
    a = 6.0 / np.sqrt(3.0)  # circumradius
    hexagon = np.array([(a * np.cos(t), a * np.sin(t)) for t in np.deg2rad(np.arange(0, 360, 60) + 30)])
    # hexagon in the (y, z) plane: flats at z = +-3 so it rests on a face
    hex_c = np.array([(p[1], p[0]) for p in hexagon])
    long_arm = Extrusion(lambda q: polygon_sdf2d(q, hex_c), -45.0, 45.0)  # along local z
    R_x = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])  # local (x, y, z) -> world (y, z, x)
    arm1 = Transformed(long_arm, R_x, (0.0, 0.0, 3.0))
    short_arm = Extrusion(lambda q: polygon_sdf2d(q, hex_c), 0.0, 26.0)
    R_y = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, 1.0, 0.0]])  # local (x, y, z) -> world (x, z, y)
    arm2 = Transformed(short_arm, R_y @ np.diag([1.0, 1.0, 1.0]), (-45.0 + 3.0, 0.0, 3.0))
    # local of arm2: local x -> world x, local y -> world z, local z -> world y; the hexagon's
    # first coordinate is along world x, second along z (flats at z = +-3)
    bend = Sphere((-42.0, 0.0, 3.0), 3.2)
    s = Union(arm1, arm2, bend)
    return SimObject("Allen key", s, (-46.0, -4.0, 0.0), (46.0, 27.0, 6.0))


def plug(relief: bool = True) -> SimObject:
    """Euro plug lying on its side: round body, two pins, strain relief and cable.

    ``relief=False``: no grip rings on the body (the ablation).
    """
    body = Rounded(cylinder_x(0.0, 40.0, 17.0, z=18.0), 1.0)
    grip_rings = [cylinder_x(6.0 + 6.0 * i, 8.0 + 6.0 * i, 19.0, z=18.0) for i in range(3)]
    face = cylinder_x(40.0, 44.0, 15.0, z=18.0)
    pins = Union(cylinder_x(44.0, 63.0, 2.4, y=9.5, z=18.0), cylinder_x(44.0, 63.0, 2.4, y=-9.5, z=18.0))
    strain = Capsule((-25.0, 0.0, 9.0), (0.0, 0.0, 14.0), 6.0)  # the strain relief
    cable = Capsule((-60.0, 0.0, 3.5), (-25.0, 0.0, 7.0), 3.5)
    rings = Intersection(Union(*grip_rings), Plane((0.0, 0.0, -1.0), 0.0))
    s = Union(body, rings, face, pins, strain, cable) if relief else Union(body, face, pins, strain, cable)
    return SimObject("plug", s, (-64.0, -20.0, 0.0), (63.0, 20.0, 37.0))


def wooden_cuboid(k: int) -> SimObject:
    if k == 1:
        lo, hi = (-60.0, -22.5, 0.0), (60.0, 22.5, 30.0)
    else:
        lo, hi = (-40.0, -30.0, 0.0), (40.0, 30.0, 20.0)
    s = rounded_box(lo, hi, 1.5)
    return SimObject(f"wooden cuboid {k}", s, lo, hi)


def point_array() -> SimObject:
    """3D-printed 8 x 8 array of hemispherical bumps (r 3 mm, pitch 10 mm) on a 90 x 90 x 5 mm flatbed."""
    plate = rounded_box((-45.0, -45.0, 0.0), (45.0, 45.0, 5.0), 1.0)
    pitch, n, r = 10.0, 8, 3.0
    c0 = np.array([-35.0, -35.0, 5.0])

    def bumps(p):
        q = p - c0
        idx = np.clip(np.round(q[:, :2] / pitch), 0, n - 1)
        loc = q.copy()
        loc[:, :2] -= idx * pitch
        return np.linalg.norm(loc, axis=1) - r

    s = Union(plate, FuncSDF(bumps))
    return SimObject("point array", s, (-45.0, -45.0, 0.0), (45.0, 45.0, 8.0))


def character_e() -> SimObject:
    """A raised letter E (40 x 48 mm, 3 mm relief) on a hemisphere of radius 40 mm."""
    R = 40.0
    dome = Intersection(Sphere((0.0, 0.0, 0.0), R), FuncSDF(lambda p: -p[:, 2]))

    def e2d(q):
        parts = [  # a 40 x 48 mm letter with 8-9 mm strokes
            box_sdf2d(q - np.array([-15.5, 0.0]), (4.5, 24.0)),
            box_sdf2d(q - np.array([2.5, 19.5]), (17.5, 4.5)),
            box_sdf2d(q - np.array([0.0, 0.0]), (15.0, 4.0)),
            box_sdf2d(q - np.array([2.5, -19.5]), (17.5, 4.5)),
        ]
        return np.minimum.reduce(parts)

    letter = Intersection(Extrusion(e2d, 0.0, R + 5.0), Sphere((0.0, 0.0, 0.0), R + 3.0))
    s = Union(dome, letter)
    return SimObject("character E", s, (-R, -R, 0.0), (R, R, R + 3.0))


def screwdriver(relief: bool = True) -> SimObject:
    """Fluted handle, ferrule, 6 mm shaft, flat tip (``relief=False``: a plain round handle)."""
    handle = Rounded(cylinder_x(-100.0, -2.0, 13.0, z=14.0), 1.0)
    flutes = [
        Capsule(
            (-90.0, 14.5 * np.cos(t), 14.0 + 14.5 * np.sin(t)), (-15.0, 14.5 * np.cos(t), 14.0 + 14.5 * np.sin(t)), 3.0
        )
        for t in np.deg2rad(np.arange(0, 360, 60) + 30)
    ]
    ferrule = cylinder_x(-2.0, 8.0, 7.0, z=14.0)
    shaft = cylinder_x(8.0, 92.0, 3.0, z=14.0)
    tip = Intersection(
        Box((96.0, 0.0, 14.0), (4.0, 3.0, 3.0)),
        Plane((0.3, 0.0, 1.0), 0.3 * 92.0 + 15.0),
        Plane((0.3, 0.0, -1.0), 0.3 * 92.0 - 13.0),
    )
    s = Union(Difference(handle, *flutes) if relief else handle, ferrule, shaft, tip)
    return SimObject("screwdriver", s, (-101.0, -15.0, 0.0), (100.0, 15.0, 28.0))


def spoon() -> SimObject:
    bowl_out = Intersection(Ellipsoid((0.0, 0.0, 12.0), (34.0, 21.0, 12.0)), HalfSpaceZ(12.0))
    bowl_in = Ellipsoid((0.0, 0.0, 13.5), (32.0, 19.5, 11.5))
    handle = Union(
        Capsule((30.0, 0.0, 10.5), (80.0, 0.0, 6.0), 2.5),
        Capsule((80.0, 0.0, 6.0), (140.0, 0.0, 2.5), 2.5),
        Intersection(Ellipsoid((135.0, 0.0, 2.5), (18.0, 8.0, 3.0)), FuncSDF(lambda p: -p[:, 2])),
    )
    s = Union(Difference(bowl_out, bowl_in), handle)
    return SimObject("spoon", s, (-34.0, -21.0, 0.0), (153.0, 21.0, 13.0))


def key(relief: bool = True) -> SimObject:
    """Flat key: head with a hole, blade with bitting and a groove (``relief=False``: no groove)."""
    head = ring((-18.0, 0.0), 15.0, 3.5, 0.0, 2.5, r=0.5)
    blade_pts = [(-4.0, -5.0), (10.0, -5.0)]
    x = 10.0
    for i in range(6):  # the bitting: saw teeth of varying depth
        depth = [1.5, 3.0, 2.0, 3.5, 1.0, 2.5][i]
        blade_pts += [(x + 3.0, -5.0 - depth), (x + 6.0, -5.0)]
        x += 6.0
    blade_pts += [(x + 4.0, -2.0), (x + 4.0, 5.0), (-4.0, 5.0)]
    blade = slab(blade_pts, 0.0, 2.5, r=0.4)
    groove = Box((25.0, 2.0, 2.5), (25.0, 0.8, 0.6))
    s = Union(head, Difference(blade, groove) if relief else blade)
    return SimObject("key", s, (-33.0, -15.0, 0.0), (x + 4.0, 15.0, 2.5))


def hammer() -> SimObject:
    handle = rounded_box((-120.0, -11.0, 2.0), (60.0, 11.0, 18.0), 5.0)
    head = rounded_box((55.0, -40.0, 0.0), (80.0, 30.0, 25.0), 2.0)
    face = cylinder_y(-52.0, -38.0, 12.0, x=67.5, z=12.5)
    claw = Difference(
        slab([(57.0, 28.0), (78.0, 28.0), (74.0, 70.0), (61.0, 70.0)], 5.0, 20.0, r=1.0),
        Box((67.5, 52.0, 12.5), (2.5, 20.0, 10.0)),
    )
    s = Union(handle, head, face, claw)
    return SimObject("hammer", s, (-120.0, -52.0, 0.0), (80.0, 70.0, 25.0))


def tape_measure() -> SimObject:
    case = rounded_box((-32.0, -32.0, 0.0), (32.0, 32.0, 36.0), 6.0)
    clip = rounded_box((-22.0, -8.0, 36.0), (18.0, 8.0, 38.5), 1.0)
    hook = Box((34.0, 0.0, 6.0), (1.0, 9.0, 4.0))
    button = rounded_box((10.0, -32.0 - 2.5, 14.0), (24.0, -30.0, 22.0), 1.0)
    s = Union(case, clip, hook, button)
    return SimObject("tape measure", s, (-32.0, -34.5, 0.0), (35.0, 32.0, 38.5))


def marker_pen() -> SimObject:
    barrel = Rounded(cylinder_x(-70.0, 20.0, 8.5, z=10.0), 0.5)
    cap = Rounded(cylinder_x(18.0, 68.0, 9.5, z=10.0), 0.5)
    clip = rounded_box((28.0, -2.5, 19.0), (64.0, 2.5, 21.0), 0.8)
    end = Sphere((68.0, 0.0, 10.0), 7.0)
    s = Union(barrel, cap, clip, end)
    return SimObject("marker pen", s, (-70.0, -10.0, 0.0), (75.0, 10.0, 21.0))


PAPER20_BUILDERS: list[Callable[..., SimObject]] = [
    plier_1,
    plier_2,
    scissors_1,
    scissors_2,
    functools.partial(fixed_wrench, 1),
    functools.partial(fixed_wrench, 2),
    functools.partial(fixed_wrench, 3),
    adjustable_wrench,
    allen_key,
    plug,
    functools.partial(wooden_cuboid, 1),
    functools.partial(wooden_cuboid, 2),
    point_array,
    character_e,
    screwdriver,
    spoon,
    key,
    hammer,
    tape_measure,
    marker_pen,
]

PAPER20_NAMES: list[str] = [
    "plier 1",
    "plier 2",
    "scissors 1",
    "scissors 2",
    "fixed wrench 1",
    "fixed wrench 2",
    "fixed wrench 3",
    "adjustable wrench",
    "Allen key",
    "plug",
    "wooden cuboid 1",
    "wooden cuboid 2",
    "point array",
    "character E",
    "screwdriver",
    "spoon",
    "key",
    "hammer",
    "tape measure",
    "marker pen",
]


def _build(builder: Callable[..., SimObject], detail: bool, relief: bool) -> SimObject:
    """Call a builder with the ``detail`` / ``relief`` switches it has (the others have no such detail)."""
    params = inspect.signature(builder).parameters
    kw = {k: bool(v) for k, v in (("detail", detail), ("relief", relief)) if k in params}
    return builder(**kw)


def paper20_objects(detail: bool = True, relief: bool = True) -> list[SimObject]:
    """The 20 objects, ids 1..20 in list order (the paper's Fig. 4 order).

    Args:
        detail: False: the pliers without the issue-12 joint detail (ablation).
        relief: False: every object without its fine surface relief (ablation; see the module doc).
    """
    return [_build(b, detail, relief) for b in PAPER20_BUILDERS]


def make_object(name: str, detail: bool = True, relief: bool = True) -> SimObject:
    """One paper20 object by name (case-insensitive; ``_`` and ``-`` may replace spaces).

    ``detail``, ``relief``: as in :func:`paper20_objects` (True or False).

    Raises:
        TypeError: ``name`` is no string, or ``detail`` / ``relief`` no bool.
        ValueError: ``name`` is no paper20 object.
    """
    if not isinstance(name, str):
        raise TypeError(f"name: expected a paper20 object name (str), got {type(name).__name__} {name!r}")
    for flag, v in (("detail", detail), ("relief", relief)):
        if not isinstance(v, (bool, np.bool_)):
            raise TypeError(f"{flag}: expected True or False, got {v!r}")
    key_ = name.strip().lower().replace("_", " ").replace("-", " ")
    for n, b in zip(PAPER20_NAMES, PAPER20_BUILDERS):
        if n.lower() == key_:
            return _build(b, detail, relief)
    raise ValueError(f"name: unknown paper20 object {name!r}; known: {PAPER20_NAMES}")
