"""What every importer shares: the error class, the report, writing into a dataset."""

from __future__ import annotations

import json
import os
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, NoReturn, TextIO, cast

import numpy as np
from numpy.typing import ArrayLike

from ..dataset import Exploration, SensorSpec
from ..io import DatasetFormatError, append_exploration

__all__ = [
    "ImportFormatError",
    "ImportReport",
    "ImportedExploration",
    "write_explorations",
    "dataset_sensor",
    "sensor_from_options",
    "sensor_from_data",
]


class ImportFormatError(DatasetFormatError):
    """An importer's input does not hold what it should; the message names the file and the field."""


def fail(where: object, msg: str) -> NoReturn:
    raise ImportFormatError(f"{where}: {msg}")


@dataclass
class ImportedExploration:
    """One exploration read by an importer, not yet in a dataset."""

    object_name: str
    exploration: Exploration
    source: str  # where it came from (folder, file, bag), for the report


@dataclass
class ImportReport:
    """What an importer read, skipped and wrote.

    Attributes:
        sensor: the sensor spec of the imported frames.
        explorations: the explorations read (object name, exploration, source).
        skipped: (what, why) for every file, row, message or reading left out.
        written: (object_id, index) under which each exploration was stored
            (empty until :func:`write_explorations`).
        notes: other things the user should know (e.g. positions missing).
    """

    sensor: SensorSpec
    explorations: list[ImportedExploration] = field(default_factory=list)
    skipped: list[tuple[str, str]] = field(default_factory=list)
    written: list[tuple[int, int]] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)

    @property
    def num_readings(self) -> int:
        return sum(len(x.exploration) for x in self.explorations)

    def summary(self) -> str:
        s = self.sensor
        lines = [
            f"read {len(self.explorations)} exploration(s), {self.num_readings} readings of "
            f"{len({x.object_name for x in self.explorations})} object(s); sensor {s.name!r} {s.rows}x{s.cols} taxels, "
            f"pitch {s.pitch_mm[0]:g}x{s.pitch_mm[1]:g} mm, full scale {s.full_scale}"
        ]
        for i, x in enumerate(self.explorations):
            stored = (
                f" -> object id {self.written[i][0]}, exploration {self.written[i][1]}" if i < len(self.written) else ""
            )
            lines.append(f"  {x.object_name!r}: {len(x.exploration)} readings from {x.source}{stored}")
        for n in self.notes:
            lines.append(f"note: {n}")
        if self.skipped:
            lines.append(f"skipped {len(self.skipped)}:")
            lines += [f"  {what}: {why}" for what, why in self.skipped]
        else:
            lines.append("skipped nothing")
        return "\n".join(lines)

    def print(self, stream: TextIO | None = None) -> None:
        print(self.summary(), file=stream)


def dataset_sensor(out: str | os.PathLike) -> SensorSpec | None:
    """The sensor of an existing dataset directory ``out`` (None when there is none yet)."""
    index = Path(out) / "dataset.json"
    if not index.is_file():
        return None
    from ..io import _parse_sensor

    try:
        doc = json.loads(index.read_text())
    except json.JSONDecodeError as exc:
        raise DatasetFormatError(f"{index}: invalid JSON ({exc})") from None
    return _parse_sensor(doc, index)


def sensor_from_options(
    sensor: SensorSpec | str | None = None,
    rows: int | None = None,
    cols: int | None = None,
    pitch_mm: float | Sequence[float] | None = None,
    full_scale: int | None = None,
    name: str | None = None,
) -> SensorSpec | None:
    """A SensorSpec from a spec, a ``"ROWSxCOLS@PITCH"`` string or separate options.

    None when neither a spec nor rows/cols are given (the importer then reads
    the shape from the data and uses ``pitch_mm`` / ``full_scale``).
    """
    if isinstance(sensor, SensorSpec):
        return sensor
    if isinstance(sensor, str):
        spec = SensorSpec.parse(sensor, full_scale=4095 if full_scale is None else full_scale, name=name)
        return spec
    if sensor is not None:
        raise ValueError(f"sensor: expected a SensorSpec, a 'ROWSxCOLS@PITCH' string or None, got {sensor!r}")
    if rows is None and cols is None:
        return None  # shape from the data; the caller uses pitch_mm / full_scale then
    if rows is None or cols is None or pitch_mm is None:
        raise ValueError("sensor: give rows, cols and pitch_mm together (or a 'ROWSxCOLS@PITCH' string)")
    pm: Any = pitch_mm  # a number of mm, or (dx, dy)
    p = cast("tuple[float, float]", (float(pm), float(pm)) if np.isscalar(pitch_mm) else tuple(float(v) for v in pm))
    return SensorSpec(
        name or f"array {rows}x{cols}", int(rows), int(cols), p, int(4095 if full_scale is None else full_scale)
    )


def sensor_from_data(
    shape: tuple[int, ...],
    pitch_mm: float | Sequence[float] | None,
    full_scale: int | None,
    natural: int,
    *,
    existing: SensorSpec | None,
    out: str | os.PathLike | None,
    origin: str,
    no_pitch: str,
) -> tuple[SensorSpec, str]:
    """The sensor of an import that was given none, and a note saying where it came from.

    The dataset's at ``out`` (``existing``, from :func:`dataset_sensor`) if
    there is one; else ``shape`` (rows, cols) read from the data with
    ``pitch_mm`` (required then: ValueError saying ``no_pitch``) and
    ``full_scale`` (default ``natural``, the full scale of the data type).

    Args:
        origin: what the shape was read from, for the note (e.g. "read from the first image").
        no_pitch: why the pitch is unknown, for the error (e.g. "is not in the bag").
    """
    if existing is not None:
        if pitch_mm is not None:
            given = cast(SensorSpec, sensor_from_options(None, shape[0], shape[1], pitch_mm, existing.full_scale))
            check_against(given, out)  # a pitch that contradicts the dataset's is an error, not ignored
        return existing, f"sensor taken from the existing dataset {out}"
    if pitch_mm is None:
        raise ValueError(f"pitch_mm: the taxel pitch (mm) {no_pitch}; give pitch_mm (or sensor='ROWSxCOLS@PITCH')")
    scale = int(full_scale) if full_scale is not None else int(natural)
    spec = cast(SensorSpec, sensor_from_options(None, shape[0], shape[1], pitch_mm, scale))  # rows, cols given
    note = f"sensor {shape[0]}x{shape[1]} taxels {origin}; full scale {scale} counts"
    return spec, note + ("" if full_scale is not None else " (of the data type)")


def check_against(spec: SensorSpec, out: str | os.PathLike | None) -> SensorSpec:
    """The spec to write with: ``spec`` checked against the dataset at ``out`` (if there is one)."""
    if out is None:
        return spec
    have = dataset_sensor(out)
    if have is None:
        return spec
    if have.shape != spec.shape:
        raise ImportFormatError(
            f"{Path(out) / 'dataset.json'}: field 'sensor': the dataset has {have.shape} taxels, the import {spec.shape}"
        )
    if have.full_scale != spec.full_scale:
        raise ImportFormatError(
            f"{Path(out) / 'dataset.json'}: field 'sensor.full_scale': the dataset says {have.full_scale} counts, the import {spec.full_scale}"
        )
    if any(
        abs(p - q) > 1e-6 for p, q in zip(have.pitch_mm, spec.pitch_mm)
    ):  # positions would be read at the wrong scale
        raise ImportFormatError(
            f"{Path(out) / 'dataset.json'}: field 'sensor.pitch_mm': the dataset says {list(have.pitch_mm)} mm, the import "
            f"{list(spec.pitch_mm)} (import into another dataset, or give the dataset's pitch)"
        )
    return have


def write_explorations(report: ImportReport, out: str | os.PathLike) -> ImportReport:
    """Append every explorations of ``report`` to the dataset ``out`` (created if needed).

    Goes through :func:`iclap_torch.data.append_exploration` (one exploration
    at a time: the next free index of its object; a new object gets the next
    free id). The sensor is checked against an existing dataset first.
    """
    spec = check_against(report.sensor, out)
    report.written = []
    for x in report.explorations:
        report.written.append(append_exploration(out, x.exploration, x.object_name, spec))
    return report


def counts_array(values: ArrayLike, where: object, field_name: str, full_scale: int | None) -> np.ndarray:
    """Frames as uint16 counts; refuses negative, non-finite, non-integral or > full scale values."""
    a = np.asarray(values)
    if a.dtype == bool or not np.issubdtype(a.dtype, np.number):
        fail(where, f"field '{field_name}': expected numeric counts, got dtype {a.dtype}")
    if np.issubdtype(a.dtype, np.floating):
        if not np.all(np.isfinite(a)):
            fail(where, f"field '{field_name}': contains NaN or infinite values")
        if np.any(a != np.round(a)):
            fail(
                where,
                f"field '{field_name}': counts must be integers (found {a[a != np.round(a)].flat[0]!r}); scale float readings to counts first",
            )
    if a.size and a.min() < 0:
        fail(where, f"field '{field_name}': counts must be >= 0, found {a.min()}")
    top = 65535 if full_scale is None else int(full_scale)
    if a.size and a.max() > top:
        fail(where, f"field '{field_name}': value {a.max()} above the full scale {top}")
    return a.astype(np.uint16)
