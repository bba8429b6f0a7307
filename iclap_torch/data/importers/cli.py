"""``iclap import images|csv|rosbag SOURCE --out DATASET_DIR``."""

from __future__ import annotations

import argparse
import sys

__all__ = ["register"]


def _sensor_args(p: argparse.ArgumentParser, required_hint: str) -> None:
    g = p.add_argument_group("sensor", f"the tactile array ({required_hint})")
    g.add_argument(
        "--sensor",
        default=None,
        metavar="ROWSxCOLS@PITCH",
        help="e.g. 28x50@1.0 or 16x16@4.7x4.7 (mm); ':FULL_SCALE' suffix optional",
    )
    g.add_argument("--rows", type=int, default=None)
    g.add_argument("--cols", type=int, default=None)
    g.add_argument(
        "--pitch", type=float, nargs="+", default=None, metavar="MM", help="taxel pitch in mm (one value, or dx dy)"
    )
    g.add_argument("--full-scale", type=int, default=None, metavar="COUNTS", help="largest count the sensor reports")
    g.add_argument("--sensor-name", default=None, help="model name stored in dataset.json")


def _sensor_kwargs(args) -> dict:
    pitch = None if args.pitch is None else (args.pitch[0] if len(args.pitch) == 1 else tuple(args.pitch[:2]))
    if args.pitch is not None and len(args.pitch) > 2:
        raise ValueError("--pitch: one value or two (dx dy) in mm")
    sensor = args.sensor
    if sensor is not None:
        from ..dataset import SensorSpec

        sensor = SensorSpec.parse(
            sensor, full_scale=4095 if args.full_scale is None else args.full_scale, name=args.sensor_name
        )
    elif args.sensor_name and args.rows and args.cols and pitch is not None:
        from .common import sensor_from_options

        sensor = sensor_from_options(None, args.rows, args.cols, pitch, args.full_scale, args.sensor_name)
    return dict(sensor=sensor, rows=args.rows, cols=args.cols, pitch_mm=pitch, full_scale=args.full_scale)


def _run(args) -> int:
    from ..io import DatasetFormatError

    try:
        kw = _sensor_kwargs(args)
        if args.kind == "images":
            from .images import import_images

            objs = args.objects.split(",") if args.objects else None
            report = import_images(
                args.source,
                args.out,
                positions=args.positions,
                group=args.group,
                period_s=args.period,
                objects=objs,
                **kw,
            )
        elif args.kind == "csv":
            from .csv import import_csv

            taxels = (
                args.taxels.split(",")
                if ("," in args.taxels and not any(c in args.taxels for c in "*?["))
                else args.taxels
            )
            report = import_csv(
                args.source,
                args.out,
                taxels=taxels,
                position_columns=args.position.split(","),
                orientation_columns=args.orientation.split(",") if args.orientation else None,
                timestamp_column=args.timestamp,
                object_column=args.object_column,
                object_name=args.object,
                exploration_column=args.exploration_column,
                baseline_column=args.baseline_column,
                position_scale=args.position_scale,
                split_gap_s=args.split_gap,
                skip_bad_rows=args.skip_bad_rows,
                delimiter=args.delimiter,
                **kw,
            )
        else:
            from .rosbag import import_rosbag

            tf_parent = tf_child = None
            if args.tf:
                if ":" not in args.tf:
                    raise ValueError("--tf: expected PARENT:CHILD frame names, e.g. world:pad")
                tf_parent, tf_child = args.tf.split(":", 1)
            reports = []
            for src in args.source_list:
                reports.append(
                    import_rosbag(
                        src,
                        args.out,
                        object_name=args.object,
                        tactile_topic=args.tactile_topic,
                        pose_topic=args.pose_topic,
                        tf_parent=tf_parent,
                        tf_child=tf_child,
                        position_scale=args.position_scale,
                        threshold=args.threshold,
                        min_taxels=args.min_taxels,
                        mode=args.mode,
                        baseline_frames=args.baseline_frames,
                        max_gap_s=args.max_gap,
                        time_source=args.time,
                        **kw,
                    )
                )
            for r in reports:
                r.print()
            print(f"wrote {sum(len(r.written) for r in reports)} exploration(s) to {args.out}")
            return 0
    except (DatasetFormatError, ValueError, FileExistsError, ImportError) as exc:
        print(f"iclap import: error: {exc}", file=sys.stderr)
        return 2
    report.print()
    print(f"wrote {len(report.written)} exploration(s) to {args.out}")
    return 0


def register(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add ``import`` (images, csv, rosbag) to the ``iclap`` command."""
    p = subparsers.add_parser(
        "import", help="import image folders, CSV files or ROS bags into an iclap-tactile dataset"
    )
    kinds = p.add_subparsers(dest="kind", metavar="KIND", required=True)

    q = kinds.add_parser("images", help="DIR/<object>/[<exploration>/]frames (PNG, JPEG, 16-bit PNG, NPY)")
    q.add_argument("source", metavar="DIR")
    q.add_argument("--out", required=True, metavar="DATASET_DIR", help="dataset to create or append to")
    _sensor_args(q, "rows/cols default to the first image; --pitch needed for a new dataset")
    q.add_argument(
        "--positions",
        default=None,
        metavar="CSV",
        help="file,x,y,z[,qw,qx,qy,qz][,t] per frame (mm, s); file relative to DIR",
    )
    q.add_argument(
        "--group",
        default="folder",
        metavar="RULE",
        help="flat folders: folder (one exploration) | count:N | prefix | regex:PATTERN",
    )
    q.add_argument(
        "--period", type=float, default=0.2, metavar="S", help="time between frames without timestamps (default 0.2 s)"
    )
    q.add_argument("--objects", default=None, metavar="A,B", help="import only these object folders")
    q.set_defaults(func=_run)

    q = kinds.add_parser("csv", help="one row per reading: taxel columns + position/orientation/timestamp columns")
    q.add_argument("source", metavar="FILE")
    q.add_argument("--out", required=True, metavar="DATASET_DIR")
    _sensor_args(q, "needed unless appending to a dataset")
    q.add_argument(
        "--taxels", default="t*", help="taxel columns, row-major: a glob (t*), FIRST:LAST or a comma list (default t*)"
    )
    q.add_argument("--position", default="x,y,z", metavar="X,Y,Z", help="position columns (default x,y,z)")
    q.add_argument("--orientation", default=None, metavar="W,X,Y,Z", help="quaternion columns (w, x, y, z)")
    q.add_argument("--timestamp", default=None, metavar="COL", help="time column, s")
    obj = q.add_mutually_exclusive_group(required=True)
    obj.add_argument("--object", default=None, metavar="NAME", help="all rows are this object")
    obj.add_argument("--object-column", default=None, metavar="COL")
    q.add_argument("--exploration-column", default=None, metavar="COL")
    q.add_argument(
        "--baseline-column",
        default=None,
        metavar="COL",
        help="0/1 column: 1 marks idle-load rows (averaged into the baseline)",
    )
    q.add_argument("--position-scale", type=float, default=1.0, help="factor to mm (1000 for metres; default 1)")
    q.add_argument(
        "--split-gap",
        type=float,
        default=None,
        metavar="S",
        help="new exploration after a time gap > S s (no exploration column)",
    )
    q.add_argument(
        "--skip-bad-rows", action="store_true", help="skip and list malformed rows instead of refusing the file"
    )
    q.add_argument("--delimiter", default=",")
    q.set_defaults(func=_run)

    q = kinds.add_parser("rosbag", help="ROS 1 .bag or ROS 2 bag folder: tactile topic + PoseStamped or TF")
    q.add_argument("source_list", nargs="+", metavar="BAG", help="one exploration per bag")
    q.add_argument("--out", required=True, metavar="DATASET_DIR")
    q.add_argument("--object", required=True, metavar="NAME")
    q.add_argument("--tactile-topic", required=True, metavar="TOPIC", help="std_msgs/*MultiArray or sensor_msgs/Image")
    poses = q.add_mutually_exclusive_group(required=True)
    poses.add_argument("--pose-topic", default=None, metavar="TOPIC", help="geometry_msgs/PoseStamped of the pad")
    poses.add_argument("--tf", default=None, metavar="PARENT:CHILD", help="pad pose from TF, e.g. world:pad")
    _sensor_args(q, "rows/cols default to the messages; --pitch needed for a new dataset")
    q.add_argument(
        "--position-scale", type=float, default=1000.0, help="factor to mm (default 1000: ROS positions are metres)"
    )
    q.add_argument(
        "--threshold", type=float, default=50.0, help="contact: counts above the baseline per taxel (default 50)"
    )
    q.add_argument("--min-taxels", type=int, default=1)
    q.add_argument("--mode", choices=("peak", "all"), default="peak")
    q.add_argument(
        "--baseline-frames", type=int, default=5, help="idle frames at the start averaged into the baseline (default 5)"
    )
    q.add_argument(
        "--max-gap", type=float, default=0.1, metavar="S", help="reject readings with no pose within S s (default 0.1)"
    )
    q.add_argument(
        "--time", choices=("header", "bag"), default="header", help="message header stamps or bag receive times"
    )
    q.set_defaults(func=_run)
