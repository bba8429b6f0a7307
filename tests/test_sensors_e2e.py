"""End to end: emulator serving simulated touches -> `iclap record` -> dataset -> fit -> `iclap recognize`."""

import io
import re
from contextlib import redirect_stdout

import numpy as np
import pytest

from iclap_torch.cli import build_parser, main
from iclap_torch.data import load_dataset
from iclap_torch.sensors import SimulatedPoses, TouchScript, WTSEmulator, WTSSensor, recognize_live
from iclap_torch.sim import ExplorationConfig, simulate_dataset

OBJECTS = [3, 11]  # scissors 1, wooden cuboid 1
TRAIN = (0, 1)  # explorations recorded through the emulator for fitting
TEST = 2  # an unseen exploration, recognised live


@pytest.fixture(scope="module")
def sim():
    cfg = ExplorationConfig(min_readings=25, max_readings=25)
    return simulate_dataset("paper20", explorations=3, seed=0, object_ids=OBJECTS, config=cfg)


def serve(exploration, sensor, tmp_path, name):
    script = TouchScript(exploration, step_ms=10)
    emu = WTSEmulator(script, sensor)
    dev = emu.start_pty()
    pose_file = tmp_path / f"{name}.poses.csv"
    script.write_pose_csv(pose_file)
    return emu, dev, pose_file, script


def test_cli_registers_rig_commands():
    sub = build_parser()._subparsers._group_actions[0].choices
    assert {"emulate-wts", "record", "recover", "recognize"} <= set(sub)


def test_record_fit_recognize(sim, tmp_path):
    from iclap_torch.recognizers import ICLAPRecognizer

    out = tmp_path / "recorded"
    by = sim.by_object()
    for oid in OBJECTS:
        for i in TRAIN:
            e = by[oid][i]
            emu, dev, pose_file, script = serve(e, sim.sensor, tmp_path, f"rec{oid}_{i}")
            with emu:
                buf = io.StringIO()
                with redirect_stdout(buf):
                    rc = main(
                        [
                            "record",
                            "--sensor",
                            dev,
                            "--poses",
                            f"sim:{pose_file}",
                            "--object",
                            sim.object_name(oid),
                            "--out",
                            str(out),
                            "--rate",
                            "100",
                            "--max-contacts",
                            str(len(e)),
                            "--quiet",
                        ]
                    )
                assert rc == 0, buf.getvalue()
                assert f"saved exploration {i} of {sim.object_name(oid)!r}" in buf.getvalue()
                assert f"{len(e)} readings" in buf.getvalue()
    ds = load_dataset(out)
    assert [o.name for o in ds.objects] == [sim.object_name(i) for i in OBJECTS]
    for o, oid in zip(ds.objects, OBJECTS):
        for rec, src in zip(ds.by_object()[o.id], [by[oid][i] for i in TRAIN]):
            # the recorded readings are the simulated ones, bit for bit
            np.testing.assert_array_equal(rec.frames, src.frames)
            np.testing.assert_array_equal(rec.baseline, src.baseline)
            np.testing.assert_allclose(rec.positions, src.positions, rtol=0, atol=1e-9)
            np.testing.assert_allclose(rec.orientations, src.orientations, rtol=0, atol=1e-9)
    model = ICLAPRecognizer(k=8).fit(ds.explorations)
    model_path = model.save(tmp_path / "model.npz")
    names = {o.id: o.name for o in ds.objects}
    for o, oid in zip(ds.objects, OBJECTS):
        test = by[oid][TEST]
        emu, dev, pose_file, script = serve(test, sim.sensor, tmp_path, f"live{oid}")
        with emu:
            buf = io.StringIO()
            with redirect_stdout(buf):
                rc = main(
                    [
                        "recognize",
                        "--model",
                        str(model_path),
                        "--sensor",
                        dev,
                        "--poses",
                        f"sim:{pose_file}",
                        "--threshold",
                        "0.9",
                        "--min-touches",
                        "15",
                        "--max-touches",
                        str(len(test)),
                        "--rate",
                        "100",
                        "--dataset",
                        str(out),
                        "--quiet",
                    ]
                )
        text = buf.getvalue()
        print(text)
        assert rc == 0, text
        touches = [ln for ln in text.splitlines() if ln.startswith("touch ")]
        assert len(touches) >= 15 and all(len(re.findall(r"\d\. ", ln)) == 2 for ln in touches)  # top-3 of 2 classes
        # live probabilities == the recognizer on the same first n readings, offline
        n = len(touches)
        offline = model.predict_proba([test.subset(range(n))])[0]
        live = {name: float(p) for name, p in re.findall(r"\d\. (.+?) (\d\.\d{3})", touches[-1])}
        for cls, p in zip(model.classes_, offline):
            assert live[names[int(cls)]] == pytest.approx(p, abs=1e-3)
        result = [ln for ln in text.splitlines() if ln.startswith("result:")][-1]
        assert result.startswith(f"result: {names[o.id]} "), text


class StandIn:
    """A stand-in recognizer (same interface): confidence grows with the readings."""

    classes_ = np.array([7, 8, 9])
    object_names_ = {7: "a", 8: "b", 9: "c"}

    def __init__(self):
        self.calls = []

    def predict_proba(self, test_sets):
        (e,) = test_sets
        self.calls.append(len(e))
        top = 1.0 - 0.5 / len(e)
        return np.array([[(1 - top) / 2, top, (1 - top) / 2]])


def test_recognize_live_stops_at_threshold(sim):
    e = sim.by_object()[OBJECTS[0]][0]
    script = TouchScript(e, step_ms=10)
    rec = StandIn()
    buf = io.StringIO()
    with WTSEmulator(script, sim.sensor) as emu, WTSSensor(emu.start_url()) as s:
        res = recognize_live(s, SimulatedPoses(script), rec, threshold=0.9, rate_hz=100, out=buf, progress=None)
    # 1 - 0.5 / n >= 0.9 first at n = 5 readings
    assert res.end == "recognized" and res.touches == 5 and rec.calls == [1, 2, 3, 4, 5]
    assert res.object_id == 8 and res.probability == pytest.approx(0.9)
    lines = buf.getvalue().splitlines()
    assert lines[0].startswith("touch 1 (1 readings): 1. b 0.500  2. a 0.250  3. c 0.250")
    assert lines[-1].startswith("result: b (id 8) p=0.900 after 5 touches")
    with WTSEmulator(script, sim.sensor) as emu, WTSSensor(emu.start_url()) as s:
        res = recognize_live(
            s, SimulatedPoses(script), StandIn(), threshold=0.99, max_touches=3, rate_hz=100, out=None, progress=None
        )
    assert res.end == "contacts" and res.touches == 3
    with WTSEmulator(script, sim.sensor) as emu, WTSSensor(emu.start_url()) as s:
        res = recognize_live(
            s, SimulatedPoses(script), StandIn(), threshold=0.5, min_touches=4, rate_hz=100, out=None, progress=None
        )
    assert res.end == "recognized" and res.touches == 4
    with pytest.raises(ValueError, match="threshold"):
        recognize_live(None, None, StandIn(), threshold=0)
    with pytest.raises(ValueError, match="recognizer"):
        recognize_live(None, None, object())
    with pytest.raises(ValueError, match="min_touches"):
        recognize_live(None, None, StandIn(), min_touches=0)


def test_recognize_command_errors(tmp_path, capsys):
    assert (
        main(["recognize", "--model", str(tmp_path / "none.npz"), "--sensor", "loop://", "--poses", "fixed:0,0,0"]) == 2
    )
    assert "--model" in capsys.readouterr().err
