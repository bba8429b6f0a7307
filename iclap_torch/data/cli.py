"""``iclap`` subcommands of the data layer: check."""

from __future__ import annotations

import argparse
import sys

__all__ = ["register"]


def register(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add ``check`` to an argparse subparsers object."""
    p = subparsers.add_parser(
        "check", help="list the problems of a dataset folder; --repair moves orphan and temp files aside"
    )
    p.add_argument("dataset", metavar="DIR")
    p.add_argument(
        "--repair", action="store_true", help="move orphan .npz and temp files of interrupted writes into DIR/orphans/"
    )
    p.add_argument(
        "--lock-timeout",
        type=float,
        default=60.0,
        metavar="S",
        help="wait at most S seconds for a writer holding the dataset (default 60)",
    )
    p.set_defaults(func=_cmd_check)


def _cmd_check(args: argparse.Namespace) -> int:
    from .check import check_dataset
    from .lock import DatasetLockedError

    try:
        report = check_dataset(args.dataset, repair=args.repair, lock_timeout_s=args.lock_timeout)
    except (ValueError, DatasetLockedError) as exc:
        print(f"iclap: error: {exc}", file=sys.stderr)
        return 2
    for p in report.problems:
        print(str(p))
    left = [p for p in report.problems if not p.repaired]
    fixable = [p for p in left if p.repairable]
    summary = (
        f"{args.dataset}: {report.explorations} explorations of {report.objects} objects load; "
        f"{len(report.problems)} problem(s), {len(report.problems) - len(left)} repaired, {len(left)} left"
    )
    if fixable:
        summary += f" ({len(fixable)} repairable: iclap check {args.dataset} --repair)"
    print(summary)
    return 0 if not left else 1
