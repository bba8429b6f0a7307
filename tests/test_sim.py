"""Tests of the simulated WTS 0614-34A + Phantom Omni rig (iclap_torch.sim) and its pictures."""

from __future__ import annotations

import json

import numpy as np
import pytest
from matplotlib.path import Path as MplPath
from scipy.spatial.transform import Rotation
from scipy.stats import spearmanr

from iclap_torch.cli import main as cli_main
from iclap_torch.data import WTS_0614_34A, load_dataset, save_dataset, segment_contacts
from iclap_torch.sim import (
    PAPER20_NAMES,
    ExplorationConfig,
    SensorModel,
    make_object,
    matrix_to_quaternion,
    paper20_objects,
    press_pad,
    quaternion_to_matrix,
    reachable_area,
    simulate_dataset,
    simulate_exploration,
)
from iclap_torch.sim.sdf import Box, CylinderZ, Sphere, polygon_sdf2d
from iclap_torch.sim.sensor_model import pad_frames_from_normals

SENSOR = WTS_0614_34A


@pytest.fixture(scope="session")
def paper20():
    return simulate_dataset("paper20", explorations=5, seed=0)


def _press_counts(sdf, point, normal, depth=1.2, angle=0.0, seed=0, model=SensorModel(noise_std=0.0)):
    res = press_pad(
        sdf,
        np.array([point], float),
        np.array([normal], float),
        np.array([angle]),
        np.array([depth]),
        SENSOR,
        subsamples=3,
    )
    idle = np.full(SENSOR.shape, 10.0)
    frames = model.to_counts(res.compression, idle, np.random.default_rng(seed), SENSOR)
    return frames[0].astype(float) - 10.0, res


def _moments(img, thr=50.0):
    """Eigenvalues (descending) and the principal axis of the above-threshold blob (rows, cols coords)."""
    r, c = np.nonzero(img > thr)
    w = img[r, c]
    pts = np.stack([r, c], 1).astype(float)
    mu = (w[:, None] * pts).sum(0) / w.sum()
    d = pts - mu
    cov = (w[:, None, None] * d[:, :, None] * d[:, None, :]).sum(0) / w.sum()
    ev, evec = np.linalg.eigh(cov)
    return ev[::-1], evec[:, ::-1]


# ----------------------------------------------------------------------------- objects and SDFs


def test_paper20_object_list_and_confusions():
    objs = paper20_objects()
    assert [o.name for o in objs] == PAPER20_NAMES
    assert len(objs) == 20
    assert PAPER20_NAMES[:14] == [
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
    ]
    by = {o.name: o for o in objs}
    # pliers: nearly the same size (within 3 %), but different jaws (SDF differs near the tip)
    s1, s2 = by["plier 1"].size, by["plier 2"].size
    assert np.all(np.abs(s1 - s2) / s1 < 0.03)
    tip = np.array([[50.0, 5.0, 8.0]])
    assert by["plier 1"].sdf(tip)[0] < 0 < by["plier 2"].sdf(tip)[0]
    # fixed wrenches: same thickness and handle cross-section, growing length
    lengths = [by[f"fixed wrench {k}"].size[0] for k in (1, 2, 3)]
    assert lengths[0] < lengths[1] < lengths[2]
    for k in (1, 2, 3):
        w = by[f"fixed wrench {k}"]
        probe = np.array([[0.0, y, 2.5] for y in np.linspace(-9, 9, 37)])
        inside = w.sdf(probe) < 0
        assert inside.sum() == 27  # the 14 mm wide handle (open interval, 0.5 mm probe step)
        assert w.sdf(np.array([[0.0, 0.0, 5.2]]))[0] > 0 > w.sdf(np.array([[0.0, 0.0, 4.4]]))[0]
    # everything lies on the table: solid at z slightly above 0 somewhere, nothing below
    rng = np.random.default_rng(0)
    for o in objs:
        x = o.lo + (o.hi - o.lo) * rng.random((4000, 3))
        below = x.copy()
        below[:, 2] = -0.5 - rng.random(4000) * 5
        assert np.all(o.sdf(below) > 0), o.name
        d = o.sdf(x)
        assert (d < 0).any(), o.name
        assert np.all(np.isfinite(d)), o.name
    assert make_object("Scissors_1").name == "scissors 1"
    with pytest.raises(ValueError, match="name"):
        make_object("teapot")


def test_polygon_sdf_against_references():
    rng = np.random.default_rng(1)
    poly = np.array([(0, 0), (40, 0), (40, 10), (15, 12), (20, 30), (0, 25)], float)
    q = rng.uniform(-10, 50, (1500, 2))
    d = polygon_sdf2d(q, poly)
    inside_ref = MplPath(poly).contains_points(q)
    far = np.abs(d) > 1e-6
    assert np.array_equal((d < 0)[far], inside_ref[far])
    # distance: brute force against densely sampled boundary
    t = np.linspace(0, 1, 800, endpoint=False)
    a, b = poly, np.roll(poly, -1, axis=0)
    boundary = (a[:, None] + t[None, :, None] * (b - a)[:, None]).reshape(-1, 2)
    ref = np.min(np.linalg.norm(q[:, None] - boundary[None], axis=2), axis=1)
    np.testing.assert_allclose(np.abs(d), ref, atol=0.03)


def test_reachable_area_of_box_matches_geometry():
    from iclap_torch.sim.objects import SimObject

    box = SimObject("box", Box((0, 0, 10), (30, 20, 10)), (-30, -20, 0), (30, 20, 20))
    expected = (60 * 40 + 2 * (60 * 20) + 2 * (40 * 20)) / 100.0  # top and sides, cm^2 (no underside)
    assert reachable_area(box, samples=200000) == pytest.approx(expected, rel=0.06)


def test_mesh_sdf_matches_analytic_box():
    from iclap_torch.sim.meshes import mesh_to_sdf_grid

    h = np.array([20.0, 12.0, 8.0])
    V = np.array([[sx * h[0], sy * h[1], sz * h[2] + 8.0] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)])
    # 12 outward triangles of the box (vertex index = 4*ix + 2*iy + iz)
    F = np.array(
        [
            [0, 1, 3],
            [0, 3, 2],
            [4, 6, 7],
            [4, 7, 5],
            [0, 4, 5],
            [0, 5, 1],
            [2, 3, 7],
            [2, 7, 6],
            [0, 2, 6],
            [0, 6, 4],
            [1, 5, 7],
            [1, 7, 3],
        ]
    )
    grid = mesh_to_sdf_grid(V, F, spacing_mm=1.0)
    ref = Box((0, 0, 8), h)
    rng = np.random.default_rng(2)
    p = rng.uniform([-24, -16, -3], [24, 16, 19], (4000, 3))
    r = ref(p)
    g = grid(p)
    assert np.mean(np.sign(g[np.abs(r) > 1.0]) == np.sign(r[np.abs(r) > 1.0])) == 1.0
    near = np.abs(r) < 1.5  # refined band: distance to the triangles
    err = np.abs(g[near] - r[near])
    assert np.mean(err) < 0.15 and np.max(err) < 1.0
    far = (np.abs(r) > 2.5) & (np.abs(r) < 4.0)  # voxel distance transform
    assert np.mean(np.abs(g[far] - r[far])) < 0.6


# ----------------------------------------------------------------------------- pad model: physical sanity


def test_flat_face_gives_broad_uniform_contact():
    box = Box((0, 0, 15), (60, 40, 15))
    img, res = _press_counts(box, (0, 0, 30), (0, 0, 1), depth=1.0)
    assert (img > 50).sum() == SENSOR.rows * SENSOR.cols  # the whole pad
    # known answer: uniform compression = depth, so interior taxels read gain * depth
    gain = SensorModel().gain_counts_per_mm
    np.testing.assert_allclose(img[3:-3, 2:-2], gain * 1.0, rtol=0.01)
    np.testing.assert_allclose(res.compression, 1.0, atol=1e-6)
    np.testing.assert_allclose(res.centers[0], (0, 0, 29.0), atol=1e-6)


def test_edge_gives_a_line():
    box = Box((0, 0, 15), (60, 40, 15))
    n = np.array([0.0, 1.0, 1.0]) / np.sqrt(2)
    img, res = _press_counts(box, (0, 40, 30), n, depth=1.5)
    ev, vec = _moments(img)
    assert (img > 50).sum() >= 12
    assert ev[0] / max(ev[1], 1e-9) > 10  # thin elongated blob
    # the edge (world x) runs along the pad's y axis = the rows direction with angle 0
    assert abs(vec[0, 0]) > 0.95
    assert abs(res.rotations[0][:, 1] @ np.array([1.0, 0, 0])) > 0.99


def test_thin_handle_gives_a_narrow_band_and_sphere_a_round_blob():
    # a 10 mm handle along world y, pressed from above: pad y (rows) runs along y for a flat face
    R = np.array([[1.0, 0, 0], [0, 0, 1], [0, -1, 0]])
    from iclap_torch.sim.sdf import Transformed

    handle = Transformed(CylinderZ((0, 0), 5.0, -60, 60), R, (0, 0, 5.0))
    img, _ = _press_counts(handle, (0, 0, 10), (0, 0, 1), depth=1.2)
    act = img > 50
    assert act.any(axis=1).sum() == SENSOR.rows  # along the whole pad
    # contact half-width sqrt(2 R d) = 3.5 mm, spread by the foam: the middle 4 columns, the outer ones idle
    assert not act[:, 0].any() and not act[:, 5].any()
    assert np.all(img[:, 2:4].mean(0) > 2 * img[:, [1, 4]].mean(0))
    ev, vec = _moments(img)
    assert ev[0] / ev[1] > 8 and abs(vec[0, 0]) > 0.95
    # a sphere of radius 30: compression d - r^2/(2R): a round blob at the centre
    img, _ = _press_counts(Sphere((0, 0, 0), 30.0), (0, 0, 30), (0, 0, 1), depth=1.5)
    ev, _ = _moments(img)
    assert ev[0] / ev[1] < 1.6
    assert 4 <= (img > 50).sum() <= 40
    assert np.unravel_index(np.argmax(img), img.shape)[0] in (6, 7)


def test_rigid_pad_backs_off_on_protrusions():
    # a pin 5 mm above a plate: touching the plate next to it, the pad rests on the pin
    from iclap_torch.sim.sdf import Union

    plate = Box((0, 0, 2), (60, 40, 2))
    pin = CylinderZ((0, 8.0), 2.0, 0, 9)
    img, res = _press_counts(Union(plate, pin), (0, -8, 4), (0, 0, 1), depth=1.0)
    assert 0.05 < res.compression.max() < 1.0  # the thin pin covers part of a taxel
    assert res.centers[0, 2] == pytest.approx(8.0, abs=0.05)
    assert (img > 50).sum() <= 8  # only the pin, not the plate


def test_quaternions_match_scipy_and_pad_frame():
    rng = np.random.default_rng(3)
    Rm = Rotation.random(50, random_state=4).as_matrix()
    q = matrix_to_quaternion(Rm)
    ref = Rotation.from_matrix(Rm).as_quat()  # x, y, z, w
    ref = np.concatenate([ref[:, 3:], ref[:, :3]], 1)
    ref[ref[:, 0] < 0] *= -1
    np.testing.assert_allclose(q, ref, atol=1e-9)
    np.testing.assert_allclose(quaternion_to_matrix(q), Rm, atol=1e-9)
    n = rng.standard_normal((20, 3))
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    R = pad_frames_from_normals(n, rng.uniform(0, 6.3, 20))
    np.testing.assert_allclose(R[:, :, 2], -n, atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(R), 1.0, atol=1e-12)
    np.testing.assert_allclose(np.einsum("nij,nik->njk", R, R), np.repeat(np.eye(3)[None], 20, 0), atol=1e-12)


# ----------------------------------------------------------------------------- datasets


def test_determinism_and_seed():
    a = simulate_dataset("paper20", explorations=1, seed=0, object_ids=[5, 12])
    b = simulate_dataset("paper20", explorations=1, seed=0, object_ids=[5, 12])
    c = simulate_dataset("paper20", explorations=1, seed=1, object_ids=[5, 12])
    for ea, eb in zip(a.explorations, b.explorations):
        np.testing.assert_array_equal(ea.frames, eb.frames)
        np.testing.assert_array_equal(ea.positions, eb.positions)
        np.testing.assert_array_equal(ea.orientations, eb.orientations)
        np.testing.assert_array_equal(ea.baseline, eb.baseline)
    assert [o.name for o in a.objects] == ["fixed wrench 1", "wooden cuboid 2"]
    ec = c.explorations[0]
    ea = a.explorations[0]
    assert len(ec) != len(ea) or not np.array_equal(ec.frames, ea.frames)
    assert not np.allclose(ec.positions[: min(len(ec), len(ea))], ea.positions[: min(len(ec), len(ea))])


def test_paper20_counts_values_and_contacts(paper20):
    ds = paper20
    assert [o.id for o in ds.objects] == list(range(1, 21))
    assert len(ds.explorations) == 100
    assert 7500 <= ds.num_readings <= 9500
    cfg = ExplorationConfig()
    per_obj = {oid: sum(len(e) for e in exps) for oid, exps in ds.by_object().items()}
    for _oid, exps in ds.by_object().items():
        assert [e.index for e in exps] == [0, 1, 2, 3, 4]
        for e in exps:
            assert cfg.min_readings <= len(e) <= cfg.max_readings
    # counts vary between explorations (except where the lower bound holds them)
    assert sum(len({len(e) for e in exps}) > 1 for exps in ds.by_object().values()) >= 15
    # larger reachable surface -> more readings
    areas = {o.id: reachable_area(paper20_objects()[o.id - 1]) for o in ds.objects}
    rho = spearmanr([areas[i] for i in per_obj], [per_obj[i] for i in per_obj]).correlation
    assert rho > 0.85
    assert per_obj[ds.object_id("fixed wrench 3")] > per_obj[ds.object_id("fixed wrench 1")]
    assert per_obj[ds.object_id("hammer")] > 3 * per_obj[ds.object_id("key")]
    for e in ds.explorations:
        assert e.frames.dtype == np.uint16 and e.frames.shape[1:] == (14, 6)
        assert e.frames.max() <= SENSOR.full_scale
        assert e.baseline is not None and e.baseline.dtype == np.uint16
        assert e.baseline.max() < 60  # idle load
        # every stored reading is a contact with the data package's definition
        np.testing.assert_array_equal(segment_contacts(e.frames, e.baseline, mode="all"), np.arange(len(e)))
        # timestamps on the 5 frames/s clock, increasing
        assert np.all(np.diff(e.timestamps) >= 0.4 - 1e-9)
        np.testing.assert_allclose(e.timestamps / 0.2, np.round(e.timestamps / 0.2), atol=1e-6)
        np.testing.assert_allclose(np.linalg.norm(e.orientations, axis=1), 1.0, atol=1e-9)
        # positions on the arm's 0.055 mm grid
        np.testing.assert_allclose(e.positions / 0.055, np.round(e.positions / 0.055), atol=1e-6)
    # contact force varies: the peak counts spread widely, and some touches saturate
    peaks = np.concatenate([e.baseline_corrected().max(axis=(1, 2)) for e in ds.explorations])
    assert np.percentile(peaks, 90) > 2 * np.percentile(peaks, 10)
    assert (peaks >= SENSOR.full_scale - 60).any()


def test_round_trip_through_the_format(paper20, tmp_path):
    small = paper20.filter(object_ids=[1, 14])
    save_dataset(small, tmp_path / "ds")
    back = load_dataset(tmp_path / "ds")
    assert [o.name for o in back.objects] == ["plier 1", "character E"]
    for a, b in zip(small.explorations, back.explorations):
        np.testing.assert_array_equal(a.frames, b.frames)
        np.testing.assert_array_equal(a.positions, b.positions)
        np.testing.assert_array_equal(a.orientations, b.orientations)
        np.testing.assert_array_equal(a.baseline, b.baseline)


def test_positions_near_the_surface_and_pose_jitter():
    obj = make_object("fixed wrench 2")
    cfg = ExplorationConfig()
    e0 = simulate_exploration(obj, 6, 0, seed=0, pose_jitter_mm=0.0, pose_jitter_deg=0.0)
    d = obj.sdf(e0.positions)
    # the pad centre is the pressed pad surface: inside the solid by at most the indentation, plus arm noise
    assert np.all(d > -(cfg.depth_range_mm[1] + 2.0)) and np.all(d < 5.0)  # a tilted pad rests on its end
    assert np.median(np.abs(d)) < 1.5
    # the pad normal (pad z) points into the object: opposite to the surface normal at the contact
    from iclap_torch.sim.sdf import sdf_normals

    z = quaternion_to_matrix(e0.orientations)[:, :, 2]
    n = sdf_normals(obj.sdf, e0.positions)
    assert np.median(np.einsum("ij,ij->i", z, n)) < -0.95
    # a large placement jitter moves the object: positions are no longer on the unmoved model
    e1 = simulate_exploration(obj, 6, 1, seed=0, pose_jitter_mm=25.0, pose_jitter_deg=30.0)
    d1 = obj.sdf(e1.positions)
    assert np.mean(np.abs(d) > 3.0) < 0.05 and np.mean(np.abs(d1) > 3.0) > 0.2
    # default jitter: a few mm / degrees, so most readings stay close
    e2 = simulate_exploration(obj, 6, 2, seed=0)
    assert np.mean(np.abs(obj.sdf(e2.positions)) < 6.0) > 0.5
    with pytest.raises(ValueError, match="pose_jitter_mm"):
        simulate_exploration(obj, 6, 0, pose_jitter_mm=-1.0)


def test_bad_arguments():
    with pytest.raises(ValueError, match="explorations"):
        simulate_dataset("paper20", explorations=0)
    with pytest.raises(ValueError, match="objects"):
        simulate_dataset("paper21")
    by_name = simulate_dataset(["wooden cuboid 2", "fixed wrench 1"], explorations=1, seed=0)
    assert [(o.id, o.name) for o in by_name.objects] == [(12, "wooden cuboid 2"), (5, "fixed wrench 1")]
    with pytest.raises(ValueError, match="name"):
        simulate_dataset(["teapot"], explorations=1)
    with pytest.raises(ValueError, match="object_ids"):
        simulate_dataset("paper20", explorations=1, object_ids=[21])
    with pytest.raises(ValueError, match="depths"):
        press_pad(Box((0, 0, 0), (1, 1, 1)), np.zeros((1, 3)), np.array([[0, 0, 1.0]]), np.zeros(1), np.zeros(1))


def test_random1000_small():
    pytest.importorskip("pybullet_data")
    from iclap_torch.sim.meshes import SKIPPED_MESHES, load_obj, random1000_dir

    V, _ = load_obj(random1000_dir() / "168" / "168.obj")
    assert 168 in SKIPPED_MESHES and not np.all(np.isfinite(V))
    ds = simulate_dataset("random1000", explorations=1, num_objects=3, seed=0)
    assert [o.name for o in ds.objects] == ["random_000", "random_001", "random_002"]
    from iclap_torch.sim.meshes import random1000_objects

    with pytest.raises(ValueError, match="num_objects"):
        random1000_objects(1000)  # only 999 usable meshes

    for o in random1000_objects(3):
        assert 60.0 - 1e-6 <= o.size.max() <= 150.0 + 1e-6
        assert o.lo[2] == pytest.approx(0.0) and o.size[2] <= o.size[1] <= o.size[0]
    for e in ds.explorations:
        assert len(e) >= ExplorationConfig().min_readings
        np.testing.assert_array_equal(segment_contacts(e.frames, e.baseline, mode="all"), np.arange(len(e)))


def test_pybullet_not_imported_by_core():
    import subprocess
    import sys

    code = "import sys, iclap_torch, iclap_torch.sim, iclap_torch.plotting; print('pybullet' in sys.modules or 'pybullet_data' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.strip()
    assert out == "False"


# ----------------------------------------------------------------------------- CLI and pictures


def test_cli_simulate_and_show(tmp_path, capsys):
    out = tmp_path / "sim"
    assert (
        cli_main(
            [
                "simulate",
                "--objects",
                "paper20",
                "--num-objects",
                "2",
                "--explorations",
                "1",
                "--out",
                str(out),
                "--seed",
                "0",
            ]
        )
        == 0
    )
    printed = capsys.readouterr().out
    assert "plier 2" in printed and "TactileDataset" in printed
    meta = json.loads((out / "dataset.json").read_text())
    assert meta["format"] == "iclap-tactile" and len(meta["explorations"]) == 2
    ds = load_dataset(out)
    assert ds.num_readings > 0
    # refuses to clobber without --overwrite
    assert cli_main(["simulate", "--num-objects", "1", "--explorations", "1", "--out", str(out)]) == 2
    assert cli_main(["simulate", "--num-objects", "1", "--explorations", "1", "--out", str(out), "--overwrite"]) == 0
    assert len(load_dataset(out).objects) == 1
    png = tmp_path / "fig1.png"
    assert cli_main(["show", str(out), "--object", "plier_1", "--out", str(png)]) == 0
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    png2 = tmp_path / "samples.png"
    assert cli_main(["show", str(out), "--samples", "--out", str(png2), "--per-object", "3"]) == 0
    assert png2.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert cli_main(["show", str(out), "--object", "teapot", "--out", str(png)]) == 2


def test_plot_functions_return_figures(paper20, tmp_path):
    from iclap_torch.plotting import plot_exploration, plot_tactile_samples

    fig = plot_exploration(paper20, "scissors 1", 2, max_readings=40, path=tmp_path / "a.png")
    ax = fig.axes[0]
    assert "scissors 1" in ax.get_title() and "40 of" in ax.get_title()
    assert (tmp_path / "a.png").stat().st_size > 10000
    fig = plot_exploration(paper20.explorations[0])
    assert fig.axes
    fig = plot_tactile_samples(paper20, per_object=2)
    assert len(fig.axes) == 7 * 2
    with pytest.raises(ValueError, match="object"):
        plot_exploration(paper20, "teapot")
    with pytest.raises(ValueError, match="exploration"):
        plot_exploration(paper20, "plug", 9)


def test_seeds_outside_32_bits_are_refused_not_aliased():
    """Generators are keyed with 32-bit words: 2**32 used to give the data of 0, -1 that of 2**32 - 1."""
    from iclap_torch.sim import ExplorationConfig, simulate_dataset

    cfg = ExplorationConfig(min_readings=3, max_readings=3)
    for bad in (-1, 2**32):
        with pytest.raises(ValueError, match=r"seed: expected a seed in 0\.\.2\*\*32 - 1"):
            simulate_dataset(["key"], explorations=1, seed=bad, config=cfg)
    a = simulate_dataset(["key"], explorations=1, seed=2**32 - 1, config=cfg)
    b = simulate_dataset(["key"], explorations=1, seed=0, config=cfg)
    assert not np.array_equal(a.explorations[0].positions, b.explorations[0].positions)
    with pytest.raises(ValueError, match=r"num_objects: must be in 1\.\.20 for paper20"):
        simulate_dataset("paper20", explorations=1, num_objects=21, config=cfg)


def test_cli_bad_arguments_name_the_flag_and_overwrite_keeps_the_old_dataset(tmp_path, capsys):
    out = tmp_path / "victim"
    base = ["simulate", "--num-objects", "1", "--explorations", "1", "--out", str(out)]
    assert cli_main(base) == 0
    before = (out / "dataset.json").read_bytes()
    capsys.readouterr()
    for extra, msg in [
        (["--explorations", "0"], "iclap simulate: --explorations: must be >= 1, got 0"),
        (["--seed", "-1"], "iclap simulate: --seed: expected a seed in 0..2**32 - 1"),
        (["--pose-jitter-mm", "nan"], "iclap simulate: --pose-jitter-mm:"),
        (["--num-objects", "21"], "iclap simulate: --num-objects: must be in 1..20 for paper20"),
        (["--full-scale", "1000"], "iclap simulate: --full-scale: needs --sensor"),
        (
            ["--sensor", "14x6@3.4", "--full-scale", "70000"],
            "iclap simulate: --sensor: sensor: full_scale must be 1..65535",
        ),
    ]:
        assert cli_main(base + ["--overwrite"] + extra) == 2, extra
        assert msg in capsys.readouterr().err, extra
        assert (out / "dataset.json").read_bytes() == before  # an --overwrite that fails deleted it before
    assert cli_main(base[:-1] + [str(tmp_path / "afile")]) == 0  # a fresh directory
    (tmp_path / "file").write_text("x")
    assert cli_main(base[:-1] + [str(tmp_path / "file")]) == 2
    assert "exists and is not a directory" in capsys.readouterr().err
    assert cli_main(base + ["--overwrite", "--seed", "1"]) == 0  # replaced, nothing left beside it
    assert (out / "dataset.json").read_bytes() != before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["afile", "file", "victim"]
    assert cli_main(["show", str(tmp_path / "nonexist"), "--object", "key"]) == 2
    assert "dataset.json: file is missing" in capsys.readouterr().err
    assert cli_main(["show", str(out), "--samples", "--per-object", "0", "--out", str(tmp_path / "s.png")]) == 2
    assert "iclap show: --per-object: expected 1..50" in capsys.readouterr().err
    assert (
        cli_main(["show", str(out), "--samples", "--sample-objects", "nosuch", "--out", str(tmp_path / "s.png")]) == 2
    )
    assert "iclap show: --sample-objects: no object named 'nosuch'" in capsys.readouterr().err
