"""The simulator switches of the issue-12 ablation: partial contacts and fine surface relief.

Each switch must change the readings the way docs/simulator.md says, and its
default must leave the simulator exactly as it was (identical readings).
"""

from __future__ import annotations

import numpy as np
import pytest

from iclap_torch.data import WTS_0614_34A, SensorSpec
from iclap_torch.sim import ExplorationConfig, make_object, paper20_objects, press_pad, simulate_dataset
from iclap_torch.sim.objects import PAPER20_NAMES, key
from iclap_torch.sim.sdf import Box
from iclap_torch.sim.sensor_model import FoamPad
from iclap_torch.sim.simulator import contact_offset_mm

SENSOR = WTS_0614_34A
FINE = SensorSpec(name="fine 41x41", rows=41, cols=41, pitch_mm=(1.0, 1.0), full_scale=4095)
#: objects whose builders have fine relief that relief=False removes
WITH_RELIEF = [
    "plier 1",
    "plier 2",
    "scissors 1",
    "scissors 2",
    "plug",
    "screwdriver",
    "key",
]


def _press(sdf, point, normal=(0, 0, 1.0), force=6.0, angle=0.0, sensor=SENSOR):
    return press_pad(
        sdf,
        np.array([point], float),
        np.array([normal], float),
        np.array([angle]),
        forces=np.array([force]),
        sensor=sensor,
        subsamples=2,
        foam=FoamPad(),
    )


def test_contact_offset_known_answers():
    c = np.zeros((3, SENSOR.rows, SENSOR.cols))
    c[0] = 1.0  # the whole pad: centred
    c[1, 0, 0] = 0.5  # one corner taxel: row 0 is 6.5 pitches, column 0 is 2.5 pitches from the centre
    c[2, :, :3] = 1.0  # the left half of the columns: centroid 1.5 pitches off along x
    off = contact_offset_mm(c, SENSOR)
    np.testing.assert_allclose(off, [0.0, 3.4 * np.hypot(6.5, 2.5), 1.5 * 3.4], atol=1e-9)
    assert np.isnan(contact_offset_mm(np.zeros((1, SENSOR.rows, SENSOR.cols)), SENSOR))[0]
    with pytest.raises(ValueError, match="compression"):
        contact_offset_mm(np.zeros((2, 6, 14)), SENSOR)
    with pytest.raises(ValueError, match="max_contact_offset_mm"):
        ExplorationConfig(max_contact_offset_mm=-1.0)


def test_partial_contact_at_a_bar_end_is_off_centre():
    bar = Box((0.0, 0.0, 2.5), (40.0, 3.0, 2.5))  # 80 x 6 x 5 mm bar along x
    # pad rows (its 47.6 mm long axis) along the bar: angle 0 puts the pad y axis along world y, so turn by 90 deg
    mid = _press(bar, (0.0, 0.0, 5.0), angle=np.pi / 2)
    end = _press(bar, (39.0, 0.0, 5.0), angle=np.pi / 2)
    assert contact_offset_mm(mid.compression, SENSOR)[0] < 1.0
    assert contact_offset_mm(end.compression, SENSOR)[0] > 8.0  # only half the pad is loaded


def _one(config=None, name="fixed wrench 1", objects=None):
    objs = objects if objects is not None else [make_object(name)]
    cfg = config or ExplorationConfig()
    return simulate_dataset(objs, explorations=1, seed=5, config=cfg).explorations[0]


def _frame_offsets(e) -> np.ndarray:
    """Centroid offsets of the stored frames (baseline subtracted, under 30 counts dropped), mm."""
    d = e.frames.astype(np.float64) - e.baseline.astype(np.float64)
    d[d < 30.0] = 0.0
    return contact_offset_mm(d, SENSOR)


def test_no_partial_contacts_switch():
    base = _one()
    # a bound that rejects nothing gives exactly the default readings (no extra random draws)
    same = _one(ExplorationConfig(max_contact_offset_mm=1e9))
    np.testing.assert_array_equal(base.frames, same.frames)
    np.testing.assert_array_equal(base.positions, same.positions)
    # the default has partial contacts (a 110 mm wrench under a 48 mm pad); the switch removes them
    centred = _one(ExplorationConfig(max_contact_offset_mm=3.4))
    assert len(centred) == len(base)
    off_base, off_c = _frame_offsets(base), _frame_offsets(centred)
    assert np.mean(off_base > 6.0) > 0.15
    assert np.all(off_c < 3.4 + 1.5)  # the bound holds up to the noise and thresholding of stored frames
    assert np.median(off_c) < np.median(off_base)


def test_relief_switch_changes_geometry_only_where_documented():
    rng = np.random.default_rng(0)
    default = paper20_objects()
    explicit = paper20_objects(detail=True, relief=True)
    smooth = paper20_objects(detail=False, relief=False)
    for a, b, s, name in zip(default, explicit, smooth, PAPER20_NAMES):
        p = rng.uniform(a.lo - 1.0, a.hi + 1.0, size=(20000, 3))
        np.testing.assert_array_equal(a.sdf(p), b.sdf(p))  # default = everything on
        diff = np.abs(a.sdf(p) - s.sdf(p)).max()
        if name in WITH_RELIEF:
            assert diff > 0.3, name  # the relief is really gone
        elif name not in ("plier 1", "plier 2"):
            assert diff == 0.0, name  # objects without relief are untouched (E letter, bumps, bitting stay)
    assert make_object("key", relief=False).name == "key"


def test_key_groove_shows_in_readings_and_goes_with_relief():
    # a 1 mm pad pressed flat on the key blade (10 mm wide across y, top at z = 2.5): the 1.6 mm wide,
    # 0.6 mm deep groove at y = 2 is a gap in the reading; without relief the blade reads flat
    grooved = _press(key().sdf, (25.0, -3.0, 2.5), force=3.0, sensor=FINE).compression[0]
    plain = _press(key(relief=False).sdf, (25.0, -3.0, 2.5), force=3.0, sensor=FINE).compression[0]
    # pad angle 0: rows along world y (across the blade); the rows of the blade's top, the
    # groove's rows included, are those loaded without the groove
    prof_g, prof_p = grooved[:, 15:26].mean(axis=1), plain[:, 15:26].mean(axis=1)
    on_blade = prof_p > 0.5 * prof_p.max()
    assert on_blade.sum() >= 6
    assert prof_p[on_blade].min() > 0.6 * np.median(prof_p[on_blade])  # plain: no gap
    assert prof_g[on_blade].min() < 0.3 * np.median(prof_g[on_blade])  # grooved: the gap


def test_relief_switch_changes_the_readings():
    a = _one(name="screwdriver")
    b = _one(objects=[make_object("screwdriver", relief=False)])
    # the flutes change the surface (and its reachable area, hence the readings count) and the readings
    assert not np.array_equal(a.frames, b.frames)
    assert np.all(np.isfinite(b.positions))
