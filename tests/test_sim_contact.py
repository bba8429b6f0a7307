"""The compliant, force-controlled pad (FoamPad) and the object detail of issue 12.

Known answers of a Winkler foundation (foam columns compressed by the local
penetration): a flat face at force F compresses uniformly by F / (k A); a
sphere of radius R at force F has F = pi R k d^2 (peak d, contact radius
sqrt(2 R d)); the foam bottoms out at FoamPad.max_compression_mm.
"""

from __future__ import annotations

import numpy as np
import pytest

from iclap_torch.data import WTS_0614_34A, SensorSpec
from iclap_torch.sim import ExplorationConfig, SensorModel, make_object, press_pad, simulate_dataset
from iclap_torch.sim.objects import plier_1, slab
from iclap_torch.sim.sdf import Box, Difference, FuncSDF, Intersection, Sphere
from iclap_torch.sim.sensor_model import FoamPad

SENSOR = WTS_0614_34A
FOAM = FoamPad()
K = 1e-3 * FOAM.stiffness_kpa_per_mm  # N / mm^3


def _press(sdf, point, normal=(0, 0, 1.0), force=6.0, angle=0.0, subsamples=4, sensor=SENSOR):
    return press_pad(
        sdf,
        np.array([point], float),
        np.array([normal], float),
        np.array([angle]),
        forces=np.array([force]),
        sensor=sensor,
        subsamples=subsamples,
        foam=FOAM,
    )


FINE = SensorSpec(
    name="fine 41x41", rows=41, cols=41, pitch_mm=(1.0, 1.0), full_scale=4095
)  # centre taxel at the pad centre


def test_flat_face_known_answer_and_bottoming_out():
    box = Box((0, 0, -10), (80, 80, 10))
    area = SENSOR.rows * SENSOR.cols * SENSOR.pitch_mm[0] * SENSOR.pitch_mm[1]
    for force in (2.0, 8.0, 30.0):
        res = _press(box, (0, 0, 0), force=force, subsamples=2)
        np.testing.assert_allclose(res.compression, force / (K * area), rtol=1e-3)
        np.testing.assert_allclose(res.forces, force, rtol=1e-3)
    # far beyond what the foam can take: it bottoms out, the rest goes through the backing
    hard = _press(box, (0, 0, 0), force=400.0, subsamples=2)
    assert hard.centers[0, 2] == pytest.approx(-FOAM.max_compression_mm, abs=1e-3)
    np.testing.assert_allclose(hard.forces, 400.0, rtol=1e-3)
    assert hard.compression.min() > FOAM.max_compression_mm


@pytest.mark.parametrize("R", [25.0, 60.0])
def test_sphere_known_answer_force_and_curvature(R):
    # a fine 1 mm array (the model takes any SensorSpec) with one point per taxel: values are foam columns
    sph = Sphere((0.0, 0.0, 0.0), R)
    peaks, areas = [], []
    for force in (1.0, 4.0):
        res = _press(sph, (0.0, 0.0, R), force=force, subsamples=1, sensor=FINE)
        d = res.compression[0, 20, 20]
        assert res.compression[0].max() == pytest.approx(d)
        # Winkler sphere: F = pi R k d^2 (paraboloid approximation, discrete 1 mm sum)
        np.testing.assert_allclose(d, np.sqrt(force / (np.pi * R * K)), rtol=0.05)
        # and the contact radius is sqrt(2 R d)
        n = (res.compression[0] > 0).sum()
        np.testing.assert_allclose(n, np.pi * 2 * R * d, rtol=0.1)
        peaks.append(d)
        areas.append(n)
    # more force: deeper and larger contact (both ~ sqrt(F): 2x for 4x the force)
    np.testing.assert_allclose(peaks[1] / peaks[0], 2.0, rtol=0.05)
    np.testing.assert_allclose(areas[1] / areas[0], 2.0, rtol=0.15)


def test_curvature_changes_the_image_at_one_force():
    flat_ish, sharp = Sphere((0, 0, -200.0), 200.0), Sphere((0, 0, -10.0), 10.0)
    a = _press(flat_ish, (0, 0, 0), force=6.0)
    b = _press(sharp, (0, 0, 0), force=6.0)
    np.testing.assert_allclose([a.forces[0], b.forces[0]], 6.0, rtol=1e-3)
    # the same force on a flatter surface: broader and shallower
    assert (a.compression > 0.01).sum() > 2 * (b.compression > 0.01).sum()
    assert b.compression.max() > 2 * a.compression.max()


def test_indentation_control_is_kept_and_arguments_checked():
    box = Box((0, 0, -10), (80, 80, 10))
    res = press_pad(box, np.zeros((1, 3)), np.array([[0, 0, 1.0]]), np.zeros(1), np.array([1.0]), subsamples=2)
    np.testing.assert_allclose(res.compression, 1.0, atol=1e-6)
    assert np.isnan(res.forces).all()
    with pytest.raises(ValueError, match="exactly one"):
        press_pad(box, np.zeros((1, 3)), np.array([[0, 0, 1.0]]), np.zeros(1), np.array([1.0]), forces=np.array([1.0]))
    with pytest.raises(ValueError, match="forces"):
        press_pad(box, np.zeros((1, 3)), np.array([[0, 0, 1.0]]), np.zeros(1), forces=np.array([0.0]))
    with pytest.raises(ValueError, match="stiffness"):
        FoamPad(stiffness_kpa_per_mm=0.0)
    with pytest.raises(ValueError, match="press"):
        ExplorationConfig(press="squeeze")
    assert ExplorationConfig(foam={"thickness_mm": 2.0}).foam.max_compression_mm == pytest.approx(1.6)


def test_pad_model_follows_the_sensor_spec():
    # the pad geometry comes from the SensorSpec: another array, same physics
    small = SensorSpec(name="test 8x4", rows=8, cols=4, pitch_mm=(2.0, 2.0), full_scale=4095)
    box = Box((0, 0, -10), (80, 80, 10))
    res = _press(box, (0, 0, 0), force=2.0, subsamples=2, sensor=small)
    assert res.compression.shape == (1, 8, 4)
    np.testing.assert_allclose(res.compression, 2.0 / (K * 8 * 4 * 4.0), rtol=1e-3)


def test_raised_letter_e_strokes_show_in_readings():
    E = make_object("character E")
    dome = Intersection(Sphere((0.0, 0.0, 0.0), 40.0), FuncSDF(lambda p: -p[:, 2]))

    def extent(sdf, z, force):  # (rows along the stroke, columns across it) in contact
        c = _press(sdf, (0.0, 0.0, z), angle=np.pi / 2, force=force, subsamples=3).compression[0] > 0.02
        return c.any(axis=1).sum(), c.any(axis=0).sum()

    # on the middle bar of the E (a stroke 8 mm wide along world x), the pad's rows along the stroke
    e_rows, e_cols = extent(E.sdf, 43.0 - 1e-6, 15.0)
    d_rows, d_cols = extent(dome, 40.0, 15.0)
    assert e_cols <= 4 < d_cols  # across the stroke the contact stops at its edges; the bare dome is wider
    assert e_rows >= 1.5 * e_cols  # a bar, not a round cap
    assert d_rows == pytest.approx(d_cols, abs=1)  # the bare dome: round


def test_plier_teeth_and_pipe_grip_show_in_readings():
    # the jaw's transverse serrations (3.5 mm pitch) modulate the reading along the jaw
    jaw = slab(
        [(6.0, -11.0), (48.0, -7.5), (56.0, -4.0), (58.0, 0.0), (56.0, 4.0), (48.0, 7.5), (6.0, 11.0)], 0.5, 12.5, r=1.0
    )
    grooves = [Box((22.0 + 3.5 * i, 0.0, 12.5), (0.7, 12.0, 1.0)) for i in range(9)]
    toothed = Difference(jaw, *grooves)
    point, angle = (36.0, 0.0, 12.5), np.pi / 2  # pad rows along the jaw (world x)
    a = _press(toothed, point, angle=angle, force=8.0, subsamples=4).compression[0]
    b = _press(jaw, point, angle=angle, force=8.0, subsamples=4).compression[0]
    diff = a - b
    # where the grooves are, the toothed jaw reads less; elsewhere more (same force on less area)
    rows_on = a[:, 2:4].mean(1)
    assert np.abs(diff).sum() > 0.1 * b.sum()
    assert rows_on.max() > 1.3 * rows_on[rows_on > 0.01].min()  # a modulation along the jaw
    # the pipe-grip opening between the closed jaws (plier 1, detail on) leaves a hole in the reading
    with_grip = _press(plier_1().sdf, (33.0, 0.0, 12.5), angle=angle, force=8.0, subsamples=4).compression[0]
    without = _press(plier_1(detail=False).sdf, (33.0, 0.0, 12.5), angle=angle, force=8.0, subsamples=4).compression[0]
    centre = (slice(6, 8), slice(2, 4))
    assert with_grip[centre].mean() < 0.5 * without[centre].mean()


def test_simulated_force_control_dataset():
    cfg = ExplorationConfig()
    assert cfg.press == "force"
    ds = simulate_dataset(["character E", "plier 1", "key"], explorations=1, seed=0)
    assert ds.meta["config"]["press"] == "force" and ds.meta["config"]["foam"]["thickness_mm"] == 3.0
    assert (
        ExplorationConfig(**{k: (tuple(v) if isinstance(v, list) else v) for k, v in ds.meta["config"].items()}) == cfg
    )
    rigid = simulate_dataset(
        ["character E", "plier 1", "key"], explorations=1, seed=0, config=ExplorationConfig(press="depth")
    )
    peaks = {
        m: np.concatenate([e.baseline_corrected().max(axis=(1, 2)) for e in d.explorations])
        for m, d in (("force", ds), ("depth", rigid))
    }
    # force control: a wider spread of peak counts than indentation control (thin parts press deep, broad ones faint)
    spread = {m: np.percentile(p, 90) / max(np.percentile(p, 10), 1.0) for m, p in peaks.items()}
    assert spread["force"] > spread["depth"]
    assert not np.array_equal(ds.explorations[0].frames[:5], rigid.explorations[0].frames[:5])
    assert SensorModel().gain_counts_per_mm > 0
