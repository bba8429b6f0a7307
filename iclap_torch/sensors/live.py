"""Live recognition: classify the object touch by touch while it is explored."""

from __future__ import annotations

import sys
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import IO, TYPE_CHECKING, Any, Literal, cast

import numpy as np

from .driver import WTSSensor
from .poses import PoseSource
from .recorder import Readings, acquire

if TYPE_CHECKING:  # names for the hints only (sensors import no later stage at run time)
    from ..active import Touch, TouchPolicy
    from ..recognizers import RecognizerBase

__all__ = ["LiveResult", "recognize_live", "top_k"]


@dataclass
class LiveResult:
    """Outcome of :func:`recognize_live`.

    Attributes:
        object_id: the most probable object id after the last touch (None if no touch).
        probability: its probability.
        touches: contacts used.
        history: per touch, the top-k list of (object_id, probability).
        end: why it stopped ("recognized", "contacts", "duration", ...).
        name: the object's name (the model's training names; "id N" without).
        suggestions: per touch, the next touch suggested (``--suggest``), else empty.
    """

    object_id: int | None
    probability: float
    touches: int
    history: list = field(default_factory=list)
    end: str = ""
    name: str | None = None
    suggestions: list = field(default_factory=list)


def top_k(proba: np.ndarray, classes: np.ndarray, k: int = 3) -> list[tuple[int, float]]:
    """The ``k`` (>= 1) most probable classes: [(object_id, probability)] from (n_classes,) probabilities."""
    if isinstance(k, bool) or not isinstance(k, (int, np.integer)) or k < 1:
        raise ValueError(f"k: expected an integer >= 1, got {k!r}")
    if np.ndim(proba) != 1:
        raise ValueError(f"proba: expected (n_classes,) probabilities, got shape {np.shape(proba)}")
    p = np.asarray(proba, np.float64).reshape(-1)
    c = np.asarray(classes).reshape(-1)
    if p.shape != c.shape:
        raise ValueError(f"proba: expected {c.shape[0]} probabilities (one per class), got {p.shape[0]}")
    order = np.argsort(-p, kind="stable")[:k]
    return [(int(c[i]), float(p[i])) for i in order]


def recognize_live(
    sensor: WTSSensor,
    poses: PoseSource,
    recognizer: RecognizerBase,
    *,
    threshold: float = 0.9,
    max_touches: int | None = None,
    min_touches: int = 1,
    names: dict | None = None,
    out: IO[str] | Literal["stdout"] | None = "stdout",
    k: int = 3,
    suggest: TouchPolicy | None = None,
    on_suggest: Callable[[Touch], object] | None = None,
    posterior: Literal["recognizer", "policy"] = "recognizer",
    **acquire_kwargs: Any,
) -> LiveResult:
    """Explore an object with the sensor and print the top-k guesses after every contact.

    After each new contact the readings so far form one test exploration;
    ``recognizer.predict_proba([exploration])`` (a fitted recognizer, e.g.
    from ``iclap_torch.recognizers.load_recognizer``) gives (1, n_classes)
    probabilities over ``recognizer.classes_``. Stops when the top probability
    reaches ``threshold`` or after ``max_touches`` contacts.

    Args:
        sensor: an open WTSSensor.
        poses: a pose source.
        recognizer: fitted, with ``predict_proba`` and ``classes_``.
        threshold: stop once the top probability is >= this (in (0, 1]).
        max_touches: stop after this many contacts (None: until duration / Ctrl-C).
        min_touches: never stop early before this many contacts (single-touch
            probabilities of the registration recognizers can be overconfident).
        names: {object_id: name} for printing (default: ``recognizer.object_names_`` if present).
        out: text stream for the per-touch lines (default ``sys.stdout`` at call time; None: silent).
        k: how many candidates to print.
        suggest: an :class:`~iclap_torch.active.ActiveTouches` (or any policy
            with ``propose(readings)``): after each contact the next suggested
            touch is printed (world mm, pad normal) and kept in ``suggestions``.
        on_suggest: ``on_suggest(touch)`` called with every suggestion (e.g. to
            steer an arm or the emulator, :mod:`iclap_torch.sensors.follow`).
        posterior: ``"recognizer"`` (default): the printed probabilities and the
            stopping rule are the recognizer's; ``"policy"``: those of the
            ``suggest`` policy's own posterior (``ActiveTouches.posterior``: the
            recognizer's times the evidence of the planned touches; with
            ``criterion="surface"`` measured better calibrated, docs/active.md).
        **acquire_kwargs: rate_hz, duration_s, baseline_frames, threshold of
            contact segmentation as ``contact_threshold``, min_taxels, mode, progress.
    """
    if isinstance(out, str) and out == "stdout":
        out = sys.stdout
    if not (0.0 < float(threshold) <= 1.0):
        raise ValueError(f"threshold: must be in (0, 1], got {threshold!r}")
    if int(min_touches) < 1:
        raise ValueError(f"min_touches: must be >= 1, got {min_touches}")
    if not hasattr(recognizer, "predict_proba") or not hasattr(recognizer, "classes_"):
        raise ValueError("recognizer: expected a fitted recognizer with predict_proba and classes_")
    if names is None:
        names = dict(getattr(recognizer, "object_names_", None) or {})
    if suggest is not None and not hasattr(suggest, "propose"):
        raise ValueError(f"suggest: expected a touch policy with propose(readings), got {type(suggest).__name__}")
    if posterior not in ("recognizer", "policy"):
        raise ValueError(f"posterior: expected 'recognizer' or 'policy', got {posterior!r}")
    if posterior == "policy" and not hasattr(suggest, "posterior"):
        raise ValueError("posterior: 'policy' needs a suggest policy with posterior(readings) (ActiveTouches)")
    classes = np.asarray(recognizer.classes_)
    state = LiveResult(None, 0.0, 0)
    if "contact_threshold" in acquire_kwargs:
        acquire_kwargs["threshold"] = acquire_kwargs.pop("contact_threshold")

    def on_contact(readings: Readings, n: int) -> bool:
        if len(readings.frames) == 0:
            return False
        e = readings.to_exploration(0, 0)
        result = None
        if suggest is not None and hasattr(recognizer, "proba_from_registration"):
            result = recognizer.register([e])  # one registration for the posterior and the suggestion
            if posterior == "policy":
                own = cast(Any, suggest).posterior  # checked above: the policy has one
                proba = np.asarray(own(e, result=result), np.float64)[None, :]
            else:
                proba = recognizer.proba_from_registration(result, [len(e)])
        else:
            proba = np.asarray(recognizer.predict_proba([e]), np.float64)
        top = top_k(proba[0], classes, k)
        state.history.append(top)
        state.touches = n
        state.object_id, state.probability = top[0]
        if out is not None:
            text = "  ".join(f"{i + 1}. {names.get(oid, oid)} {p:.3f}" for i, (oid, p) in enumerate(top))
            out.write(f"touch {n} ({len(e)} readings): {text}\n")
            out.flush()
        done = n >= min_touches and state.probability >= threshold
        if suggest is not None and not done:
            propose: Callable[..., Touch] = suggest.propose  # ActiveTouches also takes the registration
            try:
                t = propose(e, result=result) if result is not None else propose(e)
            except TypeError:
                t = propose(e)
            state.suggestions.append(t)
            if out is not None:
                src = (
                    ""
                    if t.model is None
                    else f" (separates hypotheses; from {names.get(t.model, t.model)}, gain {t.score:.2f} nats)"
                )
                out.write(f"  next touch: {t.describe()}{src}\n")
                out.flush()
            if on_suggest is not None:
                on_suggest(t)
        return done

    rec = acquire(sensor, poses, on_contact=on_contact, max_contacts=max_touches, **acquire_kwargs)
    state.end = rec.end
    if state.object_id is not None:
        state.name = str(names.get(state.object_id, f"id {state.object_id}"))
    if out is not None and state.object_id is not None:
        out.write(
            f"result: {state.name} (id {state.object_id}) p={state.probability:.3f} "
            f"after {state.touches} touches ({rec.end})\n"
        )
        out.flush()
    return state
