"""Optional fused nearest-neighbour kernel (C, loaded with ctypes).

The torch path materialises a (rows, P) block of expanded distances with
``addmm`` and reads it back with ``argmin``; for D = 3 or 4 that is memory
bound. This kernel computes the same expansion ``(x . a) + ||q||^2`` (``a`` =
-2 q, the same operand order as ``addmm``'s result plus its input) and keeps a
running minimum, so nothing is materialised. It is compiled on first use with
the system C compiler into ``~/.cache/iclap_torch`` and called without the GIL
on a few threads; if no compiler is available (or ``ICLAP_TORCH_NO_FUSED=1``)
:func:`available` is False and the torch path is used. Ties go to the lowest
index, as with ``argmin``.
"""

from __future__ import annotations

import ctypes
import hashlib
import os
import platform
import shutil
import subprocess
import tempfile
import threading
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import torch

_SOURCE = r"""
#include <stdint.h>
#define BLK 256
#define RB 4
/* Rows are processed RB at a time so every target value loaded is used RB times; the block minimum is a
   vectorisable reduction, and only a block that improves a row's minimum is scanned for the first index. */
#define KERNEL(NAME, T, D)                                                                      \
void NAME(const T* x, int64_t rows, const T* a, const T* sq, int64_t p, int64_t* out) {         \
    T buf[RB][BLK];                                                                             \
    for (int64_t i0 = 0; i0 < rows; i0 += RB) {                                                 \
        int r = rows - i0 < RB ? (int)(rows - i0) : RB;                                         \
        T xi[RB][D]; T best[RB]; int64_t bi[RB];                                                \
        for (int k = 0; k < RB; ++k) {                                                          \
            int64_t src = i0 + (k < r ? k : r - 1);                                             \
            for (int d = 0; d < D; ++d) xi[k][d] = x[src * D + d];                              \
            bi[k] = -1; best[k] = 0;                                                            \
        }                                                                                       \
        for (int64_t j0 = 0; j0 < p; j0 += BLK) {                                               \
            int64_t n = p - j0 < BLK ? p - j0 : BLK;                                            \
            const T* aa = a + j0; const T* ss = sq + j0;                                        \
            for (int64_t j = 0; j < n; ++j) {                                                   \
                for (int k = 0; k < RB; ++k) {                                                  \
                    T v = xi[k][0] * aa[j];                                                     \
                    for (int d = 1; d < D; ++d) v += xi[k][d] * aa[d * p + j];                  \
                    buf[k][j] = v + ss[j];                                                      \
                }                                                                               \
            }                                                                                   \
            for (int k = 0; k < r; ++k) {                                                       \
                T m = buf[k][0];                                                                \
                for (int64_t j = 1; j < n; ++j) m = buf[k][j] < m ? buf[k][j] : m;              \
                if (bi[k] < 0 || m < best[k]) {                                                 \
                    int64_t j = 0; while (buf[k][j] != m) ++j;                                  \
                    best[k] = m; bi[k] = j0 + j;                                                \
                }                                                                               \
            }                                                                                   \
        }                                                                                       \
        for (int k = 0; k < r; ++k) out[i0 + k] = bi[k];                                        \
    }                                                                                           \
}
KERNEL(nn_f32_3, float, 3)
KERNEL(nn_f32_4, float, 4)
KERNEL(nn_f64_3, double, 3)
KERNEL(nn_f64_4, double, 4)
KERNEL(nn_f32_1, float, 1)
KERNEL(nn_f32_2, float, 2)
KERNEL(nn_f64_1, double, 1)
KERNEL(nn_f64_2, double, 2)
/* Many (rows, target) groups in one call: group g = query rows rs[g]..re[g]-1 against target gt[g], whose
   (D, P) block starts at a + D * p_off[m] and its squared norms at sq + p_off[m]. */
#define GROUPED(NAME, KNAME, T, D)                                                              \
void NAME(const T* x, const int64_t* rs, const int64_t* re, const int64_t* gt, int64_t n_groups,  \
          const T* a, const T* sq, const int64_t* p_off, const int64_t* p_len, int64_t* out) {  \
    for (int64_t g = 0; g < n_groups; ++g) {                                                    \
        int64_t m = gt[g];                                                                      \
        KNAME(x + rs[g] * D, re[g] - rs[g], a + D * p_off[m], sq + p_off[m], p_len[m], out + rs[g]); \
    }                                                                                           \
}
GROUPED(nng_f32_1, nn_f32_1, float, 1)
GROUPED(nng_f32_2, nn_f32_2, float, 2)
GROUPED(nng_f32_3, nn_f32_3, float, 3)
GROUPED(nng_f32_4, nn_f32_4, float, 4)
GROUPED(nng_f64_1, nn_f64_1, double, 1)
GROUPED(nng_f64_2, nn_f64_2, double, 2)
GROUPED(nng_f64_3, nn_f64_3, double, 3)
GROUPED(nng_f64_4, nn_f64_4, double, 4)
"""

_LOCK = threading.Lock()
_LIB: ctypes.CDLL | None | bool = None  # None: not tried; False: unavailable
_POOL: ThreadPoolExecutor | None = None
_MIN_ROWS_PER_THREAD = 512


def _build() -> ctypes.CDLL | bool:
    if os.environ.get("ICLAP_TORCH_NO_FUSED"):
        return False
    cc = shutil.which(os.environ.get("CC", "cc")) or shutil.which("gcc")
    if cc is None:
        return False
    flags = ["-O3", "-march=native", "-fPIC", "-shared", "-fno-math-errno", "-ffp-contract=off",
             "-ffinite-math-only", "-fno-signed-zeros"]
    key = hashlib.sha256((_SOURCE + " ".join(flags) + platform.machine() + platform.node()).encode()).hexdigest()[:16]
    cache = Path(os.environ.get("ICLAP_TORCH_CACHE", Path.home() / ".cache" / "iclap_torch"))
    lib_path = cache / f"fused_nn_{key}.so"
    try:
        if not lib_path.exists():
            cache.mkdir(parents=True, exist_ok=True)
            with tempfile.TemporaryDirectory() as tmp:
                src = Path(tmp) / "fused_nn.c"
                src.write_text(_SOURCE)
                tmp_lib = Path(tmp) / "fused_nn.so"
                subprocess.run([cc, *flags, str(src), "-o", str(tmp_lib)], check=True, capture_output=True, timeout=120)
                shutil.move(str(tmp_lib), str(lib_path))
        lib = ctypes.CDLL(str(lib_path))
    except (OSError, subprocess.SubprocessError):
        return False
    for dt in ("f32", "f64"):
        for d in (1, 2, 3, 4):
            fn = getattr(lib, f"nn_{dt}_{d}")
            fn.restype = None
            fn.argtypes = [ctypes.c_void_p, ctypes.c_int64, ctypes.c_void_p, ctypes.c_void_p, ctypes.c_int64, ctypes.c_void_p]
            fn = getattr(lib, f"nng_{dt}_{d}")
            fn.restype = None
            fn.argtypes = [ctypes.c_void_p] * 4 + [ctypes.c_int64] + [ctypes.c_void_p] * 5
    return lib


def available() -> bool:
    """True when the compiled kernel can be used (compiles it on first call)."""
    global _LIB
    with _LOCK:
        if _LIB is None:
            _LIB = _build()
    return _LIB is not False


def supports(queries: torch.Tensor) -> bool:
    return (
        queries.device.type == "cpu"
        and queries.dtype in (torch.float32, torch.float64)
        and 1 <= queries.shape[1] <= 4
        and available()
    )


def nearest_indices_fused(queries: torch.Tensor, neg2_qt: torch.Tensor, sq_norm: torch.Tensor) -> torch.Tensor:
    """(Q,) int64 index of argmin_j ``(x_i . a_j) + sq_j`` for (Q, D) queries, a = (D, P), sq = (1, P)."""
    global _POOL
    x = queries.contiguous()
    a = neg2_qt.contiguous()
    sq = sq_norm.contiguous()
    rows, dim = x.shape
    p = a.shape[1]
    out = torch.empty(rows, dtype=torch.int64)
    fn = getattr(_LIB, f"nn_{'f32' if x.dtype == torch.float32 else 'f64'}_{dim}")
    threads = max(1, min(torch.get_num_threads(), rows // _MIN_ROWS_PER_THREAD))
    if threads == 1:
        fn(x.data_ptr(), rows, a.data_ptr(), sq.data_ptr(), p, out.data_ptr())
        return out
    if _POOL is None or _POOL._max_workers < threads:  # noqa: SLF001
        _POOL = ThreadPoolExecutor(max_workers=threads)
    step = -(-rows // threads)
    item = x.element_size()
    jobs = [
        _POOL.submit(fn, x.data_ptr() + s * dim * item, min(step, rows - s), a.data_ptr(), sq.data_ptr(), p,
                     out.data_ptr() + s * 8)
        for s in range(0, rows, step)
    ]
    for j in jobs:
        j.result()
    return out


class PackedTargets:
    """All prepared targets in one buffer for :func:`nearest_indices_grouped`.

    Attributes:
        centers: (M, D) per-target centres (queries are centred with them).
        a: concatenated (D, P_m) blocks of ``-2 (q - center)^T``; sq: concatenated ``||q - center||^2``;
        p_off, p_len: (M,) int64 offsets and sizes.
    """

    def __init__(self, prepared) -> None:
        self.centers = torch.stack([t.center for t in prepared])
        self.a = torch.cat([t.neg2_qt.reshape(-1) for t in prepared]).contiguous()
        self.sq = torch.cat([t.sq_norm.reshape(-1) for t in prepared]).contiguous()
        sizes = torch.tensor([t.size for t in prepared], dtype=torch.int64)
        self.p_len = sizes
        self.p_off = (torch.cumsum(sizes, 0) - sizes).contiguous()


def nearest_indices_grouped(
    queries: torch.Tensor, row_start: torch.Tensor, row_end: torch.Tensor, group_target: torch.Tensor,
    packed: PackedTargets,
) -> torch.Tensor:
    """(Q,) nearest-point index of every already-centred (Q, D) query row; group g = rows
    row_start[g]..row_end[g]-1 against target group_target[g] (int64 tensors)."""
    global _POOL
    x = queries.contiguous()
    rows, dim = x.shape
    out = torch.empty(rows, dtype=torch.int64)
    fn = getattr(_LIB, f"nng_{'f32' if x.dtype == torch.float32 else 'f64'}_{dim}")
    rs, re, gt = (t.contiguous() for t in (row_start, row_end, group_target))
    n_groups = gt.numel()
    threads = max(1, min(torch.get_num_threads(), rows // _MIN_ROWS_PER_THREAD, n_groups))

    def call(g0, g1):
        fn(x.data_ptr(), rs.data_ptr() + 8 * g0, re.data_ptr() + 8 * g0, gt.data_ptr() + 8 * g0, g1 - g0,
           packed.a.data_ptr(), packed.sq.data_ptr(), packed.p_off.data_ptr(), packed.p_len.data_ptr(),
           out.data_ptr())

    if threads == 1:
        call(0, n_groups)
        return out
    if _POOL is None or _POOL._max_workers < threads:  # noqa: SLF001
        _POOL = ThreadPoolExecutor(max_workers=threads)
    # split the groups into `threads` runs of about equal work (rows x points)
    work = torch.cumsum((re - rs) * packed.p_len[gt], 0)
    cuts = torch.searchsorted(work, work[-1] * torch.arange(1, threads) / threads).tolist()
    bounds = [0, *cuts, n_groups]
    jobs = [_POOL.submit(call, g0, g1) for g0, g1 in zip(bounds[:-1], bounds[1:]) if g1 > g0]
    for j in jobs:
        j.result()
    return out
