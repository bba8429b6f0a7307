"""Bit-for-bit tests of the fast SDF-grid code paths (GridSDF.eval, the mesh voxeliser) against the
textbook formulas they replace: a simulated dataset must not change by one bit."""

from __future__ import annotations

import numpy as np
import pytest

from iclap_torch.sim.meshes import _inside_by_parity, mesh_to_sdf_grid
from iclap_torch.sim.sdf import GridSDF


def _naive_grid_eval(values: np.ndarray, origin: np.ndarray, spacing: float, p: np.ndarray) -> np.ndarray:
    """Trilinear interpolation with 8 three-index fancy indexings (the original GridSDF.eval)."""
    shape = np.asarray(values.shape)
    g = (p - origin) / spacing
    gc = np.clip(g, 0.0, shape - 1 - 1e-9)
    outside = np.linalg.norm(g - gc, axis=1) * spacing
    i0 = np.floor(gc).astype(np.int64)
    f = gc - i0
    out = np.zeros(len(p))
    for dx in (0, 1):
        wx = f[:, 0] if dx else 1 - f[:, 0]
        for dy in (0, 1):
            wy = f[:, 1] if dy else 1 - f[:, 1]
            for dz in (0, 1):
                wz = f[:, 2] if dz else 1 - f[:, 2]
                out += wx * wy * wz * values[i0[:, 0] + dx, i0[:, 1] + dy, i0[:, 2] + dz]
    return out + outside


def _probe_points(rng: np.random.Generator, origin: np.ndarray, spacing: float, shape: tuple) -> np.ndarray:
    """(M, 3) mm: random points inside the grid, exactly on nodes, on its faces, just and far outside."""
    ext = (np.asarray(shape) - 1) * spacing
    inside = origin + rng.uniform(0, 1, (3000, 3)) * ext
    nodes = origin + rng.integers(0, np.asarray(shape), (500, 3)) * spacing
    faces = origin + rng.uniform(0, 1, (300, 3)) * ext
    faces[np.arange(300), rng.integers(0, 3, 300)] = origin[0] if rng.random() < 0.5 else origin[0] + ext[0]
    faces[:100, 0] = origin[0] + ext[0]  # on the upper x face (clamped to n - 1 - 1e-9)
    near = origin + rng.uniform(-0.05, 1.05, (1000, 3)) * ext
    far = origin + rng.uniform(-30, 30, (300, 3)) * ext
    corners = origin + np.array([[i, j, k] for i in (0, 1) for j in (0, 1) for k in (0, 1)]) * ext
    return np.concatenate([inside, nodes, faces, near, far, corners, corners + 1e-12, corners - 1e-12])


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
@pytest.mark.parametrize("spacing", [1.0, 0.7])
def test_grid_sdf_eval_is_bit_identical_to_the_naive_formula(dtype, spacing, monkeypatch):
    rng = np.random.default_rng(7)
    shape = (9, 13, 6)
    values = (rng.standard_normal(shape) * 5).astype(dtype)
    origin = np.array([-3.3, 1.25, 0.1])
    grid = GridSDF(values, origin, spacing)
    p = _probe_points(rng, origin, spacing, shape)
    got = grid(p)
    ref = _naive_grid_eval(values, origin, spacing, p)
    assert got.dtype == np.float64 and got.shape == (len(p),)
    np.testing.assert_array_equal(got, ref)
    assert np.array_equal(np.signbit(got), np.signbit(ref))
    for sub in (p[:1], p[-1:], p[-3:], p[:0]):  # single points (inside / outside) and no points
        np.testing.assert_array_equal(grid(sub), _naive_grid_eval(values, origin, spacing, sub))
    monkeypatch.setattr(GridSDF, "_CHUNK", 1000)  # several chunks, the last one short
    np.testing.assert_array_equal(grid(p), ref)


def test_grid_sdf_accepts_non_contiguous_values():
    rng = np.random.default_rng(3)
    big = rng.standard_normal((10, 12, 14)).astype(np.float32)
    values = big[::2, 1::2, ::-1]  # strided, negative stride
    origin = np.zeros(3)
    grid = GridSDF(values, origin, 1.0)
    p = _probe_points(rng, origin, 1.0, values.shape)
    np.testing.assert_array_equal(grid(p), _naive_grid_eval(values, origin, 1.0, p))


def _naive_inside_by_parity(V, F, gx, gy, gz):
    """The per-triangle loop of the original ``_inside_by_parity``."""
    nx, ny, nz = len(gx), len(gy), len(gz)
    h = gx[1] - gx[0]
    counts = np.zeros((nx, ny, nz + 1), dtype=np.int32)
    for a, b, c in V[F]:
        xmin, xmax = min(a[0], b[0], c[0]), max(a[0], b[0], c[0])
        ymin, ymax = min(a[1], b[1], c[1]), max(a[1], b[1], c[1])
        i0, i1 = np.searchsorted(gx, xmin), np.searchsorted(gx, xmax, side="right")
        j0, j1 = np.searchsorted(gy, ymin), np.searchsorted(gy, ymax, side="right")
        if i0 >= i1 or j0 >= j1:
            continue
        X, Y = np.meshgrid(gx[i0:i1], gy[j0:j1], indexing="ij")
        d = (b[1] - c[1]) * (a[0] - c[0]) + (c[0] - b[0]) * (a[1] - c[1])
        if abs(d) < 1e-14:
            continue
        l1 = ((b[1] - c[1]) * (X - c[0]) + (c[0] - b[0]) * (Y - c[1])) / d
        l2 = ((c[1] - a[1]) * (X - c[0]) + (a[0] - c[0]) * (Y - c[1])) / d
        l3 = 1.0 - l1 - l2
        hit = (l1 >= 0) & (l2 >= 0) & (l3 > 0)
        z = l1 * a[2] + l2 * b[2] + l3 * c[2]
        ii, jj = np.nonzero(hit)
        k = np.clip(np.ceil((z[ii, jj] - gz[0]) / h).astype(np.int64), 0, nz)
        np.add.at(counts, (ii + i0, jj + j0, k), 1)
    return (np.cumsum(counts, axis=2)[:, :, :nz] % 2) == 1


def _random_closed_mesh(rng: np.random.Generator, n: int = 300):
    """A closed, star-shaped random triangle mesh around the origin: (V, 3) mm, (F, 3) (convex hull of a
    noisy sphere, radii 15..25 mm, stretched), plus a vertical triangle and a degenerate one."""
    from scipy.spatial import ConvexHull

    u = rng.standard_normal((n, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    V = u * rng.uniform(15, 25, (n, 1)) * np.array([1.6, 1.0, 0.7])
    F = ConvexHull(V).simplices
    extra = np.array([[0, 0, 0], [0, 0, 10.0], [5.0, 0, 5.0]])  # a vertical triangle (parallel to the rays)
    V = np.concatenate([V, extra])
    F = np.concatenate([F, [[n, n + 1, n + 2], [0, 0, 1]]])  # ... and a degenerate one
    return V, F


def test_inside_by_parity_is_identical_to_the_per_triangle_loop(monkeypatch):
    import iclap_torch.sim.meshes as meshes

    rng = np.random.default_rng(5)
    V, F = _random_closed_mesh(rng)
    for spacing in (1.0, 0.37):
        gx = np.arange(V[:, 0].min() - 4 + 0.12, V[:, 0].max() + 4, spacing)
        gy = np.arange(V[:, 1].min() - 4 + 0.09, V[:, 1].max() + 4, spacing)
        gz = np.arange(V[:, 2].min() - 4 + 0.07, V[:, 2].max() + 4, spacing)
        ref = _naive_inside_by_parity(V, F, gx, gy, gz)
        assert 0.1 < ref.mean() < 0.9
        np.testing.assert_array_equal(_inside_by_parity(V, F, gx, gy, gz), ref)
        monkeypatch.setattr(meshes, "_PARITY_PAIRS", 7)  # many small chunks
        np.testing.assert_array_equal(_inside_by_parity(V, F, gx, gy, gz), ref)
        monkeypatch.undo()
    # no triangle reaches a grid column
    gx = gy = gz = np.arange(100.0, 110.0, 1.0)
    assert not _inside_by_parity(V, F, gx, gy, gz).any()


def test_mesh_to_sdf_grid_is_identical_to_the_textbook_steps():
    """The in-place signed distance (fewer whole-grid temporaries) equals the original expressions."""
    from scipy.ndimage import distance_transform_edt
    from scipy.spatial import cKDTree

    from iclap_torch.sim.meshes import _sample_triangles

    V, F = _random_closed_mesh(np.random.default_rng(11))
    h, pad, band_voxels = 1.0, 4.0, 2.0
    lo, hi = V.min(0) - pad, V.max(0) + pad
    off = 0.1234567 * h
    gx, gy, gz = (np.arange(lo[a] + off * s, hi[a], h) for a, s in enumerate((1.0, 0.77, 0.55)))
    inside = _naive_inside_by_parity(V, F, gx, gy, gz)
    d_out = distance_transform_edt(~inside) * h
    d_in = distance_transform_edt(inside) * h
    sdf = np.where(inside, -(d_in - 0.5 * h), d_out - 0.5 * h)
    band = np.abs(sdf) < band_voxels * h
    idx = np.nonzero(band)
    nodes = np.stack([gx[idx[0]], gy[idx[1]], gz[idx[2]]], axis=1)
    pts = _sample_triangles(V, F, step=0.5 * h)
    dist, _ = cKDTree(pts).query(nodes, distance_upper_bound=band_voxels * h + 1.0)
    dist = np.where(np.isfinite(dist), dist, np.abs(sdf[band]))
    sdf[band] = np.where(inside[band], -dist, dist)
    grid = mesh_to_sdf_grid(V, F, spacing_mm=h, pad_mm=pad, band_voxels=band_voxels)
    assert grid.values.dtype == np.float32
    np.testing.assert_array_equal(grid.values, sdf.astype(np.float32))
    np.testing.assert_array_equal(grid.origin, [gx[0], gy[0], gz[0]])
