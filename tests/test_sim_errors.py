"""Tests of the positioning error model (iclap_torch.sim.errors) and its hooks in the simulator."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from iclap_torch.sim import NO_ERRORS, PositioningErrors, draw_calibration, measure_positions, simulate_dataset
from iclap_torch.sim.errors import measure_rotations, tilt_rotation
from iclap_torch.sim.objects import make_object
from iclap_torch.sim.simulator import ARM_RESOLUTION_MM, _placed


def _random_rotations(rng, n):
    q = rng.standard_normal((n, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    w, x, y, z = q.T
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
            np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
            np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
        ],
        1,
    )


def only(**kw) -> PositioningErrors:
    return dataclasses.replace(NO_ERRORS, **kw)


def test_zero_error_measures_the_true_positions_exactly():
    rng = np.random.default_rng(0)
    c = rng.normal(0, 50, (100, 3))
    R = _random_rotations(rng, 100)
    cal = draw_calibration(NO_ERRORS, seed=3)
    assert NO_ERRORS.measurement_free and not PositioningErrors().measurement_free
    np.testing.assert_array_equal(measure_positions(c, R, cal), c)
    np.testing.assert_array_equal(measure_rotations(R, cal), R)
    assert tilt_rotation(NO_ERRORS, 0, 1, 0) is None


def test_drawn_errors_have_the_configured_statistics():
    e = PositioningErrors(
        calibration_bias_mm=2.0,
        calibration_scale=0.01,
        tip_offset_mm=0.5,
        pad_orientation_deg=1.5,
        placement_tilt_deg=2.0,
    )
    cals = [draw_calibration(e, seed=s) for s in range(3000)]
    bias = np.stack([c.bias for c in cals])
    scale = np.stack([c.scale for c in cals])
    tip = np.stack([c.tip for c in cals])
    np.testing.assert_allclose(bias.std(0), 2.0, rtol=0.06)
    np.testing.assert_allclose(np.abs(bias.mean(0)), 0.0, atol=0.15)
    np.testing.assert_allclose(scale.std(0), 0.01, rtol=0.06)
    np.testing.assert_allclose(tip.std(0), 0.5, rtol=0.06)
    # mounting angle |N(0, sigma)|: mean sigma sqrt(2/pi); the matrices are rotations
    ang = np.array([np.arccos(np.clip((np.trace(c.mount) - 1) / 2, -1, 1)) for c in cals])
    assert np.rad2deg(ang).mean() == pytest.approx(1.5 * np.sqrt(2 / np.pi), rel=0.05)
    M = cals[0].mount
    np.testing.assert_allclose(M @ M.T, np.eye(3), atol=1e-12)
    # one calibration per session by default, another per exploration on request
    assert np.array_equal(draw_calibration(e, 7).bias, draw_calibration(e, 7).bias)
    per = dataclasses.replace(e, calibration_per="exploration")
    assert not np.array_equal(draw_calibration(per, 7, 1, 0).bias, draw_calibration(per, 7, 1, 1).bias)
    # tilt: N(0, sigma) about a horizontal axis
    tilts = [tilt_rotation(e, 0, oid, k) for oid in range(1, 41) for k in range(50)]
    ang = np.array([np.arccos(np.clip(T[2, 2], -1, 1)) for T in tilts])  # angle between z and tilted z
    assert np.sqrt(np.mean(np.rad2deg(ang) ** 2)) == pytest.approx(2.0, rel=0.06)
    for T in tilts[:20]:
        w, v = np.linalg.eig(T)
        axis = np.real(v[:, np.argmin(np.abs(w - 1))])
        assert abs(axis[2]) < 1e-9  # the rotation axis is horizontal


def test_measurement_error_terms_against_their_definitions():
    rng = np.random.default_rng(1)
    c = rng.normal(0, 40, (50, 3))
    R = _random_rotations(rng, 50)
    # bias: a constant shift
    cal = draw_calibration(only(calibration_bias_mm=2.0), 5)
    np.testing.assert_allclose(measure_positions(c, R, cal) - c, np.broadcast_to(cal.bias, c.shape))
    # scale about the workspace centre
    cal = draw_calibration(only(calibration_scale=0.02), 5)
    np.testing.assert_allclose(measure_positions(c, R, cal), cal.center + (1 + cal.scale) * (c - cal.center))
    # tip offset: constant in the pad frame, so its world error turns with the pad and keeps its length
    cal = draw_calibration(only(tip_offset_mm=1.0), 5)
    err = measure_positions(c, R, cal) - c
    np.testing.assert_allclose(np.linalg.norm(err, axis=1), np.linalg.norm(cal.tip))
    np.testing.assert_allclose(np.einsum("tji,tj->ti", R, err), np.broadcast_to(cal.tip, c.shape), atol=1e-12)
    # pad orientation: the reported orientation is off by the mounting rotation dR; the position by
    # R (dR - I) (0, 0, lever), at most 2 lever sin(angle / 2) long
    cal = draw_calibration(only(pad_orientation_deg=2.0, lever_mm=40.0), 5)
    angle = np.arccos(np.clip((np.trace(cal.mount) - 1) / 2, -1, 1))
    err = measure_positions(c, R, cal) - c
    expected = (cal.mount - np.eye(3)) @ np.array([0.0, 0.0, 40.0])
    np.testing.assert_allclose(np.einsum("tji,tj->ti", R, err), np.broadcast_to(expected, c.shape), atol=1e-12)
    assert 0 < np.linalg.norm(expected) <= 2 * 40.0 * np.sin(angle / 2) + 1e-12
    Rm = measure_rotations(R, cal)
    rel = np.einsum("tji,tjk->tik", R, Rm)
    np.testing.assert_allclose(rel, np.broadcast_to(cal.mount, rel.shape), atol=1e-12)
    with pytest.raises(ValueError, match="centers"):
        measure_positions(c[:, :2], R, cal)
    with pytest.raises(ValueError, match="rotations"):
        measure_positions(c, R[:3], cal)


def test_simulated_dataset_zero_error_is_unchanged_and_bias_shifts_every_position():
    kw = dict(explorations=2, seed=0, object_ids=[5, 12])
    base = simulate_dataset("paper20", errors=NO_ERRORS, **kw)
    again = simulate_dataset(
        "paper20",
        errors=dict(
            calibration_bias_mm=0.0,
            calibration_scale=0.0,
            tip_offset_mm=0.0,
            pad_orientation_deg=0.0,
            placement_tilt_deg=0.0,
        ),
        **kw,
    )
    biased = simulate_dataset("paper20", errors=only(calibration_bias_mm=3.0), **kw)
    bias = draw_calibration(only(calibration_bias_mm=3.0), 0).bias
    for a, b, c in zip(base.explorations, again.explorations, biased.explorations):
        np.testing.assert_array_equal(a.positions, b.positions)
        np.testing.assert_array_equal(a.frames, b.frames)
        np.testing.assert_array_equal(a.frames, c.frames)  # the error model has its own random stream
        np.testing.assert_array_equal(a.orientations, c.orientations)
        # the same constant shift everywhere, up to the arm's 0.055 mm resolution
        assert np.abs(c.positions - a.positions - bias).max() <= ARM_RESOLUTION_MM + 1e-9  # both rounded to it
    assert biased.meta["errors"]["calibration_bias_mm"] == 3.0
    assert base.meta["errors"]["placement_tilt_deg"] == 0.0
    assert (
        simulate_dataset("paper20", **kw).meta["errors"] == NO_ERRORS.to_dict()
    )  # library default: none (conf: realistic)


def test_placement_tilt_keeps_the_object_on_the_table():
    obj = make_object("wooden cuboid 1")
    rng = np.random.default_rng(0)
    T = tilt_rotation(only(placement_tilt_deg=5.0), 0, 11, 3)
    sdf, lo, hi, R, t = _placed(obj, rng, 0.0, 0.0, T)
    np.testing.assert_allclose(R, T)
    assert lo[2] == pytest.approx(obj.lo[2]) and hi[2] > obj.hi[2] - 1e-9
    # a point of the resting face is moved by the tilt
    p = np.array([[0.5 * (obj.lo[0] + obj.hi[0]), 0.5 * (obj.lo[1] + obj.hi[1]), obj.hi[2]]])
    assert abs(sdf(p @ R.T + t)[0]) < 1e-6


def test_bad_error_parameters():
    with pytest.raises(ValueError, match="calibration_bias_mm"):
        PositioningErrors(calibration_bias_mm=-1.0)
    with pytest.raises(ValueError, match="placement_tilt_deg"):
        PositioningErrors(placement_tilt_deg=float("nan"))
    with pytest.raises(ValueError, match="workspace_center_mm"):
        PositioningErrors(workspace_center_mm=(0.0, 1.0))
    with pytest.raises(ValueError, match="calibration_per"):
        PositioningErrors(calibration_per="hourly")
    with pytest.raises(ValueError, match="errors"):
        simulate_dataset("paper20", explorations=1, object_ids=[5], errors={"bias": 1.0})
    with pytest.raises(ValueError, match="errors"):
        simulate_dataset("paper20", explorations=1, object_ids=[5], errors=3)
