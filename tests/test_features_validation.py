"""Bad inputs to the Zernike descriptor raise errors that name the argument; its largest degree stays accurate."""

from __future__ import annotations

import numpy as np
import pytest
import torch


@pytest.mark.parametrize("degree", [-1, 31, 200, 2.0, True])
def test_zernike_degree_is_bounded(degree):
    from iclap_torch.features import ZernikeMoments
    from iclap_torch.features.zernike import zernike_moments

    with pytest.raises(ValueError, match="degree"):
        ZernikeMoments(degree=degree)
    with pytest.raises(ValueError, match="degree"):
        zernike_moments(torch.rand(2, 14, 6, dtype=torch.float64), 7.0, degree)


@pytest.mark.parametrize(
    ("args", "match"),
    [
        ((torch.rand(14, 6), 7.0), "images"),
        ((torch.rand(2, 0, 6), 7.0), "images"),
        ((torch.randint(0, 9, (2, 14, 6)), 7.0), "images"),
        ((torch.rand(2, 14, 6), 0.0), "radius"),
        ((torch.rand(2, 14, 6), float("inf")), "radius"),
        ((torch.rand(2, 14, 6), 7.0, 8, torch.zeros(3, 2)), "centroid"),
    ],
)
def test_zernike_moments_rejects(args, match):
    from iclap_torch.features.zernike import zernike_moments

    with pytest.raises(ValueError, match=match):
        zernike_moments(*args)


def test_zernike_at_the_largest_degree_agrees_with_mahotas():
    mahotas = pytest.importorskip("mahotas")
    from iclap_torch.features.zernike import MAX_DEGREE, zernike_moments

    rng = np.random.default_rng(0)
    imgs = rng.random((3, 14, 6)) * 4095
    imgs[:, 3:8, 2:5] += 3000
    ours = zernike_moments(torch.tensor(imgs), 7.0, MAX_DEGREE).numpy()
    ref = np.array([mahotas.features.zernike_moments(im, 7.0, MAX_DEGREE) for im in imgs])
    assert np.abs(ours - ref).max() < 1e-6


@pytest.mark.parametrize("name", ["tactile_sift", "hu"])
def test_an_empty_frame_has_finite_zero_gradients(name):
    """No contact is common; its NaN gradient used to poison every gradient of a batch (found by an audit)."""
    from iclap_torch.features import get_descriptor

    fr = np.zeros((3, 14, 6), np.float32)
    fr[1, 5:8, 2:4] = 900
    fr[2, 4, 3] = 900
    t = torch.tensor(fr, requires_grad=True)
    out = get_descriptor(name)(t)
    assert torch.isfinite(out).all() and out[0].abs().max() == 0
    out.sum().backward()
    assert torch.isfinite(t.grad).all() and t.grad[0].abs().max() == 0


def test_tactile_sift_output_dim_with_a_fractional_upsampling():
    from iclap_torch.features import get_descriptor

    d = get_descriptor("tactile_sift", upsample=1.5)
    fr = np.random.default_rng(0).integers(0, 4096, (4, 5, 6)).astype(np.uint16)
    assert d(fr).shape[1] == d.output_dim(5, 6) == d(fr[:0]).shape[1]  # 72, 72, 72 (was 72, 48, 48)


def test_describe_keeps_readings_apart_whatever_the_dtypes():
    from types import SimpleNamespace

    from iclap_torch.features import describe

    class E(SimpleNamespace):
        def __len__(self):
            return len(self.frames)

    fr = np.zeros((1, 14, 6), np.uint8)
    fr[0, 5:8, 2:4] = 200
    e1 = E(frames=fr, baseline=np.zeros((14, 6), np.uint16))
    e2 = E(frames=fr.copy(), baseline=np.full((14, 6), 256, np.uint16))  # 256 used to wrap to 0 in uint8
    both = describe("raw", [e1, e2])
    torch.testing.assert_close(both[1], describe("raw", [e2])[0])
    assert both[1].abs().max() == 0 and both[0].abs().max() > 0


def test_float16_descriptors_that_overflow_are_refused():
    from iclap_torch.features import get_descriptor

    with pytest.raises(ValueError, match="dtype: torch.float16 cannot hold these descriptors"):
        get_descriptor("raw", dtype=torch.float16)(np.full((1, 28, 50), 4095, np.uint16))
    assert torch.isfinite(get_descriptor("raw", dtype=torch.float16)(np.full((1, 4, 4), 10, np.uint16))).all()


def test_learned_descriptor_names_the_checkpoint_for_frames_of_another_sensor(tmp_path):
    import json

    from iclap_torch.features import get_descriptor
    from iclap_torch.features.learned import TactileEncoder, checkpoint_config_path, save_checkpoint

    p = save_checkpoint(tmp_path / "ck16.pt", TactileEncoder(rows=16, cols=16))
    d = get_descriptor("learned", checkpoint=str(p))
    for frames in (np.zeros((3, 14, 6), np.uint16), np.zeros((0, 14, 6), np.uint16)):
        with pytest.raises(ValueError, match=r"frames: the encoder of .*ck16\.pt was trained on \(16, 16\) frames"):
            d(frames)
    cfg = checkpoint_config_path(p)
    doc = json.loads(cfg.read_text())
    doc["encoder"]["embedding_dim"] = 3
    cfg.write_text(json.dumps(doc))
    with pytest.raises(ValueError, match="checkpoint: .*its weights do not match its config"):
        get_descriptor("learned", checkpoint=str(p))
