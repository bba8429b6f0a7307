"""Other tactile arrays: simulated 28 x 50 and 16 x 16 pads, descriptor rules and "auto", refusals, model files."""

from __future__ import annotations

import json
import zipfile

import mahotas
import numpy as np
import pytest
import torch

from iclap_torch.cli import main as iclap_main
from iclap_torch.codebook import Codebook
from iclap_torch.data import WTS_0614_34A, Exploration, ObjectInfo, SensorSpec, TactileDataset, load_dataset
from iclap_torch.evaluation import leave_one_out
from iclap_torch.features import get_descriptor, preprocess
from iclap_torch.features.sift import resolve_layout, tactile_sift_reference
from iclap_torch.recognizers import (
    BoWRecognizer,
    ICLAPRecognizer,
    ICPRecognizer,
    RecognizerFileError,
    _tactile,
    load_recognizer,
)
from iclap_torch.sim import ExplorationConfig, SensorModel, simulate_dataset

GRID = SensorSpec.parse("28x50@1.0")
USKIN = SensorSpec.parse("16x16@4.7")
TINY = ExplorationConfig(min_readings=6, max_readings=6)
FAST = SensorModel(subsamples=1)  # one integration point per taxel: small test datasets quickly


_CACHE: dict = {}


def _simulate(sensor, explorations=3, seed=0):
    key = (sensor, explorations, seed)
    if key not in _CACHE:
        _CACHE[key] = simulate_dataset(
            ["plier 1", "hammer", "key"],
            explorations=explorations,
            seed=seed,
            sensor=sensor,
            config=TINY,
            sensor_model=FAST,
        )
    return _CACHE[key]


@pytest.fixture(scope="module", params=[GRID, USKIN], ids=["28x50", "16x16"])
def sim(request):
    return _simulate(request.param)


def _blob_exploration(oid, index, rng, rows=14, cols=6, T=10, sensor=None, cap=None):
    """Blob frames of counts, saturated at ``cap`` (default: the sensor's full scale, else 4095)."""
    cap = cap if cap is not None else (sensor.full_scale if sensor is not None else 4095)
    r, c = np.arange(rows)[:, None], np.arange(cols)[None, :]
    frames = []
    for _ in range(T):
        cr, cc = rows * (0.2 + 0.25 * (oid % 3)) + rng.normal(0, 0.5), cols / 2 + rng.normal(0, 0.5)
        s = 1.0 + 0.5 * oid
        frames.append(
            np.clip(
                100 + 1500 * np.exp(-((r - cr) ** 2 + (c - cc) ** 2) / (2 * s * s)) + rng.normal(0, 10, (rows, cols)),
                0,
                cap,
            )
        )
    u = rng.uniform(0, 2 * np.pi, T)
    pos = np.stack([20 * oid * np.cos(u), 10 * np.sin(u), oid + rng.normal(0, 0.3, T)], 1)
    return Exploration(
        oid,
        index,
        np.asarray(frames).astype(np.uint16),
        pos,
        baseline=np.full((rows, cols), 100, np.uint16),
        sensor=sensor,
    )


# ----------------------------------------------------------------------------- sensor specs
def test_sensor_spec_parse_and_errors():
    assert GRID == SensorSpec("array 28x50", 28, 50, (1.0, 1.0), 4095)
    assert SensorSpec.parse("16x16@4.7x4.5:65535", name="uSkin") == SensorSpec("uSkin", 16, 16, (4.7, 4.5), 65535)
    assert SensorSpec.parse("wts") is WTS_0614_34A
    assert USKIN.size_mm == pytest.approx((75.2, 75.2))
    for bad, match in (
        ("28x50", "pitch"),
        ("28by50@1", "ROWSxCOLS@PITCH"),
        ("0x5@1", "rows and cols"),
        ("4x4@-1", "pitch_mm"),
        ("4x4@1:x", "full scale"),
    ):
        with pytest.raises(ValueError, match=match):
            SensorSpec.parse(bad)


def test_simulated_arrays_follow_the_sensor(sim):
    spec = sim.sensor
    assert all(e.frames.shape[1:] == spec.shape and e.sensor == spec for e in sim.explorations)
    assert all(len(e) == 6 for e in sim.explorations)
    # every reading is a contact and the pad is as large as rows x pitch (taxel centres span it)
    for e in sim.explorations:
        assert np.all(((e.frames.astype(int) - e.baseline) > 50).any(axis=(1, 2)))
    tc = spec.taxel_centers()
    assert tc[..., 0].max() - tc[..., 0].min() == pytest.approx((spec.cols - 1) * spec.pitch_mm[0])
    assert tc[..., 1].max() - tc[..., 1].min() == pytest.approx((spec.rows - 1) * spec.pitch_mm[1])


def test_cli_simulate_sensor_writes_that_array(tmp_path, capsys, monkeypatch):
    from iclap_torch.sim import simulator

    real = simulator.simulate_dataset
    seen = {}

    def small(objects, **kw):  # the command's own arguments, a small dataset
        seen.update(kw)
        return real(
            ["key"],
            explorations=kw["explorations"],
            seed=kw["seed"],
            sensor=kw["sensor"],
            config=TINY,
            sensor_model=FAST,
        )

    monkeypatch.setattr(simulator, "simulate_dataset", small)
    out = tmp_path / "u"
    assert iclap_main(["simulate", "--sensor", "16x16@4.7", "--explorations", "1", "--out", str(out)]) == 0
    assert seen["sensor"] == USKIN
    ds = load_dataset(out)
    assert (
        ds.sensor.shape == (16, 16)
        and ds.sensor.pitch_mm == (4.7, 4.7)
        and ds.explorations[0].frames.shape[1:] == (16, 16)
    )
    assert iclap_main(["simulate", "--sensor", "16by16", "--out", str(tmp_path / "v")]) == 2
    assert "--sensor" in capsys.readouterr().err


# ----------------------------------------------------------------------------- descriptor rules
def test_descriptor_rules_are_the_old_defaults_on_the_wts_and_adapt_elsewhere():
    z, s = get_descriptor("zernike"), get_descriptor("tactile_sift")
    assert (z.upsample_for(14, 6), z.radius_for(28, 12)) == (2, 14.0)  # the former fixed defaults
    assert (s.upsample_for(14, 6), resolve_layout(None, 3, 56, 24)) == (4, (3, 1))
    assert (z.upsample_for(28, 50), z.radius_for(28, 50)) == (1, 25.0)
    assert (s.upsample_for(28, 50), resolve_layout(None, 3, 28, 50)) == (1, (2, 3))
    assert (z.upsample_for(16, 16), s.upsample_for(16, 16), resolve_layout(None, 3, 64, 64)) == (1, 4, (3, 3))
    assert s.output_dim(28, 50) == 48 and s.output_dim(16, 16) == 72 and s.output_dim(14, 6) == 24


@pytest.mark.parametrize("name", ["zernike", "tactile_sift", "hu", "raw"])
def test_every_descriptor_on_the_other_arrays_matches_its_reference(sim, name):
    e = sim.explorations[0]
    d = get_descriptor(name, dtype=torch.float64)
    X = d(e.frames, e.baseline, sim.sensor.full_scale).numpy()
    assert X.shape == (len(e), d.output_dim(*sim.sensor.shape)) and np.all(np.isfinite(X))
    img = preprocess(
        e.frames, e.baseline, sim.sensor.full_scale, upsample=d.upsample_for(*sim.sensor.shape), dtype=torch.float64
    ).numpy()
    if name == "zernike":
        for x, im in zip(X, img):
            m00 = im.sum()
            cm = ((im.sum(1) @ np.arange(im.shape[0])) / m00, (im.sum(0) @ np.arange(im.shape[1])) / m00)
            np.testing.assert_allclose(
                x, mahotas.features.zernike_moments(im, d.radius_for(*im.shape), 8, cm=cm), atol=1e-9
            )
    elif name == "tactile_sift":
        for x, im in zip(X[:3], img[:3]):
            np.testing.assert_allclose(x, tactile_sift_reference(im, **d.params(*im.shape)), atol=1e-5)


@pytest.mark.parametrize(
    "make",
    [
        lambda: BoWRecognizer("zernike", k=6),
        lambda: BoWRecognizer("tactile_sift", k=6),
        lambda: ICPRecognizer(),
        lambda: ICLAPRecognizer("hu", k=6, label_scale="auto"),
        lambda: ICLAPRecognizer("raw", k=6),
        lambda: ICLAPRecognizer("zernike", "auto", k=6),
    ],
)
def test_recognizers_run_on_the_other_arrays(sim, make):
    train = [e for e in sim.explorations if e.index != 0]
    test = [e.subset(np.arange(5)) for e in sim.explorations if e.index == 0]
    rec = make().fit(train)
    p = rec.predict_proba(test)
    assert p.shape == (3, 3) and np.allclose(p.sum(1), 1)
    assert rec.frame_shape_ == sim.sensor.shape and rec.full_scale_ == sim.sensor.full_scale


def test_learned_encoder_and_the_study_on_a_16x16_array(tmp_path):
    from iclap_torch.evaluation import FoldCheckpointRecognizer
    from iclap_torch.training import TrainConfig, train_folds

    ds = _simulate(USKIN)
    cfg = TrainConfig(
        steps=2,
        k=4,
        embedding_dim=4,
        channels=[4, 8],
        hidden=8,
        queries_per_object=2,
        min_touches=2,
        max_touches=5,
        max_iterations=5,
        checkpoint_every=1,
        validate_every=1,
        validation_episodes=1,
        n_init=1,
    )
    runs = train_folds(ds, tmp_path / "train", cfg, folds=[0], progress=False, tensorboard=False)
    ckpts = {int(f): str(r.checkpoint) for f, r in runs.items()}
    recs = {
        "bow/zernike": BoWRecognizer("zernike", "auto", k=4),
        "icp": ICPRecognizer(),
        "iclap/learned": FoldCheckpointRecognizer(ICLAPRecognizer("learned", k=4, n_init=1), ckpts),
    }
    res = leave_one_out(ds, recs, touches=[1, 3], repeats=2, folds=[0], progress=False)
    assert set(res.methods) == set(recs) and res.num_draws == 1 * 3 * 2 * 2
    assert all(0.0 <= r <= 1.0 for m in res.rates().values() for r in m.values())


# ----------------------------------------------------------------------------- full scale from the data
def test_full_scale_comes_from_the_data():
    rng = np.random.default_rng(0)
    s1023 = SensorSpec("10 bit", 14, 6, (3.4, 3.4), 1023)
    exps = [_blob_exploration(o, i, rng, sensor=s1023) for o in (1, 2) for i in range(2)]
    for e in exps:
        e.frames = np.minimum(e.frames, 1023)
    rec = BoWRecognizer("zernike", k=3).fit(exps)
    assert rec.full_scale_ == 1023
    want = get_descriptor("zernike")(exps[0].frames, exps[0].baseline, 1023)
    torch.testing.assert_close(rec._features(exps[:1]), want)
    assert ICPRecognizer().fit(exps).full_scale_ == 1023
    with pytest.raises(
        ValueError, match="full_scale: the parameter says 4095 counts, the explorations' sensor says 1023"
    ):
        BoWRecognizer("zernike", k=3, full_scale=4095).fit(exps)
    # no sensor on the explorations: the parameter, else 4095
    bare = [_blob_exploration(o, i, rng) for o in (1, 2) for i in range(2)]
    assert BoWRecognizer("zernike", k=3).fit(bare).full_scale_ == 4095
    assert BoWRecognizer("zernike", k=3, full_scale=2047).fit(bare).full_scale_ == 2047
    # a dataset sets the sensor of its explorations
    ds = TactileDataset(
        s1023, [ObjectInfo(1, "a"), ObjectInfo(2, "b")], [_blob_exploration(o, 0, rng, cap=1023) for o in (1, 2)]
    )
    assert all(e.full_scale == 1023 for e in ds.explorations)


# ----------------------------------------------------------------------------- refusals at prediction
def _fitted(make):
    rng = np.random.default_rng(1)
    exps = [_blob_exploration(o, i, rng, sensor=WTS_0614_34A) for o in (1, 2, 3) for i in range(2)]
    return make().fit(exps), rng


@pytest.mark.parametrize(
    "make",
    [lambda: BoWRecognizer("zernike", k=4), lambda: ICPRecognizer(), lambda: ICLAPRecognizer("tactile_sift", k=4)],
    ids=["bow", "icp", "iclap"],
)
def test_every_prediction_method_refuses_another_sensor(make):
    rec, rng = _fitted(make)
    methods = ["predict", "decision_function", "predict_proba"] + (["errors"] if hasattr(rec, "errors") else [])
    big = _blob_exploration(1, 0, rng, rows=28, cols=50)
    other_fs = _blob_exploration(1, 0, rng, sensor=SensorSpec("12 bit clone", 14, 6, (3.4, 3.4), 1023))
    other_fs.frames = np.minimum(other_fs.frames, 1023)
    flat = _blob_exploration(1, 0, rng)
    flat.positions = flat.positions[:, :2]
    for m in methods:
        with pytest.raises(
            ValueError, match=r"test_sets\[0\]: frames have \(rows, cols\) = \(28, 50\).*fitted on \(14, 6\)"
        ):
            getattr(rec, m)([big])
        with pytest.raises(
            ValueError, match=r"test_sets\[0\]: the sensor's full scale is 1023 counts.*fitted with full scale 4095"
        ):
            getattr(rec, m)([other_fs])
        with pytest.raises(ValueError, match=r"test_sets\[0\]: positions have shape \(10, 2\).*3-D positions"):
            getattr(rec, m)([flat])
    ok = _blob_exploration(2, 0, rng)  # no sensor known: the shape check still applies, full scale cannot be checked
    assert rec.predict([ok]).shape == (1,)


def test_refusal_survives_save_and_load(tmp_path):
    rec, rng = _fitted(lambda: ICLAPRecognizer("zernike", k=4))
    back = load_recognizer(rec.save(tmp_path / "m.npz"))
    assert (back.frame_shape_, back.full_scale_, back.position_dim_) == ((14, 6), 4095, 3)
    with pytest.raises(ValueError, match=r"\(16, 16\).*fitted on \(14, 6\)"):
        back.predict([_blob_exploration(1, 0, rng, rows=16, cols=16)])


# ----------------------------------------------------------------------------- model files
def test_load_recognizer_turns_bad_files_into_one_error_naming_the_path(tmp_path):
    rec, _ = _fitted(lambda: BoWRecognizer("zernike", k=4))
    good = rec.save(tmp_path / "good.npz")
    data = good.read_bytes()
    cases = {}
    (tmp_path / "truncated.npz").write_bytes(data[: len(data) // 2])
    cases["truncated.npz"] = "truncated or corrupted"
    (tmp_path / "garbage.npz").write_bytes(b"\x00\x01 not a zip file at all" * 50)
    cases["garbage.npz"] = "cannot be read"
    np.savez(tmp_path / "foreign.npz", a=np.zeros(3))
    cases["foreign.npz"] = "not an iclap recognizer file"
    np.save(tmp_path / "array.npy", np.zeros(3))
    cases["array.npy"] = "bare .npy"
    np.savez(tmp_path / "pickled.npz", __meta__=np.array([{"a": 1}], dtype=object))
    cases["pickled.npz"] = "cannot be read"
    np.savez(tmp_path / "badmeta.npz", __meta__=np.frombuffer(b"{not json", np.uint8))
    cases["badmeta.npz"] = "corrupted metadata"
    meta = json.loads(np.load(good)["__meta__"].tobytes())  # valid archive, metadata of another format version
    meta["version"] = 99
    arrays = dict(np.load(good))
    arrays["__meta__"] = np.frombuffer(json.dumps(meta).encode(), np.uint8)
    np.savez(tmp_path / "future.npz", **arrays)
    cases["future.npz"] = "unknown format 'iclap-recognizer' version 99"
    arrays = dict(np.load(good))
    del arrays["histograms"]
    np.savez(tmp_path / "missing.npz", **arrays)
    cases["missing.npz"] = "corrupted recognizer state"
    cases["absent.npz"] = "no recognizer file here"
    assert zipfile.is_zipfile(good)
    for name, match in cases.items():
        with pytest.raises(RecognizerFileError, match=match) as info:
            load_recognizer(tmp_path / name)
        assert str(tmp_path / name) in str(info.value) and info.value.path == tmp_path / name
        assert isinstance(info.value, ValueError)
    with pytest.raises(RecognizerFileError, match="holds a BoWRecognizer, not a ICLAPRecognizer"):
        ICLAPRecognizer.load(good)
    assert load_recognizer(good).predict([_blob_exploration(1, 0, np.random.default_rng(0))]).shape == (1,)


# ----------------------------------------------------------------------------- "auto" on training folds only
def test_auto_descriptor_params_use_the_training_explorations_only(monkeypatch):
    rng = np.random.default_rng(2)
    train = [_blob_exploration(o, i, rng, rows=16, cols=16, T=6 + o) for o in (1, 2, 3) for i in range(3)]
    seen_describe, seen_fit = [], []
    real_describe, real_fit = _tactile.describe, Codebook.fit
    monkeypatch.setattr(
        _tactile,
        "describe",
        lambda d, exps, full_scale: (seen_describe.append(list(exps)), real_describe(d, exps, full_scale))[1],
    )
    monkeypatch.setattr(Codebook, "fit", lambda self, X: (seen_fit.append(len(X)), real_fit(self, X))[1])
    rec = BoWRecognizer("zernike", "auto", k=4).fit(train)
    cands = [json.dumps(c, sort_keys=True) for c in get_descriptor("zernike").auto_candidates(16, 16)]
    assert list(rec.descriptor_scores_) == cands
    best = max(rec.descriptor_scores_.values())
    assert rec.descriptor_params_ == json.loads(next(c for c in cands if rec.descriptor_scores_[c] == best))
    # every description was of the training explorations (the same objects), nothing else
    assert all(all(any(e is t for t in train) for e in exps) for exps in seen_describe)
    # inner codebooks: fitted on the readings of the other two exploration indices; then the final one on all
    per_index = [sum(len(e) for e in train if e.index != held) for held in range(3)]
    assert seen_fit == per_index * len(cands) + [sum(len(e) for e in train)]
    # the chosen parameters are kept by save/load and by clones used in the temperature search
    assert rec.descriptor_.radius_scale == rec.descriptor_params_["radius_scale"]
    with pytest.raises(ValueError, match="at least two different indices"):
        BoWRecognizer("zernike", "auto", k=4).fit([e for e in train if e.index == 0])
    with pytest.raises(ValueError, match="descriptor_params: expected a dict, None or 'auto'"):
        BoWRecognizer("zernike", "best", k=4).fit(train)


def test_auto_in_leave_one_out_is_refitted_per_fold(tmp_path):
    rng = np.random.default_rng(3)
    exps = [_blob_exploration(o, i, rng, rows=16, cols=16) for o in (1, 2) for i in range(3)]
    ds = TactileDataset(USKIN, [ObjectInfo(1, "a"), ObjectInfo(2, "b")], exps)
    res = leave_one_out(
        ds, {"bow/tactile_sift": BoWRecognizer("tactile_sift", "auto", k=3)}, touches=[1, 2], repeats=2, progress=False
    )
    assert res.num_draws == 3 * 2 * 2 * 2
    rec = BoWRecognizer("tactile_sift", "auto", k=3).fit([e for e in exps if e.index != 0])
    back = load_recognizer(rec.save(tmp_path / "a.npz"))
    assert back.descriptor_params_ == rec.descriptor_params_
    test = [e.subset([0, 1]) for e in exps if e.index == 0]
    np.testing.assert_allclose(back.decision_function(test), rec.decision_function(test))
