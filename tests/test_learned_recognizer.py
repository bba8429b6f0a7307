"""LearnedICLAPRecognizer: training in fit, scikit-learn conventions, determinism, one-file models, leakage.

A tiny synthetic world (3 objects x 4 explorations, 12 readings each) and a
few training steps keep the file fast; these tests check behaviour, not
recognition quality (experiments/bench_learned.py measures that).
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from sklearn.base import clone

from iclap_torch.data import WTS_0614_34A, Exploration, ObjectInfo, TactileDataset
from iclap_torch.evaluation import leave_one_out
from iclap_torch.recognizers import LearnedICLAPRecognizer, load_recognizer
from iclap_torch.registration import batched_icp, normalize_errors

ROWS, COLS = 14, 6


def _exploration(oid: int, index: int, T: int, rng) -> Exploration:
    r, c = np.arange(ROWS)[:, None], np.arange(COLS)[None, :]
    frames = []
    for _ in range(T):
        cr, cc, s = 3 + 4 * (oid % 3) + rng.normal(0, 0.7), 1.5 + (oid % 2) * 2 + rng.normal(0, 0.5), 1.0 + 0.4 * oid
        img = 150 + 1800 * np.exp(-((r - cr) ** 2 + (c - cc) ** 2) / (2 * s * s)) + rng.normal(0, 20, (ROWS, COLS))
        frames.append(np.clip(img, 0, 4095))
    u = rng.uniform(0, 2 * np.pi, T)
    pos = np.stack([20 * np.cos(u), 15 * np.sin(u), rng.normal(0, 1, T)], 1)  # same shape for every object
    return Exploration(
        oid, index, np.asarray(frames).astype(np.uint16), pos, baseline=np.full((ROWS, COLS), 150, np.uint16)
    )


@pytest.fixture(scope="module")
def dataset() -> TactileDataset:
    rng = np.random.default_rng(0)
    exps = [_exploration(o, i, 12, rng) for o in (1, 2, 3) for i in range(4)]
    return TactileDataset(WTS_0614_34A, [ObjectInfo(o, f"obj{o}") for o in (1, 2, 3)], exps)


TINY = dict(
    steps=4,
    k=4,
    embedding_dim=4,
    channels=(4, 4),
    hidden=8,
    queries_per_object=2,
    min_touches=2,
    max_touches=6,
    train_max_iterations=3,
    validate_every=2,
    validation_touches=(3,),
    validation_draws=2,
    n_init=1,
    max_iterations=10,
    label_scale_grid=(0.5, 2.0, 10.0),
)


@pytest.fixture(scope="module")
def fitted(dataset):
    train = [e for e in dataset.explorations if e.index != 0]
    return LearnedICLAPRecognizer(**TINY).fit(train), train, [e for e in dataset.explorations if e.index == 0]


def test_fit_predict_on_a_tiny_dataset(fitted):
    rec, train, test = fitted
    sets = [e.subset(np.arange(m)) for e in test for m in (1, 4, 12)]
    pred = rec.predict(sets)
    assert pred.shape == (9,) and set(pred) <= {1, 2, 3}
    np.testing.assert_array_equal(rec.classes_, [1, 2, 3])
    proba = rec.predict_proba(sets)
    assert proba.shape == (9, 3)
    np.testing.assert_allclose(proba.sum(1), 1.0)
    np.testing.assert_array_equal(rec.classes_[proba.argmax(1)], pred)
    assert rec.decision_function(sets).shape == (9, 3)
    # the validation split is the largest training index; training episodes never saw it
    assert rec.validation_explorations_ == [(o, 3) for o in (1, 2, 3)]
    assert {i for _, i in rec.train_explorations_} == {1, 2}
    assert rec.steps_ in (2, 4) and set(rec.validation_scores_) == {2, 4}
    assert rec.label_scale_ in (0.5, 2.0, 10.0) and rec.temperature_ > 0
    assert rec.word_embedding_.shape == (4, 2)
    assert rec.reference_clouds_.shape[2] == 5  # (x, y, z) + 2 embedding coordinates
    # the references use ALL training explorations (validation included), labelled by the trained model
    assert int(rec.reference_lengths_.sum()) == sum(len(e) for e in train)


def test_errors_are_normalised_icp_errors_of_the_learned_clouds(fitted):
    rec, _, test = fitted
    sets = [e.subset(np.arange(5)) for e in test]
    src = rec._points(sets, fitting=False)
    res = batched_icp(
        torch_pad(src),
        rec.reference_clouds_,
        torch_len(src),
        rec.reference_lengths_,
        transform="se3",
        max_iterations=10,
    )
    np.testing.assert_allclose(rec.errors(sets), normalize_errors(res.error.double()).numpy(), rtol=1e-5, atol=1e-7)
    np.testing.assert_allclose(rec.decision_function(sets), -rec.errors(sets))


def torch_pad(pts):
    from torch.nn.utils.rnn import pad_sequence

    return pad_sequence(pts, batch_first=True)


def torch_len(pts):
    import torch

    return torch.tensor([len(p) for p in pts])


def test_clone_and_get_params():
    rec = LearnedICLAPRecognizer(steps=7, word_dim=3, patience=2)
    params = rec.get_params()
    assert params["steps"] == 7 and params["word_dim"] == 3 and params["patience"] == 2
    twin = clone(rec)
    assert twin is not rec and twin.get_params() == params
    assert not hasattr(twin, "encoder_")
    json.dumps(params)  # every parameter is plain JSON (the model file stores them)
    assert rec.set_params(steps=3).steps == 3


def test_deterministic_for_a_seed(dataset, fitted):
    rec, train, test = fitted
    again = LearnedICLAPRecognizer(**TINY).fit(train)
    sets = [e.subset(np.arange(6)) for e in test]
    np.testing.assert_array_equal(again.decision_function(sets), rec.decision_function(sets))
    other = LearnedICLAPRecognizer(**{**TINY, "seed": 1}).fit(train)
    assert not np.allclose(other.reference_clouds_[:, :, 3:].numpy(), rec.reference_clouds_[:, :, 3:].numpy())


def test_one_file_model_loads_in_a_fresh_process(fitted, tmp_path, fresh_load):
    rec, _, test = fitted
    path = rec.save(tmp_path / "learned")
    assert path.suffix == ".npz" and [p.name for p in tmp_path.iterdir()] == ["learned.npz"]
    with np.load(path, allow_pickle=False) as z:  # arrays + JSON only, no pickles, no paths
        meta = json.loads(z["__meta__"].tobytes().decode())
        assert meta["class"] == "LearnedICLAPRecognizer"
        assert any(k.startswith("encoder.") for k in z.files)
    assert str(tmp_path) not in json.dumps(meta)
    sets = [e.subset(np.arange(m)) for e in test for m in (2, 7)]
    back = load_recognizer(path)
    np.testing.assert_allclose(back.decision_function(sets), rec.decision_function(sets), rtol=1e-6, atol=1e-9)
    assert back.label_scale_ == rec.label_scale_ and back.temperature_ == rec.temperature_
    name, dec, before = fresh_load(path, sets)
    assert name == "LearnedICLAPRecognizer" and "iclap_torch.recognizers.learned" not in before
    np.testing.assert_allclose(dec, rec.decision_function(sets), rtol=1e-5, atol=1e-8)


def test_fit_never_sees_test_explorations_under_leave_one_out(dataset, monkeypatch):
    import iclap_torch.recognizers.learned as module

    seen = []
    real = module.train_fold

    def spy(explorations, *args, **kwargs):
        seen.append({(e.object_id, e.index) for e in explorations})
        return real(explorations, *args, **kwargs)

    monkeypatch.setattr(module, "train_fold", spy)
    fits = []
    real_fit = module.LearnedICLAPRecognizer.fit

    def fit_spy(self, explorations, y=None):
        fits.append({(e.object_id, e.index) for e in explorations})
        return real_fit(self, explorations, y)

    monkeypatch.setattr(module.LearnedICLAPRecognizer, "fit", fit_spy)
    res = leave_one_out(
        dataset,
        {"iclap/learned_fit": LearnedICLAPRecognizer(**{**TINY, "steps": 2})},
        touches=[3],
        repeats=1,
        progress=False,
    )
    assert res.folds == [0, 1, 2, 3] and len(fits) == 4 and len(seen) == 4
    for f, given, trained in zip(res.folds, fits, seen):
        assert all(i != f for _, i in given)  # leave_one_out hands fit training explorations only
        assert trained < given and all(i != f for _, i in trained)  # the validation split is held out too


def test_bad_arguments(dataset):
    train = [e for e in dataset.explorations if e.index != 0]
    with pytest.raises(ValueError, match="validation split needs >= 3"):
        LearnedICLAPRecognizer(**TINY).fit([e for e in train if e.index in (1, 2)])
    with pytest.raises(ValueError, match="validation_index"):
        LearnedICLAPRecognizer(**{**TINY, "validation_index": 9}).fit(train)
    with pytest.raises(ValueError, match="validation_index: -1"):
        LearnedICLAPRecognizer(**{**TINY, "validation_index": -1}).fit(train)
    with pytest.raises(ValueError, match="steps"):
        LearnedICLAPRecognizer(**{**TINY, "steps": 0}).fit(train)
    with pytest.raises(ValueError, match="patience"):
        LearnedICLAPRecognizer(**{**TINY, "patience": 0}).fit(train)
    with pytest.raises(ValueError, match="objective"):
        LearnedICLAPRecognizer(**{**TINY, "objective": "nope"}).fit(train)
    with pytest.raises(ValueError, match="validation_touches: expected a non-empty sequence"):
        LearnedICLAPRecognizer(**{**TINY, "validation_touches": 3}).fit(train)  # a scalar, not a sequence
    with pytest.raises(ValueError, match="validation_touches: no validation test sets of \\[20\\] touches"):
        LearnedICLAPRecognizer(**{**TINY, "validation_touches": (20,)}).fit(train)  # explorations of 12 readings
    # without a validation split: numeric label weight and temperature, last step kept
    rec = LearnedICLAPRecognizer(
        **{**TINY, "validation_index": -1, "label_scale": 2.0, "temperature": 0.1, "steps": 2}
    ).fit([e for e in train if e.index in (1, 2)])
    assert rec.label_scale_ == 2.0 and rec.temperature_ == 0.1 and rec.steps_ == 2
    assert rec.validation_explorations_ == []


def test_early_stopping_and_tensorboard(dataset, tmp_path):
    train = [e for e in dataset.explorations if e.index != 0]
    rec = LearnedICLAPRecognizer(
        **{**TINY, "steps": 12, "validate_every": 1, "patience": 1, "log_dir": str(tmp_path / "tb")}
    ).fit(train)
    steps_run = max(r["step"] for r in rec.history_)
    assert steps_run < 12  # stopped after one validation without improvement (6 validation sets: <= 6 gains)
    assert rec.steps_ == max(rec.validation_scores_, key=lambda s: max(rec.validation_scores_[s].values()))
    assert any(p.name.startswith("events.out.tfevents") for p in (tmp_path / "tb").iterdir())


def test_iclap_recognize_runs_a_saved_learned_model_live_in_a_fresh_process(tmp_path):
    """Fit on simulated explorations, save one file, recognise an unseen exploration served by the emulator
    through ``python -m iclap_torch.cli recognize --model`` in a fresh process; probabilities match offline."""
    import re
    import subprocess
    import sys

    from iclap_torch.sensors import TouchScript, WTSEmulator
    from iclap_torch.sim import ExplorationConfig, simulate_dataset

    objects = [3, 11]
    sim = simulate_dataset(
        "paper20",
        explorations=3,
        seed=0,
        object_ids=objects,
        config=ExplorationConfig(min_readings=20, max_readings=20),
    )
    train = [e for e in sim.explorations if e.index != 2]
    model = LearnedICLAPRecognizer(
        **{**TINY, "steps": 2, "validation_index": -1, "label_scale": 1.0, "temperature": 0.05}
    ).fit(train)
    path = model.save(tmp_path / "learned.npz")
    test = sim.by_object()[objects[0]][2]
    # the script plays in real time from the emulator's start: the fresh process imports first, says "ready",
    # then gets the device path; 15 s of idle lead frames cover the model loading
    script = TouchScript(test, step_ms=10, lead_steps=1500)
    pose_file = tmp_path / "live.poses.csv"
    script.write_pose_csv(pose_file)
    argv = [
        "recognize",
        "--model",
        str(path),
        "--sensor",
        "DEV",
        "--poses",
        f"sim:{pose_file}",
        "--threshold",
        "0.999",
        "--min-touches",
        "8",
        "--max-touches",
        "8",
        "--rate",
        "100",
        "--quiet",
    ]
    code = (
        "import sys, json\nfrom iclap_torch.cli import main\nprint('ready', flush=True)\n"
        "dev = sys.stdin.readline().strip()\n"
        f"raise SystemExit(main([dev if a == 'DEV' else a for a in json.loads({json.dumps(json.dumps(argv))})]))\n"
    )
    proc = subprocess.Popen(
        [sys.executable, "-c", code], stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )
    try:
        assert proc.stdout.readline().strip() == "ready"
        with WTSEmulator(script, sim.sensor) as emu:
            dev = emu.start_pty()
            out, err = proc.communicate(dev + "\n", timeout=240)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 0, out + err
    touches = [ln for ln in out.splitlines() if ln.startswith("touch ")]
    assert len(touches) == 8, out
    offline = model.predict_proba([test.subset(range(8))])[0]
    live = [float(p) for p in re.findall(r"\d\. .+? (\d\.\d{3})", touches[-1])]
    assert sorted(live, reverse=True) == pytest.approx(sorted(offline, reverse=True), abs=1e-3)


def test_fitted_on_a_dataset_it_keeps_names_and_orientations_like_iclap(dataset, tmp_path):
    """Names (predict_names, live use), pad orientations and moments (active touch) as ICLAPRecognizer keeps them,
    also through save / load."""
    from iclap_torch.active import ActiveTouches
    from iclap_torch.recognizers import load_recognizer

    rng = np.random.default_rng(3)
    quat = rng.normal(size=(12, 4))
    quat /= np.linalg.norm(quat, axis=1, keepdims=True)
    exps = [
        Exploration(e.object_id, e.index, e.frames, e.positions, orientations=quat, baseline=e.baseline)
        for e in dataset.explorations
        if e.index != 0
    ]
    ds = TactileDataset(dataset.sensor, dataset.objects, exps)
    rec = LearnedICLAPRecognizer(**TINY).fit(ds)
    assert rec.object_names_ == {1: "obj1", 2: "obj2", 3: "obj3"}
    assert rec.predict_names(exps[:4]) == [rec.object_names_[int(c)] for c in rec.predict(exps[:4])]
    ref = rec.reference_orientations_
    assert ref.shape == tuple(rec.reference_clouds_.shape[:2]) + (4,)
    n = int(rec.reference_lengths_[0])
    np.testing.assert_array_equal(ref[0, :n], np.tile(quat, (3, 1)))  # object 1's three training explorations
    ActiveTouches(rec)  # refused before: "its reference readings have no pad orientations"
    back = load_recognizer(rec.save(tmp_path / "learned.npz"))
    assert back.object_names_ == rec.object_names_
    np.testing.assert_array_equal(back.reference_orientations_, ref)
    np.testing.assert_array_equal(back.reference_centroids_, rec.reference_centroids_)
    np.testing.assert_array_equal(back.decision_function(exps), rec.decision_function(exps))
