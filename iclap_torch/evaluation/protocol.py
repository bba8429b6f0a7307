"""The paper's leave-one-out protocol (Sec. V): hold out one exploration of every object.

Fold f tests exploration index f of every object and trains on all the other
explorations. Every recognizer is ``sklearn.base.clone``-d and fitted per fold
on the training explorations only (codebook included), so no test reading can
leak into training. From each held-out exploration and each touch count m,
``repeats`` test sets of m readings are drawn; all test sets of a fold go
through one ``decision_function`` call per method.

Draws depend only on (seed, fold, object id, m): every method sees exactly the
same test sets, and adding a method or a touch count does not change the
others' draws. Each draw's fingerprint (:func:`draw_key`: object, exploration,
drawn readings) is stored in ``EvaluationResult.draw_key``, so that results of
separate runs can be checked for identical draws before they are compared
(:func:`iclap_torch.evaluation.stats.check_paired`).
"""

from __future__ import annotations

import hashlib
import time
from collections.abc import Iterable, Mapping, Sequence
from typing import NamedTuple

import numpy as np
from sklearn.base import clone

from ..data import Exploration, TactileDataset
from ..data.folds import SAMPLINGS, draw_rng, draw_test_sets, fold_split
from ..fit_cache import shared_fits
from ..profiling import stage
from ..runtime import resolve_jobs
from .result import EvaluationResult

__all__ = ["leave_one_out", "leave_one_out_many", "draw_test_sets", "draw_rng", "draw_key", "SAMPLINGS"]

_TOO_SHORT = ("skip", "clip")


def draw_key(exploration: Exploration, idx: np.ndarray) -> int:
    """Fingerprint of one test set: a 63-bit hash of the object id, the exploration
    index and length, the reading indices ``idx`` (m,) and those readings' frames
    and positions. Equal keys mean the same readings of the same exploration."""
    idx = np.asarray(idx, dtype=np.int64)
    h = hashlib.blake2b(digest_size=8)
    h.update(np.array([exploration.object_id, exploration.index, len(exploration)], dtype=np.int64).tobytes())
    h.update(idx.tobytes())
    h.update(np.ascontiguousarray(exploration.frames[idx]).tobytes())
    h.update(np.ascontiguousarray(exploration.positions[idx], dtype=np.float64).tobytes())
    return int.from_bytes(h.digest(), "little") & 0x7FFFFFFFFFFFFFFF


def _check_touches(touches) -> list[int]:
    try:
        ts = [int(t) for t in touches]
    except TypeError:
        ts = [int(touches)]
    except ValueError as exc:
        raise ValueError(f"touches: expected positive integers, got {touches!r}") from exc
    if not ts or min(ts) < 1:
        raise ValueError(f"touches: expected a non-empty list of integers >= 1, got {touches!r}")
    return sorted(set(ts))


class _FoldSettings(NamedTuple):
    touches: list[int]
    repeats: int
    seed: int
    sampling: str
    too_short: str
    hide_labels: bool
    keep_scores: bool
    share_fits: bool


class _FoldOutput(NamedTuple):
    cols: dict[str, list]
    preds: dict[str, np.ndarray]
    scores: dict[str, np.ndarray]
    timings: dict[str, dict[str, float]]
    skipped: list[dict]
    profile: dict | None  # stage totals of a worker process (None in the calling process)


def _fold_test_sets(dataset: TactileDataset, f: int, st: _FoldSettings):
    """(train, test_sets, cols, skipped) of held-out exploration ``f``: the draws of every object and m."""
    train, test = fold_split(dataset.explorations, f)
    test = sorted(test, key=lambda e: e.object_id)
    if not train:
        raise ValueError(f"dataset: fold {f} leaves no training explorations")
    cols: dict[str, list] = {k: [] for k in ("fold", "object_id", "m", "repeat", "size", "draw_key")}
    skipped: list[dict] = []
    test_sets: list[Exploration] = []
    for e in test:
        for m in st.touches:
            T = len(e)
            if T < m:
                if st.too_short == "skip" or T == 0:
                    skipped.append({"fold": int(f), "object_id": int(e.object_id), "m": int(m), "readings": T})
                    continue
                draws = [np.arange(T, dtype=np.int64)] * st.repeats
            else:
                draws = draw_test_sets(T, m, st.repeats, draw_rng(st.seed, f, e.object_id, m), st.sampling)
            for r, idx in enumerate(draws):
                sub = e.subset(idx)
                if st.hide_labels:
                    sub.object_id, sub.index = -1, -1
                test_sets.append(sub)
                cols["fold"].append(f)
                cols["object_id"].append(e.object_id)
                cols["m"].append(m)
                cols["repeat"].append(r)
                cols["size"].append(len(idx))
                cols["draw_key"].append(draw_key(e, idx))
    return train, test_sets, cols, skipped


def _fit_predict(name: str, recognizer, train, test_sets, classes, class_index, keep_scores: bool):
    """(predictions (B,), scores (B, n_classes) or None, fit_s, predict_s) of one method in one fold."""
    est = clone(recognizer)
    t0 = time.perf_counter()
    with stage(name), stage("fit"):
        est.fit(train)
    fit_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    with stage(name), stage("predict"):
        if not test_sets:
            p, s = np.zeros(0, dtype=np.int64), np.zeros((0, len(classes)))
        elif hasattr(est, "decision_function"):
            dec = np.asarray(est.decision_function(test_sets), dtype=np.float64)
            est_classes = np.asarray(est.classes_, dtype=np.int64)
            if dec.shape != (len(test_sets), len(est_classes)):
                raise ValueError(
                    f"recognizers[{name!r}]: decision_function returned shape {dec.shape}, "
                    f"expected ({len(test_sets)}, {len(est_classes)})"
                )
            p = est_classes[np.argmax(dec, axis=1)]
            s = np.full((len(test_sets), len(classes)), -np.inf)
            for j, c in enumerate(est_classes):
                if int(c) not in class_index:
                    raise ValueError(f"recognizers[{name!r}]: class {int(c)} is not an object of the dataset")
                s[:, class_index[int(c)]] = dec[:, j]
        else:
            p = np.asarray(est.predict(test_sets), dtype=np.int64)
            s = None
    predict_s = time.perf_counter() - t0
    if keep_scores and s is None:
        raise ValueError(f"recognizers[{name!r}]: keep_scores needs decision_function")
    return np.asarray(p, dtype=np.int64).reshape(-1), s, fit_s, predict_s


def _run_fold(dataset, recognizers, f: int, st: _FoldSettings, classes, bar=None) -> _FoldOutput:
    """Every method fitted on the training explorations of fold ``f`` and scored on its draws."""
    class_index = {int(c): i for i, c in enumerate(classes)}
    train, test_sets, cols, skipped = _fold_test_sets(dataset, f, st)
    preds, scores, timings = {}, {}, {}
    with shared_fits(enabled=st.share_fits):  # features/codebooks shared by the methods of this fold only
        for name, recognizer in recognizers.items():
            if bar is not None:
                bar.set_postfix_str(f"fold {f}: {name}")
            p, s, fit_s, predict_s = _fit_predict(
                name, recognizer, train, test_sets, classes, class_index, st.keep_scores
            )
            preds[name], timings[name] = p, {"fit_s": fit_s, "predict_s": predict_s}
            if s is not None:
                scores[name] = s
            if bar is not None:
                bar.update(1)
    return _FoldOutput(cols, preds, scores, timings, skipped, None)


def _fold_in_worker(dataset, recognizers, f: int, st: _FoldSettings, classes, threads: int, profiled: bool):
    """:func:`_run_fold` in a worker process, with ``threads`` torch threads and its own stage profile."""
    from ..profiling import profile
    from ..runtime import configure_threads

    configure_threads(threads)
    if not profiled:
        return _run_fold(dataset, recognizers, f, st, classes)
    with profile() as prof:
        out = _run_fold(dataset, recognizers, f, st, classes)
    return out._replace(profile=prof.to_dict())


def _parallel_folds(tasks, st: _FoldSettings, n_jobs: int, bar):
    """The outputs of ``tasks`` [(dataset, fold, classes, recognizers)], in task order, computed by ``n_jobs``
    worker processes (joblib's loky backend), each with ``torch.get_num_threads() // n_jobs`` threads."""
    import torch
    from joblib import Parallel, delayed

    from ..profiling import merge_profile, profiling

    threads = max(1, torch.get_num_threads() // n_jobs)
    profiled = profiling()
    jobs = (delayed(_fold_in_worker)(ds, recs, f, st, classes, threads, profiled) for ds, f, classes, recs in tasks)
    for out in Parallel(n_jobs=n_jobs, backend="loky", return_as="generator")(jobs):
        if out.profile is not None:
            merge_profile(out.profile)
        if bar is not None:
            bar.update(len(out.preds))
        yield out


def _sharing_groups(recognizers: Mapping[str, object]) -> list[list[str]]:
    """The method names grouped by the descriptor they would share features and codebooks of
    (:func:`~iclap_torch.fit_cache.shared_fits`: a descriptor given by name), in first-appearance order;
    every other method is a group of its own."""
    groups: dict[object, list[str]] = {}
    for name, est in recognizers.items():
        d = getattr(est, "descriptor", None)
        groups.setdefault(("descriptor", d) if isinstance(d, str) else ("method", name), []).append(name)
    return list(groups.values())


def _merge_outputs(parts: list[_FoldOutput]) -> _FoldOutput:
    """One fold's output from the outputs of its method groups (the same draws in each)."""
    if len(parts) == 1:
        return parts[0]
    first = parts[0]
    preds, scores, timings = {}, {}, {}
    for p in parts:
        if p.cols["draw_key"] != first.cols["draw_key"]:  # pragma: no cover - the draws are deterministic
            raise RuntimeError("leave_one_out: the method groups of one fold drew different test sets")
        preds.update(p.preds)
        scores.update(p.scores)
        timings.update(p.timings)
    return _FoldOutput(first.cols, preds, scores, timings, first.skipped, None)


def _check_recognizers(recognizers) -> list[str]:
    if not isinstance(recognizers, Mapping) or not recognizers:
        raise ValueError("recognizers: expected a non-empty {name: estimator} mapping")
    for name, est in recognizers.items():
        if not isinstance(name, str) or not name:
            raise ValueError(f"recognizers: method names must be non-empty strings, got {name!r}")
        if not hasattr(est, "fit") or not (hasattr(est, "decision_function") or hasattr(est, "predict")):
            raise ValueError(f"recognizers[{name!r}]: expected an estimator with fit and decision_function/predict")
    return list(recognizers)


def _check_folds(dataset: TactileDataset, folds, name: str = "dataset") -> list[int]:
    if not isinstance(dataset, TactileDataset):
        raise ValueError(f"{name}: expected a TactileDataset, got {type(dataset).__name__}")
    all_folds = dataset.exploration_indices()
    if len(all_folds) < 2:
        raise ValueError(f"{name}: leave-one-out needs >= 2 exploration indices, found {all_folds}")
    if folds is None:
        return all_folds
    out = sorted({int(f) for f in folds})
    missing = [f for f in out if f not in all_folds]
    if missing or not out:
        raise ValueError(f"folds: exploration indices {missing or out} not in {name} {all_folds}")
    return out


def _settings(touches, repeats, seed, sampling, too_short, hide_labels, keep_scores, share_fits) -> _FoldSettings:
    touches = _check_touches(touches)
    repeats = int(repeats)
    if repeats < 1:
        raise ValueError(f"repeats: expected >= 1, got {repeats}")
    if int(seed) < 0:
        raise ValueError(f"seed: expected a non-negative integer, got {seed}")
    if sampling not in SAMPLINGS:
        raise ValueError(f"sampling: expected one of {SAMPLINGS}, got {sampling!r}")
    if too_short not in _TOO_SHORT:
        raise ValueError(f"too_short: expected one of {_TOO_SHORT}, got {too_short!r}")
    return _FoldSettings(
        touches, repeats, int(seed), sampling, too_short, bool(hide_labels), bool(keep_scores), bool(share_fits)
    )


def leave_one_out(
    dataset: TactileDataset,
    recognizers: Mapping[str, object],
    touches: Iterable[int] = range(1, 21),
    repeats: int = 10,
    seed: int = 0,
    sampling: str = "random",
    *,
    too_short: str = "skip",
    folds: Iterable[int] | None = None,
    keep_scores: bool = False,
    hide_labels: bool = True,
    progress: bool = True,
    share_fits: bool = True,
    n_jobs: int = 1,
) -> EvaluationResult:
    """Leave-one-exploration-out evaluation of several recognizers.

    Args:
        dataset: the explorations; every object should have >= 2 explorations.
        recognizers: {method name: unfitted scikit-learn style estimator} with
            ``fit(list[Exploration])``, ``decision_function(list[Exploration])
            -> (B, n_classes)`` (higher is better) and ``classes_`` (or at
            least ``predict``). Each is cloned per fold; the given objects are
            not modified. Name methods ``"bow/<descriptor>"``, ``"icp"``,
            ``"iclap/<descriptor>"`` for Table I.
        touches: touch counts m to evaluate (e.g. ``range(1, 21)``).
        repeats: test sets drawn per held-out exploration and m.
        seed: seed of the draws (reproducible; identical for every method).
        sampling: ``"random"`` (m readings without replacement) or
            ``"consecutive"`` (a random window of m consecutive readings).
        too_short: when a held-out exploration has fewer than m readings:
            ``"skip"`` (default) makes no draw for that (exploration, m) and
            records it in ``result.skipped``; rates at m then use the remaining
            explorations. ``"clip"`` draws all its readings instead (the draw is
            still counted under m; ``result.size`` holds the real size).
        folds: held-out exploration indices to run (default: all in the dataset).
        keep_scores: also keep the (N, n_classes) decision values per method.
        hide_labels: give the recognizers test sets whose ``object_id`` and
            ``index`` are -1, so that no method can read the answer from its input.
        progress: show a tqdm progress bar (folds x methods).
        share_fits: methods of a fold that describe the same readings with the same
            descriptor share the features and the k-means codebook
            (:func:`iclap_torch.fit_cache.shared_fits`; bit-identical results, less time).
            False recomputes them per method.
        n_jobs: folds evaluated in parallel worker processes (joblib, loky backend; -1: one per CPU
            core, at most one per fold), each with ``torch.get_num_threads() // n_jobs`` threads. The
            results are identical to ``n_jobs=1`` (the draws depend only on seed, fold, object and m; every
            fit is deterministic); an active :func:`iclap_torch.profiling.profile` receives the workers'
            stage times.

    Stages (per method: fit, predict, and inside them descriptors, k-means,
    registration, inner searches) are timed when an
    :func:`iclap_torch.profiling.profile` is active.

    Returns:
        An :class:`EvaluationResult` with one row per draw.
    """
    st = _settings(touches, repeats, seed, sampling, too_short, hide_labels, keep_scores, share_fits)
    return _evaluate([dataset], ["dataset"], recognizers, st, folds, progress, n_jobs)[0]


def leave_one_out_many(
    datasets: Sequence[TactileDataset],
    recognizers: Mapping[str, object],
    touches: Iterable[int] = range(1, 21),
    repeats: int = 10,
    seed: int = 0,
    sampling: str = "random",
    *,
    too_short: str = "skip",
    folds: Iterable[int] | None = None,
    keep_scores: bool = False,
    hide_labels: bool = True,
    progress: bool = True,
    share_fits: bool = True,
    n_jobs: int = 1,
) -> list[EvaluationResult]:
    """:func:`leave_one_out` of several datasets (independent worlds, conditions) with one pool of workers.

    Every (dataset, fold) pair is one task, so ``n_jobs`` workers stay busy across the datasets
    (5 folds of each of 3 worlds on 2 workers: 8 rounds of work instead of 3 x 3), and the folds of the
    last round run as groups of the methods that share features (one descriptor each), so that the
    workers finish together; each result is identical to ``leave_one_out`` of that dataset alone with
    the same arguments (the draws depend only on seed, fold, object and m; every fit is deterministic).

    Args:
        datasets: the datasets, each as ``dataset`` of :func:`leave_one_out` (non-empty sequence).
        folds: held-out exploration indices run in every dataset (default: each dataset's own).
        n_jobs: worker processes for all (dataset, fold) tasks (>= 1, or -1: one per CPU core, at
            most one per task).
        recognizers, touches, repeats, seed, sampling, too_short, keep_scores, hide_labels,
        progress, share_fits: as in :func:`leave_one_out`.

    Returns:
        One :class:`EvaluationResult` per dataset, in the order of ``datasets``.
    """
    if isinstance(datasets, TactileDataset) or not isinstance(datasets, Sequence) or not datasets:
        raise ValueError("datasets: expected a non-empty sequence of TactileDataset")
    st = _settings(touches, repeats, seed, sampling, too_short, hide_labels, keep_scores, share_fits)
    names = [f"datasets[{i}]" for i in range(len(datasets))]
    return _evaluate(datasets, names, recognizers, st, folds, progress, n_jobs)


def _evaluate(datasets, names, recognizers, settings: _FoldSettings, folds, progress, n_jobs) -> list[EvaluationResult]:
    """Every (dataset, fold) task, sequentially or in one pool of ``n_jobs`` workers; one result per dataset."""
    methods = _check_recognizers(recognizers)
    fold_lists = [_check_folds(ds, folds, name) for ds, name in zip(datasets, names)]
    class_lists = [np.array(ds.object_ids, dtype=np.int64) for ds in datasets]
    tasks = [(i, f) for i, fl in enumerate(fold_lists) for f in fl]
    n_jobs = resolve_jobs(n_jobs, len(tasks))
    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=len(tasks) * len(methods), desc="leave-one-out", unit="fit")
    per_dataset: list[list[_FoldOutput]] = [[] for _ in datasets]
    try:
        if n_jobs == 1:
            outputs: Iterable[_FoldOutput] = (
                _run_fold(datasets[i], recognizers, f, settings, class_lists[i], bar=bar) for i, f in tasks
            )
            for (i, _), out in zip(tasks, outputs):
                per_dataset[i].append(out)
        else:
            # the last round's folds are split into groups of the methods that share features, so that the
            # workers finish together instead of one of them running a whole fold alone at the end
            groups = _sharing_groups(recognizers)
            split = set(tasks[-n_jobs:]) if len(groups) > 1 and len(tasks) > 1 else set()
            jobs = [
                (t, sub)
                for t in tasks
                for sub in ([{k: recognizers[k] for k in g} for g in groups] if t in split else [recognizers])
            ]
            outputs = _parallel_folds(
                [(datasets[i], f, class_lists[i], sub) for (i, f), sub in jobs], settings, n_jobs, bar
            )
            parts: dict[tuple[int, int], list[_FoldOutput]] = {}
            for (t, _), out in zip(jobs, outputs):
                parts.setdefault(t, []).append(out)
            for i, f in tasks:
                per_dataset[i].append(_merge_outputs(parts[(i, f)]))
    finally:
        if bar is not None:
            bar.close()
    return [
        _assemble(ds, methods, fl, classes, settings, outs)
        for ds, fl, classes, outs in zip(datasets, fold_lists, class_lists, per_dataset)
    ]


def _assemble(
    dataset: TactileDataset, methods: list[str], folds: list[int], classes, st: _FoldSettings, outputs
) -> EvaluationResult:
    """The EvaluationResult of one dataset from its folds' outputs (in fold order)."""
    cols: dict[str, list] = {k: [] for k in ("fold", "object_id", "m", "repeat", "size", "draw_key")}
    preds: dict[str, list[np.ndarray]] = {k: [] for k in methods}
    scores: dict[str, list[np.ndarray]] = {k: [] for k in methods}
    timings: dict[str, dict[str, list[float]]] = {k: {"fit_s": [], "predict_s": []} for k in methods}
    skipped: list[dict] = []
    for out in outputs:
        for k, v in out.cols.items():
            cols[k].extend(v)
        for name in methods:
            preds[name].append(out.preds[name])
            if st.keep_scores:
                scores[name].append(out.scores[name])
            for key in ("fit_s", "predict_s"):
                timings[name][key].append(out.timings[name][key])
        skipped.extend(out.skipped)

    def cat(parts, shape_tail=()):
        return np.concatenate(parts) if parts else np.zeros((0,) + shape_tail)

    return EvaluationResult(
        methods=methods,
        classes=classes,
        class_names=[o.name for o in dataset.objects],
        touches=st.touches,
        folds=list(folds),
        fold=np.asarray(cols["fold"], dtype=np.int64),
        object_id=np.asarray(cols["object_id"], dtype=np.int64),
        m=np.asarray(cols["m"], dtype=np.int64),
        repeat=np.asarray(cols["repeat"], dtype=np.int64),
        size=np.asarray(cols["size"], dtype=np.int64),
        predictions={k: cat(v).astype(np.int64) for k, v in preds.items()},
        scores={k: cat(v, (len(classes),)) for k, v in scores.items()} if st.keep_scores else {},
        timings=timings,
        settings={
            "repeats": st.repeats,
            "seed": st.seed,
            "sampling": st.sampling,
            "too_short": st.too_short,
            "protocol": "leave-one-exploration-out",
        },
        skipped=skipped,
        meta={
            "dataset": {
                "objects": len(dataset.objects),
                "explorations": len(dataset.explorations),
                "readings": dataset.num_readings,
                "meta": _jsonable(dataset.meta),
            }
        },
        draw_key=np.asarray(cols["draw_key"], dtype=np.int64),
    )


def _jsonable(x):
    import json

    try:
        json.dumps(x)
        return x
    except TypeError:
        return repr(x)
