"""Import ROS 1 (``.bag``) and ROS 2 (folder with ``metadata.yaml``, sqlite3 or mcap) bags, no ROS install.

Read with the pure-Python ``rosbags`` package (extra ``ros``). One bag is
one exploration of one object, segmented as ``iclap record`` does:

1. the tactile topic gives one frame per message: ``std_msgs/*MultiArray``
   (``data`` reshaped to (rows, cols) from ``layout.dim`` when it has two
   dimensions, else from the sensor spec; row-major) or
   ``sensor_msgs/Image`` (``mono8``, ``mono16``, ``8UC1``, ``16UC1``,
   ``32SC1``; big-endian honoured). Frame time: the message header stamp
   (Image) or the bag's receive time (MultiArray has no header;
   ``time_source="bag"`` forces it for both);
2. the first ``baseline_frames`` frames (no contact!) are averaged into the
   idle-load baseline (rounded counts), as the recorder does;
3. poses: ``geometry_msgs/PoseStamped`` on ``pose_topic``, or TF
   (``tf2_msgs/TFMessage`` on ``/tf`` and ``/tf_static``) as the transform
   ``tf_parent`` -> ``tf_child`` composed along the TF tree (static edges are
   valid at all times, dynamic ones at the nearest sample); positions
   in metres are converted to mm (``position_scale``, default 1000);
4. the readings are :func:`iclap_torch.data.segment_contacts` of the later
   frames (``threshold``, ``min_taxels``, ``mode``), each matched to a pose
   by :func:`iclap_torch.sensors.match_poses` (linear / slerp
   interpolation); a reading with no pose sample within ``max_gap_s`` is
   rejected and reported (the same selection code as the recorder).
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any, cast

import numpy as np

from ..dataset import Exploration, SensorSpec
from .common import (
    ImportedExploration,
    ImportFormatError,
    ImportReport,
    check_against,
    fail,
    sensor_from_data,
    sensor_from_options,
    write_explorations,
)

if TYPE_CHECKING:
    from rosbags.highlevel import AnyReader

__all__ = ["import_rosbag", "read_tactile_topic", "read_poses"]

_IMAGE_DTYPES = {"mono8": np.uint8, "8uc1": np.uint8, "mono16": np.uint16, "16uc1": np.uint16, "32sc1": np.int32}


def _reader(path: Path):
    try:
        from rosbags.highlevel import AnyReader
        from rosbags.typesys import Stores, get_typestore
    except ImportError as exc:  # pragma: no cover - the extra is missing
        raise ImportError("iclap import rosbag needs the 'rosbags' package: pip install 'iclap-torch[ros]'") from exc
    if not path.exists():
        raise ImportFormatError(f"{path}: no such bag (a ROS 1 .bag file or a ROS 2 bag folder)")
    try:
        reader = AnyReader([path], default_typestore=get_typestore(Stores.ROS2_HUMBLE))
        reader.open()
    except Exception as exc:
        raise ImportFormatError(f"{path}: cannot open as a ROS bag ({type(exc).__name__}: {exc})") from None
    return reader


def _topic(reader, path, topic: str, kinds: tuple[str, ...], what: str):
    conns = [c for c in reader.connections if c.topic == topic]
    if not conns:
        topics = sorted({f"{c.topic} ({c.msgtype})" for c in reader.connections})
        fail(path, f"topic {topic!r} ({what}) is not in the bag; topics: {topics}")
    for c in conns:
        if not any(c.msgtype.endswith(k) or c.msgtype.replace("/msg/", "/").endswith(k) for k in kinds):
            fail(path, f"topic {topic!r} has type {c.msgtype}, expected {what}: {', '.join(kinds)}")
    return conns


def _stamp(header) -> float:
    return float(header.stamp.sec) + 1e-9 * float(header.stamp.nanosec)


def read_tactile_topic(
    reader: AnyReader, path: Path, topic: str, spec: SensorSpec | None, time_source: str, skipped: list
) -> tuple[np.ndarray, np.ndarray, tuple[int, ...], str, int]:
    """Frames (F, rows, cols) int64 counts, times (F,) s, (rows, cols), the message type, the type's full scale."""
    conns = _topic(
        reader,
        path,
        topic,
        ("MultiArray", "sensor_msgs/msg/Image", "sensor_msgs/Image"),
        "std_msgs/*MultiArray or sensor_msgs/Image",
    )
    frames, times, shape, natural = [], [], None, 65535
    for n, (conn, t_ns, raw) in enumerate(reader.messages(connections=conns)):
        try:
            msg: Any = reader.deserialize(raw, conn.msgtype)  # a generated message class
        except Exception as exc:
            skipped.append((f"{topic} message {n}", f"cannot be deserialised ({type(exc).__name__})"))
            continue
        where = f"{path}: topic {topic!r} message {n}"
        if conn.msgtype.endswith("Image"):
            enc = str(msg.encoding).lower()
            if enc not in _IMAGE_DTYPES:
                raise ImportFormatError(
                    f"{where}: field 'encoding' is {msg.encoding!r}; tactile images must be one of {sorted(_IMAGE_DTYPES)}"
                )
            dt = np.dtype(_IMAGE_DTYPES[enc]).newbyteorder(">" if msg.is_bigendian else "<")
            h, w, step = int(msg.height), int(msg.width), int(msg.step)
            buf = np.asarray(msg.data, dtype=np.uint8).tobytes()
            if step < w * dt.itemsize or len(buf) < h * step:
                raise ImportFormatError(
                    f"{where}: field 'data' holds {len(buf)} bytes, height {h} x step {step} needed"
                )
            a = np.frombuffer(buf[: h * step], dtype=np.uint8).reshape(h, step)[:, : w * dt.itemsize]
            a = np.ascontiguousarray(a).view(dt).reshape(h, w).astype(np.int64)
            natural = 255 if dt.itemsize == 1 else 65535
            t = _stamp(msg.header) if time_source == "header" else t_ns * 1e-9
        else:
            data = np.asarray(msg.data)
            if np.issubdtype(data.dtype, np.floating):
                if not np.all(np.isfinite(data)) or np.any(data != np.round(data)):
                    raise ImportFormatError(f"{where}: field 'data' holds values that are not whole counts")
            dims = list(msg.layout.dim)
            if len(dims) == 2:
                r, c = int(dims[0].size), int(dims[1].size)
            elif spec is not None:
                r, c = spec.rows, spec.cols
            else:
                raise ImportFormatError(
                    f"{where}: field 'layout.dim' has {len(dims)} dimensions (need 2, rows then cols); give the sensor's rows and cols"
                )
            off = int(msg.layout.data_offset)
            if data.size - off != r * c:
                raise ImportFormatError(
                    f"{where}: field 'data' holds {data.size - off} values, {r} x {c} = {r * c} taxels expected"
                )
            a = data[off:].reshape(r, c).astype(np.int64)
            natural = 255 if data.dtype in (np.uint8, np.int8) else 65535
            t = t_ns * 1e-9
        if shape is None:
            shape = a.shape
        if a.shape != shape:
            raise ImportFormatError(f"{where}: frame of {a.shape} taxels, the first had {shape}")
        frames.append(a)
        times.append(t)
    if not frames:
        fail(path, f"topic {topic!r} holds no readable messages")
    return np.stack(frames), np.asarray(times, dtype=np.float64), frames[0].shape, conns[0].msgtype, natural


def _quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    w1, x1, y1, z1 = np.moveaxis(a, -1, 0)
    w2, x2, y2, z2 = np.moveaxis(b, -1, 0)
    return np.stack(
        [
            w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
            w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
            w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
            w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
        ],
        -1,
    )


def _rotate(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    from ..geometry import quaternion_to_matrix

    return np.einsum("nij,nj->ni", quaternion_to_matrix(q), v)


def read_poses(
    reader: AnyReader,
    path: Path,
    *,
    pose_topic: str | None,
    tf_parent: str | None,
    tf_child: str | None,
    time_source: str,
    skipped: list,
) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """Pose samples: times (P,) s, positions (P, 3) in the bag's unit, quaternions (P, 4) (w, x, y, z) or None
    (a PoseStamped topic whose orientations are all the zero quaternion: a position-only publisher)."""
    msg: Any  # generated message classes
    if pose_topic is not None:
        conns = _topic(reader, path, pose_topic, ("PoseStamped",), "geometry_msgs/PoseStamped")
        ts, ps, qs = [], [], []
        for n, (conn, t_ns, raw) in enumerate(reader.messages(connections=conns)):
            try:
                msg = reader.deserialize(raw, conn.msgtype)
            except Exception as exc:
                skipped.append((f"{pose_topic} message {n}", f"cannot be deserialised ({type(exc).__name__})"))
                continue
            p, o = msg.pose.position, msg.pose.orientation
            ts.append(_stamp(msg.header) if time_source == "header" else t_ns * 1e-9)
            ps.append([p.x, p.y, p.z])
            qs.append([o.w, o.x, o.y, o.z])
        if not ts:
            fail(path, f"topic {pose_topic!r} holds no poses")
        q = np.asarray(qs, dtype=np.float64)
        zero = np.linalg.norm(q, axis=1) < 1e-9
        if zero.all():  # a position-only publisher leaves the orientation (0, 0, 0, 0): no orientations
            skipped.append((f"{pose_topic}", "every orientation is the zero quaternion: positions only"))
            return np.asarray(ts), np.asarray(ps, dtype=np.float64), None
        if zero.any():
            fail(
                path,
                f"topic {pose_topic!r}: message {int(np.flatnonzero(zero)[0])} has the zero quaternion as orientation",
            )
        return np.asarray(ts), np.asarray(ps, dtype=np.float64), q
    # TF: collect every edge's samples, then compose parent -> ... -> child at the times of the
    # deepest dynamic edge (the pad's), other dynamic edges at their nearest sample
    tf_conns = [c for c in reader.connections if c.topic in ("/tf", "/tf_static")]
    if not tf_conns:
        fail(path, "no /tf or /tf_static topic in the bag (give pose_topic for a PoseStamped topic instead)")
    edges: dict[tuple[str, str], list] = {}
    static: set[tuple[str, str]] = set()
    for n, (conn, t_ns, raw) in enumerate(reader.messages(connections=tf_conns)):
        try:
            msg = reader.deserialize(raw, conn.msgtype)
        except Exception as exc:
            skipped.append((f"{conn.topic} message {n}", f"cannot be deserialised ({type(exc).__name__})"))
            continue
        for tr in msg.transforms:
            key = (str(tr.header.frame_id).lstrip("/"), str(tr.child_frame_id).lstrip("/"))
            tt, rr = tr.transform.translation, tr.transform.rotation
            t = _stamp(tr.header) if time_source == "header" else t_ns * 1e-9
            edges.setdefault(key, []).append((t, [tt.x, tt.y, tt.z], [rr.w, rr.x, rr.y, rr.z]))
            if conn.topic == "/tf_static":
                static.add(key)
    parent_of = {c: p for (p, c) in edges}
    chain, f = [], cast(str, tf_child).lstrip("/")  # TF mode: both frames given (checked by the caller)
    while f != cast(str, tf_parent).lstrip("/"):
        if f not in parent_of:
            frames = sorted({x for e in edges for x in e})
            fail(path, f"TF: no chain from {tf_parent!r} to {tf_child!r} (frame {f!r} has no parent; frames: {frames})")
        chain.append((parent_of[f], f))
        f = parent_of[f]
        if len(chain) > 64:
            fail(path, "TF: the tree has a loop")
    chain.reverse()  # parent -> ... -> child
    dynamic = [e for e in chain if e not in static]
    ref = dynamic[-1] if dynamic else chain[-1]
    times = np.array(sorted({s[0] for s in edges[ref]}))
    pos = np.zeros((len(times), 3))
    quat = np.tile([1.0, 0.0, 0.0, 0.0], (len(times), 1))
    for e in chain:
        samples = sorted(edges[e], key=lambda s: s[0])
        st = np.array([s[0] for s in samples])
        k = np.zeros(len(times), np.int64) if e in static else np.clip(np.searchsorted(st, times), 0, len(st) - 1)
        if e not in static:  # nearest sample
            k0 = np.clip(k - 1, 0, len(st) - 1)
            k = np.where(np.abs(st[k0] - times) <= np.abs(st[k] - times), k0, k)
        tv = np.array([samples[i][1] for i in k])
        qv = np.array([samples[i][2] for i in k])
        pos = pos + _rotate(quat, tv)
        quat = _quat_mul(quat, qv)
    quat /= np.linalg.norm(quat, axis=1, keepdims=True)
    return times, pos, quat


def import_rosbag(
    source: str | os.PathLike,
    out: str | os.PathLike | None = None,
    *,
    object_name: str,
    tactile_topic: str,
    pose_topic: str | None = None,
    tf_parent: str | None = None,
    tf_child: str | None = None,
    sensor: SensorSpec | str | None = None,
    rows: int | None = None,
    cols: int | None = None,
    pitch_mm: float | Sequence[float] | None = None,
    full_scale: int | None = None,
    position_scale: float = 1000.0,
    threshold: float = 50.0,
    min_taxels: int = 1,
    mode: str = "peak",
    baseline_frames: int = 5,
    max_gap_s: float = 0.1,
    time_source: str = "header",
) -> ImportReport:
    """Read one bag as one exploration of ``object_name`` (module docstring); with ``out``, append it.

    Args:
        source: ROS 1 ``.bag`` file or ROS 2 bag folder.
        out: dataset directory to create or append to (None: read only).
        object_name: the explored object.
        tactile_topic: topic of the tactile frames.
        pose_topic: a ``geometry_msgs/PoseStamped`` topic, or None with
            ``tf_parent`` / ``tf_child`` (TF frames, e.g. ``"world"``, ``"pad"``).
        sensor / rows, cols, pitch_mm, full_scale: the sensor; left out:
            rows and cols from the messages, pitch and full scale from the
            dataset at ``out`` (required when creating one).
        position_scale: factor from the bag's unit to mm (1000: metres).
        threshold, min_taxels, mode: contact segmentation (as ``iclap record``).
        baseline_frames: idle frames at the start averaged into the baseline.
        max_gap_s: reject readings with no pose sample within this many s.
        time_source: ``"header"`` (message stamps where there is a header) or
            ``"bag"`` (receive times).

    Returns:
        :class:`ImportReport`.
    """
    from ...sensors.poses import match_poses
    from ...sensors.recorder.contacts import select_readings

    path = Path(source)
    if not isinstance(object_name, str):
        raise TypeError(f"object_name: expected a non-empty string, got {type(object_name).__name__} {object_name!r}")
    if not object_name:
        raise ValueError("object_name: must be a non-empty string")
    if (pose_topic is None) == (tf_parent is None or tf_child is None):
        raise ValueError(
            "pose_topic / tf_parent, tf_child: give a PoseStamped topic or both TF frames (not both, not neither)"
        )
    if time_source not in ("header", "bag"):
        raise ValueError(f"time_source: expected 'header' or 'bag', got {time_source!r}")
    if int(baseline_frames) < 1:
        raise ValueError(f"baseline_frames: expected >= 1, got {baseline_frames}")
    spec = sensor_from_options(sensor, rows, cols, pitch_mm, full_scale)
    skipped: list[tuple[str, str]] = []
    reader = _reader(path)
    try:
        frames, ftimes, shape, msgtype, natural = read_tactile_topic(
            reader, path, tactile_topic, spec, time_source, skipped
        )
        pt, pp, pq = read_poses(
            reader,
            path,
            pose_topic=pose_topic,
            tf_parent=tf_parent,
            tf_child=tf_child,
            time_source=time_source,
            skipped=skipped,
        )
    except ImportFormatError:
        raise
    except Exception as exc:  # a corrupt bag fails inside rosbags (ReaderError, struct / decompression errors, ...)
        raise ImportFormatError(
            f"{path}: corrupt bag, reading the messages failed ({type(exc).__name__}: {exc})"
        ) from exc
    finally:
        reader.close()
    notes = []
    if spec is None:
        from .common import dataset_sensor

        spec, note = sensor_from_data(
            shape,
            pitch_mm,
            full_scale,
            natural,
            existing=dataset_sensor(out) if out is not None else None,
            out=out,
            origin="read from the messages",
            no_pitch="is not in the bag",
        )
        notes.append(note)
    if tuple(shape) != spec.shape:
        fail(path, f"topic {tactile_topic!r}: frames of {tuple(shape)} taxels, the sensor says {spec.shape}")
    if out is not None:
        spec = check_against(spec, out)
    if frames.min() < 0 or frames.max() > spec.full_scale:
        i = int(
            np.argmax(
                (frames.reshape(len(frames), -1) > spec.full_scale).any(1)
                | (frames.reshape(len(frames), -1) < 0).any(1)
            )
        )
        fail(path, f"topic {tactile_topic!r} message {i}: field 'data': counts outside 0..{spec.full_scale}")
    nb = int(baseline_frames)
    if len(frames) <= nb:
        fail(
            path,
            f"topic {tactile_topic!r}: {len(frames)} frames, need more than baseline_frames={nb} (idle frames first)",
        )
    order = np.argsort(ftimes, kind="stable")
    frames, ftimes = frames[order], ftimes[order]
    baseline = np.clip(np.rint(frames[:nb].mean(axis=0)), 0, 65535).astype(np.uint16)
    rest, rtimes = frames[nb:].astype(np.uint16), ftimes[nb:]
    match = match_poses(rtimes, pt, pp * float(position_scale), pq, max_gap_s=max_gap_s)
    sel = select_readings(
        rest,
        match.positions,
        match.orientations,
        rtimes - ftimes[0],
        baseline,
        threshold=threshold,
        min_taxels=min_taxels,
        mode=mode,
    )
    if sel.rejected:
        skipped.append(
            (
                f"{path}: topic {tactile_topic!r}",
                f"{sel.rejected} contact reading(s) with no pose sample within {max_gap_s} s",
            )
        )
    report = ImportReport(spec, skipped=skipped, notes=notes)
    report.notes.append(
        f"{len(frames)} frames on {tactile_topic!r} ({msgtype}), {nb} averaged into the baseline, "
        f"{len(pt)} pose samples ({pose_topic or f'TF {tf_parent} -> {tf_child}'})"
    )
    if len(sel.frames) == 0:
        fail(
            path,
            f"topic {tactile_topic!r}: no contact reading with a pose (threshold {threshold} counts above the baseline; {sel.rejected} without a pose)",
        )
    q = sel.orientations
    e = Exploration(
        0,
        0,
        sel.frames,
        sel.positions,
        sel.timestamps,
        None if q is None else q / np.linalg.norm(q, axis=1, keepdims=True),
        sel.baseline,
    )
    report.explorations.append(ImportedExploration(object_name, e, f"{path} ({len(sel.frames)} contacts)"))
    if out is not None:
        write_explorations(report, out)
    return report
