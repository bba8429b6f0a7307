"""Fuzzed loaders: every hostile input raises the library's error class naming the file, never anything else.

Hypothesis, derandomized (the same examples on every run, no deadline: nothing is
timed). CI runs ``ICLAP_FUZZ_EXAMPLES`` examples per test (default 30); the full
run is ``ICLAP_FUZZ_EXAMPLES=2000 python -m pytest -m slow tests/test_fuzz_loaders.py``.
"""

from __future__ import annotations

import copy
import io
import json
import os
import shutil
import tempfile
import tracemalloc
import warnings
import zipfile
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from iclap_torch.data import (
    DatasetFormatError,
    Exploration,
    ObjectInfo,
    SensorSpec,
    TactileDataset,
    load_dataset,
    save_dataset,
)
from iclap_torch.sensors.recorder import JournalError, read_journal, recover_journal

pytestmark = pytest.mark.slow

EXAMPLES = int(os.environ.get("ICLAP_FUZZ_EXAMPLES", "30"))
FUZZ = settings(
    max_examples=EXAMPLES, derandomize=True, deadline=None, database=None, suppress_health_check=list(HealthCheck)
)
MEMORY_LIMIT = 64 << 20  # bytes a load may allocate (tracemalloc peak), far below "gigabytes"
SPEC = SensorSpec()


def _dataset() -> TactileDataset:
    rng = np.random.default_rng(0)
    exps = []
    for oid, idx, T in [(1, 0, 4), (1, 1, 3), (2, 0, 5)]:
        q = rng.normal(size=(T, 4))
        q /= np.linalg.norm(q, axis=1, keepdims=True)
        exps.append(
            Exploration(
                oid,
                idx,
                rng.integers(0, 4096, (T, 14, 6)),
                rng.normal(size=(T, 3)) * 40,
                np.arange(T) * 0.2,
                q,
                rng.integers(0, 30, (14, 6)),
            )
        )
    return TactileDataset(SPEC, [ObjectInfo(1, "mug"), ObjectInfo(2, "pen")], exps, {"note": "fuzz"})


@pytest.fixture(scope="module")
def good(tmp_path_factory) -> Path:
    return save_dataset(_dataset(), tmp_path_factory.mktemp("good"))


class _Copy:
    """A fresh copy of the good dataset per example."""

    def __init__(self, src: Path) -> None:
        self.src = src

    def __enter__(self) -> Path:
        self.tmp = tempfile.mkdtemp(prefix="fuzz-")
        dst = Path(self.tmp) / "ds"
        shutil.copytree(self.src, dst, ignore=shutil.ignore_patterns(".iclap.lock"))
        return dst

    def __exit__(self, *exc) -> None:
        shutil.rmtree(self.tmp, ignore_errors=True)


def _load_or_format_error(root: Path, names: tuple[str, ...]):
    """load_dataset succeeds, or raises DatasetFormatError naming one of ``names``; bounded memory."""
    tracemalloc.start()
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            return load_dataset(root)
    except DatasetFormatError as exc:
        assert any(n in str(exc) for n in names), str(exc)
        return None
    finally:
        peak = tracemalloc.get_traced_memory()[1]
        tracemalloc.stop()
        assert peak < MEMORY_LIMIT, f"load allocated {peak / 2**20:.0f} MiB"


json_values = st.recursive(
    st.none()
    | st.booleans()
    | st.integers()
    | st.integers(min_value=-(2**70), max_value=2**70)
    | st.floats()
    | st.text(max_size=20),
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=8), inner, max_size=4),
    max_leaves=12,
)


def _paths(doc, prefix=()):
    yield prefix
    if isinstance(doc, dict):
        for k, v in doc.items():
            yield from _paths(v, prefix + (k,))
    elif isinstance(doc, list):
        for i, v in enumerate(doc):
            yield from _paths(v, prefix + (i,))


@st.composite
def mutated_index(draw, doc):
    doc = copy.deepcopy(doc)
    for _ in range(draw(st.integers(1, 3))):
        paths = [p for p in _paths(doc) if p]
        if not paths:
            break
        path = draw(st.sampled_from(paths))
        parent = doc
        for k in path[:-1]:
            parent = parent[k]
        action = draw(st.sampled_from(["replace", "delete", "duplicate"]))
        if action == "replace":
            parent[path[-1]] = draw(json_values)
        elif action == "delete":
            del parent[path[-1]]
        elif isinstance(parent, list):
            parent.append(copy.deepcopy(parent[path[-1]]))
        else:
            parent[draw(st.text(max_size=6))] = copy.deepcopy(parent[path[-1]])
    return doc


def _names(root: Path) -> tuple[str, ...]:
    return ("dataset.json",) + tuple(p.name for p in root.glob("*.npz")) + (str(root),)


@FUZZ
@given(data=st.data())
def test_fuzz_dataset_json_fields(good, data):
    doc = json.loads((good / "dataset.json").read_text())
    bad = data.draw(mutated_index(doc))
    with _Copy(good) as root:
        (root / "dataset.json").write_text(json.dumps(bad))
        _load_or_format_error(root, _names(root))


@FUZZ
@given(
    cut=st.integers(0, 10_000),
    flips=st.lists(st.tuples(st.integers(0, 10_000), st.integers(0, 7)), max_size=4),
    junk=st.binary(max_size=40),
)
def test_fuzz_dataset_json_bytes(good, cut, flips, junk):
    raw = bytearray((good / "dataset.json").read_bytes())
    raw = raw[: cut % (len(raw) + 1)] + junk
    for pos, bit in flips:
        if raw:
            raw[pos % len(raw)] ^= 1 << bit
    with _Copy(good) as root:
        (root / "dataset.json").write_bytes(bytes(raw))
        _load_or_format_error(root, ("dataset.json",))


@FUZZ
@given(
    which=st.integers(0, 2),
    cut=st.one_of(st.none(), st.integers(0, 20_000)),
    flips=st.lists(st.tuples(st.integers(0, 20_000), st.integers(0, 7)), max_size=8),
)
def test_fuzz_npz_truncated_and_bit_flipped(good, which, cut, flips):
    with _Copy(good) as root:
        f = sorted(root.glob("*.npz"))[which]
        raw = bytearray(f.read_bytes())
        if cut is not None:
            raw = raw[: cut % (len(raw) + 1)]
        for pos, bit in flips:
            if raw:
                raw[pos % len(raw)] ^= 1 << bit
        f.write_bytes(bytes(raw))
        _load_or_format_error(root, (f.name,))


DTYPES = [
    "bool",
    "int8",
    "uint8",
    "int16",
    "uint16",
    "int32",
    "uint32",
    "int64",
    "uint64",
    "float16",
    "float32",
    "float64",
    "longdouble",
    "complex64",
    "complex128",
    "U3",
    "S3",
    "V4",
    "datetime64[s]",
    "timedelta64[ms]",
    [("a", "<i4"), ("b", "<f8")],
]


def _write_npz(path: Path, arrays: dict) -> None:
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    path.write_bytes(buf.getvalue())


@FUZZ
@given(
    key=st.sampled_from(["frames", "positions", "timestamps", "orientations", "baseline"]),
    dtype=st.sampled_from(DTYPES),
    seed=st.integers(0, 2**16),
)
def test_fuzz_npz_wrong_dtypes(good, key, dtype, seed):
    with _Copy(good) as root:
        f = sorted(root.glob("*.npz"))[0]
        with np.load(f) as z:
            arrays = {k: z[k] for k in z.files}
        rng = np.random.default_rng(seed)
        a = arrays[key]
        raw = rng.integers(0, 256, a.size * np.dtype(dtype).itemsize, dtype=np.uint8)
        arrays[key] = np.frombuffer(raw.tobytes(), dtype=dtype).reshape(a.shape)
        _write_npz(f, arrays)
        _load_or_format_error(root, (f.name,))


def _npz_with_header(path: Path, key: str, shape: tuple, descr: str, payload: bytes, others: dict) -> None:
    from numpy.lib import format as npformat

    buf = io.BytesIO()
    npformat.write_array_header_2_0(buf, {"descr": descr, "fortran_order": False, "shape": shape})
    with zipfile.ZipFile(path, "w", compression=zipfile.ZIP_DEFLATED) as zf:
        zf.writestr(f"{key}.npy", buf.getvalue() + payload)
        for k, v in others.items():
            b = io.BytesIO()
            np.save(b, v)
            zf.writestr(f"{k}.npy", b.getvalue())


@FUZZ
@given(
    key=st.sampled_from(["frames", "positions", "timestamps", "baseline"]),
    shape=st.lists(st.integers(0, 2**40), min_size=1, max_size=4).map(tuple),
    descr=st.sampled_from(["<u2", "<f8", "|u1", "<i8"]),
    payload=st.binary(max_size=64),
    zeros=st.integers(0, 1 << 20),
)
def test_fuzz_npz_huge_declared_shapes_do_not_allocate(good, key, shape, descr, payload, zeros):
    with _Copy(good) as root:
        f = sorted(root.glob("*.npz"))[0]
        with np.load(f) as z:
            others = {k: z[k] for k in z.files if k != key}
        _npz_with_header(f, key, shape, descr, payload + bytes(zeros), others)  # zeros compress ~1000:1
        _load_or_format_error(root, (f.name,))


def test_huge_shape_known_answer(good):
    """A 2 TB header over a few bytes: refused from the header, before any allocation."""
    with _Copy(good) as root:
        f = sorted(root.glob("*.npz"))[0]
        with np.load(f) as z:
            others = {k: z[k] for k in z.files if k != "frames"}
        _npz_with_header(f, "frames", (10**9, 14, 6), "<u2", b"\0" * 100, others)
        with pytest.raises(DatasetFormatError, match=rf"{f.name}.*frames.*header says shape \(1000000000, 14, 6\)"):
            load_dataset(root)
        assert _load_or_format_error(root, (f.name,)) is None


# ---------------------------------------------------------------- the journal reader


@pytest.fixture(scope="module")
def journal_lines() -> list[bytes]:
    rng = np.random.default_rng(1)
    header = {
        "format": "iclap-wts-journal",
        "version": 1,
        "sensor": SPEC.to_json(),
        "object": "mug",
        "out": None,
        "rate_hz": 100.0,
        "threshold": 50.0,
        "min_taxels": 1,
        "mode": "peak",
        "clock": "device",
    }
    recs = [header, {"t0_ms": 1000}, {"baseline": [10] * 84, "n": 5}]
    for k in range(12):
        load = 400 if 3 <= k % 6 <= 4 else 0
        recs.append(
            {
                "t": 1000 + 10 * k,
                "h": 1.0 + k,
                "v": (10 + load + rng.integers(0, 5, 84)).tolist(),
                "p": [1.0, 2.0, float(k)],
                "q": None,
            }
        )
    recs.append({"end": "duration", "stats": {"dropped": 0}})
    return [json.dumps(r).encode() for r in recs]


def _read_or_journal_error(path: Path):
    tracemalloc.start()
    try:
        c = read_journal(path)
        try:
            recover_journal(path, out=None)  # parse only: the readings must build too
        except JournalError as exc:
            assert str(path) in str(exc)
        return c
    except JournalError as exc:
        assert str(path) in str(exc), str(exc)
        return None
    finally:
        peak = tracemalloc.get_traced_memory()[1]
        tracemalloc.stop()
        assert peak < MEMORY_LIMIT


@FUZZ
@given(data=st.data())
def test_fuzz_journal_records(journal_lines, data):
    lines = list(journal_lines)
    for _ in range(data.draw(st.integers(1, 3))):
        i = data.draw(st.integers(0, len(lines) - 1))
        rec = json.loads(lines[i])
        rec = data.draw(mutated_index(rec)) if rec else rec
        lines[i] = json.dumps(rec).encode()
    with tempfile.TemporaryDirectory() as d:
        p = Path(d) / "j.wtsj.jsonl"
        p.write_bytes(b"\n".join(lines) + b"\n")
        _read_or_journal_error(p)


@FUZZ
@given(
    cut=st.integers(0, 100_000),
    flips=st.lists(st.tuples(st.integers(0, 100_000), st.integers(0, 7)), max_size=6),
    junk=st.binary(max_size=30),
)
def test_fuzz_journal_bytes(journal_lines, cut, flips, junk):
    raw = bytearray(b"\n".join(journal_lines) + b"\n")
    raw = raw[: cut % (len(raw) + 1)] + junk
    for pos, bit in flips:
        if raw:
            raw[pos % len(raw)] ^= 1 << bit
    with tempfile.TemporaryDirectory() as d:
        p = Path(d) / "j.wtsj.jsonl"
        p.write_bytes(bytes(raw))
        c = _read_or_journal_error(p)
        if c is not None and not flips and not junk:  # a clean cut keeps exactly the frame lines that are whole
            n, end = 0, 0
            for ln in journal_lines:
                end += len(ln)
                n += ln.startswith(b'{"t"') and end <= len(raw)
                end += 1
            assert len(c.frames) == n
