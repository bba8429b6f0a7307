"""The ``iclap`` console command.

Each subpackage that offers commands has a ``cli`` module with a
``register(subparsers)`` function adding its subcommands; every subcommand
sets ``func(args) -> int`` as its handler.
"""

from __future__ import annotations

import argparse
import importlib
import importlib.util
import sys

# Modules whose ``register(subparsers)`` adds subcommands, in help order.
_COMMAND_MODULES = (
    "iclap_torch.data.cli",  # check
    "iclap_torch.sim.cli",  # simulate, show
    "iclap_torch.data.importers.cli",  # import images|csv|rosbag
    "iclap_torch.features.cli",  # features-figure
    "iclap_torch.registration.cli",  # build-kernel
    "iclap_torch.sensors.cli",  # emulate-wts, record, recover, recognize
)


def flag_message(msg: str, flags: dict[str, str]) -> str:
    """``msg`` with a leading ``name:`` of a library argument (``"per_object: must be >= 1"``) replaced by the
    command-line flag it came from (``"--per-object: must be >= 1"``); other messages unchanged."""
    name, sep, rest = msg.partition(":")
    return f"{flags[name.strip()]}:{rest}" if sep and name.strip() in flags else msg


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="iclap", description="iCLAP tactile object recognition tools.")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in _COMMAND_MODULES:
        if importlib.util.find_spec(name) is None:
            continue
        importlib.import_module(name).register(sub)
    return parser


def dispatch(parser: argparse.ArgumentParser, argv: list[str] | None = None) -> int:
    """Parse ``argv`` and run the chosen subcommand's ``func``; help and exit code 2 without one.

    What the handlers leave uncaught and is no bug of the program becomes one line on stderr instead of a
    traceback: Ctrl-C (``iclap COMMAND: interrupted``, exit 130), an operating-system error on a path
    (permissions, a file where a folder is expected, a full disk; exit 2) and an unreadable dataset (exit 2).
    """
    from .data import DatasetFormatError

    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    name = f"iclap {args.command}"
    try:
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        print(f"{name}: interrupted", file=sys.stderr)
        return 130
    except DatasetFormatError as exc:
        print(f"{name}: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:
        where = f" {exc.filename!s}" if getattr(exc, "filename", None) else ""
        print(f"{name}:{where}: {exc.strerror or exc}", file=sys.stderr)
        return 2


def main(argv: list[str] | None = None) -> int:
    from .runtime import configure_threads

    configure_threads()  # before the subcommands import torch: idle OpenMP threads sleep
    return dispatch(build_parser(), argv)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
