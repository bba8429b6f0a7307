"""Import a folder of tactile images (PNG, JPEG, 16-bit PNG, NPY) as explorations.

Layout of ``DIR``::

    DIR/<object name>/<frame files>                  one exploration per object folder
    DIR/<object name>/<exploration>/<frame files>    one exploration per subfolder (sorted by name)

Frames are read in natural order of their file names (``f2`` before
``f10``). Each file is one contact reading: a single-channel image whose
pixel (r, c) is taxel (r, c) in counts (8-bit, 16-bit PNG, or an integer
``.npy`` array (rows, cols)). A 3-channel image is accepted only when its
channels are equal (a grey image saved as RGB); a colour-mapped picture is
refused, since its colours are not counts. A file named ``baseline.*`` in an
exploration folder is that exploration's idle-load frame, not a reading.

Flat object folders can be split into several explorations by ``group``:
``"folder"`` (default: one exploration per folder), ``"count:N"`` (N
consecutive frames each), ``"prefix"`` (the file name up to its last ``_``
or ``-``, e.g. ``e01_0003.png`` -> ``e01``) or ``"regex:PATTERN"`` (group 1 of
the pattern, matched against the file name).

Positions (optional CSV with a header): columns ``file`` (path relative to
``DIR``, ``/`` separated), ``x``, ``y``, ``z`` (mm), optionally ``qw``, ``qx``,
``qy``, ``qz`` and ``t`` (s). Without it every reading is at (0, 0, 0) mm
(only tactile-only methods are meaningful; the report says so); without a
``t`` column the timestamps are ``frame number * period_s``.
"""

from __future__ import annotations

import csv
import os
import re
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ..dataset import Exploration, SensorSpec
from .common import (
    ImportedExploration,
    ImportFormatError,
    ImportReport,
    check_against,
    counts_array,
    fail,
    sensor_from_data,
    sensor_from_options,
    write_explorations,
)

__all__ = ["import_images", "read_image", "IMAGE_SUFFIXES"]

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".npy", ".tif", ".tiff", ".pgm")
_BASELINE_STEM = "baseline"


def _natural_key(name: str):
    return [int(t) if t.isdigit() else t.lower() for t in re.split(r"(\d+)", name)]


MAX_FRAME_BYTES = 16 << 20  # a tactile frame is kilobytes; refuse larger .npy headers before allocating


def _check_npy_header(path: Path) -> None:
    """Refuse a .npy whose header declares an array larger than MAX_FRAME_BYTES or than the file holds (no allocation)."""
    from numpy.lib import format as npformat

    try:
        with open(path, "rb") as fh:
            version = npformat.read_magic(fh)
            hlen_bytes = fh.read(2 if version == (1, 0) else 4)
            hlen = int.from_bytes(hlen_bytes, "little")
            if len(hlen_bytes) < 2 or hlen > 10000 or 8 + len(hlen_bytes) + hlen > path.stat().st_size:
                fail(path, f"cannot read as .npy (header length {hlen} bytes does not fit the file)")
            fh.seek(8)
            if version == (1, 0):
                shape, _, dtype = npformat.read_array_header_1_0(fh, max_header_size=10000)
            elif version in ((2, 0), (3, 0)):
                shape, _, dtype = npformat.read_array_header_2_0(fh, max_header_size=10000)
            else:
                fail(path, f"cannot read as .npy (unknown format version {version})")
            offset = fh.tell()
    except ImportFormatError:
        raise
    except Exception as exc:
        fail(path, f"cannot read as .npy ({type(exc).__name__}: {exc})")
    if dtype.hasobject:
        fail(path, f"field 'array': expected integer counts, got dtype {dtype}")
    nbytes = int(np.prod(shape, dtype=object)) * dtype.itemsize
    if nbytes > MAX_FRAME_BYTES:
        fail(
            path,
            f"field 'array': the header declares shape {shape} ({nbytes / 2**20:.0f} MiB), more than a tactile frame ({MAX_FRAME_BYTES >> 20} MiB at most)",
        )
    if nbytes > path.stat().st_size - offset:
        fail(
            path,
            f"truncated .npy: the header declares shape {shape} ({nbytes} bytes of data), the file holds {path.stat().st_size - offset}",
        )


def read_image(path: str | os.PathLike) -> tuple[np.ndarray, int]:
    """One tactile image file -> ((rows, cols) integer counts, natural full scale of its type).

    PNG/JPEG/TIFF via OpenCV (unchanged depth: 8-bit -> 255, 16-bit -> 65535),
    ``.npy`` via numpy (integer dtype; full scale 65535, or 255 for uint8).
    Raises ImportFormatError naming the file.
    """
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix == ".npy":
        _check_npy_header(path)
        try:
            a = np.load(path, allow_pickle=False)
        except Exception as exc:
            fail(path, f"cannot read as .npy ({type(exc).__name__}: {exc})")
        if a.ndim != 2:
            fail(path, f"field 'array': expected a 2-D (rows, cols) array, got shape {a.shape}")
        if np.issubdtype(a.dtype, np.floating):
            if not np.all(np.isfinite(a)) or np.any(a != np.round(a)):
                fail(path, "field 'array': float values that are not whole counts (NaN, inf or fractions); save counts")
        elif not np.issubdtype(a.dtype, np.integer):
            fail(path, f"field 'array': expected integer counts, got dtype {a.dtype}")
        return a, 255 if a.dtype == np.uint8 else 65535
    import cv2

    a = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if a is None:
        fail(path, "cannot decode the image (corrupted or not an image)")
    if a.ndim == 3:
        if a.shape[2] == 4:
            a = a[:, :, :3]
        if a.shape[2] == 1:
            a = a[:, :, 0]
        elif np.all(a == a[:, :, :1]):
            a = a[:, :, 0]
        else:
            fail(
                path,
                "field 'channels': a colour image; tactile frames must be single-channel counts (grey), not a colour-mapped picture",
            )
    if a.dtype not in (np.uint8, np.uint16):
        fail(path, f"field 'depth': expected an 8- or 16-bit image, got dtype {a.dtype}")
    return a, 255 if a.dtype == np.uint8 else 65535


def _group_files(files: list[Path], rule: str, where: Path) -> list[tuple[str, list[Path]]]:
    if rule == "folder":
        return [(where.name, files)]
    if rule.startswith("count:"):
        try:
            n = int(rule.split(":", 1)[1])
        except ValueError:
            n = 0
        if n < 1:
            raise ValueError(f"group: 'count:N' needs a positive N, got {rule!r}")
        return [(f"{where.name}[{i}:{i + n}]", files[i : i + n]) for i in range(0, len(files), n)]
    if rule == "prefix" or rule.startswith("regex:"):
        pat = re.compile(rule.split(":", 1)[1]) if rule.startswith("regex:") else re.compile(r"^(.*)[_-][^_-]*$")
        groups: dict[str, list[Path]] = {}
        for f in files:
            m = pat.search(f.stem if rule == "prefix" else f.name)
            if not m or not m.groups():
                fail(f, f"field 'file name': does not match the grouping rule {rule!r}")
            groups.setdefault(m.group(1), []).append(f)
        return [(f"{where.name}/{k}*", groups[k]) for k in sorted(groups, key=_natural_key)]
    raise ValueError(f"group: expected 'folder', 'count:N', 'prefix' or 'regex:PATTERN', got {rule!r}")


def _read_positions(path: Path) -> dict[str, dict]:
    try:
        fh = open(path, newline="", encoding="utf-8-sig")  # "CSV UTF-8" of spreadsheets starts with a BOM
    except OSError as exc:
        fail(path, f"cannot open ({exc})")
    with fh:
        reader = csv.DictReader(fh)
        cols = [c.strip() for c in (reader.fieldnames or [])]
        for need in ("file", "x", "y", "z"):
            if need not in cols:
                fail(path, f"column '{need}' is missing (have {cols}); expected file,x,y,z[,qw,qx,qy,qz][,t]")
        has_q = all(c in cols for c in ("qw", "qx", "qy", "qz"))
        out: dict[str, dict] = {}
        for line, row in enumerate(reader, start=2):
            row = {k.strip(): (v or "").strip() for k, v in row.items() if k is not None}
            rec: dict[str, Any] = {}
            try:
                rec["p"] = [float(row[c]) for c in ("x", "y", "z")]
                if has_q:
                    rec["q"] = [float(row[c]) for c in ("qw", "qx", "qy", "qz")]
                if "t" in cols and row.get("t", "") != "":
                    rec["t"] = float(row["t"])
            except ValueError as exc:
                fail(path, f"line {line}: not a number ({exc})")
            if not np.all(np.isfinite(rec["p"])):
                fail(path, f"line {line}: column 'x'/'y'/'z' is NaN or infinite")
            key = row["file"].replace("\\", "/")
            if key in out:
                fail(path, f"line {line}: file {key!r} is listed twice")
            out[key] = rec
    return out


def import_images(
    source: str | os.PathLike,
    out: str | os.PathLike | None = None,
    *,
    sensor: SensorSpec | str | None = None,
    rows: int | None = None,
    cols: int | None = None,
    pitch_mm: float | Sequence[float] | None = None,
    full_scale: int | None = None,
    positions: str | os.PathLike | None = None,
    group: str = "folder",
    period_s: float = 0.2,
    objects: list[str] | None = None,
) -> ImportReport:
    """Read tactile image folders (module docstring) and, with ``out``, append them to a dataset.

    Args:
        source: the ``DIR`` holding one folder per object.
        out: dataset directory to create or append to (None: read only).
        sensor: a SensorSpec or ``"ROWSxCOLS@PITCH"``; or give ``rows``,
            ``cols``, ``pitch_mm`` (mm, one number or (dx, dy)) and
            ``full_scale`` (counts). Left out: rows/cols from the first
            image, the pitch and full scale of the dataset at ``out`` if it
            exists; else ``pitch_mm`` is required and the full scale is that
            of the image type (255 for 8-bit, 65535 for 16-bit / npy).
        positions: optional CSV path (module docstring).
        group: how flat object folders become explorations (module docstring).
        period_s: time between frames when there are no timestamps, s.
        objects: import only these object folders (default all).

    Returns:
        :class:`ImportReport`; nothing is written when an error is raised
        (every file is read and checked first). Raises ImportFormatError
        naming the file and the field.
    """
    root = Path(source)
    if not root.is_dir():
        raise ImportFormatError(f"{root}: not a directory (expected one folder per object)")
    if not (np.isfinite(period_s) and period_s > 0):
        raise ValueError(f"period_s: expected a positive number of seconds, got {period_s!r}")
    spec = sensor_from_options(sensor, rows, cols, pitch_mm, full_scale)
    existing = None
    if out is not None and (Path(out) / "dataset.json").is_file():
        from .common import dataset_sensor

        existing = dataset_sensor(out)
    pos_path = Path(positions) if positions is not None else None
    pos = _read_positions(pos_path) if pos_path is not None else None
    skipped: list[tuple[str, str]] = []
    units: list[tuple[str, str, list[Path], Path | None]] = []  # (object, source label, files, baseline)
    for obj_dir in sorted((p for p in root.iterdir()), key=lambda p: _natural_key(p.name)):
        if obj_dir.name.startswith("."):
            continue
        if not obj_dir.is_dir():
            skipped.append((str(obj_dir), "not an object folder (a file at the top level)"))
            continue
        if objects is not None and obj_dir.name not in objects:
            skipped.append((str(obj_dir), "object not selected"))
            continue
        entries = sorted(
            (p for p in obj_dir.iterdir() if not p.name.startswith(".")), key=lambda p: _natural_key(p.name)
        )
        subdirs = [p for p in entries if p.is_dir()]
        flat = [p for p in entries if p.is_file()]
        if subdirs:
            for f in flat:
                skipped.append((str(f), "a file beside exploration subfolders"))
            for sd in subdirs:
                files, base = _frame_files(sd, skipped)
                if files:
                    units.append((obj_dir.name, str(sd), files, base))
                else:
                    skipped.append((str(sd), "no frame files"))
        else:
            files, base = _frame_files(obj_dir, skipped)
            if not files:
                skipped.append((str(obj_dir), "no frame files"))
                continue
            for label, fs in _group_files(files, group, obj_dir):
                units.append((obj_dir.name, str(root / label) if group != "folder" else str(obj_dir), fs, base))
    if not units:
        raise ImportFormatError(
            f"{root}: no tactile frames found (expected DIR/<object>/[<exploration>/]*{{{','.join(IMAGE_SUFFIXES)}}})"
        )
    notes = []
    report = None
    shape: Any = None
    natural: Any = None
    read: list[Any] = []  # (object, label, files, frames, baseline)
    for obj, label, files, base in units:
        frames: Any = []  # a list of frames here, a stacked array below
        for f in files:
            a, nat = read_image(f)
            if shape is None:
                shape, natural = a.shape, nat
            if a.shape != shape:
                fail(f, f"field 'shape': {a.shape} taxels, the first frame ({units[0][2][0]}) has {shape}")
            frames.append(a)
        b = None
        if base is not None:
            b, _ = read_image(base)
            if b.shape != shape:
                fail(base, f"field 'shape': baseline {b.shape}, frames {shape}")
        read.append((obj, label, files, np.stack(frames), b))
    if spec is None:
        spec, note = sensor_from_data(
            shape,
            pitch_mm,
            full_scale,
            natural,
            existing=existing,
            out=out,
            origin="read from the first image",
            no_pitch="cannot be read from images",
        )
        notes.append(note)
    if tuple(shape) != spec.shape:
        fail(units[0][2][0], f"field 'shape': {tuple(shape)} taxels, the sensor says {spec.shape}")
    if out is not None:
        spec = check_against(spec, out)
    report = ImportReport(spec, skipped=skipped, notes=notes)
    used_pos: set[str] = set()
    for obj, label, files, frames, b in read:
        if frames.max() > spec.full_scale:
            _over(files, frames, spec)
        frames = counts_array(frames, Path(label), "frames", spec.full_scale)
        if b is not None:
            b = counts_array(b, Path(label), "baseline", spec.full_scale)
        T = len(files)
        if pos is not None:
            p, q, t = np.zeros((T, 3)), None, np.arange(T) * period_s
            qs, ts = [], []
            for i, f in enumerate(files):
                key = f.relative_to(root).as_posix()
                if key not in pos:
                    fail(pos_path, f"column 'file': no row for {key!r}")
                used_pos.add(key)
                p[i] = pos[key]["p"]
                qs.append(pos[key].get("q"))
                ts.append(pos[key].get("t"))
            if all(v is not None for v in qs):
                q = np.asarray(qs, dtype=np.float64)
                q = q / np.linalg.norm(q, axis=1, keepdims=True)
            if all(v is not None for v in ts):
                t = np.asarray(ts, dtype=np.float64)
        else:
            p, q, t = np.zeros((T, 3)), None, np.arange(T) * period_s
        try:
            e = Exploration(0, 0, frames, p, t, q, b)
        except ValueError as exc:
            raise ImportFormatError(f"{label}: {exc}") from None
        report.explorations.append(ImportedExploration(obj, e, f"{label} ({T} files)"))
    if pos is None:
        report.notes.append(
            "no positions CSV: every reading is at (0, 0, 0) mm, so only tactile-only methods (BoW) are meaningful"
        )
    else:
        for key in sorted(set(pos) - used_pos):
            report.skipped.append((f"{positions}: row for {key!r}", "no such frame file was imported"))
    if out is not None:
        write_explorations(report, out)
    return report


def _over(files, frames, spec):
    i = int(np.argmax(frames.reshape(len(files), -1).max(axis=1)))
    fail(files[i], f"field 'counts': value {frames[i].max()} above the sensor's full scale {spec.full_scale}")


def _frame_files(folder: Path, skipped: list) -> tuple[list[Path], Path | None]:
    files, base = [], None
    for p in sorted(folder.iterdir(), key=lambda p: _natural_key(p.name)):
        if p.name.startswith("."):
            continue
        if p.is_dir():
            skipped.append((str(p), "a folder inside an exploration folder"))
            continue
        if p.suffix.lower() not in IMAGE_SUFFIXES:
            skipped.append(
                (str(p), f"not a frame file (suffix {p.suffix or 'none'}; frames are {', '.join(IMAGE_SUFFIXES)})")
            )
            continue
        if p.stem.lower() == _BASELINE_STEM:
            base = p
            continue
        files.append(p)
    return files, base
