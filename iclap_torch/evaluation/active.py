"""Touch policies evaluated with the simulator in the loop (leave one exploration out).

:func:`active_leave_one_out` uses the folds of :func:`leave_one_out`: fold f
trains every recognizer (a ``clone``, fitted on the explorations with index
!= f, exactly as ``leave_one_out`` does) and tests on exploration f of every
object. The held-out exploration's object is put on the table at that
exploration's pose (:func:`iclap_torch.sim.loop.dataset_exploration`: same
seed, same draws) and touched by each policy through
:func:`iclap_torch.sim.loop.touch`, one touch at a time; after every
contact reading the recognizer names the object. ``RandomTouches`` and
``PathTouches`` draw from the contacts the simulated operator made in that
exploration (so "random" is the paper's protocol); ``ActiveTouches`` asks
the recognizer of the fold. All episodes of a (fold, method, policy) run in
lockstep, one batched registration per touch.

Rows: one per (policy, method, fold, object, repeat, m) with the prediction,
the top-class probability and the probability of the true object, so rates,
intervals, calibration and the stopping rule all come from the same draws.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, cast

import numpy as np
from sklearn.base import clone

from ..data import TactileDataset
from ..data.folds import fold_split
from .calibration import expected_calibration_error, stopping_rule, stopping_summary
from .protocol import _check_folds

if TYPE_CHECKING:  # imported where they are used
    from ..active import TouchPolicy
    from ..recognizers import RecognizerBase

__all__ = ["ActiveResult", "active_leave_one_out", "POLICIES", "make_policy", "cluster_interval"]

POLICIES = ("random", "path", "active")


def make_policy(name: str, recognizer: RecognizerBase, seed: int = 0, **active_params: Any) -> TouchPolicy:
    """A policy by name (``random``, ``path``, ``active``) for a fitted recognizer."""
    from ..active import ActiveTouches, PathTouches, RandomTouches

    if name == "random":
        return RandomTouches(seed)
    if name == "path":
        return PathTouches(seed)
    if name == "active":
        return ActiveTouches(recognizer, seed=seed, **active_params)
    raise ValueError(f"policy: expected one of {POLICIES}, got {name!r}")


def cluster_interval(
    correct: np.ndarray, clusters: np.ndarray, level: float = 0.95, resamples: int = 2000, seed: int = 0
) -> tuple[float, float]:
    """Percentile bootstrap interval of a rate, resampling whole clusters (held-out explorations).

    Args:
        correct: (N,) bool per draw.
        clusters: (N,) cluster label per draw (draws of one cluster are resampled together).
    """
    y = np.asarray(correct, np.float64)
    c = np.asarray(clusters)
    if y.size == 0:
        return float("nan"), float("nan")
    keys, inv = np.unique(c, return_inverse=True)
    s = np.bincount(inv, weights=y, minlength=len(keys))
    n = np.bincount(inv, minlength=len(keys)).astype(np.float64)
    rng = np.random.default_rng(seed)
    pick = rng.integers(0, len(keys), size=(int(resamples), len(keys)))
    rates = s[pick].sum(1) / n[pick].sum(1)
    a = (1 - level) / 2
    return float(np.quantile(rates, a)), float(np.quantile(rates, 1 - a))


#: the per-row (N,) arrays of an ActiveResult, in file order (policy and method are strings)
ROW_COLUMNS = ("policy", "method", "fold", "object_id", "repeat", "m", "prediction", "p_top", "p_true", "attempts")


@dataclass(eq=False)
class ActiveResult:
    """Every step of every episode of :func:`active_leave_one_out`.

    Attributes (per row, (N,) arrays): policy, method (str), fold, object_id,
    repeat, m (readings so far), prediction, p_top (top-class probability),
    p_true (probability of the true object), attempts (touches tried, misses
    included); ``proba`` (N, C) float32 posteriors over ``classes`` (C,). ``timings``: {policy/method: {"propose_s": [s per active proposal, scoring only],
    "register_s_per_episode": [batched registration s / episodes, per step]}} (a live proposal costs
    one registration of the readings plus the scoring);
    ``settings``: the run's parameters; ``class_names``: {id: name}.
    """

    policy: np.ndarray
    method: np.ndarray
    fold: np.ndarray
    object_id: np.ndarray
    repeat: np.ndarray
    m: np.ndarray
    prediction: np.ndarray
    p_top: np.ndarray
    p_true: np.ndarray
    attempts: np.ndarray
    proba: np.ndarray | None = None
    classes: np.ndarray | None = None
    timings: dict = field(default_factory=dict)
    settings: dict = field(default_factory=dict)
    class_names: dict = field(default_factory=dict)

    @property
    def correct(self) -> np.ndarray:
        return self.prediction == self.object_id

    def pairs(self) -> list[tuple[str, str]]:
        """(policy, method) pairs in run order."""
        seen = []
        for p, m in zip(self.policy, self.method):
            if (p, m) not in seen:
                seen.append((str(p), str(m)))
        return seen

    def _sel(self, policy, method, m=None):
        s = (self.policy == policy) & (self.method == method)
        if m is not None:
            s &= self.m == int(m)
        return s

    def rates(self, level: float = 0.95) -> list[dict]:
        """Rows {policy, method, m, rate, ci_low, ci_high, draws}: rate over draws, cluster-bootstrap interval
        over held-out explorations (fold, object)."""
        out = []
        for pol, meth in self.pairs():
            for m in sorted(set(self.m[self._sel(pol, meth)].tolist())):
                s = self._sel(pol, meth, m)
                y = self.correct[s]
                lo, hi = cluster_interval(y, self.fold[s] * 100000 + self.object_id[s], level)
                out.append(
                    {
                        "policy": pol,
                        "method": meth,
                        "m": int(m),
                        "rate": float(y.mean()),
                        "ci_low": lo,
                        "ci_high": hi,
                        "draws": int(s.sum()),
                    }
                )
        return out

    def rate(self, policy: str, method: str, m: int) -> float:
        s = self._sel(policy, method, m)
        if not s.any():
            raise ValueError(f"m: no draws of {policy}/{method} at m={m}")
        return float(self.correct[s].mean())

    def paired_difference(self, a: tuple[str, str, int], b: tuple[str, str, int], level: float = 0.95) -> dict:
        """Rate of a minus rate of b ((policy, method, m) each) with a paired cluster-bootstrap interval:
        both are averaged per held-out exploration (same folds and objects) and resampled together."""

        def per_cluster(key):
            s = self._sel(*key)
            c = self.fold[s] * 100000 + self.object_id[s]
            keys, inv = np.unique(c, return_inverse=True)
            return dict(zip(keys.tolist(), (np.bincount(inv, weights=self.correct[s]) / np.bincount(inv)).tolist()))

        ra, rb = per_cluster(a), per_cluster(b)
        common = sorted(set(ra) & set(rb))
        if not common:
            raise ValueError("a, b: no common held-out explorations")
        d = np.array([ra[k] - rb[k] for k in common])
        rng = np.random.default_rng(0)
        boot = d[rng.integers(0, len(d), size=(2000, len(d)))].mean(1)
        al = (1 - level) / 2
        return {
            "difference": float(d.mean()),
            "ci_low": float(np.quantile(boot, al)),
            "ci_high": float(np.quantile(boot, 1 - al)),
            "clusters": len(common),
        }

    def calibration(self, n_bins: int = 10, by_m: bool = False) -> list[dict]:
        """ECE of the top-class probability per (policy, method) (and m with ``by_m``)."""
        out = []
        for pol, meth in self.pairs():
            ms = sorted(set(self.m[self._sel(pol, meth)].tolist())) if by_m else [None]
            for m in ms:
                s = self._sel(pol, meth, m)
                out.append(
                    {
                        "policy": pol,
                        "method": meth,
                        "m": "all" if m is None else int(m),
                        "ece": expected_calibration_error(self.p_top[s], self.correct[s], n_bins),
                        "mean_confidence": float(self.p_top[s].mean()),
                        "accuracy": float(self.correct[s].mean()),
                        "draws": int(s.sum()),
                    }
                )
        return out

    def recalibrated(self, per_m: bool = True) -> ActiveResult:
        """The same rows with posteriors re-tempered by :func:`~iclap_torch.evaluation.calibration.power_calibrate`
        (a temperature per m, or one, fitted on the other folds): a changed posterior model, measured honestly."""
        from .calibration import power_calibrate

        if self.proba is None:
            raise ValueError("proba: this result keeps no posteriors")
        new = np.empty_like(self.proba, dtype=np.float64)
        classes = cast(np.ndarray, self.classes)  # kept with the posteriors
        truth = np.searchsorted(classes, self.object_id)
        for pol, meth in self.pairs():
            s = self._sel(pol, meth)
            new[s] = power_calibrate(self.proba[s], truth[s], self.m[s], self.fold[s], per_m=per_m)
        idx = np.arange(len(truth))
        p_top = new.max(axis=1)
        return ActiveResult(
            self.policy,
            self.method,
            self.fold,
            self.object_id,
            self.repeat,
            self.m,
            classes[new.argmax(axis=1)],
            p_top,
            new[idx, truth],
            self.attempts,
            new.astype(np.float32),
            self.classes,
            self.timings,
            dict(self.settings),
            dict(self.class_names),
        )

    def stopping(self, threshold: float = 0.9, min_touches: int = 1, max_touches: int | None = None) -> list[dict]:
        """The live stopping rule per (policy, method): each episode's touch-by-touch posteriors (see
        :func:`~iclap_torch.evaluation.calibration.stopping_rule`), summarised."""
        out = []
        for pol, meth in self.pairs():
            s = self._sel(pol, meth)
            if max_touches is not None:
                s &= self.m <= int(max_touches)
            key = np.stack([self.fold[s], self.object_id[s], self.repeat[s]], 1)
            order = np.lexsort((self.m[s], key[:, 2], key[:, 1], key[:, 0]))
            rows = np.flatnonzero(s)[order]
            outcomes = []
            for k in np.unique(key[order], axis=0):
                r = rows[(self.fold[rows] == k[0]) & (self.object_id[rows] == k[1]) & (self.repeat[rows] == k[2])]
                if not np.array_equal(self.m[r], np.arange(1, len(r) + 1)):
                    continue  # the rule needs every touch count from 1
                outcomes.append(stopping_rule(self.p_top[r], self.prediction[r], int(k[1]), threshold, min_touches))
            if outcomes:
                out.append({"policy": pol, "method": meth, "threshold": float(threshold), **stopping_summary(outcomes)})
        return out

    @classmethod
    def concatenate(cls, parts: list[ActiveResult]) -> ActiveResult:
        """One result of several runs (e.g. one per fold, run in parallel)."""
        if not parts:
            raise ValueError("parts: empty")
        cat = {k: np.concatenate([getattr(p, k) for p in parts]) for k in ROW_COLUMNS}
        proba = None if any(p.proba is None for p in parts) else np.concatenate([p.proba for p in parts])
        timings: dict = {}
        for p in parts:
            for k, v in p.timings.items():
                t = timings.setdefault(k, {a: [] for a in v})
                for a, b in v.items():
                    t.setdefault(a, []).extend(b)
        settings = dict(parts[0].settings)
        settings["folds"] = sorted({f for p in parts for f in p.settings.get("folds", [])})
        return cls(
            **cat,
            proba=proba,
            classes=parts[0].classes,
            timings=timings,
            settings=settings,
            class_names=dict(parts[0].class_names),
        )

    def save(self, path: str | os.PathLike) -> Path:
        """All rows to one ``.npz`` (arrays + JSON of timings, settings, names)."""
        import json

        path = Path(path)
        meta = {
            "format": "iclap-active-evaluation",
            "version": 1,
            "timings": self.timings,
            "settings": self.settings,
            "class_names": {str(k): v for k, v in self.class_names.items()},
        }
        arrays = {k: getattr(self, k) for k in ROW_COLUMNS[2:]}
        arrays["policy"] = np.asarray(self.policy, dtype="U")
        arrays["method"] = np.asarray(self.method, dtype="U")
        if self.proba is not None:
            arrays["proba"] = self.proba.astype(np.float32)
            arrays["classes"] = np.asarray(self.classes, np.int64)
        np.savez_compressed(path, __meta__=np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8), **arrays)
        return path

    @classmethod
    def load(cls, path: str | os.PathLike) -> ActiveResult:
        import json

        with np.load(path, allow_pickle=False) as z:
            a = {k: z[k] for k in z.files}
        meta = json.loads(a.pop("__meta__").tobytes().decode())
        if meta.get("format") != "iclap-active-evaluation":
            raise ValueError(f"path: {path} is not an active evaluation file")
        a["policy"] = a["policy"].astype(str)
        a["method"] = a["method"].astype(str)
        return cls(
            **a,
            timings=meta["timings"],
            settings=meta["settings"],
            class_names={int(k): v for k, v in meta["class_names"].items()},
        )

    def to_dict(self) -> dict:
        arrays = {k: getattr(self, k).tolist() for k in ROW_COLUMNS}
        return {
            "format": "iclap-active-evaluation",
            "version": 1,
            **arrays,
            "timings": self.timings,
            "settings": self.settings,
            "class_names": {str(k): v for k, v in self.class_names.items()},
        }


def active_leave_one_out(
    dataset: TactileDataset,
    recognizers: Mapping[str, object],
    policies: Iterable[str] = POLICIES,
    touches: int = 20,
    repeats: int = 3,
    seed: int = 0,
    *,
    folds: Iterable[int] | None = None,
    object_ids: Iterable[int] | None = None,
    active_params: dict | None = None,
    max_attempts_factor: int = 3,
    progress: bool = True,
    on_fold: Callable | None = None,
    touch_posterior: bool = False,
) -> ActiveResult:
    """Leave-one-exploration-out with touch policies and the simulator in the loop.

    Args:
        dataset: a dataset made by ``iclap_torch.sim.simulate_dataset`` (its
            ``meta`` holds the simulator settings used to re-place objects).
        recognizers: {method name: unfitted estimator}, cloned and fitted per
            fold as in :func:`leave_one_out`. ``active`` needs a registration
            recognizer (iCLAP, ICP); other methods skip it.
        policies: subset of ``("random", "path", "active")``.
        touches: contact readings per episode (rates at m = 1..touches).
        repeats: episodes per held-out exploration and policy (seeds 0..repeats-1).
        seed: seed of the policies' random streams (episode = fold, object, repeat).
        folds: held-out exploration indices (default all).
        object_ids: restrict the held-out objects (default all; training uses all).
        active_params: keyword arguments of :class:`~iclap_torch.active.ActiveTouches`.
        max_attempts_factor: an episode stops after ``touches * factor`` tries (misses included);
            its last answer then stands for the larger m (rates at every m use every episode).
        progress: tqdm bar over folds x methods x policies.
        on_fold: called as ``on_fold(fold, partial ActiveResult)`` after each fold.
        touch_posterior: also record the posterior of ``ActiveTouches.posterior``
            (the recognizer's times the likelihood of the touches' outcomes) as
            method ``"<name>+touches"``: for the active policy its own, for the
            random and path policies that of an ActiveTouches with the same
            ``active_params`` that sees their readings (no planned misses).

    ``active_params={"surfaces": "train", ...}`` builds
    :class:`~iclap_torch.active.ObjectSurfaces` from each fold's training
    explorations (the dense contact surfaces ``criterion="surface"`` needs).

    Returns:
        :class:`ActiveResult`.
    """
    from ..sim.loop import dataset_exploration, settings_from_meta, touch, touches_to_exploration

    if not isinstance(dataset, TactileDataset):
        raise ValueError(f"dataset: expected a TactileDataset, got {type(dataset).__name__}")
    if not isinstance(recognizers, Mapping) or not recognizers:
        raise ValueError("recognizers: expected a non-empty {name: estimator} mapping")
    policies = list(policies)
    bad = [p for p in policies if p not in POLICIES]
    if bad or not policies:
        raise ValueError(f"policies: expected a non-empty subset of {POLICIES}, got {policies!r}")
    touches, repeats = int(touches), int(repeats)
    if touches < 1:
        raise ValueError(f"touches: expected >= 1, got {touches}")
    if repeats < 1:
        raise ValueError(f"repeats: expected >= 1, got {repeats}")
    settings = settings_from_meta(dataset.meta)
    folds = _check_folds(dataset, folds)
    keep = None if object_ids is None else {int(i) for i in object_ids}
    cols: dict[str, list[Any]] = {k: [] for k in (*ROW_COLUMNS, "proba")}
    timings: dict[str, list[float]] = {}
    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=len(folds) * len(recognizers) * len(policies), desc="active leave-one-out", unit="run")
    try:
        for f in folds:
            train, test = fold_split(dataset.explorations, f)  # the folds of leave_one_out
            test = sorted((e for e in test if keep is None or e.object_id in keep), key=lambda e: e.object_id)
            envs = []
            for e in test:
                exp, contacts, placed = dataset_exploration(e.object_id, f, sensor=dataset.sensor, **settings)
                if not np.array_equal(exp.frames, e.frames):
                    raise ValueError(
                        f"dataset: exploration {f} of object {e.object_id} is not what the simulator makes with the "
                        "settings in dataset.meta (edited data or another simulator version); cannot touch it in the loop"
                    )
                envs.append((e.object_id, contacts, placed))
            for name, est0 in recognizers.items():
                est = clone(est0).fit(train)
                classes = np.asarray(est.classes_)
                # the fold's ActiveTouches keywords, built once for every policy of this (fold, method)
                fold_params = _fold_active_params(active_params or {}, est, train, dataset.sensor)
                for pol in policies:
                    if pol == "active" and not hasattr(est, "reference_clouds_"):
                        if bar is not None:
                            bar.update(1)
                        continue
                    if bar is not None:
                        bar.set_postfix_str(f"fold {f}: {name} / {pol}")
                    _run_episodes(
                        est,
                        classes,
                        name,
                        pol,
                        f,
                        envs,
                        touches,
                        repeats,
                        seed,
                        fold_params,
                        max_attempts_factor,
                        cols,
                        timings,
                        touch,
                        touches_to_exploration,
                        np.asarray(dataset.object_ids, np.int64),
                        touch_posterior,
                    )
                    if bar is not None:
                        bar.update(1)
            if on_fold is not None:
                on_fold(f, _result(cols, timings, {}, dataset))
    finally:
        if bar is not None:
            bar.close()
    run_settings = {
        "touches": touches,
        "repeats": repeats,
        "seed": int(seed),
        "folds": list(folds),
        "policies": policies,
        "active_params": dict(active_params or {}),
        "protocol": "active-leave-one-exploration-out",
    }
    return _result(cols, timings, run_settings, dataset)


def _result(cols, timings, settings, dataset) -> ActiveResult:
    def arr(k, dtype):
        return np.asarray(cols[k], dtype=dtype)

    return ActiveResult(
        policy=np.asarray(cols["policy"], dtype=object).astype(str),
        method=np.asarray(cols["method"], dtype=object).astype(str),
        fold=arr("fold", np.int64),
        object_id=arr("object_id", np.int64),
        repeat=arr("repeat", np.int64),
        m=arr("m", np.int64),
        prediction=arr("prediction", np.int64),
        p_top=arr("p_top", np.float64),
        p_true=arr("p_true", np.float64),
        attempts=arr("attempts", np.int64),
        proba=np.asarray(cols["proba"], np.float32).reshape(len(cols["m"]), len(dataset.objects)),
        classes=np.asarray(dataset.object_ids, np.int64),
        timings={k: {a: list(b) for a, b in v.items()} for k, v in timings.items()},
        settings=dict(settings),
        class_names={o.id: o.name for o in dataset.objects},
    )


def _posteriors(est, explorations):
    """(B, C) probabilities and the registration result (None for non-registration methods)."""
    if hasattr(est, "register") and hasattr(est, "proba_from_registration"):
        res = est.register(explorations)
        return est.proba_from_registration(res, [len(e) for e in explorations]), res
    return np.asarray(est.predict_proba(explorations), np.float64), None


def _fold_active_params(params: dict, est, train, sensor) -> dict:
    """The ActiveTouches keywords of one fold: ``surfaces="train"`` becomes the fold's training surfaces."""
    if params.get("surfaces") is None or not hasattr(est, "reference_clouds_"):
        return params
    if params["surfaces"] != "train":
        raise ValueError(f"active_params: surfaces must be 'train' (or absent), got {params['surfaces']!r}")
    from ..active import ObjectSurfaces

    return dict(params, surfaces=ObjectSurfaces.from_explorations(train, est.classes_, sensor))


def _run_episodes(
    est,
    classes,
    name,
    pol,
    fold,
    envs,
    touches,
    repeats,
    seed,
    active_params,
    factor,
    cols,
    timings,
    touch,
    to_exploration,
    all_classes,
    touch_posterior=False,
):
    """All episodes of one (fold, method, policy) in lockstep."""
    import torch

    episodes = []
    for oid, contacts, placed in envs:
        for r in range(repeats):
            policy = make_policy(pol, est, seed, **(active_params if pol == "active" else {}))
            policy.reset(episode=(fold * 1000 + int(oid)) * 100 + r, pool=contacts)
            rng = np.random.default_rng([int(seed), int(fold), int(oid), int(r), 0x7C])
            episodes.append(
                {
                    "oid": int(oid),
                    "r": r,
                    "policy": policy,
                    "placed": placed,
                    "rng": rng,
                    "readings": [],
                    "attempts": 0,
                    "result": None,
                    "done": False,
                }
            )
    scorer = None
    if touch_posterior and hasattr(est, "reference_clouds_"):
        scorer = make_policy("active", est, seed, **active_params)
    key = f"{pol}/{name}"
    timings.setdefault(key, {"propose_s": [], "register_s_per_episode": []})
    for step in range(touches):
        live = [ep for ep in episodes if not ep["done"]]
        for ep in live:
            while True:
                if ep["attempts"] >= touches * factor or (
                    pol != "active" and len(ep["policy"]._used) >= len(ep["policy"]._pool.points)
                ):
                    ep["done"] = True
                    break
                cur = to_exploration(ep["readings"], ep["placed"], object_id=-1) if ep["readings"] else None
                t0 = time.perf_counter()
                if pol == "active":
                    t = ep["policy"].propose(cur, result=ep["result"])
                else:
                    t = ep["policy"].propose(cur)
                if pol == "active" and cur is not None:
                    timings[key]["propose_s"].append(time.perf_counter() - t0)
                ep["attempts"] += 1
                reading = touch(
                    ep["placed"],
                    t.point,
                    t.normal,
                    t.angle,
                    t.depth_mm,
                    ep["rng"],
                    frame=t.frame,
                    approach_mm=t.approach_mm,
                    max_travel_mm=t.max_travel_mm,
                )
                if hasattr(ep["policy"], "observe"):
                    ep["policy"].observe(t, reading)
                if reading.contact:
                    ep["readings"].append(reading)
                    break
        for ep in live:
            if ep["done"] and ep.get("last") is not None:  # out of tries: its last answer stands for this m
                for last in ep["last"]:
                    row = dict(last, m=step + 1, attempts=ep["attempts"])
                    for k, v in row.items():
                        cols[k].append(v)
        for ep in episodes:
            if ep["done"] and ep not in live and ep.get("last") is not None:
                for last in ep["last"]:
                    row = dict(last, m=step + 1, attempts=ep["attempts"])
                    for k, v in row.items():
                        cols[k].append(v)
        live = [ep for ep in live if not ep["done"] and len(ep["readings"]) == step + 1]
        if not live:
            continue
        exps = [to_exploration(ep["readings"], ep["placed"], object_id=-1) for ep in live]
        t0 = time.perf_counter()
        proba, res = _posteriors(est, exps)
        timings[key]["register_s_per_episode"].append((time.perf_counter() - t0) / len(live))
        for b, ep in enumerate(live):
            if res is not None:
                ep["result"] = type(res)(*(x[b : b + 1] if isinstance(x, torch.Tensor) else x for x in res))
            answers = [(name, proba[b])]
            if scorer is not None:  # the active policy's own posterior; the same model for the other policies
                own = ep["policy"] if pol == "active" else scorer
                answers.append((f"{name}+touches", own.posterior(exps[b], result=ep["result"])))
            ep["last"] = []
            for method, p in answers:
                j = int(np.argmax(p))
                truth = np.searchsorted(classes, ep["oid"])
                full = np.zeros(len(all_classes))
                full[np.searchsorted(all_classes, classes)] = p
                row = {
                    "policy": pol,
                    "method": method,
                    "fold": int(fold),
                    "object_id": ep["oid"],
                    "repeat": ep["r"],
                    "m": step + 1,
                    "prediction": int(classes[j]),
                    "p_top": float(p[j]),
                    "p_true": float(p[truth]) if truth < len(classes) and classes[truth] == ep["oid"] else 0.0,
                    "attempts": ep["attempts"],
                    "proba": full,
                }
                ep["last"].append(row)
                for k, v in row.items():
                    cols[k].append(v)
