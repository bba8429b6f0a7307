"""Process-wide thread settings for entry points (scripts, CLIs, launched sweep jobs).

The library itself changes no process state when imported. Entry points call
:func:`configure_threads` once, as early as possible (before ``import torch``
where they can), and every process that a sweep launcher starts calls it again
at the start of its job:

    from iclap_torch.runtime import configure_threads
    configure_threads(1)          # one torch thread, idle OpenMP threads sleep

Why: idle OpenMP threads of torch spin on their core by default, which makes 2
threads slower than 1 on a loaded 2-core machine (measured: up to 10x on the
feature and ICP benchmarks), and several sweep jobs on one machine each
starting one thread per core oversubscribe it (measured: a 2-job sweep on Ray
4-5x slower than the same jobs one after the other).
``OMP_WAIT_POLICY`` only acts if set before the OpenMP runtime is loaded
(``import torch``); in a process that imported torch already the function
still sets the thread count and exports the variables to child processes, and
reports ``wait_policy_in_effect=False``.

Scripts that share code with a sibling script (``experiments/active.py`` uses
the dataset and method builders of ``experiments/recognize.py``) load it with
:func:`load_script`, without putting the scripts' folder on ``sys.path``.

This module imports nothing heavy: torch only inside the call, and only when it
sets a thread count or torch is loaded already.
"""

from __future__ import annotations

import importlib.util
import os
import sys
import types
from pathlib import Path

__all__ = ["configure_threads", "load_script", "resolve_jobs", "THREAD_ENV_VARS"]

# Variables read by the OpenMP / BLAS runtimes at load time for their thread counts.
THREAD_ENV_VARS = ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS")


def configure_threads(num_threads: int | None = None, *, wait_policy: str | None = "PASSIVE") -> dict:
    """Set torch's thread count and the OpenMP settings of this process and its children.

    Args:
        num_threads: torch intra-op threads (``torch.set_num_threads``), a positive
            int, or None to keep torch's default (one per core). When given, the
            OpenMP/BLAS thread variables (:data:`THREAD_ENV_VARS`) are set to it too,
            so that child processes (e.g. a launcher's workers) start with it.
        wait_policy: ``OMP_WAIT_POLICY`` to set unless the user set one already
            ("PASSIVE": idle threads sleep; "ACTIVE": they spin), or None to leave it.

    Returns:
        {"num_threads": torch threads now (int; None if torch is not imported yet), "wait_policy": the variable's value or None,
        "wait_policy_in_effect": False when torch was imported before this call and the
        variable was not already set then (so the OpenMP runtime did not read it)}.

    Raises:
        ValueError: ``num_threads`` is not a positive int or None; ``wait_policy``
            is not "PASSIVE", "ACTIVE" or None.
    """
    if num_threads is not None:
        if isinstance(num_threads, bool) or not isinstance(num_threads, int) or num_threads < 1:
            raise ValueError(f"num_threads: expected a positive int or None, got {num_threads!r}")
    if wait_policy is not None:
        if not isinstance(wait_policy, str) or wait_policy.upper() not in ("PASSIVE", "ACTIVE"):
            raise ValueError(f"wait_policy: expected 'PASSIVE', 'ACTIVE' or None, got {wait_policy!r}")
    torch_loaded = "torch" in sys.modules
    was_set = "OMP_WAIT_POLICY" in os.environ
    if wait_policy is not None:
        os.environ.setdefault("OMP_WAIT_POLICY", wait_policy.upper())
    if num_threads is not None:
        for var in THREAD_ENV_VARS:
            os.environ[var] = str(num_threads)
    threads = None
    if num_threads is not None or torch_loaded:  # torch is imported only to set a thread count
        import torch

        if num_threads is not None:
            torch.set_num_threads(num_threads)
        threads = int(torch.get_num_threads())
    policy = os.environ.get("OMP_WAIT_POLICY")
    return {
        "num_threads": threads,
        "wait_policy": policy,
        "wait_policy_in_effect": policy is not None and (not torch_loaded or was_set),
    }


def load_script(path: str | os.PathLike, name: str | None = None) -> types.ModuleType:
    """The module of a script that is not part of a package (e.g. ``experiments/recognize.py``).

    No ``sys.path`` change: the file is executed once as module ``name``
    (default: its stem) and registered in ``sys.modules`` under that name, so
    a second call, from this script or another, returns the same module.

    Args:
        path: the ``.py`` file.
        name: module name (default the file name without ``.py``).

    Returns:
        The module.

    Raises:
        FileNotFoundError: ``path`` is not a file.
        ValueError: ``sys.modules[name]`` is the module of another file.
    """
    file = Path(path).resolve()
    if not file.is_file():
        raise FileNotFoundError(f"path: no script {file}")
    name = file.stem if name is None else str(name)
    loaded = sys.modules.get(name)
    if loaded is not None:
        where = getattr(loaded, "__file__", None)
        if where is None or Path(where).resolve() != file:
            raise ValueError(f"name: module {name!r} is already loaded from {where}, not from {file}")
        return loaded
    spec = importlib.util.spec_from_file_location(name, file)
    if spec is None or spec.loader is None:
        raise ValueError(f"path: {file} cannot be loaded as a Python module")
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    try:
        spec.loader.exec_module(module)
    except BaseException:
        del sys.modules[name]  # no half-executed module left behind
        raise
    return module


def resolve_jobs(n_jobs: object, tasks: int | None = None, name: str = "n_jobs") -> int:
    """Worker processes for ``tasks`` tasks: ``n_jobs`` >= 1, or -1 for one per CPU core; at most ``tasks``
    (when given) and at least 1.

    Raises:
        ValueError: naming ``name``, when ``n_jobs`` is not a positive integer or -1.
    """
    import numbers

    if isinstance(n_jobs, bool) or not isinstance(n_jobs, numbers.Integral) or (n_jobs < 1 and n_jobs != -1):
        raise ValueError(f"{name}: expected a positive integer or -1 (one per CPU core), got {n_jobs!r}")
    jobs = (os.cpu_count() or 1) if n_jobs == -1 else int(n_jobs)
    return max(1, jobs if tasks is None else min(jobs, int(tasks)))
