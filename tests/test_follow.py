"""The active live loop without hardware: emulated arm follows suggested touches; names in model files."""

import io

import numpy as np

from iclap_torch.active import ActiveTouches
from iclap_torch.recognizers import ICLAPRecognizer, load_recognizer
from iclap_torch.sensors import SimulatedPoses, WTSEmulator, WTSSensor, recognize_live
from iclap_torch.sensors.follow import FollowScript, ReloadingCsvPoses, SuggestionFile
from iclap_torch.sim import ExplorationConfig, simulate_dataset
from iclap_torch.sim.loop import dataset_exploration

OBJECTS = [3, 11]  # scissors 1, wooden cuboid 1
CFG = ExplorationConfig(min_readings=25, max_readings=25)


def _follow_loop(tmp_path, ds, model, policy, touches, **kwargs):
    """``recognize_live`` through the emulator while the emulated arm follows ``policy``'s suggestions
    (object 11, exploration 1): (LiveResult, printed text, the FollowScript)."""
    _, contacts, placed = dataset_exploration(11, 1, explorations=2, seed=0, config=CFG)
    channel = SuggestionFile(tmp_path / "suggest.json")
    script = FollowScript(placed, contacts, channel, step_ms=10, pose_file=tmp_path / "poses.csv", patience_steps=40)
    buf = io.StringIO()
    with WTSEmulator(script, ds.sensor) as emu, WTSSensor(emu.start_url()) as s:
        res = recognize_live(
            s,
            SimulatedPoses(script),
            model,
            threshold=1.0,
            max_touches=touches,
            rate_hz=100,
            out=buf,
            progress=None,
            suggest=policy,
            on_suggest=channel.put,
            **kwargs,
        )
    return res, buf.getvalue(), script


def test_emulated_active_loop_ends_with_a_named_object(tmp_path):
    ds = simulate_dataset("paper20", explorations=2, seed=0, object_ids=OBJECTS, config=CFG)
    rec = ICLAPRecognizer(k=6).fit(ds.filter(indices=[0]))  # a TactileDataset: the names are kept
    assert rec.object_names_ == {3: "scissors 1", 11: "wooden cuboid 1"}
    loaded = load_recognizer(rec.save(tmp_path / "model.npz"))
    assert loaded.object_names_ == rec.object_names_ and loaded.reference_orientations_.shape[-1] == 4
    e = ds.explorations[-1]
    assert loaded.predict_names([e])[0] in rec.object_names_.values()

    res, text, script = _follow_loop(tmp_path, ds, loaded, ActiveTouches(loaded, initial=None), 5)
    assert res.touches == 5 and res.name in ("scissors 1", "wooden cuboid 1"), text
    assert f"result: {res.name} (id {res.object_id})" in text
    assert text.count("next touch: (") == 5 and "pad normal" in text  # one after every contact
    sources = [src for src, _ in script.touches]
    assert sources[0] == "path" and "suggested" in sources  # the arm went where it was told
    # each suggestion was executed at the suggested place (or missed it)
    sug = [r for src, r in script.touches if src == "suggested" and r.contact]
    assert sug and all(np.isfinite(r.position).all() for r in sug)
    # the pose file grows with the touches and is re-read
    poses = ReloadingCsvPoses(tmp_path / "poses.csv")
    p, q = poses.poses_at(np.array([0.0]))
    assert p.shape == (1, 3) and q.shape == (1, 4)


def test_a_guarded_suggestion_is_followed_as_a_guarded_move(tmp_path):
    """A suggestion with approach_mm travels through the suggestion file, and the emulated arm executes it
    as a guarded move: asked 6 mm in the air above a contact, it still meets the surface (a plain touch
    there is a miss: max_travel_mm 3)."""
    from iclap_torch.active import Touch

    _, contacts, placed = dataset_exploration(11, 1, explorations=2, seed=0, config=CFG)
    n = contacts.pad_normals[0] / np.linalg.norm(contacts.pad_normals[0])
    above = contacts.points[0] + 6.0 * n
    channel = SuggestionFile(tmp_path / "suggest.json")
    for guarded, expect in ((None, False), (10.0, True)):
        channel.put(Touch(above, n, float(contacts.angles[0]), approach_mm=guarded, max_travel_mm=10.0))
        doc = channel.get()
        assert (doc.get("approach_mm"), doc.get("max_travel_mm")) == ((None, None) if guarded is None else (10.0, 10.0))
        script = FollowScript(placed, contacts, channel, step_ms=10, patience_steps=40)
        script._extend()
        src, r = script.touches[-1]
        assert src == "suggested" and r.contact is expect, (guarded, r.reason)
    assert abs(float((r.center - contacts.points[0]) @ n)) < 2.5  # pressed at the surface, not 6 mm above it


def test_live_loop_plans_on_surfaces_and_reports_the_policys_posterior(tmp_path):
    """recognize_live(posterior="policy") prints and stops on ActiveTouches.posterior (criterion="surface")."""
    from iclap_torch.active import ObjectSurfaces

    ds = simulate_dataset("paper20", explorations=2, seed=0, object_ids=OBJECTS, config=CFG)
    train = ds.filter(indices=[0])
    rec = ICLAPRecognizer(k=6, pose_prior_mm=1.0).fit(train)
    surfaces = ObjectSurfaces.from_explorations(train.explorations, rec.classes_, ds.sensor)
    policy = ActiveTouches(rec, initial=None, criterion="surface", surfaces=surfaces)
    seen = []
    own = policy.posterior

    def spy(readings, result=None):
        p = own(readings, result=result)
        seen.append((len(readings), p.copy()))
        return p

    policy.posterior = spy  # type: ignore[method-assign]
    res, text, script = _follow_loop(tmp_path, ds, rec, policy, 4, posterior="policy")
    assert res.touches == 4 and len(res.history) == 4, text
    printed = [(n, p) for n, p in seen if n >= 1]
    for top, (_, p) in zip(res.history, printed[-4:], strict=True):  # every printed line is the policy's
        j = int(np.argmax(p))
        assert top[0][0] == rec.classes_[j] and abs(top[0][1] - p[j]) < 1e-12
    assert "suggested" in [src for src, _ in script.touches]
    with np.testing.assert_raises(ValueError):
        recognize_live(None, None, rec, posterior="policy")  # needs a suggesting policy
