"""Learned tactile features: encoder, checkpoints, the differentiable iCLAP loss, training, fold safety.

Small synthetic explorations (3 objects x 3 explorations) keep the file fast.
"""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest
import torch
from torch.nn.utils.rnn import pad_sequence

from iclap_torch import training
from iclap_torch.codebook import Codebook
from iclap_torch.data import WTS_0614_34A, Exploration, ObjectInfo, TactileDataset, fold_split
from iclap_torch.evaluation import FoldCheckpointRecognizer, learned_recognizers, leave_one_out
from iclap_torch.features import get_descriptor, preprocess
from iclap_torch.features.learned import (
    LearnedDescriptor,
    TactileEncoder,
    augment_images,
    checkpoint_config_path,
    load_checkpoint,
    save_checkpoint,
)
from iclap_torch.recognizers import ICLAPRecognizer, TrainedCodebookICLAPRecognizer, load_recognizer
from iclap_torch.registration import batched_icp, normalize_errors
from iclap_torch.training import (
    TrainConfig,
    iclap_loss,
    label_coordinates,
    prepare_readings,
    sample_episode,
    train_fold,
    train_folds,
)

ROWS, COLS = 14, 6


def _exploration(oid: int, index: int, T: int, rng: np.random.Generator) -> Exploration:
    # object-specific contact blob (centre, width) and an object-specific shape for the positions
    r = np.arange(ROWS)[:, None]
    c = np.arange(COLS)[None, :]
    frames = []
    for _ in range(T):
        cr = 3 + 4 * (oid % 3) + rng.normal(0, 0.7)
        cc = 1.5 + (oid % 2) * 2 + rng.normal(0, 0.5)
        s = 1.0 + 0.4 * oid
        img = 150 + 1800 * np.exp(-((r - cr) ** 2 + (c - cc) ** 2) / (2 * s * s)) + rng.normal(0, 20, (ROWS, COLS))
        frames.append(np.clip(img, 0, 4095))
    u = rng.uniform(0, 2 * np.pi, T)
    pos = np.stack([20 * (1 + oid) * np.cos(u), 15 * np.sin(u) * (3 - oid), 5 * oid + rng.normal(0, 1, T)], 1)
    return Exploration(
        oid, index, np.asarray(frames).astype(np.uint16), pos, baseline=np.full((ROWS, COLS), 150, np.uint16)
    )


@pytest.fixture(scope="module")
def dataset() -> TactileDataset:
    rng = np.random.default_rng(0)
    exps = [_exploration(o, i, 14, rng) for o in (1, 2, 3) for i in range(3)]
    return TactileDataset(WTS_0614_34A, [ObjectInfo(o, f"obj{o}") for o in (1, 2, 3)], exps)


def _setup(dataset, k=5, seed=0, embedding=False):
    data = prepare_readings(dataset.explorations)
    torch.manual_seed(seed)
    enc = TactileEncoder(embedding_dim=6, channels=(4, 8), hidden=12).calibrate(data.images)
    with torch.no_grad():
        f = enc(data.images)
    cb = Codebook(k=k, seed=0, n_init=1).fit(f)
    centers = torch.nn.Parameter(cb.cluster_centers_.float().clone())
    emb = torch.nn.Parameter(torch.randn(k, 2) * 3) if embedding else None
    ep = sample_episode(data, np.random.default_rng(1), queries_per_object=3, min_touches=3, max_touches=8)
    return data, enc, cb, centers, emb, ep


def _tiny_config(**kw) -> TrainConfig:
    base = dict(
        steps=2,
        k=4,
        embedding_dim=6,
        channels=[4, 8],
        hidden=12,
        queries_per_object=2,
        min_touches=2,
        max_touches=6,
        max_iterations=5,
        checkpoint_every=1,
        validate_every=1,
        validation_episodes=1,
        n_init=1,
    )
    base.update(kw)
    return TrainConfig(**base)


# ----------------------------------------------------------------------------- encoder


def test_encoder_shapes_params_and_bad_input():
    enc = TactileEncoder()
    n_params = sum(p.numel() for p in enc.parameters())
    assert 2_000 <= n_params <= 60_000
    assert enc(torch.rand(5, ROWS, COLS)).shape == (5, 16)
    with pytest.raises(ValueError, match="images"):
        enc(torch.rand(5, 6, 14))
    with pytest.raises(ValueError, match="embedding_dim"):
        TactileEncoder(embedding_dim=0)
    with pytest.raises(ValueError, match="channels"):
        TactileEncoder(channels=())


def test_calibrate_gives_unit_scale_features_and_augment_is_a_pad_symmetry():
    imgs = torch.rand(50, ROWS, COLS) * 0.1
    enc = TactileEncoder(embedding_dim=4).calibrate(imgs)
    f = enc(imgs).detach()
    assert torch.allclose(f.mean(0), torch.zeros(4), atol=1e-5)
    assert torch.allclose(f.std(0), torch.ones(4), atol=1e-4)
    aug = augment_images(imgs, torch.Generator().manual_seed(0))
    candidates = torch.stack([imgs, imgs.flip(1, 2), imgs.flip(2), imgs.flip(1)])  # the 4 symmetries of the pad
    match = (candidates == aug[None]).flatten(2).all(2)  # (4, N)
    assert bool(match.any(0).all())
    assert bool((~match[0]).any())  # some images really changed


def test_label_coordinates_known_answers():
    p = torch.tensor([[1.0, 0, 0], [0, 0, 1.0], [0.5, 0.5, 0]])
    assert torch.allclose(label_coordinates(p, 2.0)[:, 0], 2.0 * torch.tensor([1.0, 3.0, 1.5]))
    table = torch.tensor([[1.0, 0.0], [0.0, 1.0], [2.0, 2.0]])
    assert torch.allclose(label_coordinates(p, 1.0, table), torch.tensor([[1.0, 0.0], [2.0, 2.0], [0.5, 0.5]]))
    with pytest.raises(ValueError, match="word_embedding"):
        label_coordinates(p, 1.0, torch.zeros(4, 2))


# ----------------------------------------------------------------------------- loss


def test_hard_loss_matches_a_hand_built_batched_icp(dataset):
    data, enc, cb, centers, _, ep = _setup(dataset)
    out = iclap_loss(enc, centers, cb, data, ep, hard=True, tau=0.05, max_iterations=10)
    with torch.no_grad():
        words = cb.predict(enc(data.images), centers=centers.detach()).float() + 1.0
    pts = torch.cat([data.positions, words[:, None]], 1)
    refs = pad_sequence([pts[r] for r in ep.reference_rows], batch_first=True)
    qs = pad_sequence([pts[r] for r in ep.query_rows], batch_first=True)
    res = batched_icp(qs, refs, [len(r) for r in ep.query_rows], [len(r) for r in ep.reference_rows], max_iterations=10)
    err = normalize_errors(res.error)
    assert torch.allclose(out.errors.detach(), err, rtol=1e-5, atol=1e-6)
    ce = -torch.log_softmax(-err / 0.05, 1)[torch.arange(len(ep.query_labels)), ep.query_labels].mean()
    assert float(out.loss) == pytest.approx(float(ce), rel=1e-5)


@pytest.mark.parametrize("embedding", [False, True])
def test_gradients_reach_every_encoder_parameter_through_icp(dataset, embedding):
    data, enc, cb, centers, emb, ep = _setup(dataset, embedding=embedding)
    out = iclap_loss(enc, centers, cb, data, ep, assign_temperature=2.0, word_embedding=emb, usage_weight=0.0)
    assert out.errors.shape == (len(ep.query_rows), 3)
    out.loss.backward()
    for name, p in list(enc.named_parameters()) + [("centers", centers)] + ([("embedding", emb)] if embedding else []):
        assert p.grad is not None, name
        assert bool(torch.isfinite(p.grad).all()), name
        assert float(p.grad.abs().sum()) > 0, name


def test_one_step_lowers_the_loss_on_a_fixed_batch(dataset):
    data, enc, cb, centers, _, ep = _setup(dataset)
    kw = dict(assign_temperature=2.0, max_iterations=10)
    params = list(enc.parameters()) + [centers]
    loss0 = iclap_loss(enc, centers, cb, data, ep, **kw).loss
    loss0.backward()
    gnorm = torch.sqrt(sum((p.grad**2).sum() for p in params))
    with torch.no_grad():
        for p in params:
            p -= 1e-3 / gnorm * p.grad
    loss1 = iclap_loss(enc, centers, cb, data, ep, **kw).loss
    assert float(loss1.detach()) < float(loss0.detach())


def test_loss_bad_arguments(dataset):
    data, enc, cb, centers, _, ep = _setup(dataset)
    with pytest.raises(ValueError, match="assign_temperature"):
        iclap_loss(enc, centers, cb, data, ep, assign_temperature=0)
    with pytest.raises(ValueError, match="tau"):
        iclap_loss(enc, centers, cb, data, ep, tau=-1)
    with pytest.raises(ValueError, match="queries_per_object"):
        sample_episode(data, np.random.default_rng(0), queries_per_object=0)


@pytest.mark.parametrize("loss", ["iclap_loss", "nn_loss"])
def test_deprecated_temperature_alias_warns_and_equals_assign_temperature(dataset, loss):
    data, enc, cb, centers, _, ep = _setup(dataset)
    fn = getattr(training, loss)
    kw = dict(max_iterations=5) if loss == "iclap_loss" else {}
    with torch.no_grad():
        new = fn(enc, centers, cb, data, ep, assign_temperature=0.7, **kw)
        with pytest.warns(DeprecationWarning, match="assign_temperature"):
            old = fn(enc, centers, cb, data, ep, temperature=0.7, **kw)
        other = fn(enc, centers, cb, data, ep, assign_temperature=3.0, **kw)
    assert torch.equal(old.errors, new.errors) and float(old.loss) == float(new.loss)
    assert float(other.loss) != float(new.loss)  # the value reaches the soft assignment
    with pytest.warns(DeprecationWarning), pytest.raises(TypeError, match="not both"):
        fn(enc, centers, cb, data, ep, assign_temperature=0.5, temperature=0.7, **kw)


def test_episode_holds_out_one_training_exploration_per_object(dataset):
    data = prepare_readings(dataset.explorations)
    ep = sample_episode(
        data, np.random.default_rng(3), queries_per_object=2, min_touches=2, max_touches=5, max_reference_readings=20
    )
    for ci, c in enumerate(ep.classes):
        ref = ep.reference_rows[ci]
        assert len(ref) <= 20
        assert bool((data.object_ids[ref] == c).all())
        assert not bool((data.exploration_index[ref] == ep.pseudo_test[c]).any())
    for rows, lab in zip(ep.query_rows, ep.query_labels):
        c = ep.classes[int(lab)]
        assert bool((data.object_ids[rows] == c).all())
        assert bool((data.exploration_index[rows] == ep.pseudo_test[c]).all())
        assert 2 <= len(rows) <= 5 and len(set(rows.tolist())) == len(rows)


# ----------------------------------------------------------------------------- checkpoints


def test_checkpoint_round_trip(tmp_path, dataset):
    data, enc, cb, centers, _, _ = _setup(dataset)
    path = save_checkpoint(tmp_path / "c.pt", enc, {"centers": centers, "step": 7}, {"note": "x"})
    raw = torch.load(path, weights_only=True)  # weights_only-safe content
    assert raw["step"] == 7 and torch.equal(raw["centers"], centers.detach())
    assert json.loads(checkpoint_config_path(path).read_text())["encoder"] == enc.config()
    enc2, payload, cfg = load_checkpoint(path)
    assert cfg["note"] == "x"
    imgs = data.images
    assert torch.equal(enc2(imgs), enc.eval()(imgs))
    e = dataset.explorations[0]
    desc = get_descriptor("learned", checkpoint=str(path))
    assert isinstance(desc, LearnedDescriptor) and desc.dim == 6
    expected = enc(preprocess(e.frames, e.baseline, 4095))
    assert torch.equal(desc(e.frames, e.baseline, 4095), expected.detach())
    with pytest.raises(ValueError, match="checkpoint"):
        LearnedDescriptor(checkpoint=str(tmp_path / "missing.pt"))
    with pytest.raises(ValueError, match="weights_only"):
        save_checkpoint(tmp_path / "bad.pt", enc, {"obj": object()})


def test_resume_continues_exactly_from_the_saved_step(tmp_path, dataset):
    train, _ = fold_split(dataset.explorations, 0)
    cfg = _tiny_config(steps=4, checkpoint_every=2, validate_every=4)
    full = train_fold(train, tmp_path / "full", cfg, fold=0, progress=False, tensorboard=False)
    # a run "interrupted" after step 2: its last checkpoint is the full run's step-2 checkpoint
    part = tmp_path / "part" / "checkpoints"
    part.mkdir(parents=True)
    for suffix in ("", ".json"):
        shutil.copy(tmp_path / "full" / "checkpoints" / f"step_000002.pt{suffix}", part / f"last.pt{suffix}")
    resumed = train_fold(train, tmp_path / "part", cfg, fold=0, resume=True, progress=False, tensorboard=True)
    assert [h["step"] for h in resumed.history] == [1, 2, 3, 4]
    assert resumed.history[:2] == full.history[:2]
    assert [h["loss"] for h in resumed.history] == pytest.approx([h["loss"] for h in full.history], rel=1e-5)
    a, pa, _ = load_checkpoint(full.checkpoint)
    b, pb, _ = load_checkpoint(resumed.checkpoint)
    assert pb["step"] == 4
    for (k, va), vb in zip(a.state_dict().items(), b.state_dict().values()):
        assert torch.allclose(va, vb, atol=1e-6), k
    assert torch.allclose(pa["centers"], pb["centers"], atol=1e-6)
    assert list((tmp_path / "part" / "tb").iterdir())  # TensorBoard events written
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    ea = EventAccumulator(str(tmp_path / "part" / "tb"))
    ea.Reload()
    assert [e.step for e in ea.Scalars("loss/train")] == [3, 4]  # the resumed steps, none purged
    with pytest.raises(ValueError, match="resume"):  # other explorations than the checkpoint's
        train_fold(train[:-1], tmp_path / "part", cfg, fold=0, resume=True, progress=False, tensorboard=False)


# ----------------------------------------------------------------------------- fold safety


def test_training_never_sees_the_test_fold(tmp_path, dataset, monkeypatch):
    seen = {}
    real = training.trainer.train_fold

    def spy(explorations, out_dir, config=None, *, fold=None, **kw):
        seen[fold] = sorted((e.object_id, e.index) for e in explorations)
        return real(explorations, out_dir, config, fold=fold, **kw)

    monkeypatch.setattr(training.trainer, "train_fold", spy)
    runs = train_folds(dataset, tmp_path, _tiny_config(steps=1), progress=False, tensorboard=False)
    assert sorted(seen) == [0, 1, 2]
    for f, used in seen.items():
        expected = sorted((e.object_id, e.index) for e in dataset.explorations if e.index != f)
        assert used == expected
        recorded = json.loads(checkpoint_config_path(runs[f].checkpoint).read_text())
        assert sorted(map(tuple, recorded["train_explorations"])) == expected and recorded["fold"] == f
    with pytest.raises(ValueError, match="held-out fold"):
        real(dataset.explorations, tmp_path / "x", _tiny_config(steps=1), fold=0, progress=False, tensorboard=False)

    ckpts = {f: str(r.checkpoint) for f, r in runs.items()}
    base = ICLAPRecognizer(descriptor="learned", k=4, n_init=1)
    wrapper = FoldCheckpointRecognizer(base, ckpts)
    train1, test1 = fold_split(dataset.explorations, 1)
    wrapper.fit(train1)
    assert wrapper.fold_ == 1 and wrapper.checkpoint_ == ckpts[1]
    assert wrapper.predict([e.subset([0, 1, 2]) for e in test1]).shape == (3,)
    # a checkpoint trained on every exploration (test fold included) is refused
    leaky = train_fold(
        dataset.explorations, tmp_path / "leaky", _tiny_config(steps=1), progress=False, tensorboard=False
    )
    with pytest.raises(ValueError, match="test readings"):
        FoldCheckpointRecognizer(base, {**ckpts, 1: str(leaky.checkpoint)}).fit(train1)
    # same (object_id, index) pairs but other readings (e.g. a re-simulated dataset) are refused too
    altered = [
        Exploration(e.object_id, e.index, e.frames // 2, e.positions, baseline=e.baseline) if i == 0 else e
        for i, e in enumerate(train1)
    ]
    with pytest.raises(ValueError, match="other data"):
        FoldCheckpointRecognizer(base, ckpts).fit(altered)
    with pytest.raises(ValueError, match="exactly one"):
        FoldCheckpointRecognizer(base, ckpts).fit(dataset.explorations)
    # and the protocol runs with per-fold checkpoints
    res = leave_one_out(
        dataset,
        learned_recognizers(ckpts, k=4, n_init=1, label_sources=("kmeans", "trained")),
        touches=[3],
        repeats=2,
        progress=False,
    )
    assert set(res.rates()) == {"iclap/learned", "iclap/learned_trained", "bow/learned"}
    # the trained-codebook recognizer goes through the same fold checks
    trained = TrainedCodebookICLAPRecognizer(k=4, n_init=1, label_scale=1.0)
    with pytest.raises(ValueError, match="test readings"):
        FoldCheckpointRecognizer(trained, {**ckpts, 1: str(leaky.checkpoint)}).fit(train1)
    with pytest.raises(ValueError, match="label_sources"):
        learned_recognizers(ckpts, label_sources=("nope",))


def test_learned_descriptor_in_iclap_recognizer_fit_predict_save_load(tmp_path, dataset):
    data, enc, cb, centers, _, _ = _setup(dataset)
    path = save_checkpoint(tmp_path / "enc.pt", enc, {"centers": centers})
    train, test = fold_split(dataset.explorations, 2)
    rec = ICLAPRecognizer(descriptor="learned", descriptor_params={"checkpoint": str(path)}, k=4, n_init=1).fit(train)
    sets = [e.subset(np.arange(6)) for e in test]
    pred = rec.predict(sets)
    assert pred.shape == (3,) and set(pred) <= {1, 2, 3}
    saved = rec.save(tmp_path / "rec.npz")
    back = load_recognizer(saved)
    assert back.descriptor_params == {"checkpoint": str(path)}
    np.testing.assert_allclose(back.decision_function(sets), rec.decision_function(sets), rtol=1e-6)


def test_nn_loss_matches_naive_nearest_neighbour_and_has_gradients(dataset):
    from scipy.spatial import cKDTree

    data, enc, cb, centers, emb, ep = _setup(dataset, embedding=True)
    out = training.nn_loss(
        enc,
        centers,
        cb,
        data,
        ep,
        assign_temperature=0.5,
        tau=0.05,
        word_embedding=emb,
        match_temperature=1e-4,
        usage_weight=0.1,
    )
    with torch.no_grad():
        f = enc(data.images)
        w = label_coordinates(cb.soft_assign(f, 0.5, centers=centers), 1.0, emb)
        pts = torch.cat([data.positions.to(w.dtype), w], 1).double().numpy()
    trees = [cKDTree(pts[r.numpy()]) for r in ep.reference_rows]
    naive = np.array([[np.mean(t.query(pts[q.numpy()])[0] ** 2) for t in trees] for q in ep.query_rows])
    naive /= np.linalg.norm(naive, axis=1, keepdims=True)
    np.testing.assert_allclose(out.errors.detach().double().numpy(), naive, rtol=1e-3, atol=1e-4)
    expected = torch.nn.functional.cross_entropy(-torch.as_tensor(naive) / 0.05, ep.query_labels)
    assert abs(float(out.recognition.detach()) - float(expected)) < 1e-2
    out.loss.backward()
    for name, p in list(enc.named_parameters()) + [("centers", centers), ("embedding", emb)]:
        assert p.grad is not None and torch.isfinite(p.grad).all() and p.grad.abs().sum() > 0, name
    with pytest.raises(ValueError, match="match_temperature"):
        training.nn_loss(enc, centers, cb, data, ep, match_temperature=0.0)
    for bad in (-1.0, float("nan")):  # used to be ignored silently (iclap_loss refused them)
        with pytest.raises(ValueError, match="usage_weight: expected a number >= 0"):
            training.nn_loss(enc, centers, cb, data, ep, usage_weight=bad)


def test_nn_objective_and_cosine_schedule_train(tmp_path, dataset):
    train, _ = fold_split(dataset.explorations, 0)
    run = train_fold(
        train,
        tmp_path / "nn",
        _tiny_config(steps=2, objective="nn", lr_schedule="cosine", label_mode="embedding"),
        fold=0,
        progress=False,
        tensorboard=False,
    )
    assert run.step == 2 and all(np.isfinite(h["loss"]) for h in run.history)
    with pytest.raises(ValueError, match="objective"):
        _tiny_config(objective="nope").validate()
    with pytest.raises(ValueError, match="lr_schedule"):
        _tiny_config(lr_schedule="nope").validate()


# ----------------------------------------------------------------------------- trained-codebook iCLAP


def _trained_checkpoint(tmp_path, dataset, embedding: bool):
    data, enc, cb, centers, emb, _ = _setup(dataset, embedding=embedding)
    with torch.no_grad():  # move the trained centres away from the k-means ones, as training does
        centers.add_(torch.randn(centers.shape, generator=torch.Generator().manual_seed(3)) * 0.5)
    state = {"centers": centers.detach(), "codebook": cb.state_dict()}
    if embedding:
        state["word_embedding"] = emb.detach()
    return save_checkpoint(tmp_path / f"enc_{int(embedding)}.pt", enc, state), data, enc, cb, centers.detach(), emb


@pytest.mark.parametrize("source", ["trained", "trained_soft", "embedding"])
def test_trained_codebook_iclap_uses_the_checkpoint_centres_and_embedding(tmp_path, dataset, source, fresh_load):
    path, data, enc, cb, centers, emb = _trained_checkpoint(tmp_path, dataset, embedding=source == "embedding")
    train, test = fold_split(dataset.explorations, 2)
    rec = TrainedCodebookICLAPRecognizer(
        descriptor="learned",
        descriptor_params={"checkpoint": str(path)},
        label_source=source,
        word_temperature=0.7,
        label_scale=0.5,
        n_init=1,
    ).fit(train)
    # independent reference: numpy nearest centre / softmax in the standardised space of the checkpoint's codebook
    frames = np.concatenate([e.frames for e in train]).astype(np.float64)
    base = np.concatenate([np.broadcast_to(e.baseline, e.frames.shape) for e in train]).astype(np.float64)
    with torch.no_grad():
        f = enc(torch.as_tensor(np.clip(frames - base, 0, None) / 4095, dtype=torch.float32)).double().numpy()
    mu, sd = cb.mean_.numpy(), cb.scale_.numpy()
    d2 = (((f - mu) / sd)[:, None, :] - ((centers.double().numpy() - mu) / sd)[None]) ** 2
    d2 = d2.sum(-1)
    if source == "trained":
        w = (d2.argmin(1) + 1.0)[:, None]
    else:
        p = np.exp(-(d2 - d2.min(1, keepdims=True)) / 0.7)
        p /= p.sum(1, keepdims=True)
        w = (
            (p @ np.arange(1, p.shape[1] + 1))[:, None]
            if source == "trained_soft"
            else p @ emb.detach().double().numpy()
        )
    ids = np.concatenate([[e.object_id] * len(e) for e in train])
    for m, oid in enumerate(rec.classes_):
        n = int(rec.reference_lengths_[m])
        cloud = rec.reference_clouds_[m, :n].double().numpy()
        assert cloud.shape[1] == 3 + w.shape[1]
        np.testing.assert_allclose(cloud[:, 3:], 0.5 * w[ids == oid], rtol=1e-4, atol=1e-4)
    sets = [e.subset(np.arange(6)) for e in test]
    assert rec.predict(sets).shape == (3,)
    back = load_recognizer(rec.save(tmp_path / f"rec_{source}.npz"))
    assert isinstance(back, TrainedCodebookICLAPRecognizer)
    np.testing.assert_allclose(back.decision_function(sets), rec.decision_function(sets), rtol=1e-6)
    if source == "embedding":  # a fresh process that imported only the recognizers' base finds the class
        name, dec, before = fresh_load(tmp_path / f"rec_{source}.npz", sets)
        assert name == "TrainedCodebookICLAPRecognizer" and "iclap_torch.recognizers.trained" not in before
        np.testing.assert_allclose(dec, rec.decision_function(sets), rtol=1e-6)


def test_trained_codebook_iclap_bad_arguments_and_auto_scale(tmp_path, dataset):
    path, *_ = _trained_checkpoint(tmp_path, dataset, embedding=False)
    train, _ = fold_split(dataset.explorations, 0)
    kw = dict(descriptor="learned", descriptor_params={"checkpoint": str(path)}, n_init=1)
    with pytest.raises(ValueError, match="label_source"):
        TrainedCodebookICLAPRecognizer(label_source="nope", **kw).fit(train)
    with pytest.raises(ValueError, match="embedding"):
        TrainedCodebookICLAPRecognizer(label_source="embedding", **kw).fit(train)
    rec = TrainedCodebookICLAPRecognizer(
        label_source="trained",
        label_scale="auto",
        label_scale_grid=(0.1, 1.0),
        label_scale_touches=(3,),
        label_scale_draws=1,
        **kw,
    ).fit(train)
    assert rec.label_scale_ in (0.1, 1.0) and set(rec.label_scale_scores_) == {0.1, 1.0}
    assert rec.word_temperature_ == 0.5  # no history: the default final temperature


# ----------------------------------------------------------------------------- Hydra entry point


def test_train_features_hydra_config_runs_train_and_evaluation(tmp_path, dataset):
    from pathlib import Path

    from hydra import compose, initialize_config_dir

    from iclap_torch.data import save_dataset
    from iclap_torch.runtime import load_script

    root = Path(__file__).resolve().parent.parent
    save_dataset(dataset, tmp_path / "data")
    overrides = [
        "dataset=recorded",
        f"dataset.path={tmp_path / 'data'}",
        f"out_dir={tmp_path / 'run'}",
        "progress=false",
        "train.steps=2",
        "train.k=4",
        "train.embedding_dim=6",
        "train.channels=[4,8]",
        "train.hidden=12",
        "train.queries_per_object=2",
        "train.max_touches=6",
        "train.max_iterations=5",
        "train.n_init=1",
        "train.validate_every=2",
        "evaluate.k=4",
        "evaluate.n_init=1",
        "evaluate.touches=[2,4]",
        "evaluate.repeats=2",
        "evaluate.compare=[raw]",
        "evaluate.label_scale=1.0",
        "evaluate.label_sources=[kmeans,trained]",
    ]
    with initialize_config_dir(config_dir=str(root / "conf"), version_base="1.3"):
        cfg = compose(config_name="train_features", overrides=overrides)
        learned_cfg = compose(config_name="train_features", overrides=["+descriptor=learned"])
    assert learned_cfg.descriptor.name == "learned"
    mod = load_script(root / "experiments" / "train_features.py", "experiments_train_features")
    out = mod.run(cfg, tmp_path / "run")
    assert set(out["checkpoints"]) == {0, 1, 2}
    assert set(out["rates"]) == {"iclap/learned", "iclap/learned_trained", "bow/learned", "iclap/raw", "bow/raw", "icp"}
    assert "learned" in (tmp_path / "run" / "table1.md").read_text()
    for f in range(3):
        assert (tmp_path / "run" / f"fold_{f}" / "encoder.pt").is_file()
        assert list((tmp_path / "run" / f"fold_{f}" / "tb").iterdir())


def test_an_interrupted_run_resumes_with_every_scalar_and_tuple_settings(tmp_path, dataset):
    """Resume used to purge the checkpoint step's scalars (logged at step + 1) and to refuse a config whose
    channels were a tuple (the checkpoint stores a list)."""
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    train, _ = fold_split(dataset.explorations, 0)
    cfg = _tiny_config(steps=4, checkpoint_every=2, validate_every=1, channels=(4, 8))

    def crash(step, state):
        if step == 3:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        train_fold(train, tmp_path, cfg, fold=0, progress=False, tensorboard=True, callback=crash)
    train_fold(train, tmp_path, cfg, fold=0, resume=True, progress=False, tensorboard=True)
    ea = EventAccumulator(str(tmp_path / "tb"))
    ea.Reload()
    assert [e.step for e in ea.Scalars("loss/train")] == [1, 2, 3, 4]
