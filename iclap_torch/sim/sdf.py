"""Signed distance functions (SDFs) for the simulated objects.

Every shape is a callable ``sdf(points) -> distances``: ``points`` is a
(N, 3) float64 array in mm (world/object frame), the result (N,) float64 mm,
negative inside the solid, zero on its surface, positive outside. Shapes are
composed from primitives (boxes, rounded boxes, cylinders, capsules,
spheres, ellipsoids, extruded 2D polygons and thick polylines) with unions,
differences, intersections, rounding and rigid transforms; everything is
vectorised over points in numpy.

The compositions (min / max) give exact distances outside and a bound inside
for unions, the usual practice for SDF modelling; the simulator only needs
the zero level set, its normal and local depths of a few mm, where these
bounds are accurate.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np
from numpy.typing import ArrayLike

__all__ = [
    "SDF",
    "Box",
    "Sphere",
    "Ellipsoid",
    "CylinderZ",
    "Capsule",
    "Extrusion",
    "Union",
    "Difference",
    "Intersection",
    "Rounded",
    "Transformed",
    "HalfSpaceZ",
    "FuncSDF",
    "Bounded",
    "Plane",
    "GridSDF",
    "polygon_sdf2d",
    "polyline_sdf2d",
    "circle_sdf2d",
    "box_sdf2d",
    "rotation_z",
    "rotation_from_axis_angle",
    "sdf_normals",
]


def _rownorm(x: np.ndarray) -> np.ndarray:
    """Euclidean norm of each row of (N, D), faster than np.linalg.norm(axis=1)."""
    out = np.einsum("ij,ij->i", x, x)
    return np.sqrt(out, out=out)


def _points(p: ArrayLike) -> np.ndarray:
    p = np.asarray(p, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3:
        raise ValueError(f"points: expected shape (N, 3) in mm, got {p.shape}")
    return p


class SDF:
    """Base class: ``sdf(points (N, 3) mm) -> (N,) mm``; supports ``|``, ``-``, ``&``."""

    def eval(self, p: np.ndarray) -> np.ndarray:  # pragma: no cover - abstract
        raise NotImplementedError

    def __call__(self, points: ArrayLike) -> np.ndarray:
        return self.eval(_points(points))

    def __or__(self, other: SDF) -> SDF:
        return Union(self, other)

    def __sub__(self, other: SDF) -> SDF:
        return Difference(self, other)

    def __and__(self, other: SDF) -> SDF:
        return Intersection(self, other)

    def translate(self, t: Sequence[float]) -> SDF:
        return Transformed(self, np.eye(3), t)

    def rotate_z(self, deg: float, about: Sequence[float] = (0.0, 0.0, 0.0)) -> SDF:
        R = rotation_z(np.deg2rad(deg))
        a = np.asarray(about, dtype=np.float64)
        return Transformed(self, R, a - R @ a)

    def rounded(self, r: float) -> SDF:
        return Rounded(self, r)


# ----------------------------------------------------------------------------- 2D helpers


def box_sdf2d(q: np.ndarray, half: Sequence[float]) -> np.ndarray:
    """Exact 2D SDF of an axis-aligned rectangle centred at 0; q (N, 2), half (hx, hy) mm."""
    d = np.abs(q) - np.asarray(half, dtype=np.float64)
    out = _rownorm(np.maximum(d, 0.0))
    return out + np.minimum(np.maximum(d[:, 0], d[:, 1]), 0.0)


def circle_sdf2d(q: np.ndarray, center: Sequence[float], r: float) -> np.ndarray:
    """2D SDF of a disc; q (N, 2) mm."""
    return _rownorm(q - np.asarray(center, dtype=np.float64)) - r


def _segments_distance(q: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Distance from q (N, 2) to segments a->b (E, 2): (E, N) (segments first, so that the
    reductions over them run along the long axis)."""
    abx, aby = b[:, 0] - a[:, 0], b[:, 1] - a[:, 1]  # (E,)
    aqx = q[None, :, 0] - a[:, 0, None]  # (E, N)
    aqy = q[None, :, 1] - a[:, 1, None]
    denom = np.maximum(abx * abx + aby * aby, 1e-12)
    t = np.clip((aqx * abx[:, None] + aqy * aby[:, None]) / denom[:, None], 0.0, 1.0)
    dx = aqx - t * abx[:, None]
    dy = aqy - t * aby[:, None]
    return np.sqrt(dx * dx + dy * dy)


def polygon_sdf2d(q: np.ndarray, vertices: np.ndarray) -> np.ndarray:
    """Exact 2D SDF of a simple closed polygon (vertices (V, 2) mm, any winding); q (N, 2)."""
    v = np.asarray(vertices, dtype=np.float64)
    a = v
    b = np.roll(v, -1, axis=0)
    dist = _segments_distance(q, a, b).min(axis=0)
    # even-odd crossing rule
    qy = q[None, :, 1]
    qx = q[None, :, 0]
    ay, by = a[:, 1, None], b[:, 1, None]
    ax, bx = a[:, 0, None], b[:, 0, None]
    cond = (ay > qy) != (by > qy)
    with np.errstate(divide="ignore", invalid="ignore"):
        xint = ax + (qy - ay) * (bx - ax) / (by - ay)
    inside = (np.sum(cond & (qx < xint), axis=0) % 2) == 1
    return np.where(inside, -dist, dist)


def polyline_sdf2d(q: np.ndarray, vertices: np.ndarray, half_width: float) -> np.ndarray:
    """2D SDF of a thick open polyline (vertices (V, 2) mm) with half width mm (round caps)."""
    v = np.asarray(vertices, dtype=np.float64)
    return _segments_distance(q, v[:-1], v[1:]).min(axis=0) - half_width


# ----------------------------------------------------------------------------- 3D primitives


class Box(SDF):
    """Axis-aligned box with centre ``center`` and half extents ``half`` (mm)."""

    def __init__(self, center: ArrayLike, half: ArrayLike) -> None:
        self.c = np.asarray(center, dtype=np.float64)
        self.h = np.asarray(half, dtype=np.float64)

    def eval(self, p: np.ndarray) -> np.ndarray:
        d = p - self.c  # in place from here on: the same operations as |p - c| - h, fewer temporaries
        np.abs(d, out=d)
        d -= self.h
        inner = np.maximum(d[:, 0], d[:, 1])
        np.maximum(inner, d[:, 2], out=inner)
        np.minimum(inner, 0.0, out=inner)
        np.maximum(d, 0.0, out=d)
        out = _rownorm(d)
        out += inner
        return out


class Sphere(SDF):
    def __init__(self, center: ArrayLike, r: float) -> None:
        self.c = np.asarray(center, dtype=np.float64)
        self.r = float(r)

    def eval(self, p: np.ndarray) -> np.ndarray:
        return _rownorm(p - self.c) - self.r


class Ellipsoid(SDF):
    """Ellipsoid with semi-axes ``radii`` (approximate SDF, exact on the surface)."""

    def __init__(self, center: ArrayLike, radii: ArrayLike) -> None:
        self.c = np.asarray(center, dtype=np.float64)
        self.r = np.asarray(radii, dtype=np.float64)

    def eval(self, p: np.ndarray) -> np.ndarray:
        q = (p - self.c) / self.r
        k0 = np.linalg.norm(q, axis=1)
        k1 = np.linalg.norm(q / self.r, axis=1)
        return k0 * (k0 - 1.0) / np.maximum(k1, 1e-12)


class CylinderZ(SDF):
    """Cylinder with vertical axis through ``(cx, cy)``, radius r, z in [z0, z1] (mm)."""

    def __init__(self, center_xy: ArrayLike, r: float, z0: float, z1: float) -> None:
        self.c = np.asarray(center_xy, dtype=np.float64)
        self.r = float(r)
        self.zc = 0.5 * (z0 + z1)
        self.hz = 0.5 * (z1 - z0)

    def eval(self, p: np.ndarray) -> np.ndarray:
        dr = _rownorm(p[:, :2] - self.c) - self.r
        dz = np.abs(p[:, 2] - self.zc) - self.hz
        return np.minimum(np.maximum(dr, dz), 0.0) + np.hypot(np.maximum(dr, 0.0), np.maximum(dz, 0.0))


class Capsule(SDF):
    """Capsule (cylinder with hemispherical ends) from a to b, radius r (mm)."""

    def __init__(self, a: ArrayLike, b: ArrayLike, r: float) -> None:
        self.a = np.asarray(a, dtype=np.float64)
        self.b = np.asarray(b, dtype=np.float64)
        self.r = float(r)

    def eval(self, p: np.ndarray) -> np.ndarray:
        ab = self.b - self.a
        ap = p - self.a
        t = np.clip(ap @ ab / max(float(ab @ ab), 1e-12), 0.0, 1.0)
        return _rownorm(ap - t[:, None] * ab) - self.r


class Extrusion(SDF):
    """A 2D shape ``f2d(q (N, 2)) -> (N,)`` in the xy plane extruded over z in [z0, z1] (exact)."""

    def __init__(self, f2d: Callable[[np.ndarray], np.ndarray], z0: float, z1: float) -> None:
        self.f2d = f2d
        self.zc = 0.5 * (z0 + z1)
        self.hz = 0.5 * (z1 - z0)

    def eval(self, p: np.ndarray) -> np.ndarray:
        d2 = self.f2d(p[:, :2])
        dz = np.abs(p[:, 2] - self.zc) - self.hz
        return np.minimum(np.maximum(d2, dz), 0.0) + np.hypot(np.maximum(d2, 0.0), np.maximum(dz, 0.0))


class HalfSpaceZ(SDF):
    """Solid below the plane z = z0 (the table)."""

    def __init__(self, z0: float = 0.0) -> None:
        self.z0 = float(z0)

    def eval(self, p: np.ndarray) -> np.ndarray:
        return p[:, 2] - self.z0


# ----------------------------------------------------------------------------- combinators


class Union(SDF):
    def __init__(self, *parts: SDF) -> None:
        self.parts = parts

    def eval(self, p: np.ndarray) -> np.ndarray:
        out = self.parts[0].eval(p)
        for s in self.parts[1:]:
            out = np.minimum(out, s.eval(p))
        return out


class Intersection(SDF):
    def __init__(self, *parts: SDF) -> None:
        self.parts = parts

    def eval(self, p: np.ndarray) -> np.ndarray:
        out = self.parts[0].eval(p)
        for s in self.parts[1:]:
            out = np.maximum(out, s.eval(p))
        return out


class Difference(SDF):
    """``a`` minus all of ``b``."""

    def __init__(self, a: SDF, *b: SDF) -> None:
        self.a = a
        self.b = b

    def eval(self, p: np.ndarray) -> np.ndarray:
        out = self.a.eval(p)
        for s in self.b:
            out = np.maximum(out, -s.eval(p))
        return out


class Rounded(SDF):
    """Inflate ``base`` by r mm (rounds its edges)."""

    def __init__(self, base: SDF, r: float) -> None:
        self.base = base
        self.r = float(r)

    def eval(self, p: np.ndarray) -> np.ndarray:
        return self.base.eval(p) - self.r


class Transformed(SDF):
    """``base`` moved rigidly: world = R @ local + t (R (3, 3) rotation, t (3,) mm)."""

    def __init__(self, base: SDF, R: ArrayLike, t: ArrayLike) -> None:
        self.base = base
        self.R = np.asarray(R, dtype=np.float64)
        self.t = np.asarray(t, dtype=np.float64)

    def eval(self, p: np.ndarray) -> np.ndarray:
        return self.base.eval((p - self.t) @ self.R)


class GridSDF(SDF):
    """A sampled SDF on a regular grid (trilinear interpolation).

    Args:
        values: (nx, ny, nz) signed distances in mm at grid nodes (float32 or float64;
            stored C-contiguous).
        origin: (3,) position of node (0, 0, 0) in mm.
        spacing: grid step in mm.

    Outside the grid the distance to the grid box is added to the clamped
    node value (a conservative continuation).
    """

    def __init__(self, values: np.ndarray, origin: ArrayLike, spacing: float) -> None:
        self.values = np.ascontiguousarray(values)
        if self.values.dtype not in (np.float32, np.float64):
            self.values = self.values.astype(np.float64)
        self.origin = np.asarray(origin, dtype=np.float64)
        self.spacing = float(spacing)
        self.shape = np.asarray(self.values.shape)

    _CHUNK = 8192  # points per chunk of ``eval``: the (chunk,) temporaries stay in the CPU caches

    def eval(self, p: np.ndarray) -> np.ndarray:
        if len(p) <= self._CHUNK:
            return self._eval_chunk(p)
        out = np.empty(len(p))
        for start in range(0, len(p), self._CHUNK):
            out[start : start + self._CHUNK] = self._eval_chunk(p[start : start + self._CHUNK])
        return out

    def _eval_chunk(self, p: np.ndarray) -> np.ndarray:
        """``eval`` of (N, 3) points mm -> (N,) mm.

        The arithmetic of the textbook formula, operation for operation (the results are
        bit-identical to it), on contiguous (N,) arrays: per axis the grid coordinate
        g = (p - origin) / spacing, clamped into [0, n - 1 - 1e-9], its lower node
        i = floor(g) and the weights 1 - f (lower node) and f = g - i (upper node); then,
        for the corners in the order (0,0,0), (0,0,1), ..., (1,1,1),
        out += ((wx * wy) * wz) * value, starting from zeros; plus, where g was clamped,
        the distance to the grid box.
        """
        v = self.values.ravel()  # a view (C-contiguous): node (i, j, k) is v[(i * ny + j) * nz + k]
        n = [int(k) for k in self.shape]
        strides = (n[1] * n[2], n[2], 1)
        base = np.zeros(len(p), dtype=np.intp)  # flat index of the lower corner
        w = []  # per axis: (lower-node weight, upper-node weight), (N,) float64 each
        g, gc = [], []  # per axis: unclamped and clamped grid coordinates, (N,) float64 each
        for axis in range(3):
            c = p[:, axis] - self.origin[axis]
            c /= self.spacing
            cc = np.clip(c, 0.0, (n[axis] - 1) - 1e-9)
            g.append(c)
            gc.append(cc)
            lower = np.floor(cc)
            base += lower.astype(np.intp) * strides[axis]
            f = cc - lower
            w.append((1 - f, f))
        out = np.zeros(len(p))
        for dx in (0, 1):
            for dy in (0, 1):
                wxy = w[0][dx] * w[1][dy]
                for dz in (0, 1):
                    term = wxy * w[2][dz]
                    term *= v[dx * strides[0] + dy * strides[1] + dz :].take(base)  # the corner's values
                    out += term
        # plus the distance to the grid box: the norm of the (M, 3) rows g - gc, as the formula computes
        # it, where a coordinate was clamped; elsewhere it is 0.0, and adding it changes nothing (out,
        # summed from +0.0, is never -0.0)
        rows = np.flatnonzero((g[0] != gc[0]) | (g[1] != gc[1]) | (g[2] != gc[2]))
        if len(rows):
            diff = np.stack([g[a][rows] - gc[a][rows] for a in range(3)], axis=1)
            out[rows] += np.linalg.norm(diff, axis=1) * self.spacing
        return out


# ----------------------------------------------------------------------------- utilities


def rotation_z(theta: float) -> np.ndarray:
    """(3, 3) rotation about +z by theta radians."""
    c, s = np.cos(theta), np.sin(theta)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def rotation_from_axis_angle(axis: Sequence[float], theta: float) -> np.ndarray:
    """(3, 3) rotation about ``axis`` (any length) by theta radians (Rodrigues)."""
    k = np.asarray(axis, dtype=np.float64)
    k = k / np.linalg.norm(k)
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(theta) * K + (1 - np.cos(theta)) * K @ K


def sdf_normals(sdf: SDF, points: np.ndarray, eps: float = 0.05) -> np.ndarray:
    """Outward unit normals by central differences: points (N, 3) mm -> (N, 3)."""
    p = _points(points)
    n = len(p)
    offs = np.concatenate([np.eye(3) * eps, -np.eye(3) * eps])  # (6, 3)
    q = (p[None, :, :] + offs[:, None, :]).reshape(-1, 3)
    d = sdf(q).reshape(6, n)
    g = (d[:3] - d[3:]).T / (2 * eps)
    norm = np.linalg.norm(g, axis=1, keepdims=True)
    return g / np.maximum(norm, 1e-12)


class Bounded(SDF):
    """``base`` with a bounding box (lo, hi) mm: far outside it (beyond ``margin``)
    the box distance is returned instead of evaluating ``base``.

    The box distance is a lower bound of the true distance, so a union stays
    exact wherever its value is below ``margin``: near the surface and inside,
    the only places the simulator needs.
    """

    def __init__(self, base: SDF, lo: ArrayLike, hi: ArrayLike, margin: float = 3.0) -> None:
        self.base = base
        self.lo = np.asarray(lo, dtype=np.float64)
        self.hi = np.asarray(hi, dtype=np.float64)
        self.c = (self.lo + self.hi) / 2
        self.h = (self.hi - self.lo) / 2
        self.margin = float(margin)

    def eval(self, p: np.ndarray) -> np.ndarray:
        d = p - self.c
        np.abs(d, out=d)
        d -= self.h
        out = _rownorm(np.maximum(d, 0.0, out=d))
        near = out < self.margin
        if np.all(near):
            return self.base.eval(p)
        if np.any(near):
            out[near] = self.base.eval(p[near])
        return out


class FuncSDF(SDF):
    """Wrap a plain function ``f(points (N, 3)) -> (N,)`` as an SDF."""

    def __init__(self, f: Callable[[np.ndarray], np.ndarray]) -> None:
        self.f = f

    def eval(self, p: np.ndarray) -> np.ndarray:
        return self.f(p)


class Plane(SDF):
    """Half space ``n . p <= d`` (solid behind the plane); n is normalised."""

    def __init__(self, normal: ArrayLike, d: float) -> None:
        n = np.asarray(normal, dtype=np.float64)
        self.n = n / np.linalg.norm(n)
        self.d = float(d) / np.linalg.norm(n)

    def eval(self, p: np.ndarray) -> np.ndarray:
        return p @ self.n - self.d
