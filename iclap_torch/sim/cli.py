"""``iclap simulate`` and ``iclap show`` subcommands."""

from __future__ import annotations

import argparse
import shutil
import sys
from pathlib import Path
from typing import Any, cast

__all__ = ["register"]


_FLAGS = {  # simulate_dataset's argument names -> the flags they come from
    "explorations": "--explorations",
    "num_objects": "--num-objects",
    "seed": "--seed",
    "pose_jitter_mm": "--pose-jitter-mm",
    "pose_jitter_deg": "--pose-jitter-deg",
}


def _flag_error(command: str, exc: Exception, flags: dict[str, str] = _FLAGS) -> int:
    """Print ``iclap COMMAND: --flag: message`` for an argument error of the library; exit status 2."""
    from ..cli import flag_message

    print(f"iclap {command}: {flag_message(str(exc), flags)}", file=sys.stderr)
    return 2


def _simulate(args: argparse.Namespace) -> int:
    from ..data.dataset import SensorSpec
    from ..data.io import save_dataset
    from .simulator import simulate_dataset

    if args.full_scale is not None and not args.sensor:
        print("iclap simulate: --full-scale: needs --sensor (the WTS 0614-34A is 4095 counts)", file=sys.stderr)
        return 2
    try:
        sensor = (
            SensorSpec.parse(args.sensor, full_scale=4095 if args.full_scale is None else args.full_scale)
            if args.sensor
            else None
        )
    except ValueError as exc:
        print(f"iclap simulate: --sensor: {exc}", file=sys.stderr)
        return 2

    out = Path(args.out)
    if out.exists() and not out.is_dir():
        print(f"iclap simulate: --out {out} exists and is not a directory", file=sys.stderr)
        return 2
    if out.exists() and any(out.iterdir()):
        if not args.overwrite:
            print(f"iclap simulate: --out {out} exists and is not empty (use --overwrite)", file=sys.stderr)
            return 2
        if not (out / "dataset.json").exists():
            print(f"iclap simulate: --out {out} is not a dataset directory; refusing to overwrite it", file=sys.stderr)
            return 2
    try:  # simulate first: a bad argument or an interruption leaves an existing dataset as it was
        ds = simulate_dataset(
            args.objects,
            explorations=args.explorations,
            seed=args.seed,
            pose_jitter_mm=args.pose_jitter_mm,
            pose_jitter_deg=args.pose_jitter_deg,
            num_objects=args.num_objects,
            **cast("dict[str, Any]", {} if sensor is None else {"sensor": sensor}),
        )
    except (ValueError, TypeError) as exc:
        return _flag_error("simulate", exc)
    if out.exists() and any(out.iterdir()):  # --overwrite of a dataset: written beside it, then swapped in
        tmp = out.with_name(f".{out.name}.new")
        old = out.with_name(f".{out.name}.old")
        for leftover in (tmp, old):
            if leftover.exists():
                shutil.rmtree(leftover)
        save_dataset(ds, tmp)
        from ..data import DatasetLock

        try:  # under the old dataset's lock: a recording or import writing to it finishes first
            with DatasetLock(out, purpose="overwrite"):
                out.rename(old)
                tmp.rename(out)
        except BaseException:
            if not out.exists() and old.exists():
                old.rename(out)
            shutil.rmtree(tmp, ignore_errors=True)
            raise
        shutil.rmtree(old)
    else:
        save_dataset(ds, out)
    print(ds.summary())
    print(f"saved to {out}")
    return 0


def _show(args: argparse.Namespace) -> int:
    from ..data.io import load_dataset
    from ..plotting import plot_exploration, plot_tactile_samples

    ds = load_dataset(args.dir)  # an unreadable dataset: one line by the iclap command (cli.dispatch)
    if args.samples:
        if not 1 <= args.per_object <= 50:  # one column per image: a huge grid would take minutes to draw
            print(f"iclap show: --per-object: expected 1..50 images per object, got {args.per_object}", file=sys.stderr)
            return 2
        out = Path(args.out or Path(args.dir) / "tactile_samples.png")
        objs = args.sample_objects.split(",") if args.sample_objects else None
        try:
            plot_tactile_samples(ds, objs, per_object=args.per_object, seed=args.seed, path=out)
        except ValueError as exc:
            return _flag_error("show", exc, {"per_object": "--per-object", "object": "--sample-objects"})
    else:
        if args.object is None:
            print("iclap show: give --object NAME (or --samples)", file=sys.stderr)
            return 2
        try:
            safe = args.object.strip().lower().replace(" ", "_")
            out = Path(args.out or Path(args.dir) / f"exploration_{safe}_{args.exploration}.png")
            plot_exploration(ds, args.object, args.exploration, max_readings=args.max_readings, path=out)
        except ValueError as exc:
            print(f"iclap show: {exc}", file=sys.stderr)
            return 2
    print(f"wrote {out}")
    return 0


def register(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add ``simulate`` and ``show`` to the ``iclap`` command."""
    p = subparsers.add_parser(
        "simulate", help="simulate a tactile dataset (WTS 0614-34A or another array + Phantom Omni)"
    )
    p.add_argument("--objects", default="paper20", choices=["paper20", "random1000"], help="object family")
    p.add_argument("--out", required=True, help="output dataset directory")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--explorations", type=int, default=5, help="explorations per object")
    p.add_argument("--num-objects", type=int, default=None, help="use only the first N objects (e.g. of random1000)")
    p.add_argument(
        "--pose-jitter-mm", type=float, default=3.0, help="placement offset radius per exploration (0: none)"
    )
    p.add_argument("--pose-jitter-deg", type=float, default=5.0, help="largest rotation about the vertical (0: none)")
    p.add_argument(
        "--sensor",
        default=None,
        metavar="ROWSxCOLS@PITCH",
        help="another tactile array, e.g. 28x50@1.0 or 16x16@4.7 (mm pitch; pad size follows); default the WTS 0614-34A (14x6@3.4)",
    )
    p.add_argument(
        "--full-scale",
        type=int,
        default=None,
        help="counts of the simulated array's full scale with --sensor (default 4095; at most 65535)",
    )
    p.add_argument("--overwrite", action="store_true", help="replace an existing dataset directory")
    p.set_defaults(func=_simulate)

    s = subparsers.add_parser("show", help="draw an exploration (paper Fig. 1) or sample tactile images (Fig. 5)")
    s.add_argument("dir", help="dataset directory")
    s.add_argument("--object", default=None, help="object name (e.g. 'scissors 1' or scissors_1) or id")
    s.add_argument("--exploration", type=int, default=0)
    s.add_argument("--samples", action="store_true", help="draw a grid of sample tactile images instead")
    s.add_argument("--sample-objects", default=None, help="comma-separated object names for --samples")
    s.add_argument("--per-object", type=int, default=5, help="images per object for --samples")
    s.add_argument("--max-readings", type=int, default=150, help="readings drawn in the exploration picture")
    s.add_argument("--seed", type=int, default=0)
    s.add_argument("--out", default=None, help="PNG path (default inside DIR)")
    s.set_defaults(func=_show)
