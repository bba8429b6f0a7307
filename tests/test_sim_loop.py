"""The simulator in the loop (iclap_torch.sim.loop): a loop touch is the simulated reading."""

import numpy as np
import pytest

from iclap_torch.sim import ExplorationConfig, SensorModel, make_object, simulate_dataset, simulate_exploration
from iclap_torch.sim.loop import place_dataset_object, place_object, touch, touches_to_exploration


def _press_of(contacts, i):
    """The commanded press of contact i: its force under force control, else its indentation."""
    if contacts.forces is not None:
        return {"force_n": float(contacts.forces[i])}
    return {"depth_mm": float(contacts.depths[i])}


NOISE_FREE = dict(
    config=ExplorationConfig(position_noise_mm=0.0, orientation_noise_deg=0.0),
    sensor_model=SensorModel(noise_std=0.0),
)


def test_loop_touch_is_the_simulated_reading_for_the_same_contact():
    obj = make_object("wooden cuboid 1")
    exp, contacts = simulate_exploration(obj, 3, 1, seed=5, num_readings=12, return_contacts=True, **NOISE_FREE)
    assert len(contacts) == len(exp) == 12
    placed = place_object(obj, 3, 1, seed=5, num_readings=12, **NOISE_FREE)
    np.testing.assert_array_equal(placed.baseline, exp.baseline)
    for i in range(len(exp)):
        r = touch(placed, contacts.points[i], contacts.pad_normals[i], contacts.angles[i], **_press_of(contacts, i))
        assert r.contact and r.reason == "contact"
        np.testing.assert_array_equal(r.frame, exp.frames[i])
        np.testing.assert_array_equal(r.position, exp.positions[i])
        np.testing.assert_allclose(r.orientation, exp.orientations[i], rtol=0, atol=1e-12)  # batched float rounding


def test_place_dataset_object_reproduces_the_dataset_placement_and_noisy_touches_stay_close():
    ds = simulate_dataset("paper20", explorations=2, seed=1, object_ids=[11])
    exp = ds.explorations[1]
    placed = place_dataset_object(11, 1, seed=1)
    np.testing.assert_array_equal(placed.baseline, exp.baseline)  # same idle load, same draws
    _, contacts = simulate_exploration(
        placed.obj, 11, 1, seed=1, num_readings=6, idle=placed.idle, return_contacts=True
    )
    rng = np.random.default_rng(0)
    for i in range(len(contacts)):
        r = touch(
            placed, contacts.points[i], contacts.pad_normals[i], contacts.angles[i], rng=rng, **_press_of(contacts, i)
        )
        assert r.contact
        assert np.linalg.norm(r.position - r.center) < 2.5  # arm noise 0.3 mm per axis
        assert (r.frame.astype(float) - placed.baseline).max() > placed.sensor_model.contact_threshold


def test_touch_off_the_object_gives_no_contact_and_errors_name_arguments():
    placed = place_object(make_object("wooden cuboid 1"), 1, 0, seed=0)
    top = placed.hi.copy()
    top[:2] = 0.5 * (placed.lo[:2] + placed.hi[:2])
    r = touch(placed, top, [0, 0, 1])
    assert r.contact and r.frame.shape == (14, 6)
    miss = touch(placed, top + np.array([0.0, 0.0, 20.0]), [0, 0, 1])  # 20 mm above the lid
    assert not miss.contact and miss.reason == "no contact" and miss.frame is None
    far = touch(placed, placed.hi + 80.0, [1, 0, 0])
    assert not far.contact
    with pytest.raises(ValueError, match="normal"):
        touch(placed, top, [0, 0, 0])
    with pytest.raises(ValueError, match="point"):
        touch(placed, [1, 2], [0, 0, 1])
    with pytest.raises(ValueError, match="depth_mm"):
        touch(placed, top, [0, 0, 1], depth_mm=-1)
    e = touches_to_exploration([r, miss], placed)
    assert len(e) == 1 and e.object_id == 1


def test_loop_honours_the_positioning_error_model_of_the_dataset():
    """A dataset simulated with dataset.errors: the loop re-creates its explorations (tilt, calibration) exactly."""
    from iclap_torch.sim.errors import PositioningErrors
    from iclap_torch.sim.loop import dataset_exploration, settings_from_meta

    errors = PositioningErrors(calibration_bias_mm=3.0, placement_tilt_deg=2.0)
    cfg = ExplorationConfig(position_noise_mm=0.0, orientation_noise_deg=0.0, min_readings=6, max_readings=6)
    ds = simulate_dataset(
        "paper20",
        explorations=2,
        seed=2,
        object_ids=[4],
        config=cfg,
        sensor_model=SensorModel(noise_std=0.0),
        errors=errors,
    )
    settings = settings_from_meta(ds.meta)
    assert settings["errors"] == errors
    exp0 = ds.explorations[1]
    exp, contacts, placed = dataset_exploration(4, 1, sensor=ds.sensor, **settings)
    np.testing.assert_array_equal(exp.frames, exp0.frames)
    np.testing.assert_array_equal(exp.positions, exp0.positions)
    assert placed.calibration is not None
    r = touch(placed, contacts.points[0], contacts.pad_normals[0], contacts.angles[0], **_press_of(contacts, 0))
    assert r.contact
    np.testing.assert_array_equal(
        r.position, exp0.positions[0]
    )  # the calibration error is in the loop's measurement too
    assert np.linalg.norm(r.position - r.center) > 0.05
    # without the model the loop would measure other positions (the same frames): the check above is not vacuous
    _, _, plain = dataset_exploration(4, 1, sensor=ds.sensor, **dict(settings, errors=None))
    assert plain.calibration is None


def test_a_touch_commanded_in_the_arm_frame_lands_where_the_arm_reported_it():
    """Regression (issue 13): readings and reference clouds are in the arm's measured frame (calibration
    bias, scale, tip and mounting errors); a touch planned from them must be commanded in that frame.
    Touching a reading's reported pose with frame="arm" reproduces its position; frame="world" is off by
    the calibration error."""
    from iclap_torch.data.geometry import quaternion_to_matrix
    from iclap_torch.sim.errors import PositioningErrors, measure_positions, measure_rotations
    from iclap_torch.sim.loop import arm_to_world, dataset_exploration, settings_from_meta
    from iclap_torch.sim.sensor_model import pad_frames_from_normals

    errors = PositioningErrors(calibration_bias_mm=3.0, tip_offset_mm=0.5, pad_orientation_deg=2.0)
    cfg = ExplorationConfig(position_noise_mm=0.0, orientation_noise_deg=0.0, min_readings=8, max_readings=8)
    ds = simulate_dataset(
        "paper20",
        explorations=1,
        seed=3,
        object_ids=[4],
        config=cfg,
        sensor_model=SensorModel(noise_std=0.0),
        errors=errors,
    )
    exp, contacts, placed = dataset_exploration(4, 0, sensor=ds.sensor, **settings_from_meta(ds.meta))
    cal = placed.calibration
    assert cal is not None and np.linalg.norm(cal.bias) > 1.0
    # arm_to_world inverts the measurement exactly
    rng = np.random.default_rng(0)
    n = rng.standard_normal((4, 3))
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    a = rng.uniform(-3, 3, 4)
    c = rng.uniform(-50, 50, (4, 3))
    R = pad_frames_from_normals(n, a)
    m, Rm = measure_positions(c, R, cal), measure_rotations(R, cal)
    for i in range(4):
        x0 = pad_frames_from_normals(-Rm[i][:, 2][None], np.zeros(1))[0]
        ang = float(np.arctan2(Rm[i][:, 0] @ x0[:, 1], Rm[i][:, 0] @ x0[:, 0]))
        p, nn, aa = arm_to_world(placed, m[i], -Rm[i][:, 2], ang)
        np.testing.assert_allclose(p, c[i], atol=1e-9)
        np.testing.assert_allclose(nn, n[i], atol=1e-9)
        assert abs(np.angle(np.exp(1j * (aa - a[i])))) < 1e-9
    # retouching the reported poses of the exploration's readings
    R = quaternion_to_matrix(exp.orientations)
    off = {"arm": [], "world": []}
    for i in range(len(exp)):
        x0 = pad_frames_from_normals(-R[i][:, 2][None], np.zeros(1))[0]
        ang = float(np.arctan2(R[i][:, 0] @ x0[:, 1], R[i][:, 0] @ x0[:, 0]))
        for frame in off:
            r = touch(placed, exp.positions[i], -R[i][:, 2], ang, frame=frame, **_press_of(contacts, i))
            if r.contact:
                off[frame].append(np.linalg.norm(r.position - exp.positions[i]))
    assert len(off["arm"]) >= len(exp) - 1
    # the pad centre is re-pressed from the reported centre (not the commanded surface point): close, not exact
    assert np.median(off["arm"]) < 1.5 < np.median(off["world"])
    with pytest.raises(ValueError, match="frame"):
        touch(placed, exp.positions[0], [0, 0, 1], frame="model")


def test_a_guarded_touch_meets_the_surface_where_it_is():
    """approach_mm: the pad comes in along -normal from a stand-off and presses where it first meets the
    object, so the reading is at the real surface whatever depth was asked (above or below the lid)."""
    placed = place_object(make_object("wooden cuboid 1"), 1, 0, seed=0, **NOISE_FREE)
    top = placed.hi.copy()
    top[:2] = 0.5 * (placed.lo[:2] + placed.hi[:2])
    on = touch(placed, top, [0, 0, 1])
    assert on.contact
    for dz in (8.0, -6.0, 0.0):  # asked 8 mm in the air, 6 mm inside the lid, on it
        g = touch(placed, top + [0.0, 0.0, dz], [0, 0, 1], approach_mm=15.0, max_travel_mm=15.0)
        assert g.contact and g.reason == "contact", dz
        np.testing.assert_allclose(g.center, on.center, atol=0.05)  # the same press, up to the trace's 0.01 mm
        np.testing.assert_allclose(g.position, on.position, atol=0.06)
        assert np.abs(g.frame.astype(int) - on.frame.astype(int)).max() <= 0.02 * int(on.frame.max())
    # without the guarded move a point 8 mm in the air is a miss (max_travel_mm 3)
    assert not touch(placed, top + [0.0, 0.0, 8.0], [0, 0, 1]).contact
    # not reachable within the travel: 8 mm above the lid with 5 mm stand-off and 2 mm reach
    short = touch(placed, top + [0.0, 0.0, 8.0], [0, 0, 1], approach_mm=5.0, max_travel_mm=2.0)
    assert not short.contact and short.reason == "no contact"
    # beside the box, pad facing down: the pad reaches the table first
    beside = np.array([placed.hi[0] + 40.0, top[1], 5.0])
    t = touch(placed, beside, [0, 0, 1], approach_mm=15.0, max_travel_mm=15.0)
    assert not t.contact and t.reason == "table"
    # sideways into the air beside the box: nothing to meet
    air = touch(placed, placed.hi + [60.0, 0.0, 20.0], [1, 0, 0], approach_mm=10.0, max_travel_mm=10.0)
    assert not air.contact and air.reason == "no contact"
    for bad in (-1.0, float("nan")):
        with pytest.raises(ValueError, match="approach_mm"):
            touch(placed, top, [0, 0, 1], approach_mm=bad)


def test_an_object_that_gives_too_few_contacts_keeps_what_it_gave(monkeypatch, caplog):
    """An exploration that cannot find num_readings contacts in its 100 rounds stops with the readings it has
    (a warning names the object), so one awkward mesh does not end a 999-object simulation; none at all raises."""
    import logging

    import iclap_torch.sim.simulator as simulator

    real = simulator._press
    budget = {"left": 5}

    def stingy(*args, **kwargs):
        res, ok = real(*args, **kwargs)
        keep = np.cumsum(ok) <= budget["left"]
        budget["left"] -= int((ok & keep).sum())
        return res, ok & keep

    monkeypatch.setattr(simulator, "_press", stingy)
    obj = make_object("wooden cuboid 1")
    with caplog.at_level(logging.WARNING, logger="iclap_torch.sim.simulator"):
        exp = simulate_exploration(obj, 3, 1, seed=5, num_readings=12, **NOISE_FREE)
    assert len(exp) == 5 and exp.frames.shape == (5, 14, 6) and len(exp.timestamps) == 5
    assert "wooden cuboid 1" in caplog.text and "only 5 of 12" in caplog.text
    budget["left"] = 0
    with pytest.raises(RuntimeError, match="none of the tried touches"):
        simulate_exploration(obj, 3, 1, seed=5, num_readings=12, **NOISE_FREE)
