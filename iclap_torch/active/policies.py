"""Touch policies: where to touch next.

A policy proposes one :class:`Touch` at a time (a world-frame contact point,
the outward surface normal the pad is pressed against, an in-plane pad
rotation and a force), given the readings so far. Three policies:

* :class:`RandomTouches`: the paper's protocol, touches drawn uniformly
  without replacement from an operator's pool of contacts (e.g. the contacts
  of a simulated exploration: the first m of a random permutation are a
  uniform m-subset, as in ``leave_one_out(sampling="random")``);
* :class:`PathTouches`: a continuing manual-like path, consecutive contacts
  of the pool from a random start (``sampling="consecutive"``);
* :class:`ActiveTouches`: proposes touches from the recognizer's hypotheses
  (by default a reference reading of the most probable model, with the
  outcomes of earlier touches as evidence; the expected entropy reduction and
  a recognizer-scored criterion are options; see the class).

Every policy is deterministic for its ``seed`` and the episode number given
to :meth:`TouchPolicy.reset`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Protocol, cast

import numpy as np
import torch

from ..data import Exploration
from ..data.geometry import quaternion_to_matrix
from ..registration.pose_prior import pose_penalized_errors
from .surfaces import ObjectSurfaces

if TYPE_CHECKING:  # names for the hints only
    from ..recognizers import RecognizerBase
    from ..registration import ICPResult
    from ..sim.loop import TouchReading

#: scores of :class:`ActiveTouches` (see the class)
CRITERIA = ("replay", "entropy", "recognizer", "probe", "surface")

__all__ = ["CRITERIA", "Touch", "TouchPolicy", "RandomTouches", "PathTouches", "ActiveTouches", "Hypotheses", "entropy"]


@dataclass
class Touch:
    """One commanded touch (world frame).

    Attributes:
        point: (3,) contact point, mm.
        normal: (3,) outward unit surface normal the pad is pressed against
            (the pad approaches along ``-normal``).
        angle: in-plane pad rotation, rad (see ``iclap_torch.sim.pad_frames_from_normals``).
        depth_mm: foam indentation (force); None: the rig's default.
        score: the policy's score of the touch (:class:`ActiveTouches`: nats for
            the ``"entropy"`` and ``"recognizer"`` criteria, the favourite's
            planning probability for ``"replay"``; NaN otherwise).
        model: object id whose reference cloud the candidate came from (active), else None.
        pool_index: index into the policy's contact pool (random, path), else None.
        frame: ``"world"``: true world coordinates (a simulated operator's
            contacts); ``"arm"``: the arm's measured frame, the frame of the
            readings and of the reference clouds built from them (what
            :class:`ActiveTouches` proposes; see ``iclap_torch.sim.loop.touch(frame=...)``).
        approach_mm: None: the pad is sent to ``point``; a distance (mm): a
            guarded move from ``approach_mm`` out along ``normal``, as
            ``iclap_torch.sim.loop.touch(approach_mm=...)``.
        max_travel_mm: how far beyond ``point`` (or, without a guarded move,
            how far from the surface) the touch may reach before it is a miss, mm.
    """

    point: np.ndarray
    normal: np.ndarray
    angle: float = 0.0
    depth_mm: float | None = None
    score: float = float("nan")
    model: int | None = None
    pool_index: int | None = None
    frame: str = "world"
    approach_mm: float | None = None
    max_travel_mm: float = 3.0

    def describe(self) -> str:
        """One line: ``x y z mm, normal nx ny nz``."""
        p, n = self.point, self.normal
        return f"({p[0]:.1f}, {p[1]:.1f}, {p[2]:.1f}) mm, pad normal ({n[0]:+.2f}, {n[1]:+.2f}, {n[2]:+.2f})"


def entropy(p: np.ndarray, axis: int = -1) -> np.ndarray:
    """Shannon entropy in nats along ``axis`` (0 log 0 = 0).

    Args:
        p: (..., K, ...) probabilities along ``axis``, finite and >= 0 (ValueError otherwise); each slice is
            expected to sum to 1 (not checked: callers pass posteriors normalised up to rounding).

    Returns:
        The entropies, ``p``'s shape without ``axis``.
    """
    p = np.asarray(p, dtype=np.float64)
    if not (np.isfinite(p).all() and (p >= 0).all()):
        raise ValueError("p: probabilities must be finite and >= 0")
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.where(p > 0, p * np.log(np.where(p > 0, p, 1.0)), 0.0)
    return -t.sum(axis=axis)


def _check_seed(seed) -> int:
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or int(seed) < 0:
        raise ValueError(f"seed: expected a non-negative integer, got {seed!r}")
    return int(seed)


class ContactPool(Protocol):
    """An operator's contact pool, e.g. :class:`iclap_torch.sim.Contacts` (``pad_normals`` and ``depths`` optional)."""

    @property
    def points(self) -> np.ndarray: ...  # (N, 3) mm

    @property
    def normals(self) -> np.ndarray: ...  # (N, 3) unit surface normals

    @property
    def angles(self) -> np.ndarray: ...  # (N,) in-plane pad angles, rad


class TouchPolicy:
    """Base class: ``reset(episode, pool)`` then ``propose(readings)`` per touch.

    ``pool`` is an operator's contact pool (anything with ``points (N, 3)``,
    ``normals``/``pad_normals (N, 3)``, ``angles (N,)``, ``depths (N,)``,
    e.g. :class:`iclap_torch.sim.Contacts`); policies that need none ignore it.
    """

    name = "policy"

    def __init__(self, seed: int = 0) -> None:
        self.seed = _check_seed(seed)
        self._rng = np.random.default_rng([self.seed, 0])
        self._pool: Any = None  # duck-typed contact pool (see the class docstring)
        self._used: list[int] = []

    def reset(self, episode: int = 0, pool: ContactPool | None = None) -> TouchPolicy:
        """Start episode ``episode`` (its own random stream) with an optional contact pool."""
        if int(episode) < 0:
            raise ValueError(f"episode: expected >= 0, got {episode}")
        self._rng = np.random.default_rng([self.seed, int(episode) + 1, zlib_name(self.name)])
        self._pool = pool
        self._used = []
        return self

    def _pool_touch(self, i: int) -> Touch:
        pool = self._pool
        normals = getattr(pool, "pad_normals", None)
        if normals is None:
            normals = pool.normals
        self._used.append(int(i))
        depth = None if getattr(pool, "depths", None) is None else float(pool.depths[i])
        return Touch(
            np.asarray(pool.points[i], np.float64),
            np.asarray(normals[i], np.float64),
            float(pool.angles[i]),
            depth,
            pool_index=int(i),
        )

    def _need_pool(self) -> int:
        if self._pool is None:
            raise ValueError(
                f"pool: {type(self).__name__} draws from a contact pool; pass reset(episode, pool=contacts)"
            )
        n = len(self._pool.points)
        if len(self._used) >= n:
            raise ValueError(f"pool: all {n} contacts of the pool were used")
        return n

    def propose(self, readings: Exploration | None = None) -> Touch:  # pragma: no cover - abstract
        raise NotImplementedError


def zlib_name(name: str) -> int:
    import zlib

    return zlib.crc32(name.encode()) & 0xFFFFFFFF


class RandomTouches(TouchPolicy):
    """The paper's protocol: pool contacts uniformly at random, without replacement."""

    name = "random"

    def reset(self, episode: int = 0, pool: ContactPool | None = None) -> RandomTouches:
        super().reset(episode, pool)
        self._order: np.ndarray | None = None
        return self

    def propose(self, readings: Exploration | None = None) -> Touch:
        n = self._need_pool()
        if self._order is None:
            self._order = self._rng.permutation(n)
        return self._pool_touch(int(self._order[len(self._used)]))


class PathTouches(TouchPolicy):
    """A manual-like path: consecutive pool contacts (the operator's sweep order) from a random start.

    The path continues past the end of the pool at its start (the operator
    goes on exploring).
    """

    name = "path"

    def reset(self, episode: int = 0, pool: ContactPool | None = None) -> PathTouches:
        super().reset(episode, pool)
        self._start: int | None = None
        return self

    def propose(self, readings: Exploration | None = None) -> Touch:
        n = self._need_pool()
        if self._start is None:
            self._start = int(self._rng.integers(n))
        return self._pool_touch((self._start + len(self._used)) % n)


@dataclass
class Hypotheses:
    """The K most probable models under the current readings.

    Attributes:
        ids: (K,) object ids.
        index: (K,) their columns in ``recognizer.classes_``.
        prior: (K,) planning prior: the posterior renormalised over the K, mixed with uniform.
        rotation: (K, 3, 3), translation: (K, 3) ICP transforms, test (world) -> model frame.
    """

    ids: np.ndarray
    index: np.ndarray
    prior: np.ndarray
    rotation: np.ndarray
    translation: np.ndarray


class ActiveTouches(TouchPolicy):
    """Propose the next touch from the current readings and a fitted registration recognizer.

    Five criteria (``criterion``):

    * ``"replay"`` (default): touch a reference reading of the most probable
      model, drawn at random from its cloud (away from earlier touches), mapped
      by its current transform. The posterior is the recognizer's, times the
      likelihood of every planned touch's outcome (``touch_evidence`` q: a
      contact or a miss that a model expects has probability q, the other
      1 - q; a model expects a contact where it has a reference reading within
      ``evidence_radius_mm``). If the favourite is right, the readings look
      like its training readings, which the registration rewards; if wrong,
      its touches miss or land elsewhere and the evidence moves the favourite.
      Why not the entropy criterion: readings taken where a hypothesis has its
      reference readings fit that hypothesis by construction (the 4-D error is
      dominated by position; ``label_scale`` 0.05-0.2), so touches chosen for
      disagreeing hypotheses confirm whichever cloud they came from
      (docs/active.md, "Diagnosis, third session").
    * ``"entropy"``: the expected reduction of the entropy over the hypotheses
      under a simple outcome model (below); the issue's original criterion.
    * ``"recognizer"``: :meth:`expected_truth_gain`, the expected gain of the
      recognizer's own log-probability of the true model with the predicted
      reading appended (scored by the recognizer with the transforms fixed).
    * ``"probe"``: guarded probes (give ``approach_mm``, and a ``max_travel_mm``
      beyond the 3 mm default): every touch is a guarded move (the pad comes
      in along the commanded line and presses where it meets the object, so
      the reading's depth along the line is the object's, not the one asked
      for), scored by :meth:`expected_probe_gain`, the expected entropy
      reduction under the honest outcome model "hypothesis h meets the line
      at its predicted depth" (:meth:`predicted_depths`, reference pads as
      discs of ``probe_radius_mm``); the measured depths are the evidence
      (:meth:`_probe_log_likelihood`); once the planning posterior's top
      model reaches ``confident`` it replays that model's cloud. Measured on
      simulated paper20 it is *worse* than random and replay for iCLAP's
      answer (docs/active.md, "Guarded probes"): the probes land where the
      true model's reference readings are sparse, and guarded moves make
      misses rare, which the default replay relies on.
    * ``"surface"``: plans against the dense contact surfaces of the training
      readings (``surfaces``, :class:`~iclap_torch.active.ObjectSurfaces`: every
      pressed taxel is a surface point): :meth:`expected_contact_gain`, the
      expected entropy reduction of the contact-or-miss outcome
      (:meth:`contact_probability`); the evidence is every reading and every
      planned miss (:meth:`_surface_log_likelihood`); replay once confident.
      Measured: no better than random (docs/active.md).

    With a contact pool (``reset(episode, pool)``, e.g. the evaluation's
    operator contacts) the first ``warmup`` contact readings come from the
    ``initial`` policy (random contacts: a spread start, as the paper's
    protocol); without one (live, ``initial=None``) it plans from the first
    reading.

    The entropy criterion in detail:

    After each touch the fitted registration recognizer (``ICLAPRecognizer``
    or ``ICPRecognizer``) registers the readings against every model. The
    ``top_k`` most probable models are the hypotheses h, each with its ICP
    transform. Candidates are reference readings of the most probable
    hypothesis' cloud (``candidates_from="top"``; ``"all"``: of every
    hypothesis) mapped into the world frame by the inverse transforms: a contact point
    (the reference pad position), the pad normal (the reference pad's) and
    its in-plane rotation. For every candidate and hypothesis g the model
    predicts what the touch gives: the nearest reference reading of g to the
    candidate (within ``contact_radius_mm``) is the expected outcome, its
    position and word label; farther than that, g expects no contact. With
    the likelihood of an outcome o under g

        L(o | g) = exp(-|x_o - x_g|^2 / (2 sigma^2)) * (q if w_o == w_g else (1 - q) / (k - 1))

    (both contacts; ``sigma = position_sigma_mm``, ``q = word_agreement``;
    ``miss_likelihood`` when o is a contact where g expects none; 1 when o is
    a miss: the recognizers use contact readings only, so a miss tells them
    nothing), the score of a candidate is the expected information gain

        H(p) - sum_h p_h H(p(. | o_h)),   p(g | o_h) ∝ p_g L(o_h | g),

    with p the posterior over the hypotheses (:meth:`hypotheses`), mixed with
    the uniform distribution over them (weight ``prior_mixing``): a
    few-touch posterior is often sure and wrong, and planning with it alone
    only confirms the favourite. Candidates
    within ``min_separation_mm`` of a reading already taken (or of a missed
    touch) and candidates whose pad would come within ``table_clearance_mm``
    of the table are skipped. Among the candidates whose gain is within
    ``spread`` (a fraction) of the best, the one farthest from the readings
    is taken (registration needs readings spread over the object). Ties
    are broken by the policy's random stream (deterministic for a seed).

    Args:
        recognizer: fitted ICLAPRecognizer / ICPRecognizer (reference clouds,
            ``register``; orientations of the references for the pad normals).
        top_k: hypotheses considered (K).
        candidates_per_model: candidates sampled from each hypothesis' cloud.
        candidates_from: ``"top"`` (the favourite's cloud: if it is right, the
            touch lands on the object with the right pad normal, like a
            training reading; if wrong, the reading contradicts it) or ``"all"``.
        contact_radius_mm, position_sigma_mm, word_agreement, miss_likelihood:
            the outcome model above.
        min_separation_mm: no candidate this close to an earlier reading.
        criterion: ``"replay"``, ``"entropy"`` or ``"recognizer"`` (above).
        warmup: contact readings from ``initial`` before planning (only with a pool).
        touch_evidence: q of the touch-outcome likelihood (above), or None for the
            older miss-only model (``miss_evidence``, ``miss_likelihood``, ``miss_radius_mm``).
        evidence_radius_mm: a model expects a contact within this distance of its reference readings.
        approach_mm: None (default): touches go to the planned point; a distance
            (mm): every planned touch is a guarded move from this stand-off
            (``Touch.approach_mm``, ``iclap_torch.sim.loop.touch(approach_mm=...)``).
        max_travel_mm: how far a planned touch may reach beyond the planned point, mm.
        probe_radius_mm: radius of the disc each reference pad stands for in
            :meth:`predicted_depths`, mm.
        confident: ``"probe"`` and ``"surface"`` replay the favourite once its
            posterior (evidence included) reaches this.
        surfaces: dense contact surfaces of the recognizer's objects (ids = ``recognizer.classes_``);
            needed by ``"surface"``.
        surface_contact_mm, surface_margin_mm: a touch within ``surface_contact_mm`` of a model's
            surface makes contact with probability ``touch_evidence`` q under that model, one
            farther than their sum with 1 - q, linear between (mm).
        initial: a policy for the touches before any reading exists (default:
            :class:`RandomTouches` with the same seed; needs a pool), or None
            to raise instead.
        seed: random stream of candidate sampling and ties.
    """

    name = "active"

    def __init__(
        self,
        recognizer: RecognizerBase,
        *,
        top_k: int = 5,
        candidates_per_model: int = 64,
        contact_radius_mm: float = 6.0,
        position_sigma_mm: float = 3.0,
        word_agreement: float = 0.5,
        miss_likelihood: float = 0.05,
        table_clearance_mm: float = 1.0,
        prior_mixing: float = 0.5,
        spread: float = 0.0,
        candidates_from: str = "all",
        min_separation_mm: float = 3.0,
        miss_evidence: bool = True,
        miss_radius_mm: float = 3.0,
        coverage: float = 0.0,
        coverage_mm: float = 10.0,
        support_power: float = 0.0,
        command_frame: str = "arm",
        criterion: str = "replay",
        warmup: int = 5,
        touch_evidence: float | None = 0.8,
        evidence_radius_mm: float = 4.0,
        initial: TouchPolicy | None | str = "random",
        approach_mm: float | None = None,
        max_travel_mm: float = 3.0,
        probe_radius_mm: float = 4.0,
        confident: float = 0.9,
        surfaces: ObjectSurfaces | None = None,
        surface_contact_mm: float = 3.0,
        surface_margin_mm: float = 3.0,
        seed: int = 0,
    ) -> None:
        super().__init__(seed)
        if approach_mm is not None and not (np.isfinite(float(approach_mm)) and float(approach_mm) >= 0):
            raise ValueError(f"approach_mm: expected None or a finite distance >= 0 mm, got {approach_mm!r}")
        if not (np.isfinite(float(max_travel_mm)) and float(max_travel_mm) >= 0):
            raise ValueError(f"max_travel_mm: expected a finite distance >= 0 mm, got {max_travel_mm!r}")
        self.approach_mm = None if approach_mm is None else float(approach_mm)
        self.max_travel_mm = float(max_travel_mm)
        if not float(probe_radius_mm) > 0:
            raise ValueError(f"probe_radius_mm: must be > 0 mm, got {probe_radius_mm!r}")
        self.probe_radius_mm = float(probe_radius_mm)
        if not 0.0 < float(confident) <= 1.0:
            raise ValueError(f"confident: expected a probability in (0, 1], got {confident!r}")
        self.confident = float(confident)
        self._confident = False
        if surfaces is not None:
            if not isinstance(surfaces, ObjectSurfaces):
                raise ValueError(f"surfaces: expected ObjectSurfaces, got {type(surfaces).__name__}")
            if not np.array_equal(surfaces.ids, np.asarray(recognizer.classes_, np.int64)):
                raise ValueError("surfaces: its object ids must be the recognizer's classes_, in that order")
        if criterion == "surface" and surfaces is None:
            raise ValueError("surfaces: criterion='surface' needs ObjectSurfaces of the training explorations")
        self.surfaces = surfaces
        for nm, v in (("surface_contact_mm", surface_contact_mm), ("surface_margin_mm", surface_margin_mm)):
            if not (np.isfinite(float(v)) and float(v) > 0):
                raise ValueError(f"{nm}: must be a finite distance > 0 mm, got {v!r}")
        self.surface_contact_mm = float(surface_contact_mm)
        self.surface_margin_mm = float(surface_margin_mm)
        for attr in ("reference_clouds_", "reference_lengths_", "register", "classes_"):
            if not hasattr(recognizer, attr):
                raise ValueError(
                    f"recognizer: ActiveTouches needs a fitted registration recognizer (ICLAPRecognizer or "
                    f"ICPRecognizer) with {attr}; got {type(recognizer).__name__}"
                )
        if int(top_k) < 2:
            raise ValueError(f"top_k: need >= 2 hypotheses to tell apart, got {top_k}")
        if int(candidates_per_model) < 1:
            raise ValueError(f"candidates_per_model: expected >= 1, got {candidates_per_model}")
        for nm, v in (("contact_radius_mm", contact_radius_mm), ("position_sigma_mm", position_sigma_mm)):
            if not float(v) > 0:
                raise ValueError(f"{nm}: must be > 0 mm, got {v}")
        if not 0.0 < float(word_agreement) < 1.0:
            raise ValueError(f"word_agreement: a probability in (0, 1) is expected, got {word_agreement}")
        if not 0.0 < float(miss_likelihood) <= 1.0:
            raise ValueError(f"miss_likelihood: a probability in (0, 1] is expected, got {miss_likelihood}")
        if not float(min_separation_mm) >= 0:
            raise ValueError(f"min_separation_mm: must be >= 0, got {min_separation_mm}")
        self.recognizer = recognizer
        self.top_k = int(top_k)
        self.candidates_per_model = int(candidates_per_model)
        self.contact_radius_mm = float(contact_radius_mm)
        self.position_sigma_mm = float(position_sigma_mm)
        self.word_agreement = float(word_agreement)
        self.miss_likelihood = float(miss_likelihood)
        self.min_separation_mm = float(min_separation_mm)
        self.table_clearance_mm = float(table_clearance_mm)
        if not 0.0 <= float(prior_mixing) <= 1.0:
            raise ValueError(f"prior_mixing: expected a weight in [0, 1], got {prior_mixing}")
        self.prior_mixing = float(prior_mixing)
        if not 0.0 <= float(spread) < 1.0:
            raise ValueError(f"spread: expected a fraction in [0, 1), got {spread}")
        self.spread = float(spread)
        if candidates_from not in ("top", "all", "pool", "sampled"):
            raise ValueError(f"candidates_from: expected 'top', 'all', 'sampled' or 'pool', got {candidates_from!r}")
        self.candidates_from = candidates_from
        self.miss_evidence = bool(miss_evidence)
        if not float(miss_radius_mm) > 0:
            raise ValueError(f"miss_radius_mm: must be > 0 mm, got {miss_radius_mm}")
        self.miss_radius_mm = float(miss_radius_mm)
        if not float(coverage) >= 0:
            raise ValueError(f"coverage: expected a weight >= 0 (nats), got {coverage}")
        if not float(coverage_mm) > 0:
            raise ValueError(f"coverage_mm: must be > 0 mm, got {coverage_mm}")
        self.coverage = float(coverage)
        self.coverage_mm = float(coverage_mm)
        if not float(support_power) >= 0:
            raise ValueError(f"support_power: expected >= 0, got {support_power}")
        self.support_power = float(support_power)
        if command_frame not in ("arm", "world"):
            raise ValueError(f"command_frame: expected 'arm' or 'world', got {command_frame!r}")
        self.command_frame = command_frame
        if criterion not in CRITERIA:
            raise ValueError(f"criterion: expected one of {CRITERIA}, got {criterion!r}")
        self.criterion = criterion
        if isinstance(warmup, bool) or not isinstance(warmup, (int, np.integer)) or int(warmup) < 1:
            raise ValueError(f"warmup: expected an integer >= 1 (contact readings), got {warmup!r}")
        self.warmup = int(warmup)
        if touch_evidence is not None and not 0.5 < float(touch_evidence) < 1.0:
            raise ValueError(f"touch_evidence: expected None or a probability in (0.5, 1), got {touch_evidence!r}")
        self.touch_evidence = None if touch_evidence is None else float(touch_evidence)
        if not float(evidence_radius_mm) > 0:
            raise ValueError(f"evidence_radius_mm: must be > 0 mm, got {evidence_radius_mm}")
        self.evidence_radius_mm = float(evidence_radius_mm)
        self._missed: list[np.ndarray] = []  # planned touches that found no surface (observe), arm frame
        self._hits: list[np.ndarray] = []  # planned touches that gave a contact
        # guarded touches: commanded point, normal, measured depth along it (nan: a miss)
        self._probes: list[tuple[np.ndarray, np.ndarray, float]] = []
        sensor = getattr(recognizer, "sensor_", None)
        rows, cols, pitch = (14, 6, (3.4, 3.4)) if sensor is None else (sensor.rows, sensor.cols, sensor.pitch_mm)
        hx, hy = 0.5 * cols * pitch[0], 0.5 * rows * pitch[1]
        self._corners = np.array([[hx, hy], [hx, -hy], [-hx, hy], [-hx, -hy]])
        if initial is not None and initial != "random" and not isinstance(initial, TouchPolicy):
            raise ValueError(f"initial: expected a TouchPolicy, 'random' or None, got {initial!r}")
        self.initial: TouchPolicy | None = RandomTouches(seed) if isinstance(initial, str) else initial
        clouds = recognizer.reference_clouds_.detach().cpu().to(torch.float64).numpy()
        lengths = recognizer.reference_lengths_.cpu().numpy()
        self._clouds = [clouds[j, : int(lengths[j])] for j in range(len(lengths))]
        ori = getattr(recognizer, "reference_orientations_", None)
        if ori is None or np.isnan(ori[0, 0, 0]):
            raise ValueError(
                "recognizer: its reference readings have no pad orientations (fit it on explorations with orientations)"
            )
        self._rot = [quaternion_to_matrix(ori[j, : int(lengths[j])]) for j in range(len(lengths))]
        self._has_words = clouds.shape[2] > 3
        scale = float(getattr(recognizer, "label_scale_", 1.0))
        self._words = [np.rint(c[:, 3] / scale).astype(np.int64) if self._has_words else None for c in self._clouds]
        self._k = int(getattr(recognizer, "k", 1)) if self._has_words else 1

    # -- episode ---------------------------------------------------------------------
    def reset(self, episode: int = 0, pool: ContactPool | None = None) -> ActiveTouches:
        super().reset(episode, pool)
        self._missed = []
        self._hits = []
        self._probes = []
        if self.initial is not None:
            self.initial.reset(episode, pool)
        return self

    def observe(self, touch: Touch, reading: TouchReading) -> None:
        """Tell the policy what a touch gave (a miss is not proposed again)."""
        if touch.frame != self.command_frame:  # e.g. a world-frame warm-up touch of the pool: no evidence here
            return
        contact = bool(getattr(reading, "contact", True))
        if contact:
            self._hits.append(np.asarray(touch.point, np.float64))
        else:
            self._missed.append(np.asarray(touch.point, np.float64))
        if touch.approach_mm is not None:
            c, n = np.asarray(touch.point, np.float64), np.asarray(touch.normal, np.float64)
            n = n / np.linalg.norm(n)
            depth = float((np.asarray(reading.position, np.float64) - c) @ n) if contact else float("nan")
            self._probes.append((c, n, depth))

    # -- hypotheses ------------------------------------------------------------------
    def hypotheses(self, readings: Exploration, result: ICPResult | None = None) -> Hypotheses:
        """The top-K hypotheses of ``readings`` (one registration, or ``result`` of ``recognizer.register([readings])``).

        With ``miss_evidence`` the recognizer's posterior is multiplied, per
        earlier missed touch (:meth:`observe`), by ``miss_likelihood`` for
        every model that expected a contact there (a model point within
        ``miss_radius_mm`` of the missed point, under that model's transform):
        the recognizers see contact readings only, but a touch in the air says
        that the models which put a surface there are wrong.
        """
        proba, R_all, t_all = self._evidence_posterior(readings, result)
        self._confident = bool(proba.max() >= self.confident)
        K = min(self.top_k, len(proba))
        idx = np.argsort(-proba, kind="stable")[:K]
        prior = proba[idx] / proba[idx].sum()
        prior = (1.0 - self.prior_mixing) * prior + self.prior_mixing / K  # planning prior (see the class)
        return Hypotheses(np.asarray(self.recognizer.classes_)[idx], idx, prior, R_all[idx], t_all[idx])

    def _touch_log_likelihood(self, R_all: np.ndarray, t_all: np.ndarray) -> np.ndarray:
        """(M,) log-likelihood of the outcomes of this episode's planned touches under every model, up to a constant.

        A model "expects a contact" at a touched point when one of its reference
        readings lies within ``evidence_radius_mm`` of it (under its transform);
        each outcome is what the model expects with probability ``touch_evidence`` q:
        a contact or a miss where it expected one adds log q, the other outcome log (1 - q).
        """
        out = np.zeros(len(R_all))
        q = float(cast(float, self.touch_evidence))
        if self._probes:
            return self._probe_log_likelihood(R_all, t_all, q)
        for pts, contact in ((self._missed, False), (self._hits, True)):
            if not pts:
                continue
            P = np.stack(pts)
            for j in range(len(R_all)):
                local = P @ R_all[j].T + t_all[j]
                d2 = ((local[:, None, :] - self._clouds[j][None, :, :3]) ** 2).sum(-1).min(axis=1)
                expects = d2 <= self.evidence_radius_mm**2
                agree = expects if contact else ~expects
                out[j] += np.where(agree, math.log(q), math.log(1.0 - q)).sum()
        return out - out.max()

    def predicted_depths(
        self, R_all: np.ndarray, t_all: np.ndarray, points: np.ndarray, normals: np.ndarray
    ) -> np.ndarray:
        """(M, C) depth along the normal (mm) at which each model expects a guarded touch to meet it; NaN: a miss.

        A guarded touch at ``points`` (C, 3) arm-frame mm, approaching along
        ``-normals`` (C, 3), meets model j (under its transform ``R_all[j]``,
        ``t_all[j]``: arm -> model frame) where its first reference reading lies
        along the line: the reference pad centres within ``probe_radius_mm`` of
        the line whose pad faces the same way (normals within 60 degrees),
        between ``approach_mm`` out and ``max_travel_mm`` in; the outermost one.
        """
        C = len(points)
        out = np.full((len(R_all), C), np.nan)
        lo, hi = -self.max_travel_mm, float(self.approach_mm or 0.0)
        r2 = self.probe_radius_mm**2
        for j in range(len(R_all)):
            c = points @ R_all[j].T + t_all[j]  # (C, 3) model frame
            n = normals @ R_all[j].T
            X = self._clouds[j][:, :3]
            ref_n = -self._rot[j][:, :, 2]  # (N, 3) outward normals of the reference readings
            cos = n @ ref_n.T  # (C, N)
            # surfels: the pad plane of every reference reading, a disc of radius probe_radius_mm about its
            # centre; the line c + s n meets the plane of reading i at s = (X_i - c) . n_i / (n . n_i)
            v = X[None, :, :] - c[:, None, :]  # (C, N, 3)
            s = (v * ref_n[None]).sum(-1) / np.where(cos > 0.5, cos, 1.0)
            hitp = c[:, None, :] + s[:, :, None] * n[:, None, :] - X[None]  # (C, N, 3) hit point - centre
            ok = (cos > 0.5) & ((hitp * hitp).sum(-1) <= r2) & (s >= lo) & (s <= hi)
            best = np.where(ok, s, -np.inf).max(axis=1)
            out[j] = np.where(np.isfinite(best), best, np.nan)
        return out

    def _probe_log_likelihood(self, R_all: np.ndarray, t_all: np.ndarray, q: float) -> np.ndarray:
        """(M,) log-likelihood of this episode's guarded-touch outcomes under every model (depth evidence).

        The depth d at which a guarded touch met the object is measured (arm
        position along the commanded normal). Model j expects depth d_j
        (:meth:`predicted_depths`) or a miss. Contact density
        ``q N(d - d_j; sigma) + (1 - q) / W`` where j expects one, ``(1 - q) / W``
        where it expects a miss (W: the travel window); a miss has probability
        ``1 - q`` where j expects a contact, ``q`` where it expects none.
        ``sigma = position_sigma_mm``.
        """
        P = np.stack([p[0] for p in self._probes])
        N = np.stack([p[1] for p in self._probes])
        d = np.array([p[2] for p in self._probes])
        pred = self.predicted_depths(R_all, t_all, P, N)  # (M, T)
        W = max(float(self.approach_mm or 0.0) + self.max_travel_mm, 1.0)
        sig = self.position_sigma_mm
        hit = np.isfinite(d)[None, :]
        expects = np.isfinite(pred)
        gauss = np.exp(-0.5 * ((d[None, :] - np.nan_to_num(pred)) / sig) ** 2) / (math.sqrt(2 * math.pi) * sig)
        dens = np.where(expects, q * gauss + (1 - q) / W, 1.0 / W)  # no reference reading there: no prediction
        miss = np.where(expects, 1 - q, 0.5)
        out = np.where(hit, np.log(dens), np.log(miss)).sum(axis=1)
        return out - out.max()

    def expected_probe_gain(self, hyp: Hypotheses, points: np.ndarray, normals: np.ndarray) -> np.ndarray:
        """(C,) expected entropy reduction (nats) over the hypotheses of a guarded touch at each candidate.

        Honest outcomes: under hypothesis h a guarded touch meets the object at
        h's predicted depth along the commanded line (:meth:`predicted_depths`),
        or misses; the likelihood of that outcome under g is the depth model of
        :meth:`_probe_log_likelihood`. A place where the hypotheses put the
        surface at different depths (or where some put none) is informative.
        """
        q = float(self.touch_evidence or 0.8)
        pred = self.predicted_depths(hyp.rotation, hyp.translation, points, normals)  # (K, C)
        W = max(float(self.approach_mm or 0.0) + self.max_travel_mm, 1.0)
        sig = self.position_sigma_mm
        e = np.isfinite(pred)
        pz = np.nan_to_num(pred)
        gauss = np.exp(-0.5 * ((pz[:, None] - pz[None, :]) / sig) ** 2) / (math.sqrt(2 * math.pi) * sig)  # (h, g, C)
        both = e[:, None] & e[None, :]
        # h's outcome is the contact it predicts; a model without a prediction there has the flat density 1 / W;
        # where h has no prediction its outcome is unknown: no information (L = 1 for every g)
        L = np.where(both, q * gauss + (1 - q) / W, np.where(e[:, None], 1.0 / W, 1.0))
        p = hyp.prior
        post = p[None, :, None] * L
        post = post / post.sum(axis=1, keepdims=True)
        return float(entropy(p)) - (p[:, None] * entropy(post, axis=1)).sum(axis=0)

    def contact_probability(self, index: np.ndarray, R: np.ndarray, t: np.ndarray, points: np.ndarray) -> np.ndarray:
        """(K, C) probability that a touch at ``points`` (C, 3) arm-frame mm makes contact, under models ``index``.

        From the dense contact surface of each model (``surfaces``) under its
        transform (``R`` (K, 3, 3), ``t`` (K, 3): arm -> model frame): with d
        the distance to the nearest surface point, ``q = touch_evidence`` where
        ``d <= surface_contact_mm`` (the touch's reach), ``1 - q`` where
        ``d >= surface_contact_mm + surface_margin_mm``, linear between.
        """
        surf = cast(ObjectSurfaces, self.surfaces)
        q = float(self.touch_evidence or 0.8)
        out = np.empty((len(index), len(points)))
        for k, j in enumerate(np.asarray(index, np.int64)):
            d = surf.distance(int(j), points @ R[k].T + t[k])
            f = np.clip((d - self.surface_contact_mm) / self.surface_margin_mm, 0.0, 1.0)
            out[k] = q + (1.0 - 2.0 * q) * f
        return out

    def _surface_log_likelihood(self, R_all: np.ndarray, t_all: np.ndarray, positions: np.ndarray) -> np.ndarray:
        """(M,) log-likelihood of the readings and of this episode's planned misses (:meth:`contact_probability`).

        Every contact reading at ``positions`` (T, 3) arm-frame mm says "surface
        here" (probability ``contact_probability`` of the model there); every
        planned touch that missed says "no surface within reach here".
        """
        out = np.zeros(len(R_all))
        idx = np.arange(len(R_all))
        P = np.asarray(positions, np.float64).reshape(-1, 3)
        if len(P):
            out += np.log(self.contact_probability(idx, R_all, t_all, P)).sum(axis=1)
        if self._missed:
            out += np.log(1.0 - self.contact_probability(idx, R_all, t_all, np.stack(self._missed))).sum(axis=1)
        return out - out.max()

    def posterior(self, readings: Exploration, result: ICPResult | None = None) -> np.ndarray:
        """(M,) the policy's posterior over ``recognizer.classes_``: the recognizer's times the touch evidence.

        The evidence is that of the criterion (``"surface"``: the readings and
        the planned misses against the dense surfaces; otherwise
        ``touch_evidence``, or the miss-only model); :meth:`hypotheses` plans with it.
        """
        return self._evidence_posterior(readings, result)[0]

    def _evidence_posterior(
        self, readings: Exploration, result: ICPResult | None
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The posterior of :meth:`posterior`, (M,), and the transforms (M, 3, 3), (M, 3) of one registration."""
        rec = self.recognizer
        if result is None:
            result = rec.register([readings])
        proba = np.asarray(rec.proba_from_registration(result, [len(readings)])[0], np.float64)
        R_all = result.rotation[0, :, :3, :3].detach().cpu().to(torch.float64).numpy()
        t_all = result.translation[0, :, :3].detach().cpu().to(torch.float64).numpy()
        missed = getattr(self, "_missed", None)
        if self.criterion == "surface":
            proba = proba * np.exp(self._surface_log_likelihood(R_all, t_all, readings.positions))
            proba = proba / proba.sum()
        elif self.touch_evidence is not None:
            proba = proba * np.exp(self._touch_log_likelihood(R_all, t_all))
            proba = proba / proba.sum()
        elif self.miss_evidence and missed:
            pts = np.stack(missed)
            logw = np.zeros(len(proba))
            for j in range(len(proba)):
                local = pts @ R_all[j].T + t_all[j]  # world (arm frame) -> model frame
                d2 = ((local[:, None, :] - self._clouds[j][None, :, :3]) ** 2).sum(-1).min(axis=1)
                logw[j] = np.log(self.miss_likelihood) * float((d2 <= self.miss_radius_mm**2).sum())
            proba = proba * np.exp(logw - logw.max())
            proba = proba / proba.sum()
        return proba, R_all, t_all

    def _surface_candidates(self, hyp: Hypotheses):
        """Arm-frame candidates from the dense surfaces of the hypotheses: points, normals, pad rotations, model ids."""
        surf = cast(ObjectSurfaces, self.surfaces)
        pts, nrm, rots, src = [], [], [], []
        for k, j in enumerate(hyp.index):
            P = surf.points[int(j)]
            pick = self._rng.choice(len(P), size=min(self.candidates_per_model, len(P)), replace=False)
            Rk, tk = hyp.rotation[k], hyp.translation[k]
            pts.append((P[pick] - tk) @ Rk)
            Rp = np.einsum("ji,njk->nik", Rk, surf.pad_rotations(int(j), pick))
            rots.append(Rp)
            nrm.append(-Rp[:, :, 2])
            src.append(np.full(len(pick), int(hyp.ids[k])))
        return np.concatenate(pts), np.concatenate(nrm), np.concatenate(rots), np.concatenate(src)

    def expected_contact_gain(self, hyp: Hypotheses, points: np.ndarray) -> np.ndarray:
        """(C,) expected entropy reduction (nats) over the hypotheses of the contact-or-miss outcome at ``points``."""
        pc = self.contact_probability(hyp.index, hyp.rotation, hyp.translation, points)  # (K, C)
        p = hyp.prior[:, None]
        gain = np.full(len(points), float(entropy(hyp.prior)))
        for lik in (pc, 1.0 - pc):
            joint = p * lik
            po = joint.sum(axis=0)
            gain -= po * entropy(joint / np.maximum(po, 1e-300), axis=0)
        return gain

    def _replay(self, hyp: Hypotheses, readings: Exploration) -> Touch:
        """A reference reading of the most probable hypothesis, drawn at random (see the class, ``criterion="replay"``)."""
        k = 0  # hypotheses are sorted by the posterior (evidence included)
        one = Hypotheses(hyp.ids[:1], hyp.index[:1], np.ones(1), hyp.rotation[:1], hyp.translation[:1])
        pts, nrm, rots, src = self._candidates(one)
        taken = np.asarray(readings.positions, np.float64)
        if self._missed:
            taken = np.concatenate([taken, np.stack(self._missed)])
        dmin = np.sqrt(((pts[:, None, :] - taken[None, :, :]) ** 2).sum(-1)).min(axis=1)
        low = pts[:, 2] + (self._corners @ rots[:, 2, :2].T).min(axis=0)
        ok = np.flatnonzero((dmin >= self.min_separation_mm) & (low >= self.table_clearance_mm))
        i = int(ok[0]) if len(ok) else 0  # the candidates are a random sample of the cloud: the first usable one
        self._used.append(-1)
        return Touch(
            pts[i].copy(),
            nrm[i].copy(),
            _in_plane_angle(nrm[i], rots[i]),
            None,
            score=float(hyp.prior[k]),
            model=int(src[i]),
            frame=self.command_frame,
            approach_mm=self.approach_mm,
            max_travel_mm=self.max_travel_mm,
        )

    def _candidates(self, hyp: Hypotheses):
        """World-frame candidates: points (C, 3), normals (C, 3), pad rotations (C, 3, 3), source model ids (C,)."""
        pts, nrm, rots, src = [], [], [], []
        chosen = 0
        if self.candidates_from == "sampled":  # posterior sampling: one hypothesis drawn from the planning prior
            chosen = int(self._rng.choice(len(hyp.index), p=hyp.prior / hyp.prior.sum()))
        for k, j in enumerate(hyp.index):
            if self.candidates_from in ("top", "sampled") and k != chosen:
                continue
            cloud = self._clouds[j]
            n = len(cloud)
            pick = self._rng.choice(n, size=min(self.candidates_per_model, n), replace=False)
            q = cloud[pick, :3]
            Rk, tk = hyp.rotation[k], hyp.translation[k]
            pts.append((q - tk) @ Rk)  # R^T (q - t): model frame -> world
            Rp = np.einsum("ji,njk->nik", Rk, self._rot[j][pick])  # R^T R_pad
            rots.append(Rp)
            nrm.append(-Rp[:, :, 2])  # pad z is -(outward surface normal)
            src.append(np.full(len(pick), int(hyp.ids[k])))
        return np.concatenate(pts), np.concatenate(nrm), np.concatenate(rots), np.concatenate(src)

    def _pool_candidates(self):
        """Unused contacts of the operator's pool (world frame) as candidates; model ids -1."""
        n = self._need_pool()
        free = np.setdiff1d(np.arange(n), np.asarray([i for i in self._used if i >= 0], np.int64))
        pool = self._pool
        normals = getattr(pool, "pad_normals", None)
        normals = pool.normals if normals is None else normals
        from ..sim.sensor_model import pad_frames_from_normals

        rots = pad_frames_from_normals(np.asarray(normals, np.float64)[free], np.asarray(pool.angles, np.float64)[free])
        self._free = free
        return np.asarray(pool.points, np.float64)[free], -rots[:, :, 2], rots, -np.ones(len(free), np.int64)

    def _outcomes(self, hyp: Hypotheses, points: np.ndarray):
        """Per hypothesis the expected outcome of touching ``points`` (C, 3) world mm.

        Returns hit (K, C) bool, world positions (K, C, 3), words (K, C) (-1 without words).
        """
        K, C = len(hyp.index), len(points)
        hit = np.zeros((K, C), bool)
        pos = np.zeros((K, C, 3))
        words = np.full((K, C), -1, np.int64)
        for k, j in enumerate(hyp.index):
            Rk, tk = hyp.rotation[k], hyp.translation[k]
            local = points @ Rk.T + tk  # world -> model frame
            cloud = self._clouds[j][:, :3]
            d2 = ((local[:, None, :] - cloud[None, :, :]) ** 2).sum(-1)
            nn = np.argmin(d2, axis=1)
            hit[k] = d2[np.arange(C), nn] <= self.contact_radius_mm**2
            pos[k] = (cloud[nn] - tk) @ Rk
            if self._has_words:
                words[k] = self._words[j][nn]
        return hit, pos, words

    def expected_information_gain(self, hyp: Hypotheses, points: np.ndarray) -> np.ndarray:
        """(C,) expected entropy reduction (nats) of touching each of ``points`` (C, 3) world mm."""
        hit, pos, words = self._outcomes(hyp, points)
        p = hyp.prior  # (K,)
        # L[h, g, c]: likelihood of h's predicted outcome at candidate c under hypothesis g
        d2 = ((pos[:, None] - pos[None, :]) ** 2).sum(-1)  # (K, K, C)
        both = hit[:, None] & hit[None, :]
        L = np.exp(-d2 / (2.0 * self.position_sigma_mm**2))
        if self._has_words and self._k > 1:
            same = words[:, None] == words[None, :]
            L = L * np.where(same, self.word_agreement, (1.0 - self.word_agreement) / (self._k - 1))
            L = L / self.word_agreement  # scale: an identical outcome has likelihood 1
        # a contact where g expects none is a reading far from g's cloud (miss_likelihood). h's outcome is a
        # miss: with miss_evidence the policy keeps it (see hypotheses), so a g that expects a contact there
        # has miss_likelihood; without, the recognizers see nothing (1 for every g)
        h_miss = np.where(hit[None, :], self.miss_likelihood, 1.0) if self.miss_evidence else 1.0
        L = np.where(both, L, np.where(hit[:, None], self.miss_likelihood, h_miss))
        post = p[None, :, None] * L  # (h, g, c)
        post = post / post.sum(axis=1, keepdims=True)
        expected = (p[:, None] * entropy(post, axis=1)).sum(axis=0)  # (C,)
        return float(entropy(p)) - expected

    def expected_truth_gain(
        self, hyp: Hypotheses, points: np.ndarray, readings: Exploration, result: ICPResult | None = None
    ) -> np.ndarray:
        """(C,) expected gain of the recognizer's log-probability of the true object by touching ``points`` (C, 3) mm.

        Scored by the recognizer itself: under hypothesis h, a touch at c
        gives a contact where h has a reference reading within
        ``contact_radius_mm`` (else a miss); the reading is *at the commanded
        point* c (the arm reports where the pad is) with the label
        coordinates of h's nearest reference reading (the word h expects
        there). That reading is appended to the current readings and every
        model g is re-scored with its current transform fixed,
        ``e'_g = (n e_g + d_g^2) / (n + 1)`` (d_g the recognizer's own
        nearest-neighbour distance, label axes included), then normalised and
        softmin-ed as ``proba_from_registration`` does (with the recognizer's
        pose prior, if any: ``+ D_g^2 / ((n + 1) s^2)``, D_g the displacement of
        g's reference cloud under its fixed transform). A miss leaves the
        recognizer's posterior unchanged (it sees contacts only). The score is

            sum_h p_h [log p'(h | o_h) - log p(h)]

        (p_h: the planning prior of :meth:`hypotheses`, misses included). A
        contact at a place chosen from g's cloud lies, by construction, on g's
        references: it raises g under *every* hypothesis, so it scores low
        unless g is likely; the entropy criterion rewards it (any confident
        posterior has low entropy), which is what made it confirm wrong
        favourites.
        """
        from ..registration import normalize_errors

        rec = self.recognizer
        if result is None:
            result = rec.register([readings])
        n = len(readings)
        R = result.rotation[0].detach().cpu().to(torch.float64).numpy()  # (M, D, D) test -> model
        t = result.translation[0].detach().cpu().to(torch.float64).numpy()  # (M, D)
        err = result.error[0].detach().cpu().to(torch.float64).numpy()  # (M,)
        M, D = len(err), R.shape[-1]
        K, C = len(hyp.index), len(points)
        hit = np.zeros((K, C), bool)
        y = np.zeros((K, C, D))
        y[:, :, :3] = points[None]
        for k, j in enumerate(hyp.index):
            local = points @ R[j, :3, :3].T + t[j, :3]
            cloud = self._clouds[j]
            d2 = ((local[:, None, :] - cloud[None, :, :3]) ** 2).sum(-1)
            nn = np.argmin(d2, axis=1)
            hit[k] = d2[np.arange(C), nn] <= self.contact_radius_mm**2
            if D > 3:
                y[k, :, 3:] = cloud[nn, 3:D]
        Y = y.reshape(K * C, D)
        new = np.empty((K * C, M))
        for g in range(M):
            local = Y @ R[g].T + t[g]
            cg = self._clouds[g][:, :D]
            d2 = (local**2).sum(1)[:, None] - 2.0 * local @ cg.T + (cg**2).sum(1)[None, :]
            new[:, g] = (n * err[g] + np.maximum(d2.min(axis=1), 0.0)) / (n + 1)
        cur_pen = err
        disp = rec.pose_displacement(result) if hasattr(rec, "pose_displacement") else None
        if disp is not None:  # the recognizer's pose prior: the transforms are fixed, the readings one more
            scale = rec.pose_prior_mm_
            new = pose_penalized_errors(
                torch.as_tensor(new), torch.full((K * C,), n + 1), disp.expand(K * C, M), scale
            ).numpy()
            cur_pen = pose_penalized_errors(torch.as_tensor(err[None]), torch.tensor([n]), disp, scale)[0].numpy()
        norm = normalize_errors(torch.as_tensor(new)).numpy()
        proba = rec.proba_from_scores(-norm, np.full(K * C, n + 1)).reshape(K, C, M)
        cur_err = normalize_errors(torch.as_tensor(cur_pen[None])).numpy()
        cur = rec.proba_from_scores(-cur_err, np.array([n]))[0]  # (M,)
        tiny = 1e-300
        after = np.where(hit, np.log(proba[np.arange(K), :, hyp.index] + tiny), np.log(cur[hyp.index] + tiny)[:, None])
        return (hyp.prior[:, None] * (after - np.log(cur[hyp.index] + tiny)[:, None])).sum(axis=0)

    # -- proposal --------------------------------------------------------------------
    def propose(self, readings: Exploration | None = None, result: ICPResult | None = None) -> Touch:
        """The next touch for ``readings`` (None or empty: the ``initial`` policy's).

        Args:
            readings: the readings so far (world frame).
            result: optional ``recognizer.register([readings])`` (reuse one registration).
        """
        if readings is None or len(readings) == 0:
            if self.initial is None:
                raise ValueError("readings: ActiveTouches needs at least one reading (initial=None)")
            t = self.initial.propose(readings)
            self._used.append(-1)
            return t
        if self.initial is not None and self._pool is not None and len(readings) < self.warmup:
            t = self.initial.propose(readings)
            self._used.append(-1)
            return t
        hyp = self.hypotheses(readings, result)
        if self.criterion == "replay" or (self.criterion in ("probe", "surface") and self._confident):
            return self._replay(hyp, readings)
        if self.criterion == "surface":
            pts, nrm, rots, src = self._surface_candidates(hyp)
        elif self.candidates_from == "pool":
            pts, nrm, rots, src = self._pool_candidates()
        else:
            pts, nrm, rots, src = self._candidates(hyp)
        if self.min_separation_mm > 0:
            taken = np.asarray(readings.positions, np.float64)
            if getattr(self, "_missed", None):
                taken = np.concatenate([taken, np.stack(self._missed)])
            dmin = np.sqrt(((pts[:, None, :] - taken[None, :, :]) ** 2).sum(-1)).min(axis=1)
            keep = dmin >= self.min_separation_mm
            if keep.any():
                pts, nrm, rots, src = pts[keep], nrm[keep], rots[keep], src[keep]
        # the pad must stay above the table (z = 0): lowest pad corner
        low = pts[:, 2] + (self._corners @ rots[:, 2, :2].T).min(axis=0)
        clear = low >= self.table_clearance_mm
        if clear.any():
            pts, nrm, rots, src = pts[clear], nrm[clear], rots[clear], src[clear]
        if self.criterion == "recognizer":
            gain = self.expected_truth_gain(hyp, pts, readings, result)
        elif self.criterion == "probe":
            gain = self.expected_probe_gain(hyp, pts, nrm)
        elif self.criterion == "surface":
            gain = self.expected_contact_gain(hyp, pts)
        else:
            gain = self.expected_information_gain(hyp, pts)
        if self.coverage > 0:
            gain = gain + self.coverage * self._coverage(hyp, pts, np.asarray(readings.positions, np.float64))
        if self.support_power > 0:
            gain = gain * self.support(hyp, pts) ** self.support_power
        best = np.flatnonzero(gain >= gain.max() * (1.0 - self.spread) - 1e-12)
        if len(best) > 1 and self.spread > 0:  # near-best candidates: the one farthest from the readings
            taken = np.asarray(readings.positions, np.float64)
            far = np.sqrt(((pts[best, None, :] - taken[None, :, :]) ** 2).sum(-1)).min(axis=1)
            best = best[far >= far.max() - 1e-9]
        i = int(best[self._rng.integers(len(best))]) if len(best) > 1 else int(best[0])
        angle = _in_plane_angle(nrm[i], rots[i])
        if self.candidates_from == "pool":
            j = int(np.flatnonzero(np.all(np.asarray(self._pool.points, np.float64) == pts[i], axis=1))[0])
            t = self._pool_touch(j)
            t.score = float(gain[i])
            return t
        self._used.append(-1)
        return Touch(
            pts[i].copy(),
            nrm[i].copy(),
            angle,
            None,
            score=float(gain[i]),
            model=int(src[i]),
            frame=self.command_frame,
            approach_mm=self.approach_mm,
            max_travel_mm=self.max_travel_mm,
        )

    def support(self, hyp: Hypotheses, points: np.ndarray) -> np.ndarray:
        """(C,) probability (planning prior) that a touch at ``points`` lands where the true model has
        reference readings (within ``contact_radius_mm``): a reading off every reference of the true object
        (a face or an edge its training explorations never touched) raises its registration error."""
        hit, _, _ = self._outcomes(hyp, points)
        return hyp.prior @ hit.astype(np.float64)

    def _coverage(self, hyp: Hypotheses, points: np.ndarray, taken: np.ndarray) -> np.ndarray:
        """(C,) probability of a contact (under the planning prior) times the novelty of the place,
        ``1 - exp(-d^2 / (2 coverage_mm^2))`` with d the distance to the nearest reading (mm)."""
        hit, _, _ = self._outcomes(hyp, points)
        p_contact = hyp.prior @ hit.astype(np.float64)
        d2 = ((points[:, None, :] - taken[None, :, :]) ** 2).sum(-1).min(axis=1)
        return p_contact * (1.0 - np.exp(-d2 / (2.0 * self.coverage_mm**2)))


def _in_plane_angle(normal: np.ndarray, rotation: np.ndarray) -> float:
    """The in-plane angle (rad) of a pad rotation (3, 3) about the outward ``normal`` (see pad_frames_from_normals)."""
    from ..sim.sensor_model import pad_frames_from_normals

    F0 = pad_frames_from_normals(normal[None], np.zeros(1))[0]
    x = rotation[:, 0]
    return float(math.atan2(float(x @ F0[:, 1]), float(x @ F0[:, 0])))
