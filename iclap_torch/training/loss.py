"""The differentiable iCLAP recognition loss.

For an :class:`~iclap_torch.training.episodes.Episode`:

1. the encoder embeds every reading involved (optionally with pad-symmetry
   augmentation), f (N, E);
2. soft word probabilities p = ``Codebook.soft_assign(f, assign_temperature,
   centers=centers)`` (N, k);
3. the label coordinates: ``"expectation"``: w = label_scale * p @ (1..k)
   (N, 1), the soft version of the paper's label (word + 1); ``"embedding"``:
   w = label_scale * p @ word_embedding (N, e), a learned low-dimensional
   embedding of the words, giving (3 + e)-D points;
4. points (x, y, z, w) form M reference clouds and B query clouds; one
   :func:`~iclap_torch.registration.batched_icp` call registers every query
   with every reference; errors are normalised to unit sum of squares per
   query (as :class:`~iclap_torch.recognizers.ICLAPRecognizer` does);
5. loss = cross-entropy of softmin(normalised errors / tau) against the true
   object.

Gradients reach the encoder, the centres and the word embedding through the
soft labels and the ICP's final closed-form alignment.
"""

from __future__ import annotations

import math
import warnings
from typing import NamedTuple

import torch
from torch.nn.utils.rnn import pad_sequence

from ..codebook import Codebook
from ..features.learned import augment_images
from ..registration import batched_icp, normalize_errors
from .episodes import Episode, ReadingData

__all__ = ["LossOutput", "label_coordinates", "iclap_loss", "nn_loss", "LABEL_MODES", "OBJECTIVES"]

LABEL_MODES = ("expectation", "embedding")


class LossOutput(NamedTuple):
    """Result of :func:`iclap_loss`.

    Attributes:
        loss: scalar cross-entropy (nats).
        errors: (B, M) normalised ICP errors (unit L2 norm per row).
        accuracy: fraction of queries whose smallest error is the true object.
        labels: (B,) true class indices.
        recognition: the cross-entropy term alone (nats).
        usage_entropy: entropy (nats) of the mean word probabilities of the
            episode's readings (log k when all words are used equally).
    """

    loss: torch.Tensor
    errors: torch.Tensor
    accuracy: float
    labels: torch.Tensor
    recognition: torch.Tensor
    usage_entropy: torch.Tensor


#: |row sum - 1| that :func:`label_coordinates` accepts in its probabilities (float32 soft assignments)
PROBABILITY_TOLERANCE = 1e-3


def label_coordinates(
    probabilities: torch.Tensor, label_scale: float = 1.0, word_embedding: torch.Tensor | None = None
) -> torch.Tensor:
    """Label coordinates of readings from their word probabilities.

    Args:
        probabilities: (N, k) soft (or one-hot) word assignments, a real
            tensor: finite, >= 0, rows summing to 1 (to
            :data:`PROBABILITY_TOLERANCE`); k >= 1.
        label_scale: mm per label unit (as ``ICLAPRecognizer.label_scale``),
            a finite number >= 0.
        word_embedding: None for the expectation of (label + 1), (N, 1); or a
            finite (k, e) tensor, giving p @ table, (N, e).

    Returns:
        (N, 1) or (N, e) tensor, times ``label_scale``.

    Raises:
        TypeError / ValueError naming ``probabilities``, ``label_scale`` or
        ``word_embedding``.
    """
    if not isinstance(probabilities, torch.Tensor):
        raise TypeError(f"probabilities: expected a torch.Tensor (N, k), got {type(probabilities).__name__}")
    if word_embedding is not None and not isinstance(word_embedding, torch.Tensor):
        raise TypeError(f"word_embedding: expected a torch.Tensor (k, e) or None, got {type(word_embedding).__name__}")
    if probabilities.is_complex() or probabilities.dtype == torch.bool:
        raise TypeError(f"probabilities: expected real probabilities, got dtype {probabilities.dtype}")
    if probabilities.ndim == 2 and probabilities.shape[1] >= 1 and probabilities.numel():
        p = probabilities.detach()
        if not p.is_floating_point():
            p = p.double()
        mn, mx = torch.aminmax(p)
        if not (math.isfinite(float(mn)) and math.isfinite(float(mx))):
            raise ValueError("probabilities: contains NaN or infinite values")
        if float(mn) < 0:
            raise ValueError(f"probabilities: must be >= 0, found {float(mn)}")
        dev = float((p.sum(1) - 1).abs().max())
        if dev > PROBABILITY_TOLERANCE:
            raise ValueError(f"probabilities: rows must sum to 1, found a row {dev:.3g} away")
    if word_embedding is not None and word_embedding.numel() and not bool(torch.isfinite(word_embedding).all()):
        raise ValueError("word_embedding: contains NaN or infinite values")
    return _label_coordinates(probabilities, label_scale, word_embedding)


def _label_coordinates(
    probabilities: torch.Tensor, label_scale: float, word_embedding: torch.Tensor | None
) -> torch.Tensor:
    """:func:`label_coordinates` for probabilities known to be valid (soft assignments): shape and scalar
    checks only, no pass over the values (no device synchronisation in the training loop)."""
    if probabilities.ndim != 2 or probabilities.shape[1] < 1:
        raise ValueError(f"probabilities: expected shape (N, k) with k >= 1, got {tuple(probabilities.shape)}")
    try:
        if isinstance(label_scale, bool):
            raise TypeError
        scale = float(label_scale)
    except (TypeError, ValueError):
        raise TypeError(
            f"label_scale: expected a finite number >= 0 of mm per label unit, got {label_scale!r}"
        ) from None
    if not (math.isfinite(scale) and scale >= 0):
        raise ValueError(f"label_scale: expected a finite number >= 0 of mm per label unit, got {label_scale!r}")
    k = probabilities.shape[1]
    if word_embedding is None:
        w = probabilities @ torch.arange(1, k + 1, dtype=probabilities.dtype, device=probabilities.device)
        return scale * w[:, None]
    if word_embedding.ndim != 2 or word_embedding.shape[0] != k:
        raise ValueError(f"word_embedding: expected shape ({k}, e), got {tuple(word_embedding.shape)}")
    return scale * (probabilities @ word_embedding.to(probabilities.dtype))


def _assign_temperature(assign_temperature: float, temperature: float | None, where: str) -> float:
    """``assign_temperature``, or the deprecated ``temperature`` alias (with a DeprecationWarning)."""
    if temperature is None:
        return assign_temperature
    warnings.warn(
        f"{where}(temperature=...) is deprecated: it is the soft-assignment temperature, "
        "pass assign_temperature=... (a recognizer's `temperature` is a softmin temperature)",
        DeprecationWarning,
        stacklevel=3,
    )
    if assign_temperature != 1.0:
        raise TypeError(f"{where}: pass assign_temperature or its deprecated alias temperature, not both")
    return temperature


def iclap_loss(
    encoder: torch.nn.Module,
    centers: torch.Tensor,
    codebook: Codebook,
    data: ReadingData,
    episode: Episode,
    *,
    assign_temperature: float = 1.0,
    tau: float = 0.02,
    label_scale: float = 1.0,
    word_embedding: torch.Tensor | None = None,
    hard: bool = False,
    usage_weight: float = 0.0,
    augment: bool = False,
    generator: torch.Generator | None = None,
    transform: str = "se3",
    max_iterations: int = 20,
    relative_tolerance: float = 1e-6,
    temperature: float | None = None,
) -> LossOutput:
    """Recognition loss of one episode through soft labels and the batched ICP.

    Args:
        encoder: module mapping (N, rows, cols) preprocessed images to (N, E).
        centers: (k, E) word centres in feature units (e.g. an nn.Parameter).
        codebook: a fitted :class:`Codebook` (its standardisation ``mean_``,
            ``scale_`` are used; its own centres are ignored).
        data: the preprocessed training readings.
        episode: references and queries (rows of ``data``).
        assign_temperature: soft-assignment temperature of the word
            probabilities (> 0, standardised squared distance units);
            annealed by the trainer. Not the recognizers' ``temperature``,
            which is a softmin temperature like ``tau`` here.
        tau: softmin temperature over the normalised errors (> 0).
        label_scale: mm per label unit.
        word_embedding: None ("expectation" labels) or (k, e) table ("embedding").
        hard: use one-hot nearest-centre labels (evaluation-like; the loss
            then has no gradient to the encoder through the labels).
        usage_weight: weight (>= 0) of the anti-collapse term
            ``log k - H(mean_n p_n)``, which keeps the readings spread over
            the words (without it the loss may merge every reading into one
            word, where labels carry no information and no gradient).
        augment: random 180-degree rotations / flips of the images.
        generator: torch Generator of the augmentation.
        transform, max_iterations, relative_tolerance: ICP settings
            (:func:`~iclap_torch.registration.batched_icp`).
        temperature: deprecated alias of ``assign_temperature``
            (DeprecationWarning).

    Returns:
        :class:`LossOutput` (loss scalar, errors (B, M), accuracy, labels (B,)).
    """
    assign_temperature = _assign_temperature(assign_temperature, temperature, "iclap_loss")
    t, ta = float(assign_temperature), float(tau)
    if not (math.isfinite(t) and t > 0):
        raise ValueError(f"assign_temperature: expected a positive number, got {assign_temperature!r}")
    if not (math.isfinite(ta) and ta > 0):
        raise ValueError(f"tau: expected a positive number, got {tau!r}")
    if not episode.query_rows or not episode.reference_rows:
        raise ValueError("episode: needs at least one query and one reference")
    all_rows = torch.cat(episode.reference_rows + episode.query_rows)
    used, inverse = torch.unique(all_rows, return_inverse=True)
    images = data.images[used]
    if augment:
        images = augment_images(images, generator)
    feats = encoder(images)
    if hard:
        idx = codebook.predict(feats.detach(), centers=centers.detach())
        p = torch.nn.functional.one_hot(idx, centers.shape[0]).to(feats.dtype)
    else:
        p = codebook.soft_assign(feats, temperature=t, centers=centers)
    w = _label_coordinates(p, label_scale, word_embedding)  # p: soft assignments, valid by construction
    points = torch.cat([data.positions[used].to(w.dtype), w], dim=1)
    per_cloud = torch.split(
        points.index_select(0, inverse), [len(r) for r in episode.reference_rows + episode.query_rows]
    )
    M = len(episode.reference_rows)
    refs, queries = list(per_cloud[:M]), list(per_cloud[M:])
    rlen = torch.tensor([len(r) for r in refs])
    qlen = torch.tensor([len(q) for q in queries])
    res = batched_icp(
        pad_sequence(queries, batch_first=True),
        pad_sequence(refs, batch_first=True),
        qlen,
        rlen,
        transform=transform,
        max_iterations=int(max_iterations),
        relative_tolerance=relative_tolerance,
    )
    err = normalize_errors(res.error)
    labels = episode.query_labels
    rec = torch.nn.functional.cross_entropy(-err / ta, labels)
    usage = p.mean(0)
    entropy = -(usage * torch.log(torch.clamp(usage, min=1e-12))).sum()
    uw = float(usage_weight)
    if not (math.isfinite(uw) and uw >= 0):
        raise ValueError(f"usage_weight: expected a number >= 0, got {usage_weight!r}")
    loss = rec + uw * (math.log(p.shape[1]) - entropy) if uw > 0 else rec
    acc = float((err.detach().argmin(1) == labels).double().mean())
    return LossOutput(loss, err, acc, labels, rec, entropy)


OBJECTIVES = ("icp", "nn")


def nn_loss(
    encoder: torch.nn.Module,
    centers: torch.Tensor,
    codebook: Codebook,
    data: ReadingData,
    episode: Episode,
    *,
    assign_temperature: float = 1.0,
    tau: float = 0.02,
    label_scale: float = 1.0,
    word_embedding: torch.Tensor | None = None,
    usage_weight: float = 0.0,
    match_temperature: float = 1.0,
    augment: bool = False,
    generator: torch.Generator | None = None,
    temperature: float | None = None,
) -> LossOutput:
    """A lower-variance surrogate of :func:`iclap_loss`: soft nearest-neighbour errors without the ICP.

    The (3 + e)-D points are built exactly as in :func:`iclap_loss`. Each
    query reading q is matched to every reference cloud R_m (identity
    alignment: the explorations share the world frame) by a soft minimum of
    its squared distances, ``-s log sum_j exp(-||q - r_j||^2 / s)`` with
    s = ``match_temperature`` (mm^2 and label units^2; s -> 0 is the hard
    nearest neighbour, i.e. the first correspondence step of the ICP); a
    query's error against R_m is the mean over its readings. The errors are
    normalised and scored as in :func:`iclap_loss` (cross-entropy of
    softmin(errors / tau), + the usage term). Every reading's label receives
    a gradient through its soft correspondences, not only through the ICP's
    last alignment.

    Args: as :func:`iclap_loss` (``temperature`` is the same deprecated alias
    of ``assign_temperature``), plus ``match_temperature`` (> 0).

    Returns:
        :class:`LossOutput`; ``errors`` (B, M) normalised.
    """
    assign_temperature = _assign_temperature(assign_temperature, temperature, "nn_loss")
    t, ta, s = float(assign_temperature), float(tau), float(match_temperature)
    for name, v in (("assign_temperature", t), ("tau", ta), ("match_temperature", s)):
        if not (math.isfinite(v) and v > 0):
            raise ValueError(f"{name}: expected a positive number, got {v!r}")
    if not episode.query_rows or not episode.reference_rows:
        raise ValueError("episode: needs at least one query and one reference")
    all_rows = torch.cat(episode.reference_rows + episode.query_rows)
    used, inverse = torch.unique(all_rows, return_inverse=True)
    images = data.images[used]
    if augment:
        images = augment_images(images, generator)
    feats = encoder(images)
    p = codebook.soft_assign(feats, temperature=t, centers=centers)
    w = _label_coordinates(p, label_scale, word_embedding)  # p: soft assignments, valid by construction
    xyz = data.positions[used].to(w.dtype)
    points = torch.cat([xyz - xyz.mean(0), w], dim=1)  # centred: distances are translation invariant
    pos = {int(r): i for i, r in enumerate(used.tolist())}  # data row -> row of `points`
    M = len(episode.reference_rows)
    refs = pad_sequence(
        [points[[pos[int(r)] for r in rows.tolist()]] for rows in episode.reference_rows], batch_first=True
    )  # (M, P, D)
    rlen = torch.tensor([len(r) for r in episode.reference_rows])
    pad = torch.arange(refs.shape[1])[None, :] >= rlen[:, None]  # (M, P)
    # per-reading errors depend on the reading only: compute them once per distinct query reading
    qrows = torch.cat(episode.query_rows)
    qu, qinv = torch.unique(qrows, return_inverse=True)
    q = points[[pos[int(r)] for r in qu.tolist()]]  # (NU, D)
    r = refs.reshape(-1, refs.shape[2])  # (M P, D)
    d2 = (q * q).sum(1)[:, None] - 2.0 * q @ r.T + (r * r).sum(1)[None, :]
    d2 = torch.clamp(d2, min=0.0).reshape(len(qu), M, -1).masked_fill(pad[None], float("inf"))
    per_reading = -s * torch.logsumexp(-d2 / s, dim=2)  # (NU, M)
    sizes = torch.tensor([len(rows) for rows in episode.query_rows])
    owner = torch.repeat_interleave(torch.arange(len(sizes)), sizes)
    err = torch.zeros(len(sizes), M, dtype=per_reading.dtype).index_add(0, owner, per_reading[qinv])
    err = err / sizes.to(err.dtype)[:, None]
    err = normalize_errors(err)
    labels = episode.query_labels
    rec = torch.nn.functional.cross_entropy(-err / ta, labels)
    usage = p.mean(0)
    entropy = -(usage * torch.log(torch.clamp(usage, min=1e-12))).sum()
    uw = float(usage_weight)
    if not (math.isfinite(uw) and uw >= 0):  # as iclap_loss
        raise ValueError(f"usage_weight: expected a number >= 0, got {usage_weight!r}")
    loss = rec + uw * (math.log(p.shape[1]) - entropy) if uw > 0 else rec
    acc = float((err.detach().argmin(1) == labels).double().mean())
    return LossOutput(loss, err, acc, labels, rec, entropy)
