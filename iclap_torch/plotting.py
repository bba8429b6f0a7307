"""Pictures of tactile explorations (matplotlib; the backend is the caller's: no ``matplotlib.use``).

* :func:`plot_exploration`: the paper's Fig. 1 - the 3D pad positions of one
  exploration as red dots with white edges, each with its tactile image drawn
  as a small coloured rectangle in the pad plane around the dot.
* :func:`plot_tactile_samples`: the paper's Fig. 5 - a grid of sample tactile
  images (baseline subtracted, interpolated for display) of a few objects.

Both return the ``matplotlib.figure.Figure`` and save a PNG when given ``path``.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from .data.dataset import WTS_0614_34A, Exploration, SensorSpec, TactileDataset
from .data.geometry import quaternion_to_matrix

if TYPE_CHECKING:
    from matplotlib.figure import Figure

__all__ = ["plot_exploration", "plot_tactile_samples", "FIG5_OBJECTS"]

# The 7 objects of the paper's Fig. 5.
FIG5_OBJECTS = ("plier 1", "scissors 1", "fixed wrench 2", "adjustable wrench", "Allen key", "plug", "character E")


def _mpl():
    import matplotlib
    import matplotlib.pyplot as plt

    return matplotlib, plt


def _find_object(dataset: TactileDataset, obj) -> int:
    if isinstance(obj, (int, np.integer)):
        if int(obj) not in dataset.object_ids:
            raise ValueError(f"object: id {obj} is not in the dataset (ids {dataset.object_ids})")
        return int(obj)
    key = str(obj).strip().lower().replace("_", " ")
    for o in dataset.objects:
        if o.name.lower() == key or o.name.lower().replace("_", " ") == key:
            return o.id
    if key.isdigit() and int(key) in dataset.object_ids:
        return int(key)
    raise ValueError(f"object: no object named {obj!r}; known: {[o.name for o in dataset.objects]}")


def plot_exploration(
    data: TactileDataset | Exploration,
    object: str | int | None = None,
    exploration: int = 0,
    *,
    sensor: SensorSpec | None = None,
    max_readings: int = 150,
    image_scale: float = 0.3,
    cmap: str = "jet",
    per_reading_scale: bool = True,
    title: str | None = None,
    path: str | Path | None = None,
    figsize: tuple[float, float] = (9.0, 7.0),
    dpi: int = 120,
    elev: float = 55.0,
    azim: float = -60.0,
) -> Figure:
    """Draw one exploration like the paper's Fig. 1.

    Args:
        data: a dataset (then ``object`` and ``exploration`` pick one) or one Exploration.
        object: object name (case-insensitive, ``_`` for spaces) or id; required for a dataset.
        exploration: exploration index of that object.
        sensor: sensor spec (taken from the dataset; default WTS 0614-34A).
        max_readings: draw at most this many readings (an even subsample in path order).
        image_scale: size of the drawn tactile rectangle relative to the real pad.
        cmap: colormap of the tactile images (baseline-subtracted counts).
        per_reading_scale: scale each image to its own maximum (as a display
            of the contact shape, like the paper's figure); False uses the
            fixed 0..full_scale range.
        title: figure title (default: object name and exploration).
        path: when given, the PNG is saved there.

    Returns:
        matplotlib Figure.
    """
    matplotlib, plt = _mpl()
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    if isinstance(data, TactileDataset):
        if object is None:
            raise ValueError("object: required when plotting from a dataset")
        oid = _find_object(data, object)
        exps = [e for e in data.by_object()[oid] if e.index == int(exploration)]
        if not exps:
            raise ValueError(f"exploration: object {data.object_name(oid)!r} has no exploration {exploration}")
        exp = exps[0]
        sensor = data.sensor
        name = data.object_name(oid)
    elif isinstance(data, Exploration):
        exp = data
        sensor = sensor or WTS_0614_34A
        name = f"object {exp.object_id}"
    else:
        raise ValueError(f"data: expected a TactileDataset or an Exploration, got {type(data).__name__}")
    if max_readings < 1:
        raise ValueError(f"max_readings: must be >= 1, got {max_readings}")
    if image_scale <= 0:
        raise ValueError(f"image_scale: must be > 0, got {image_scale}")
    T = len(exp)
    idx = np.unique(np.linspace(0, T - 1, min(T, max_readings)).round().astype(int)) if T else np.zeros(0, int)
    P = exp.positions[idx]
    F = exp.baseline_corrected()[idx]
    if per_reading_scale:
        F = F / np.maximum(F.max(axis=(1, 2), keepdims=True), 1.0)
    else:
        F = F / float(sensor.full_scale)
    if exp.orientations is not None:
        R = quaternion_to_matrix(exp.orientations[idx])
    else:
        R = np.repeat(np.eye(3)[None], len(idx), axis=0)
    cm = matplotlib.colormaps[cmap]

    # taxel quads in the pad plane, scaled
    dx, dy = sensor.pitch_mm
    tc = sensor.taxel_centers() * image_scale
    hx, hy = 0.5 * dx * image_scale, 0.5 * dy * image_scale
    corners = np.array([[-hx, -hy], [hx, -hy], [hx, hy], [-hx, hy]])  # (4, 2)
    local = tc[:, :, None, :] + corners[None, None]  # (rows, cols, 4, 2)
    local = local.reshape(-1, 4, 2)
    quads, colors = [], []
    for i in range(len(idx)):
        ex, ey, ez = R[i][:, 0], R[i][:, 1], R[i][:, 2]
        # draw the image just outside the object, on the pad side
        w = P[i][None, None] + local[..., 0:1] * ex + local[..., 1:2] * ey - 0.5 * ez
        quads.append(w)
        colors.append(cm(np.clip(F[i].reshape(-1), 0.0, 1.0)))
    fig = plt.figure(figsize=figsize, dpi=dpi)
    ax = fig.add_subplot(111, projection="3d", computed_zorder=False)
    if quads:
        coll = Poly3DCollection(
            np.concatenate(quads), facecolors=np.concatenate(colors), edgecolors="none", alpha=0.95, zorder=1
        )
        ax.add_collection3d(coll)
    ax.scatter(
        P[:, 0], P[:, 1], P[:, 2], s=22, c="red", edgecolors="white", linewidths=0.8, depthshade=False, zorder=10
    )
    allp = np.concatenate([P] + [q.reshape(-1, 3) for q in quads]) if quads else np.zeros((1, 3))
    lo, hi = allp.min(0) - 2.0, allp.max(0) + 2.0
    span = hi - lo
    span[2] = max(span[2], 0.12 * span[:2].max())  # keep flat objects visible
    hi[2] = lo[2] + span[2]
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])
    ax.set_zlim(lo[2], hi[2])
    try:
        ax.set_box_aspect(tuple(span / span.max()))
    except Exception:  # pragma: no cover - old matplotlib
        pass
    ax.zaxis.set_major_locator(matplotlib.ticker.MaxNLocator(3))
    ax.view_init(elev=elev, azim=azim)
    ax.set_xlabel("x (mm)")
    ax.set_ylabel("y (mm)")
    ax.set_zlabel("z (mm)")
    ax.set_title(title or f"{name}, exploration {exp.index}: {len(idx)} of {T} readings")
    if per_reading_scale:
        sm = matplotlib.cm.ScalarMappable(cmap=cm, norm=matplotlib.colors.Normalize(0, 1))
        fig.colorbar(sm, ax=ax, shrink=0.6, pad=0.1, label="pressure / reading's maximum")
    else:
        sm = matplotlib.cm.ScalarMappable(cmap=cm, norm=matplotlib.colors.Normalize(0, sensor.full_scale))
        fig.colorbar(sm, ax=ax, shrink=0.6, pad=0.1, label="pressure above idle load (counts)")
    if path is not None:
        Path(path).parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(path)
    return fig


def plot_tactile_samples(
    dataset: TactileDataset,
    objects: Sequence[str | int] | None = None,
    per_object: int = 5,
    *,
    seed: int = 0,
    interpolation: str = "bicubic",
    cmap: str = "jet",
    path: str | Path | None = None,
    dpi: int = 120,
) -> Figure:
    """A grid of sample tactile images (the paper's Fig. 5): one row per object.

    Readings are drawn at random (``seed``) among each object's readings with
    above-median contact area, baseline subtracted, shown on a fixed
    0..full_scale colour scale, interpolated for display only.

    Args:
        dataset: the dataset.
        objects: names or ids (default: the paper's Fig. 5 objects present in
            the dataset, else the first 7 objects).
        per_object: images per object.
        seed: sample choice.
        path: when given, the PNG is saved there.

    Returns:
        matplotlib Figure.
    """
    matplotlib, plt = _mpl()
    if not isinstance(dataset, TactileDataset):
        raise ValueError(f"dataset: expected a TactileDataset, got {type(dataset).__name__}")
    if per_object < 1:
        raise ValueError(f"per_object: must be >= 1, got {per_object}")
    if objects is None:
        names = {o.name.lower() for o in dataset.objects}
        objects = [n for n in FIG5_OBJECTS if n.lower() in names] or [o.id for o in dataset.objects[:7]]
    oids = [_find_object(dataset, o) for o in objects]
    rng = np.random.default_rng(seed)
    groups = dataset.by_object()
    fs = dataset.sensor.full_scale
    rows, cols = dataset.sensor.shape
    fig, axes = plt.subplots(
        len(oids), per_object, figsize=(per_object * 1.1 + 1.6, len(oids) * 2.2 + 0.4), dpi=dpi, squeeze=False
    )
    for r, oid in enumerate(oids):
        frames = (
            np.concatenate([e.baseline_corrected() for e in groups[oid]]) if groups[oid] else np.zeros((0, rows, cols))
        )
        if len(frames):
            area = (frames > 50).sum(axis=(1, 2))
            pool = np.flatnonzero(area >= np.median(area))
            pick: Any = rng.choice(pool, min(per_object, len(pool)), replace=False)
        else:
            pick = []
        for c in range(per_object):
            ax = axes[r, c]
            ax.set_xticks([])
            ax.set_yticks([])
            if c < len(pick):
                ax.imshow(frames[pick[c]], cmap=cmap, vmin=0, vmax=fs, interpolation=interpolation, aspect="equal")
            else:
                ax.axis("off")
        axes[r, 0].set_ylabel(dataset.object_name(oid), fontsize=9)
    fig.suptitle(f"Sample tactile images (baseline subtracted, counts 0..{int(fs)})", fontsize=10)
    fig.tight_layout()
    if path is not None:
        Path(path).parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(path)
    return fig
