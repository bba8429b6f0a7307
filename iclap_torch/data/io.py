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
a load never drops readings silently. ``.npz`` files that the index does not
list (left by a writer that died between the two writes) do not stop a load:
it warns (:class:`OrphanFilesWarning`) and ``iclap check DIR --repair`` moves
them aside.

Writes (:func:`save_dataset`, :func:`append_exploration`, and every writer
built on them) hold the folder's :class:`~.lock.DatasetLock` and write each
file with :func:`~.durable.atomic_write` (temp file, fsync, rename, fsync of
the folder): ``.npz`` first, ``dataset.json`` last, so a crash at any point
leaves the old or the new index and every file either lists exists whole.
See docs/recording.md, "Data safety".
"""

from __future__ import annotations

import json
import os
import warnings
from collections.abc import Set as AbstractSet
from pathlib import Path
from typing import Any, NoReturn

import numpy as np

from .dataset import Exploration, ObjectInfo, SensorSpec, TactileDataset
from .durable import atomic_write, fault_point
from .lock import DEFAULT_TIMEOUT_S, DatasetLock

__all__ = [
    "FORMAT_NAME",
    "FORMAT_VERSION",
    "DatasetFormatError",
    "OrphanFilesWarning",
    "orphan_files",
    "load_dataset",
    "save_dataset",
    "load_exploration",
    "save_exploration",
    "exploration_filename",
    "append_exploration",
    "sensor_mismatch",
]

FORMAT_NAME = "iclap-tactile"
FORMAT_VERSION = 1
_REQUIRED_ARRAYS = ("frames", "positions", "timestamps")
_OPTIONAL_ARRAYS = ("orientations", "baseline")


class DatasetFormatError(ValueError):
    """A dataset directory or file does not follow the ``iclap-tactile`` format."""


class OrphanFilesWarning(UserWarning):
    """A dataset folder holds ``.npz`` files that its ``dataset.json`` does not list."""


def exploration_filename(object_id: int, index: int) -> str:
    """Default file name of an exploration: ``o{object_id:03d}_e{index:02d}.npz``."""
    return f"o{int(object_id):03d}_e{int(index):02d}.npz"


def _free_name(root: Path, name: str, taken: AbstractSet[str] = frozenset()) -> str:
    """``name``, or ``<stem>-<k>.npz`` for the first k whose file does not exist and is not taken."""
    stem, k, cand = Path(name).stem, 0, name
    while cand in taken or (root / cand).exists():
        k += 1
        cand = f"{stem}-{k}.npz"
    return cand


def save_exploration(exploration: Exploration, path: str | os.PathLike) -> None:
    """Write one exploration ``.npz`` atomically and durably (temp file, fsync, rename, fsync of the folder).

    Raises TypeError (naming ``exploration``) when it is no :class:`Exploration`; nothing is written then.
    """
    if not isinstance(exploration, Exploration):
        raise TypeError(f"exploration: expected an Exploration, got {type(exploration).__name__} {_short(exploration)}")
    arrays: dict[str, Any] = {
        "frames": exploration.frames.astype(np.uint16),
        "positions": exploration.positions.astype(np.float64),
        "timestamps": np.asarray(exploration.timestamps).astype(np.float64),
    }
    if exploration.orientations is not None:
        arrays["orientations"] = exploration.orientations.astype(np.float64)
    if exploration.baseline is not None:
        arrays["baseline"] = exploration.baseline.astype(np.uint16)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write(path, lambda fh: np.savez_compressed(fh, **arrays))


def save_dataset(
    dataset: TactileDataset,
    path: str | os.PathLike,
    *,
    overwrite: bool = False,
    lock_timeout_s: float | None = DEFAULT_TIMEOUT_S,
) -> Path:
    """Write ``dataset`` to directory ``path`` (created if needed), holding the folder's write lock.

    Args:
        dataset: the dataset to write.
        path: target directory; ``dataset.json`` and one ``.npz`` per exploration.
        overwrite: replace an existing ``dataset.json`` (and its files).
            Without it an existing dataset raises FileExistsError. New
            ``.npz`` files never overwrite existing ones (a name in use gets a
            ``-k`` suffix), so a crash mid-save leaves the old dataset intact;
            the old files are removed only after the new index is in place.
        lock_timeout_s: longest wait for another writer, s (None: forever).

    Returns:
        The directory as a Path.

    Raises:
        TypeError: ``dataset`` is no TactileDataset, or its ``meta`` is not
            JSON-serialisable (checked before anything is written).
        DatasetLockedError: another writer held the lock for ``lock_timeout_s``.
    """
    if not isinstance(dataset, TactileDataset):
        raise TypeError(
            f"dataset: expected a TactileDataset (TactileDataset(sensor, objects, explorations)), got "
            f"{type(dataset).__name__} {_short(dataset)}"
        )
    root = Path(path)
    index = root / "dataset.json"
    if index.exists() and not overwrite:
        raise FileExistsError(f"path: {index} exists; pass overwrite=True to replace it")
    dataset.validate()  # explorations, objects and meta (json.dumps) before the first write
    with DatasetLock(root, timeout_s=lock_timeout_s, purpose="save"):
        return _save_locked(dataset, root, overwrite)


def _save_locked(dataset: TactileDataset, root: Path, overwrite: bool) -> Path:
    index = root / "dataset.json"
    if index.exists() and not overwrite:
        raise FileExistsError(f"path: {index} exists; pass overwrite=True to replace it")
    stale: set[str] = set()
    if overwrite and index.exists():
        try:
            stale = {str(entry.get("file", "")) for entry in json.loads(index.read_text()).get("explorations", [])}
        except (OSError, ValueError, AttributeError):
            stale = set()
    entries = []
    names: list[str] = []
    taken: set[str] = set()
    for e in dataset.explorations:
        name = _free_name(root, exploration_filename(e.object_id, e.index), taken)
        taken.add(name)
        names.append(name)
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
    text = _index_text(doc)  # a document json cannot write fails here, before any file is written
    for e, name in zip(dataset.explorations, names):
        save_exploration(e, root / name)
    _write_text(root, text)
    # only now that the new index is in place, remove files it no longer lists
    for name in stale - {e["file"] for e in entries}:
        f = root / name
        if f.is_file() and f.suffix == ".npz" and f.parent == root:
            f.unlink()
    fault_point("stale-removed", index)
    return root


def _index_text(doc: dict) -> str:
    try:
        return json.dumps(doc, indent=2)
    except TypeError as exc:
        raise TypeError(f"meta: must be JSON-serialisable ({exc})") from None
    except (ValueError, RecursionError) as exc:
        raise ValueError(f"meta: must be JSON-serialisable ({exc})") from None


def _write_text(root: Path, text: str) -> None:
    atomic_write(root / "dataset.json", lambda fh: fh.write(text.encode()))


def _write_index(root: Path, doc: dict) -> None:
    _write_text(root, _index_text(doc))


def append_exploration(
    path: str | os.PathLike,
    exploration: Exploration,
    object_name: str,
    sensor: SensorSpec | None = None,
    *,
    lock_timeout_s: float | None = DEFAULT_TIMEOUT_S,
) -> tuple[int, int]:
    """Add one exploration of ``object_name`` to the dataset directory ``path``.

    Creates the dataset if needed (with ``sensor``, default the WTS 0614-34A),
    adds the object if it is new (next free id), and gives the exploration the
    next free index of that object; its own ``object_id``/``index`` are
    ignored. Safe with concurrent writers: ids and indices are allocated
    while holding the folder's write lock. The ``.npz`` is written first, then
    ``dataset.json``, each atomically and durably, so a crash at any point
    leaves the dataset as it was (plus, at worst, an unlisted ``.npz`` that
    loads warn about) or with the exploration added; once this returns, the
    exploration survives a crash or power loss.

    Args:
        path: dataset directory (created if needed).
        exploration: the readings (frames (T, rows, cols) counts, positions (T, 3) mm, ...).
        object_name: the explored object (a non-empty string; added if new).
        sensor: the sensor of a new dataset (a SensorSpec or None), checked
            against an existing one: rows, cols, pitch (to 1e-6 mm) and full
            scale must be the dataset's (the model name may differ).
        lock_timeout_s: longest wait for another writer, s (None: forever).

    Returns:
        (object_id, index) under which the exploration was stored.

    Every argument, the sensor and the exploration's counts (0..full scale)
    are checked before anything is written: a refused call leaves the folder
    as it was.

    Raises:
        TypeError: ``object_name`` is no string, ``sensor`` no SensorSpec or
            ``exploration`` no Exploration.
        ValueError: ``object_name`` is empty; ``sensor`` or the exploration's
            frames (shape, counts above the full scale) or its own sensor
            differ from the dataset's.
        DatasetLockedError: another writer held the lock for ``lock_timeout_s``.
        DatasetFormatError: the existing ``dataset.json`` is invalid.
    """
    if not isinstance(object_name, str):
        raise TypeError(
            f"object_name: expected a non-empty string, got {type(object_name).__name__} {_short(object_name)}"
        )
    if not object_name:
        raise ValueError("object_name: must be a non-empty string")
    if not isinstance(exploration, Exploration):
        raise ValueError(f"exploration: expected an Exploration, got {type(exploration).__name__}")
    if sensor is not None and not isinstance(sensor, SensorSpec):
        raise TypeError(
            f"sensor: expected a SensorSpec or None (e.g. SensorSpec.parse('wts')), got {type(sensor).__name__} "
            f"{_short(sensor)}"
        )
    root = Path(path)
    with DatasetLock(root, timeout_s=lock_timeout_s, purpose="append"):
        return _append_locked(root, exploration, object_name, sensor)


def _append_locked(
    root: Path, exploration: Exploration, object_name: str, sensor: SensorSpec | None
) -> tuple[int, int]:
    index_file = root / "dataset.json"

    def relabel(oid: int, idx: int, target: SensorSpec) -> Exploration:
        e = exploration
        if e.sensor is not None and (msg := _sensor_difference(e.sensor, target)):
            raise ValueError(f"exploration: its sensor {e.sensor.name!r} {msg}, the dataset's is {target.name!r}")
        try:  # checks the counts against the target's full scale
            return Exploration(oid, idx, e.frames, e.positions, e.timestamps, e.orientations, e.baseline, target)
        except ValueError as exc:
            raise ValueError(f"exploration: {exc} (dataset sensor {target.name!r})") from None

    if not index_file.exists():
        target = sensor or SensorSpec()
        ds = TactileDataset(target, [ObjectInfo(1, object_name)], [relabel(1, 0, target)])
        _save_locked(ds, root, overwrite=False)
        return 1, 0
    doc, ds_sensor, objects, entries = _read_index(root)  # validates the index (not every .npz)
    if exploration.frames.shape[1:] != ds_sensor.shape:
        raise ValueError(
            f"exploration: frames have (rows, cols) = {exploration.frames.shape[1:]}, {index_file} says {ds_sensor.shape}"
        )
    if sensor is not None and sensor.shape != ds_sensor.shape:
        raise ValueError(f"sensor: {sensor.shape} taxels, {index_file} says {ds_sensor.shape}")
    if sensor is not None and (msg := _sensor_difference(sensor, ds_sensor)):
        raise ValueError(f"sensor: {sensor.name!r} {msg}; {index_file} says {ds_sensor.to_json()}")
    names = {o.name: o.id for o in objects}
    oid = names.get(object_name, max((o.id for o in objects), default=0) + 1)
    idx = 1 + max((i for (o, i, _) in entries if o == oid), default=-1)
    relabelled = relabel(oid, idx, ds_sensor)  # refuses counts above the full scale before anything is written
    fname = _free_name(root, exploration_filename(oid, idx))  # an orphan of a crashed writer keeps its name
    save_exploration(relabelled, root / fname)
    if object_name not in names:
        doc["objects"].append({"id": oid, "name": object_name})
    doc["explorations"].append({"file": fname, "object_id": oid, "index": idx})
    _write_index(root, doc)
    return oid, idx


def sensor_mismatch(root: str | os.PathLike, sensor: SensorSpec) -> str:
    """Why explorations of ``sensor`` cannot join the dataset at ``root`` ("" when they can, or when there is no
    dataset yet): the check :func:`append_exploration` makes, for callers that want it before recording.

    Raises:
        DatasetFormatError: ``root/dataset.json`` exists but is unreadable.
    """
    root = Path(root)
    if not (root / "dataset.json").is_file():
        return ""
    _, ds_sensor, _, _ = _read_index(root)
    msg = _sensor_difference(sensor, ds_sensor)
    return f"the sensor {sensor.name!r} {msg}; {root / 'dataset.json'} says {ds_sensor.to_json()}" if msg else ""


def _sensor_difference(a: SensorSpec, b: SensorSpec) -> str:
    """How sensor ``a`` differs from ``b`` in rows, cols, pitch (1e-6 mm) or full scale ("" when it does not)."""
    if a.shape != b.shape:
        return f"has {a.shape} taxels, not {b.shape}"
    if any(abs(p - q) > 1e-6 for p, q in zip(a.pitch_mm, b.pitch_mm)):
        return f"has pitch {list(a.pitch_mm)} mm, not {list(b.pitch_mm)}"
    if a.full_scale != b.full_scale:
        return f"has full scale {a.full_scale} counts, not {b.full_scale}"
    return ""


def _fail(where: object, msg: str) -> NoReturn:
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


# deflate expands at most ~1032:1; a member claiming more is corrupt (or a zip bomb)
_MAX_DEFLATE_RATIO = 1100
_MAX_ARRAY_BYTES = 1 << 31  # 2 GiB per array: far above any recording (1 h at 270 frames/s is 163 MB)


def _read_npz(path: Path) -> dict[str, np.ndarray]:
    """The arrays of an ``.npz``, checking every header against the bytes the member holds
    before anything is allocated (a corrupt or hostile file cannot make a load allocate GBs)."""
    import zipfile

    from numpy.lib import format as npformat

    arrays: dict[str, np.ndarray] = {}
    try:
        with zipfile.ZipFile(path) as zf:
            for info in zf.infolist():
                if not info.filename.endswith(".npy"):
                    _fail(path, f"member {info.filename!r} is not an .npy array")
                key = info.filename[:-4]
                limit = min(_MAX_ARRAY_BYTES, _MAX_DEFLATE_RATIO * info.compress_size + 4096)
                if info.compress_type == zipfile.ZIP_STORED:
                    limit = min(limit, info.compress_size)
                if info.file_size > limit:
                    _fail(
                        path,
                        f"array '{key}' claims {info.file_size} bytes from {info.compress_size} stored (corrupt, or above the 2 GiB limit)",
                    )
                with zf.open(info) as fh:
                    version = npformat.read_magic(fh)
                    if version == (1, 0):
                        shape, _, dtype = npformat.read_array_header_1_0(fh)
                    elif version in ((2, 0), (3, 0)):
                        shape, _, dtype = npformat.read_array_header_2_0(fh)
                    else:
                        _fail(path, f"array '{key}' has unknown .npy version {version}")
                    if dtype.hasobject:
                        _fail(
                            path, f"array '{key}' holds Python objects (dtype {dtype}); only numeric arrays are allowed"
                        )
                    nbytes = int(np.prod(shape, dtype=object)) * dtype.itemsize
                    if nbytes != info.file_size - fh.tell():
                        _fail(
                            path,
                            f"array '{key}': header says shape {shape} of {dtype} ({nbytes} bytes), the file holds {info.file_size - fh.tell()}",
                        )
                with zf.open(info) as fh:
                    arrays[key] = npformat.read_array(fh, allow_pickle=False)
    except DatasetFormatError:
        raise
    except Exception as exc:  # noqa: BLE001 - corrupt zip, bad CRC, bad header, truncated data, ...
        _fail(path, f"cannot read as .npz ({type(exc).__name__}: {str(exc)[:200]})")
    return arrays


def load_exploration(
    path: str | os.PathLike, object_id: int, index: int, sensor: SensorSpec | None = None
) -> Exploration:
    """Read one exploration ``.npz``; errors name the file and the array.

    With ``sensor``, the frames must have its (rows, cols) and every count
    (frames and baseline) must be <= its full scale.
    """
    path = Path(path)
    if not path.is_file():
        _fail(path, "file is missing")
    arrays = _read_npz(path)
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
    _check_real(path, "positions", pos)
    if not np.all(np.isfinite(pos)):
        _fail(path, "array 'positions' contains NaN or infinite values")
    ts = arrays["timestamps"]
    if ts.shape != (T,):
        _fail(path, f"array 'timestamps' must have shape ({T},), got {ts.shape}")
    _check_real(path, "timestamps", ts)
    if not np.all(np.isfinite(ts)):
        _fail(path, "array 'timestamps' contains NaN or infinite values")
    q = arrays.get("orientations")
    if q is not None:
        if q.shape != (T, 4):
            _fail(path, f"array 'orientations' must have shape ({T}, 4), got {q.shape}")
        _check_real(path, "orientations", q)
    b = arrays.get("baseline")
    if b is not None and b.shape != frames.shape[1:]:
        _fail(path, f"array 'baseline' must have shape {frames.shape[1:]}, got {b.shape}")
    if b is not None and not np.issubdtype(b.dtype, np.integer):
        _fail(path, f"array 'baseline' must be integer counts (uint16), got dtype {b.dtype}")
    if sensor is not None and frames.size and frames.max() > sensor.full_scale:
        _fail(
            path, f"array 'frames' has values up to {frames.max()}, above the sensor's full scale {sensor.full_scale}"
        )
    if sensor is not None and b is not None and b.size and b.max() > sensor.full_scale:
        _fail(path, f"array 'baseline' has values up to {b.max()}, above the sensor's full scale {sensor.full_scale}")
    try:
        return Exploration(object_id, index, frames, pos, ts, q, b)
    except (ValueError, TypeError) as exc:
        _fail(path, str(exc))


def _check_real(path: Path, name: str, arr: np.ndarray) -> None:
    if not (np.issubdtype(arr.dtype, np.integer) or np.issubdtype(arr.dtype, np.floating)) or arr.dtype == np.bool_:
        _fail(path, f"array '{name}' must hold real numbers, got dtype {arr.dtype}")


def _is_int(v) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def _read_index(root: Path) -> tuple[dict, SensorSpec, list[ObjectInfo], list[tuple[int, int, str]]]:
    """Parse and validate ``root/dataset.json``: (document, sensor, objects, [(object_id, index, file)])."""
    index = root / "dataset.json"
    if not index.is_file():
        _fail(index, "file is missing (not an iclap-tactile dataset directory)")
    try:
        raw = index.read_bytes()
    except OSError as exc:
        _fail(index, f"cannot read ({exc})")
    try:
        doc = json.loads(raw.decode("utf-8"))
    except UnicodeDecodeError as exc:
        _fail(index, f"not UTF-8 text ({exc})")
    except (ValueError, RecursionError) as exc:
        _fail(index, f"invalid JSON ({str(exc)[:200]})")
    if not isinstance(doc, dict):
        _fail(index, "top level must be a JSON object")
    if doc.get("format") != FORMAT_NAME:
        _fail(index, f"field 'format' must be {FORMAT_NAME!r}, got {_short(doc.get('format'))}")
    if not _is_int(doc.get("version")) or doc.get("version") != FORMAT_VERSION:
        _fail(
            index,
            f"field 'version': unknown format version {_short(doc.get('version'))} (this library reads version {FORMAT_VERSION})",
        )
    sensor = _parse_sensor(doc, index)
    objs = doc.get("objects")
    if not isinstance(objs, list):
        _fail(index, "field 'objects' is missing or not a list")
    objects = []
    for i, o in enumerate(objs):
        if not isinstance(o, dict) or "id" not in o or "name" not in o:
            _fail(index, f"field 'objects[{i}]' must be {{'id': int, 'name': str}}, got {_short(o)}")
        if not _is_int(o["id"]):
            _fail(index, f"field 'objects[{i}].id' must be an integer, got {_short(o['id'])}")
        if not isinstance(o["name"], str):
            _fail(index, f"field 'objects[{i}].name' must be a string, got {_short(o['name'])}")
        objects.append(ObjectInfo(o["id"], o["name"]))
    ids = [o.id for o in objects]
    if len(set(ids)) != len(ids):
        _fail(index, f"field 'objects': duplicate object ids {sorted({i for i in ids if ids.count(i) > 1})[:10]}")
    exps_doc = doc.get("explorations")
    if not isinstance(exps_doc, list):
        _fail(index, "field 'explorations' is missing or not a list")
    entries: list[tuple[int, int, str]] = []
    seen: dict[tuple[int, int], int] = {}
    listed: set[str] = set()
    id_set = set(ids)
    for i, entry in enumerate(exps_doc):
        if not isinstance(entry, dict):
            _fail(index, f"field 'explorations[{i}]' must be an object")
        for key in ("file", "object_id", "index"):
            if key not in entry:
                _fail(index, f"field 'explorations[{i}].{key}' is missing")
        oid, idx, fname = entry["object_id"], entry["index"], entry["file"]
        if not _is_int(oid) or not _is_int(idx):
            _fail(index, f"field 'explorations[{i}]': object_id and index must be integers")
        if oid not in id_set:
            _fail(index, f"field 'explorations[{i}].object_id' = {oid} is not in 'objects' (ids {ids[:20]})")
        if (oid, idx) in seen:
            _fail(
                index,
                f"field 'explorations[{i}]': duplicate (object_id, index) = ({oid}, {idx}), also at explorations[{seen[(oid, idx)]}]",
            )
        seen[(oid, idx)] = i
        if not isinstance(fname, str) or not fname or "\0" in fname:
            _fail(index, f"field 'explorations[{i}].file' must be a file name, got {_short(fname)}")
        if Path(fname).is_absolute() or ".." in Path(fname).parts or Path(fname).drive:
            _fail(index, f"field 'explorations[{i}].file' must be a relative path inside the dataset, got {fname!r}")
        if fname in listed:
            _fail(index, f"field 'explorations[{i}].file': {fname!r} is listed twice")
        listed.add(fname)
        entries.append((oid, idx, fname))
    return doc, sensor, objects, entries


def _short(value, n: int = 80) -> str:
    text = repr(value)
    return text if len(text) <= n else text[:n] + "..."


def orphan_files(path: str | os.PathLike) -> list[str]:
    """``.npz`` files of dataset folder ``path`` that its ``dataset.json`` does not list (sorted names)."""
    root = Path(path)
    _, _, _, entries = _read_index(root)
    listed = {f for (_, _, f) in entries}
    return sorted(p.name for p in root.glob("*.npz") if p.name not in listed)


def load_dataset(path: str | os.PathLike, *, strict_files: bool = False) -> TactileDataset:
    """Read a dataset directory written by :func:`save_dataset` or a recorder.

    Args:
        path: directory holding ``dataset.json`` (or the path of that file).
        strict_files: raise when the directory holds ``.npz`` files that the
            index does not list (an interrupted writer or a hand-edited
            dataset); by default they are reported with an
            :class:`OrphanFilesWarning` and the listed explorations load.

    Returns:
        The TactileDataset. Raises DatasetFormatError naming file and field.
    """
    root = Path(path)
    if root.is_file() and root.name == "dataset.json":
        root = root.parent
    doc, sensor, objects, entries = _read_index(root)
    explorations = [load_exploration(root / fname, oid, idx, sensor) for (oid, idx, fname) in entries]
    listed = {f for (_, _, f) in entries}
    extra = sorted(p.name for p in root.glob("*.npz") if p.name not in listed)
    if extra and strict_files:
        _fail(root, f"extra files not listed in dataset.json 'explorations': {extra}")
    if extra:
        warnings.warn(
            OrphanFilesWarning(
                f"{root}: {len(extra)} .npz file(s) not listed in dataset.json, ignored (left by an interrupted write?): "
                f"{extra[:10]}{' ...' if len(extra) > 10 else ''}; `iclap check {root} --repair` moves them to {root / 'orphans'}"
            ),
            stacklevel=2,
        )
    meta = doc.get("meta", {})
    return TactileDataset(sensor, objects, explorations, meta if isinstance(meta, dict) else {})
