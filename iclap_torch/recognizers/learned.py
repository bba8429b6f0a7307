"""iCLAP with learned tactile labels, trained in ``fit``: one scikit-learn estimator.

:class:`LearnedICLAPRecognizer` ``fit(explorations)`` trains a
:class:`~iclap_torch.features.learned.TactileEncoder`, the codebook centres
and a (k, e) word embedding through the differentiable iCLAP loss
(:func:`~iclap_torch.training.train_fold`) on exactly the explorations it is
given, then recognises like :class:`~iclap_torch.recognizers.ICLAPRecognizer`
with (3 + e)-D points (x, y, z, label_scale * soft_assign(f) @ W).

Inner validation split: the explorations with index ``validation_index``
(default: the largest index present) are held out of the training episodes.
Every ``validate_every`` steps the current model registers test sets drawn
from them (``validation_touches`` readings, ``validation_draws`` draws per
exploration and m) against references built from the other explorations,
for every ``label_scale_grid`` value; the best validation rate picks the
step (early stopping, with ``patience``) and ``label_scale_``. The
``predict_proba`` temperature is fitted on the same held-out explorations
(lowest NLL). The final references are built from all explorations.

The fitted model lives in memory and saves to one ``.npz`` file (encoder
weights, codebook, embedding, references and settings as arrays + JSON; no
pickles, no external paths) that :func:`~iclap_torch.recognizers.load_recognizer`
and ``iclap recognize --model`` load in a fresh process.
"""

from __future__ import annotations

import copy
import json
import tempfile
from collections.abc import Sequence
from dataclasses import fields
from typing import Any

import numpy as np
import torch

from ..codebook import Codebook
from ..data import Exploration, TactileDataset
from ..data.folds import exploration_digest, exploration_indices, inner_draws
from ..features import preprocess
from ..features.learned import TactileEncoder
from ..training import TrainConfig, train_fold
from ..training.loss import label_coordinates
from .base import check_counts, check_explorations
from .registration import ICLAPRecognizer

__all__ = ["LearnedICLAPRecognizer"]

#: TrainConfig fields that are estimator parameters of the same name
_TRAIN_PARAMS = (
    "steps",
    "lr",
    "k",
    "embedding_dim",
    "channels",
    "hidden",
    "input_gain",
    "label_mode",
    "word_dim",
    "temperature_start",
    "temperature_end",
    "tau",
    "usage_weight",
    "max_grad_norm",
    "queries_per_object",
    "min_touches",
    "max_touches",
    "max_reference_readings",
    "objective",
    "match_temperature",
    "lr_schedule",
    "augment",
    "n_init",
)


class LearnedICLAPRecognizer(ICLAPRecognizer):
    """iCLAP whose tactile encoder, codebook and word embedding are trained in ``fit``.

    Args:
        steps: Adam steps (one episode each) at most; early stopping may end sooner.
        lr, lr_schedule: Adam learning rate and ``"constant"``/``"cosine"`` schedule.
        k: codebook words.
        embedding_dim, channels, hidden, input_gain: the TactileEncoder.
        label_mode: ``"embedding"`` ((3 + word_dim)-D clouds, learned word
            embedding) or ``"expectation"`` (4-D, E[word + 1]).
        word_dim: e of the word embedding.
        train_label_scale: mm per label unit inside the training loss.
        temperature_start, temperature_end: soft-assignment temperature,
            annealed geometrically (squared standardised distance units); the
            value of the chosen step labels the readings at prediction.
        tau: softmin temperature of the training loss (normalised errors).
        usage_weight, max_grad_norm, augment, n_init: see :class:`~iclap_torch.training.TrainConfig`.
        queries_per_object, min_touches, max_touches, max_reference_readings:
            episode sampling.
        objective: ``"icp"`` (through the batched ICP, ``train_max_iterations``
            iterations) or ``"nn"`` (soft nearest-neighbour surrogate).
        match_temperature: mm^2, for ``objective="nn"``.
        train_max_iterations: ICP iterations inside the training loss.
        validation_index: exploration index held out as validation split (None:
            the largest index present; needs >= 3 distinct indices so that the
            training episodes keep >= 2 explorations per object), or -1: no
            validation split (no early stopping; ``label_scale`` must then be
            a number and ``temperature`` a number or "auto" is refused).
        validate_every: steps between validations.
        patience: stop after this many validations without improvement (None: never).
        validation_touches, validation_draws: the validation test sets.
        label_scale: mm per label unit at recognition, or ``"auto"`` (chosen
            on the validation split from ``label_scale_grid``).
        temperature: ``predict_proba`` softmin temperature or ``"auto"``
            (fitted on the validation split).
        progress: tqdm progress bar during training.
        log_dir: TensorBoard folder (training curves and ``callback/val_rate``),
            or None.
        seed: seed of everything random in ``fit`` (deterministic for a seed).
        transform, init, n_hypotheses, max_iterations, tolerance,
        relative_tolerance, full_scale, device, dtype: as for :class:`ICLAPRecognizer`.

    Fitted attributes: ``classes_``, ``encoder_``, ``codebook_`` (trained
    centres), ``word_embedding_`` ((k, e) or None), ``word_temperature_``,
    ``label_scale_``, ``temperature_``, ``steps_`` (step kept),
    ``history_`` (per-step training records), ``validation_scores_``
    ({step: {label_scale: rate}}), ``train_explorations_`` /
    ``validation_explorations_`` ([(object_id, index)]), ``train_digests_``.
    """

    def __init__(
        self,
        steps: int = 300,
        lr: float = 3e-3,
        lr_schedule: str = "cosine",
        k: int = 50,
        embedding_dim: int = 16,
        channels: tuple = (8, 16, 16),
        hidden: int = 32,
        input_gain: float = 4.0,
        label_mode: str = "embedding",
        word_dim: int = 2,
        train_label_scale: float = 1.0,
        temperature_start: float = 10.0,
        temperature_end: float = 0.5,
        tau: float = 0.02,
        usage_weight: float = 0.1,
        max_grad_norm: float = 5.0,
        queries_per_object: int = 4,
        min_touches: int = 3,
        max_touches: int = 20,
        max_reference_readings: int | None = 100,
        objective: str = "icp",
        match_temperature: float = 1.0,
        train_max_iterations: int = 5,
        augment: bool = True,
        n_init: int = 2,
        validation_index: int | None = None,
        validate_every: int = 100,
        patience: int | None = None,
        validation_touches: tuple = (5, 10),
        validation_draws: int = 3,
        label_scale: float | str = "auto",
        label_scale_grid: tuple = (0.05, 0.1, 0.2, 0.5, 1.0, 2.0, 5.0, 10.0, 20.0),
        temperature: float | str = "auto",
        progress: bool = False,
        log_dir: str | None = None,
        seed: int = 0,
        transform: str = "se3",
        init: str = "identity",
        n_hypotheses: int = 8,
        max_iterations: int = 50,
        tolerance: float = 1e-9,
        relative_tolerance: float = 1e-6,
        full_scale: int | None = None,
        device: str = "cpu",
        dtype: str = "float32",
    ) -> None:
        self._keep_params(locals())

    # ICLAPRecognizer parameters that do not apply (fixed, not estimator parameters)
    descriptor = "learned"
    descriptor_params = None
    soft_labels = None
    standardize = True
    label_scale_touches = (5, 10)
    label_scale_draws = 3

    # -- settings ----------------------------------------------------------------------
    def train_config(self) -> TrainConfig:
        """The :class:`~iclap_torch.training.TrainConfig` of ``fit`` (ValueError naming a bad parameter)."""
        kw = {name: getattr(self, name) for name in _TRAIN_PARAMS}
        kw["channels"] = [int(c) for c in self.channels]
        kw["label_scale"] = self.train_label_scale
        kw["max_iterations"] = self.train_max_iterations
        kw["transform"] = self.transform
        kw["seed"] = self.seed
        kw["full_scale"] = getattr(self, "full_scale_", self.full_scale)
        kw["validate_every"] = self.validate_every
        kw["checkpoint_every"] = max(int(self.steps), 1) if isinstance(self.steps, int) else 1
        kw["validation_episodes"] = 1
        known = {f.name for f in fields(TrainConfig)}
        cfg = TrainConfig(**{k: v for k, v in kw.items() if k in known})
        cfg.validate()
        return cfg

    def _check_learned_params(self):
        if self.patience is not None and (
            isinstance(self.patience, bool) or not isinstance(self.patience, int) or self.patience < 1
        ):
            raise ValueError(f"patience: expected None or an integer >= 1, got {self.patience!r}")
        if (
            isinstance(self.validation_draws, bool)
            or not isinstance(self.validation_draws, int)
            or self.validation_draws < 1
        ):
            raise ValueError(f"validation_draws: expected an integer >= 1, got {self.validation_draws!r}")
        check_counts("validation_touches", self.validation_touches)
        grid = [float(g) for g in self.label_scale_grid]
        if not grid or not all(g > 0 for g in grid):
            raise ValueError(f"label_scale_grid: expected positive numbers, got {self.label_scale_grid!r}")

    # -- features and labels --------------------------------------------------------------
    def _images(self, explorations) -> torch.Tensor:
        return torch.cat([preprocess(e.frames, e.baseline, float(self.full_scale_)) for e in explorations])

    def _embed(self, encoder, images: torch.Tensor) -> torch.Tensor:
        with torch.no_grad():
            return (
                torch.cat([encoder(images[i : i + 65536]) for i in range(0, len(images), 65536)])
                if len(images)
                else images.new_zeros((0, encoder.embedding_dim))
            )

    @staticmethod
    def _labels(feats, codebook, centers, embedding, temperature) -> torch.Tensor:
        """(N,) or (N, e) unscaled float64 label coordinates."""
        p = codebook.soft_assign(
            feats.to(torch.float64), temperature=float(temperature), centers=centers.detach().to(torch.float64)
        )
        w = label_coordinates(p, 1.0, None if embedding is None else embedding.detach().to(torch.float64))
        return w[:, 0] if embedding is None else w

    def _label_values(self, explorations, fitting: bool) -> torch.Tensor:
        if fitting:
            raise RuntimeError("internal: LearnedICLAPRecognizer builds its training labels in fit")
        feats = self._embed(self.encoder_, self._images(explorations))
        return self._labels(
            feats, self.codebook_, self.codebook_.cluster_centers_, self.word_embedding_, self.word_temperature_
        )

    def _points(self, explorations, fitting):
        _, dtype = self._torch()
        return self._stack(explorations, self._label_values(explorations, False) * self.label_scale_, dtype)

    # -- fit --------------------------------------------------------------------------
    def fit(self, explorations: Sequence[Exploration] | TactileDataset, y: object = None) -> LearnedICLAPRecognizer:
        """Train on exactly ``explorations`` (list of Exploration; >= 2 per object, >= 3 indices for validation).

        Args:
            explorations: training explorations (any number per object).
            y: ignored (object ids come from the explorations).
        """
        exps = check_explorations(explorations, "explorations")
        self._check_params()
        self._check_learned_params()
        self._record_input(
            exps
        )  # frame shape, full scale (from the data's sensor) and position dim, checked at predict
        cfg = self.train_config()
        _, dtype = self._torch()
        indices = exploration_indices(exps)
        if self.validation_index == -1:
            val_index = None
            if isinstance(self.label_scale, str) or isinstance(self.temperature, str):
                raise ValueError(
                    "validation_index: -1 (no validation split) needs a numeric label_scale and temperature"
                )
        else:
            val_index = indices[-1] if self.validation_index is None else int(self.validation_index)
            if val_index not in indices:
                raise ValueError(f"validation_index: {val_index} is not an exploration index of explorations {indices}")
            if len(indices) < 3:
                raise ValueError(
                    f"explorations: a validation split needs >= 3 distinct exploration indices, found "
                    f"{indices} (or pass validation_index=-1 with a numeric label_scale and temperature)"
                )
        train = [e for e in exps if e.index != val_index]
        val = [e for e in exps if e.index == val_index]
        known = {e.object_id for e in train}
        val = [e for e in val if e.object_id in known]
        if val_index is not None and not val:
            raise ValueError(f"validation_index: no exploration with index {val_index} belongs to a trained object")

        grid = [float(g) for g in self.label_scale_grid] if isinstance(self.label_scale, str) else None
        if grid is None:
            fixed = float(self.label_scale)
            if not fixed > 0:
                raise ValueError(f"label_scale: must be > 0 (mm per label unit) or 'auto', got {self.label_scale!r}")
        rng = np.random.default_rng([int(self.seed), 0x5A11])
        val_sets = inner_draws(val, range(len(val)), self.validation_touches, self.validation_draws, rng) if val else []
        if val and not val_sets:
            raise ValueError(
                f"validation_touches: no validation test sets of {list(self.validation_touches)} touches (the "
                f"validation explorations, index {val_index}, have {min(len(e) for e in val)}.."
                f"{max(len(e) for e in val)} readings; lower validation_touches or pass validation_index=-1)"
            )
        val_truth = np.asarray([val[i].object_id for i, _ in val_sets])
        train_images, val_images = self._images(train), (self._images(val) if val else None)
        best: dict[str, Any] = {"rate": -1.0}  # the best validation step: rate, step, encoder state, ...
        scores: dict[int, dict[float, float]] = {}
        since = [0]

        def validate(step, state):
            feats = self._embed(state.encoder, torch.cat([train_images, val_images]))
            w = self._labels(feats, state.codebook, state.centers, state.word_embedding, state.temperature)
            points = self._stack(train + val, w, torch.float64)
            tr, va = points[: len(train)], points[len(train) :]
            rates = {}
            for scale in grid or [fixed]:
                weight = torch.ones(points[0].shape[1], dtype=torch.float64)
                weight[3:] = scale
                classes, target, tlen = self._references(train, [(p * weight).to(dtype) for p in tr])
                src = [(va[i][idx] * weight).to(dtype) for i, idx in val_sets]
                err = self._register_points(src, target, tlen).error
                rates[scale] = float(np.mean(classes[err.argmin(1).cpu().numpy()] == val_truth))
            scores[step] = rates
            scale = max(rates, key=lambda s: (rates[s], -abs(np.log(s))))  # ties: the scale nearest 1
            if rates[scale] > best["rate"]:
                best.update(
                    rate=rates[scale],
                    step=step,
                    scale=scale,
                    temperature=state.temperature,
                    encoder=copy.deepcopy(state.encoder.state_dict()),
                    centers=state.centers.detach().clone(),
                    codebook=state.codebook,
                    embedding=None if state.word_embedding is None else state.word_embedding.detach().clone(),
                )
                since[0] = 0
            else:
                since[0] += 1
            stop = self.patience is not None and since[0] >= int(self.patience)
            return {"val_rate": rates[scale], "val_label_scale": scale, "stop": stop}

        with tempfile.TemporaryDirectory(prefix="iclap_learned_") as tmp:
            run = train_fold(
                train,
                tmp,
                cfg,
                progress=bool(self.progress),
                tensorboard=False if self.log_dir is None else str(self.log_dir),
                callback=validate if val else None,
                validate=False,
            )
            if not val:  # no validation split: keep the last step
                from ..features.learned import load_checkpoint

                enc, payload, conf = load_checkpoint(run.checkpoint)
                hist = conf.get("history") or []
                best.update(
                    step=run.step,
                    scale=fixed,
                    encoder=enc.state_dict(),
                    centers=payload["centers"],
                    codebook=Codebook.from_state_dict(payload["codebook"]),
                    embedding=payload.get("word_embedding"),
                    temperature=float(hist[-1]["temperature"]) if hist else float(cfg.temperature_end),
                )
        rows, cols = train_images.shape[1:]
        encoder = TactileEncoder(cfg.embedding_dim, cfg.channels, cfg.hidden, rows, cols, cfg.input_gain)
        encoder.load_state_dict(best["encoder"])
        encoder.eval()
        for p in encoder.parameters():
            p.requires_grad_(False)
        self.encoder_ = encoder
        cb = Codebook.from_state_dict(best["codebook"].state_dict())
        cb.cluster_centers_ = best["centers"].detach().to(torch.float64).clone()
        self.codebook_ = cb
        emb = best["embedding"]
        self.word_embedding_ = None if emb is None else emb.detach().to(torch.float64).clone()
        self.word_temperature_ = float(best["temperature"])
        self.steps_ = int(best["step"])
        self.history_ = run.history
        self.validation_scores_ = scores
        self.label_scale_ = float(best["scale"]) if grid is not None else fixed
        self.train_explorations_ = [(int(e.object_id), int(e.index)) for e in train]
        self.validation_explorations_ = [(int(e.object_id), int(e.index)) for e in val]
        self.train_digests_ = [exploration_digest(e) for e in train]

        self.temperature_ = self._validation_temperature(train, val, rng)
        points = self._points(exps, fitting=False)
        self.classes_, self.reference_clouds_, self.reference_lengths_ = self._references(exps, points)
        # like ICLAPRecognizer.fit: pad orientations and moments (active touch), names (predict_names, live)
        self.reference_orientations_ = self._reference_orientations(exps)
        self._set_moments()
        self._remember_names(explorations)
        return self

    def _validation_temperature(self, train, val, rng) -> float:
        """``temperature_``: the parameter, or the grid value with the lowest NLL on the validation split."""
        if not isinstance(self.temperature, str):
            value = float(self.temperature)
            if not value > 0:
                raise ValueError(f"temperature: must be > 0 or 'auto', got {self.temperature!r}")
            return value
        if self.temperature != "auto":
            raise ValueError(f"temperature: expected a positive number or 'auto', got {self.temperature!r}")
        sets = inner_draws(val, range(len(val)), self._calibration_touches, self._calibration_draws, rng)
        classes, target, tlen = self._references(train, self._points(train, fitting=False))
        _, dtype = self._torch()
        src = self._points([val[i].subset(idx) for i, idx in sets], fitting=False)
        from ..registration import normalize_errors

        err = normalize_errors(self._register_points(src, target, tlen).error.detach().to(torch.float64))
        truth = torch.as_tensor(np.searchsorted(classes, [val[i].object_id for i, _ in sets]))
        grid = np.asarray(self._calibration_grid, dtype=np.float64)
        nll = np.array(
            [-float(torch.log_softmax(-err / t, dim=1)[torch.arange(len(sets)), truth].mean()) for t in grid]
        )
        self.temperature_nll_ = dict(zip(grid.tolist(), nll.tolist()))
        return float(grid[int(np.argmin(nll))])

    # -- persistence ---------------------------------------------------------------------
    def _state(self):
        enc = {f"encoder.{k}": v.detach().cpu().numpy() for k, v in self.encoder_.state_dict().items()}
        extra = {
            "encoder_config": self.encoder_.config(),
            "steps": self.steps_,
            "train_explorations": self.train_explorations_,
            "validation_explorations": self.validation_explorations_,
            "train_digests": self.train_digests_,
        }
        state = {
            "reference_clouds": self.reference_clouds_.detach().cpu().numpy(),
            "reference_lengths": self.reference_lengths_.cpu().numpy(),
            "reference_orientations": np.asarray(self.reference_orientations_, dtype=np.float64),
            **self._codebook_state(),
            "label_scale": np.float64(self.label_scale_),
            "word_temperature": np.float64(self.word_temperature_),
            "learned_json": np.frombuffer(json.dumps(extra).encode(), dtype=np.uint8),
            **enc,
        }
        if self.word_embedding_ is not None:
            state["word_embedding"] = self.word_embedding_.cpu().numpy()
        return state

    def _set_state(self, arrays, meta):
        device, dtype = self._torch()
        self.reference_clouds_ = torch.as_tensor(arrays["reference_clouds"]).to(device=device, dtype=dtype)
        self.reference_lengths_ = torch.as_tensor(arrays["reference_lengths"], dtype=torch.int64)
        if "reference_orientations" in arrays:
            self.reference_orientations_ = np.asarray(arrays["reference_orientations"], dtype=np.float64)
        else:  # files saved before the learned recognizer kept the orientations
            self.reference_orientations_ = np.full(tuple(self.reference_clouds_.shape[:2]) + (4,), np.nan)
        self._set_moments()
        self.codebook_ = Codebook.from_state_dict(json.loads(arrays["codebook_json"].tobytes().decode()))
        self.label_scale_ = float(arrays["label_scale"])
        self.word_temperature_ = float(arrays["word_temperature"])
        emb = arrays.get("word_embedding")
        self.word_embedding_ = None if emb is None else torch.as_tensor(np.asarray(emb), dtype=torch.float64)
        extra = json.loads(arrays["learned_json"].tobytes().decode())
        enc = TactileEncoder(**extra["encoder_config"])
        enc.load_state_dict(
            {k[len("encoder.") :]: torch.as_tensor(v) for k, v in arrays.items() if k.startswith("encoder.")}
        )
        enc.eval()
        for p in enc.parameters():
            p.requires_grad_(False)
        self.encoder_ = enc
        self.steps_ = int(extra["steps"])
        self.train_explorations_ = [tuple(x) for x in extra["train_explorations"]]
        self.validation_explorations_ = [tuple(x) for x in extra["validation_explorations"]]
        self.train_digests_ = list(extra["train_digests"])
