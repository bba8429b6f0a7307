"""``iclap`` subcommands of the real rig: emulate-wts, record, recover, recognize."""

from __future__ import annotations

import argparse
import math
import signal
import sys
from typing import Any

__all__ = ["register"]


def _add_segmentation(p: argparse.ArgumentParser, threshold_flag: str = "--threshold") -> None:
    p.add_argument(
        "--rate",
        type=float,
        default=5.0,
        help="frames per second requested from the sensor (default 5, as in the paper)",
    )
    p.add_argument("--duration", type=float, default=None, metavar="S", help="stop after S seconds of recording")
    p.add_argument(
        threshold_flag,
        dest="contact_threshold",
        type=float,
        default=50.0,
        help="contact: counts above the baseline per taxel (default 50)",
    )
    p.add_argument("--min-taxels", type=int, default=1, help="contact: taxels above the threshold (default 1)")
    p.add_argument(
        "--mode",
        choices=("peak", "all"),
        default="peak",
        help="one reading per contact (peak) or every contact frame (all)",
    )
    p.add_argument("--baseline-frames", type=int, default=5, help="idle frames averaged into the baseline (default 5)")
    p.add_argument(
        "--max-gap",
        type=float,
        default=0.1,
        metavar="S",
        help="reject readings with no pose sample within S seconds (default 0.1)",
    )
    p.add_argument("--timeout", type=float, default=1.0, metavar="S", help="serial answer timeout (default 1 s)")
    p.add_argument("--baudrate", type=int, default=115200)
    p.add_argument("--quiet", action="store_true", help="no progress line on stderr")


def register(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add emulate-wts, record, recover and recognize to an argparse subparsers object."""
    p = subparsers.add_parser("emulate-wts", help="serve an emulated WTS sensor on a pty (prints the device path)")
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--dataset", metavar="DIR", help="play an exploration of a recorded/simulated dataset")
    src.add_argument("--simulate", metavar="OBJECTS", help="simulate the exploration (e.g. paper20)")
    p.add_argument("--object", required=True, metavar="NAME", help="object name (or id)")
    p.add_argument("--exploration", type=int, default=0, help="exploration index (default 0)")
    p.add_argument("--seed", type=int, default=0, help="simulator seed (--simulate)")
    p.add_argument("--step-ms", type=int, default=200, help="script step, ms (default 200 = 5 frames/s)")
    p.add_argument("--lead-steps", type=int, default=8, help="idle steps before the first touch")
    p.add_argument("--gap-steps", type=int, default=3, help="idle steps between touches")
    p.add_argument("--noise", type=int, default=0, metavar="COUNTS", help="uniform noise on idle frames, counts")
    p.add_argument(
        "--faults", default="", metavar="SPEC", help="e.g. bit_flip=0.01,drop=0.01,garbage=0.01,stall=0.001,stall_s=0.3"
    )
    p.add_argument("--max-fps", type=float, default=270.0)
    p.add_argument(
        "--follow",
        action="store_true",
        help="(--simulate) the emulated arm touches where `iclap recognize --suggest` says (simulator in the loop)",
    )
    p.add_argument(
        "--patience-steps",
        type=int,
        default=25,
        help="--follow: idle steps to wait for a suggestion before the next path touch",
    )
    p.set_defaults(func=_cmd_emulate)

    p = subparsers.add_parser("record", help="record one exploration from a WTS sensor into a dataset")
    p.add_argument(
        "--sensor", required=True, metavar="PORT", help="serial port or pyserial URL of the WTS (e.g. /dev/wts)"
    )
    p.add_argument("--poses", required=True, metavar="SPEC", help="phantom | csv:PATH | fixed:x,y,z | sim[:PATH]")
    p.add_argument("--object", required=True, metavar="NAME")
    p.add_argument("--out", required=True, metavar="DATASET_DIR")
    p.add_argument("--max-contacts", type=int, default=None, metavar="N", help="stop after N contacts")
    p.add_argument("--journal", default=None, metavar="PATH", help="journal file (default DATASET_DIR/journals/...)")
    _add_segmentation(p)
    p.set_defaults(func=_cmd_record)

    p = subparsers.add_parser("recover", help="turn an interrupted recording journal into an exploration")
    p.add_argument("journal", metavar="JOURNAL")
    p.add_argument("--out", default=None, metavar="DATASET_DIR", help="dataset to append to (default: the journal's)")
    p.add_argument("--force", action="store_true", help="append even if the journal was already saved")
    p.set_defaults(func=_cmd_recover)

    p = subparsers.add_parser("recognize", help="recognise an object live, touch by touch")
    p.add_argument("--model", required=True, metavar="MODEL", help="recognizer file saved with save(path)")
    p.add_argument("--sensor", required=True, metavar="PORT")
    p.add_argument("--poses", required=True, metavar="SPEC")
    p.add_argument(
        "--threshold", type=float, default=0.9, help="stop when the top probability reaches this (default 0.9)"
    )
    p.add_argument("--max-touches", type=int, default=None, metavar="N", help="stop after N contacts")
    p.add_argument(
        "--min-touches", type=int, default=1, metavar="N", help="do not stop early before N contacts (default 1)"
    )
    p.add_argument(
        "--dataset", default=None, metavar="DIR", help="dataset whose object names to print (default: the model's)"
    )
    p.add_argument(
        "--suggest", action="store_true", help="print the next suggested touch after each contact (ActiveTouches)"
    )
    p.add_argument(
        "--suggest-file",
        default=None,
        metavar="PATH",
        help="also write suggestions here (default with --suggest: the file `emulate-wts --follow` on --sensor reads)",
    )
    p.add_argument(
        "--surfaces",
        default=None,
        metavar="DIR",
        help="plan against the dense contact surfaces of this dataset's explorations (the model's training "
        "data): ActiveTouches(criterion='surface'); default: replay the favourite's reference readings",
    )
    p.add_argument(
        "--posterior",
        choices=("recognizer", "policy"),
        default="recognizer",
        help="probabilities printed and stopped on: the recognizer's (default) or the suggesting policy's own "
        "(recognizer x evidence of the planned touches; needs --suggest)",
    )
    _add_segmentation(p, "--contact-threshold")
    p.set_defaults(func=_cmd_recognize)


_RECORD_FLAGS = {
    "rate_hz": "--rate",
    "duration_s": "--duration",
    "min_taxels": "--min-taxels",
    "baseline_frames": "--baseline-frames",
    "max_contacts": "--max-contacts",
    "mode": "--mode",
    "max_gap_s": "--max-gap",
    "out": "--out",
}
_RECOGNIZE_FLAGS = {**_RECORD_FLAGS, "max_contacts": "--max-touches", "min_touches": "--min-touches"}


def _err(msg: str, flags: dict[str, str] | None = None) -> int:
    """``iclap: error: MSG`` on stderr, exit status 2; a leading ``name:`` of the library becomes its flag."""
    from ..cli import flag_message

    print(f"iclap: error: {flag_message(msg, flags or {})}", file=sys.stderr)
    return 2


def _pick_exploration(ds, obj: str, index: int):
    names = {o.name: o.id for o in ds.objects}
    if obj in names:
        oid = names[obj]
    else:
        try:
            oid = int(obj)
        except ValueError:
            raise ValueError(f"--object: no object {obj!r}; known: {sorted(names)}") from None
    for e in ds.explorations:
        if e.object_id == oid and e.index == index:
            return ds.object_name(oid), e
    raise ValueError(f"--exploration: object {obj!r} has no exploration {index}")


def _cmd_emulate(args) -> int:
    from ..data import load_dataset
    from .emulator import Faults, TouchScript, WTSEmulator
    from .poses import sim_pose_file

    try:
        faults = Faults.parse(args.faults)
        if args.dataset:
            ds = load_dataset(args.dataset)
        else:
            from ..sim import PAPER20_NAMES, simulate_dataset

            if args.simulate != "paper20":
                return _err(f"--simulate: only 'paper20' can be served by name, got {args.simulate!r}")
            names = list(PAPER20_NAMES)
            if args.object in names:
                oid = names.index(args.object) + 1
            elif args.object.isdigit() and 1 <= int(args.object) <= len(names):
                oid = int(args.object)
            else:
                return _err(
                    f"--object: no object {args.object!r} in paper20; known: {names} (or an id 1..{len(names)})"
                )
            ds = simulate_dataset("paper20", explorations=args.exploration + 1, seed=args.seed, object_ids=[oid])
        name, exp = _pick_exploration(ds, args.object, args.exploration)
        if args.follow:
            if not args.simulate:
                return _err("--follow: needs --simulate (the object must be simulated to be touched anywhere)")
            from ..sim.loop import dataset_exploration
            from .follow import FollowScript, SuggestionFile, suggestion_file

            _, contacts, placed = dataset_exploration(
                exp.object_id, args.exploration, explorations=args.exploration + 1, seed=args.seed
            )
            channel = SuggestionFile("/dev/null")  # replaced once the device path is known
            script: Any = FollowScript(
                placed,
                contacts,
                channel,
                step_ms=args.step_ms,
                lead_steps=args.lead_steps,
                gap_steps=args.gap_steps,
                patience_steps=args.patience_steps,
                seed=args.seed,
            )
        else:
            script = TouchScript(
                exp, step_ms=args.step_ms, lead_steps=args.lead_steps, gap_steps=args.gap_steps, noise_counts=args.noise
            )
        emu = WTSEmulator(script, ds.sensor, max_fps=args.max_fps, faults=faults)
    except ValueError as exc:
        return _err(str(exc))
    path = emu.start_pty()
    pose_file = sim_pose_file(path)
    # Ctrl-C / SIGTERM stop the emulator cleanly from the moment it exists (also while it announces itself)
    signal.signal(signal.SIGTERM, lambda *_: (_ for _ in ()).throw(KeyboardInterrupt()))
    try:
        if args.follow:
            channel.path = suggestion_file(path)
            channel.clear()
            script.pose_file = pose_file
            print(f"suggestions: {channel.path}", flush=True)
        script.write_pose_csv(pose_file)
        print(f"device: {path}", flush=True)
        print(f"poses: {pose_file}", flush=True)
        print(
            (
                f"serving {name!r} exploration {exp.index}, following suggested touches (simulator in the loop); "
                "Ctrl-C to stop"
                if args.follow
                else f"serving {name!r} exploration {exp.index}: {len(exp)} touches over {script.duration_s:.1f} s "
                f"(restarts at every start-periodic); Ctrl-C to stop"
            ),
            file=sys.stderr,
            flush=True,
        )
        emu.wait()
    except KeyboardInterrupt:
        pass
    finally:
        emu.stop()
        try:
            pose_file.unlink()
        except OSError:
            pass
    return 0


def _open(args):
    from .driver import WTSSensor
    from .poses import parse_pose_spec

    if not (math.isfinite(args.max_gap) and args.max_gap >= 0):  # before the port is opened
        raise ValueError(f"--max-gap: expected a finite number of s >= 0, got {args.max_gap}")
    sensor = WTSSensor(args.sensor, baudrate=args.baudrate, timeout=args.timeout, retries=2)
    try:
        poses = parse_pose_spec(args.poses, sensor_port=args.sensor, max_gap_s=args.max_gap)
    except BaseException:
        sensor.close()
        raise
    return sensor, poses


def _acq_kwargs(args, threshold_key: str = "threshold") -> dict:
    return dict(
        rate_hz=args.rate,
        duration_s=args.duration,
        **{threshold_key: args.contact_threshold},
        min_taxels=args.min_taxels,
        mode=args.mode,
        baseline_frames=args.baseline_frames,
        progress=None if args.quiet else sys.stderr,
    )


def _cmd_record(args) -> int:
    from .driver import WTSError
    from .recorder import EXIT_NO_READINGS, EXIT_SENSOR_LOST, RecordingError, record_exploration

    try:
        sensor, poses = _open(args)
    except (ValueError, WTSError, RuntimeError) as exc:
        return _err(str(exc))
    try:
        rec, oid, index = record_exploration(
            sensor,
            poses,
            object_name=args.object,
            out=args.out,
            journal=args.journal,
            max_contacts=args.max_contacts,
            journal_header={"poses": args.poses},
            **_acq_kwargs(args),
        )
    except RecordingError as exc:  # disk full, I/O error, read-only or vanished folder: one line, a recover command
        print(f"iclap: {exc}", file=sys.stderr)
        return exc.exit_code
    except (ValueError, WTSError) as exc:
        return _err(str(exc), _RECORD_FLAGS)
    finally:
        sensor.close()
        poses.close()
    r = rec.readings
    lost = rec.end in ("disconnected", "timeout")
    cause = {"disconnected": "the sensor vanished (port closed)", "timeout": "the sensor stopped sending frames"}.get(
        rec.end, ""
    )
    if oid is None:
        if lost:
            print(
                f"iclap: sensor lost: {cause} after {rec.frames} frames and {rec.contacts} contacts; no contact reading to save, nothing added to {args.out}; journal {rec.journal}",
                file=sys.stderr,
            )
            return EXIT_SENSOR_LOST
        print(
            f"iclap: no contact reading recorded ({rec.frames} frames, {rec.contacts} contacts, {r.rejected} without a pose; "
            f"stopped: {rec.end}); nothing added to {args.out}; journal {rec.journal}",
            file=sys.stderr,
        )
        return EXIT_NO_READINGS
    print(
        f"saved exploration {index} of {args.object!r} (object id {oid}) to {args.out}: {len(r.frames)} readings "
        f"from {rec.frames} frames, {rec.contacts} contacts, {r.rejected} rejected (no pose), "
        f"{rec.stats['dropped']} dropped, {rec.stats['crc_errors']} crc errors; stopped: {rec.end}; journal {rec.journal}"
    )
    if lost:
        print(
            f"iclap: sensor lost: {cause} after {rec.frames} frames and {rec.contacts} contacts; what was received is saved (exploration {index} of {args.object!r} in {args.out})",
            file=sys.stderr,
        )
        return EXIT_SENSOR_LOST
    return 0


def _cmd_recover(args) -> int:
    from .recorder import EXIT_WRITE_FAILED, JournalError, recover_journal
    from .recorder.failures import describe_os_error

    try:
        contents, readings, saved = recover_journal(args.journal, args.out, force=args.force)
    except (JournalError, ValueError, FileExistsError) as exc:
        return _err(str(exc))
    except OSError as exc:  # disk full, read-only, locked by another writer: the journal is untouched, rerun later
        print(
            f"iclap: error: could not add the journal's exploration: {describe_os_error(exc) if exc.errno else exc}; the journal is unchanged, run the same command again once fixed",
            file=sys.stderr,
        )
        return EXIT_WRITE_FAILED
    what = "truncated last line dropped; " if contents.truncated else ""
    ended = contents.end or "interrupted (no end record)"
    msg = f"{args.journal}: {len(contents.frames)} frames, {len(readings.frames)} readings, {readings.rejected} rejected; {what}ended: {ended}"
    if saved is None:
        print(msg + "; no dataset given (--out), nothing written")
    else:
        target = args.out or contents.header.get("out")
        print(msg + f"; saved as exploration {saved[1]} of object id {saved[0]} in {target}")
    return 0


def _cmd_recognize(args) -> int:
    from .driver import WTSError
    from .live import recognize_live

    try:
        from ..recognizers import load_recognizer

        model = load_recognizer(args.model)
    except (FileNotFoundError, ValueError, ImportError) as exc:
        return _err(f"--model: {exc}")
    if args.min_touches is not None and args.max_touches is not None and args.min_touches > args.max_touches:
        return _err(f"--min-touches: {args.min_touches} is above --max-touches {args.max_touches}")
    names = None
    if args.dataset:
        from ..data import load_dataset

        ds = load_dataset(args.dataset)
        names = {o.id: o.name for o in ds.objects}
    suggest = on_suggest = None
    if (args.surfaces or args.posterior == "policy") and not (args.suggest or args.suggest_file):
        return _err("--surfaces and --posterior policy need --suggest (they are the suggesting policy's)")
    if args.suggest or args.suggest_file:
        try:
            from ..active import ActiveTouches

            if args.surfaces:
                from ..active import ObjectSurfaces
                from ..data import load_dataset

                sds = load_dataset(args.surfaces)
                surfaces = ObjectSurfaces.from_explorations(sds.explorations, model.classes_, sds.sensor)
                suggest = ActiveTouches(model, initial=None, criterion="surface", surfaces=surfaces)
            else:
                suggest = ActiveTouches(model, initial=None)
        except (ValueError, FileNotFoundError) as exc:
            return _err(f"--surfaces: {exc}" if args.surfaces else f"--suggest: {exc}")
        from .follow import SuggestionFile, suggestion_file

        on_suggest = SuggestionFile(args.suggest_file or suggestion_file(args.sensor)).put
    try:
        sensor, poses = _open(args)
    except (ValueError, WTSError, RuntimeError) as exc:
        return _err(str(exc))
    try:
        res = recognize_live(
            sensor,
            poses,
            model,
            threshold=args.threshold,
            max_touches=args.max_touches,
            min_touches=args.min_touches,
            names=names,
            suggest=suggest,
            on_suggest=on_suggest,
            posterior=args.posterior,
            **_acq_kwargs(args, threshold_key="contact_threshold"),
        )
    except (ValueError, WTSError) as exc:
        return _err(str(exc), _RECOGNIZE_FLAGS)
    finally:
        sensor.close()
        poses.close()
    return 0 if res.object_id is not None else 1


def main(argv: list[str] | None = None) -> int:
    """``python -m iclap_torch.sensors.cli COMMAND ...``: the rig commands alone (no torch import)."""
    parser = argparse.ArgumentParser(prog="iclap", description="WTS rig commands (same as the iclap subcommands).")
    register(parser.add_subparsers(dest="command", metavar="COMMAND"))
    from ..cli import dispatch  # the top-level CLI module imports no torch

    return dispatch(parser, argv)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
