"""Per-stage wall-clock profile of long jobs: where an evaluation spends its time.

The library marks its expensive stages with :func:`stage` (descriptor
extraction, k-means, the ``auto`` inner searches, registration); nothing is
recorded unless a :func:`profile` is active, and then each stage costs two
``perf_counter`` calls. Stages nest: a stage entered inside another is recorded
under its path, e.g. ``("iclap/zernike", "fit", "label_scale auto",
"registration")``.

    with profile() as prof:
        leave_one_out(dataset, recognizers)     # leave_one_out opens a stage per method and fit/predict
    print(prof.markdown())                      # the aggregated table (seconds, calls, share)

Times are wall-clock seconds (``time.perf_counter``) and this process's CPU
seconds (``time.process_time``, all threads), inclusive of the stages nested
inside; ``self`` is the time not spent in a nested stage. On a shared,
loaded machine the CPU seconds are the steadier measure (wall time includes
waiting for a core).
Single-threaded bookkeeping: stages entered from other threads are recorded
under that thread's own stack.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager

__all__ = ["StageProfile", "merge_profile", "profile", "stage", "profiling"]

_active: list[StageProfile] = []
_local = threading.local()


def _stack() -> list[str]:
    s = getattr(_local, "stack", None)
    if s is None:
        s = _local.stack = []
    return s


class StageProfile:
    """Accumulated stage timings: {path (tuple of stage names): [wall seconds, calls, CPU seconds]}."""

    def __init__(self) -> None:
        self.totals: dict[tuple[str, ...], list[float]] = {}
        self.started = time.perf_counter()
        self.started_cpu = time.process_time()
        self.wall_s: float | None = None
        self.cpu_s: float | None = None
        self.worker_cpu_s = 0.0  # CPU seconds of worker processes merged in (merge_profile)

    def add_calls(self, path: tuple[str, ...], seconds: float, calls: int, cpu_seconds: float) -> None:
        """Add ``calls`` recorded calls of ``path`` at once (the totals of another profile)."""
        entry = self.totals.setdefault(path, [0.0, 0, 0.0])
        entry[0] += seconds
        entry[1] += int(calls)
        entry[2] += cpu_seconds

    def add(self, path: tuple[str, ...], seconds: float, cpu_seconds: float = 0.0) -> None:
        entry = self.totals.setdefault(path, [0.0, 0, 0.0])
        entry[0] += seconds
        entry[1] += 1
        entry[2] += cpu_seconds

    def self_seconds(self, path: tuple[str, ...], cpu: bool = False) -> float:
        """Wall (or ``cpu``) seconds of ``path`` not spent in stages nested directly inside it."""
        col = 2 if cpu else 0
        total = self.totals.get(path, [0.0, 0, 0.0])[col]
        inner = sum(v[col] for p, v in self.totals.items() if len(p) == len(path) + 1 and p[: len(path)] == path)
        return total - inner

    def by_stage(self, skip: int = 0) -> dict[str, list[float]]:
        """{stage path without its first ``skip`` names, joined by " / ": [self wall s, calls, self CPU s]}.

        ``skip=1`` drops the method names that :func:`~iclap_torch.evaluation.leave_one_out`
        puts first, so that e.g. every method's "fit / k-means" adds up in one row (paths of at most
        ``skip`` names are kept whole).
        """
        out: dict[str, list[float]] = {}
        for path, (_, calls, _) in self.totals.items():
            key = " / ".join(path[skip:] if len(path) > skip else path)
            entry = out.setdefault(key, [0.0, 0, 0.0])
            entry[0] += self.self_seconds(path)
            entry[1] += int(calls)
            entry[2] += self.self_seconds(path, cpu=True)
        return out

    def to_dict(self) -> dict:
        """JSON-ready: {"wall_s", "cpu_s", "stages": [{"path", "seconds", "self_seconds", "cpu_seconds",
        "self_cpu_seconds", "calls"}]}."""
        return {
            "wall_s": self.wall_s,
            "cpu_s": self.cpu_s,
            "stages": [
                {
                    "path": list(p),
                    "seconds": v[0],
                    "self_seconds": self.self_seconds(p),
                    "cpu_seconds": v[2],
                    "self_cpu_seconds": self.self_seconds(p, cpu=True),
                    "calls": int(v[1]),
                }
                for p, v in sorted(self.totals.items())
            ],
        }

    def markdown(self, skip: int = 1, total_s: tuple[float, float] | None = None, min_share: float = 0.0) -> str:
        """Table of :meth:`by_stage` (self CPU and wall seconds, calls, share of the CPU time), largest first.

        Args:
            skip: leading path names merged (1: over methods, 0: one row per method and stage).
            total_s: (wall, CPU) seconds of the whole job for the "not in a stage" and total rows
                (default: the profile's own, once it has ended).
            min_share: rows below this share (0..1) of the CPU time are merged into "other".
        """
        rows = self.by_stage(skip)
        wall, cpu = total_s if total_s is not None else (self.wall_s, self.cpu_s)
        denom = cpu or sum(v[2] for v in rows.values()) or 1.0
        lines = ["| stage | self CPU s | self wall s | calls | share (CPU) |", "|---|---:|---:|---:|---:|"]
        other = [0.0, 0.0]
        for key, (sec, calls, csec) in sorted(rows.items(), key=lambda kv: -kv[1][2]):
            if csec / denom < min_share:
                other[0] += sec
                other[1] += csec
                continue
            lines.append(f"| {key} | {csec:.2f} | {sec:.2f} | {calls} | {100 * csec / denom:.1f} % |")
        if other[1] or other[0]:
            lines.append(
                f"| other (each < {100 * min_share:.1f} %) | {other[1]:.2f} | {other[0]:.2f} | | "
                f"{100 * other[1] / denom:.1f} % |"
            )
        if wall is not None and cpu is not None:
            rest_w = wall - sum(v[0] for v in rows.values())
            rest_c = cpu - sum(v[2] for v in rows.values())
            lines.append(
                f"| not in a stage (draws, clones, glue) | {rest_c:.2f} | {rest_w:.2f} | | {100 * rest_c / denom:.1f} % |"
            )
            lines.append(f"| **total** | {cpu:.2f} | {wall:.2f} | | 100 % |")
        return "\n".join(lines) + "\n"


def profiling() -> bool:
    """True while a :func:`profile` is collecting."""
    return bool(_active)


@contextmanager
def profile() -> Iterator[StageProfile]:
    """Collect the :func:`stage` timings of the code run inside (nested profiles all collect)."""
    prof = StageProfile()
    _active.append(prof)
    try:
        yield prof
    finally:
        _active.remove(prof)
        prof.wall_s = time.perf_counter() - prof.started
        prof.cpu_s = time.process_time() - prof.started_cpu + prof.worker_cpu_s


def merge_profile(worker: dict) -> None:
    """Add a worker process's profile (its :meth:`StageProfile.to_dict`) to the active profiles.

    Its stages are recorded under the caller's current stage path and its CPU seconds join the total
    (``cpu_s``), so shares stay shares of all the CPU time the job used; stage wall seconds of workers that
    ran side by side add up to more than the job's wall time. Nothing happens when no profile is active.
    """
    if not _active:
        return
    prefix = tuple(_stack())
    for prof in list(_active):
        for row in worker.get("stages", []):
            prof.add_calls(prefix + tuple(row["path"]), row["seconds"], row["calls"], row["cpu_seconds"])
        prof.worker_cpu_s += float(worker.get("cpu_s") or 0.0)


@contextmanager
def stage(name: str) -> Iterator[None]:
    """Time the block as stage ``name`` (nested under the enclosing stages); free when not profiling."""
    if not _active:
        yield
        return
    stack = _stack()
    stack.append(str(name))
    path = tuple(stack)
    t0, c0 = time.perf_counter(), time.process_time()
    try:
        yield
    finally:
        dt, dc = time.perf_counter() - t0, time.process_time() - c0
        stack.pop()
        for prof in list(_active):
            prof.add(path, dt, dc)
