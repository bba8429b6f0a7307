"""Optional compiled kernels of the registration engine (C, loaded with ctypes).

* ``nn_*``: nearest target point of every query row. The torch path
  materialises a (rows, P) block of expanded distances with ``addmm`` and
  reads it back with ``argmin`` (memory bound for D = 3, 4); this computes the
  same expansion ``||q||^2 + x . a`` (``a`` = -2 q) with a running minimum in
  SIMD lanes, so nothing is materialised. Ties go to the lowest index, as with
  ``argmin``.
* ``icp_*`` (:func:`icp_step`): one ICP step of many pairs: move the source
  points, match them with the same search, and return only the per-pair
  error, centroids and cross-covariance (the moments the alignment needs).
* ``polar3_*`` (:func:`polar3`): the SO(3) polar factor of 3x3 matrices by the
  scaled Newton iteration, with closed forms for the rank-deficient cases.

The source is compiled on first use with the system C compiler (``$CC``, else
``cc`` or ``gcc``) into :func:`cache_dir` (``~/.cache/iclap_torch`` or
``$ICLAP_TORCH_CACHE``): under a file lock, to a unique temporary name in that
directory, then moved into place with :func:`os.replace`, so concurrent first
uses never load a half-written library. It is called without the GIL, split
over a thread pool (shut down at exit) when torch uses several threads. If no
compiler is available, the build fails, or ``ICLAP_TORCH_NO_FUSED=1``,
:func:`available` is False and :func:`unavailable_reason` says why; the engine
choice (``batched_icp(engine=...)``) is made in :mod:`.icp`.
"""

from __future__ import annotations

import atexit
import ctypes
import hashlib
import math
import os
import platform
import shutil
import subprocess
import tempfile
import threading
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import IO, NamedTuple, cast

import torch

_SOURCE = r"""
#include <stdint.h>
#include <stdlib.h>
#include <math.h>
#include <float.h>
#include <string.h>
static inline int finite_d(double x) {  /* not folded away by -ffinite-math-only */
    uint64_t u; memcpy(&u, &x, sizeof u); return (u & 0x7ff0000000000000ULL) != 0x7ff0000000000000ULL;
}
#define RB 4   /* query rows per pass at most: every target value loaded is used by each row of the pass */
/* Lanes of the running minimum and rows per pass of the brute force, by point dimension: their state, rows x
   lanes (value, index) pairs, must stay in registers. AVX-512 (32 registers of 16 floats): 16 lanes, 4 rows.
   Otherwise (AVX2: 16 registers of 8 floats) 8 lanes and 2 rows for D >= 4, and for float D = 3 8 lanes and 4
   rows written with explicit vector types (NN_EXPLICIT, NN_ROWS_RV): GCC leaves its own 8-lane loop for D = 3
   scalar (2-4x slower) and its 16-lane one spills (0.25 against 0.22 ns per distance at P = 340;
   docs/benchmarks.md). Double D = 3 keeps GCC's 16 x 4 (8 explicit double lanes are two registers each: 10x
   slower).
   None of this changes a result: every value is the same expression and the tie rule does not depend on the
   lanes. */
#if defined(__AVX512F__)
#define NN_EXPLICIT(D, T) 0
#define NN_LANES(D, T) 16
#define NN_ROWS_PER_PASS(D) 4
#else
#define NN_EXPLICIT(D, T) ((D) == 3 && sizeof(T) == 4)
#define NN_LANES(D, T) ((D) >= 4 || NN_EXPLICIT(D, T) ? 8 : 16)
#define NN_ROWS_PER_PASS(D) ((D) >= 4 ? 2 : 4)
#endif

/* The end of NN_ROWS_R and NN_ROWS_RV (bv, bj: arrays or vectors of W lanes per row, subscripted alike): the
   points after the last whole block of W (scalar, into lane j - full), then the reduction over the lanes: the
   smallest (value, index) pair in lexicographic order, i.e. the lowest index among equal minima. That order is
   total (no NaN reaches the lanes) and the lanes' indices are distinct, so where the W lanes fit one vector
   register (NN_VEC_BYTES) a butterfly in vector types (every lane against the lane h further on, cyclically,
   h = W/2 .. 1, with branch-free selects; the rows interleaved) gives what the linear scan gives: lane 0 ends
   with the smallest pair. At ~340 points the scan's 15 dependent, branching steps per row took about as long as
   the lanes' whole pass (perf, AVX-512); the butterfly makes the paper workloads ~9 % faster there. */
#if defined(__AVX512F__)
#define NN_VEC_BYTES 64
#else
#define NN_VEC_BYTES 32
#endif
#define NN_FINISH(T, IT, D, R, W)                                                               \
    for (int64_t j = full; j < p; ++j)                                                          \
        for (int k = 0; k < R; ++k) {                                                           \
            T v = sq[j];                                                                        \
            for (int d = 0; d < D; ++d) v += xi[k][d] * a[d * p + j];                           \
            if (v < bv[k][j - full]) { bv[k][j - full] = v; bj[k][j - full] = (IT)j; }          \
        }                                                                                       \
    if (W * sizeof(T) <= NN_VEC_BYTES) {                                                        \
        typedef T FT __attribute__((vector_size(W * sizeof(T))));                               \
        typedef IT FI __attribute__((vector_size(W * sizeof(IT))));                             \
        FT v[R]; FI jv[R];                                                                      \
        _Pragma("GCC unroll 4") for (int k = 0; k < R; ++k) {                                   \
            memcpy(&v[k], &bv[k], sizeof v[k]); memcpy(&jv[k], &bj[k], sizeof jv[k]);           \
        }                                                                                       \
        _Pragma("GCC unroll 8") for (int h = W / 2; h >= 1; h /= 2) {  /* the rows interleaved */ \
            FI rot;                                                                             \
            for (int l = 0; l < W; ++l) rot[l] = (IT)((l + h) % W);                             \
            _Pragma("GCC unroll 4") for (int k = 0; k < R; ++k) {                               \
                FT sv = __builtin_shuffle(v[k], rot);                                           \
                FI sj = __builtin_shuffle(jv[k], rot);                                          \
                FI c = (sv < v[k]) | ((sv == v[k]) & (sj < jv[k]));                             \
                v[k] = (FT)(((FI)sv & c) | ((FI)v[k] & ~c));                                    \
                jv[k] = (sj & c) | (jv[k] & ~c);                                                \
            }                                                                                   \
        }                                                                                       \
        for (int k = 0; k < R; ++k) out[k] = (int64_t)jv[k][0];                                 \
    } else {                                                                                    \
        for (int k = 0; k < R; ++k) {                                                           \
            T m = bv[k][0]; IT i = bj[k][0];                                                    \
            for (int l = 1; l < W; ++l)                                                         \
                if (bv[k][l] < m || (bv[k][l] == m && bj[k][l] < i)) { m = bv[k][l]; i = bj[k][l]; } \
            out[k] = (int64_t)i;                                                                \
        }                                                                                       \
    }

/* Nearest target of R <= RB centred query rows xi against one target given as a = -2 q^T (D rows of stride p)
   and sq = ||q||^2: argmin_j (sq_j + x . a_j), ties to the lowest index. Lane l of the running minimum sees the
   indices j = l (mod W) in increasing order and keeps its first strict minimum; the final reduction over the
   lanes takes the lowest index among equal minima. NN_ROWS defines one function per R = 1..4 (so a short
   last group does no wasted work) and NAME(xi, r, ...) for 1 <= r <= RB rows, in passes of
   NN_ROWS_PER_PASS(D) rows. */
#define NN_ROWS_R(NAME, T, IT, D, BIG, R)                                                       \
static inline void NAME(T xi[][D], const T* a, const T* sq, int64_t p, int64_t* out) {          \
    enum { W = NN_LANES(D, T) };                                                                \
    T bv[R][W]; IT bj[R][W];                                                                    \
    for (int k = 0; k < R; ++k) for (int l = 0; l < W; ++l) { bv[k][l] = BIG; bj[k][l] = 0; }  \
    int64_t full = p - p % W;                                                                   \
    for (int64_t j0 = 0; j0 < full; j0 += W)                                                    \
        for (int k = 0; k < R; ++k)                                                             \
            for (int l = 0; l < W; ++l) {                                                       \
                T v = sq[j0 + l];                                                               \
                for (int d = 0; d < D; ++d) v += xi[k][d] * a[d * p + j0 + l];                  \
                int c = v < bv[k][l];                                                           \
                bv[k][l] = c ? v : bv[k][l];                                                    \
                bj[k][l] = c ? (IT)(j0 + l) : bj[k][l];                                         \
            }                                                                                   \
    NN_FINISH(T, IT, D, R, W)                                                                   \
}
/* NN_ROWS_R written with GCC's vector types (W lanes of T; the comparison's mask has IT's width) instead of
   lane loops left to the auto-vectoriser: the same values (the same multiply-adds in the same order), the same
   lane assignment and tie rule, hence the same answers. Used where NN_EXPLICIT(D, T) says it is faster. */
#define NN_ROWS_RV(NAME, T, IT, D, BIG, R)                                                      \
static inline void NAME(T xi[][D], const T* a, const T* sq, int64_t p, int64_t* out) {          \
    enum { W = NN_LANES(D, T) };                                                                \
    typedef T VT __attribute__((vector_size(W * sizeof(T))));                                   \
    typedef IT VI __attribute__((vector_size(W * sizeof(IT))));                                 \
    VT bv[R]; VI bj[R]; VI lane;                                                                \
    for (int l = 0; l < W; ++l) lane[l] = (IT)l;                                                \
    _Pragma("GCC unroll 4") for (int k = 0; k < R; ++k) { bv[k] = (VT){0} + BIG; bj[k] = (VI){0}; } \
    int64_t full = p - p % W;                                                                   \
    for (int64_t j0 = 0; j0 < full; j0 += W) {                                                  \
        VT s, ad[D];                                                                            \
        memcpy(&s, sq + j0, sizeof s);                                                          \
        _Pragma("GCC unroll 8") for (int d = 0; d < D; ++d) memcpy(&ad[d], a + d * p + j0, sizeof s); \
        VI jj = lane + (IT)j0;                                                                  \
        _Pragma("GCC unroll 4") for (int k = 0; k < R; ++k) {                                   \
            VT v = s;                                                                           \
            _Pragma("GCC unroll 8") for (int d = 0; d < D; ++d) v = v + xi[k][d] * ad[d];       \
            VI c = v < bv[k];                                                                   \
            bv[k] = (VT)(((VI)v & c) | ((VI)bv[k] & ~c));                                       \
            bj[k] = (jj & c) | (bj[k] & ~c);                                                    \
        }                                                                                       \
    }                                                                                           \
    NN_FINISH(T, IT, D, R, W)                                                                   \
}
#define NN_ROWS_PICK(NAME, T, IT, D, BIG, R)                                                    \
NN_ROWS_R(NAME##_auto, T, IT, D, BIG, R)                                                        \
NN_ROWS_RV(NAME##_vec, T, IT, D, BIG, R)                                                        \
static inline void NAME(T xi[][D], const T* a, const T* sq, int64_t p, int64_t* out) {          \
    if (NN_EXPLICIT(D, T)) NAME##_vec(xi, a, sq, p, out); else NAME##_auto(xi, a, sq, p, out); \
}
#define NN_ROWS(NAME, T, IT, D, BIG)                                                            \
NN_ROWS_PICK(NAME##_r1, T, IT, D, BIG, 1)                                                       \
NN_ROWS_PICK(NAME##_r2, T, IT, D, BIG, 2)                                                       \
NN_ROWS_PICK(NAME##_r3, T, IT, D, BIG, 3)                                                       \
NN_ROWS_PICK(NAME##_r4, T, IT, D, BIG, 4)                                                       \
static inline void NAME(T xi[RB][D], int r, const T* a, const T* sq, int64_t p, int64_t* out) { \
    for (int k = 0; k < r; k += NN_ROWS_PER_PASS(D)) {                                          \
        int g = r - k < NN_ROWS_PER_PASS(D) ? r - k : NN_ROWS_PER_PASS(D);                      \
        switch (g) {                                                                            \
            case 1: NAME##_r1(xi + k, a, sq, p, out + k); break;                                \
            case 2: NAME##_r2(xi + k, a, sq, p, out + k); break;                                \
            case 3: NAME##_r3(xi + k, a, sq, p, out + k); break;                                \
            default: NAME##_r4(xi + k, a, sq, p, out + k); break;                               \
        }                                                                                       \
    }                                                                                           \
}

/* k-d tree over the x, y, z of the first n points of one centred target, given as a = -2 q (D rows of stride p):
   nodes split at the median point of their widest axis (by count, so duplicates and zero extents need no care)
   down to at most `leaf` points. KD_BUILD writes perm (n original indices, in tree order), nodes (4 int64 per
   node: begin, end into perm / pts; left, right child, -1 for a leaf), boxes (6 T per node: the exact min x, y,
   z and max x, y, z of its points' q = -a / 2) and pts (D + 1 T per point, in tree order: sq, a_0 .. a_{D-1},
   copies of the kernel's values, laid out per leaf as (D + 1) rows of the leaf's length: sq, a_0, ..). Returns the
   node count (at most 4 n / leaf + 1; -1 where its scratch could not be allocated); PackedTargets offsets the
   indices when several trees share one buffer. Each leaf's points are in increasing index order (a bucket sort
   after the splits), so the first minimum of a leaf's pass is its lowest index among equal values (TREE_NN
   stops at it instead of comparing every index). */
#define TREE_LEAF_MAX 256  /* points per leaf at most (the search's per-leaf buffer) */
#define KD_BUILD(NAME, T, D)                                                                    \
static void NAME##_select(const T* key, int64_t* perm, int64_t b, int64_t e, int64_t k) {       \
    while (e - b > 1) {                                                                         \
        int64_t m = b + (e - b) / 2;                                                            \
        T x = key[perm[b]], y = key[perm[m]], z = key[perm[e - 1]];                             \
        T piv = x < y ? (y < z ? y : (x < z ? z : x)) : (x < z ? x : (y < z ? z : y));          \
        int64_t i = b, j = e - 1;                                                               \
        while (i <= j) {                                                                        \
            while (key[perm[i]] < piv) ++i;                                                     \
            while (key[perm[j]] > piv) --j;                                                     \
            if (i <= j) { int64_t t = perm[i]; perm[i] = perm[j]; perm[j] = t; ++i; --j; }      \
        }                                                                                       \
        if (k <= j) e = j + 1; else if (k >= i) b = i; else return;                             \
    }                                                                                           \
}                                                                                               \
static int64_t NAME##_node(const T* a, int64_t p, int64_t* perm, int64_t b, int64_t e, int64_t leaf, \
                           int64_t* nodes, T* boxes, int64_t* count) {                        \
    int64_t id = (*count)++;                                                                    \
    T lo[3], hi[3];                                                                             \
    for (int k = 0; k < 3; ++k) lo[k] = hi[k] = (T)-0.5 * a[k * p + perm[b]];                   \
    for (int64_t q = b + 1; q < e; ++q)                                                         \
        for (int k = 0; k < 3; ++k) {                                                           \
            T v = (T)-0.5 * a[k * p + perm[q]];                                                 \
            lo[k] = v < lo[k] ? v : lo[k]; hi[k] = v > hi[k] ? v : hi[k];                       \
        }                                                                                       \
    for (int k = 0; k < 3; ++k) { boxes[6 * id + k] = lo[k]; boxes[6 * id + 3 + k] = hi[k]; }   \
    nodes[4 * id] = b; nodes[4 * id + 1] = e;                                                   \
    nodes[4 * id + 2] = nodes[4 * id + 3] = -1;                                                 \
    if (e - b <= leaf) return id;                                                               \
    int ax = 0;                                                                                 \
    for (int k = 1; k < 3; ++k) if (hi[k] - lo[k] > hi[ax] - lo[ax]) ax = k;                    \
    int64_t mid = b + (e - b) / 2;                                                              \
    NAME##_select(a + ax * p, perm, b, e, mid);                                                 \
    int64_t l = NAME##_node(a, p, perm, b, mid, leaf, nodes, boxes, count);                     \
    int64_t r = NAME##_node(a, p, perm, mid, e, leaf, nodes, boxes, count);                     \
    nodes[4 * id + 2] = l; nodes[4 * id + 3] = r;                                               \
    return id;                                                                                  \
}                                                                                               \
int64_t NAME(const T* a, const T* sq, int64_t p, int64_t n, int64_t leaf, int64_t* perm, int64_t* nodes,   \
             T* boxes, T* pts) {                                                                \
    if (n < 1) return 0;                                                                        \
    for (int64_t i = 0; i < n; ++i) perm[i] = i;                                                \
    int64_t count = 0;                                                                          \
    leaf = leaf < 1 ? 1 : (leaf > TREE_LEAF_MAX ? TREE_LEAF_MAX : leaf);                       \
    NAME##_node(a, p, perm, 0, n, leaf, nodes, boxes, &count);                                 \
    /* each leaf's points in index order: one pass over the indices, each appended to its leaf (bucket sort) */ \
    int64_t* home = (int64_t*)malloc((size_t)n * sizeof(int64_t));                              \
    int64_t* fill = (int64_t*)malloc((size_t)count * sizeof(int64_t));                          \
    if (!home || !fill) { free(home); free(fill); return -1; }  /* out of memory */              \
    for (int64_t k = 0; k < count; ++k) {                                                       \
        fill[k] = nodes[4 * k];                                                                 \
        if (nodes[4 * k + 2] < 0) for (int64_t q = nodes[4 * k]; q < nodes[4 * k + 1]; ++q) home[perm[q]] = k; \
    }                                                                                           \
    for (int64_t i = 0; i < n; ++i) perm[fill[home[i]]++] = i;                                  \
    free(home); free(fill);                                                                     \
    for (int64_t k = 0; k < count; ++k) {                                                       \
        if (nodes[4 * k + 2] >= 0) continue;                                                    \
        int64_t b = nodes[4 * k], e = nodes[4 * k + 1], len = e - b;                            \
        T* blk = pts + (D + 1) * b;                                                             \
        for (int64_t q = 0; q < len; ++q) {                                                     \
            blk[q] = sq[perm[b + q]];                                                           \
            for (int d = 0; d < D; ++d) blk[(d + 1) * len + q] = a[d * p + perm[b + q]];        \
        }                                                                                       \
    }                                                                                           \
    return count;                                                                               \
}

/* Exact nearest target of one centred query x (D values) through the k-d tree of KD_BUILD (root node `root` of
   the shared buffers nodes, boxes, perm, pts; max_sq = max_j sq_j): the same expanded value v_j = sq_j + x . a_j
   as NN_ROWS for every point it evaluates and the same tie rule (lowest index among equal v), so the answer is
   the brute-force one. Depth first, the nearer child first; a node is skipped when its box's squared x, y, z
   distance to x (the label axes only add) minus ||x||^2 exceeds the best v by more than a rounding slack.
   warm >= 0 (a point index, e.g. the query's match of the previous ICP step) bounds the search from the start by
   that point's v plus the slack (its own leaf is never pruned by it; the answer still comes from the leaves'
   evaluations only, so it does not depend on warm). A query with a NaN coordinate is answered by NN_ROWS. */
#define TREE_NN(NAME, ROWS, T, D, BIG, EPS)                                                          \
static int64_t NAME(const T* x, const T* a, const T* sq, int64_t p, T max_sq, int64_t root,     \
                    const int64_t* nodes, const T* boxes, const int64_t* perm, const T* pts, int64_t warm) { \
    T xx = 0;                                                                                   \
    for (int d = 0; d < D; ++d) xx += x[d] * x[d];                                              \
    if (xx != xx) {                                                                             \
        T xr[RB][D]; int64_t o[RB];                                                             \
        for (int k = 0; k < RB; ++k) for (int d = 0; d < D; ++d) xr[k][d] = x[d];               \
        ROWS(xr, 1, a, sq, p, o);                                                               \
        return o[0];                                                                            \
    }                                                                                           \
    double nx = sqrt((double)xx), ms = (double)max_sq;                                          \
    T slack = (T)(16.0 * (D + 2) * EPS * (ms + (double)xx + 2.0 * nx * sqrt(ms)));              \
    T best = 0, lim = BIG; int64_t bj = -1;                                                     \
    if (warm >= 0) {  /* a bound only: every candidate is evaluated by the leaf loop below */    \
        T v = sq[warm];                                                                         \
        for (int d = 0; d < D; ++d) v += x[d] * a[d * p + warm];                                \
        lim = v + slack;                                                                        \
    }                                                                                           \
    int64_t stack[160]; T sdd[160]; int sp = 0;  /* nodes to visit and their boxes' squared distance */ \
    stack[sp] = root; sdd[sp++] = 0;                                                            \
    while (sp) {                                                                                \
        --sp;                                                                                   \
        if (sdd[sp] - xx > lim + slack) continue;                                               \
        const int64_t* nn = nodes + 4 * stack[sp];                                              \
        if (nn[2] < 0) {  /* the leaf's v in one vectorised pass, then its minimum, ties to the lowest index */ \
            const int64_t b = nn[0], len = nn[1] - nn[0];                                      \
            const T* blk = pts + (D + 1) * b;                                                   \
            T vv[TREE_LEAF_MAX];                                                                \
            for (int64_t q = 0; q < len; ++q) {                                                 \
                T v = blk[q];                                                                   \
                for (int d = 0; d < D; ++d) v += x[d] * blk[(d + 1) * len + q];                 \
                vv[q] = v;                                                                      \
            }                                                                                   \
            T mv = vv[0];                                                                       \
            for (int64_t q = 1; q < len; ++q) mv = vv[q] < mv ? vv[q] : mv;                     \
            if (bj < 0 || mv <= best) {  /* a leaf's perm increases: its first minimum has the lowest index */ \
                int64_t q = 0;                                                                  \
                while (vv[q] != mv) ++q;                                                        \
                const int64_t mj = perm[b + q];                                                 \
                if (bj < 0 || mv < best || mj < bj) { best = mv; bj = mj; }                     \
            }                                                                                   \
            lim = best < lim ? best : lim;                                                      \
            continue;                                                                           \
        }                                                                                       \
        int64_t l = nn[2], r = nn[3];                                                           \
        const T* bl = boxes + 6 * l;                                                            \
        const T* br = boxes + 6 * r;                                                            \
        T dl = 0, dr = 0;                                                                       \
        for (int k = 0; k < 3; ++k) {                                                           \
            T u = bl[k] - x[k], w = x[k] - bl[3 + k], tl = u > 0 ? u : (w > 0 ? w : 0);         \
            u = br[k] - x[k]; w = x[k] - br[3 + k];                                             \
            T tr = u > 0 ? u : (w > 0 ? w : 0);                                                 \
            dl += tl * tl; dr += tr * tr;                                                       \
        }                                                                                       \
        if (dl <= dr) {                                                                         \
            stack[sp] = r; sdd[sp++] = dr; stack[sp] = l; sdd[sp++] = dl;                       \
        } else {                                                                                \
            stack[sp] = l; sdd[sp++] = dl; stack[sp] = r; sdd[sp++] = dr;                       \
        }                                                                                       \
    }                                                                                           \
    return bj;                                                                                  \
}

/* (rows, D) centred queries x against one target: out[i] = nearest index. */
#define KERNEL(NAME, ROWS, T, D)                                                                \
void NAME(const T* x, int64_t rows, const T* a, const T* sq, int64_t p, int64_t* out) {         \
    for (int64_t i0 = 0; i0 < rows; i0 += RB) {                                                 \
        int r = rows - i0 < RB ? (int)(rows - i0) : RB;                                         \
        T xi[RB][D]; int64_t o[RB];                                                             \
        for (int k = 0; k < RB; ++k)                                                            \
            for (int d = 0; d < D; ++d) xi[k][d] = x[(i0 + (k < r ? k : r - 1)) * D + d];       \
        ROWS(xi, r, a, sq, p, o);                                                               \
        for (int k = 0; k < r; ++k) out[i0 + k] = o[k];                                         \
    }                                                                                           \
}

/* The correspondence step of one pair: the first np rows p of a source (row-major, D columns), moved by
   x = R p + t (R: D x D row-major), matched to target m (points tgt + m * t_stride; search data at p_off[m],
   centre centers[m]) by the search of NN_ROWS (or TREE where the target has one), on coordinates centred at the
   target centre. Writes the match indices to jj (np + RB entries), and, in double: pb, qb = mean p, mean q_j;
   h = sum (q_j - qb)(p - pb)^T (D x D). Returns mean ||x - q_j||^2. */
#define ICP_PAIR(NAME, ROWS, TREE, T, D)                                                        \
static inline double NAME(const T* p, int64_t np, int64_t m, const T* R, const T* t, const T* tgt, \
                          int64_t t_stride, const T* centers, const T* a, const T* sq,            \
                          const int64_t* p_off, const int64_t* p_len, const T* t_par,             \
                          const int64_t* t_meta, const int64_t* t_nodes, const T* t_boxes,         \
                          const int64_t* t_perm, const T* t_pts, int warm, int64_t* jj,            \
                          double* pb, double* qb, double* h) {                                    \
    const T* q = tgt + m * t_stride; const T* c = centers + m * D;                              \
    double e = 0.0;                                                                             \
    for (int64_t i0 = 0; i0 < np; i0 += RB) {                                                   \
        int r = np - i0 < RB ? (int)(np - i0) : RB;                                             \
        T xs[RB][D], xi[RB][D];                                                                 \
        for (int k = 0; k < RB; ++k) {                                                          \
            const T* pk = p + (i0 + (k < r ? k : r - 1)) * D;                                   \
            for (int d = 0; d < D; ++d) {                                                       \
                T v = 0;                                                                        \
                for (int f = 0; f < D; ++f) v += pk[f] * R[d * D + f];                          \
                xs[k][d] = v + t[d]; xi[k][d] = xs[k][d] - c[d];                                \
            }                                                                                   \
        }                                                                                       \
        if (D >= 3 && t_meta && t_meta[m] >= 0)                                                  \
            for (int k = 0; k < r; ++k)                                                         \
                jj[i0 + k] = TREE(xi[k], a + D * p_off[m], sq + p_off[m], p_len[m], t_par[m], t_meta[m], \
                                  t_nodes, t_boxes, t_perm, t_pts, warm ? jj[i0 + k] : -1);     \
        else                                                                                    \
            ROWS(xi, r, a + D * p_off[m], sq + p_off[m], p_len[m], jj + i0);                    \
        for (int k = 0; k < r; ++k)                                                             \
            for (int d = 0; d < D; ++d) {                                                       \
                T diff = xs[k][d] - q[jj[i0 + k] * D + d];                                      \
                e += (double)diff * (double)diff;                                               \
            }                                                                                   \
    }                                                                                           \
    for (int d = 0; d < D; ++d) { pb[d] = 0; qb[d] = 0; for (int f = 0; f < D; ++f) h[d * D + f] = 0; } \
    for (int64_t k = 0; k < np; ++k)                                                            \
        for (int d = 0; d < D; ++d) { pb[d] += p[k * D + d]; qb[d] += q[jj[k] * D + d]; }       \
    for (int d = 0; d < D; ++d) { pb[d] /= (double)np; qb[d] /= (double)np; }                   \
    for (int64_t k = 0; k < np; ++k)                                                            \
        for (int d = 0; d < D; ++d) {                                                           \
            double qd = q[jj[k] * D + d] - qb[d];                                               \
            for (int f = 0; f < D; ++f) h[d * D + f] += qd * (p[k * D + f] - pb[f]);            \
        }                                                                                       \
    return e / (double)np;                                                                      \
}

/* One ICP correspondence step for n_pairs pairs. Pair i: the first n[i] rows of source sb[i] (src, row stride
   s_stride), target tm[i], transform rot[i] (D x D, row-major), trans[i] (ICP_PAIR). Outputs (T):
   err[i] = mean ||x - q_j||^2; pbar[i], qbar[i] = mean p, mean q_j; cov[i] = sum (q_j - qbar)(p - pbar)^T;
   and, when idx is not NULL, the indices j in row orow[i] of idx (row stride i_stride). */
#define ICP_STEP(NAME, PAIR, T, D)                                                              \
void NAME(const T* src, int64_t s_stride, const int64_t* sb, const int64_t* n, const int64_t* tm, \
          int64_t n_pairs, const T* rot, const T* trans, const T* tgt, int64_t t_stride,          \
          const T* centers, const T* a, const T* sq, const int64_t* p_off, const int64_t* p_len,  \
          int64_t* idx, const int64_t* orow, int64_t i_stride, T* err, T* pbar, T* qbar, T* cov,  \
          const T* t_par, const int64_t* t_meta, const int64_t* t_nodes, const T* t_boxes,        \
          const int64_t* t_perm, const T* t_pts) {                                                \
    int64_t* jj = (int64_t*)malloc((size_t)(s_stride / D + RB) * sizeof(int64_t));             \
    if (!jj) return;                                                                            \
    for (int64_t i = 0; i < n_pairs; ++i) {                                                     \
        const int64_t np = n[i];                                                                \
        double pb[D], qb[D], h[D * D];                                                          \
        double e = PAIR(src + sb[i] * s_stride, np, tm[i], rot + i * D * D, trans + i * D, tgt, t_stride, \
                        centers, a, sq, p_off, p_len, t_par, t_meta, t_nodes, t_boxes, t_perm, t_pts, \
                        0, jj, pb, qb, h);                                                      \
        err[i] = (T)e;                                                                          \
        for (int d = 0; d < D; ++d) {                                                           \
            pbar[i * D + d] = (T)pb[d]; qbar[i * D + d] = (T)qb[d];                             \
            for (int f = 0; f < D; ++f) cov[(i * D + d) * D + f] = (T)h[d * D + f];             \
        }                                                                                       \
        if (idx) for (int64_t k = 0; k < np; ++k) idx[orow[i] * i_stride + k] = jj[k];          \
    }                                                                                           \
    free(jj);                                                                                   \
}

/* The whole ICP iteration of n_pairs pairs (transform se3 = 0 or translation = 1), each to its end, with the
   steps, rounding and stopping rules of icp._iterate_compiled_block: the error, centroids and cross-covariance
   are rounded to T as ICP_STEP returns them; the rotation is POLAR of the 3 x 3 block (as polar3), the
   translation t = qb - R pb in T; stop when e < tol or eprev - e <= rtol * eprev (in T), or at max_it steps.
   A step whose matches equal the previous step's ends the pair there (converged, one more step counted, its
   matches written for it): its moments are the previous step's, so the next transform would be the current one
   and the next step this one again (eprev - e = 0). LN pairs run in lockstep, a finished pair's lane taking the
   next pair, and their rotations are solved as the lanes of one POLAR call (each lane stops on its own change),
   so every pair's result is the same bits whichever pairs share its lanes.
   State of pair i on entry: rot[i], trans[i] the transform to evaluate, iters[i] the alignment steps it took
   (0: the initial transform), err[i] the error before that step (iters[i] >= 1). On return status[i] = 1
   (converged) or 2 (stopped at max_it) with rot, trans, err, iters final; or 3 where the rotation solve was not
   eligible (polar3's ok = 0): err, pbar, qbar, cov, iters hold the moments of the last step (the caller solves
   the rotation, sets rot, trans, iters + 1 and calls again). Indices of the step after s alignment steps go to
   row orow[i] of idx0 (s even) or idx1 (s odd) when idx0 is not NULL. */
/* Pairs ICP_RUN iterates in lockstep: their rotation solves run as independent lanes of POLAR. 8 double lanes fill
   one AVX-512 register and GCC vectorises the lanes' loops: the paper workloads 11-12 % faster than with 4 lanes on
   the thirteenth session's machine (the rotation solves 18 -> 8 % of the samples); no change with AVX2; the results
   are the same bits whatever LN (docs/benchmarks.md). */
#define LN 8
#define ICP_RUN(NAME, PAIR, POLAR, T, D)                                                        \
void NAME(const T* src, int64_t s_stride, const int64_t* sb, const int64_t* n, const int64_t* tm, \
          int64_t n_pairs, T* rot, T* trans, const T* tgt, int64_t t_stride,                     \
          const T* centers, const T* a, const T* sq, const int64_t* p_off, const int64_t* p_len,  \
          int64_t* idx0, int64_t* idx1, const int64_t* orow, int64_t i_stride, T* err, T* pbar,   \
          T* qbar, T* cov, int64_t* iters, uint8_t* status, int64_t transform, int64_t max_it,    \
          double tol, double rtol, double eps, int64_t steps,                                     \
          const T* t_par, const int64_t* t_meta, const int64_t* t_nodes, const T* t_boxes,        \
          const int64_t* t_perm, const T* t_pts) {                                                \
    const int64_t js = s_stride / D + RB;                                                       \
    int64_t* jbuf = (int64_t*)malloc((size_t)(2 * LN * js) * sizeof(int64_t));                 \
    if (!jbuf) return;                                                                          \
    const T ttol = (T)tol, trtol = (T)rtol;                                                     \
    int64_t li[LN], it[LN]; T eprev[LN]; int warm[LN];                                          \
    int64_t next = 0;                                                                           \
    for (int l = 0; l < LN; ++l) li[l] = -1;                                                    \
    for (;;) {                                                                                  \
        int active = 0;                                                                         \
        for (int l = 0; l < LN; ++l) {  /* refill: lane l takes the next pair */                \
            if (li[l] < 0 && next < n_pairs) {                                                  \
                li[l] = next++; it[l] = iters[li[l]]; eprev[l] = err[li[l]]; warm[l] = 0;       \
            }                                                                                   \
            active += li[l] >= 0;                                                               \
        }                                                                                       \
        if (!active) break;                                                                     \
        T m3[LN * 9], r3[LN * 9], pbt[LN][D], qbt[LN][D]; uint8_t ok[LN]; int lane[LN], cnt = 0;  \
        double hl[LN][D * D];                                                                   \
        for (int l = 0; l < LN; ++l) {  /* one step of each pair: match, error, moments, stop */ \
            const int64_t i = li[l];                                                            \
            if (i < 0) continue;                                                                \
            const T* p = src + sb[i] * s_stride; const int64_t np = n[i], m = tm[i];            \
            const T* R = rot + i * D * D; const T* t = trans + i * D;                           \
            int64_t* jj = jbuf + 2 * l * js; int64_t* jp = jj + js;  /* matches, previous ones */ \
            double pb[D], qb[D];                                                                \
            double e = PAIR(p, np, m, R, t, tgt, t_stride, centers, a, sq, p_off, p_len, t_par, t_meta, \
                            t_nodes, t_boxes, t_perm, t_pts, warm[l], jj, pb, qb, hl[l]);       \
            T enew = (T)e;                                                                      \
            if (idx0) {                                                                         \
                int64_t* dst = (it[l] % 2 ? idx1 : idx0) + orow[i] * i_stride;                  \
                for (int64_t k = 0; k < np; ++k) dst[k] = jj[k];                                \
            }                                                                                   \
            if (it[l] >= 1) {                                                                   \
                T diff = eprev[l] - enew, lim = trtol * eprev[l];                               \
                int stop = enew < ttol || diff <= lim;                                          \
                if (stop || it[l] >= max_it) {                                                  \
                    err[i] = enew; iters[i] = it[l]; status[i] = stop ? 1 : 2; li[l] = -1; continue; \
                }                                                                               \
            } else if (max_it <= 0) { err[i] = enew; iters[i] = 0; status[i] = 2; li[l] = -1; continue; } \
            if (warm[l] && finite_d((double)enew) && !memcmp(jj, jp, (size_t)np * sizeof(int64_t))) { \
                /* the matches of the last step again: the same moments, so the next alignment is the current   \
                   transform and its step repeats this one (same matches and error: converged, eprev - e = 0) */ \
                if (idx0) {                                                                     \
                    int64_t* dst = ((it[l] + 1) % 2 ? idx1 : idx0) + orow[i] * i_stride;        \
                    for (int64_t k = 0; k < np; ++k) dst[k] = jj[k];                            \
                }                                                                               \
                err[i] = enew; iters[i] = it[l] + 1; status[i] = 1; li[l] = -1; continue;       \
            }                                                                                   \
            memcpy(jp, jj, (size_t)np * sizeof(int64_t));                                       \
            warm[l] = 1; eprev[l] = enew;                                                       \
            for (int d = 0; d < D; ++d) { pbt[l][d] = (T)pb[d]; qbt[l][d] = (T)qb[d]; }        \
            for (int u = 0; u < 3; ++u) for (int v = 0; v < 3; ++v) m3[9 * cnt + 3 * u + v] = (T)hl[l][u * D + v]; \
            lane[cnt++] = l;                                                                    \
        }                                                                                       \
        if (!cnt) continue;                                                                     \
        if (transform == 0) POLAR(m3, cnt, eps, steps, r3, ok);  /* the pairs' rotations, one lane each */ \
        else for (int c = 0; c < cnt; ++c) { ok[c] = 1; for (int k = 0; k < 9; ++k) r3[9 * c + k] = (T)(k % 4 == 0); } \
        for (int c = 0; c < cnt; ++c) {  /* the next transform of each pair */                  \
            const int l = lane[c]; const int64_t i = li[l];                                     \
            T* R = rot + i * D * D; T* t = trans + i * D; T* rr = r3 + 9 * c;                   \
            if (!ok[c]) {  /* the SVD solution in C where at most one singular value is null */ \
                double md[9], rd[9];                                                            \
                for (int k = 0; k < 9; ++k) md[k] = (double)m3[9 * c + k];                      \
                ok[c] = (uint8_t)kabsch3(md, sqrt(eps), rd);                                    \
                if (ok[c]) for (int k = 0; k < 9; ++k) rr[k] = (T)rd[k];                        \
            }                                                                                   \
            if (!ok[c]) {                                                                       \
                err[i] = eprev[l]; iters[i] = it[l]; status[i] = 3;                             \
                for (int d = 0; d < D; ++d) {                                                   \
                    pbar[i * D + d] = pbt[l][d]; qbar[i * D + d] = qbt[l][d];                   \
                    for (int f = 0; f < D; ++f) cov[(i * D + d) * D + f] = (T)hl[l][d * D + f]; \
                }                                                                               \
                li[l] = -1; continue;                                                           \
            }                                                                                   \
            for (int d = 0; d < D; ++d) for (int f = 0; f < D; ++f) R[d * D + f] = (T)(d == f); \
            for (int d = 0; d < 3; ++d) {                                                       \
                T v = 0;                                                                        \
                for (int f = 0; f < 3; ++f) { R[d * D + f] = rr[3 * d + f]; v += rr[3 * d + f] * pbt[l][f]; } \
                t[d] = qbt[l][d] - v;                                                           \
            }                                                                                   \
            for (int d = 3; d < D; ++d) t[d] = 0;                                               \
            ++it[l];                                                                            \
        }                                                                                       \
    }                                                                                           \
    free(jbuf);                                                                                 \
}

#define PL 8
#define POLAR_LANES(NAME, T, PL)                                                                         \
void NAME(const T* m, int64_t n, double eps, int64_t steps, T* r, uint8_t* ok) {                \
    for (int64_t i0 = 0; i0 < n; i0 += PL) {                                                    \
        int cnt = n - i0 < PL ? (int)(n - i0) : PL;                                             \
        double x[9][PL], cof[9][PL], good[PL];                                                  \
        for (int l = 0; l < PL; ++l) {                                                          \
            double s = 0;                                                                       \
            for (int k = 0; k < 9; ++k) {                                                       \
                x[k][l] = l < cnt ? (double)m[(i0 + l) * 9 + k] : (double)(k % 4 == 0);        \
                s += x[k][l] * x[k][l];                                                         \
            }                                                                                   \
            int zero = !(s > DBL_MIN);                                                          \
            s = zero ? 1.0 : 1.0 / sqrt(s);                                                     \
            for (int k = 0; k < 9; ++k) x[k][l] *= s;                                           \
            double det0 = x[0][l] * (x[4][l] * x[8][l] - x[5][l] * x[7][l])                     \
                        - x[1][l] * (x[3][l] * x[8][l] - x[5][l] * x[6][l])                     \
                        + x[2][l] * (x[3][l] * x[7][l] - x[4][l] * x[6][l]);                    \
            good[l] = det0 > sqrt(eps);                                                         \
            if (zero) good[l] = 2;  /* M = 0: R = I */                                          \
            if (!good[l]) {  /* det <= 0 or rank 2: shift along the smallest singular pair */  \
                double c[9], nc = 0;                                                            \
                for (int a = 0; a < 3; ++a) {                                                   \
                    int u = 3 * ((a + 1) % 3), v = 3 * ((a + 2) % 3);                           \
                    c[3 * a] = x[u + 1][l] * x[v + 2][l] - x[u + 2][l] * x[v + 1][l];           \
                    c[3 * a + 1] = x[u + 2][l] * x[v][l] - x[u][l] * x[v + 2][l];               \
                    c[3 * a + 2] = x[u][l] * x[v + 1][l] - x[u + 1][l] * x[v][l];               \
                }                                                                               \
                for (int k = 0; k < 9; ++k) nc += c[k] * c[k];                                  \
                nc = sqrt(nc);                                                                  \
                double y[9], sy = 0;                                                            \
                for (int k = 0; k < 9; ++k) { y[k] = x[k][l] + c[k] / (nc + DBL_MIN); sy += y[k] * y[k]; } \
                if (nc > 4 * sqrt(eps) && sy > 1e-3) {                                          \
                    sy = 1.0 / sqrt(sy);                                                        \
                    for (int k = 0; k < 9; ++k) x[k][l] = y[k] * sy;                            \
                    det0 = x[0][l] * (x[4][l] * x[8][l] - x[5][l] * x[7][l])                    \
                         - x[1][l] * (x[3][l] * x[8][l] - x[5][l] * x[6][l])                    \
                         + x[2][l] * (x[3][l] * x[7][l] - x[4][l] * x[6][l]);                   \
                    good[l] = det0 > sqrt(eps);                                                 \
                } else if (!zero && nc <= 0.5 * sqrt(eps)) {  /* rank 1: M ~ u v^T */           \
                    int i = 0; double best = -1, v[3], u[3] = {0, 0, 0}, nu = 0;                \
                    for (int a = 0; a < 3; ++a) {                                               \
                        double n2 = x[3 * a][l] * x[3 * a][l] + x[3 * a + 1][l] * x[3 * a + 1][l] \
                                  + x[3 * a + 2][l] * x[3 * a + 2][l];                          \
                        if (n2 > best) { best = n2; i = a; }                                    \
                    }                                                                           \
                    for (int b = 0; b < 3; ++b) v[b] = x[3 * i + b][l] / sqrt(best);            \
                    for (int a = 0; a < 3; ++a) {                                               \
                        for (int b = 0; b < 3; ++b) u[a] += x[3 * a + b][l] * v[b];             \
                        nu += u[a] * u[a];                                                      \
                    }                                                                           \
                    for (int a = 0; a < 3; ++a) u[a] /= sqrt(nu);                               \
                    double cs = u[0] * v[0] + u[1] * v[1] + u[2] * v[2];                        \
                    double kx = v[1] * u[2] - v[2] * u[1], ky = v[2] * u[0] - v[0] * u[2],      \
                           kz = v[0] * u[1] - v[1] * u[0];                                      \
                    if (cs > -0.5) {  /* the smallest rotation taking v to u (Rodrigues) */     \
                        double f = 1.0 / (1.0 + cs), k3[3] = {kx, ky, kz};                      \
                        double sk[9] = {0, -kz, ky, kz, 0, -kx, -ky, kx, 0};                    \
                        for (int a = 0; a < 3; ++a)                                             \
                            for (int b = 0; b < 3; ++b)                                         \
                                x[3 * a + b][l] = cs * (a == b) + sk[3 * a + b] + f * k3[a] * k3[b]; \
                        good[l] = 3;                                                            \
                    }                                                                           \
                }                                                                               \
            }                                                                                   \
            if (good[l] == 0 || good[l] == 2) for (int k = 0; k < 9; ++k) x[k][l] = (double)(k % 4 == 0); \
        }                                                                                       \
        int act[PL], left = PL;  /* each lane iterates until its own change is below 1e-20 */  \
        for (int l = 0; l < PL; ++l) act[l] = 1;                                                \
        for (int64_t it = 0; it < steps && left; ++it) {                                        \
            for (int l = 0; l < PL; ++l) {                                                      \
                if (!act[l]) continue;                                                          \
                for (int a = 0; a < 3; ++a) {  /* row a of cof = row a+1 x row a+2 */           \
                    int u = 3 * ((a + 1) % 3), v = 3 * ((a + 2) % 3);                           \
                    cof[3 * a][l] = x[u + 1][l] * x[v + 2][l] - x[u + 2][l] * x[v + 1][l];      \
                    cof[3 * a + 1][l] = x[u + 2][l] * x[v][l] - x[u][l] * x[v + 2][l];          \
                    cof[3 * a + 2][l] = x[u][l] * x[v + 1][l] - x[u + 1][l] * x[v][l];          \
                }                                                                               \
                double inv_det = 1.0 / (x[0][l] * cof[0][l] + x[1][l] * cof[1][l] + x[2][l] * cof[2][l]); \
                double sx = 0, sc = 0;                                                          \
                for (int k = 0; k < 9; ++k) {                                                   \
                    cof[k][l] *= inv_det; sx += x[k][l] * x[k][l]; sc += cof[k][l] * cof[k][l]; \
                }                                                                               \
                double g = sqrt(sqrt(sc / sx)), hg = 0.5 * g, hig = 0.5 / g, c = 0;             \
                for (int k = 0; k < 9; ++k) {                                                   \
                    double y = hg * x[k][l] + hig * cof[k][l];                                  \
                    c += (y - x[k][l]) * (y - x[k][l]); x[k][l] = y;                            \
                }                                                                               \
                if (c < 1e-20) { act[l] = 0; --left; }                                          \
            }                                                                                   \
        }                                                                                       \
        for (int l = 0; l < cnt; ++l) {                                                         \
            double o = 0;                                                                       \
            for (int a = 0; a < 3; ++a)                                                         \
                for (int b = 0; b < 3; ++b) {                                                   \
                    double v = x[a][l] * x[b][l] + x[3 + a][l] * x[3 + b][l] + x[6 + a][l] * x[6 + b][l] - (a == b); \
                    o += v * v;                                                                 \
                }                                                                               \
            ok[i0 + l] = good[l] != 0 && sqrt(o) < 64 * eps;                                    \
            for (int k = 0; k < 9; ++k) r[(i0 + l) * 9 + k] = (T)x[k][l];                       \
        }                                                                                       \
    }                                                                                           \
}
POLAR_LANES(polar3_f32, float, PL)
POLAR_LANES(polar3_f64, double, PL)
/* SO(3) maximiser of tr(R^T M) from the SVD M = U S V^T when at most one singular value is null
   (s3 <= tol s1 counts as null; tol = sqrt(eps) of the caller's dtype, as alignment._canonical_null_space):
   R = U diag(1, 1, det(U V^T)) V^T = u1 v1^T + u2 v2^T + (u1 x u2)(v1 x v2)^T, which needs only the two leading
   singular pairs (and is the unique solution when s3 is null). They come from the Jacobi eigen-decomposition
   of M^T M in double (v_i) and u_i = M v_i / s_i (u2 re-orthogonalised against u1). Returns 0 (R unset) when
   s2 <= tol s1 (rank <= 1: the caller's SVD path picks the null-space rotation) or M = 0. */
static int kabsch3(const double* m, double tol, double* r) {
    double a[3][3], v[3][3], w[3];
    for (int i = 0; i < 3; ++i)
        for (int j = 0; j < 3; ++j) {
            double s = 0;
            for (int k = 0; k < 3; ++k) s += m[3 * k + i] * m[3 * k + j];
            a[i][j] = s; v[i][j] = (double)(i == j);
        }
    double scale = a[0][0] + a[1][1] + a[2][2];
    if (!(scale > DBL_MIN)) return 0;
    for (int sweep = 0; sweep < 32; ++sweep) {
        double off = a[0][1] * a[0][1] + a[0][2] * a[0][2] + a[1][2] * a[1][2];
        if (off <= 1e-36 * scale * scale) break;
        for (int p = 0; p < 2; ++p)
            for (int q = p + 1; q < 3; ++q) {
                if (fabs(a[p][q]) <= 1e-300) continue;
                double theta = (a[q][q] - a[p][p]) / (2.0 * a[p][q]);
                double t = (theta >= 0 ? 1.0 : -1.0) / (fabs(theta) + sqrt(theta * theta + 1.0));
                double c = 1.0 / sqrt(t * t + 1.0), sn = t * c;
                for (int k = 0; k < 3; ++k) {  /* A <- A J (columns p, q) */
                    double akp = a[k][p], akq = a[k][q];
                    a[k][p] = c * akp - sn * akq; a[k][q] = sn * akp + c * akq;
                }
                for (int k = 0; k < 3; ++k) {  /* A <- J^T A (rows p, q) */
                    double apk = a[p][k], aqk = a[q][k];
                    a[p][k] = c * apk - sn * aqk; a[q][k] = sn * apk + c * aqk;
                }
                for (int k = 0; k < 3; ++k) {
                    double vkp = v[k][p], vkq = v[k][q];
                    v[k][p] = c * vkp - sn * vkq; v[k][q] = sn * vkp + c * vkq;
                }
            }
    }
    int o[3] = {0, 1, 2};
    for (int i = 0; i < 3; ++i) w[i] = a[i][i];
    for (int i = 0; i < 2; ++i)
        for (int j = i + 1; j < 3; ++j)
            if (w[o[j]] > w[o[i]]) { int t = o[i]; o[i] = o[j]; o[j] = t; }
    double s1 = sqrt(w[o[0]] > 0 ? w[o[0]] : 0), s2 = sqrt(w[o[1]] > 0 ? w[o[1]] : 0);
    if (!(s1 > 0) || s2 <= tol * s1) return 0;
    double v1[3], v2[3], u1[3], u2[3], n1 = 0, n2 = 0, d = 0;
    for (int k = 0; k < 3; ++k) { v1[k] = v[k][o[0]]; v2[k] = v[k][o[1]]; }
    for (int i = 0; i < 3; ++i) {
        u1[i] = m[3 * i] * v1[0] + m[3 * i + 1] * v1[1] + m[3 * i + 2] * v1[2];
        u2[i] = m[3 * i] * v2[0] + m[3 * i + 1] * v2[1] + m[3 * i + 2] * v2[2];
        n1 += u1[i] * u1[i];
    }
    n1 = sqrt(n1);
    for (int i = 0; i < 3; ++i) { u1[i] /= n1; d += u1[i] * u2[i]; }
    for (int i = 0; i < 3; ++i) { u2[i] -= d * u1[i]; n2 += u2[i] * u2[i]; }
    n2 = sqrt(n2);
    if (!(n2 > 0)) return 0;
    for (int i = 0; i < 3; ++i) u2[i] /= n2;
    double u3[3] = {u1[1] * u2[2] - u1[2] * u2[1], u1[2] * u2[0] - u1[0] * u2[2], u1[0] * u2[1] - u1[1] * u2[0]};
    double v3[3] = {v1[1] * v2[2] - v1[2] * v2[1], v1[2] * v2[0] - v1[0] * v2[2], v1[0] * v2[1] - v1[1] * v2[0]};
    for (int i = 0; i < 3; ++i)
        for (int j = 0; j < 3; ++j) r[3 * i + j] = u1[i] * v1[j] + u2[i] * v2[j] + u3[i] * v3[j];
    return 1;
}

/* kabsch3 on (n, 3, 3) matrices (tests): ok[i] = 0 where it declines (rank <= 1). */
#define KABSCH3(NAME, T)                                                                        \
void NAME(const T* m, int64_t n, double tol, T* r, uint8_t* ok) {                               \
    for (int64_t i = 0; i < n; ++i) {                                                           \
        double md[9], rd[9];                                                                    \
        for (int k = 0; k < 9; ++k) md[k] = (double)m[9 * i + k];                               \
        ok[i] = (uint8_t)kabsch3(md, tol, rd);                                                  \
        for (int k = 0; k < 9; ++k) r[9 * i + k] = ok[i] ? (T)rd[k] : (T)0;                     \
    }                                                                                           \
}
KABSCH3(kabsch3_f32, float)
KABSCH3(kabsch3_f64, double)

static POLAR_LANES(polarln_f32, float, LN)
static POLAR_LANES(polarln_f64, double, LN)

#define ALL(T, IT, TN, D, BIG, EPS)                                                             \
NN_ROWS(rows_##TN##_##D, T, IT, D, BIG)                                                         \
KD_BUILD(kdb_##TN##_##D, T, D)                                                                  \
TREE_NN(tree_##TN##_##D, rows_##TN##_##D, T, D, BIG, EPS)                                            \
KERNEL(nn_##TN##_##D, rows_##TN##_##D, T, D)                                                    \
ICP_PAIR(pair_##TN##_##D, rows_##TN##_##D, tree_##TN##_##D, T, D)                               \
ICP_STEP(icp_##TN##_##D, pair_##TN##_##D, T, D)                                                 \
ICP_RUN(run_##TN##_##D, pair_##TN##_##D, polarln_##TN, T, D)                                      \
void tnn_##TN##_##D(const T* x, int64_t rows, const T* a, const T* sq, int64_t p, T max_sq,        \
                    const int64_t* nodes, const T* boxes, const int64_t* perm, const T* pts,     \
                    const int64_t* warm, int64_t* out) {                                        \
    for (int64_t i = 0; i < rows; ++i)                                                          \
        out[i] = tree_##TN##_##D(x + i * D, a, sq, p, max_sq, 0, nodes, boxes, perm, pts, warm ? warm[i] : -1); \
}
ALL(float, int32_t, f32, 1, FLT_MAX, FLT_EPSILON)
ALL(float, int32_t, f32, 2, FLT_MAX, FLT_EPSILON)
ALL(float, int32_t, f32, 3, FLT_MAX, FLT_EPSILON)
ALL(float, int32_t, f32, 4, FLT_MAX, FLT_EPSILON)
ALL(float, int32_t, f32, 5, FLT_MAX, FLT_EPSILON)
ALL(double, int64_t, f64, 1, DBL_MAX, DBL_EPSILON)
ALL(double, int64_t, f64, 2, DBL_MAX, DBL_EPSILON)
ALL(double, int64_t, f64, 3, DBL_MAX, DBL_EPSILON)
ALL(double, int64_t, f64, 4, DBL_MAX, DBL_EPSILON)
ALL(double, int64_t, f64, 5, DBL_MAX, DBL_EPSILON)

/* Orthogonal polar factor of 3x3 matrices by the scaled Newton iteration, in double: the steps of
   alignment._rotation_newton (which documents them), PL matrices at a time in SIMD lanes, stopped early once a
   step changes every X of the group by less than 1e-10 (the next error is then far below double rounding: the
   convergence is quadratic). M = 0 gives R = I (as the SVD path's null-space rule). When det M <= sqrt(eps)
   (M scaled to unit Frobenius norm: det <= 0, or rank 2), M is shifted by cof(M) / ||cof(M)||: with
   M = U S V^T, cof(M) = det(U V^T) U diag(s2 s3, s1 s3, s1 s2) V^T, so the shift has the singular vectors
   of M and, for s3 << s2, turns the smallest singular value into about det(U V^T); the polar factor of the
   shifted matrix is then U diag(1, 1, det(U V^T)) V^T, the SO(3) solution (Kabsch's sign fix; the unique
   one for rank 2). It is used only when ||cof|| > 4 sqrt(eps) (s2 clearly non-zero). For rank 1
   (||cof|| <= sqrt(eps) / 2, M ~ u v^T) the solution closest to the identity, as the SVD path's null-space
   rule picks, is the smallest rotation taking v to u (Rodrigues; u . v > -1/2, else the SVD).
   ok[i] = 0 where the (shifted) matrix is not eligible (det <= sqrt(eps)) or the result is not orthogonal to
   64 eps; eps is the caller's dtype's. */
"""

_LOCK = threading.Lock()
_LIB: ctypes.CDLL | None = None
_REASON: str | None = None  # why the kernel is unavailable (None: not tried yet, or available)
_TRIED = False
_POOL: ThreadPoolExecutor | None = None
_POOL_SIZE = 0
_MIN_ROWS_PER_THREAD = 512
#: point dimensions D the C source instantiates (5: x, y, z and the 2-D PCA labels of labels="pca")
_COMPILED_DIMS = (1, 2, 3, 4, 5)
#: largest D the engine choice sends to the kernel (lowering it routes larger clouds to the torch engine, as
#: experiments/bench_main_job.py does for its "before" setting; every compiled variant is declared anyway)
MAX_DIM = 5
COMPILE_TIMEOUT_S = 900  # -O3 takes ~10 s on an idle core and over 120 s on a 2-core machine at load 20
FLAGS = (
    "-O3",
    "-march=native",
    # GCC prefers 256-bit vectors on AVX-512 CPUs (skylake-avx512); the W = 16 float lanes of the search then take
    # two registers each and the RB x (minimum, index) state spills. 512-bit vectors: ~3x faster search at D = 4,
    # P = 340 (docs/benchmarks.md); ignored on CPUs without AVX-512.
    "-mprefer-vector-width=512",
    "-fPIC",
    "-shared",
    "-fno-math-errno",
    "-ffp-contract=fast",
    "-ffinite-math-only",
    "-fno-signed-zeros",
)


def cache_dir() -> Path:
    """Directory of the compiled library: ``$ICLAP_TORCH_CACHE`` or ``~/.cache/iclap_torch``."""
    return Path(os.environ.get("ICLAP_TORCH_CACHE", Path.home() / ".cache" / "iclap_torch"))


def library_path() -> Path:
    """Path of the compiled library for this source, these flags and this machine."""
    key = hashlib.sha256((_SOURCE + " ".join(FLAGS) + platform.machine() + platform.node()).encode()).hexdigest()[:16]
    return cache_dir() / f"fused_nn_{key}.so"


class _FileLock:
    """Exclusive advisory lock on ``path`` (POSIX ``fcntl.flock``; a no-op where that does not exist).

    Serialises the first build between processes (e.g. ``pytest -n 2``); correctness does not depend on it,
    since the library is installed with an atomic ``os.replace`` of a complete file.
    """

    def __init__(self, path: Path) -> None:
        self.path = path
        self._fh: IO[bytes] | None = None

    def __enter__(self) -> _FileLock:
        try:
            import fcntl
        except ImportError:  # pragma: no cover - not POSIX
            return self
        self._fh = open(self.path, "a+b")
        fcntl.flock(self._fh.fileno(), fcntl.LOCK_EX)
        return self

    def __exit__(self, *exc) -> None:
        if self._fh is not None:
            import fcntl

            fcntl.flock(self._fh.fileno(), fcntl.LOCK_UN)
            self._fh.close()
            self._fh = None


def compile_library(lib_path: Path, cc: str) -> None:
    """Compile the C source into ``lib_path``, atomically.

    The source and the object are written under unique names in the same
    directory as ``lib_path`` and the finished library is moved into place
    with :func:`os.replace` (atomic on one filesystem), so a concurrent
    reader sees either no file or a complete one.
    """
    lib_path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=lib_path.stem + ".", suffix=".tmp", dir=lib_path.parent)
    os.close(fd)
    src = Path(tmp + ".c")
    tmp_lib = Path(tmp + ".so")
    try:
        src.write_text(_SOURCE)
        subprocess.run(
            [cc, *FLAGS, str(src), "-o", str(tmp_lib)], check=True, capture_output=True, timeout=COMPILE_TIMEOUT_S
        )
        os.replace(tmp_lib, lib_path)
    finally:
        for leftover in (Path(tmp), src, tmp_lib):
            leftover.unlink(missing_ok=True)


def _declare(lib: ctypes.CDLL) -> None:
    ptr, i64 = ctypes.c_void_p, ctypes.c_int64
    for dt in ("f32", "f64"):
        for d in _COMPILED_DIMS:  # all of them, whatever MAX_DIM is when the library loads
            fn = getattr(lib, f"nn_{dt}_{d}")
            fn.restype = None
            fn.argtypes = [ptr, i64, ptr, ptr, i64, ptr]
            fn = getattr(lib, f"icp_{dt}_{d}")
            fn.restype = None
            fn.argtypes = [ptr, i64, ptr, ptr, ptr, i64, ptr, ptr, ptr, i64] + [ptr] * 7 + [i64] + [ptr] * 10
            fn = getattr(lib, f"run_{dt}_{d}")
            fn.restype = None
            fn.argtypes = (
                [ptr, i64, ptr, ptr, ptr, i64, ptr, ptr, ptr, i64]
                + [ptr] * 5
                + [ptr, ptr, ptr, i64]
                + [ptr] * 6
                + [i64, i64, ctypes.c_double, ctypes.c_double, ctypes.c_double, i64]
                + [ptr] * 6
            )
            fn = getattr(lib, f"tnn_{dt}_{d}")
            fn.restype = None
            real = ctypes.c_float if dt == "f32" else ctypes.c_double
            fn.argtypes = [ptr, i64, ptr, ptr, i64, real] + [ptr] * 6
            fn = getattr(lib, f"kdb_{dt}_{d}")
            fn.restype = i64
            fn.argtypes = [ptr, ptr, i64, i64, i64] + [ptr] * 4
        fn = getattr(lib, f"kabsch3_{dt}")
        fn.restype = None
        fn.argtypes = [ptr, i64, ctypes.c_double, ptr, ptr]
        fn = getattr(lib, f"polar3_{dt}")
        fn.restype = None
        fn.argtypes = [ptr, i64, ctypes.c_double, i64, ptr, ptr]


def _load() -> tuple[ctypes.CDLL | None, str | None]:
    """Build (once per machine, under a file lock) and load the library: ``(lib, None)`` or ``(None, reason)``."""
    if os.environ.get("ICLAP_TORCH_NO_FUSED"):
        return None, "disabled by the environment variable ICLAP_TORCH_NO_FUSED"
    cc_name = os.environ.get("CC", "cc")
    cc = shutil.which(cc_name) or shutil.which("gcc")
    lib_path = library_path()
    try:
        if not lib_path.exists():
            if cc is None:
                return None, f"no C compiler found (looked for {cc_name!r} and 'gcc' on PATH; set CC)"
            lib_path.parent.mkdir(parents=True, exist_ok=True)
            with _FileLock(lib_path.with_suffix(".lock")):
                if not lib_path.exists():  # another process may have built it while we waited
                    compile_library(lib_path, cc)
        lib = ctypes.CDLL(str(lib_path))
        _declare(lib)
    except subprocess.CalledProcessError as exc:
        msg = (exc.stderr or b"").decode(errors="replace").strip().splitlines()
        return None, f"compiling with {cc} failed: {msg[-1] if msg else exc}"
    except (OSError, subprocess.SubprocessError, AttributeError) as exc:
        return None, f"building or loading {lib_path} failed: {exc}"
    return lib, None


def _ensure_loaded() -> None:
    global _LIB, _REASON, _TRIED
    with _LOCK:
        if not _TRIED:
            _LIB, _REASON = _load()
            _TRIED = True


def available() -> bool:
    """True when the compiled kernel can be used (builds and loads it on first call)."""
    _ensure_loaded()
    return _LIB is not None


def _lib() -> ctypes.CDLL:
    """The loaded library (built on first use); RuntimeError naming the reason where it is unavailable."""
    if not available():
        raise RuntimeError(f"the compiled kernel is unavailable: {_REASON}")
    return cast(ctypes.CDLL, _LIB)


def build_in_background() -> threading.Thread:
    """Start building and loading the kernel in a daemon thread (the compiler runs as a subprocess, so
    the caller goes on, e.g. simulating); :func:`available` later waits for it. Returns the thread."""
    t = threading.Thread(target=_ensure_loaded, name="iclap-build-kernel", daemon=True)
    t.start()
    return t


def unavailable_reason() -> str | None:
    """Why the compiled kernel cannot be used (None when it can); builds and loads it on first call."""
    _ensure_loaded()
    return _REASON


def unsupported_reason(x: torch.Tensor) -> str | None:
    """Why the compiled kernel cannot process tensors like ``x`` (..., D); None when it can."""
    if x.device.type != "cpu":
        return f"tensors are on {x.device}, the compiled kernel runs on the CPU only"
    if x.dtype not in (torch.float32, torch.float64):
        return f"dtype {x.dtype}: the compiled kernel supports float32 and float64"
    if not 1 <= x.shape[-1] <= MAX_DIM:
        return f"point dimension D={x.shape[-1]}: the compiled kernel supports D = 1..{MAX_DIM}"
    return unavailable_reason()


def supports(queries: torch.Tensor) -> bool:
    """True when the compiled kernel can process (Q, D) ``queries`` (CPU, float32/64, D <= 5, built)."""
    return unsupported_reason(queries) is None


def _pool(threads: int) -> ThreadPoolExecutor:
    """The shared thread pool, with at least ``threads`` workers (shut down at exit)."""
    global _POOL, _POOL_SIZE
    with _LOCK:
        if _POOL is None or _POOL_SIZE < threads:
            old = _POOL
            _POOL, _POOL_SIZE = ThreadPoolExecutor(max_workers=threads, thread_name_prefix="iclap_fused"), threads
            if old is not None:
                old.shutdown(wait=False)
        return _POOL


def shutdown() -> None:
    """Shut the kernel's thread pool down (registered with :mod:`atexit`; a later call creates a new one)."""
    global _POOL, _POOL_SIZE
    with _LOCK:
        pool, _POOL, _POOL_SIZE = _POOL, None, 0
    if pool is not None:
        pool.shutdown(wait=True)


atexit.register(shutdown)


def nearest_indices_fused(queries: torch.Tensor, neg2_qt: torch.Tensor, sq_norm: torch.Tensor) -> torch.Tensor:
    """(Q,) int64 index of argmin_j ``(x_i . a_j) + sq_j`` for (Q, D) queries, a = (D, P), sq = (1, P)."""
    x = queries.contiguous()
    a = neg2_qt.contiguous()
    sq = sq_norm.contiguous()
    rows, dim = x.shape
    p = a.shape[1]
    out = torch.empty(rows, dtype=torch.int64)
    fn = getattr(_LIB, f"nn_{'f32' if x.dtype == torch.float32 else 'f64'}_{dim}")
    item = x.element_size()

    def call(i0: int, i1: int) -> None:
        fn(x.data_ptr() + i0 * dim * item, i1 - i0, a.data_ptr(), sq.data_ptr(), p, out.data_ptr() + i0 * 8)

    _split_calls(call, rows, max(1, min(torch.get_num_threads(), rows // _MIN_ROWS_PER_THREAD)))
    return out


INDEX_MIN_POINTS: int | str | None = "auto"
"""Targets with at least this many points (and D >= 3) are searched through a k-d tree (:class:`Tree`, built in C
when the target is packed, about 0.3 ms per 3,000 points) inside the compiled kernel; None: the index is off and
every target is brute-forced; ``"auto"`` (default): the environment variable ``ICLAP_TORCH_INDEX_MIN_POINTS`` if
set, else the threshold measured once on this machine (:mod:`.index_tuning`). The results are identical either
way (tested); only the speed changes. Measured inside ICP (``experiments/benchmark.py``, docs/benchmarks.md, 20
models, test sets of 20 touches, 1 thread): the tree overtook the brute force at about 1,500 points on the ninth
session's AVX-512 and the tenth's AVX2 machine (1.2-1.75x at 3,000, 5.3-6.8x at 30,000), but only at about 6,500
on the twelfth's AVX-512 CPU with full-width vector units (0.6-0.8x at 3,000, 2.0-2.4x at 30,000), whose brute
force runs at ~31 G distances/s per core: hence the per-machine calibration."""
TREE_LEAF: int | str = "auto"
"""Points per leaf of :class:`Tree` (at most; an int 1..256, the C source's TREE_LEAF_MAX), or ``"auto"`` (default):
the environment variable ``ICLAP_TORCH_TREE_LEAF`` if set, else the faster of 128 and 256 measured once on this
machine with the threshold (:func:`.index_tuning.tree_leaf`). Leaves are evaluated in one vectorised pass, so
large leaves and few nodes pay: 128 was the fastest of 8-256 on the ninth session's machine (searches alone), 256
was 5-9 % faster than 128 inside ICP at 10,000-30,000 points on the thirteenth's (equal at 3,000). The results
are identical whatever the leaf size (tested); only the speed changes."""


def _leaf_setting(leaf: int | str | None) -> int:
    """Points per leaf for a tree: ``leaf`` if an int, else :data:`TREE_LEAF` resolved (``"auto"``: measured)."""
    if leaf is None or leaf == "auto":
        from .index_tuning import tree_leaf  # index_tuning imports this module

        return tree_leaf()
    if isinstance(leaf, bool) or not isinstance(leaf, int) or not 1 <= leaf <= 256:
        raise ValueError(f"leaf: expected 1..256 points per leaf (TREE_LEAF_MAX of the C source), got {leaf!r}")
    return leaf


class Tree:
    """k-d tree over the x, y, z columns of one centred target cloud, for the exact search of the kernel
    (``KD_BUILD`` / ``TREE_NN`` in the C source), built in C in O(P log P).

    Built from the kernel's own arrays (``a = -2 (q - center)^T``, ``sq = ||q - center||^2``): nodes split at the
    median point of their widest axis down to ``leaf`` points (None: :data:`TREE_LEAF` resolved), every node
    with the exact box of its points, the leaves' values copied in tree order. The search evaluates the same
    expanded distance as the brute force for every point it looks at and prunes a node only when its box is
    farther than the best point by more than a rounding slack, so it returns the brute-force index, ties to the
    lowest index.

    Attributes:
        size: P, points; leaf: points per leaf (at most);
        nodes: (K, 4) int64 (begin, end into ``perm``; left, right child or -1);
        boxes: (K, 6) (min xyz, max xyz); perm: (P,) int64 original indices in tree order;
        pts: (P * (D + 1),) the values sq, a_0 .. a_{D-1} in tree order, per leaf as (D + 1) rows of its
        length (the leaf's points starting at ``b`` are ``pts[(D + 1) * b :].view(D + 1, len)``); max_sq: max_j sq_j.
    """

    def __init__(self, neg2_qt: torch.Tensor, sq_norm: torch.Tensor, leaf: int | None = None) -> None:
        a = neg2_qt.contiguous()
        sq = sq_norm.reshape(-1).contiguous()
        dim, n = a.shape
        if dim < 3 or n < 1:
            raise ValueError(f"neg2_qt: a tree needs D >= 3 and P >= 1, got shape {tuple(a.shape)}")
        leaf = self.leaf = _leaf_setting(leaf)
        dtype = a.dtype
        cap = 4 * (n // max(1, leaf) + 1) + 1
        self.size = n
        self.perm = torch.empty(n, dtype=torch.int64)
        nodes = torch.empty(cap, 4, dtype=torch.int64)
        boxes = torch.empty(cap, 6, dtype=dtype)
        self.pts = torch.empty(n * (dim + 1), dtype=dtype)
        fn = getattr(_lib(), f"kdb_{'f32' if dtype == torch.float32 else 'f64'}_{dim}")
        count = fn(
            a.data_ptr(), sq.data_ptr(), n, n, leaf,
            self.perm.data_ptr(), nodes.data_ptr(), boxes.data_ptr(), self.pts.data_ptr(),
        )  # fmt: skip
        if count < 0:
            raise MemoryError(f"k-d tree of {n} points: the C build could not allocate its {16 * n} bytes of scratch")
        self.nodes = nodes[:count].contiguous()
        self.boxes = boxes[:count].contiguous()
        self.max_sq = float(sq.max())


class PackedTargets:
    """All prepared targets in one buffer for :func:`icp_step`, each padded to whole lanes of the kernel.

    Attributes:
        centers: (M, D) per-target centres (queries are centred with them).
        a: concatenated (D, P'_m) blocks of ``-2 (q - center)^T``; sq: concatenated ``||q - center||^2``;
            P'_m = P_m rounded up to a multiple of LANES, the padding has a = 0 and a huge sq (never chosen).
        p_off, p_len: (M,) int64 offsets and padded sizes P'_m.
        min_points: the tree threshold used (points; None: no tree), ``index_tuning.index_min_points`` unless given;
        trees: the :class:`Tree` of each target with at least ``min_points`` points (D >= 3), else None;
        t_*: their buffers concatenated for the kernel (``t_meta[m]``: root node of target m, -1 for none).
    """

    LANES = 16  # a multiple of every NN_LANES(D, T) of the C source (8 or 16): whole lane blocks, no remainder loop

    def __init__(self, prepared, min_points: int | str | None = "auto", leaf: int | None = None) -> None:
        """``prepared``: the :func:`~.knn.prepare_target` of each target; ``min_points``: the tree threshold
        (points, None: no tree), ``"auto"``: :func:`.index_tuning.index_min_points` of the largest target;
        ``leaf``: points per leaf of the trees (None: :data:`TREE_LEAF` resolved, only where a tree is built)."""
        if min_points == "auto":
            from .index_tuning import index_min_points

            min_points = index_min_points(max((t.size for t in prepared), default=0))
        if min_points is not None and (isinstance(min_points, (bool, str)) or int(min_points) < 1):
            raise ValueError(f"min_points: expected an int >= 1, None or 'auto', got {min_points!r}")
        self.min_points = min_points
        self.centers = torch.stack([t.center for t in prepared])
        dtype = self.centers.dtype
        big = torch.finfo(dtype).max
        a, sq, sizes = [], [], []
        for t in prepared:
            pad = -t.size % self.LANES
            a.append(torch.nn.functional.pad(t.neg2_qt, (0, pad)).reshape(-1))
            sq.append(torch.nn.functional.pad(t.sq_norm.reshape(-1), (0, pad), value=big))
            sizes.append(t.size + pad)
        self.a = torch.cat(a).contiguous()
        self.sq = torch.cat(sq).contiguous()
        self.p_len = torch.tensor(sizes, dtype=torch.int64)
        self.p_off = (torch.cumsum(self.p_len, 0) - self.p_len).contiguous()
        lim, dim = self.min_points, self.centers.shape[1]
        grow = [lim is not None and dim >= 3 and t.size >= lim for t in prepared]
        self.leaf = _leaf_setting(leaf) if any(grow) else None
        self.trees = [Tree(t.neg2_qt, t.sq_norm, self.leaf) if g else None for t, g in zip(prepared, grow)]
        self.has_index = any(tr is not None for tr in self.trees)
        if not self.has_index:
            return
        meta, par, nodes, boxes, perms, pts = [], [], [], [], [], []
        n_nodes, n_pts = 0, 0
        for tr in self.trees:
            if tr is None:
                meta.append(-1)
                par.append(0.0)
                continue
            meta.append(n_nodes)
            par.append(tr.max_sq)
            nd = tr.nodes.clone()
            nd[:, :2] += n_pts
            nd[:, 2:] += torch.where(nd[:, 2:] >= 0, n_nodes, 0)
            nodes.append(nd)
            boxes.append(tr.boxes)
            perms.append(tr.perm)
            pts.append(tr.pts)
            n_nodes += tr.nodes.shape[0]
            n_pts += tr.size
        self.t_par = torch.tensor(par, dtype=dtype)
        self.t_meta = torch.tensor(meta, dtype=torch.int64)
        self.t_nodes = torch.cat(nodes).contiguous()
        self.t_boxes = torch.cat(boxes).contiguous()
        self.t_perm = torch.cat(perms).contiguous()
        self.t_pts = torch.cat(pts).contiguous()

    def index_pointers(self) -> list[int | None]:
        """The six index arguments of the C ``icp_*`` / ``run_*`` kernels (NULL when no target has a tree)."""
        if not self.has_index:
            return [None] * 6
        return [t.data_ptr() for t in (self.t_par, self.t_meta, self.t_nodes, self.t_boxes, self.t_perm, self.t_pts)]


def nearest_indices_tree(
    queries: torch.Tensor,
    neg2_qt: torch.Tensor,
    sq_norm: torch.Tensor,
    tree: Tree | None = None,
    warm: torch.Tensor | None = None,
) -> torch.Tensor:
    """(Q,) int64 nearest indices of (Q, D >= 3) centred ``queries`` through a :class:`Tree` (the kernel's indexed
    search, exposed for tests: the same answer as :func:`nearest_indices_fused`). ``warm``: optional (Q,) int64
    start points (any valid indices; -1: none), as the ICP's previous matches."""
    x = queries.contiguous()
    rows, dim = x.shape
    tree = Tree(neg2_qt, sq_norm) if tree is None else tree
    a = neg2_qt.contiguous()
    sq = sq_norm.reshape(-1).contiguous()
    out = torch.empty(rows, dtype=torch.int64)
    w = None if warm is None else warm.to(torch.int64).contiguous()
    if w is not None and (w.shape != (rows,) or bool(((w < -1) | (w >= a.shape[1])).any())):
        raise ValueError(f"warm: expected ({rows},) indices in [-1, {a.shape[1]}), got {tuple(w.shape)}")
    fn = getattr(_lib(), f"tnn_{'f32' if x.dtype == torch.float32 else 'f64'}_{dim}")
    fn(
        x.data_ptr(), rows, a.data_ptr(), sq.data_ptr(), a.shape[1], tree.max_sq,
        tree.nodes.data_ptr(), tree.boxes.data_ptr(), tree.perm.data_ptr(), tree.pts.data_ptr(),
        _ptr(w), out.data_ptr(),
    )  # fmt: skip
    return out


def _split_calls(call, n_items: int, threads: int) -> None:
    """Run ``call(i0, i1)`` over ``threads`` contiguous runs of 0..n_items-1 on the pool (or inline)."""
    if threads <= 1 or n_items < 2:
        call(0, n_items)
        return
    pool = _pool(threads)
    step = -(-n_items // threads)
    jobs = [pool.submit(call, i0, min(n_items, i0 + step)) for i0 in range(0, n_items, step)]
    for j in jobs:
        j.result()


def _ptr(t: torch.Tensor | None, offset_rows: int = 0) -> int | None:
    if t is None:
        return None
    return t.data_ptr() + offset_rows * t[0].numel() * t.element_size() if offset_rows else t.data_ptr()


def _pair_pointers(source: torch.Tensor, sb: torch.Tensor, n: torch.Tensor, tm: torch.Tensor):
    """``(i0, i1) -> the C kernels' leading pair arguments`` (sources, their row stride, pairs i0..i1-1)."""
    s_stride = source[0].numel()
    return lambda i0, i1: (source.data_ptr(), s_stride, _ptr(sb, i0), _ptr(n, i0), _ptr(tm, i0), i1 - i0)


def _target_pointers(target: torch.Tensor, packed: PackedTargets) -> tuple[int, ...]:
    """The C kernels' target arguments: points, row stride and the packed search data."""
    return (
        target.data_ptr(),
        target[0].numel(),
        packed.centers.data_ptr(),
        packed.a.data_ptr(),
        packed.sq.data_ptr(),
        packed.p_off.data_ptr(),
        packed.p_len.data_ptr(),
    )


def icp_step(
    source: torch.Tensor,
    pair_source: torch.Tensor,
    pair_length: torch.Tensor,
    pair_target: torch.Tensor,
    rotation: torch.Tensor,
    translation: torch.Tensor,
    target: torch.Tensor,
    packed: PackedTargets,
    idx_out: torch.Tensor | None = None,
    idx_row: torch.Tensor | None = None,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """One fused ICP correspondence step for A pairs (CPU, D <= 4; no autograd).

    Args:
        source: (B, N, D) contiguous padded sources; pair a uses the first
            ``pair_length[a]`` rows of ``source[pair_source[a]]``.
        pair_source, pair_length, pair_target: (A,) int64.
        rotation, translation: (A, D, D), (A, D) transforms ``x = R p + t``.
        target: (M, P, D) contiguous padded targets (``packed`` holds their search data).
        idx_out, idx_row: optional (K, N) int64 buffer and (A,) rows of it that
            receive each pair's nearest-point indices.

    Returns:
        ``(err (A,), p_bar (A, D), q_bar (A, D), cov (A, D, D))``: the mean
        squared distance of the moved points to their nearest target points
        q_j, the means of the original points and of the q_j, and
        ``sum (q_j - q_bar)(p - p_bar)^T`` (accumulated in double).
    """
    n_pairs = pair_source.numel()
    dim = source.shape[-1]
    dtype = source.dtype
    err = torch.empty(n_pairs, dtype=dtype)
    p_bar = torch.empty(n_pairs, dim, dtype=dtype)
    q_bar = torch.empty(n_pairs, dim, dtype=dtype)
    cov = torch.empty(n_pairs, dim, dim, dtype=dtype)
    if not n_pairs:
        return err, p_bar, q_bar, cov
    fn = getattr(_LIB, f"icp_{'f32' if dtype == torch.float32 else 'f64'}_{dim}")
    sb, n, tm = (t.contiguous() for t in (pair_source, pair_length, pair_target))
    rot, trans = rotation.contiguous(), translation.contiguous()
    orow = cast(torch.Tensor, idx_row).contiguous() if idx_out is not None else None  # given with idx_out
    pair_args, target_args = _pair_pointers(source, sb, n, tm), _target_pointers(target, packed)
    index = packed.index_pointers()

    def call(i0, i1):
        fn(
            *pair_args(i0, i1),
            _ptr(rot, i0),
            _ptr(trans, i0),
            *target_args,
            _ptr(idx_out),
            _ptr(orow, i0),
            0 if idx_out is None else idx_out.shape[1],
            _ptr(err, i0),
            _ptr(p_bar, i0),
            _ptr(q_bar, i0),
            _ptr(cov, i0),
            *index,
        )

    threads = max(1, min(torch.get_num_threads(), n_pairs // 64))
    _split_calls(call, n_pairs, threads)
    return err, p_bar, q_bar, cov


class RunState(NamedTuple):
    """Per-pair state of :func:`icp_run` (A pairs; all tensors are updated in place by the kernel)."""

    rot: torch.Tensor  # (A, D, D) transform to evaluate next, final on return
    trans: torch.Tensor  # (A, D)
    err: torch.Tensor  # (A,) error before the step (iters >= 1), final on return
    iters: torch.Tensor  # (A,) int64 alignment steps taken
    p_bar: torch.Tensor  # (A, D) moments of the last step where status == NEEDS_SVD
    q_bar: torch.Tensor  # (A, D)
    cov: torch.Tensor  # (A, D, D)
    status: torch.Tensor  # (A,) uint8: CONVERGED, MAX_ITERATIONS or NEEDS_SVD


CONVERGED, MAX_ITERATIONS, NEEDS_SVD = 1, 2, 3
_RUN_TRANSFORMS = {"se3": 0, "translation": 1}


def run_transforms() -> tuple[str, ...]:
    """The transforms :func:`icp_run` iterates in C (``"paper"`` rotates the label axes: not these)."""
    return tuple(_RUN_TRANSFORMS)


def icp_run(
    source: torch.Tensor,
    pair_source: torch.Tensor,
    pair_length: torch.Tensor,
    pair_target: torch.Tensor,
    state: RunState,
    target: torch.Tensor,
    packed: PackedTargets,
    *,
    transform: str,
    max_iterations: int,
    tolerance: float,
    relative_tolerance: float,
    newton_steps: int,
    idx_bufs: tuple[torch.Tensor, torch.Tensor] | None = None,
    idx_row: torch.Tensor | None = None,
) -> None:
    """The whole ICP iteration of A pairs in C, each pair to its end (CPU; no autograd; updates ``state``).

    The same steps, rounding and stopping rules as one :func:`icp_step` per iteration followed by the
    compiled Newton rotation solve (:func:`polar3`) and ``t = q_bar - R p_bar``, without returning to Python
    between iterations. A pair whose rotation solve is not eligible for the Newton iteration (``ok`` False
    in :func:`polar3`) stops with ``status == NEEDS_SVD`` and the moments of its last step: the caller solves
    its rotation by the SVD, sets ``rot``, ``trans`` and ``iters + 1`` and calls again for those pairs.

    Args:
        source, target, packed, pair_source, pair_length, pair_target: as :func:`icp_step`.
        state: :class:`RunState` of the A pairs (contiguous tensors, updated in place).
        transform: ``"se3"`` or ``"translation"``.
        max_iterations, tolerance, relative_tolerance: the stopping rules of :func:`~.icp.batched_icp`.
        newton_steps: Newton steps of the rotation solve (``alignment.NEWTON_STEPS``).
        idx_bufs, idx_row: optional two (K, N) int64 buffers and (A,) rows: the correspondences of the step
            after s alignment steps go to ``idx_bufs[s % 2][idx_row[a]]``.
    """
    n_pairs = pair_source.numel()
    if not n_pairs:
        return
    dtype, dim = source.dtype, source.shape[-1]
    fn = getattr(_LIB, f"run_{'f32' if dtype == torch.float32 else 'f64'}_{dim}")
    sb, n, tm = (t.contiguous() for t in (pair_source, pair_length, pair_target))
    for name, t in zip(RunState._fields, state):
        if not t.is_contiguous():
            raise ValueError(f"state.{name}: expected a contiguous tensor")
    code = _RUN_TRANSFORMS[transform]
    i0_buf, i1_buf = idx_bufs if idx_bufs is not None else (None, None)
    orow = cast(torch.Tensor, idx_row).contiguous() if idx_bufs is not None else None
    i_stride = 0 if i0_buf is None else i0_buf.shape[1]
    pair_args, target_args = _pair_pointers(source, sb, n, tm), _target_pointers(target, packed)
    index = packed.index_pointers()
    eps = torch.finfo(dtype).eps

    def call(i0, i1):
        fn(
            *pair_args(i0, i1),
            _ptr(state.rot, i0),
            _ptr(state.trans, i0),
            *target_args,
            _ptr(i0_buf),
            _ptr(i1_buf),
            _ptr(orow, i0),
            i_stride,
            _ptr(state.err, i0),
            _ptr(state.p_bar, i0),
            _ptr(state.q_bar, i0),
            _ptr(state.cov, i0),
            _ptr(state.iters, i0),
            _ptr(state.status, i0),
            code,
            int(max_iterations),
            float(tolerance),
            float(relative_tolerance),
            float(eps),
            int(newton_steps),
            *index,
        )

    threads = max(1, min(torch.get_num_threads(), n_pairs // 16))
    _split_calls(call, n_pairs, threads)


def kabsch3(m: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """The SO(3) maximiser of tr(R^T M) of (A, 3, 3) CPU ``m`` from its two leading singular pairs (in double):
    ``(R (A, 3, 3), ok (A,) bool)``; ok is False (R zero) where ``s2 <= sqrt(eps) s1`` (rank <= 1), for which
    the SVD path's null-space rule decides. :func:`icp_run` uses it where :func:`polar3` is not eligible."""
    m = m.contiguous()
    n = m.shape[0]
    r = torch.empty_like(m)
    ok = torch.empty(n, dtype=torch.uint8)
    if n:
        fn = getattr(_LIB, f"kabsch3_{'f32' if m.dtype == torch.float32 else 'f64'}")
        fn(m.data_ptr(), n, math.sqrt(torch.finfo(m.dtype).eps), r.data_ptr(), ok.data_ptr())
    return r, ok.bool()


def polar3(m: torch.Tensor, steps: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Scaled Newton orthogonal polar factor of (A, 3, 3) CPU ``m`` in double: ``(R (A, 3, 3), ok (A,) bool)``.

    The matrices are iterated in SIMD lanes, each until its own change is below 1e-20 (at most ``steps``
    steps), so a matrix's result does not depend on the others of the batch (the whole loop solves its pairs'
    rotations with the same iteration, a few at a time)."""
    m = m.contiguous()
    n = m.shape[0]
    r = torch.empty_like(m)
    ok = torch.empty(n, dtype=torch.uint8)
    if n:
        fn = getattr(_LIB, f"polar3_{'f32' if m.dtype == torch.float32 else 'f64'}")
        fn(m.data_ptr(), n, torch.finfo(m.dtype).eps, steps, r.data_ptr(), ok.data_ptr())
    return r, ok.bool()
