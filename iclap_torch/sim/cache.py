"""A disk cache of simulated datasets, safe for many processes at once.

Sweep jobs (one process each, possibly on several machines sharing a file
system) that need the same simulated dataset simulate it once:

    from iclap_torch.sim.cache import simulation_settings, cached_simulation
    settings = simulation_settings({"objects": "paper20", "explorations": 5, "seed": 0})
    dataset = cached_simulation(settings, "~/.cache/iclap_torch")

The cache folder of a dataset is ``<data_dir>/sim/<objects>[_n<N>]_e<E>_s<seed>_<hash>``;
the hash covers the settings and the simulator's source code
(:func:`simulator_digest`), so a changed simulator simulates afresh. A miss
takes an exclusive file lock (``filelock.FileLock`` on ``<folder>.lock``), so
that concurrent jobs wait for the first one instead of simulating the same
dataset again; the dataset is written to a temporary folder and renamed into
place, so that no reader ever sees a half-written dataset (also where the
file system does not honour locks). :func:`dataset_from_config` builds the
dataset of an experiment's ``dataset`` settings (``kind: simulated`` or
``kind: recorded``).
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import shutil
import tempfile
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import cast

from ..data import TactileDataset, load_dataset, save_dataset

__all__ = [
    "simulation_settings",
    "simulator_digest",
    "cache_path",
    "cached_simulation",
    "dataset_from_config",
    "cache_worlds",
    "cache_simulations",
]

log = logging.getLogger(__name__)


def _plain(d) -> dict:
    """A plain dict of a mapping (an OmegaConf DictConfig included, resolved), without importing OmegaConf."""
    if hasattr(d, "_metadata") and hasattr(d, "_get_node"):  # an OmegaConf container
        from omegaconf import OmegaConf

        return cast(dict, OmegaConf.to_container(d, resolve=True))
    if not isinstance(d, Mapping):
        raise ValueError(f"dataset settings: expected a mapping, got {type(d).__name__}")
    return dict(d)


def simulation_settings(dcfg: Mapping) -> dict:
    """The ``simulate_dataset`` keyword arguments of a ``kind: simulated`` dataset config.

    Args:
        dcfg: mapping with ``objects`` (required) and optionally ``explorations`` (5),
            ``seed`` (0), ``num_objects`` (None), ``pose_jitter_mm`` (3.0, mm),
            ``pose_jitter_deg`` (5.0, deg), ``exploration`` ({ExplorationConfig fields}),
            ``sensor`` (None: the WTS), ``errors`` (None: no positioning errors;
            else {PositioningErrors fields}, the unset ones at their defaults).

    Returns:
        {objects, explorations, seed, num_objects, pose_jitter_mm, pose_jitter_deg, exploration}
        with plain Python values (the cache key), plus ``sensor`` and ``errors`` only when set,
        so that datasets without them keep their cache keys.

    Raises:
        ValueError: ``dcfg`` is not a mapping or has no ``objects``.
    """
    d = _plain(dcfg)
    if "objects" not in d:
        raise ValueError("dataset.objects: missing (e.g. 'paper20' or 'random1000')")
    extra = {}
    if d.get("sensor"):  # another simulated array, "ROWSxCOLS@PITCH" (absent or the WTS itself: no key)
        from ..data import WTS_0614_34A, SensorSpec

        spec = SensorSpec.parse(str(d["sensor"]))
        if spec.to_json() != WTS_0614_34A.to_json():
            extra["sensor"] = spec.to_json()
    errors = _error_settings(d.get("errors"))
    if errors is not None:  # the positioning error model (absent or all zero: same cache keys as before)
        extra["errors"] = errors
    return {
        **extra,
        "objects": d["objects"],
        "explorations": int(d.get("explorations", 5)),
        "seed": int(d.get("seed", 0)),
        "num_objects": _num_objects(d["objects"], d.get("num_objects")),
        "pose_jitter_mm": float(d.get("pose_jitter_mm", 3.0)),
        "pose_jitter_deg": float(d.get("pose_jitter_deg", 5.0)),
        "exploration": _exploration_settings(d.get("exploration")),
    }


def _num_objects(objects, num_objects):
    """None for every object of the family (so that 20 of paper20 and no limit share one cache entry)."""
    if num_objects is None or not isinstance(objects, str):
        return num_objects
    if objects == "paper20":
        from .objects import PAPER20_NAMES

        size = len(PAPER20_NAMES)
    elif objects == "random1000":
        from .meshes import USABLE_MESHES

        size = USABLE_MESHES
    else:
        return num_objects
    return None if int(num_objects) == size else int(num_objects)


def _exploration_settings(exploration) -> dict:
    """Every :class:`ExplorationConfig` field of ``dataset.exploration`` (checked by the class), numbers in the
    type of the field's default, so that equal settings (6 and 6.0, an explicit default) share one cache entry."""
    from dataclasses import fields, is_dataclass

    from .simulator import ExplorationConfig

    given = dict(exploration or {})
    try:
        cfg = ExplorationConfig(**given)
    except TypeError as exc:
        raise ValueError(f"dataset.exploration: {exc}") from exc

    def normal(value, default):
        if is_dataclass(value) and not isinstance(value, type):
            return {f.name: normal(getattr(value, f.name), getattr(default, f.name)) for f in fields(value)}
        if isinstance(value, (tuple, list)):
            ds = default if isinstance(default, (tuple, list)) and len(default) == len(value) else [None] * len(value)
            return [normal(v, dv) for v, dv in zip(value, ds)]
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            return value
        if isinstance(default, int) and not isinstance(default, bool) and float(value).is_integer():
            return int(value)
        return float(value)  # float fields, and numbers of fields whose default is None (e.g. rotation_start_deg)

    return cast(dict, normal(cfg, ExplorationConfig()))


def _error_settings(errors) -> dict | None:
    """The full :class:`~iclap_torch.sim.errors.PositioningErrors` fields of ``dataset.errors``, or None when
    it is unset (null / {}) or switches every error off (the dataset then equals the one without the model)."""
    if not errors:
        return None
    from .errors import PositioningErrors

    if isinstance(errors, PositioningErrors):
        pe = errors
    else:
        if not isinstance(errors, Mapping):
            raise ValueError(
                f"dataset.errors: expected a mapping of PositioningErrors fields, got {type(errors).__name__}"
            )
        try:
            pe = PositioningErrors(**dict(errors))
        except (TypeError, ValueError) as exc:
            raise ValueError(f"dataset.errors: {exc}") from exc
    if pe.measurement_free and pe.placement_tilt_deg == 0:
        return None
    return pe.to_dict()


def simulator_digest() -> str:
    """A 12-hex-digit digest of the simulator's source files (``sim/`` but its cache and CLI, and
    ``data/dataset.py``, ``data/geometry.py``, ``_checks.py``), so that a changed simulator misses the cache."""
    h = hashlib.sha1()
    sim = Path(__file__).resolve().parent
    pkg = sim.parent
    # the simulator, and what outside sim/ decides its data: the sensor specs and pad geometry, the checks
    files = [f for f in sorted(sim.rglob("*.py")) if f.name not in ("cache.py", "cli.py")]
    files += [pkg / "data" / "dataset.py", pkg / "data" / "geometry.py", pkg / "_checks.py"]
    for f in files:
        h.update(f.relative_to(pkg).as_posix().encode())
        h.update(f.read_bytes())
    return h.hexdigest()[:12]


def cache_path(settings: dict, data_dir: str | os.PathLike) -> Path:
    """Cache folder of a simulated dataset: ``<data_dir>/sim/<objects>[_n<N>]_e<explorations>_s<seed>_<hash>``
    (``<objects>`` is ``listK`` for a list of K objects).

    The hash covers the settings and the simulator's source code (:func:`simulator_digest`).
    """
    key = json.dumps({"settings": settings, "simulator": simulator_digest()}, sort_keys=True)
    digest = hashlib.sha1(key.encode()).hexdigest()[:10]
    n = "" if settings.get("num_objects") is None else f"_n{settings['num_objects']}"
    sj = settings.get("sensor")
    sz = "" if not sj else f"_{sj['rows']}x{sj['cols']}"
    objs = settings["objects"]
    family = objs if isinstance(objs, str) else f"list{len(objs)}"  # a list of names: its length (the hash has it)
    name = f"{family}{n}{sz}_e{settings['explorations']}_s{settings['seed']}_{digest}"
    return Path(os.path.expanduser(os.fspath(data_dir))) / "sim" / name


def cached_simulation(
    settings: dict, data_dir: str | os.PathLike, *, lock_timeout: float | None = None
) -> TactileDataset:
    """Load a simulated dataset from the cache, simulating and caching it on a miss.

    Args:
        settings: from :func:`simulation_settings`.
        data_dir: cache root (``~`` expanded); created if missing.
        lock_timeout: seconds to wait for another process that is simulating the same
            dataset (None: wait as long as it takes).

    Returns:
        the dataset.

    Raises:
        TimeoutError: the lock was not obtained within ``lock_timeout`` s.
    """
    from filelock import FileLock, Timeout

    path = cache_path(settings, data_dir)
    handed = _HANDOFF.pop(str(path), None)
    if handed is not None and (path / "dataset.json").exists():
        log.info("dataset: simulated just now, %s", path)
        return handed
    if (path / "dataset.json").exists():
        log.info("dataset: cached %s", path)
        return load_dataset(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    lock = FileLock(str(path.parent / f"{path.name}.lock"))
    t_wait = time.perf_counter()
    while True:
        try:
            lock.acquire(timeout=10.0 if lock_timeout is None else min(10.0, lock_timeout))
            break
        except Timeout:
            waited = time.perf_counter() - t_wait
            if lock_timeout is not None and waited >= lock_timeout:
                raise TimeoutError(
                    f"dataset cache: no lock on {path} within {lock_timeout} s "
                    "(another process is simulating it, or a stale lock on a file system without locks)"
                )
            log.info("dataset: waiting %.0f s for another process simulating %s", waited, path)
    try:
        if (path / "dataset.json").exists():  # simulated by the process that held the lock
            log.info("dataset: cached %s (simulated by another process)", path)
            return load_dataset(path)
        log.info("dataset: simulating %s (cached afterwards in %s)", settings, path)
        t0 = time.perf_counter()
        ds = _simulate(settings)
        log.info("dataset: simulated in %.1f s", time.perf_counter() - t0)
        _write(ds, settings, path)
        return ds
    finally:
        lock.release()


# Datasets that cache_simulations just simulated and wrote, for the one next cached_simulation of each
# (equal to reading them back, field for field and dtype for dtype; tested), so that a job that simulates
# its worlds does not read them again.
_HANDOFF: dict[str, TactileDataset] = {}


def _simulate(settings: dict, object_ids: Sequence[int] | None = None) -> TactileDataset:
    """``simulate_dataset`` of ``settings`` (from :func:`simulation_settings`), optionally of some objects only."""
    from .simulator import ExplorationConfig, simulate_dataset

    kwargs = {k: v for k, v in settings.items() if k != "exploration"}
    if "sensor" in kwargs:
        from ..data import SensorSpec

        sj = kwargs["sensor"]
        kwargs["sensor"] = SensorSpec(sj["name"], sj["rows"], sj["cols"], tuple(sj["pitch_mm"]), sj["full_scale"])
    return simulate_dataset(config=ExplorationConfig(**settings["exploration"]), object_ids=object_ids, **kwargs)


def _write(ds: TactileDataset, settings: dict, path: Path) -> None:
    """Save ``ds`` as the cache entry ``path``: written beside it, then renamed (readers never see half a dataset)."""
    tmp = Path(tempfile.mkdtemp(dir=path.parent, prefix=f".{path.name}."))
    try:
        save_dataset(ds, tmp, overwrite=True)
        (tmp / "settings.json").write_text(json.dumps(settings, indent=1, sort_keys=True))
        os.rename(tmp, path)
    except OSError:
        if not (path / "dataset.json").exists():
            raise
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)


def dataset_from_config(
    dcfg: Mapping, data_dir: str | os.PathLike, base_dir: str | os.PathLike | None = None
) -> TactileDataset:
    """The dataset of an experiment's ``dataset`` settings.

    Args:
        dcfg: mapping with ``kind``: ``"simulated"`` (the fields of :func:`simulation_settings`,
            loaded through :func:`cached_simulation`) or ``"recorded"`` (``path``: a folder
            in the iclap-tactile format); optional ``object_ids`` keeps only those objects.
        data_dir: cache root of simulated datasets.
        base_dir: folder that a relative recorded ``path`` is relative to (default: the
            current directory).

    Raises:
        ValueError: unknown ``kind``, or a recorded dataset without ``path``.
    """
    d = _plain(dcfg)
    kind = d.get("kind")
    if kind == "simulated":
        ds = cached_simulation(simulation_settings(d), data_dir)
    elif kind == "recorded":
        if not d.get("path"):
            raise ValueError("dataset.path: a recorded dataset needs the folder of the recording")
        path = Path(os.path.expanduser(str(d["path"])))
        if not path.is_absolute() and base_dir is not None:
            path = Path(base_dir) / path
        ds = load_dataset(path)
    else:
        raise ValueError(f"dataset.kind: expected 'simulated' or 'recorded', got {kind!r}")
    if d.get("object_ids") is not None:
        ds = ds.filter(object_ids=list(d["object_ids"]))
    return ds


def _simulate_part(settings: dict, object_ids: list[int]) -> TactileDataset:
    """One task of :func:`cache_simulations` in a worker process (one torch thread): some objects of a world."""
    from ..runtime import configure_threads

    configure_threads(1)
    return _simulate(settings, object_ids)


def cache_worlds(
    dcfg: Mapping, data_dir: str | os.PathLike, seeds: Sequence[int], n_jobs: int = 1, progress: bool = False
) -> list[Path]:
    """Simulate (or find cached) the independent worlds ``seeds`` of a simulated ``dataset`` config, in parallel.

    The worlds that are not cached yet are simulated by up to ``n_jobs`` worker processes (joblib's loky
    backend; -1: one per CPU core), one object per task with one torch thread (:func:`cache_simulations`),
    so every world is exactly the one a sequential run simulates (each world's seed fixes it) and
    concurrent runs share the cache safely. Afterwards :func:`dataset_from_config` with
    ``seed`` set loads each world from the cache.

    Args:
        dcfg: the ``dataset`` settings (``kind: simulated``; ``seed`` is replaced by each of ``seeds``).
        data_dir: cache root.
        seeds: the worlds' simulator seeds.
        n_jobs: worker processes (>= 1, or -1).
        progress: a tqdm bar (objects simulated, with an ETA).

    Returns:
        The cache folders of the worlds, in the order of ``seeds``.
    """
    d = _plain(dcfg)
    if d.get("kind") != "simulated":
        raise ValueError(f"dcfg: only a simulated dataset has worlds, got kind={d.get('kind')!r}")
    return cache_simulations(
        [simulation_settings({**d, "seed": int(s)}) for s in seeds], data_dir, n_jobs, progress=progress
    )


def cache_simulations(
    settings: Sequence[dict], data_dir: str | os.PathLike, n_jobs: int = 1, progress: bool = False
) -> list[Path]:
    """:func:`cached_simulation` of several datasets (``simulation_settings`` dicts), the uncached ones
    simulated by up to ``n_jobs`` worker processes (loky; -1: one per CPU core) with one torch thread each.

    Every object of every uncached dataset is one task of one pool (each object depends only on the
    world's seed, its id and the settings, :func:`~iclap_torch.sim.simulator.simulated_object_ids`), so
    the workers stay busy whatever the number of worlds; each dataset is assembled in object order and is
    exactly the one :func:`cached_simulation` simulates in one process. A dataset that another process
    cached meanwhile is kept (not overwritten). ``progress``: a tqdm bar over the objects (with an ETA).

    Returns the cache folders, in the order of ``settings``.
    """
    from ..runtime import resolve_jobs

    jobs = resolve_jobs(n_jobs)
    todo = [st for st in settings if not (cache_path(st, data_dir) / "dataset.json").exists()]
    if jobs == 1 or not todo:
        for st in todo:
            cached_simulation(st, data_dir)
        return [cache_path(st, data_dir) for st in settings]
    from joblib import Parallel, delayed

    from .simulator import simulated_object_ids

    tasks = [
        (w, [oid])
        for w, st in enumerate(todo)
        for oid in simulated_object_ids(st["objects"], st.get("num_objects"), st["seed"])
    ]
    log.info("dataset: simulating %d world(s), %d objects, in %d processes", len(todo), len(tasks), jobs)
    t0 = time.perf_counter()
    parts: list[list[TactileDataset]] = [[] for _ in todo]
    out = Parallel(n_jobs=min(jobs, len(tasks)), backend="loky", return_as="generator")(
        delayed(_simulate_part)(todo[w], ids) for w, ids in tasks
    )
    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=len(tasks), desc="simulating objects", unit="object")
    try:
        for (w, _), part in zip(tasks, out):
            parts[w].append(part)
            if bar is not None:
                bar.update(1)
    finally:
        if bar is not None:
            bar.close()
    log.info("dataset: simulated in %.1f s", time.perf_counter() - t0)
    from filelock import FileLock

    for st, ps in zip(todo, parts):
        path = cache_path(st, data_dir)
        path.parent.mkdir(parents=True, exist_ok=True)
        ds = TactileDataset(
            ps[0].sensor, [o for p in ps for o in p.objects], [e for p in ps for e in p.explorations], ps[0].meta
        )
        with FileLock(str(path.parent / f"{path.name}.lock")):
            if not (path / "dataset.json").exists():
                _write(ds, st, path)
                _HANDOFF[str(path)] = ds  # the next cached_simulation of it takes it instead of reading it back
    return [cache_path(st, data_dir) for st in settings]
