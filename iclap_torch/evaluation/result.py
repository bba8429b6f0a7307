"""The outcome of a leave-one-out evaluation: every draw, every prediction.

An :class:`EvaluationResult` keeps one row per *draw* (a test set of m
readings taken from one held-out exploration) with the fold, the true object,
m, the repeat number, and per method the predicted object (and, optionally,
the decision values). Rates, spreads, confusion matrices and Table I are
computed from those rows, so nothing is lost between the run and the report.

Rates are fractions in [0, 1]; tables render them in percent.
"""

from __future__ import annotations

import csv
import json
import math
import os
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, cast

import numpy as np

from .naming import descriptor_title, parse_method_name

if TYPE_CHECKING:  # stats imports this module
    from .stats import PairedDifference

__all__ = ["EvaluationResult", "format_table1_markdown", "format_rates_markdown", "write_table1_csv", "write_rates_csv"]

_FORMAT = "iclap-evaluation"
_VERSION = 2  # 2 adds the optional per-draw ``world`` and ``draw_key`` columns; version 1 files still load
_READABLE = (1, 2)


def _int_array(x, name: str) -> np.ndarray:
    arr = np.asarray(x)
    if arr.ndim != 1:
        raise ValueError(f"{name}: expected a 1-D array, got shape {arr.shape}")
    if arr.size and not np.issubdtype(arr.dtype, np.integer):
        raise ValueError(f"{name}: expected integers, got dtype {arr.dtype}")
    return np.ascontiguousarray(arr, dtype=np.int64)


def _scores_array(value, n_classes: int):
    """A JSON scores entry: (N, C) nested lists; an empty list (no draws) becomes (0, C); the rest is
    checked by ``EvaluationResult.__post_init__``."""
    if isinstance(value, list) and not value:
        return np.zeros((0, n_classes))
    return value


@dataclass(eq=False)
class EvaluationResult:
    """Every draw of a leave-one-out evaluation and each method's prediction.

    Attributes:
        methods: method names in run order (see :mod:`iclap_torch.evaluation.naming`).
        classes: (C,) int64 distinct object ids; the row/column order of confusion
            matrices and of ``scores``.
        class_names: C object names.
        touches: the requested touch counts m, ascending.
        folds: the held-out exploration indices, one per fold.
        fold: (N,) int64 held-out exploration index of each draw.
        object_id: (N,) int64 true object of each draw, each one of ``classes``.
        m: (N,) int64 requested number of touches of each draw (with
            ``too_short="clip"`` the draw may hold fewer readings, see ``size``).
        repeat: (N,) int64 repeat number 0..repeats-1.
        size: (N,) int64 number of readings actually in the draw.
        predictions: {method: (N,) int64 predicted object ids}.
        scores: {method: (N, C) float64 decision values, higher is better, columns
            in the order of ``classes``}; empty unless the run kept them
            (``keep_scores=True``).
        timings: {method: {"fit_s": [per fold], "predict_s": [per fold]}} wall
            time in s.
        settings: the protocol settings (repeats, seed, sampling, too_short, ...).
        skipped: draws not made because the exploration was shorter than m
            (``too_short="skip"``): dicts with fold, object_id, m, readings.
        meta: free-form JSON-serialisable metadata (config, dataset summary).
        world: (N,) int64 independent dataset ("world", e.g. the simulator seed)
            of each draw; default all 0 (one dataset). A result over several
            worlds comes from :meth:`concat`; rates then average the
            (world, fold) units.
        draw_key: optional (N,) int64 fingerprint of each draw's test set (a
            hash of the object, the exploration and the drawn readings' frames
            and positions, see :func:`~iclap_torch.evaluation.protocol.draw_key`):
            two results are paired over identical draws only if these agree.

    Construction validates the ids and arrays and raises ValueError naming the
    field (duplicate ``classes``, an ``object_id`` outside ``classes``, a
    ``scores`` entry of another shape than (N, C), per-draw columns of
    different lengths, ...); TypeError when ``scores`` is not a dict.
    """

    methods: list[str]
    classes: np.ndarray
    class_names: list[str]
    touches: list[int]
    folds: list[int]
    fold: np.ndarray
    object_id: np.ndarray
    m: np.ndarray
    repeat: np.ndarray
    size: np.ndarray
    predictions: dict[str, np.ndarray]
    scores: dict[str, np.ndarray] = field(default_factory=dict)
    timings: dict[str, dict[str, list[float]]] = field(default_factory=dict)
    settings: dict = field(default_factory=dict)
    skipped: list[dict] = field(default_factory=list)
    meta: dict = field(default_factory=dict)
    world: np.ndarray | None = None
    draw_key: np.ndarray | None = None

    def __post_init__(self) -> None:
        self.methods = [str(m) for m in self.methods]
        if len(set(self.methods)) != len(self.methods):
            raise ValueError(f"methods: duplicate method names in {self.methods}")
        self.classes = _int_array(self.classes, "classes")
        uniq, counts = np.unique(self.classes, return_counts=True)
        if np.any(counts > 1):
            raise ValueError(f"classes: duplicate object ids {uniq[counts > 1].tolist()} (one entry per object)")
        self.class_names = [str(n) for n in self.class_names]
        if len(self.class_names) != len(self.classes):
            raise ValueError(f"class_names: expected {len(self.classes)} names, got {len(self.class_names)}")
        self.touches = [int(t) for t in self.touches]
        self.folds = [int(f) for f in self.folds]
        for name, values in (("touches", self.touches), ("folds", self.folds)):
            if any(b <= a for a, b in zip(values, values[1:])):  # the rates index them by binary search
                raise ValueError(f"{name}: expected strictly increasing values, got {values}")
        self.fold = _int_array(self.fold, "fold")
        n = len(self.fold)
        for name in ("object_id", "m", "repeat", "size"):
            arr = _int_array(getattr(self, name), name)
            if len(arr) != n:
                raise ValueError(f"{name}: expected {n} entries (one per draw), got {len(arr)}")
            setattr(self, name, arr)
        unknown = np.setdiff1d(self.object_id, self.classes)
        if unknown.size:
            raise ValueError(
                f"object_id: true object ids {unknown.tolist()[:10]} are not in classes {self.classes.tolist()[:10]}"
            )
        if self.world is None:
            self.world = np.zeros(n, dtype=np.int64)
        else:
            self.world = _int_array(self.world, "world")
            if len(self.world) != n:
                raise ValueError(f"world: expected {n} entries (one per draw), got {len(self.world)}")
        if self.draw_key is not None:
            self.draw_key = _int_array(self.draw_key, "draw_key")
            if len(self.draw_key) != n:
                raise ValueError(f"draw_key: expected {n} entries (one per draw), got {len(self.draw_key)}")
        if set(self.predictions) != set(self.methods):
            raise ValueError(
                f"predictions: expected one array per method {self.methods}, got {sorted(self.predictions)}"
            )
        preds = {}
        for k in self.methods:
            arr = _int_array(self.predictions[k], f"predictions[{k!r}]")
            if len(arr) != n:
                raise ValueError(f"predictions[{k!r}]: expected {n} entries, got {len(arr)}")
            preds[k] = arr
        self.predictions = preds
        if not isinstance(self.scores, dict):
            raise TypeError(f"scores: expected a dict {{method: (N, C) array}}, got {type(self.scores).__name__}")
        scores = {}
        shape = (n, len(self.classes))
        for k, v in self.scores.items():
            if k not in self.methods:
                raise ValueError(f"scores: unknown method {k!r}")
            try:
                arr = np.asarray(v, dtype=np.float64)
            except (TypeError, ValueError) as exc:
                raise ValueError(f"scores[{k!r}]: expected (N, C) = {shape} numbers: {exc}") from None
            if arr.size == 0 and n == 0:  # e.g. JSON [] of a result without draws
                arr = arr.reshape(shape)
            if arr.shape != shape:
                raise ValueError(
                    f"scores[{k!r}]: expected shape (N, C) = {shape} (one row per draw, one column per class), "
                    f"got {arr.shape}"
                )
            scores[k] = arr
        self.scores = scores

    # -- basic views ---------------------------------------------------------------
    @property
    def num_draws(self) -> int:
        """Number of draws N (test sets per method)."""
        return int(len(self.fold))

    def correct(self, method: str) -> np.ndarray:
        """(N,) bool: draw recognised correctly by ``method``."""
        self._check_method(method)
        return self.predictions[method] == self.object_id

    def _check_method(self, method: str) -> None:
        if method not in self.predictions:
            raise ValueError(f"method: {method!r} is not in this result; known: {self.methods}")

    def _check_m(self, m: int) -> int:
        m = int(m)
        if m not in self.touches:
            raise ValueError(f"m: {m} touches were not evaluated; evaluated: {self.touches}")
        return m

    @property
    def worlds(self) -> list[int]:
        """The independent datasets of the result (ids of ``world``), ascending."""
        return sorted(int(w) for w in np.unique(cast(np.ndarray, self.world)))  # set by __post_init__

    # -- rates -----------------------------------------------------------------------
    def fold_rates(self) -> dict[str, dict[int, np.ndarray]]:
        """Per-fold recognition rates: {method: {m: (F_m,) rates in [0, 1]}}.

        One entry per fold that has at least one draw with m touches (in the
        order of ``folds``), and per world when the result holds several
        (world-major order). Touch counts without any draw are left out.
        """
        out: dict[str, dict[int, np.ndarray]] = {}
        worlds = np.asarray(self.worlds, dtype=np.int64)
        folds = np.asarray(self.folds, dtype=np.int64)
        touches = np.asarray(self.touches, dtype=np.int64)
        W, F, M = len(worlds), len(folds), len(touches)
        # one cell per (world, fold, m), world-major: the rows' cell ids, then counts and sums per cell
        # (sums of 0/1 are exact, so sum / count is bit for bit the mean of the cell's rows)
        world = cast(np.ndarray, self.world)  # set by __post_init__
        wi, fi, mi = (np.searchsorted(v, x) for v, x in ((worlds, world), (folds, self.fold), (touches, self.m)))
        keep = (
            (wi < W)
            & (fi < F)
            & (mi < M)
            & (worlds[np.minimum(wi, W - 1)] == world)
            & (folds[np.minimum(fi, F - 1)] == self.fold)
            & (touches[np.minimum(mi, M - 1)] == self.m)
        )
        cell = ((wi * F + fi) * M + mi)[keep]
        counts = np.bincount(cell, minlength=W * F * M).reshape(W * F, M)
        for method in self.methods:
            ok = self.correct(method)[keep].astype(np.float64)
            sums = np.bincount(cell, weights=ok, minlength=W * F * M).reshape(W * F, M)
            out[method] = {
                int(m): sums[counts[:, j] > 0, j] / counts[counts[:, j] > 0, j]
                for j, m in enumerate(touches)
                if counts[:, j].any()
            }
        return out

    def rates(self) -> dict[str, dict[int, float]]:
        """Recognition rates {method: {m: rate in [0, 1]}}: the mean of the fold rates.

        As in the paper, the rate at m is the average of the leave-one-out fold
        results (equal to the pooled rate when every fold has the same number
        of draws).
        """
        return {k: {m: float(v.mean()) for m, v in d.items()} for k, d in self.fold_rates().items()}

    def rate_std(self) -> dict[str, dict[int, float]]:
        """Spread over folds: {method: {m: standard deviation of the fold rates (ddof=0)}}."""
        return {k: {m: float(v.std()) for m, v in d.items()} for k, d in self.fold_rates().items()}

    def rate_range(self) -> dict[str, dict[int, tuple[float, float]]]:
        """Spread over folds: {method: {m: (lowest, highest) fold rate}}."""
        return {k: {m: (float(v.min()), float(v.max())) for m, v in d.items()} for k, d in self.fold_rates().items()}

    def confusion(self, method: str, m: int | None = None) -> np.ndarray:
        """Confusion counts of ``method`` at m touches (default: the largest m).

        Returns:
            (C, C) int64 counts; row i = true object ``classes[i]``, column j =
            predicted object ``classes[j]``. Rows sum to the draws of that object.
        """
        self._check_method(method)
        m = self.touches[-1] if m is None else self._check_m(m)
        sel = self.m == m
        index = {int(c): i for i, c in enumerate(self.classes)}
        true = self.object_id[sel]
        pred = self.predictions[method][sel]
        unknown = set(np.unique(pred).tolist()) - set(index)
        if unknown:
            raise ValueError(f"method: {method!r} predicted ids {sorted(unknown)} that are not in classes")
        out = np.zeros((len(self.classes), len(self.classes)), dtype=np.int64)
        np.add.at(
            out,
            (
                np.array([index[int(t)] for t in true], dtype=np.int64),
                np.array([index[int(p)] for p in pred], dtype=np.int64),
            ),
            1,
        )
        return out

    # -- Table I ---------------------------------------------------------------------
    def table1(self, descriptor_of_method: dict[str, str] | None = None, icp_method: str | None = None) -> list[dict]:
        """The paper's Table I: one row per descriptor that has a BoW method.

        Methods are grouped by their names (``"bow/<d>"``, ``"iclap/<d>"``,
        ``"icp"``; see :mod:`~iclap_torch.evaluation.naming`);
        ``descriptor_of_method`` overrides the descriptor of a method name.

        Args:
            descriptor_of_method: optional {method: descriptor name}.
            icp_method: the kinesthetic-only method to compare with; by default
                the only method of family ``"icp"`` (ValueError if several).

        Returns:
            A list of dicts, rates in [0, 1] (None where not applicable):
            ``descriptor``; ``bow``/``bow_m``: best BoW rate over m and where;
            ``iclap``/``iclap_m``: best iCLAP rate; ``icp``/``icp_m``: best ICP
            rate; ``improvement``/``improvement_m``: the largest difference over
            m between iCLAP and the better single-modality method at the same m
            (max of BoW and ICP); ``improvement_vs_bow``, ``improvement_vs_icp``
            (+ ``_m``): the largest differences against each one alone (the
            paper's note reads as the largest difference against either).
        """
        descriptor_of_method = dict(descriptor_of_method or {})
        for k in descriptor_of_method:
            self._check_method(k)
        rates = self.rates()
        groups: dict[str, dict[str, str]] = {}
        icps = []
        for method in self.methods:
            family, desc = parse_method_name(method)
            desc = descriptor_of_method.get(method, desc)
            if family == "icp":
                icps.append(method)
            elif family in ("bow", "iclap") and desc is not None:
                if family in groups.setdefault(desc, {}):
                    raise ValueError(
                        f"descriptor_of_method: two {family} methods for descriptor {desc!r}: "
                        f"{groups[desc][family]!r} and {method!r}"
                    )
                groups[desc][family] = method
        if icp_method is None:
            if len(icps) > 1:
                raise ValueError(f"icp_method: several ICP methods {icps}; name the one to compare with")
            icp_method = icps[0] if icps else None
        else:
            self._check_method(icp_method)

        def best(method):
            if method is None or not rates.get(method):
                return None, None
            m = max(rates[method], key=lambda t: (round(rates[method][t], 12), -t))  # ties: smallest m
            return rates[method][m], m

        def largest_gain(method, others):
            if method is None or not others:
                return None, None
            ms = [m for m in rates[method] if all(m in rates[o] for o in others)]
            if not ms:
                return None, None
            gains = {m: rates[method][m] - max(rates[o][m] for o in others) for m in ms}
            m = max(ms, key=lambda t: (round(gains[t], 12), -t))
            return gains[m], m

        rows = []
        for desc, fam in groups.items():
            if "bow" not in fam:
                continue
            bow, iclap = fam.get("bow"), fam.get("iclap")
            row = {"descriptor": desc, "bow_method": bow, "iclap_method": iclap, "icp_method": icp_method}
            row["bow"], row["bow_m"] = best(bow)
            row["iclap"], row["iclap_m"] = best(iclap)
            row["icp"], row["icp_m"] = best(icp_method)
            singles = [bow] + ([icp_method] if icp_method else [])
            row["improvement"], row["improvement_m"] = largest_gain(iclap, singles)
            row["improvement_vs_bow"], row["improvement_vs_bow_m"] = largest_gain(iclap, [bow])
            row["improvement_vs_icp"], row["improvement_vs_icp_m"] = largest_gain(
                iclap, [icp_method] if icp_method else []
            )
            rows.append(row)
        return rows

    def table1_markdown(self, **kwargs: Any) -> str:
        """Table I as a markdown table in percent (see :func:`format_table1_markdown`)."""
        return format_table1_markdown(self.table1(**kwargs))

    # -- paired comparisons (iclap_torch.evaluation.stats) ---------------------------
    def paired_difference(self, method_a: str, method_b: str, **kwargs: Any) -> PairedDifference:
        """Rate of ``method_a`` minus ``method_b`` per m with a paired bootstrap interval.

        See :func:`iclap_torch.evaluation.stats.paired_difference` (keyword
        arguments ``n_boot``, ``level``, ``levels``, ``seed``, ``other``).
        """
        from .stats import paired_difference

        return paired_difference(self, method_a, method_b, **kwargs)

    def paired_differences(
        self, pairs: Sequence[tuple[str, str]] | None = None, **kwargs: Any
    ) -> dict[tuple[str, str], PairedDifference]:
        """{(a, b): PairedDifference} for ``pairs`` (default: every Table I pair, see
        :func:`iclap_torch.evaluation.stats.table1_pairs`), one joint bootstrap."""
        from .stats import paired_differences

        return paired_differences(self, pairs, **kwargs)

    # -- several worlds --------------------------------------------------------------
    @classmethod
    def concat(cls, results: Sequence[EvaluationResult], worlds: Sequence[int] | None = None) -> EvaluationResult:
        """One result from evaluations of several independent datasets ("worlds").

        Args:
            results: EvaluationResults with the same methods, classes and touches,
                each of ONE world (e.g. the same protocol on simulator seeds 0, 1, 2).
            worlds: the world id of each result (default 0, 1, ...), e.g. the
                dataset seeds; stored in the ``world`` column.

        Returns:
            An EvaluationResult whose draws are all those of ``results``; rates
            average the (world, fold) units; ``settings["worlds"]`` lists the
            world ids and ``meta["worlds"]`` each input's meta.
        """
        results = list(results)
        if not results or not all(isinstance(r, EvaluationResult) for r in results):
            raise ValueError("results: expected a non-empty list of EvaluationResult")
        worlds = list(range(len(results))) if worlds is None else [int(w) for w in worlds]
        if len(worlds) != len(results) or len(set(worlds)) != len(worlds):
            raise ValueError(f"worlds: expected {len(results)} distinct ids, got {worlds}")
        first = results[0]
        for i, r in enumerate(results):
            if len(r.worlds) > 1:
                raise ValueError(f"results[{i}]: already holds several worlds {r.worlds}")
            if r.methods != first.methods:
                raise ValueError(f"results[{i}]: methods {r.methods} differ from {first.methods}")
            if not np.array_equal(r.classes, first.classes):
                raise ValueError(f"results[{i}]: classes differ from those of results[0]")
            if r.touches != first.touches:
                raise ValueError(f"results[{i}]: touches {r.touches} differ from {first.touches}")
        cat = np.concatenate
        keys = [r.draw_key for r in results]
        all_keys = [k for k in keys if k is not None]
        has_scores = all(set(r.scores) == set(first.methods) for r in results) and bool(first.scores)
        return cls(
            methods=list(first.methods),
            classes=first.classes,
            class_names=first.class_names,
            touches=first.touches,
            folds=sorted({f for r in results for f in r.folds}),
            fold=cat([r.fold for r in results]),
            object_id=cat([r.object_id for r in results]),
            m=cat([r.m for r in results]),
            repeat=cat([r.repeat for r in results]),
            size=cat([r.size for r in results]),
            predictions={k: cat([r.predictions[k] for r in results]) for k in first.methods},
            scores={k: cat([r.scores[k] for r in results]) for k in first.methods} if has_scores else {},
            timings={
                k: {kk: [x for r in results for x in r.timings.get(k, {}).get(kk, [])] for kk in ("fit_s", "predict_s")}
                for k in first.methods
            },
            settings={**first.settings, "worlds": worlds},
            skipped=[{**s, "world": w} for r, w in zip(results, worlds) for s in r.skipped],
            meta={"worlds": [r.meta for r in results]},
            world=cat([np.full(r.num_draws, w, dtype=np.int64) for r, w in zip(results, worlds)]),
            draw_key=cat(all_keys) if len(all_keys) == len(keys) else None,
        )

    def world_result(self, world: int) -> EvaluationResult:
        """The draws of one world as a single-world EvaluationResult."""
        world = int(world)
        if world not in self.worlds:
            raise ValueError(f"world: {world} is not in this result; worlds: {self.worlds}")
        sel = self.world == world
        meta = self.meta
        if "worlds" in meta and "worlds" in self.settings and len(meta["worlds"]) == len(self.settings["worlds"]):
            meta = meta["worlds"][list(self.settings["worlds"]).index(world)]
        return EvaluationResult(
            methods=list(self.methods),
            classes=self.classes,
            class_names=self.class_names,
            touches=self.touches,
            folds=sorted({int(f) for f in np.unique(self.fold[sel])}),
            fold=self.fold[sel],
            object_id=self.object_id[sel],
            m=self.m[sel],
            repeat=self.repeat[sel],
            size=self.size[sel],
            predictions={k: v[sel] for k, v in self.predictions.items()},
            scores={k: v[sel] for k, v in self.scores.items()},
            timings={},
            settings=dict(self.settings),
            skipped=[s for s in self.skipped if int(s.get("world", 0)) == world],
            meta=meta,
            world=cast(np.ndarray, self.world)[sel],
            draw_key=None if self.draw_key is None else self.draw_key[sel],
        )

    def rates_markdown(self, touches: Iterable[int] | None = None, spread: bool = True) -> str:
        """Rates per method and m as a markdown table in percent (± fold std)."""
        return format_rates_markdown(self.rates(), self.rate_std() if spread else None, touches=touches)

    # -- persistence -----------------------------------------------------------------
    def to_dict(self) -> dict:
        """A JSON-serialisable dict (exact: ints as ints, floats as shortest repr)."""
        return {
            "format": _FORMAT,
            "version": _VERSION,
            "methods": list(self.methods),
            "classes": self.classes.tolist(),
            "class_names": list(self.class_names),
            "touches": list(self.touches),
            "folds": list(self.folds),
            "draws": {
                "fold": self.fold.tolist(),
                "object_id": self.object_id.tolist(),
                "m": self.m.tolist(),
                "repeat": self.repeat.tolist(),
                "size": self.size.tolist(),
                "world": cast(np.ndarray, self.world).tolist(),
                **({} if self.draw_key is None else {"draw_key": self.draw_key.tolist()}),
            },
            "predictions": {k: v.tolist() for k, v in self.predictions.items()},
            "scores": {k: v.tolist() for k, v in self.scores.items()},
            "timings": {k: {kk: [float(x) for x in vv] for kk, vv in v.items()} for k, v in self.timings.items()},
            "settings": self.settings,
            "skipped": self.skipped,
            "meta": self.meta,
        }

    @classmethod
    def from_dict(cls, doc: dict) -> EvaluationResult:
        """Inverse of :meth:`to_dict` (ValueError on another format)."""
        if not isinstance(doc, dict) or doc.get("format") != _FORMAT:
            raise ValueError(f"doc: not an {_FORMAT!r} document")
        if int(doc.get("version", -1)) not in _READABLE:
            raise ValueError(f"doc: unsupported {_FORMAT} version {doc.get('version')!r} (readable: {_READABLE})")
        d = doc["draws"]
        n_classes = len(doc["classes"])
        return cls(
            methods=doc["methods"],
            classes=np.asarray(doc["classes"], dtype=np.int64),
            class_names=doc["class_names"],
            touches=doc["touches"],
            folds=doc["folds"],
            fold=np.asarray(d["fold"], dtype=np.int64),
            object_id=np.asarray(d["object_id"], dtype=np.int64),
            m=np.asarray(d["m"], dtype=np.int64),
            repeat=np.asarray(d["repeat"], dtype=np.int64),
            size=np.asarray(d["size"], dtype=np.int64),
            predictions={k: np.asarray(v, dtype=np.int64) for k, v in doc["predictions"].items()},
            scores={k: _scores_array(v, n_classes) for k, v in doc.get("scores", {}).items()},
            timings=doc.get("timings", {}),
            settings=doc.get("settings", {}),
            skipped=doc.get("skipped", []),
            meta=doc.get("meta", {}),
            world=None if "world" not in d else np.asarray(d["world"], dtype=np.int64),
            draw_key=None if "draw_key" not in d else np.asarray(d["draw_key"], dtype=np.int64),
        )

    def to_json(self, path: str | os.PathLike) -> Path:
        """Write :meth:`to_dict` to ``path`` (JSON); returns the Path."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(f".{path.name}.tmp")
        with open(tmp, "w") as fh:
            json.dump(self.to_dict(), fh)
        os.replace(tmp, path)
        return path

    @classmethod
    def from_json(cls, path: str | os.PathLike) -> EvaluationResult:
        """Read a file written by :meth:`to_json`."""
        with open(path) as fh:
            return cls.from_dict(json.load(fh))

    def __repr__(self) -> str:
        return (
            f"EvaluationResult(methods={self.methods}, classes={len(self.classes)}, folds={self.folds}, "
            f"touches={self.touches[0] if self.touches else None}..{self.touches[-1] if self.touches else None}, "
            f"draws={self.num_draws})"
        )


# -- renderers ---------------------------------------------------------------------------
def _pct(x) -> str:
    return "—" if x is None or (isinstance(x, float) and math.isnan(x)) else f"{100.0 * x:.2f}%"


def _pts(x, m) -> str:
    return "—" if x is None else f"{100.0 * x:+.2f} (m={m})"


def format_table1_markdown(rows: list[dict], paper: dict | None = None) -> str:
    """Render :meth:`EvaluationResult.table1` rows as a markdown table (percent, points).

    Args:
        rows: the rows of ``table1()``.
        paper: optional {descriptor: (bow %, iclap % or None, improvement or None)}
            to add the paper's numbers as extra columns.
    """
    head = [
        "Descriptor",
        "BoW (best)",
        "iCLAP (best)",
        "ICP (best)",
        "Improvement over better of BoW/ICP",
        "vs BoW",
        "vs ICP",
    ]
    if paper is not None:
        head += ["Paper BoW", "Paper iCLAP", "Paper improvement"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        cells = [
            descriptor_title(r["descriptor"]),
            _pct(r["bow"]) + ("" if r["bow_m"] is None else f" (m={r['bow_m']})"),
            _pct(r["iclap"]) + ("" if r["iclap_m"] is None else f" (m={r['iclap_m']})"),
            _pct(r["icp"]) + ("" if r["icp_m"] is None else f" (m={r['icp_m']})"),
            _pts(r["improvement"], r["improvement_m"]),
            _pts(r["improvement_vs_bow"], r["improvement_vs_bow_m"]),
            _pts(r["improvement_vs_icp"], r["improvement_vs_icp_m"]),
        ]
        if paper is not None:
            p = paper.get(r["descriptor"], (None, None, None))
            cells += [("—" if v is None else f"{v:.2f}%") for v in p]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def write_table1_csv(rows: list[dict], path: str | os.PathLike) -> Path:
    """Write ``table1()`` rows to CSV (rates as fractions in [0, 1])."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    keys = list(rows[0]) if rows else ["descriptor"]
    with open(path, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=keys)
        w.writeheader()
        for r in rows:
            w.writerow({k: ("" if r.get(k) is None else r.get(k)) for k in keys})
    return path


def format_rates_markdown(
    rates: dict[str, dict[int, float]],
    std: dict[str, dict[int, float]] | None = None,
    touches: Iterable[int] | None = None,
) -> str:
    """Markdown table: one row per method, one column per m, rates in percent (± std)."""
    ms = sorted({m for d in rates.values() for m in d}) if touches is None else [int(t) for t in touches]
    lines = ["| method | " + " | ".join(f"m={m}" for m in ms) + " |", "|---|" + "---|" * len(ms)]
    for method, d in rates.items():
        cells = []
        for m in ms:
            if m not in d:
                cells.append("—")
            elif std is not None:
                cells.append(f"{100 * d[m]:.1f} ± {100 * std[method][m]:.1f}")
            else:
                cells.append(f"{100 * d[m]:.1f}")
        lines.append(f"| {method} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def write_rates_csv(result: EvaluationResult, path: str | os.PathLike) -> Path:
    """Long-form CSV: method, m, rate, fold_std, fold_min, fold_max, folds (rates in [0, 1])."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fr = result.fold_rates()
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["method", "m", "rate", "fold_std", "fold_min", "fold_max", "folds"])
        for method, d in fr.items():
            for m, v in d.items():
                w.writerow([method, m, float(v.mean()), float(v.std()), float(v.min()), float(v.max()), len(v)])
    return path
