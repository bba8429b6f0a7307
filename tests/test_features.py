"""Tactile descriptors: equality with OpenCV / mahotas / a naive Tactile-SIFT,
invariances, shapes, dtypes, empty frames and bad input."""

from __future__ import annotations

import warnings

import cv2
import mahotas
import numpy as np
import pytest
import torch

from iclap_torch.data import Exploration
from iclap_torch.features import (
    DESCRIPTORS,
    Descriptor,
    HuMoments,
    RawMoments,
    TactileSIFT,
    ZernikeMoments,
    describe,
    get_descriptor,
    preprocess,
    register_descriptor,
)
from iclap_torch.features.sift import tactile_sift, tactile_sift_reference

NAMES = ["tactile_sift", "zernike", "hu", "raw"]


# ---------------------------------------------------------------- fixtures
def blobs(n: int, seed: int = 0, rows: int = 14, cols: int = 6, margin: float = 3.0, scale: float = 1.0) -> np.ndarray:
    """(n, rows, cols) counts: one rotated elliptic Gaussian contact per frame,
    centred at least ``margin`` taxels from the border, plus an idle offset."""
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[:rows, :cols].astype(np.float64)
    out = np.empty((n, rows, cols))
    for i in range(n):
        cy = rng.uniform(margin, rows - 1 - margin)
        cx = rng.uniform(min(margin, (cols - 1) / 2), max(cols - 1 - margin, (cols - 1) / 2))
        a, b = rng.uniform(0.6, 2.5, 2) * scale
        t = rng.uniform(0, np.pi)
        u = (xx - cx) * np.cos(t) + (yy - cy) * np.sin(t)
        v = -(xx - cx) * np.sin(t) + (yy - cy) * np.cos(t)
        out[i] = rng.uniform(800, 3500) * np.exp(-0.5 * ((u / a) ** 2 + (v / b) ** 2))
    return np.round(out).astype(np.uint16)


@pytest.fixture(scope="module")
def random_frames():
    return np.random.default_rng(1).integers(0, 4096, (40, 14, 6)).astype(np.uint16)


@pytest.fixture(scope="module")
def blob_frames():
    return blobs(40, seed=2)


@pytest.fixture(scope="module")
def sim_explorations():
    from iclap_torch.sim import simulate_dataset

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        ds = simulate_dataset(objects="paper20", explorations=1, seed=0, object_ids=[5, 11, 17])
    return ds.explorations


@pytest.fixture(params=["random", "blob", "sim"])
def frames_and_baseline(request, random_frames, blob_frames, sim_explorations):
    if request.param == "random":
        return random_frames, None
    if request.param == "blob":
        return blob_frames, np.full((14, 6), 5, np.uint16)
    e = sim_explorations[0]
    return e.frames, e.baseline


def cv_moments(img: np.ndarray) -> dict:
    return cv2.moments(np.ascontiguousarray(img, dtype=np.float32))


# ---------------------------------------------------------------- preprocess
class TestPreprocess:
    def test_baseline_clip_scale(self):
        f = np.array([[[10, 0], [4095, 100]]], np.uint16)
        b = np.array([[5, 3], [95, 200]], np.uint16)
        out = preprocess(f, b, full_scale=4095)
        np.testing.assert_allclose(out.numpy(), [[[5 / 4095, 0], [4000 / 4095, 0]]], rtol=1e-6)
        assert out.dtype == torch.float32 and out.shape == (1, 2, 2)

    def test_per_frame_baseline_and_torch_input(self):
        f = torch.tensor(np.random.default_rng(0).integers(0, 4096, (3, 14, 6)))
        b = torch.full((3, 14, 6), 7)
        b[1] = 4095
        out = preprocess(f, b, full_scale=1000.0, dtype=torch.float64)
        ref = np.clip(f.numpy() - b.numpy(), 0, None) / 1000.0
        np.testing.assert_allclose(out.numpy(), ref)
        assert float(out[1].max()) == 0.0

    def test_upsample_matches_interpolate_and_clips(self):
        f = blobs(4, seed=3)
        out = preprocess(f, upsample=4)
        assert out.shape == (4, 56, 24)
        ref = torch.nn.functional.interpolate(
            torch.tensor(f, dtype=torch.float32)[:, None] / 4095, size=(56, 24), mode="bicubic", align_corners=False
        )[:, 0].clamp(min=0)
        torch.testing.assert_close(out, ref)
        assert float(out.min()) >= 0.0
        # bicubic does undershoot on a single spike: the clip is needed
        spike = np.zeros((1, 14, 6), np.uint16)
        spike[0, 7, 3] = 4000
        raw = torch.nn.functional.interpolate(
            torch.tensor(spike, dtype=torch.float32)[:, None], scale_factor=4, mode="bicubic"
        )
        assert float(raw.min()) < 0
        assert float(preprocess(spike, upsample=4).min()) == 0.0
        assert preprocess(f, upsample=2.5).shape == (4, 35, 15)
        # the separable-matrix upsampling equals F.interpolate for any factor
        x = torch.tensor(f, dtype=torch.float64)[:, None] / 4095
        for up, mode in ((2, "bilinear"), (2.5, "bicubic"), (3, "bicubic"), (1.5, "nearest")):
            out = preprocess(f, upsample=up, mode=mode, dtype=torch.float64)
            kw = {} if mode == "nearest" else {"align_corners": False}
            ref = torch.nn.functional.interpolate(x, size=out.shape[1:], mode=mode, **kw)[:, 0].clamp(min=0)
            torch.testing.assert_close(out, ref, rtol=0, atol=1e-12)

    @pytest.mark.parametrize(
        "kwargs, match",
        [
            (dict(frames=np.zeros((14, 6))), "frames"),
            (dict(frames=-np.ones((2, 14, 6))), "frames"),
            (dict(frames=np.full((2, 14, 6), np.nan)), "frames"),
            (dict(frames=np.full((2, 14, 6), np.inf)), "frames"),
            (dict(frames=np.zeros((2, 14, 6)), baseline=np.zeros((6, 14))), "baseline"),
            (dict(frames=np.zeros((2, 14, 6)), baseline=np.zeros((3, 14, 6))), "baseline"),
            (dict(frames=np.zeros((2, 14, 6)), baseline=-np.ones((14, 6))), "baseline"),
            (dict(frames=np.zeros((2, 14, 6)), baseline=np.full((14, 6), np.nan)), "baseline"),
            (dict(frames=np.zeros((2, 14, 6)), full_scale=0), "full_scale"),
            (dict(frames=np.zeros((2, 14, 6)), upsample=0), "upsample"),
            (dict(frames=np.zeros((2, 14, 6)), mode="cubic"), "mode"),
        ],
    )
    def test_bad_input(self, kwargs, match):
        with pytest.raises(ValueError, match=match):
            preprocess(**kwargs)


# ---------------------------------------------------------------- references
class TestReferences:
    def test_raw_equals_opencv(self, frames_and_baseline):
        frames, base = frames_and_baseline
        for up in (1, 3):
            d = RawMoments(upsample=up, dtype=torch.float64)
            out = d(frames, base).numpy()
            imgs = d.preprocess(frames, base).numpy()
            ref = np.array([[cv_moments(im)[k] for k in ("m00", "m10", "m01", "m20", "m11", "m02")] for im in imgs])
            np.testing.assert_allclose(out, ref, rtol=1e-5, atol=1e-9)

    def test_hu_equals_opencv(self, frames_and_baseline):
        frames, base = frames_and_baseline
        d = HuMoments(dtype=torch.float64, upsample=2)
        out = d(frames, base).numpy()
        imgs = d.preprocess(frames, base).numpy()
        ref = np.stack([cv2.HuMoments(cv_moments(im)).ravel() for im in imgs])
        # rtol 1e-5; atol 1e-10, far below the invariants' scale (>= 1e-6 here), covers values that
        # are zero up to OpenCV's cancellation (raw -> central moments)
        np.testing.assert_allclose(out, ref, rtol=1e-5, atol=1e-10)
        logd = HuMoments(log_scale=True, dtype=torch.float64, upsample=2)
        lref = -np.sign(ref) * np.log10(np.maximum(np.abs(ref), 1e-30))
        big = np.abs(ref) > 1e-10
        np.testing.assert_allclose(logd(frames, base).numpy()[big], lref[big], rtol=1e-5, atol=1e-5)

    @pytest.mark.parametrize("upsample, radius", [(1, None), (2, None), (2, 6.5), (3, 30.0)])
    def test_zernike_equals_mahotas(self, frames_and_baseline, upsample, radius):
        frames, base = frames_and_baseline
        d = ZernikeMoments(degree=8, radius=radius, upsample=upsample, dtype=torch.float64)
        out = d(frames, base).numpy()
        assert out.shape == (len(frames), 25)
        imgs = d.preprocess(frames, base).numpy()
        ref = []
        for im in imgs:
            m = cv2.moments(im)
            cm = (m["m01"] / m["m00"], m["m10"] / m["m00"])  # (row, col) as mahotas
            ref.append(mahotas.features.zernike_moments(im, d.radius_for(*im.shape), 8, cm=cm))
        # atol: |Z_11| is 0 by construction (centred on the centroid), ~1e-16 noise
        np.testing.assert_allclose(out, np.array(ref), rtol=1e-4, atol=1e-9)

    def test_zernike_other_degree(self, blob_frames):
        d = ZernikeMoments(degree=5, upsample=1, dtype=torch.float64)
        out = d(blob_frames).numpy()
        assert out.shape == (len(blob_frames), 12) and d.dim == 12
        im = d.preprocess(blob_frames[:1]).numpy()[0]
        np.testing.assert_allclose(out[0], mahotas.features.zernike_moments(im, 7.0, 5), rtol=1e-4, atol=1e-9)

    @pytest.mark.parametrize(
        "kwargs",
        [dict(), dict(rotate_to_dominant=True), dict(bins=6, layout=(2, 2), overlap=0.25, window_sigma=0.8, clip=0.3)],
    )
    def test_sift_equals_naive(self, frames_and_baseline, kwargs):
        frames, base = frames_and_baseline
        d = TactileSIFT(dtype=torch.float64, **kwargs)
        imgs = d.preprocess(frames, base).to(torch.float64)
        out = d.compute(imgs).numpy()
        ref = np.stack([tactile_sift_reference(im, **d.params(*im.shape)) for im in imgs.numpy()])
        np.testing.assert_allclose(out, ref, atol=1e-9)
        # float32 end-to-end path agrees with the float64 reference to float32 accuracy
        np.testing.assert_allclose(TactileSIFT(**kwargs)(frames, base).numpy(), ref, atol=2e-4)

    @pytest.mark.parametrize("shape", [(14, 6), (3, 2), (5, 1), (1, 4), (60, 30)])
    def test_sift_fast_path_equals_naive_odd_shapes(self, shape):
        # the no-grad fast path (cache-sized steps, slicing gradients) on tiny and
        # multi-step inputs against the naive per-image version and the autograd path
        rng = np.random.default_rng(3)
        imgs = torch.tensor(rng.random((50,) + shape) * (rng.random((50, 1, 1)) > 0.1))
        kw = dict(bins=8, layout=(3, 1), overlap=0.5, window_sigma=0.5, clip=0.2)
        out = tactile_sift(imgs, **kw)
        ref = np.stack([tactile_sift_reference(im, **kw) for im in imgs.numpy()])
        np.testing.assert_allclose(out.numpy(), ref, atol=1e-9)
        g = imgs.clone().requires_grad_(True)
        np.testing.assert_allclose(tactile_sift(g, **kw).detach().numpy(), ref, atol=1e-9)

    def test_sift_norm_and_clip(self, blob_frames):
        out = TactileSIFT()(blob_frames)
        np.testing.assert_allclose(out.norm(dim=1).numpy(), 1.0, rtol=1e-5)
        assert float(out.min()) >= 0 and out.shape == (40, 24)
        # clipping matters: without it (clip >= 1) the largest entries are bigger
        unclipped = TactileSIFT(clip=1.0)(blob_frames)
        assert float(unclipped.max()) > float(out.max())


# ---------------------------------------------------------------- invariances
def _shift(frames: np.ndarray, dy: int, dx: int) -> np.ndarray:
    return np.roll(np.roll(frames, dy, axis=1), dx, axis=2)


def _small_contacts(rows: int = 16, cols: int = 12, ring: int = 4) -> np.ndarray:
    """Contacts at least ``ring`` taxels from the border: shifts of up to
    ring - 2 taxels keep them 2 taxels off the border, beyond the support of
    the bicubic kernel, so upsampling commutes with the shift."""
    f = blobs(24, seed=5, rows=rows, cols=cols, margin=4.0, scale=0.45).astype(np.float64)
    f[:, :ring], f[:, rows - ring :] = 0, 0
    if cols > 2 * ring:
        f[:, :, :ring], f[:, :, cols - ring :] = 0, 0
    return f.astype(np.uint16)


class TestInvariance:
    @pytest.mark.parametrize("name", ["hu", "zernike"])
    def test_rot90_and_flips(self, name, blob_frames):
        kw = dict(dtype=torch.float64)
        d = get_descriptor(name, **kw)
        # rot90 changes the pad shape (14x6 -> 6x14): fix the Zernike radius
        if name == "zernike":
            d = get_descriptor(name, radius=9.0, **kw)
        base = d(blob_frames).numpy()
        for g in (
            lambda f: np.rot90(f, 1, axes=(1, 2)),
            lambda f: np.rot90(f, 2, axes=(1, 2)),
            lambda f: np.rot90(f, 3, axes=(1, 2)),
            lambda f: f[:, ::-1],
            lambda f: f[:, :, ::-1],
        ):
            out = d(np.ascontiguousarray(g(blob_frames))).numpy()
            if name == "hu":  # h7 changes sign under reflection (skew invariant)
                out, ref = np.abs(out), np.abs(base)
            else:
                ref = base
            np.testing.assert_allclose(out, ref, rtol=1e-6, atol=1e-12)

    def test_zernike_arbitrary_rotation_upsampled(self):
        # a smooth contact rendered directly at 4x resolution and rotated with cv2
        yy, xx = np.mgrid[:56, :56].astype(np.float64)
        img = np.exp(-0.5 * (((xx - 28) / 9.0) ** 2 + ((yy - 28) / 4.0) ** 2))
        img += 0.6 * np.exp(-0.5 * (((xx - 34) / 3.0) ** 2 + ((yy - 22) / 3.0) ** 2))
        frames = [img]
        for angle in (17.0, 45.0, 133.0):
            M = cv2.getRotationMatrix2D((27.5, 27.5), angle, 1.0)
            frames.append(cv2.warpAffine(img, M, (56, 56), flags=cv2.INTER_CUBIC))
        frames = np.clip(np.stack(frames), 0, None) * 3000
        d = ZernikeMoments(radius=24.0, upsample=1, dtype=torch.float64)
        out = d(frames).numpy()
        rel = np.abs(out[1:] - out[0]) / (np.abs(out[0]).max())
        assert rel.max() < 0.01, rel.max()
        # and it does discriminate: a different shape moves the vector far more
        other = ZernikeMoments(radius=24.0, upsample=1, dtype=torch.float64)(
            np.roll(frames[:1] ** 0.5, 0, 1) * 50
        ).numpy()
        assert np.abs(other - out[0]).max() / np.abs(out[0]).max() > 0.05

    @pytest.mark.parametrize("name", ["hu", "zernike", "tactile_sift"])
    def test_translation_invariant(self, name):
        d = get_descriptor(name, dtype=torch.float64)
        # along the 14-taxel axis of the real pad (default parameters) ...
        f = _small_contacts(14, 6)
        ref = d(f).numpy()
        for dy in (1, -2, 2):
            np.testing.assert_allclose(d(_shift(f, dy, 0)).numpy(), ref, rtol=1e-6, atol=1e-9)
        # ... and in both directions on a wider pad (6 columns leave no room
        # for a column shift that keeps the bicubic support off the border)
        f = _small_contacts(16, 12)
        ref = d(f).numpy()
        for dy, dx in ((0, 1), (2, -1), (-1, 2), (-2, -2)):
            np.testing.assert_allclose(d(_shift(f, dy, dx)).numpy(), ref, rtol=1e-6, atol=1e-9)

    def test_raw_moments_shift(self):
        f = _small_contacts(16, 12)
        d = RawMoments(dtype=torch.float64)
        ref = d(f).numpy()
        out = d(_shift(f, 2, -1)).numpy()
        m00 = ref[:, 0]
        np.testing.assert_allclose(out[:, 0], m00, rtol=1e-9)
        np.testing.assert_allclose(out[:, 1], ref[:, 1] - 1 * m00, rtol=1e-9)  # m10 (x = column)
        np.testing.assert_allclose(out[:, 2], ref[:, 2] + 2 * m00, rtol=1e-9)  # m01 (y = row)
        assert not np.allclose(out[:, 3:], ref[:, 3:], rtol=1e-3)

    def test_sift_rot180_reverses_patches(self, blob_frames):
        # rotating by 180 deg reverses the patch order and, without dominant
        # rotation, shifts every orientation by half a turn (bins / 2)
        rot = np.ascontiguousarray(blob_frames[:, ::-1, ::-1])
        for dom in (False, True):
            d = TactileSIFT(dtype=torch.float64, rotate_to_dominant=dom)
            a = d(blob_frames).numpy().reshape(-1, 3, 8)
            b = d(rot).numpy().reshape(-1, 3, 8)[:, ::-1]
            if not dom:
                b = np.roll(b, 4, axis=2)
            np.testing.assert_allclose(a, b, atol=1e-6)

    def test_sift_dominant_rotation_removes_global_turn(self):
        # rotating the gradient field by 90 deg (transposing a square image)
        # only shifts a no-dominant histogram; with dominant rotation the
        # 1 x 1-layout descriptor is unchanged up to the reflection
        yy, xx = np.mgrid[:32, :32].astype(np.float64)
        img = np.exp(-0.5 * (((xx - 15.5) / 6.0) ** 2 + ((yy - 15.5) / 2.0) ** 2)) * 3000
        f = np.stack([img, np.rot90(img)])
        d = TactileSIFT(layout=(1, 1), upsample=1, bins=8, rotate_to_dominant=True, dtype=torch.float64)
        out = d(f).numpy()
        np.testing.assert_allclose(out[0], out[1], atol=1e-6)
        plain = TactileSIFT(layout=(1, 1), upsample=1, bins=8, dtype=torch.float64)(f).numpy()
        np.testing.assert_allclose(np.roll(plain[0], 2), plain[1], atol=1e-6)
        assert not np.allclose(plain[0], plain[1], atol=1e-3)


# ---------------------------------------------------------------- interface
class TestInterface:
    @pytest.mark.parametrize("name, dim", [("tactile_sift", 24), ("zernike", 25), ("hu", 7), ("raw", 6)])
    def test_shapes_dtypes(self, name, dim, blob_frames):
        d = get_descriptor(name)
        assert isinstance(d, Descriptor) and isinstance(d, torch.nn.Module)
        assert d.name == name and d.dim == dim and d.output_dim(14, 6) == dim
        out = d(blob_frames)
        assert out.shape == (40, dim) and out.dtype == torch.float32
        out64 = get_descriptor(name, dtype=torch.float64)(torch.as_tensor(blob_frames.astype(np.int64)))
        assert out64.dtype == torch.float64
        torch.testing.assert_close(out64.float(), out, rtol=1e-4, atol=1e-5)
        assert d(blob_frames[:0]).shape == (0, dim)

    @pytest.mark.parametrize("name", NAMES)
    def test_empty_frame(self, name):
        f = np.zeros((3, 14, 6), np.uint16)
        f[1] = blobs(1, seed=9)[0]
        out = get_descriptor(name)(f, baseline=np.zeros((14, 6)))
        assert torch.isfinite(out).all()
        assert float(out[0].abs().max()) == 0.0 and float(out[2].abs().max()) == 0.0
        assert float(out[1].abs().max()) > 0.0
        # a frame at or below the baseline is empty too
        low = get_descriptor(name)(np.full((1, 14, 6), 10), baseline=np.full((14, 6), 20))
        assert float(low.abs().max()) == 0.0

    @pytest.mark.parametrize("name", NAMES)
    def test_bad_input(self, name):
        d = get_descriptor(name)
        with pytest.raises(ValueError, match="frames"):
            d(np.zeros((14, 6)))
        with pytest.raises(ValueError, match="frames"):
            d(-np.ones((2, 14, 6)))
        with pytest.raises(ValueError, match="frames"):
            d(np.full((2, 14, 6), np.nan))
        with pytest.raises(ValueError, match="baseline"):
            d(np.zeros((2, 14, 6)), baseline=np.zeros((5, 6)))

    def test_registry(self):
        assert set(NAMES) <= set(DESCRIPTORS)
        with pytest.raises(ValueError, match="tactile_sift"):
            get_descriptor("sift")
        d = ZernikeMoments(degree=4)
        assert get_descriptor(d) is d
        with pytest.raises(ValueError, match="params"):
            get_descriptor(d, degree=3)

        class MeanPool(Descriptor):
            name = "mean_pool"

            def __init__(self, **kw):
                super().__init__(**kw)
                self.encoder = torch.nn.Linear(14 * 6, 3, dtype=torch.float32)

            def compute(self, images):
                return self.encoder(images.reshape(len(images), -1))

            def output_dim(self, rows, cols):
                return 3

        register_descriptor("mean_pool", MeanPool)
        try:
            m = get_descriptor("mean_pool")
            x = torch.tensor(blobs(5).astype(np.float32), requires_grad=True)
            out = m(x)
            assert out.shape == (5, 3) and m.dim == 3
            out.sum().backward()
            assert m.encoder.weight.grad is not None and x.grad is not None
        finally:
            DESCRIPTORS.pop("mean_pool")
        with pytest.raises(ValueError, match="cls"):
            register_descriptor("x", int)

    @pytest.mark.parametrize(
        "name, kwargs, match",
        [
            ("zernike", dict(degree=-1), "degree"),
            ("zernike", dict(radius=0), "radius"),
            ("tactile_sift", dict(bins=0), "bins"),
            ("tactile_sift", dict(overlap=1.0), "overlap"),
            ("tactile_sift", dict(layout=(0, 1)), "layout"),
            ("hu", dict(log_scale="yes"), "log_scale"),
            ("raw", dict(upsample=-1), "upsample"),
        ],
    )
    def test_bad_params(self, name, kwargs, match):
        with pytest.raises(ValueError, match=match):
            get_descriptor(name, **kwargs)

    def test_describe_uses_each_baseline(self, sim_explorations):
        d = get_descriptor("zernike")
        exps = list(sim_explorations)
        # an exploration without baseline
        exps.append(Exploration(object_id=1, index=3, frames=blobs(7, seed=4), positions=np.zeros((7, 3))))
        out = describe(d, exps)
        assert out.shape == (sum(len(e) for e in exps), 25)
        parts = [d(e.frames, e.baseline) for e in exps]
        torch.testing.assert_close(out, torch.cat(parts))
        with pytest.raises(ValueError, match="explorations"):
            describe(d, [])
        assert describe("raw", exps[:1]).shape == (len(exps[0]), 6)

    @pytest.mark.parametrize("name", NAMES)
    def test_batch_invariant_descriptors_and_describe_of_repeated_readings(self, name, sim_explorations):
        """A descriptor that declares batch_invariant gives every image the same bits in batches of any size
        (1 to all), for every parameter set "auto" chooses from; describe of test sets that repeat readings
        (as a leave-one-out fold's draws do), which describes each distinct reading once, equals describing
        every row: bit for bit for those, within 1e-6 for Tactile-SIFT (per image, not batch invariant)."""
        cls = type(get_descriptor(name))
        exps = list(sim_explorations)
        frames = np.concatenate([e.frames for e in exps])
        base = np.concatenate([np.broadcast_to(e.baseline, e.frames.shape) for e in exps])
        rng = np.random.default_rng(0)
        draws = [e.subset(np.sort(rng.choice(len(e), m, replace=False))) for e in exps for m in (1, 3, 5, 5, 9)]
        for params in cls.auto_candidates(14, 6)[:3]:
            d = get_descriptor(name, **params)
            every_row = torch.cat([d(s.frames, s.baseline) for s in draws])
            out = describe(d, draws)
            if cls.batch_invariant:
                full = d(frames, base)
                for bs in (1, 2, 7, 64):
                    parts = torch.cat([d(frames[i : i + bs], base[i : i + bs]) for i in range(0, len(frames), bs)])
                    assert torch.equal(parts, full), (params, bs)
                assert torch.equal(out, every_row), params
            else:  # described once per distinct reading: equal up to the rounding of batched products
                assert cls.per_image
                torch.testing.assert_close(out, every_row, rtol=0, atol=1e-6)
        assert {n for n in NAMES if type(get_descriptor(n)).batch_invariant} == {"zernike", "hu", "raw"}
        assert all(type(get_descriptor(n)).per_image for n in NAMES)

    def test_gradient_flows_through_preprocess(self, blob_frames):
        x = torch.tensor(blob_frames[:4].astype(np.float64), requires_grad=True)
        for name in NAMES:
            out = get_descriptor(name, dtype=torch.float64)(x)
            (g,) = torch.autograd.grad(out.sum(), x)
            assert torch.isfinite(g).all() and float(g.abs().sum()) > 0
