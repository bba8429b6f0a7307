"""Shared machinery of the recognizers: input checks, descriptors, persistence.

Every recognizer is a scikit-learn estimator: ``__init__`` only stores its
arguments, ``fit(explorations)`` validates and learns (state ends in ``_``),
and the prediction methods take a list of test sets, each an
:class:`~iclap_torch.data.Exploration` holding the m >= 1 readings of one
partial exploration (e.g. ``exploration.subset(indices)``). All test sets go
through one batched call.
"""

from __future__ import annotations

import inspect
import json
import os
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
from numpy.typing import ArrayLike
from sklearn.base import BaseEstimator, ClassifierMixin, clone
from sklearn.exceptions import NotFittedError

from .._checks import is_integer
from ..data import Exploration, TactileDataset
from ..data.dataset import DEFAULT_FULL_SCALE, resolve_full_scale
from ..data.folds import inner_draws, inner_folds
from ..profiling import stage

__all__ = [
    "RecognizerBase",
    "RecognizerFileError",
    "recognizer_class",
    "load_recognizer",
    "check_explorations",
    "resolve_dtype",
    "resolve_full_scale",
    "DEFAULT_FULL_SCALE",
]


class RecognizerFileError(ValueError):
    """A recognizer file that cannot be loaded: missing, truncated, corrupted or not an iclap recognizer.

    The message names the path and what is wrong; ``path`` holds the path.
    """

    def __init__(self, path: str | os.PathLike, message: str) -> None:
        self.path = Path(path)
        super().__init__(f"{path}: {message}")


_FORMAT = "iclap-recognizer"
_VERSION = 1
_REGISTRY: dict[str, type] = {}
#: every recognizer class the library saves -> the module that defines it (imported on first use, so
#: ``load_recognizer`` works in a process that imported nothing else, as the descriptor registry does)
_LAZY_CLASSES: dict[str, str] = {
    "ICLAPRecognizer": "iclap_torch.recognizers.registration",
    "ICPRecognizer": "iclap_torch.recognizers.registration",
    "BoWRecognizer": "iclap_torch.recognizers.bow",
    "TrainedCodebookICLAPRecognizer": "iclap_torch.recognizers.trained",
    "LearnedICLAPRecognizer": "iclap_torch.recognizers.learned",
}


def resolve_dtype(dtype: str | torch.dtype) -> torch.dtype:
    """``"float32"``/``"float64"``/torch dtype -> torch dtype (ValueError otherwise)."""
    if isinstance(dtype, torch.dtype):
        if dtype not in (torch.float32, torch.float64):
            raise ValueError(f"dtype: expected float32 or float64, got {dtype}")
        return dtype
    table = {"float32": torch.float32, "float": torch.float32, "float64": torch.float64, "double": torch.float64}
    if dtype not in table:
        raise ValueError(f"dtype: expected 'float32' or 'float64', got {dtype!r}")
    return table[dtype]


def check_explorations(
    explorations: Iterable[Exploration] | TactileDataset, name: str, *, need_labels: bool = False
) -> list[Exploration]:
    """Validate a list of explorations (each with >= 1 reading); a TactileDataset gives its explorations."""
    if isinstance(explorations, TactileDataset):
        explorations = explorations.explorations
    if isinstance(explorations, Exploration):
        raise ValueError(f"{name}: expected a list of Exploration, got a single Exploration (wrap it in a list)")
    try:
        exps = list(explorations)
    except TypeError:
        raise ValueError(f"{name}: expected a list of Exploration, got {type(explorations).__name__}") from None
    if not exps:
        raise ValueError(f"{name}: empty list of explorations")
    for i, e in enumerate(exps):
        if not isinstance(e, Exploration):
            raise ValueError(f"{name}[{i}]: expected an Exploration, got {type(e).__name__}")
        if len(e) == 0:
            raise ValueError(f"{name}[{i}]: exploration of object {e.object_id} has no readings (need >= 1)")
    shapes = {e.frames.shape[1:] for e in exps}
    if len(shapes) > 1:
        raise ValueError(f"{name}: frames of different (rows, cols) {sorted(shapes)}")
    return exps


def check_integer(name: str, value: Any, minimum: int) -> int:
    """``value`` as an int >= ``minimum`` (ValueError naming ``name`` for a bool, float, str or smaller value)."""
    if not is_integer(value) or value < minimum:
        raise ValueError(f"{name}: expected an integer >= {minimum}, got {value!r}")
    return int(value)


def _plain(value: Any) -> Any:
    """NumPy scalars and arrays (as sklearn searches pass them) as Python numbers and lists, for JSON."""
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, (list, tuple)):
        return type(value)(_plain(v) for v in value)
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    return value


def check_counts(name: str, value: Any) -> list[int]:
    """A non-empty sequence (tuple, list, array) of integers >= 1 (touch counts) as a list of int.

    Raises:
        ValueError: naming ``name`` for a scalar, a string, an empty sequence or an entry that is no integer >= 1.
    """
    if (
        isinstance(value, (str, bytes))
        or not isinstance(value, (tuple, list, np.ndarray))
        or len(value) == 0
        or not all(is_integer(m) and m >= 1 for m in value)
    ):
        raise ValueError(f"{name}: expected a non-empty sequence of integers >= 1, got {value!r}")
    return [int(m) for m in value]


def check_positive(name: str, value: Any, what: str = "a positive number", auto: bool = False) -> float | str:
    """A finite number > 0 (not a bool) as float, or with ``auto`` also the string ``"auto"``.

    Raises:
        ValueError: naming ``name`` ("<name>: expected <what> [or 'auto'], got ...").
    """
    if auto and isinstance(value, str) and value == "auto":
        return value
    ok = (
        not isinstance(value, (bool, np.bool_))
        and isinstance(value, (int, float, np.integer, np.floating))
        and bool(np.isfinite(value))
        and value > 0
    )
    if not ok:
        alternative = " or 'auto'" if auto else ""
        raise ValueError(f"{name}: expected {what}{alternative}, got {value!r}")
    return float(value)


def _register(cls):
    _REGISTRY[cls.__name__] = cls
    return cls


def recognizer_class(name: str) -> type:
    """The recognizer class saved under ``name``: a registered subclass, or one of the library's (lazy import).

    Raises:
        ValueError: no such class.
    """
    if name not in _REGISTRY and name in _LAZY_CLASSES:
        import importlib

        importlib.import_module(_LAZY_CLASSES[name])
    cls = _REGISTRY.get(name)
    if cls is None:
        known = sorted(set(_REGISTRY) | set(_LAZY_CLASSES))
        raise ValueError(
            f"unknown recognizer class {name!r} (known: {known}; a user-defined class must be imported before loading)"
        )
    return cls


class RecognizerBase(ClassifierMixin, BaseEstimator):
    """Common prediction API on top of ``decision_function``.

    Subclasses implement ``fit`` and ``decision_function`` (B, n_classes),
    higher is better, plus ``_state()``/``_set_state()`` for persistence.
    """

    _fitted_attr = "classes_"
    #: touch counts and draws per held-out exploration of ``temperature="auto"``
    _calibration_touches = (1, 3, 5, 10, 20)
    _calibration_draws = 2
    #: candidate temperatures of ``temperature="auto"`` (decision-value units)
    _calibration_grid = tuple(np.logspace(-3, 1, 61))

    def __init_subclass__(cls, **kwargs):
        super().__init_subclass__(**kwargs)
        _register(cls)

    def _keep_params(self, values: dict[str, Any]) -> None:
        """Store every ``__init__`` argument unchanged, as scikit-learn estimators do.

        Called as ``self._keep_params(locals())`` at the top of a subclass's
        ``__init__``: each named parameter of that ``__init__`` becomes the
        attribute of the same name (no validation: ``fit`` checks them), so
        ``get_params``, ``set_params`` and ``clone`` see exactly what was passed.
        """
        for name, p in inspect.signature(type(self).__init__).parameters.items():
            if name != "self" and p.kind not in (p.VAR_POSITIONAL, p.VAR_KEYWORD):
                setattr(self, name, values[name])

    def _remember_names(self, explorations) -> None:
        """Keep the object names when ``fit`` got a TactileDataset (saved with the model)."""
        if isinstance(explorations, TactileDataset):
            known = {o.id: o.name for o in explorations.objects}
            self.class_names_ = [known.get(int(c), str(int(c))) for c in self.classes_]

    @property
    def object_names_(self) -> dict[int, str]:
        """{object id: name} of the training dataset (empty if fitted on a bare list of explorations)."""
        names = getattr(self, "class_names_", None) or []
        if not hasattr(self, "classes_") or len(names) != len(self.classes_):
            return {}
        return {int(c): str(n) for c, n in zip(self.classes_, names)}

    def object_name(self, object_id: int) -> str:
        """The training name of ``object_id`` ("id N" when the model keeps no names)."""
        return self.object_names_.get(int(object_id), f"id {int(object_id)}")

    def predict_names(self, test_sets: Sequence[Exploration]) -> list[str]:
        """Predicted object names, B strings (see :meth:`object_name`)."""
        return [self.object_name(c) for c in self.predict(test_sets)]

    def _check_fitted(self):
        if not hasattr(self, self._fitted_attr):
            raise NotFittedError(f"{type(self).__name__} is not fitted yet; call fit(explorations) first")

    # -- validation -----------------------------------------------------------------
    def _check_params(self) -> None:
        """ValueError naming the first invalid constructor parameter (``fit`` and ``load_recognizer`` call it).

        The base class checks ``temperature`` (a finite number > 0 or ``"auto"``);
        subclasses extend it (cooperatively, through ``super()``).
        """
        if hasattr(self, "temperature"):
            check_positive("temperature", self.temperature, "a finite number > 0", auto=True)

    def _check_state(self) -> None:
        """ValueError naming the first inconsistent fitted attribute (``load_recognizer`` calls it).

        The base class checks ``classes_`` (distinct ids, ascending, as ``fit``
        makes them), ``class_names_`` (one per class), ``temperature_`` (finite
        > 0) and the recorded input spec; subclasses add their state (reference
        clouds, histograms, ...) through ``super()``.
        """
        classes = np.asarray(self.classes_)
        if classes.ndim != 1 or len(classes) == 0:
            raise ValueError(f"classes: expected a non-empty list of object ids, got shape {classes.shape}")
        if len(np.unique(classes)) != len(classes):
            uniq, counts = np.unique(classes, return_counts=True)
            raise ValueError(f"classes: duplicate object ids {uniq[counts > 1].tolist()}")
        if np.any(np.diff(classes) <= 0):
            raise ValueError(
                f"classes: expected object ids in ascending order (as fit stores them), got {classes.tolist()}"
            )
        names = getattr(self, "class_names_", None)
        if names is not None:
            if len(names) != len(classes) or not all(isinstance(n, str) for n in names):
                raise ValueError(f"class_names: expected {len(classes)} names (one per class), got {names!r}")
        check_positive("temperature", getattr(self, "temperature_", None), "a finite number > 0 (temperature_)")
        shape = getattr(self, "frame_shape_", None)
        if shape is not None and (len(shape) != 2 or min(shape) < 1):
            raise ValueError(f"input.frame_shape: expected (rows, cols) >= 1, got {shape}")
        fs = getattr(self, "full_scale_", None)
        if fs is not None:
            check_positive("input.full_scale", fs, "a positive number of counts")
        pdim = getattr(self, "position_dim_", None)
        if pdim is not None and pdim < 1:
            raise ValueError(f"input.position_dim: expected >= 1, got {pdim}")

    # -- what the recognizer was fitted on ----------------------------------------
    def _record_input(self, exps: list[Exploration]) -> None:
        """Remember the frame shape, full scale and position dimensionality of the training data."""
        self.frame_shape_ = tuple(int(v) for v in exps[0].frames.shape[1:])
        self.full_scale_ = resolve_full_scale(exps, getattr(self, "full_scale", None))
        self.position_dim_ = int(np.asarray(exps[0].positions).shape[1])

    def _check_input(self, tests: list[Exploration], name: str = "test_sets") -> None:
        """ValueError naming both sides when test sets differ from the training data.

        Checked: frame (rows, cols), the sensor's full scale (when the test
        exploration knows its sensor) and the positions' dimensionality.
        """
        shape = getattr(self, "frame_shape_", None)
        fs = getattr(self, "full_scale_", None)
        pdim = getattr(self, "position_dim_", None)
        for i, e in enumerate(tests):
            got = tuple(e.frames.shape[1:])
            if shape is not None and got != tuple(shape):
                raise ValueError(
                    f"{name}[{i}]: frames have (rows, cols) = {got}, the {type(self).__name__} was fitted on "
                    f"{tuple(shape)} frames (a different sensor?)"
                )
            efs = e.full_scale if isinstance(e, Exploration) else None
            if fs is not None and efs is not None and float(efs) != float(fs):
                raise ValueError(
                    f"{name}[{i}]: the sensor's full scale is {efs} counts, the {type(self).__name__} was fitted "
                    f"with full scale {fs}"
                )
            p = np.asarray(e.positions)
            if pdim is not None and (p.ndim != 2 or p.shape[1] != pdim):
                raise ValueError(
                    f"{name}[{i}]: positions have shape {p.shape}, the {type(self).__name__} was fitted on "
                    f"{pdim}-D positions (T, {pdim})"
                )

    def _check_tests(self, test_sets, name: str = "test_sets") -> list[Exploration]:
        """check_explorations + fitted check + :meth:`_check_input`."""
        self._check_fitted()
        tests = check_explorations(test_sets, name)
        self._check_input(tests, name)
        return tests

    def _torch(self):
        """(torch.device, torch.dtype) of the ``device`` and ``dtype`` parameters (ValueError if invalid)."""
        device = getattr(self, "device", "cpu")
        try:
            dev = torch.device(device)
        except (RuntimeError, TypeError) as exc:
            raise ValueError(f"device: not a torch device ({device!r}): {exc}") from None
        if dev.type == "cuda" and not torch.cuda.is_available():
            raise ValueError(f"device: {device!r} requested but CUDA is not available")
        return dev, resolve_dtype(getattr(self, "dtype", "float32"))

    # -- prediction --------------------------------------------------------------
    def decision_function(self, test_sets: Sequence[Exploration]) -> np.ndarray:  # pragma: no cover - abstract
        """Scores (B, n_classes), higher is better, in the order of ``classes_``."""
        raise NotImplementedError

    def predict(self, test_sets: Sequence[Exploration]) -> np.ndarray:
        """Predicted object ids, (B,) int64: the class with the best decision value."""
        scores = self.decision_function(test_sets)
        return self.classes_[np.argmax(scores, axis=1)]

    def predict_proba(self, test_sets: Sequence[Exploration]) -> np.ndarray:
        """Class probabilities, (B, n_classes): softmax(decision_function / temperature_).

        ``temperature_`` is the ``temperature`` parameter (decision-value
        units; see each recognizer), or with ``temperature="auto"`` the value
        fitted on the training data (see :meth:`_fit_temperature`).
        """
        tests = check_explorations(test_sets, "test_sets")
        return self.proba_from_scores(self.decision_function(tests), [len(e) for e in tests])

    def proba_from_scores(
        self, scores: np.ndarray | torch.Tensor, sizes: Sequence[int] | np.ndarray | None = None
    ) -> np.ndarray:
        """The posterior model of :meth:`predict_proba` applied to decision values.

        Args:
            scores: (B, n_classes) finite decision values (higher is better),
                columns in the order of ``classes_``.
            sizes: (B,) readings per test set (used by per-m temperatures).

        Returns:
            (B, n_classes) float64 probabilities.

        Raises:
            NotFittedError: the recognizer is not fitted.
            ValueError: ``scores`` not (B, n_classes) or not finite (NaN, +-inf),
                ``sizes`` not one per row.
        """
        self._check_fitted()
        if not hasattr(self, "temperature_"):
            raise NotFittedError(f"{type(self).__name__} is not fitted yet (no temperature_); call fit first")
        if isinstance(scores, torch.Tensor):
            scores = scores.detach().cpu().numpy()
        try:
            arr = np.asarray(scores, dtype=np.float64)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"scores: expected a (B, n_classes) array of numbers: {exc}") from None
        n_classes = len(self.classes_)
        if arr.ndim != 2 or arr.shape[1] != n_classes:
            raise ValueError(f"scores: expected shape (B, n_classes) = (B, {n_classes}), got {arr.shape}")
        if not np.all(np.isfinite(arr)):
            bad = np.unique(np.argwhere(~np.isfinite(arr))[:, 0])
            raise ValueError(f"scores: non-finite decision values (NaN or inf) in rows {bad.tolist()[:10]}")
        if sizes is not None and len(np.atleast_1d(np.asarray(sizes))) != arr.shape[0]:
            got = len(np.atleast_1d(np.asarray(sizes)))
            raise ValueError(f"sizes: expected {arr.shape[0]} entries (one per row of scores), got {got}")
        return torch.softmax(torch.as_tensor(arr) / float(self.temperature_), dim=1).numpy()

    def _fit_temperature(self, exps: list[Exploration]) -> float:
        """The ``temperature_`` of ``predict_proba``: the parameter, or calibrated.

        With ``temperature="auto"``: an inner leave-one-exploration-out on the
        training explorations only (a clone fitted without exploration index i,
        test sets of 1, 3, 5, 10, 20 readings of the explorations with index i,
        2 draws each); the temperature of the grid 1e-3..10 with the lowest
        mean negative log-likelihood of the true objects wins. It makes the
        probabilities of few-touch test sets honest (a threshold on them is
        what live recognition stops on).
        """
        value = check_positive("temperature", self.temperature, "a finite number > 0", auto=True)
        if not isinstance(value, str):
            return value
        with stage("temperature auto"):
            return self._calibrate_temperature(exps)

    def _calibrate_temperature(self, exps: list[Exploration]) -> float:
        """The inner leave-one-exploration-out of ``temperature="auto"`` (see :meth:`_fit_temperature`)."""
        fixed: dict[str, Any] = {"temperature": 1.0}
        if hasattr(self, "label_scale_"):
            fixed["label_scale"] = self.label_scale_  # already chosen on the same data
        if "pose_prior_mm" in self.get_params(deep=False) and hasattr(self, "pose_prior_mm_"):
            fixed["pose_prior_mm"] = self.pose_prior_mm_  # idem ("auto" resolved)
        if getattr(self, "descriptor_params_", None) is not None:
            fixed["descriptor_params"] = self.descriptor_params_  # idem ("auto" resolved)
        grid = np.asarray(self._calibration_grid, dtype=np.float64)
        nll, count = np.zeros(len(grid)), 0
        rng = np.random.default_rng(int(getattr(self, "seed", 0)))
        for fold in inner_folds(exps, "temperature: 'auto'"):
            sets = [
                exps[i].subset(idx)
                for i, idx in inner_draws(exps, fold.test, self._calibration_touches, self._calibration_draws, rng)
            ]
            if not sets:
                continue
            inner = clone(self).set_params(**fixed).fit([exps[i] for i in fold.train])
            scores = torch.as_tensor(inner.decision_function(sets), dtype=torch.float64)
            truth = torch.as_tensor(np.searchsorted(inner.classes_, [e.object_id for e in sets]))
            for g, t in enumerate(grid):
                logp = torch.log_softmax(scores / t, dim=1)
                nll[g] -= float(logp[torch.arange(len(sets)), truth].sum())
            count += len(sets)
        if count == 0:
            raise ValueError("temperature: 'auto' found no inner test sets")
        self.temperature_nll_ = dict(zip(grid.tolist(), (nll / count).tolist()))
        return float(grid[int(np.argmin(nll))])

    def score(
        self, test_sets: Sequence[Exploration], y: ArrayLike | None = None, sample_weight: object = None
    ) -> float:
        """Recognition rate on ``test_sets`` (their own object ids unless ``y`` is given)."""
        test_sets = check_explorations(test_sets, "test_sets")  # a TactileDataset too, as predict takes it
        if y is None:
            y = np.array([e.object_id for e in test_sets])
        return float(np.mean(self.predict(test_sets) == np.asarray(y)))

    # -- persistence ---------------------------------------------------------------
    def _state(self) -> dict[str, np.ndarray]:  # pragma: no cover - abstract
        raise NotImplementedError

    def _set_state(self, arrays: dict[str, np.ndarray], meta: dict) -> None:  # pragma: no cover - abstract
        raise NotImplementedError

    def _json_params(self) -> dict:
        params = {key: _plain(value) for key, value in self.get_params(deep=False).items()}
        for key, value in params.items():
            try:
                json.dumps(value)
            except TypeError:
                hint = (
                    "; use a registered descriptor name and descriptor_params instead of an object"
                    if key == "descriptor"
                    else " (numbers, strings, None and lists / dicts of them are)"
                )
                raise ValueError(f"save: parameter {key}={value!r} is not JSON-serialisable{hint}") from None
        return params

    def save(self, path: str | os.PathLike) -> Path:
        """Save the fitted recognizer to one ``.npz`` file (arrays + JSON; no pickled code).

        Args:
            path: file path; ``.npz`` is appended if missing.

        Returns:
            the Path written.

        Raises:
            IsADirectoryError: ``path`` (or ``path`` + ``.npz``) is an existing
                directory (pass a file path inside it, e.g. ``dir / "model.npz"``).
        """
        self._check_fitted()
        path = Path(path)
        if path.is_dir():
            raise IsADirectoryError(
                f"path: {str(path)!r} is a directory; pass a file path, e.g. {str(path / 'model.npz')!r}"
            )
        if path.suffix != ".npz":
            path = path.with_suffix(path.suffix + ".npz") if path.suffix else path.with_suffix(".npz")
        if path.is_dir():
            raise IsADirectoryError(f"path: {str(path)!r} is a directory; pass another file path")
        meta = {
            "format": _FORMAT,
            "version": _VERSION,
            "class": type(self).__name__,
            "params": self._json_params(),
            "classes": [int(c) for c in self.classes_],
            "class_names": list(getattr(self, "class_names_", [])),
            "temperature": float(self.temperature_),
            "input": {
                "frame_shape": list(getattr(self, "frame_shape_", ()) or []) or None,
                "full_scale": getattr(self, "full_scale_", None),
                "position_dim": getattr(self, "position_dim_", None),
            },
        }
        arrays: dict[str, Any] = {k: np.asarray(v) for k, v in self._state().items()}
        if "__meta__" in arrays:
            raise ValueError("internal: state may not use the key __meta__")
        path.parent.mkdir(parents=True, exist_ok=True)
        np.savez_compressed(path, __meta__=np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8), **arrays)
        return path

    @classmethod
    def load(cls, path: str | os.PathLike) -> RecognizerBase:
        """Load a recognizer saved with :meth:`save` (any recognizer class)."""
        return load_recognizer(path, expected=cls)


def load_recognizer(path: str | os.PathLike, expected: type | None = None) -> RecognizerBase:
    """Load a fitted recognizer saved with ``save(path)``; the class is read from the file.

    The file is validated before the recognizer is returned: its parameters
    (as ``fit`` checks them), the stored classes (distinct, ascending, as many
    as the state's models), names, temperature (finite > 0) and the state
    arrays (shapes consistent with the classes, finite values).

    Raises:
        RecognizerFileError: (a ValueError) naming ``path`` for a missing,
            truncated, corrupted or foreign file, an unknown format version or
            recognizer class, a class other than ``expected``, or an
            inconsistent file; the message names the bad field (``params: k:``,
            ``classes:``, ``temperature:``, ``reference_clouds:``, ...).
    """
    path = Path(path)
    if not path.is_file():
        raise RecognizerFileError(path, "no recognizer file here (missing or not a file)")
    try:
        z = np.load(path, allow_pickle=False)
        if not hasattr(z, "files"):
            raise RecognizerFileError(path, "not an iclap recognizer file (a bare .npy array, not an .npz archive)")
        with z:
            arrays = {k: z[k] for k in z.files}
    except RecognizerFileError:
        raise
    except Exception as exc:  # zipfile.BadZipFile, EOFError, pickled data, zlib errors, ...
        raise RecognizerFileError(
            path, f"cannot be read as an iclap recognizer .npz (truncated or corrupted?): {type(exc).__name__}: {exc}"
        ) from None
    if "__meta__" not in arrays:
        raise RecognizerFileError(path, "not an iclap recognizer file (no __meta__ entry)")
    try:
        meta = json.loads(arrays.pop("__meta__").tobytes().decode())
    except (UnicodeDecodeError, json.JSONDecodeError, ValueError) as exc:
        raise RecognizerFileError(path, f"corrupted metadata (__meta__ is not JSON: {exc})") from None
    if not isinstance(meta, dict):
        raise RecognizerFileError(path, "corrupted metadata (__meta__ is not a JSON object)")
    if meta.get("format") != _FORMAT or meta.get("version") != _VERSION:
        raise RecognizerFileError(
            path,
            f"unknown format {meta.get('format')!r} version {meta.get('version')!r} (expected {_FORMAT!r} version {_VERSION})",
        )
    try:
        cls = recognizer_class(str(meta.get("class")))
    except ValueError as exc:
        raise RecognizerFileError(path, f"holds an {exc}") from None
    if expected is not None and expected is not RecognizerBase and not issubclass(cls, expected):
        raise RecognizerFileError(path, f"holds a {meta['class']}, not a {expected.__name__}")
    try:
        params = dict(meta["params"])
        defaults = inspect.signature(cls.__init__).parameters  # type: ignore[misc]  # the class itself, not an instance
        for key, value in params.items():  # JSON turned tuples into lists
            if isinstance(value, list) and key in defaults and isinstance(defaults[key].default, tuple):
                params[key] = tuple(value)
        unknown = sorted(set(params) - {k for k in defaults if k != "self"})
        if unknown:
            raise RecognizerFileError(path, f"params: unknown parameter(s) {unknown} of {cls.__name__}")
        rec = cls(**params)
        try:
            rec._check_params()
        except ValueError as exc:
            raise RecognizerFileError(path, f"params: {exc}") from None
        classes = meta["classes"]
        if not isinstance(classes, list) or not all(is_integer(c) for c in classes):
            raise RecognizerFileError(path, f"classes: expected a list of integer object ids, got {classes!r}")
        temperature = meta["temperature"]
        if isinstance(temperature, bool) or not isinstance(temperature, (int, float)):
            raise RecognizerFileError(path, f"temperature: expected a finite number > 0, got {temperature!r}")
        rec.classes_ = np.asarray(classes, dtype=np.int64)
        if meta.get("class_names"):
            if not isinstance(meta["class_names"], list):
                raise RecognizerFileError(path, f"class_names: expected a list of names, got {meta['class_names']!r}")
            rec.class_names_ = list(meta["class_names"])
        rec.temperature_ = float(meta["temperature"])
        spec = meta.get("input") or {}
        if spec.get("frame_shape"):
            rec.frame_shape_ = tuple(int(v) for v in spec["frame_shape"])
        if spec.get("full_scale") is not None:
            rec.full_scale_ = spec["full_scale"]
        if spec.get("position_dim") is not None:
            rec.position_dim_ = int(spec["position_dim"])
        rec._set_state(arrays, meta)
    except RecognizerFileError:
        raise
    except (
        KeyError,
        TypeError,
        ValueError,
        AttributeError,
        IndexError,
        UnicodeDecodeError,
        json.JSONDecodeError,
        RuntimeError,
        OSError,
    ) as exc:
        raise RecognizerFileError(path, f"corrupted recognizer state ({type(exc).__name__}: {exc})") from None
    try:
        rec._check_state()
    except (ValueError, TypeError) as exc:
        raise RecognizerFileError(path, f"inconsistent recognizer file: {exc}") from None
    return rec
