"""Registration-based recognizers: iCLAP (4D, tactile + kinesthetic) and ICP (3D).

Both represent an object by a reference point cloud built from all its
training readings and recognise a partial test cloud by registering it with
:func:`iclap_torch.registration.batched_icp` against every reference model at
once; the model with the smallest error wins (paper Sec. III).
"""

from __future__ import annotations

import json
from collections.abc import Sequence

import numpy as np
import torch
from torch.nn.utils.rnn import pad_sequence

from ..codebook_labels import LabelMap
from ..data import Exploration, TactileDataset
from ..data.folds import inner_draws, inner_folds
from ..features import Descriptor
from ..profiling import stage
from ..registration import TRANSFORMS, ICPResult, batched_icp, normalize_errors, select_best_hypothesis, yaw_hypotheses
from ..registration.argmin import batched_icp_argmin
from ..registration.pose_prior import cloud_moments, pose_penalized_errors, reference_displacement
from ._tactile import TactileWordsMixin
from .base import RecognizerBase, check_counts, check_explorations, check_integer, check_positive

__all__ = ["ICLAPRecognizer", "ICPRecognizer"]

_INITS = ("identity", "multi")


def _inner_test_sets(exps, touches, draws, rng, what: str):
    """(inner fold, its test sets [(exploration position, reading indices)], (S,) true ids) of the inner
    leave-one-exploration-out searches; folds without a test set are skipped (``rng`` consumed as
    :func:`~iclap_torch.data.folds.inner_draws` always has)."""
    for fold in inner_folds(exps, what):
        sets = inner_draws(exps, fold.test, touches, draws, rng)
        if sets:
            yield fold, sets, np.asarray([exps[i].object_id for i, _ in sets])


class _RegistrationRecognizer(RecognizerBase):
    """Shared fit/registration logic; subclasses define how readings become points."""

    #: predict and the label_scale="auto" search find the best models through the exact-argmin fast path
    #: (:func:`~iclap_torch.registration.argmin.batched_icp_argmin`); False: full registration (same winners;
    #: for side-by-side benchmarks)
    argmin_fast_path: bool = True
    #: :meth:`errors` (and so ``decision_function`` / ``predict_proba``) registers the test sets in blocks whose
    #: (b, M) registration results (error, rotation, translation, iterations, converged) take at most this many
    #: MB, keeping only the (B, M) errors: the same scores (each test set's registrations do not depend on the
    #: others in its call), without the (B, M, D, D) rotations of every pair at once (767 MB for the 12,000 test
    #: sets x 999 models of a fold of the 999-mesh study)
    score_block_mb: float = 64.0
    #: ``pose_prior_mm="auto"``: the candidate prior widths (mm), searched with "no prior" (None) first and then
    #: from the widest to the narrowest, so that a tie keeps the weakest prior; test sets of ``_pose_prior_touches``
    #: readings, ``_pose_prior_draws`` draws per held-out exploration and m
    pose_prior_grid: tuple = (0.25, 0.5, 1.0, 2.0, 3.0, 5.0, 8.0, 13.0, 20.0)
    _pose_prior_touches = (5, 10)
    _pose_prior_draws = 3

    # -- points -------------------------------------------------------------------
    def _points(self, explorations, fitting: bool) -> list[torch.Tensor]:  # pragma: no cover - abstract
        raise NotImplementedError

    def _check_params(self) -> None:
        """ValueError naming the first invalid parameter (transform, init, n_hypotheses, temperature, ...)."""
        if not isinstance(self.transform, str) or self.transform not in TRANSFORMS:
            raise ValueError(f"transform: expected one of {tuple(TRANSFORMS)}, got {self.transform!r}")
        if (
            isinstance(self.max_iterations, bool)
            or not isinstance(self.max_iterations, (int, np.integer))
            or self.max_iterations < 0
        ):
            raise ValueError(f"max_iterations: expected an integer >= 0, got {self.max_iterations!r}")
        for name in ("tolerance", "relative_tolerance"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and np.isfinite(value) and value >= 0):
                raise ValueError(f"{name}: expected a finite number >= 0, got {value!r}")
        self._torch()  # device and dtype
        if not isinstance(self.init, str) or self.init not in _INITS:
            raise ValueError(f"init: expected one of {_INITS}, got {self.init!r}")
        check_integer("n_hypotheses", self.n_hypotheses, 1)
        prior = getattr(self, "pose_prior_mm", None)
        if prior is not None:
            check_positive("pose_prior_mm", prior, "None, a positive number of mm", auto=True)
        super()._check_params()

    def _check_state(self) -> None:
        """ValueError naming the first fitted attribute inconsistent with the classes (or not finite)."""
        super()._check_state()
        self._check_references()
        n, P = len(self.classes_), int(self.reference_clouds_.shape[1])
        q = getattr(self, "reference_orientations_", None)
        if q is not None and np.shape(q) != (n, P, 4):
            raise ValueError(f"reference_orientations: expected shape {(n, P, 4)}, got {np.shape(q)}")
        prior = getattr(self, "pose_prior_mm_", None)
        if prior is not None:
            check_positive("pose_prior_mm", prior, "None or a positive number of mm")

    def _check_references(self) -> None:
        """ValueError unless ``reference_clouds_`` (n_classes, P, D) is finite and ``reference_lengths_``
        holds n_classes lengths in 1..P."""
        clouds, lengths = self.reference_clouds_, self.reference_lengths_
        n = len(self.classes_)
        if clouds.ndim != 3:
            raise ValueError(f"reference_clouds: expected (n_classes, P, D) padded clouds, got {tuple(clouds.shape)}")
        if clouds.shape[0] != n:
            raise ValueError(
                f"classes: {n} object ids, but reference_clouds holds {clouds.shape[0]} reference clouds "
                "(one per class)"
            )
        P, D = int(clouds.shape[1]), int(clouds.shape[2])
        pdim = getattr(self, "position_dim_", None) or 3
        if D < pdim:
            raise ValueError(f"reference_clouds: {D}-D points, the positions are {pdim}-D")
        if not bool(torch.isfinite(clouds).all()):
            raise ValueError("reference_clouds: non-finite coordinates (NaN or inf)")
        if tuple(lengths.shape) != (n,) or bool((lengths < 1).any()) or bool((lengths > P).any()):
            raise ValueError(
                f"reference_lengths: expected {n} lengths in 1..{P} (one per reference cloud), got {lengths.tolist()}"
            )

    def fit(self, explorations: Sequence[Exploration] | TactileDataset, y: object = None) -> _RegistrationRecognizer:
        """Build one reference cloud per object from its training explorations.

        Args:
            explorations: list of training Exploration (any number per object).
            y: ignored (object ids come from the explorations).
        """
        exps = check_explorations(explorations, "explorations")
        self._check_params()
        self._record_input(exps)
        points = self._points(exps, fitting=True)
        self.classes_, self.reference_clouds_, self.reference_lengths_ = self._references(exps, points)
        self.reference_orientations_ = self._reference_orientations(exps)
        self._set_moments()
        self._remember_names(explorations)
        with stage("pose prior auto" if getattr(self, "pose_prior_mm", None) == "auto" else "pose prior"):
            self.pose_prior_mm_ = self._resolve_pose_prior(exps, points)
        self.temperature_ = self._fit_temperature(exps)
        return self

    # -- pose prior (iclap_torch.registration.pose_prior) --------------------------------------
    def _set_moments(self) -> None:
        self.reference_centroids_, self.reference_covariances_ = cloud_moments(
            self.reference_clouds_.detach().cpu(), self.reference_lengths_
        )

    def pose_displacement(self, result: ICPResult) -> torch.Tensor | None:
        """(B, M) float64 RMS displacement (mm) of every reference cloud under the transforms of a
        :meth:`register` result, or None without a pose prior (``pose_prior_mm_`` None)."""
        if getattr(self, "pose_prior_mm_", None) is None:
            return None
        return reference_displacement(
            result.rotation.detach().cpu(),
            result.translation.detach().cpu(),
            self.reference_centroids_,
            self.reference_covariances_,
        )

    def _penalized(self, result: ICPResult, sizes) -> torch.Tensor:
        """(B, M) float64 registration errors plus the pose prior's cost per reading (none without a prior)."""
        err = result.error.detach().to(torch.float64).cpu()
        d = self.pose_displacement(result)
        if d is None:
            return err
        return pose_penalized_errors(err, torch.as_tensor(np.asarray(sizes)), d, self.pose_prior_mm_)

    def _resolve_pose_prior(self, exps, points) -> float | None:
        """``pose_prior_mm_``: None, the given width, or with ``"auto"`` the inner search's choice."""
        value = getattr(self, "pose_prior_mm", None)
        if value is None:
            return None
        if not isinstance(value, str):
            if isinstance(value, bool) or not (isinstance(value, (int, float)) and np.isfinite(value) and value > 0):
                raise ValueError(f"pose_prior_mm: expected None, a positive number of mm or 'auto', got {value!r}")
            return float(value)
        if value != "auto":
            raise ValueError(f"pose_prior_mm: expected None, a positive number of mm or 'auto', got {value!r}")
        grid = [float(g) for g in self.pose_prior_grid]
        if not grid or not all(np.isfinite(g) and g > 0 for g in grid):
            raise ValueError(f"pose_prior_grid: expected positive numbers of mm, got {self.pose_prior_grid!r}")
        candidates: list[float | None] = [None, *sorted(grid, reverse=True)]
        rng = np.random.default_rng(int(getattr(self, "seed", 0)))
        correct, total = np.zeros(len(candidates)), 0
        inner = _inner_test_sets(exps, self._pose_prior_touches, self._pose_prior_draws, rng, "pose_prior_mm: 'auto'")
        for fold, sets, truth in inner:
            classes, target, tlen = self._references([exps[i] for i in fold.train], [points[i] for i in fold.train])
            src = [points[i][idx] for i, idx in sets]
            res = self._register_points(src, target, tlen)
            moments = cloud_moments(target.detach().cpu(), tlen)
            sizes = np.array([len(idx) for _, idx in sets])
            err = res.error.detach().to(torch.float64).cpu()
            d = reference_displacement(res.rotation.detach().cpu(), res.translation.detach().cpu(), *moments)
            n = torch.as_tensor(sizes, dtype=torch.float64)
            for g, scale in enumerate(candidates):
                best = pose_penalized_errors(err, n, d, scale).argmin(1).numpy()
                correct[g] += np.sum(classes[best] == truth)
            total += len(sets)
        if total == 0:
            raise ValueError("pose_prior_mm: 'auto' found no inner test sets (explorations shorter than 5 readings?)")
        self.pose_prior_scores_ = {("none" if c is None else c): float(k / total) for c, k in zip(candidates, correct)}
        return candidates[int(np.argmax(correct))]

    def _reference_orientations(self, exps) -> np.ndarray:
        """(M, P, 4) pad orientations (w, x, y, z) of the reference points (NaN where unknown or padding)."""
        ids = np.array([e.object_id for e in exps])
        P = int(self.reference_clouds_.shape[1])
        out = np.full((len(self.classes_), P, 4), np.nan)
        for j, c in enumerate(self.classes_):
            parts = [
                e.orientations if e.orientations is not None else np.full((len(e), 4), np.nan)
                for e, i in zip(exps, ids)
                if i == c
            ]
            q = np.concatenate(parts)
            out[j, : len(q)] = q
        return out

    def _references(self, exps, points, dtype: torch.dtype | None = None):
        """Classes (M,), padded reference clouds (M, P, D) and lengths (M,) from training points.

        ``dtype``: of the clouds (default: the recognizer's).
        """
        device, own = self._torch()
        dtype = own if dtype is None else dtype
        ids = np.array([e.object_id for e in exps])
        classes = np.unique(ids)
        clouds = [torch.cat([p for p, i in zip(points, ids) if i == c]) for c in classes]
        lengths = torch.tensor([len(c) for c in clouds], dtype=torch.int64)
        return classes, pad_sequence(clouds, batch_first=True).to(device=device, dtype=dtype), lengths

    def register(self, test_sets: Sequence[Exploration]) -> ICPResult:
        """Register every test set against every reference model.

        Args:
            test_sets: list of B Exploration, each with m >= 1 readings.

        Returns:
            ICPResult with error (B, M) mean squared distance (mm^2 and label units),
            rotation (B, M, D, D), translation (B, M, D), converged, iterations; for
            ``init="multi"`` the best hypothesis per (test, model) is kept.
        """
        tests = self._check_tests(test_sets, "test_sets")
        return self._register_points(
            self._points(tests, fitting=False), self.reference_clouds_, self.reference_lengths_
        )

    def _icp_problem(self, pts, lengths: torch.Tensor | None = None):
        """(source (B', N, D), lengths (B',), init kwargs, K) of B source clouds; B' = B * K with yaw hypotheses.

        ``pts``: a list of B (n_i, D) clouds, or (with ``lengths`` (B,)) a padded (B, N, D) tensor of them.
        """
        device, dtype = self._torch()
        if lengths is None:
            lengths = torch.tensor([len(p) for p in pts], dtype=torch.int64, device=device)
            pts = pad_sequence(pts, batch_first=True)
        lengths = lengths.to(device)
        source = pts.to(device=device, dtype=dtype)
        if self.init == "identity":
            return source, lengths, {}, 1
        B, N, D = source.shape
        K = int(self.n_hypotheses)
        mask = (torch.arange(N, device=device)[None, :] < lengths[:, None]).to(dtype)
        centroids = (source[..., :3] * mask[..., None]).sum(1) / lengths[:, None].to(dtype)
        R, t = yaw_hypotheses(centroids, K, D)  # (B, K, D, D), (B, K, D)
        init = {"init": (R.reshape(B * K, 1, D, D), t.reshape(B * K, 1, D))}
        return source.repeat_interleave(K, dim=0), lengths.repeat_interleave(K), init, K

    def _icp_settings(self) -> dict:
        return dict(
            transform=self.transform,
            max_iterations=self.max_iterations,
            tolerance=self.tolerance,
            relative_tolerance=self.relative_tolerance,
        )

    def _register_points(self, pts, target, target_lengths, lengths: torch.Tensor | None = None):
        """batched_icp of B source clouds (``pts``, ``lengths`` as :meth:`_icp_problem`) against padded targets
        (M, P, D)."""
        source, lengths, init, K = self._icp_problem(pts, lengths)
        res = batched_icp(source, target, lengths, target_lengths.to(source.device), **init, **self._icp_settings())
        return res if K == 1 else select_best_hypothesis(res, K)[0]

    def _best_models(self, pts, target, target_lengths, lengths: torch.Tensor | None = None) -> torch.Tensor:
        """(B,) index of the best of the M padded targets for each of B (n_i, D) source clouds
        (``pts`` and ``lengths`` as :meth:`_icp_problem`).

        The same winners as ``_register_points(...).error.argmin(1)``, through the exact-argmin fast path
        (:func:`~iclap_torch.registration.argmin.batched_icp_argmin`: losing pairs stop once their label
        lower bound exceeds the best error of their test set).
        """
        if not self.argmin_fast_path:
            return self._register_points(pts, target, target_lengths, lengths).error.argmin(1)
        source, lengths, init, K = self._icp_problem(pts, lengths)
        tlen = target_lengths.to(source.device)
        return batched_icp_argmin(source, target, lengths, tlen, hypotheses=K, **init, **self._icp_settings()).best

    def predict(self, test_sets: Sequence[Exploration]) -> np.ndarray:
        """Predicted object ids, (B,) int64: the reference model with the smallest registration error.

        The same as ``classes_[argmax(decision_function(test_sets))]``, through the exact-argmin fast path
        (:func:`~iclap_torch.registration.argmin.batched_icp_argmin`): pairs stop once they provably cannot
        win. float64 recognizers use the full registration (normalising float64 errors could round two
        of them to a tie that ``argmax`` breaks differently), and so do recognizers with a pose prior
        (the fast path's bound is on the error alone).
        """
        tests = self._check_tests(test_sets, "test_sets")
        _, dtype = self._torch()
        if dtype != torch.float32 or getattr(self, "pose_prior_mm_", None) is not None:
            return super().predict(tests)
        best = self._best_models(self._points(tests, fitting=False), self.reference_clouds_, self.reference_lengths_)
        return self.classes_[best.cpu().numpy()]

    def errors(self, test_sets: Sequence[Exploration]) -> np.ndarray:
        """ICP errors normalised to unit sum of squares per test, (B, n_classes); lower is better.

        With a pose prior (``pose_prior_mm_`` not None) the errors are first penalised by the prior's
        cost per reading (:func:`~iclap_torch.registration.pose_prior.pose_penalized_errors`).
        """
        tests = self._check_tests(test_sets, "test_sets")
        pts, sizes = self._points(tests, fitting=False), [len(e) for e in tests]
        target, tlen = self.reference_clouds_, self.reference_lengths_
        step = self._score_block(len(tests))
        blocks = [
            normalize_errors(
                self._penalized(self._register_points(pts[i : i + step], target, tlen), sizes[i : i + step])
            )
            for i in range(0, len(tests), step)
        ]
        return torch.cat(blocks).numpy()

    def _score_block(self, n_tests: int) -> int:
        """Test sets per registration call of :meth:`errors`: (b, M) results within ``score_block_mb``."""
        M, D = int(self.reference_clouds_.shape[0]), int(self.reference_clouds_.shape[2])
        _, dtype = self._torch()
        itemsize = torch.empty(0, dtype=dtype).element_size()
        K = int(self.n_hypotheses) if self.init == "multi" else 1
        per_test = M * K * ((D * D + D + 1) * itemsize + 8 + 1)  # rotation, translation, error; iterations; converged
        return max(1, min(n_tests, int(self.score_block_mb * 2**20 // per_test)))

    def decision_function(self, test_sets: Sequence[Exploration]) -> np.ndarray:
        """Minus the normalised errors, (B, n_classes): higher is better (scikit-learn convention)."""
        return -self.errors(test_sets)

    def proba_from_registration(self, result: ICPResult, sizes: Sequence[int] | np.ndarray) -> np.ndarray:
        """(B, n_classes) probabilities from a :meth:`register` result (one ICP run gives both).

        Args:
            result: ICPResult of ``register(test_sets)``.
            sizes: (B,) readings per test set.
        """
        err = normalize_errors(self._penalized(result, sizes)).numpy()
        return self.proba_from_scores(-err, sizes)

    def predict_proba(self, test_sets: Sequence[Exploration]) -> np.ndarray:
        """Softmin of the normalised errors with ``temperature_``, (B, n_classes).

        The errors of one test set have unit Euclidean norm, so the temperature
        is in those units: 0.05 means a model whose normalised error is 0.05
        larger is e times less likely. ``temperature="auto"`` fits it on the
        training data (inner leave-one-exploration-out, lowest NLL).
        """
        return super().predict_proba(test_sets)

    # -- persistence ------------------------------------------------------------------
    def _state(self):
        return {
            "reference_clouds": self.reference_clouds_.detach().cpu().numpy(),
            "reference_lengths": self.reference_lengths_.cpu().numpy(),
            "reference_orientations": np.asarray(self.reference_orientations_, dtype=np.float64),
            "pose_prior_mm": np.float64(np.nan if self.pose_prior_mm_ is None else self.pose_prior_mm_),
        }

    def _set_state(self, arrays, meta):
        device, dtype = self._torch()
        self.reference_clouds_ = torch.as_tensor(arrays["reference_clouds"]).to(device=device, dtype=dtype)
        self.reference_lengths_ = torch.as_tensor(arrays["reference_lengths"], dtype=torch.int64)
        if "reference_orientations" in arrays:
            self.reference_orientations_ = np.asarray(arrays["reference_orientations"], dtype=np.float64)
        else:  # files saved before the orientations were kept
            self.reference_orientations_ = np.full(tuple(self.reference_clouds_.shape[:2]) + (4,), np.nan)
        prior = float(arrays["pose_prior_mm"]) if "pose_prior_mm" in arrays else float("nan")
        self.pose_prior_mm_ = None if np.isnan(prior) else prior  # files saved before the prior: none
        self._check_references()  # before the moments, which assume consistent clouds
        self._set_moments()


class ICPRecognizer(_RegistrationRecognizer):
    """Kinesthetic-only baseline (Meier et al. 2011): 3D ICP on contact positions.

    Args:
        transform: ``"se3"`` (rigid, det +1; default), ``"paper"`` (the paper's
            orthogonal R = V U^T without reflection fix) or ``"translation"``.
        init: ``"identity"`` (explorations share the world frame) or ``"multi"``
            (``n_hypotheses`` yaw rotations about the vertical through the test
            centroid; the best per model is kept).
        n_hypotheses: number of yaw hypotheses for ``init="multi"``.
        max_iterations, tolerance, relative_tolerance: ICP stopping rules
            (see :func:`~iclap_torch.registration.batched_icp`).
        temperature: softmin temperature of ``predict_proba`` (normalised error
            units), or ``"auto"``: calibrated on the training data (lowest
            negative log-likelihood in an inner leave-one-exploration-out);
            the value used is ``temperature_``.
        pose_prior_mm: None (the paper: the error alone decides), or the
            standard deviation s in mm of a Gaussian prior on how far the
            fitted transform moves the reference model (its RMS point
            displacement d): a model is scored by ``error + d^2 / (n s^2)``
            for n readings (:mod:`iclap_torch.registration.pose_prior`). It
            assumes what the rig's explorations share: one world frame and an
            object put back near its spot. ``"auto"``: chosen from
            ``pose_prior_grid`` or no prior by an inner leave-one-exploration-
            out rate on the training explorations only (test sets of 5 and
            10 readings, 3 draws; one registration per inner fold serves every
            candidate); the value used is ``pose_prior_mm_`` (None: no prior)
            and the inner rates ``pose_prior_scores_``.
        device, dtype: where and in which precision the registration runs.
    """

    def __init__(
        self,
        transform: str = "se3",
        init: str = "identity",
        n_hypotheses: int = 8,
        max_iterations: int = 50,
        tolerance: float = 1e-9,
        relative_tolerance: float = 1e-6,
        temperature: float | str = 0.05,
        pose_prior_mm: float | str | None = None,
        device: str = "cpu",
        dtype: str = "float32",
    ) -> None:
        self._keep_params(locals())

    def _points(self, explorations, fitting):
        _, dtype = self._torch()
        return [torch.as_tensor(e.positions, dtype=dtype) for e in explorations]

    def _check_state(self) -> None:
        super()._check_state()
        D, pdim = int(self.reference_clouds_.shape[2]), getattr(self, "position_dim_", None) or 3
        if D != pdim:
            raise ValueError(f"reference_clouds: {D}-D points, an ICPRecognizer registers the {pdim}-D positions")


class ICLAPRecognizer(TactileWordsMixin, _RegistrationRecognizer):
    """Iterative Closest Labeled Point (Luo et al. 2016): 4D ICP on (x, y, z, w).

    Each reading becomes the point (x, y, z, w) with its pad position in mm and
    ``w = label_scale * (label + 1)``, the word label of its descriptor in a
    k-means dictionary fitted on the training readings only (the paper's
    labels run 1..k).

    Args:
        descriptor: descriptor name (``"tactile_sift"``, ``"zernike"``, ``"hu"``,
            ``"raw"``, or a registered one) or a Descriptor instance.
        descriptor_params: keyword arguments of the descriptor (with a name);
            parameters left out follow the descriptor's sensor rule (derived
            from the frame shape, see each descriptor). ``"auto"`` (or a dict
            with ``"auto"`` values): chosen among the descriptor's
            ``auto_candidates(rows, cols)`` by an inner leave-one-exploration-
            out on the training explorations only (tactile-only BoW rate of
            1, 3, 5 touches); the value used is ``descriptor_params_``, the
            inner rates ``descriptor_scores_``.
        k: dictionary size.
        label_scale: mm per label step on the fourth axis (weights touch
            appearance against position), or ``"auto"``: chosen from
            ``label_scale_grid`` by an inner leave-one-exploration-out on the
            training explorations only (test sets of ``label_scale_touches``
            readings, ``label_scale_draws`` draws per exploration and m; the
            codebook of the whole training set is reused). The value used is
            ``label_scale_`` and the inner rates ``label_scale_scores_``.
        label_scale_grid, label_scale_touches, label_scale_draws: the search
            of ``label_scale="auto"``.
        soft_labels: None for the paper's hard labels, or a temperature: the
            label becomes the expectation of the word's label coordinates
            under ``Codebook.soft_assign(features, soft_labels)``.
        labels: the label geometry (:class:`~iclap_torch.codebook_labels.LabelMap`),
            fitted on the training codebook's centres only: ``"index"`` (the
            paper's word + 1, default), ``"ordered"`` (words renumbered 1..k
            along a 1-D ordering of their centres, ``label_ordering``
            ``"spectral"`` or ``"pc"``) or ``"pca"`` (``label_dim``-D PCA of
            the centres: (3 + label_dim)-D clouds, scaled to the RMS spread
            of 1..k). The fitted map is ``label_map_``.
        label_dim, label_ordering: see ``labels``.
        n_init, standardize, seed: codebook settings (k-means restarts,
            per-dimension standardisation, random seed).
        full_scale: sensor full scale in counts (descriptor normalisation);
            None (default): the full scale of the training explorations' sensor
            (``Exploration.sensor``, set by ``load_dataset`` and the
            simulator), 4095 only when they carry none. Fitted value:
            ``full_scale_``. Prediction refuses test sets whose frame shape,
            full scale or position dimensionality differ from the training
            data's (``frame_shape_``, ``full_scale_``, ``position_dim_``).
        transform, init, n_hypotheses, max_iterations, tolerance,
        relative_tolerance, temperature, pose_prior_mm, device, dtype: as for
        :class:`ICPRecognizer` (the pose prior is searched after ``label_scale``,
        on the clouds of the chosen scale).
    """

    def __init__(
        self,
        descriptor: str | Descriptor = "zernike",
        descriptor_params: dict | None = None,
        k: int = 50,
        label_scale: float | str = 1.0,
        label_scale_grid: tuple = (0.05, 0.1, 0.2, 0.5, 1.0, 2.0),
        label_scale_touches: tuple = (5, 10),
        label_scale_draws: int = 3,
        soft_labels: float | None = None,
        labels: str = "index",
        label_dim: int = 2,
        label_ordering: str = "spectral",
        transform: str = "se3",
        init: str = "identity",
        n_hypotheses: int = 8,
        max_iterations: int = 50,
        tolerance: float = 1e-9,
        relative_tolerance: float = 1e-6,
        temperature: float | str = 0.05,
        pose_prior_mm: float | str | None = None,
        n_init: int = 4,
        standardize: bool = True,
        seed: int = 0,
        full_scale: int | None = None,
        device: str = "cpu",
        dtype: str = "float32",
    ) -> None:
        self._keep_params(locals())

    def _check_params(self) -> None:
        """ValueError naming the first invalid parameter (descriptor, k, label_scale, ..., then as ICP)."""
        self._check_words_params()
        check_positive("label_scale", self.label_scale, "a finite number > 0 of mm per label step", auto=True)
        grid = self.label_scale_grid
        if (
            isinstance(grid, (str, bytes))
            or not isinstance(grid, (tuple, list, np.ndarray))
            or len(grid) == 0
            or not all(
                not isinstance(g, (bool, np.bool_))
                and isinstance(g, (int, float, np.integer, np.floating))
                and np.isfinite(g)
                and g > 0
                for g in grid
            )
        ):
            raise ValueError(f"label_scale_grid: expected a non-empty sequence of finite numbers > 0, got {grid!r}")
        check_counts("label_scale_touches", self.label_scale_touches)
        check_integer("label_scale_draws", self.label_scale_draws, 1)
        if self.soft_labels is not None:
            check_positive("soft_labels", self.soft_labels, "None or a finite temperature > 0")
        super()._check_params()

    def _check_state(self) -> None:
        super()._check_state()
        D, pdim = int(self.reference_clouds_.shape[2]), getattr(self, "position_dim_", None) or 3
        if D <= pdim:
            raise ValueError(f"reference_clouds: {D}-D points, an iCLAP cloud has {pdim}-D positions plus labels")
        check_positive("label_scale", getattr(self, "label_scale_", None), "a finite number > 0 (label_scale_)")

    def _label_values(self, explorations, fitting: bool) -> torch.Tensor:
        """(sum T_i, e) unscaled label coordinates of every reading (their expectation for soft labels)."""
        if fitting:
            words = self._fit_words(explorations)
            self.label_map_ = LabelMap(self.labels, self.label_dim, self.label_ordering).fit(self.codebook_)
        if self.soft_labels is not None:
            if not float(self.soft_labels) > 0:
                raise ValueError(f"soft_labels: temperature must be > 0, got {self.soft_labels}")
            feats = self._features(explorations)
            p = self.codebook_.soft_assign(feats, temperature=float(self.soft_labels))
            w = self.label_map_.expectation(p.to(torch.float64))
        else:
            w = self.label_map_(words if fitting else self._words(explorations))
        return w.to(torch.float64)

    @staticmethod
    def _stack(explorations, w: torch.Tensor, dtype) -> list[torch.Tensor]:
        """Per exploration (T_i, 3 + e) points: positions (mm) and the (N,) or (N, e) label coordinates."""
        w2 = (w[:, None] if w.ndim == 1 else w).to(torch.float64)
        if not explorations:
            return []
        # one concatenation and one conversion for all readings (thousands of small test sets), then views
        pos = torch.as_tensor(np.concatenate([np.asarray(e.positions, dtype=np.float64) for e in explorations]))
        return list(torch.cat([pos, w2], dim=1).to(dtype).split([len(e) for e in explorations]))

    def _points(self, explorations, fitting):
        _, dtype = self._torch()
        w = self._label_values(explorations, fitting)
        if fitting:
            with stage("label_scale auto" if self.label_scale == "auto" else "label_scale"):
                self.label_scale_ = self._resolve_label_scale(explorations, w)
        return self._stack(explorations, w * self.label_scale_, dtype)

    def _resolve_label_scale(self, exps, w: torch.Tensor) -> float:
        if not isinstance(self.label_scale, str):
            value = float(self.label_scale)
            if not value > 0:
                raise ValueError(f"label_scale: must be > 0 (mm per label step) or 'auto', got {self.label_scale!r}")
            return value
        if self.label_scale != "auto":
            raise ValueError(f"label_scale: expected a positive number or 'auto', got {self.label_scale!r}")
        grid = [float(g) for g in self.label_scale_grid]
        if not grid or not all(g > 0 for g in grid):
            raise ValueError(f"label_scale_grid: expected positive numbers, got {self.label_scale_grid!r}")
        _, dtype = self._torch()
        rng = np.random.default_rng(self.seed)
        points = self._stack(exps, w, torch.float64)  # per exploration, unscaled label column
        correct, total = np.zeros(len(grid)), 0
        inner = _inner_test_sets(exps, self.label_scale_touches, self.label_scale_draws, rng, "label_scale: 'auto'")
        for fold, sets, truth in inner:
            # padded once in float64, scaled per candidate, then rounded: the same values as scaling each cloud
            classes, target64, tlen = self._references(
                [exps[i] for i in fold.train], [points[i] for i in fold.train], dtype=torch.float64
            )
            src_pts = [points[i][idx] for i, idx in sets]
            slen = torch.tensor([len(p) for p in src_pts], dtype=torch.int64)
            source64 = pad_sequence(src_pts, batch_first=True)
            for g, scale in enumerate(grid):
                weight = torch.ones(points[0].shape[1], dtype=torch.float64)
                weight[3:] = scale
                target = (target64 * weight).to(dtype)
                best = self._best_models((source64 * weight).to(dtype), target, tlen, slen)  # = full argmin
                correct[g] += np.sum(classes[best.cpu().numpy()] == truth)
            total += len(sets)
        if total == 0:
            raise ValueError(
                "label_scale: 'auto' found no inner test sets (explorations shorter than label_scale_touches?)"
            )
        self.label_scale_scores_ = {g: float(c / total) for g, c in zip(grid, correct)}
        return grid[int(np.argmax(correct))]

    def _state(self):
        state = {**super()._state(), **self._codebook_state(), "label_scale": np.float64(self.label_scale_)}
        if hasattr(self, "label_map_"):  # subclasses with their own label source have none
            state["label_map_json"] = np.frombuffer(json.dumps(self.label_map_.state_dict()).encode(), dtype=np.uint8)
        return state

    def _set_state(self, arrays, meta):
        super()._set_state(arrays, meta)
        self.label_scale_ = float(arrays["label_scale"])
        self._restore_words(arrays)
        if "label_map_json" in arrays:
            self.label_map_ = LabelMap.from_state_dict(json.loads(arrays["label_map_json"].tobytes().decode()))
        else:  # files written before label geometries: the paper's index labels
            self.label_map_ = LabelMap("index").fit(self.codebook_)
