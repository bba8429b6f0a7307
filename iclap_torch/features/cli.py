"""``iclap features-figure``: descriptor PCA and codeword average images."""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    import torch

    from ..data import TactileDataset
    from .base import Descriptor

__all__ = ["register", "features_figure"]


def features_figure(
    dataset_dir: str | os.PathLike,
    descriptor: str = "zernike",
    k: int = 50,
    out: str | os.PathLike = "features_figures",
    seed: int = 0,
) -> list[Path]:
    """Write ``<descriptor>_pca.png`` and ``<descriptor>_codewords.png`` into ``out``.

    Args:
        dataset_dir: dataset directory (iclap-tactile format).
        descriptor: registry name of the descriptor.
        k: codebook size.
        out: output directory (created).
        seed: codebook seed.

    Returns:
        the written paths.
    """
    from iclap_torch.codebook import Codebook
    from iclap_torch.data import load_dataset
    from iclap_torch.features import describe, get_descriptor

    from .plots import codeword_images, plot_codeword_images, plot_descriptor_pca

    ds = load_dataset(dataset_dir)
    desc = get_descriptor(descriptor)
    X = describe(desc, ds.explorations, ds.sensor.full_scale)
    ids = np.concatenate([np.full(len(e), e.object_id) for e in ds.explorations])
    cb = Codebook(k=k, seed=seed).fit(X)
    labels = cb.predict(X)
    images = torch_cat_preprocessed(desc, ds)
    mean, counts = codeword_images(images, labels, k)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    names = {o.id: f"{o.id} {o.name}" for o in ds.objects}
    p1 = out / f"{desc.name}_pca.png"
    p2 = out / f"{desc.name}_codewords.png"
    plot_descriptor_pca(X, ids, names, f"{desc.name} descriptors ({X.shape[1]}-D), PCA, {len(ids)} readings", p1)
    plot_codeword_images(
        mean, counts, f"{desc.name}: mean preprocessed tactile image of each of the k={k} words (readings)", p2
    )
    return [p1, p2]


def torch_cat_preprocessed(desc: Descriptor, ds: TactileDataset) -> torch.Tensor:
    """(sum T_i, H, W) preprocessed images of all readings (each exploration's baseline)."""
    import torch

    return torch.cat([desc.preprocess(e.frames, e.baseline, ds.sensor.full_scale) for e in ds.explorations]).to(
        torch.float64
    )


def _run(args) -> int:
    if args.k < 1:
        print(f"iclap features-figure: --k: expected >= 1 words, got {args.k}", file=sys.stderr)
        return 2
    if Path(args.out).exists() and not Path(args.out).is_dir():  # before the whole computation
        print(f"iclap features-figure: --out {args.out} exists and is not a directory", file=sys.stderr)
        return 2
    try:
        paths = features_figure(args.dataset_dir, args.descriptor, args.k, args.out, args.seed)
    except ValueError as exc:  # too many words for the readings, a bad seed: named by the library
        from ..cli import flag_message

        print(f"iclap features-figure: {flag_message(str(exc), {'k': '--k', 'seed': '--seed'})}", file=sys.stderr)
        return 2
    for p in paths:
        print(p)
    return 0


def register(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add ``features-figure`` to the ``iclap`` command."""
    from .base import DESCRIPTORS

    p = subparsers.add_parser("features-figure", help="PCA of descriptors by object and codeword average images")
    p.add_argument("dataset_dir")
    p.add_argument("--descriptor", default="zernike", choices=sorted(DESCRIPTORS))
    p.add_argument("--k", type=int, default=50)
    p.add_argument("--out", default="features_figures")
    p.add_argument("--seed", type=int, default=0)
    p.set_defaults(func=_run)
