"""Audit fixes: bad inputs to features, folds, contact segmentation, the simulator, the training labels and the
BoW distances raise errors that name the argument; the valid paths return what they always did."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from iclap_torch.data import Exploration, contact_load, segment_contacts
from iclap_torch.data.folds import (
    draw_rng,
    draw_test_sets,
    exploration_digest,
    exploration_indices,
    fold_split,
    inner_draws,
    inner_folds,
)
from iclap_torch.data.geometry import quaternion_to_matrix
from iclap_torch.features import TactileSIFT, describe, get_descriptor, preprocess, upsampled_shape
from iclap_torch.features.sift import MIN_PATCH_PX, tactile_sift_reference
from iclap_torch.recognizers import histogram_distance
from iclap_torch.sim import make_object, simulate_exploration
from iclap_torch.sim.sensor_model import matrix_to_quaternion, pad_frames_from_normals
from iclap_torch.training import label_coordinates

NAN = float("nan")


def _frames(n=4, rows=14, cols=6, seed=0):
    return np.random.default_rng(seed).integers(0, 4000, (n, rows, cols)).astype(np.uint16)


def _exps():
    rng = np.random.default_rng(1)
    return [Exploration(o, i, _frames(5, seed=10 * o + i), rng.normal(size=(5, 3))) for o in (1, 2) for i in (0, 1, 2)]


# ----------------------------------------------------------------------------- features
@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        (dict(layout=5), "^layout"),
        (dict(layout="ab"), "^layout"),
        (dict(layout=(1, 2, 3)), "^layout"),
        (dict(layout=(1.5, 1)), "^layout"),
        (dict(overlap="x"), "^overlap"),
        (dict(overlap=None), "^overlap"),
        (dict(overlap=True), "^overlap"),
        (dict(clip="x"), "^clip"),
        (dict(clip=None), "^clip"),
        (dict(window_sigma="x"), "^window_sigma"),
        (dict(window_sigma=None), "^window_sigma"),
        (dict(upsample="x"), "^upsample"),
        (dict(upsample=True), "^upsample"),
    ],
)
def test_sift_constructor_names_the_bad_argument(kwargs, match):
    with pytest.raises(ValueError, match=match):
        TactileSIFT(**kwargs)


@pytest.mark.parametrize(
    ("kwargs", "match"), [(dict(layout=(100, 100)), "^layout"), (dict(n_patches=200), "^n_patches")]
)
def test_sift_refuses_sub_pixel_patches(kwargs, match):
    d = TactileSIFT(**kwargs)  # the image size is only known when frames arrive
    with pytest.raises(ValueError, match=match + r".*at least 2 px"):
        d(_frames())
    with pytest.raises(ValueError, match=match):
        d(_frames(0))  # also without frames
    with pytest.raises(ValueError, match=match):
        TactileSIFT(rotate_to_dominant=True, **kwargs)(_frames())  # the autograd / rotation path too


def test_sift_patch_bound_is_the_documented_one():
    # 56 px split into n patches with overlap 0.5: S = 56 / (n - (n - 1) / 2) = 112 / (n + 1) >= 2 up to n = 55
    assert MIN_PATCH_PX == 2.0
    assert TactileSIFT(layout=(55, 1))(_frames(2)).shape == (2, 55 * 8)
    with pytest.raises(ValueError, match="^layout"):
        TactileSIFT(layout=(56, 1))(_frames(2))
    # one patch along an axis is the whole axis: no bound (a 1-row pad at upsample 1)
    assert TactileSIFT(upsample=1)(_frames(2, rows=1, cols=4)).shape == (2, 3 * 8)


def test_sift_valid_path_is_unchanged():
    frames, base = _frames(6), _frames(1, seed=5)[0] // 10
    for kw in (dict(), dict(layout=(2, 2), overlap=0.25, clip=0.3), dict(n_patches=4, upsample=1)):
        d = TactileSIFT(dtype=torch.float64, **kw)
        img = d.preprocess(frames, base).to(torch.float64).numpy()
        ref = np.stack([tactile_sift_reference(im, **d.params(*im.shape)) for im in img])
        np.testing.assert_allclose(d(frames, base).numpy(), ref, atol=1e-5)
    assert TactileSIFT(layout=[3, np.int64(1)]).layout == (3, 1)  # numpy integers are integers


def test_describe_names_what_is_no_exploration():
    with pytest.raises(TypeError, match=r"^explorations\[0\]: expected an Exploration, got ndarray"):
        describe("raw", [_frames()])
    for bad in (None, _frames(), 3, _exps()[0]):
        with pytest.raises(TypeError, match="^explorations: expected a sequence of Exploration"):
            describe("raw", bad)
    exps = _exps()
    np.testing.assert_array_equal(
        describe("raw", exps).numpy(), get_descriptor("raw")(np.concatenate([e.frames for e in exps])).numpy()
    )


@pytest.mark.parametrize(
    ("args", "exc", "match"),
    [
        ((-14, 6, 2), ValueError, "^rows"),
        ((0, 6, 2), ValueError, "^rows"),
        (("a", 6, 2), TypeError, "^rows"),
        ((2.5, 6, 2), ValueError, "^rows"),
        ((14, -6, 2), ValueError, "^cols"),
        ((14, None, 2), TypeError, "^cols"),
        ((14, 6, 0), ValueError, "^upsample"),
        ((14, 6, "a"), ValueError, "^upsample"),
        ((14, 6, True), ValueError, "^upsample"),
        ((14, 6, NAN), ValueError, "^upsample"),
    ],
)
def test_upsampled_shape_names_the_bad_argument(args, exc, match):
    with pytest.raises(exc, match=match):
        upsampled_shape(*args)


def test_upsampled_shape_known_answers():
    assert upsampled_shape(14, 6, 4) == (56, 24)
    assert upsampled_shape(14, 6, 2.5) == (35, 15)
    assert upsampled_shape(np.int64(3), 1.0, 0.1) == (1, 1)  # integral float and numpy int, at least 1 px


def test_preprocess_refuses_a_bool_full_scale_and_empty_frames():
    with pytest.raises(ValueError, match="^full_scale"):
        preprocess(_frames(), full_scale=True)
    for shape in ((2, 0, 6), (2, 14, 0)):
        with pytest.raises(ValueError, match="^frames: expected at least 1 row and 1 column"):
            preprocess(np.zeros(shape))
        for name in ("tactile_sift", "zernike", "hu", "raw"):
            with pytest.raises(ValueError, match="^frames"):
                get_descriptor(name)(np.zeros(shape))
    f = _frames(2)
    np.testing.assert_array_equal(preprocess(f, full_scale=4095.0).numpy(), (f / np.float32(4095)).astype(np.float32))


# ----------------------------------------------------------------------------- folds
@pytest.mark.parametrize(("fold", "exc"), [("a", TypeError), (None, TypeError), (0.9, ValueError), (True, TypeError)])
def test_fold_split_refuses_a_fold_that_is_no_integer(fold, exc):
    with pytest.raises(exc, match="^fold"):
        fold_split(_exps(), fold)


def test_fold_split_known_answer_and_bad_explorations():
    train, test = fold_split(_exps(), 1.0)
    assert [(e.object_id, e.index) for e in test] == [(1, 1), (2, 1)]
    assert [(e.object_id, e.index) for e in train] == [(1, 0), (1, 2), (2, 0), (2, 2)]
    with pytest.raises(TypeError, match=r"^explorations\[1\]"):
        fold_split([_exps()[0], 5], 0)
    with pytest.raises(TypeError, match="^indices"):
        list(inner_folds(_exps(), indices=["a"]))


@pytest.mark.parametrize(
    ("kwargs", "exc", "match"),
    [
        (dict(draws=-5), ValueError, "^draws"),
        (dict(draws=2.5), ValueError, "^draws"),
        (dict(positions=[10]), ValueError, "^positions"),
        (dict(positions=[-1]), ValueError, "^positions"),
        (dict(positions=[0.5]), ValueError, "^positions"),
        (dict(touches=[0]), ValueError, "^touches"),
        (dict(touches=[2.5]), ValueError, "^touches"),
        (dict(touches=["x"]), TypeError, "^touches"),
        (dict(rng=None), TypeError, "^rng"),
        (dict(rng=42), TypeError, "^rng"),
    ],
)
def test_inner_draws_names_the_bad_argument(kwargs, exc, match):
    args = dict(positions=[0], touches=[1], draws=2, rng=np.random.default_rng(0)) | kwargs
    with pytest.raises(exc, match=match):
        inner_draws(_exps(), **args)


def test_inner_draws_known_answer():
    got = inner_draws(_exps(), [0, 3], iter([1, 2]), 3, np.random.default_rng(5))  # touches read once
    assert [(p, x.tolist()) for p, x in got] == [
        (0, [3]),
        (0, [4]),
        (0, [0]),
        (0, [3, 2]),
        (0, [2, 1]),
        (0, [1, 0]),
        (3, [2]),
        (3, [2]),
        (3, [0]),
        (3, [4, 0]),
        (3, [4, 0]),
        (3, [3, 2]),
    ]
    assert inner_draws(_exps(), [0], [1], 0, np.random.default_rng(0)) == []


@pytest.mark.parametrize(
    ("args", "exc", "match"),
    [
        ((10, 2, 3, None), TypeError, "^rng"),
        ((10, 2, 3, 42), TypeError, "^rng"),
        ((10.9, 2, 3, "rng"), ValueError, "^num_readings"),
        ((10, 2.7, 3, "rng"), ValueError, "^m"),
        ((10, 2, 1.5, "rng"), ValueError, "^repeats"),
        (("a", 2, 3, "rng"), TypeError, "^num_readings"),
    ],
)
def test_draw_test_sets_names_the_bad_argument(args, exc, match):
    args = tuple(np.random.default_rng(0) if a == "rng" else a for a in args)
    with pytest.raises(exc, match=match):
        draw_test_sets(*args)


def test_draw_test_sets_and_draw_rng_known_answers():
    got = [x.tolist() for x in draw_test_sets(10, 3, 4, np.random.default_rng(1))]
    assert got == [[3, 4, 7], [1, 7, 9], [2, 3, 6], [3, 5, 9]]
    got = [x.tolist() for x in draw_test_sets(10.0, 3, 4, np.random.default_rng(1), "consecutive")]
    assert got == [[3, 4, 5], [4, 5, 6], [6, 7, 8], [7, 8, 9]]
    assert draw_rng(3, -1, 7, 5).integers(0, 1000, 5).tolist() == [318, 326, 36, 300, 134]  # negative fold: mod 2^32


@pytest.mark.parametrize(
    ("args", "exc", "match"),
    [
        ((-1, 0, 1, 2), ValueError, "^seed"),
        ((1.5, 0, 1, 2), ValueError, "^seed"),
        ((0, 0, 1, -2), ValueError, "^m"),
        ((0, 0, 1, 0), ValueError, "^m"),
        ((0, "a", 1, 2), TypeError, "^fold"),
        ((0, 0, 1.5, 2), ValueError, "^object_id"),
    ],
)
def test_draw_rng_names_the_bad_argument(args, exc, match):
    with pytest.raises(exc, match=match):
        draw_rng(*args)


def test_digest_and_indices_refuse_what_is_no_exploration():
    with pytest.raises(TypeError, match="^exploration: expected an Exploration"):
        exploration_digest(5)
    with pytest.raises(TypeError, match=r"^explorations\[0\]"):
        exploration_indices([5])
    with pytest.raises(TypeError, match="^explorations"):
        exploration_indices(None)
    assert exploration_indices(_exps()) == [0, 1, 2]
    assert len(exploration_digest(_exps()[0])) == 40


# ----------------------------------------------------------------------------- contact segmentation
def _stream():
    f = np.zeros((6, 14, 6))
    f[1, 2, 2], f[2, 2, 2], f[2, 3, 3], f[4, 5, 5] = 100, 120, 80, 60
    return f


@pytest.mark.parametrize(
    ("kwargs", "exc", "match"),
    [
        (dict(baseline=np.zeros(6)), ValueError, "^baseline"),
        (dict(baseline=np.zeros((1, 14, 6))), ValueError, "^baseline"),
        (dict(baseline=np.full((14, 6), NAN)), ValueError, "^baseline"),
        (dict(threshold=NAN), ValueError, "^threshold"),
        (dict(threshold=math.inf), ValueError, "^threshold"),
        (dict(threshold="x"), TypeError, "^threshold"),
        (dict(threshold=None), TypeError, "^threshold"),
        (dict(min_taxels=1.5), ValueError, "^min_taxels"),
        (dict(min_taxels="x"), TypeError, "^min_taxels"),
    ],
)
def test_segment_contacts_names_the_bad_argument(kwargs, exc, match):
    with pytest.raises(exc, match=match):
        segment_contacts(_stream(), **kwargs)


def test_segment_contacts_and_contact_load_refuse_nan_frames():
    f = _stream()
    f[0, 0, 0] = NAN
    with pytest.raises(ValueError, match="^frames: contains NaN"):
        segment_contacts(f)
    with pytest.raises(ValueError, match="^frames: contains NaN"):
        contact_load(f)
    with pytest.raises(ValueError, match="^baseline"):
        contact_load(_stream(), np.full((14, 6), NAN))
    with pytest.raises(ValueError, match="^frames"):
        contact_load(np.array([[["a"]]]))


def test_segment_contacts_known_answers():
    f = _stream()
    assert segment_contacts(f).tolist() == [2, 4]
    assert segment_contacts(f, mode="all").tolist() == [1, 2, 4]
    assert segment_contacts(f.astype(np.uint16), np.full((14, 6), 10), threshold=75).tolist() == [2]
    assert segment_contacts(f, threshold=70, min_taxels=2, mode="all").tolist() == [2]
    np.testing.assert_array_equal(contact_load(f, np.full((14, 6), 10.0)), [0, 90, 180, 0, 50, 0])


# ----------------------------------------------------------------------------- simulator
@pytest.fixture(scope="module")
def plug():
    return make_object("plug")


@pytest.mark.parametrize(
    ("kwargs", "exc", "match"),
    [
        (dict(pose_jitter_mm=NAN), ValueError, "^pose_jitter_mm"),
        (dict(pose_jitter_mm="x"), TypeError, "^pose_jitter_mm"),
        (dict(pose_jitter_deg=NAN), ValueError, "^pose_jitter_deg"),
        (dict(area_cm2=0, num_readings=None), ValueError, "^area_cm2"),
        (dict(area_cm2=-5, num_readings=None), ValueError, "^area_cm2"),
        (dict(area_cm2=NAN, num_readings=None), ValueError, "^area_cm2"),
        (dict(num_readings=2.5), ValueError, "^num_readings"),
        (dict(num_readings=True), TypeError, "^num_readings"),
        (dict(idle=np.zeros(6)), ValueError, "^idle"),
        (dict(idle=np.zeros((6, 14))), ValueError, "^idle"),
        (dict(idle=np.full((14, 6), NAN)), ValueError, "^idle"),
        (dict(idle=np.full((14, 6), -1.0)), ValueError, "^idle"),
        (dict(object_id=1.5), ValueError, "^object_id"),
        (dict(index=-1), ValueError, "^index"),
    ],
)
def test_simulate_exploration_names_the_bad_argument(plug, kwargs, exc, match):
    args = dict(object_id=1, index=0, num_readings=3) | kwargs
    with pytest.raises(exc, match=match):
        simulate_exploration(plug, **args)


def test_simulate_exploration_refuses_an_object_name(plug):
    with pytest.raises(
        ValueError, match=r"^obj: expected a SimObject, got str \(build it with make_object\('plug'\)\)"
    ):
        simulate_exploration("plug", 1, 0, num_readings=3)
    a = simulate_exploration(plug, 3, 1, seed=2, num_readings=3)
    b = simulate_exploration(plug, 3.0, 1, seed=2, num_readings=3.0, idle=None)  # integral floats still work
    np.testing.assert_array_equal(a.frames, b.frames)
    assert len(a) == 3 and a.object_id == 3


def test_make_object_names_the_bad_argument():
    for bad in (None, 5):
        with pytest.raises(TypeError, match="^name"):
            make_object(bad)
    with pytest.raises(TypeError, match="^detail"):
        make_object("plug", detail="x")
    with pytest.raises(ValueError, match="^name: unknown"):
        make_object("nothing")
    assert make_object("Marker_Pen").name == "marker pen"


@pytest.mark.parametrize(
    "R", [np.eye(4)[None], np.eye(3), 2 * np.eye(3)[None], -np.eye(3)[None], np.full((1, 3, 3), NAN)]
)
def test_matrix_to_quaternion_refuses_what_is_no_rotation(R):
    with pytest.raises(ValueError, match="^R"):
        matrix_to_quaternion(R)


def test_quaternion_helpers_known_answers_and_zero_quaternions():
    c, s = math.cos(0.3), math.sin(0.3)
    Rz = np.array([[[c, -s, 0], [s, c, 0], [0, 0, 1.0]]])
    np.testing.assert_allclose(matrix_to_quaternion(Rz), [[math.cos(0.15), 0, 0, math.sin(0.15)]], atol=1e-15)
    np.testing.assert_allclose(quaternion_to_matrix(np.array([[2 * math.cos(0.15), 0, 0, 2 * math.sin(0.15)]])), Rz)
    assert matrix_to_quaternion(np.zeros((0, 3, 3))).shape == (0, 4)
    for q in (np.zeros((1, 4)), np.array([[1.0, NAN, 0, 0]]), np.array([[1, 0, 0, 0], [0, 0, 0, 0.0]])):
        with pytest.raises(ValueError, match="^q: quaternion"):
            quaternion_to_matrix(q)


@pytest.mark.parametrize(
    ("normals", "angles", "match"),
    [
        (np.zeros((1, 3)), np.zeros(1), "^normals"),
        (np.full((1, 3), NAN), np.zeros(1), "^normals"),
        (np.ones(3), np.zeros(1), "^normals"),
        (np.ones((2, 3)), np.zeros(3), "^angles"),
        (np.ones((2, 3)), 0.0, "^angles"),
        (np.ones((1, 3)), np.array([NAN]), "^angles"),
    ],
)
def test_pad_frames_from_normals_names_the_bad_argument(normals, angles, match):
    with pytest.raises(ValueError, match=match):
        pad_frames_from_normals(normals, angles)


def test_pad_frames_from_normals_known_answer():
    R = pad_frames_from_normals(np.array([[0, 0, 1.0], [1.0, 0, 0]]), np.array([0.0, math.pi / 2]))
    np.testing.assert_allclose(R[0], [[-1, 0, 0], [0, 1, 0], [0, 0, -1]], atol=1e-15)  # top face: y along world y
    np.testing.assert_allclose(R[1][:, 2], [-1, 0, 0], atol=1e-15)  # pad z = -normal
    np.testing.assert_allclose(R[1][:, 0], [0, 1, 0], atol=1e-15)  # rotated by 90 deg: x along the tangent


# ----------------------------------------------------------------------------- training labels
@pytest.mark.parametrize(
    ("args", "exc", "match"),
    [
        ((torch.tensor([[0.5, 0.9]]),), ValueError, "^probabilities: rows must sum to 1"),
        ((torch.tensor([[NAN, 1.0]]),), ValueError, "^probabilities: contains NaN"),
        ((torch.tensor([[-0.5, 1.5]]),), ValueError, "^probabilities: must be >= 0"),
        (([[0.5, 0.5]],), TypeError, "^probabilities"),
        ((torch.ones(2, 0),), ValueError, "^probabilities"),
        ((torch.tensor([[0.5, 0.5]]), NAN), ValueError, "^label_scale"),
        ((torch.tensor([[0.5, 0.5]]), -1.0), ValueError, "^label_scale"),
        ((torch.tensor([[0.5, 0.5]]), "x"), TypeError, "^label_scale"),
        ((torch.tensor([[0.5, 0.5]]), True), TypeError, "^label_scale"),
        ((torch.tensor([[0.5, 0.5]]), 1.0, [[1.0], [2.0]]), TypeError, "^word_embedding"),
        ((torch.tensor([[0.5, 0.5]]), 1.0, torch.tensor([[NAN], [2.0]])), ValueError, "^word_embedding"),
    ],
)
def test_label_coordinates_names_the_bad_argument(args, exc, match):
    with pytest.raises(exc, match=match):
        label_coordinates(*args)


def test_label_coordinates_known_answers():
    p = torch.tensor([[1.0, 0, 0], [0, 0, 1.0], [0.25, 0.25, 0.5]])
    assert torch.equal(label_coordinates(p, 2.0), torch.tensor([[2.0], [6.0], [4.5]]))
    assert torch.equal(label_coordinates(p, 0.0), torch.zeros(3, 1))
    assert torch.equal(label_coordinates(torch.tensor([[0, 1]]), 1.5), torch.tensor([[3.0]]))  # one-hot integers
    table = torch.tensor([[1.0, 0.0], [0.0, 1.0], [2.0, 2.0]])
    assert torch.equal(label_coordinates(p, 1.0, table), torch.tensor([[1.0, 0.0], [2.0, 2.0], [1.25, 1.25]]))


# ----------------------------------------------------------------------------- BoW distances
@pytest.mark.parametrize(
    ("a", "b", "exc", "match"),
    [
        (torch.rand(3, 4), torch.rand(2, 5), ValueError, "^b: histograms of k = 5"),
        (torch.rand(4), torch.rand(2, 4), ValueError, r"^a: expected shape \(B, k\)"),
        (torch.rand(2, 4), torch.rand(2, 4, 1), ValueError, r"^b: expected shape \(M, k\)"),
        ([[0.5, 0.5]], torch.rand(2, 2), TypeError, "^a"),
        (torch.rand(2, 2), 3, TypeError, "^b"),
        (-torch.rand(2, 2) - 0.1, torch.rand(2, 2), ValueError, "^a: histograms must be >= 0"),
        (torch.rand(2, 2), torch.tensor([[NAN, 1.0]]), ValueError, "^b: contains NaN"),
        (torch.ones(2, 2, dtype=torch.long), torch.ones(2, 2), TypeError, "^a: expected a floating"),
        (torch.rand(2, 2), torch.rand(2, 2, dtype=torch.float64), TypeError, "^b: dtype"),
    ],
)
@pytest.mark.parametrize("distance", ["l2", "chi2", "intersection"])
def test_histogram_distance_names_the_bad_argument(a, b, exc, match, distance):
    with pytest.raises(exc, match=match):
        histogram_distance(a, b, distance)


def test_histogram_distance_known_answers():
    a = torch.tensor([[0.5, 0.5, 0.0], [0.0, 0.0, 1.0]], dtype=torch.float64)
    b = torch.tensor([[0.5, 0.5, 0.0], [0.25, 0.25, 0.5]], dtype=torch.float64)
    np.testing.assert_allclose(
        histogram_distance(a, b).numpy(), [[0, math.sqrt(0.375)], [math.sqrt(1.5), math.sqrt(0.375)]]
    )
    np.testing.assert_allclose(histogram_distance(a, b, "chi2").numpy(), [[0, 1 / 6 + 0.5], [2, 0.5 + 1 / 6]])
    np.testing.assert_allclose(histogram_distance(a, b, "intersection").numpy(), [[0, 0.5], [1, 0.5]])
    assert histogram_distance(torch.zeros(0, 3), torch.rand(2, 3)).shape == (0, 2)
    with pytest.raises(ValueError, match="^distance"):
        histogram_distance(a, b, "cosine")
