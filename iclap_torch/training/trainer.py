"""Training loop of the learned tactile features, one leave-one-out fold at a time.

``train_fold(train_explorations, out_dir, TrainConfig(...), fold=f)`` trains
a :class:`~iclap_torch.features.learned.TactileEncoder` together with the
codebook centres (and, with ``label_mode="embedding"``, a word embedding)
by Adam on :func:`~iclap_torch.training.loss.iclap_loss` over episodes drawn
from the training explorations only. ``train_folds(dataset, ...)`` runs the
paper's folds: fold f trains on every exploration whose index is not f.

Everything random is derived from (seed, fold, step), so a run resumed from
its last checkpoint (``resume=True``) continues exactly as if uninterrupted.

Files under ``out_dir``: ``checkpoints/step_<n>.pt`` (+ ``.json``) at step 0
(the untrained encoder) and every ``checkpoint_every`` steps, ``checkpoints/last.pt`` (the resume point),
``encoder.pt`` (the final checkpoint, for ``LearnedDescriptor``), and
TensorBoard events in ``tb/`` (``loss/train``, ``loss/recognition``, ``rate/train``, ``grad_norm``,
``temperature``, ``codebook/usage_entropy`` and, with validation, ``val/loss``, ``val/loss_hard``,
``val/rate_soft``, ``val/rate_hard``).
"""

from __future__ import annotations

import json
import math
import shutil
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, NamedTuple, cast

import numpy as np
import torch

from ..codebook import Codebook
from ..data import Exploration, TactileDataset
from ..data.folds import exploration_digest, fold_split
from ..features.learned import TactileEncoder, load_checkpoint, save_checkpoint
from .episodes import ReadingData, prepare_readings, sample_episode
from .loss import LABEL_MODES, OBJECTIVES, iclap_loss, nn_loss

__all__ = ["TrainConfig", "FoldTraining", "TrainState", "train_fold", "train_folds", "temperature_at"]


@dataclass
class TrainConfig:
    """Settings of :func:`train_fold` (plain values: JSON and Hydra friendly).

    Attributes:
        steps: Adam steps (one episode each).
        lr: Adam learning rate.
        k: dictionary size (codebook words).
        embedding_dim, channels, hidden, input_gain: the TactileEncoder.
        label_mode: ``"expectation"`` (4-D clouds, w = E[label + 1]) or
            ``"embedding"`` ((3 + word_dim)-D clouds, learned word embedding).
        word_dim: e, size of the word embedding (``label_mode="embedding"``).
        label_scale: mm per label unit (use the evaluation's value).
        temperature_start, temperature_end: soft-assignment temperature,
            annealed geometrically over the steps.
        tau: softmin temperature over the normalised ICP errors.
        usage_weight: weight of the word-usage (anti-collapse) term of the loss.
        max_grad_norm: gradients are clipped to this total norm.
        queries_per_object, min_touches, max_touches, max_reference_readings:
            episode sampling (:func:`~iclap_torch.training.sample_episode`).
        transform, max_iterations: ICP settings of the loss.
        augment: random 180-degree rotations / flips of the training images.
        checkpoint_every, validate_every: in steps (the last step always does both).
        validation_episodes: fixed episodes (from the training explorations)
            for the validation rates.
        seed: seed of initialisation, episodes and augmentation.
        full_scale: sensor full scale in counts; None (default): the training
            explorations' sensor's (``Exploration.sensor``), 4095 if they carry none.
        n_init: k-means restarts of the initial codebook.
        objective: ``"icp"`` (:func:`~iclap_torch.training.loss.iclap_loss`,
            through the batched ICP) or ``"nn"`` (:func:`~iclap_torch.training.loss.nn_loss`,
            soft nearest-neighbour errors at identity alignment: cheaper, so
            episodes can hold many more queries). Validation always uses the ICP.
        match_temperature: soft-minimum temperature of ``objective="nn"``.
        lr_schedule: ``"constant"`` or ``"cosine"`` (lr * (1 + cos(pi * step / steps)) / 2).
    """

    steps: int = 200
    lr: float = 1e-3
    k: int = 50
    embedding_dim: int = 16
    channels: list = field(default_factory=lambda: [8, 16, 16])
    hidden: int = 32
    input_gain: float = 4.0
    label_mode: str = "expectation"
    word_dim: int = 2
    label_scale: float = 1.0
    temperature_start: float = 10.0
    temperature_end: float = 0.5
    tau: float = 0.02
    usage_weight: float = 0.1
    max_grad_norm: float = 5.0
    queries_per_object: int = 4
    min_touches: int = 3
    max_touches: int = 20
    max_reference_readings: int | None = None
    transform: str = "se3"
    max_iterations: int = 10
    augment: bool = True
    checkpoint_every: int = 50
    validate_every: int = 50
    validation_episodes: int = 2
    seed: int = 0
    full_scale: int | None = None
    n_init: int = 2
    objective: str = "icp"
    match_temperature: float = 1.0
    lr_schedule: str = "constant"

    def validate(self) -> None:
        """Raise ValueError naming the first bad setting."""
        for name in (
            "steps",
            "k",
            "embedding_dim",
            "hidden",
            "word_dim",
            "queries_per_object",
            "min_touches",
            "max_touches",
            "checkpoint_every",
            "validate_every",
            "validation_episodes",
            "n_init",
        ):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ValueError(f"{name}: expected an integer >= 1, got {v!r}")
        if not (
            isinstance(self.usage_weight, (int, float)) and math.isfinite(self.usage_weight) and self.usage_weight >= 0
        ):
            raise ValueError(f"usage_weight: expected a number >= 0, got {self.usage_weight!r}")
        for name in ("lr", "temperature_start", "temperature_end", "tau", "label_scale", "input_gain", "max_grad_norm"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"{name}: expected a positive number, got {v!r}")
        if self.label_mode not in LABEL_MODES:
            raise ValueError(f"label_mode: expected one of {LABEL_MODES}, got {self.label_mode!r}")
        if self.objective not in OBJECTIVES:
            raise ValueError(f"objective: expected one of {OBJECTIVES}, got {self.objective!r}")
        if self.lr_schedule not in ("constant", "cosine"):
            raise ValueError(f"lr_schedule: expected 'constant' or 'cosine', got {self.lr_schedule!r}")
        if not (isinstance(self.match_temperature, (int, float)) and self.match_temperature > 0):
            raise ValueError(f"match_temperature: expected a positive number, got {self.match_temperature!r}")
        if self.min_touches > self.max_touches:
            raise ValueError(f"min_touches: {self.min_touches} > max_touches {self.max_touches}")


class TrainState(NamedTuple):
    """The live training state handed to a ``train_fold`` callback (do not modify; copy what you keep).

    Attributes:
        encoder: the TactileEncoder (in eval mode during the callback).
        centers: (k, E) trained word centres (feature units).
        codebook: the Codebook whose standardisation the centres live in.
        word_embedding: (k, e) trained word embedding, or None (expectation labels).
        temperature: soft-assignment temperature of the current step.
    """

    encoder: TactileEncoder
    centers: torch.Tensor
    codebook: Codebook
    word_embedding: torch.Tensor | None
    temperature: float


@dataclass
class FoldTraining:
    """Outcome of :func:`train_fold`.

    Attributes:
        checkpoint: path of the final checkpoint (``out_dir/encoder.pt``).
        step: steps done.
        history: one dict per step (``step``, ``loss``, ``rate``, ``temperature``,
            and ``val_*`` entries on validation steps).
        train_explorations: [(object_id, index)] the encoder was trained on.
        fold: held-out exploration index (None when not a fold run).
    """

    checkpoint: Path
    step: int
    history: list[dict]
    train_explorations: list[tuple[int, int]]
    fold: int | None


def temperature_at(step: int, cfg: TrainConfig) -> float:
    """Soft-assignment temperature at ``step`` (geometric from start to end)."""
    if cfg.steps <= 1:
        return float(cfg.temperature_end)
    a = min(max(step / (cfg.steps - 1), 0.0), 1.0)
    return float(cfg.temperature_start * (cfg.temperature_end / cfg.temperature_start) ** a)


def _stream(cfg: TrainConfig, fold: int | None, *keys: int) -> list[int]:
    return [int(cfg.seed), -1 if fold is None else int(fold), *map(int, keys)]


def _rng(cfg, fold, *keys) -> np.random.Generator:
    return np.random.default_rng([k & 0xFFFFFFFF for k in _stream(cfg, fold, *keys)])


def _torch_gen(cfg, fold, *keys) -> torch.Generator:
    seed = int(np.random.SeedSequence([k & 0xFFFFFFFF for k in _stream(cfg, fold, *keys)]).generate_state(1)[0])
    return torch.Generator().manual_seed(seed)


def _validate(encoder, centers, codebook, data, episodes, cfg, temperature, embedding) -> dict:
    encoder.eval()
    out = {}
    with torch.no_grad():
        args = (encoder, centers, codebook, data)
        kw: dict[str, Any] = dict(
            assign_temperature=temperature,
            tau=cfg.tau,
            label_scale=cfg.label_scale,
            word_embedding=embedding,
            transform=cfg.transform,
            max_iterations=cfg.max_iterations,
        )
        soft = [iclap_loss(*args, ep, **kw) for ep in episodes]
        hard = [iclap_loss(*args, ep, hard=True, **kw) for ep in episodes]
    encoder.train()
    out["val_loss"] = float(np.mean([float(o.loss) for o in soft]))
    out["val_rate_soft"] = float(np.mean([o.accuracy for o in soft]))
    out["val_loss_hard"] = float(np.mean([float(o.loss) for o in hard]))
    out["val_rate_hard"] = float(np.mean([o.accuracy for o in hard]))
    return out


def train_fold(
    explorations: Sequence[Exploration],
    out_dir: str | Path,
    config: TrainConfig | None = None,
    *,
    fold: int | None = None,
    resume: bool = False,
    progress: bool = True,
    tensorboard: bool | str | Path = True,
    callback: Callable[[int, TrainState], dict[str, Any] | None] | None = None,
    validate: bool = True,
) -> FoldTraining:
    """Train the encoder, codebook centres (and word embedding) on training explorations.

    Args:
        explorations: the TRAINING explorations only (for a leave-one-out fold
            f: every exploration whose index is not f; see :func:`train_folds`);
            every object needs >= 2 of them.
        out_dir: folder of checkpoints, TensorBoard events and ``encoder.pt``.
        config: :class:`TrainConfig` (defaults if None).
        fold: held-out exploration index, recorded in the checkpoints (and
            checked: no training exploration may have this index).
        resume: continue from ``out_dir/checkpoints/last.pt`` if it exists
            (its settings and training explorations must match).
        progress: tqdm progress bar.
        tensorboard: write TensorBoard events to ``out_dir/tb`` (True), to
            the given folder (a path), or not at all (False).
        callback: called as ``callback(step, TrainState)`` after every
            validation step (every ``validate_every`` steps and the last);
            it may return a dict of scalars (logged to TensorBoard under
            ``callback/<name>``, and recorded in the history) with the key
            ``"stop"`` true to end training early (e.g. early stopping on
            held-out explorations). Its state is live: copy what it keeps.
        validate: run the built-in validation on fixed episodes of the
            training readings (``val_*`` entries of the history).

    Returns:
        :class:`FoldTraining`.
    """
    cfg = config or TrainConfig()
    if not isinstance(cfg, TrainConfig):
        raise ValueError(f"config: expected a TrainConfig, got {type(cfg).__name__}")
    cfg.validate()
    exps = list(explorations)
    if fold is not None and any(e.index == int(fold) for e in exps):
        raise ValueError(f"explorations: contain exploration index {fold}, the held-out fold")
    from ..data.dataset import resolve_full_scale

    data: ReadingData = prepare_readings(exps, resolve_full_scale(exps, cfg.full_scale))
    keys = [list(k) for k in data.explorations]
    out_dir = Path(out_dir)
    ckpt_dir = out_dir / "checkpoints"
    last = ckpt_dir / "last.pt"
    rows, cols = data.images.shape[1:]
    meta: dict[str, Any] = {
        "fold": None if fold is None else int(fold),
        "train_explorations": keys,
        "train_digests": [exploration_digest(e) for e in exps],
        "train": asdict(cfg),
    }

    history: list[dict] = []
    if resume and last.is_file():
        encoder, payload, old = load_checkpoint(last)
        if (
            old.get("train_explorations") != keys
            or old.get("fold") != meta["fold"]
            or old.get("train_digests", meta["train_digests"]) != meta["train_digests"]
        ):
            raise ValueError(f"resume: {last} was trained on other explorations or another fold")
        now = json.loads(json.dumps(meta["train"]))  # as the checkpoint stores it: tuples are lists there
        if {k: v for k, v in old.get("train", {}).items() if k != "steps"} != {
            k: v for k, v in now.items() if k != "steps"
        }:
            raise ValueError(f"resume: {last} has other training settings than config (only steps may change)")
        encoder.train()
        codebook = Codebook.from_state_dict(payload["codebook"])
        centers = torch.nn.Parameter(payload["centers"].clone())
        embedding = torch.nn.Parameter(payload["word_embedding"].clone()) if "word_embedding" in payload else None
        start = int(payload["step"])
        history = list(old.get("history", []))[:start]
    else:
        torch.manual_seed(int(cfg.seed))
        encoder = TactileEncoder(cfg.embedding_dim, cfg.channels, cfg.hidden, rows, cols, cfg.input_gain)
        encoder.calibrate(data.images)
        with torch.no_grad():
            f0 = encoder(data.images)
        codebook = Codebook(k=cfg.k, seed=cfg.seed, n_init=cfg.n_init).fit(f0)
        centers = torch.nn.Parameter(codebook.cluster_centers_.to(torch.float32).clone())
        embedding = None
        if cfg.label_mode == "embedding":
            g = _torch_gen(cfg, fold, 0x5EED)
            e0 = torch.randn(cfg.k, cfg.word_dim, generator=g) * (cfg.k / 6.0)
            e0[:, 0] = torch.arange(1, cfg.k + 1, dtype=torch.float32)  # starts as the expectation label
            embedding = torch.nn.Parameter(e0)
        start, payload = 0, None
    params = list(encoder.parameters()) + [centers] + ([embedding] if embedding is not None else [])
    opt = torch.optim.Adam(params, lr=cfg.lr)
    if payload is not None:
        opt.load_state_dict(payload["optimizer"])

    val_rng = _rng(cfg, fold, 0x7FFFFFFF)
    val_eps = (
        [
            sample_episode(
                data, val_rng, cfg.queries_per_object, cfg.min_touches, cfg.max_touches, cfg.max_reference_readings
            )
            for _ in range(cfg.validation_episodes)
        ]
        if validate
        else []
    )
    writer = None
    if tensorboard is not False and tensorboard is not None:
        from torch.utils.tensorboard import SummaryWriter

        tb_dir = out_dir / "tb" if tensorboard is True else Path(tensorboard)
        # scalars are logged at step + 1: the checkpoint's own step was logged before the interruption
        writer = SummaryWriter(log_dir=str(tb_dir), purge_step=start + 1 if start else None)

    def save(step: int) -> Path:
        state = {
            "step": step,
            "centers": centers.detach().clone(),
            "optimizer": opt.state_dict(),
            "codebook": codebook.state_dict(),
        }
        if embedding is not None:
            state["word_embedding"] = embedding.detach().clone()
        conf = dict(meta, step=step, history=history)
        p = save_checkpoint(ckpt_dir / f"step_{step:06d}.pt", encoder, state, conf)
        save_checkpoint(last, encoder, state, conf)
        return p

    if start == 0:
        save(0)  # the untrained (calibrated) encoder: a baseline for what training adds

    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=cfg.steps, initial=start, desc=f"train fold {fold}", unit="step")
    try:
        encoder.train()
        for step in range(start, cfg.steps):
            temp = temperature_at(step, cfg)
            ep = sample_episode(
                data,
                _rng(cfg, fold, step),
                cfg.queries_per_object,
                cfg.min_touches,
                cfg.max_touches,
                cfg.max_reference_readings,
            )
            if cfg.lr_schedule == "cosine":
                for group in opt.param_groups:
                    group["lr"] = cfg.lr * 0.5 * (1.0 + math.cos(math.pi * step / cfg.steps))
            common: dict[str, Any] = dict(
                assign_temperature=temp,
                tau=cfg.tau,
                label_scale=cfg.label_scale,
                word_embedding=embedding,
                augment=cfg.augment,
                usage_weight=cfg.usage_weight,
                generator=_torch_gen(cfg, fold, step),
            )
            if cfg.objective == "nn":
                out = nn_loss(encoder, centers, codebook, data, ep, match_temperature=cfg.match_temperature, **common)
            else:
                out = iclap_loss(
                    encoder,
                    centers,
                    codebook,
                    data,
                    ep,
                    transform=cfg.transform,
                    max_iterations=cfg.max_iterations,
                    **common,
                )
            opt.zero_grad()
            out.loss.backward()
            gnorm = float(torch.nn.utils.clip_grad_norm_(params, cfg.max_grad_norm))
            opt.step()
            rec = {
                "step": step + 1,
                "loss": float(out.loss.detach()),
                "recognition_loss": float(out.recognition.detach()),
                "rate": out.accuracy,
                "temperature": temp,
                "usage_entropy": float(out.usage_entropy.detach()),
                "grad_norm": gnorm,
            }
            done = step + 1
            stop = False
            if done % cfg.validate_every == 0 or done == cfg.steps:
                if validate:
                    rec.update(_validate(encoder, centers, codebook, data, val_eps, cfg, temp, embedding))
                if callback is not None:
                    encoder.eval()
                    extra: dict[str, Any] = (
                        callback(done, TrainState(encoder, centers, codebook, embedding, temp)) or {}
                    )
                    encoder.train()
                    stop = bool(extra.pop("stop", False))
                    rec.update({f"callback_{k}": float(v) for k, v in extra.items()})
            history.append(rec)
            if writer is not None:
                writer.add_scalar("loss/train", rec["loss"], done)
                writer.add_scalar("rate/train", rec["rate"], done)
                writer.add_scalar("temperature", temp, done)
                writer.add_scalar("loss/recognition", rec["recognition_loss"], done)
                writer.add_scalar("codebook/usage_entropy", rec["usage_entropy"], done)
                writer.add_scalar("grad_norm", gnorm, done)
                for k in ("val_loss", "val_loss_hard", "val_rate_soft", "val_rate_hard"):
                    if k in rec:
                        writer.add_scalar(k.replace("val_", "val/"), rec[k], done)
                for k, v in rec.items():
                    if k.startswith("callback_"):
                        writer.add_scalar("callback/" + k[len("callback_") :], v, done)
            if done % cfg.checkpoint_every == 0 or done == cfg.steps or stop:
                save(done)
            if bar is not None:
                bar.update(1)
                bar.set_postfix(loss=f"{rec['loss']:.3f}", rate=f"{rec['rate']:.2f}")
            if stop:
                break
    finally:
        if bar is not None:
            bar.close()
        if writer is not None:
            writer.close()
    final = out_dir / "encoder.pt"
    shutil.copy2(last, final)
    shutil.copy2(last.with_name(last.name + ".json"), final.with_name(final.name + ".json"))
    steps_done = int(history[-1]["step"]) if history else start
    train_keys = cast("list[tuple[int, int]]", [tuple(k) for k in keys])  # (object_id, index) pairs
    return FoldTraining(final, max(start, steps_done), history, train_keys, meta["fold"])


def train_folds(
    dataset: TactileDataset,
    out_dir: str | Path,
    config: TrainConfig | None = None,
    *,
    folds: Sequence[int] | None = None,
    resume: bool = False,
    progress: bool = True,
    tensorboard: bool = True,
) -> dict[int, FoldTraining]:
    """Train one encoder per leave-one-out fold (fold f: explorations with index != f).

    Args:
        dataset: the whole dataset; the test explorations of fold f are
            removed here, before anything reaches :func:`train_fold`.
        out_dir: fold f writes into ``out_dir/fold_<f>``.
        config, resume, progress, tensorboard: as for :func:`train_fold`.
        folds: held-out exploration indices (default: all of the dataset).

    Returns:
        {fold: FoldTraining}; ``{f: r.checkpoint}`` is the ``fold_checkpoints``
        mapping of :class:`~iclap_torch.evaluation.FoldCheckpointRecognizer`.
    """
    if not isinstance(dataset, TactileDataset):
        raise ValueError(f"dataset: expected a TactileDataset, got {type(dataset).__name__}")
    all_folds = dataset.exploration_indices()
    folds = all_folds if folds is None else [int(f) for f in folds]
    bad = [f for f in folds if f not in all_folds]
    if bad:
        raise ValueError(f"folds: {bad} are not exploration indices of the dataset {all_folds}")
    out = {}
    for f in folds:
        train, _ = fold_split(dataset.explorations, f)
        out[f] = train_fold(
            train,
            Path(out_dir) / f"fold_{f}",
            config,
            fold=f,
            resume=resume,
            progress=progress,
            tensorboard=tensorboard,
        )
    return out
