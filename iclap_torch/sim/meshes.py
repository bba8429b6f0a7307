"""Mesh objects: pybullet's 1000 procedurally generated ``random_urdfs`` meshes.

``pybullet`` (the optional ``meshes`` extra) is only a source of mesh files
here and is imported lazily by :func:`random1000_dir`; nothing else in
iclap_torch imports it.

A mesh becomes a simulated object as follows: vertices are loaded from
``random_urdfs/NNN/NNN.obj`` (object 168 has NaN vertices and is skipped),
aligned with their principal axes (longest along x, shortest vertical: the
stable way to lay an object on a table), rescaled so the longest side is a
tool size in [``min_size_mm``, ``max_size_mm``] (drawn per mesh with a fixed
Generator, so the family is the same for every simulation seed), put on the
table (min z = 0) with the footprint centred. The SDF is voxelised on a
regular grid (``spacing_mm``): inside/outside by ray parity along z, signed
Euclidean distance transforms (scipy) on both sides, refined near the surface
(2 voxels) to the distance to a dense lattice of points on the triangles
(k-d tree), trilinear interpolation.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
from scipy.ndimage import distance_transform_edt, gaussian_filter
from scipy.spatial import cKDTree

from .objects import SimObject
from .sdf import GridSDF

__all__ = [
    "random1000_dir",
    "load_obj",
    "mesh_to_sdf_grid",
    "mesh_object",
    "random1000_objects",
    "random1000_specs",
    "LazyMeshObject",
    "SKIPPED_MESHES",
    "USABLE_MESHES",
]

SKIPPED_MESHES = (168,)  # NaN vertices in pybullet_data
USABLE_MESHES = 1000 - len(SKIPPED_MESHES)  # the objects of random1000


def random1000_dir() -> Path:
    """``pybullet_data/random_urdfs`` (needs the ``meshes`` extra: ``pip install pybullet``)."""
    try:
        import pybullet_data  # noqa: WPS433 - optional, lazy
    except ImportError as exc:  # pragma: no cover - depends on the environment
        raise ImportError(
            "objects='random1000' needs pybullet's data files: pip install 'iclap-torch[meshes]' (or pybullet)"
        ) from exc
    return Path(pybullet_data.getDataPath()) / "random_urdfs"


def load_obj(path: str | os.PathLike) -> tuple[np.ndarray, np.ndarray]:
    """Vertices (V, 3) float64 and triangles (F, 3) int64 (0-based) of a Wavefront OBJ.

    Polygons are fan-triangulated; texture/normal indices (``f a/b/c``) are ignored.
    """
    verts, faces = [], []
    with open(path, encoding="utf-8", errors="replace") as fh:
        for line in fh:
            if line.startswith("v "):
                verts.append([float(t) for t in line.split()[1:4]])
            elif line.startswith("f "):
                idx = [int(t.split("/")[0]) for t in line.split()[1:]]
                idx = [i - 1 if i > 0 else len(verts) + i for i in idx]
                for k in range(1, len(idx) - 1):
                    faces.append([idx[0], idx[k], idx[k + 1]])
    V = np.asarray(verts, dtype=np.float64).reshape(-1, 3)
    F = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
    if F.size and (F.min() < 0 or F.max() >= len(V)):
        raise ValueError(f"path: {path}: face index out of range")
    return V, F


def _inside_by_parity(V: np.ndarray, F: np.ndarray, gx: np.ndarray, gy: np.ndarray, gz: np.ndarray) -> np.ndarray:
    """Boolean (nx, ny, nz): grid nodes inside the closed mesh (odd crossings of a +z ray from below).

    For every non-vertical triangle and every (x, y) grid column in its xy bounding box, the
    barycentric coordinates of the column (l1, l2 and l3 = 1 - l1 - l2, float64) decide a hit; a
    hit at height z counts one crossing in the first node interval above it. Vectorised over the
    (triangle, column) pairs, about ``_PARITY_PAIRS`` at a time, with the expressions of a
    per-triangle loop evaluated element by element (the same float64 results); the counts are
    integers, so their order does not matter.
    """
    nx, ny, nz = len(gx), len(gy), len(gz)
    h = gx[1] - gx[0]
    tri = V[F]  # (F, 3, 3): triangles, corners a, b, c, coordinates
    lo, hi = tri.min(axis=1), tri.max(axis=1)  # (F, 3) xy bounding boxes (z unused)
    i0, i1 = np.searchsorted(gx, lo[:, 0]), np.searchsorted(gx, hi[:, 0], side="right")  # (F,) column ranges
    j0, j1 = np.searchsorted(gy, lo[:, 1]), np.searchsorted(gy, hi[:, 1], side="right")
    a, b, c = tri[:, 0], tri[:, 1], tri[:, 2]  # (F, 3) each
    d = (b[:, 1] - c[:, 1]) * (a[:, 0] - c[:, 0]) + (c[:, 0] - b[:, 0]) * (a[:, 1] - c[:, 1])  # (F,)
    # vertical triangles (parallel to the ray) and those between grid columns never count
    keep = np.flatnonzero((i0 < i1) & (j0 < j1) & ~(np.abs(d) < 1e-14))
    ni, nj = (i1 - i0)[keep], (j1 - j0)[keep]
    crossings = []  # per chunk: flat (i, j, k) index of each crossing, k its node interval in column (i, j)
    pairs = ni * nj  # (T,) columns per kept triangle
    ends = np.cumsum(pairs)
    start = 0
    while start < len(keep):  # chunks of about _PARITY_PAIRS (triangle, column) pairs
        stop = max(start + 1, int(np.searchsorted(ends, ends[start] - pairs[start] + _PARITY_PAIRS, side="right")))
        pt = pairs[start:stop]
        t = np.repeat(keep[start:stop], pt)  # (P,) triangle of each pair
        r = np.arange(pt.sum()) - np.repeat(np.cumsum(pt) - pt, pt)  # (P,) pair number within its triangle
        nj_t = np.repeat(nj[start:stop], pt)
        ii = i0[t] + r // nj_t  # (P,) column indices
        jj = j0[t] + r % nj_t
        X, Y = gx[ii], gy[jj]
        at, bt, ct = a[t], b[t], c[t]
        l1 = ((bt[:, 1] - ct[:, 1]) * (X - ct[:, 0]) + (ct[:, 0] - bt[:, 0]) * (Y - ct[:, 1])) / d[t]
        l2 = ((ct[:, 1] - at[:, 1]) * (X - ct[:, 0]) + (at[:, 0] - ct[:, 0]) * (Y - ct[:, 1])) / d[t]
        l3 = 1.0 - l1 - l2
        hit = np.flatnonzero((l1 >= 0) & (l2 >= 0) & (l3 > 0))
        z = l1[hit] * at[hit, 2] + l2[hit] * bt[hit, 2] + l3[hit] * ct[hit, 2]
        k = np.clip(np.ceil((z - gz[0]) / h).astype(np.int64), 0, nz)
        crossings.append((ii[hit] * ny + jj[hit]) * (nz + 1) + k)
        start = stop
    flat = np.concatenate(crossings) if crossings else np.zeros(0, dtype=np.int64)
    counts = np.bincount(flat, minlength=nx * ny * (nz + 1)).reshape(nx, ny, nz + 1)
    return (np.cumsum(counts, axis=2)[:, :, :nz] % 2) == 1


_PARITY_PAIRS = 1 << 16  # (triangle, grid column) pairs per chunk of _inside_by_parity


def mesh_to_sdf_grid(
    V: np.ndarray,
    F: np.ndarray,
    spacing_mm: float = 1.0,
    pad_mm: float = 4.0,
    smooth: float = 0.0,
    band_voxels: float = 2.0,
) -> GridSDF:
    """Voxelised signed distance of a closed triangle mesh (vertices in mm).

    Args:
        V: (V, 3) vertices, mm.  F: (F, 3) triangle vertex indices.
        spacing_mm: grid step.  pad_mm: margin around the mesh.
        smooth: Gaussian smoothing of the voxel distance field, in voxels (0: none).
        band_voxels: within this many voxels of the surface the distance is
            refined to the distance to a dense sampling of the triangles (0: off).

    Returns:
        GridSDF (negative inside).
    """
    if spacing_mm <= 0:
        raise ValueError(f"spacing_mm: must be > 0, got {spacing_mm}")
    lo = V.min(0) - pad_mm
    hi = V.max(0) + pad_mm
    # an irrational offset keeps rays away from vertices and edges
    off = 0.1234567 * spacing_mm
    gx = np.arange(lo[0] + off, hi[0], spacing_mm)
    gy = np.arange(lo[1] + off * 0.77, hi[1], spacing_mm)
    gz = np.arange(lo[2] + off * 0.55, hi[2], spacing_mm)
    inside = _inside_by_parity(V, F, gx, gy, gz)
    # sdf = where(inside, -(d_in - h / 2), d_out - h / 2), in place on the (nx, ny, nz) float64 transforms
    sdf = distance_transform_edt(~inside)  # d_out in voxels
    sdf *= spacing_mm
    sdf -= 0.5 * spacing_mm
    d_in = distance_transform_edt(inside)  # in voxels
    d_in *= spacing_mm
    d_in -= 0.5 * spacing_mm
    np.negative(d_in, out=d_in)
    np.copyto(sdf, d_in, where=inside)
    del d_in
    if smooth > 0:
        sdf = gaussian_filter(sdf, smooth, mode="nearest")
    if band_voxels > 0:
        # near the surface replace the voxel distance by the distance to a dense
        # sampling of the triangles (error about half the sample step)
        band = np.abs(sdf) < band_voxels * spacing_mm
        pts = _sample_triangles(V, F, step=0.5 * spacing_mm)
        if len(pts) and np.any(band):
            idx = np.nonzero(band)
            nodes = np.stack([gx[idx[0]], gy[idx[1]], gz[idx[2]]], axis=1)
            ub = band_voxels * spacing_mm + 1.0
            dist, _ = cKDTree(pts, balanced_tree=False, compact_nodes=False).query(
                nodes, distance_upper_bound=ub, workers=1
            )
            dist = np.where(np.isfinite(dist), dist, np.abs(sdf[band]))  # inf beyond the bound
            sdf[band] = np.where(inside[band], -dist, dist)
    return GridSDF(sdf.astype(np.float32), (gx[0], gy[0], gz[0]), spacing_mm)


def _sample_triangles(V: np.ndarray, F: np.ndarray, step: float) -> np.ndarray:
    """Points covering every triangle on a barycentric lattice of about ``step`` mm: (M, 3)."""
    tri = V[F]  # (F, 3, 3)
    edge = np.max(np.linalg.norm(tri - np.roll(tri, 1, axis=1), axis=2), axis=1)
    n = np.clip(np.ceil(edge / step).astype(np.int64), 1, 400)
    out = []
    for k in np.unique(n):
        sel = tri[n == k]
        i, j = np.meshgrid(np.arange(k + 1), np.arange(k + 1), indexing="ij")
        keep = i + j <= k
        a = (i[keep] / k)[None, :, None]
        b = (j[keep] / k)[None, :, None]
        out.append((sel[:, 0:1] + a * (sel[:, 1:2] - sel[:, 0:1]) + b * (sel[:, 2:3] - sel[:, 0:1])).reshape(-1, 3))
    return np.concatenate(out) if out else np.zeros((0, 3))


def mesh_object(
    name: str,
    V: np.ndarray,
    F: np.ndarray,
    longest_mm: float,
    spacing_mm: float = 1.0,
) -> SimObject:
    """A mesh laid on the table (principal axes, longest along x) scaled to ``longest_mm``."""
    if not np.all(np.isfinite(V)):
        raise ValueError(f"V: mesh {name!r} has NaN or infinite vertices")
    c = V.mean(0)
    X = V - c
    _, _, Wt = np.linalg.svd(X, full_matrices=False)
    R = Wt  # rows: principal directions, largest variance first
    if np.linalg.det(R) < 0:
        R[2] *= -1
    X = X @ R.T
    ext = X.max(0) - X.min(0)
    X = X * (longest_mm / ext.max())
    lo, hi = X.min(0), X.max(0)
    X = X - np.array([(lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, lo[2]])
    grid = mesh_to_sdf_grid(X, F, spacing_mm)
    return SimObject(name, grid, X.min(0), X.max(0))


def random1000_specs(
    num_objects: int | None = None,
    *,
    min_size_mm: float = 60.0,
    max_size_mm: float = 150.0,
    spacing_mm: float = 1.0,
    data_dir: str | os.PathLike | None = None,
) -> list[LazyMeshObject]:
    """The first ``num_objects`` usable meshes (default all 999) as lazily built objects.

    Each entry has a ``name`` (``random_NNN``) and ``build() -> SimObject``; the
    simulator builds one object at a time so that the voxel grids of all
    meshes never sit in memory together.
    """
    usable = USABLE_MESHES
    n = usable if num_objects is None else int(num_objects)
    if not 1 <= n <= usable:
        raise ValueError(f"num_objects: must be in 1..{usable} (mesh 168 is skipped), got {num_objects}")
    if not 0 < min_size_mm <= max_size_mm:
        raise ValueError(f"min_size_mm, max_size_mm: need 0 < min <= max, got {min_size_mm}, {max_size_mm}")
    root = Path(data_dir) if data_dir is not None else random1000_dir()
    ks = [k for k in range(1000) if k not in SKIPPED_MESHES][:n]
    return [
        LazyMeshObject(f"random_{k:03d}", root / f"{k:03d}" / f"{k:03d}.obj", k, min_size_mm, max_size_mm, spacing_mm)
        for k in ks
    ]


class LazyMeshObject:
    """A random_urdfs mesh object built on demand (``build()``)."""

    def __init__(
        self, name: str, path: Path, number: int, min_size_mm: float, max_size_mm: float, spacing_mm: float
    ) -> None:
        self.name = name
        self.path = Path(path)
        self.number = int(number)
        self.min_size_mm = float(min_size_mm)
        self.max_size_mm = float(max_size_mm)
        self.spacing_mm = float(spacing_mm)

    def build(self) -> SimObject:
        if not self.path.exists():
            raise FileNotFoundError(f"data_dir: missing mesh {self.path}")
        V, F = load_obj(self.path)
        if not np.all(np.isfinite(V)):
            raise ValueError(f"data_dir: mesh {self.path} has NaN or infinite vertices")
        V = V * 15.0  # URDF scale 0.015 m -> mm, before rescaling
        size = np.random.default_rng([self.number, 0x5EED]).uniform(self.min_size_mm, self.max_size_mm)
        return mesh_object(self.name, V, F, size, self.spacing_mm)


def random1000_objects(
    num_objects: int | None = None,
    seed: int = 0,
    *,
    min_size_mm: float = 60.0,
    max_size_mm: float = 150.0,
    spacing_mm: float = 1.0,
    data_dir: str | os.PathLike | None = None,
) -> list[SimObject]:
    """The first ``num_objects`` usable meshes of pybullet's random_urdfs, built now.

    Args:
        num_objects: how many (1..999, default all 999; mesh 168 is skipped).
        seed: unused for geometry (the family is fixed); kept for signature symmetry.
        min_size_mm, max_size_mm: range of the longest side (drawn per mesh with a fixed Generator).
        spacing_mm: SDF grid step.
        data_dir: folder with ``NNN/NNN.obj`` (default from pybullet_data).

    Returns:
        list of SimObject named ``random_NNN`` (NNN the mesh number). For many
        meshes prefer :func:`random1000_specs` (one grid in memory at a time).
    """
    specs = random1000_specs(
        num_objects, min_size_mm=min_size_mm, max_size_mm=max_size_mm, spacing_mm=spacing_mm, data_dir=data_dir
    )
    return [s.build() for s in specs]
