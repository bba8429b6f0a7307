"""Import a CSV file of readings, one row per contact reading.

Columns (names given as options; a header line is required):

* taxels: ``taxels`` is a list of column names, a glob such as ``"t*"``
  (natural order: ``t2`` before ``t10``) or a range ``"FIRST:LAST"`` of
  consecutive columns; rows * cols of them, row-major (taxel (r, c) is
  column r * cols + c);
* position: three columns (default ``x,y,z``), in mm times
  ``position_scale`` (1000 for metres);
* optional orientation: four columns (w, x, y, z) of a unit quaternion;
* optional timestamp (s), object name and exploration columns. Without an
  object column every row belongs to ``object_name``; without an
  exploration column each object's rows are one exploration, split where
  consecutive timestamps are more than ``split_gap_s`` apart (if given).

A row with a missing or non-numeric value is refused (file, line and column
named), unless ``skip_bad_rows``: then it is left out and listed in the
report.
"""

from __future__ import annotations

import csv as _csv
import fnmatch
import math
import os
import re
from collections.abc import Sequence
from numbers import Real
from pathlib import Path

import numpy as np

from ..dataset import Exploration, SensorSpec
from .common import (
    ImportedExploration,
    ImportFormatError,
    ImportReport,
    check_against,
    fail,
    sensor_from_options,
    write_explorations,
)

__all__ = ["import_csv", "resolve_columns"]


def _natural_key(name: str):
    return [int(t) if t.isdigit() else t.lower() for t in re.split(r"(\d+)", name)]


def resolve_columns(spec: str | Sequence[str], header: list[str], where: object, what: str) -> list[str]:
    """Column names from a list, a glob (``"t*"``) or a ``"FIRST:LAST"`` range of ``header``."""
    if isinstance(spec, (list, tuple)):
        names = [str(c) for c in spec]
    elif isinstance(spec, str) and ":" in spec and not any(ch in spec for ch in "*?["):
        a, b = spec.split(":", 1)
        for c in (a, b):
            if c not in header:
                fail(where, f"column '{c}' (of {what} range {spec!r}) is not in the header")
        i, j = header.index(a), header.index(b)
        if j < i:
            fail(where, f"{what} range {spec!r}: '{b}' comes before '{a}' in the header")
        names = header[i : j + 1]
    elif isinstance(spec, str) and any(ch in spec for ch in "*?["):
        names = sorted((c for c in header if fnmatch.fnmatchcase(c, spec)), key=_natural_key)
        if not names:
            fail(
                where,
                f"no column matches the {what} pattern {spec!r} (header: {header[:12]}{'...' if len(header) > 12 else ''})",
            )
    elif isinstance(spec, str):
        names = [c.strip() for c in spec.split(",")]
    else:
        raise ValueError(f"{what}: expected column names, a glob or 'FIRST:LAST', got {spec!r}")
    for c in names:
        if c not in header:
            fail(where, f"column '{c}' ({what}) is not in the header")
    return names


def _spec(columns: str | Sequence[str]) -> str | list[str]:
    """A column spec as :func:`resolve_columns` takes it: a string as it is (a comma list, glob or range), else a list."""
    return columns if isinstance(columns, str) else list(columns)


def import_csv(
    source: str | os.PathLike,
    out: str | os.PathLike | None = None,
    *,
    taxels: str | Sequence[str] = "t*",
    sensor: SensorSpec | str | None = None,
    rows: int | None = None,
    cols: int | None = None,
    pitch_mm: float | Sequence[float] | None = None,
    full_scale: int | None = None,
    position_columns: str | Sequence[str] = ("x", "y", "z"),
    orientation_columns: str | Sequence[str] | None = None,
    timestamp_column: str | None = None,
    object_column: str | None = None,
    object_name: str | None = None,
    exploration_column: str | None = None,
    baseline_column: str | None = None,
    position_scale: float = 1.0,
    split_gap_s: float | None = None,
    skip_bad_rows: bool = False,
    delimiter: str = ",",
) -> ImportReport:
    """Read a readings CSV (module docstring) and, with ``out``, append it to a dataset.

    Args:
        source: the CSV file.
        out: dataset directory to create or append to (None: read only).
        taxels: taxel columns (list, glob or ``"FIRST:LAST"``).
        sensor / rows, cols, pitch_mm, full_scale: the sensor (as for
            :func:`~iclap_torch.data.importers.import_images`); when
            appending, the dataset's sensor is used if none is given.
        position_columns: three column names (x, y, z): a list, ``"x,y,z"``, a glob or ``"FIRST:LAST"``.
        orientation_columns: four column names (w, x, y, z) in the same forms, or None.
        timestamp_column: time column (s) or None (row number * 0.2 s).
        object_column / object_name: object per row, or one name for all rows.
        exploration_column: exploration label per row (any text) or None.
        baseline_column: a 0/1 column marking idle-load rows: they are
            averaged into the exploration's baseline, not readings.
        position_scale: factor to mm, > 0 (1000 if the positions are in metres).
        split_gap_s: without an exploration column, start a new exploration
            after a time gap larger than this (s, > 0), or None.
        skip_bad_rows: leave out (and report) rows with missing or
            non-numeric values instead of refusing the file.
        delimiter: CSV delimiter.

    Returns:
        :class:`ImportReport` (nothing written when an error is raised).
    """
    path = Path(source)
    if not path.is_file():
        raise ImportFormatError(f"{path}: file is missing")
    if (object_column is None) == (object_name is None):
        raise ValueError(
            "object_column / object_name: give exactly one (a column of object names, or one name for every row)"
        )
    if object_name is not None and not isinstance(object_name, str):
        raise TypeError(f"object_name: expected a non-empty string, got {type(object_name).__name__} {object_name!r}")
    if object_name is not None and not object_name:
        raise ValueError("object_name: must be a non-empty string")
    if isinstance(position_scale, bool) or not isinstance(position_scale, Real) or not 0 < position_scale < math.inf:
        raise ValueError(f"position_scale: expected a positive finite factor to mm, got {position_scale!r}")
    if split_gap_s is not None and (
        isinstance(split_gap_s, bool) or not isinstance(split_gap_s, Real) or not 0 < split_gap_s < math.inf
    ):
        raise ValueError(f"split_gap_s: expected a positive finite gap in s or None, got {split_gap_s!r}")
    try:
        fh = open(path, newline="", encoding="utf-8-sig")  # UTF-8 (a leading BOM, as Excel writes, is dropped)
    except OSError as exc:
        raise ImportFormatError(f"{path}: cannot open ({exc})") from None
    with fh:
        reader = _csv.reader(fh, delimiter=delimiter)
        try:
            header = [h.strip() for h in next(reader)]
        except StopIteration:
            fail(path, "empty file (no header line)")
        except _csv.Error as exc:
            fail(path, f"line 1: not CSV ({exc})")
        except UnicodeDecodeError as exc:
            fail(path, f"line 1: not UTF-8 text ({exc})")
        twice = sorted({c for c in header if c and header.count(c) > 1})
        if twice:  # a name would stand for its first column only: the others' values read wrong
            fail(path, f"line 1: column name(s) {twice} appear more than once in the header")
        tax = resolve_columns(taxels, header, path, "taxels")
        pcols = resolve_columns(_spec(position_columns), header, path, "position")
        if len(pcols) != 3:
            raise ValueError(f"position_columns: expected 3 names (x, y, z), got {pcols}")
        qcols = (
            resolve_columns(_spec(orientation_columns), header, path, "orientation") if orientation_columns else None
        )
        if qcols is not None and len(qcols) != 4:
            raise ValueError(f"orientation_columns: expected 4 names (w, x, y, z), got {qcols}")
        extra = {
            "timestamp": timestamp_column,
            "object": object_column,
            "exploration": exploration_column,
            "baseline": baseline_column,
        }
        for what, c in extra.items():
            if c is not None and c not in header:
                fail(
                    path, f"column '{c}' ({what}) is not in the header {header[:12]}{'...' if len(header) > 12 else ''}"
                )
        spec = sensor_from_options(sensor, rows, cols, pitch_mm, full_scale)
        if spec is None and out is not None and (Path(out) / "dataset.json").is_file():
            from .common import dataset_sensor

            spec = dataset_sensor(out)
        if spec is None:
            raise ValueError(
                "sensor: give the sensor (sensor='ROWSxCOLS@PITCH' or rows, cols, pitch_mm) to read taxel columns"
            )
        if len(tax) != spec.rows * spec.cols:
            fail(
                path,
                f"taxel columns: {len(tax)} columns match {taxels!r}, the sensor has {spec.rows} x {spec.cols} = {spec.rows * spec.cols} taxels",
            )
        if out is not None:
            spec = check_against(spec, out)
        idx = {c: header.index(c) for c in header}
        ti, pi = [idx[c] for c in tax], [idx[c] for c in pcols]
        qi = None if qcols is None else [idx[c] for c in qcols]
        skipped: list[tuple[str, str]] = []
        recs = []  # (key, frame, pos, quat, t, is_baseline)
        line = 1
        for row in _rows(reader, path):
            line += 1
            if not row or all(not v.strip() for v in row):
                continue
            try:
                if len(row) != len(header):
                    raise _Bad(f"{len(row)} fields, the header has {len(header)}")
                frame = _nums(row, ti, tax, header)
                pos = _nums(row, pi, pcols, header) * float(position_scale)
                quat = None if qi is None else _nums(row, qi, qcols, header)
                t = (
                    float(_nums(row, [idx[timestamp_column]], [timestamp_column], header)[0])
                    if timestamp_column
                    else None
                )
                is_base = _flag(row[idx[baseline_column]], baseline_column) if baseline_column else False
            except (_Bad, ValueError) as exc:
                if skip_bad_rows:
                    skipped.append((f"{path} line {line}", str(exc)))
                    continue
                fail(path, f"line {line}: {exc}")
            if np.any(frame < 0) or np.any(frame > spec.full_scale) or np.any(frame != np.round(frame)):
                bad = tax[int(np.flatnonzero((frame < 0) | (frame > spec.full_scale) | (frame != np.round(frame)))[0])]
                msg = f"column '{bad}': {frame[tax.index(bad)]:g} is not a count in 0..{spec.full_scale}"
                if skip_bad_rows:
                    skipped.append((f"{path} line {line}", msg))
                    continue
                fail(path, f"line {line}: {msg}")
            obj = row[idx[object_column]].strip() if object_column else object_name
            if not obj:
                fail(path, f"line {line}: column '{object_column}' is empty")
            ex = row[idx[exploration_column]].strip() if exploration_column else ""
            recs.append(((obj, ex), frame, pos, quat, t, is_base, line))
    if not recs:
        fail(path, "no readings (no data rows)")
    groups: dict[tuple[str, str], list] = {}
    for r in recs:
        groups.setdefault(r[0], []).append(r)
    report = ImportReport(spec, skipped=skipped)
    for (obj, ex), rs in groups.items():
        parts = [rs]
        if not exploration_column and split_gap_s is not None and timestamp_column:
            parts, cur = [], [rs[0]]
            for a, b in zip(rs, rs[1:]):
                if b[4] - a[4] > float(split_gap_s):
                    parts.append(cur)
                    cur = []
                cur.append(b)
            parts.append(cur)
        for part in parts:
            base = [r for r in part if r[5]]
            reads = [r for r in part if not r[5]]
            label = f"{path} lines {part[0][6]}-{part[-1][6]}" + (f" (exploration {ex!r})" if ex else "")
            if not reads:
                skipped.append((label, "only baseline rows, no readings"))
                continue
            T = len(reads)
            frames = np.stack([r[1] for r in reads]).reshape(T, spec.rows, spec.cols)
            b = None
            if base:
                b = np.clip(np.rint(np.mean([r[1] for r in base], axis=0)), 0, 65535).reshape(spec.rows, spec.cols)
            times = np.array([r[4] for r in reads], dtype=np.float64) if timestamp_column else np.arange(T) * 0.2
            q = None
            if qi is not None:
                q = np.stack([r[3] for r in reads])
                n = np.linalg.norm(q, axis=1)
                if np.any(~np.isfinite(n)) or np.any(n < 1e-9):
                    fail(path, f"{label}: orientation columns {qcols} hold a zero or invalid quaternion")
                q = q / n[:, None]
            try:
                e = Exploration(
                    0,
                    0,
                    frames.astype(np.uint16),
                    np.stack([r[2] for r in reads]),
                    times,
                    q,
                    None if b is None else b.astype(np.uint16),
                )
            except ValueError as exc:
                raise ImportFormatError(f"{label}: {exc}") from None
            report.explorations.append(ImportedExploration(obj, e, label))
    if out is not None:
        write_explorations(report, out)
    return report


def _flag(value: str, column: str) -> bool:
    """A 0/1 cell of the baseline column."""
    try:
        return bool(int(float(value)))
    except ValueError:
        raise _Bad(f"column '{column}' (baseline): expected 0 or 1, got {value.strip()!r}") from None


class _Bad(Exception):
    pass


def _rows(reader, path):
    try:
        yield from reader
    except _csv.Error as exc:
        fail(path, f"line {reader.line_num}: not CSV ({exc})")
    except UnicodeDecodeError as exc:
        fail(path, f"after line {reader.line_num}: not UTF-8 text ({exc})")


def _nums(row, indices, names, header) -> np.ndarray:
    out = np.empty(len(indices))
    for k, (i, name) in enumerate(zip(indices, names)):
        v = row[i].strip()
        if v == "":
            raise _Bad(f"column '{name}' is empty")
        try:
            out[k] = float(v)
        except ValueError:
            raise _Bad(f"column '{name}': {v!r} is not a number") from None
        if not np.isfinite(out[k]):
            raise _Bad(f"column '{name}': {v!r} is not finite")
    return out
