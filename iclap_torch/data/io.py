"""The on-disk dataset format ``iclap-tactile`` version 1.

Layout::

    DIR/dataset.json
    DIR/<file>.npz          one per exploration, as listed in dataset.json

``dataset.json``::

    {"format": "iclap-tactile", "version": 1,
     "sensor": {"name": str, "rows": int, "cols": int, "pitch_mm": [dx, dy], "full_scale": int},
     "objects": [{"id": int, "name": str}, ...],
     "explorations": [{"file": "o00_e0.npz", "object_id": int, "index": int}, ...],
     "meta": {...}}                                   # optional, free-form

Each ``.npz`` holds ``frames`` (T, rows, cols) uint16 counts, ``positions``
(T, 3) float64 mm, ``timestamps`` (T,) float64 s, and optionally
``orientations`` (T, 4) float64 unit quaternions (w, x, y, z) and ``baseline``
(rows, cols) uint16 counts. One row is one contact reading.

Every problem raises :class:`DatasetFormatError` naming the file and field;
a load never drops readings silently.
"""

from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path

import numpy as np

from .dataset import Exploration, ObjectInfo, SensorSpec, TactileDataset

__all__ = ["FORMAT_NAME", "FORMAT_VERSION", "DatasetFormatError", "load_dataset", "save_dataset", "load_exploration", "save_exploration", "exploration_filename", "append_exploration"]

FORMAT_NAME = "iclap-tactile"
FORMAT_VERSION = 1
_REQUIRED_ARRAYS = ("frames", "positions", "timestamps")
_OPTIONAL_ARRAYS = ("orientations", "baseline")


class DatasetFormatError(ValueError):
    """A dataset directory or file does not follow the ``iclap-tactile`` format."""


def exploration_filename(object_id: int, index: int) -> str:
    """Default file name of an exploration: ``o{object_id:03d}_e{index:02d}.npz``."""
    return f"o{int(object_id):03d}_e{int(index):02d}.npz"


def _atomic_write_bytes(path: Path, write) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as fh:
            write(fh)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def save_exploration(exploration: Exploration, path: str | os.PathLike) -> None:
    """Write one exploration ``.npz`` atomically (temp file + rename)."""
    arrays = {
        "frames": exploration.frames.astype(np.uint16),
        "positions": exploration.positions.astype(np.float64),
        "timestamps": exploration.timestamps.astype(np.float64),
    }
    if exploration.orientations is not None:
        arrays["orientations"] = exploration.orientations.astype(np.float64)
    if exploration.baseline is not None:
        arrays["baseline"] = exploration.baseline.astype(np.uint16)
    _atomic_write_bytes(Path(path), lambda fh: np.savez_compressed(fh, **arrays))


def save_dataset(dataset: TactileDataset, path: str | os.PathLike, *, overwrite: bool = False) -> Path:
    """Write ``dataset`` to directory ``path`` (created if needed).

    Args:
        dataset: the dataset to write.
        path: target directory; ``dataset.json`` and one ``.npz`` per exploration.
        overwrite: replace an existing ``dataset.json`` (and its files).
            Without it an existing dataset raises FileExistsError.

    Returns:
        The directory as a Path.
    """
    root = Path(path)
    index = root / "dataset.json"
    if index.exists() and not overwrite:
        raise FileExistsError(f"path: {index} exists; pass overwrite=True to replace it")
    dataset.validate()
    root.mkdir(parents=True, exist_ok=True)
    stale: set[str] = set()
    if overwrite and index.exists():
        try:
            stale = {str(entry.get("file", "")) for entry in json.loads(index.read_text()).get("explorations", [])}
        except (OSError, json.JSONDecodeError, AttributeError):
            stale = set()
    entries = []
    for e in dataset.explorations:
        name = exploration_filename(e.object_id, e.index)
        save_exploration(e, root / name)
        entries.append({"file": name, "object_id": e.object_id, "index": e.index})
    doc = {
        "format": FORMAT_NAME,
        "version": FORMAT_VERSION,
        "sensor": dataset.sensor.to_json(),
        "objects": [{"id": o.id, "name": o.name} for o in dataset.objects],
        "explorations": entries,
    }
    if dataset.meta:
        doc["meta"] = dataset.meta
    _write_index(root, doc)
    # only now that the new index is in place, remove files it no longer lists
    for name in stale - {e["file"] for e in entries}:
        f = root / name
        if f.is_file() and f.suffix == ".npz" and f.parent == root:
            f.unlink()
    return root


def _write_index(root: Path, doc: dict) -> None:
    text = json.dumps(doc, indent=2)
    _atomic_write_bytes(root / "dataset.json", lambda fh: fh.write(text.encode()))


def append_exploration(path: str | os.PathLike, exploration: Exploration, object_name: str, sensor: SensorSpec | None = None) -> tuple[int, int]:
    """Add one exploration of ``object_name`` to the dataset directory ``path``.

    Creates the dataset if needed (with ``sensor``, default the WTS 0614-34A),
    adds the object if it is new (next free id), and gives the exploration the
    next free index of that object; its own ``object_id``/``index`` are
    ignored. The ``.npz`` is written first, then ``dataset.json``, each
    atomically, so an interruption leaves the dataset as it was.

    Returns:
        (object_id, index) under which the exploration was stored.
    """
    if not object_name:
        raise ValueError("object_name: must be a non-empty string")
    root = Path(path)
    index_file = root / "dataset.json"

    def relabel(oid: int, idx: int) -> Exploration:
        e = exploration
        return Exploration(oid, idx, e.frames, e.positions, e.timestamps, e.orientations, e.baseline)

    if not index_file.exists():
        ds = TactileDataset(sensor or SensorSpec(), [ObjectInfo(1, object_name)], [relabel(1, 0)])
        save_dataset(ds, root)
        return 1, 0
    ds = load_dataset(root)  # validates what is there
    if exploration.frames.shape[1:] != ds.sensor.shape:
        raise ValueError(f"exploration: frames have (rows, cols) = {exploration.frames.shape[1:]}, {index_file} says {ds.sensor.shape}")
    if sensor is not None and sensor.shape != ds.sensor.shape:
        raise ValueError(f"sensor: {sensor.shape} taxels, {index_file} says {ds.sensor.shape}")
    names = {o.name: o.id for o in ds.objects}
    oid = names.get(object_name, max(ds.object_ids, default=0) + 1)
    idx = 1 + max((e.index for e in ds.explorations if e.object_id == oid), default=-1)
    fname = exploration_filename(oid, idx)
    if (root / fname).exists():
        raise FileExistsError(f"path: {root / fname} exists but is not listed in {index_file}")
    save_exploration(relabel(oid, idx), root / fname)
    doc = json.loads(index_file.read_text())
    if object_name not in names:
        doc["objects"].append({"id": oid, "name": object_name})
    doc["explorations"].append({"file": fname, "object_id": oid, "index": idx})
    _write_index(root, doc)
    return oid, idx


def _fail(where, msg: str):
    raise DatasetFormatError(f"{where}: {msg}")


def _parse_sensor(doc: dict, where: Path) -> SensorSpec:
    s = doc.get("sensor")
    if not isinstance(s, dict):
        _fail(where, "field 'sensor' is missing or not an object")
    for key in ("name", "rows", "cols", "pitch_mm", "full_scale"):
        if key not in s:
            _fail(where, f"field 'sensor.{key}' is missing")
    for key in ("rows", "cols", "full_scale"):
        if not isinstance(s[key], int) or isinstance(s[key], bool):
            _fail(where, f"field 'sensor.{key}' must be an integer, got {s[key]!r}")
    if not isinstance(s["pitch_mm"], (list, tuple)) or len(s["pitch_mm"]) != 2:
        _fail(where, f"field 'sensor.pitch_mm' must be [dx, dy] in mm, got {s['pitch_mm']!r}")
    try:
        return SensorSpec(str(s["name"]), s["rows"], s["cols"], tuple(s["pitch_mm"]), s["full_scale"])
    except (ValueError, TypeError) as exc:
        _fail(where, f"field 'sensor' is invalid: {exc}")


def load_exploration(path: str | os.PathLike, object_id: int, index: int, sensor: SensorSpec | None = None) -> Exploration:
    """Read one exploration ``.npz``; errors name the file and the array."""
    path = Path(path)
    if not path.is_file():
        _fail(path, "file is missing")
    try:
        with np.load(path, allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
    except Exception as exc:  # corrupt zip, pickled object arrays, ...
        _fail(path, f"cannot read as .npz ({exc})")
    for key in _REQUIRED_ARRAYS:
        if key not in arrays:
            _fail(path, f"array '{key}' is missing")
    unknown = set(arrays) - set(_REQUIRED_ARRAYS) - set(_OPTIONAL_ARRAYS)
    if unknown:
        _fail(path, f"unknown arrays {sorted(unknown)}; allowed: {list(_REQUIRED_ARRAYS + _OPTIONAL_ARRAYS)}")
    frames = arrays["frames"]
    if frames.ndim != 3:
        _fail(path, f"array 'frames' must have shape (T, rows, cols), got {frames.shape}")
    if sensor is not None and frames.shape[1:] != sensor.shape:
        _fail(path, f"array 'frames' has (rows, cols) = {frames.shape[1:]}, sensor spec says {sensor.shape}")
    if not (np.issubdtype(frames.dtype, np.integer)):
        _fail(path, f"array 'frames' must be integer counts (uint16), got dtype {frames.dtype}")
    T = frames.shape[0]
    pos = arrays["positions"]
    if pos.shape != (T, 3):
        _fail(path, f"array 'positions' must have shape ({T}, 3) (one row per frame), got {pos.shape}")
    if not np.issubdtype(pos.dtype, np.number) or not np.all(np.isfinite(pos)):
        _fail(path, "array 'positions' contains NaN or infinite values")
    ts = arrays["timestamps"]
    if ts.shape != (T,):
        _fail(path, f"array 'timestamps' must have shape ({T},), got {ts.shape}")
    if not np.all(np.isfinite(ts)):
        _fail(path, "array 'timestamps' contains NaN or infinite values")
    q = arrays.get("orientations")
    if q is not None:
        if q.shape != (T, 4):
            _fail(path, f"array 'orientations' must have shape ({T}, 4), got {q.shape}")
    b = arrays.get("baseline")
    if b is not None and b.shape != frames.shape[1:]:
        _fail(path, f"array 'baseline' must have shape {frames.shape[1:]}, got {b.shape}")
    if sensor is not None and frames.size and frames.max() > np.iinfo(np.uint16).max:
        _fail(path, "array 'frames' has values above 65535")
    try:
        return Exploration(object_id, index, frames, pos, ts, q, b)
    except ValueError as exc:
        _fail(path, str(exc))


def load_dataset(path: str | os.PathLike, *, strict_files: bool = True) -> TactileDataset:
    """Read a dataset directory written by :func:`save_dataset` or a recorder.

    Args:
        path: directory holding ``dataset.json`` (or the path of that file).
        strict_files: raise when the directory holds ``.npz`` files that the
            index does not list (a half-written or hand-edited dataset).

    Returns:
        The TactileDataset. Raises DatasetFormatError naming file and field.
    """
    root = Path(path)
    if root.is_file() and root.name == "dataset.json":
        root = root.parent
    index = root / "dataset.json"
    if not index.is_file():
        _fail(index, "file is missing (not an iclap-tactile dataset directory)")
    try:
        doc = json.loads(index.read_text())
    except json.JSONDecodeError as exc:
        _fail(index, f"invalid JSON ({exc})")
    if not isinstance(doc, dict):
        _fail(index, "top level must be a JSON object")
    if doc.get("format") != FORMAT_NAME:
        _fail(index, f"field 'format' must be {FORMAT_NAME!r}, got {doc.get('format')!r}")
    if doc.get("version") != FORMAT_VERSION:
        _fail(index, f"field 'version': unknown format version {doc.get('version')!r} (this library reads version {FORMAT_VERSION})")
    sensor = _parse_sensor(doc, index)
    objs = doc.get("objects")
    if not isinstance(objs, list):
        _fail(index, "field 'objects' is missing or not a list")
    objects = []
    for i, o in enumerate(objs):
        if not isinstance(o, dict) or "id" not in o or "name" not in o:
            _fail(index, f"field 'objects[{i}]' must be {{'id': int, 'name': str}}, got {o!r}")
        if not isinstance(o["id"], int) or isinstance(o["id"], bool):
            _fail(index, f"field 'objects[{i}].id' must be an integer, got {o['id']!r}")
        objects.append(ObjectInfo(o["id"], str(o["name"])))
    ids = [o.id for o in objects]
    if len(set(ids)) != len(ids):
        _fail(index, f"field 'objects': duplicate object ids {sorted({i for i in ids if ids.count(i) > 1})}")
    exps_doc = doc.get("explorations")
    if not isinstance(exps_doc, list):
        _fail(index, "field 'explorations' is missing or not a list")
    explorations = []
    seen: dict[tuple[int, int], int] = {}
    listed: set[str] = set()
    for i, entry in enumerate(exps_doc):
        if not isinstance(entry, dict):
            _fail(index, f"field 'explorations[{i}]' must be an object")
        for key in ("file", "object_id", "index"):
            if key not in entry:
                _fail(index, f"field 'explorations[{i}].{key}' is missing")
        oid, idx, fname = entry["object_id"], entry["index"], str(entry["file"])
        if not isinstance(oid, int) or not isinstance(idx, int):
            _fail(index, f"field 'explorations[{i}]': object_id and index must be integers")
        if oid not in ids:
            _fail(index, f"field 'explorations[{i}].object_id' = {oid} is not in 'objects' (ids {ids})")
        if (oid, idx) in seen:
            _fail(index, f"field 'explorations[{i}]': duplicate (object_id, index) = ({oid}, {idx}), also at explorations[{seen[(oid, idx)]}]")
        seen[(oid, idx)] = i
        if Path(fname).is_absolute() or ".." in Path(fname).parts:
            _fail(index, f"field 'explorations[{i}].file' must be a relative path inside the dataset, got {fname!r}")
        if fname in listed:
            _fail(index, f"field 'explorations[{i}].file': {fname!r} is listed twice")
        listed.add(fname)
        explorations.append(load_exploration(root / fname, oid, idx, sensor))
    if strict_files:
        extra = sorted(p.name for p in root.glob("*.npz") if p.name not in listed)
        if extra:
            _fail(root, f"extra files not listed in dataset.json 'explorations': {extra}")
    meta = doc.get("meta", {})
    return TactileDataset(sensor, objects, explorations, meta if isinstance(meta, dict) else {})
