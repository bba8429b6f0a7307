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
from typing import IO, cast

import torch

_SOURCE = r"""
#include <stdint.h>
#include <stdlib.h>
#include <math.h>
#include <float.h>
#define RB 4   /* query rows per pass: every target value loaded is used RB times */
#define W 16   /* lanes of the running minimum (one or two SIMD registers) */

/* Nearest target of R <= RB centred query rows xi against one target given as a = -2 q^T (D rows of stride p)
   and sq = ||q||^2: argmin_j (sq_j + x . a_j), ties to the lowest index. Lane l of the running minimum sees the
   indices j = l (mod W) in increasing order and keeps its first strict minimum; the final reduction over the
   lanes takes the lowest index among equal minima. NN_ROWS defines one function per R = 1..RB (so a short
   last group does no wasted work) and NAME(xi, r, ...) dispatching on r. */
#define NN_ROWS_R(NAME, T, IT, D, BIG, R)                                                       \
static inline void NAME(T xi[RB][D], const T* a, const T* sq, int64_t p, int64_t* out) {        \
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
    for (int64_t j = full; j < p; ++j)                                                          \
        for (int k = 0; k < R; ++k) {                                                           \
            T v = sq[j];                                                                        \
            for (int d = 0; d < D; ++d) v += xi[k][d] * a[d * p + j];                           \
            if (v < bv[k][j - full]) { bv[k][j - full] = v; bj[k][j - full] = (IT)j; }          \
        }                                                                                       \
    for (int k = 0; k < R; ++k) {                                                               \
        T m = bv[k][0]; IT i = bj[k][0];                                                        \
        for (int l = 1; l < W; ++l)                                                             \
            if (bv[k][l] < m || (bv[k][l] == m && bj[k][l] < i)) { m = bv[k][l]; i = bj[k][l]; } \
        out[k] = (int64_t)i;                                                                    \
    }                                                                                           \
}
#define NN_ROWS(NAME, T, IT, D, BIG)                                                            \
NN_ROWS_R(NAME##_r1, T, IT, D, BIG, 1)                                                          \
NN_ROWS_R(NAME##_r2, T, IT, D, BIG, 2)                                                          \
NN_ROWS_R(NAME##_r3, T, IT, D, BIG, 3)                                                          \
NN_ROWS_R(NAME##_r4, T, IT, D, BIG, 4)                                                          \
static inline void NAME(T xi[RB][D], int r, const T* a, const T* sq, int64_t p, int64_t* out) { \
    switch (r) {                                                                                \
        case 1: NAME##_r1(xi, a, sq, p, out); break;                                            \
        case 2: NAME##_r2(xi, a, sq, p, out); break;                                            \
        case 3: NAME##_r3(xi, a, sq, p, out); break;                                            \
        default: NAME##_r4(xi, a, sq, p, out); break;                                           \
    }                                                                                           \
}

/* Exact nearest target of one centred query xi (D values) through a uniform grid over the first three
   coordinates: the same expanded value v_j = sq_j + x . a_j as NN_ROWS for every candidate and the same tie rule
   (lowest index among equal v), so the answer is the brute-force one. g = (origin[3], h, max_j sq_j), dims = cells
   per axis, start = ncell + 1 offsets into order (original indices, increasing within a cell), box = per cell
   (min[3], max[3]) of its points' coordinates. Rings of cells at Chebyshev distance r = 0, 1, ... from the
   query's (clamped) cell are visited; a cell is skipped, and the search stopped at ring r >= 2, when its lower
   bound on v (squared distance in x, y, z minus ||x||^2; the label axes only add) exceeds the best v by more
   than a rounding slack. After GRID_RINGS rings (a query far outside the model) the brute-force search of
   NN_ROWS answers instead. */
#define GRID_RINGS 12
#define GRID_NN(NAME, ROWS, T, D, EPS)                                                          \
static int64_t NAME(const T* x, const T* a, const T* sq, int64_t p, const T* g, const int64_t* dims, \
                    const int64_t* start, const int64_t* order, const T* box) {                 \
    T xx = 0;                                                                                   \
    for (int d = 0; d < D; ++d) xx += x[d] * x[d];                                              \
    double nx = sqrt((double)xx), ms = (double)g[4];                                            \
    T slack = (T)(16.0 * (D + 2) * EPS * (ms + (double)xx + 2.0 * nx * sqrt(ms)));              \
    T h = g[3]; int64_t c[3], rmax = 0;                                                         \
    for (int k = 0; k < 3; ++k) {                                                               \
        double f = floor(((double)x[k] - (double)g[k]) / (double)h);                            \
        f = f < 0 ? 0 : (f > (double)(dims[k] - 1) ? (double)(dims[k] - 1) : f);                 \
        c[k] = (int64_t)f;                                                                      \
        int64_t span = c[k] > dims[k] - 1 - c[k] ? c[k] : dims[k] - 1 - c[k];                    \
        rmax = span > rmax ? span : rmax;                                                       \
    }                                                                                           \
    T best = 0; int64_t bj = -1;                                                                \
    for (int64_t r = 0; r <= rmax; ++r) {                                                       \
        if (r >= 2 && bj >= 0) { T rb = (T)(r - 1) * h; if (rb * rb - xx > best + slack) break; } \
        if (r > GRID_RINGS) { bj = -1; break; }                                                 \
        int64_t x0 = c[0] - r < 0 ? 0 : c[0] - r, x1 = c[0] + r > dims[0] - 1 ? dims[0] - 1 : c[0] + r; \
        int64_t y0 = c[1] - r < 0 ? 0 : c[1] - r, y1 = c[1] + r > dims[1] - 1 ? dims[1] - 1 : c[1] + r; \
        for (int64_t ix = x0; ix <= x1; ++ix)                                                   \
            for (int64_t iy = y0; iy <= y1; ++iy) {                                             \
                int64_t dx = ix > c[0] ? ix - c[0] : c[0] - ix, dy = iy > c[1] ? iy - c[1] : c[1] - iy; \
                int inner = dx < r && dy < r;                                                   \
                int64_t zs[2] = {c[2] - r, c[2] + r}; int nz = r ? 2 : 1;                       \
                int64_t z0 = c[2] - r < 0 ? 0 : c[2] - r, z1 = c[2] + r > dims[2] - 1 ? dims[2] - 1 : c[2] + r; \
                int64_t iz = inner ? 0 : z0, zend = inner ? nz - 1 : z1;                        \
                for (; iz <= zend; ++iz) {                                                      \
                    int64_t z = inner ? zs[iz] : iz;                                            \
                    if (z < 0 || z > dims[2] - 1) continue;                                     \
                    int64_t cell = (ix * dims[1] + iy) * dims[2] + z;                           \
                    int64_t s = start[cell], e = start[cell + 1];                               \
                    if (s == e) continue;                                                       \
                    const T* bx = box + 6 * cell;                                               \
                    T dd = 0;                                                                   \
                    for (int k = 0; k < 3; ++k) {                                               \
                        T lo = bx[k] - x[k], hi = x[k] - bx[3 + k];                             \
                        T t = lo > 0 ? lo : (hi > 0 ? hi : 0);                                  \
                        dd += t * t;                                                            \
                    }                                                                           \
                    if (bj >= 0 && dd - xx > best + slack) continue;                            \
                    for (int64_t q = s; q < e; ++q) {                                           \
                        int64_t j = order[q];                                                   \
                        T v = sq[j];                                                            \
                        for (int d = 0; d < D; ++d) v += x[d] * a[d * p + j];                   \
                        if (bj < 0 || v < best || (v == best && j < bj)) { best = v; bj = j; }  \
                    }                                                                           \
                }                                                                               \
            }                                                                                   \
    }                                                                                           \
    if (bj < 0) {                                                                               \
        T xr[RB][D]; int64_t o[RB];                                                             \
        for (int k = 0; k < RB; ++k) for (int d = 0; d < D; ++d) xr[k][d] = x[d];               \
        ROWS(xr, 1, a, sq, p, o);                                                               \
        bj = o[0];                                                                              \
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

/* One ICP correspondence step for n_pairs pairs. Pair i: the first n[i] rows of source sb[i] (src, row stride
   s_stride), target tm[i] (points tgt + tm[i] * t_stride; search data at p_off[tm[i]], centre centers[tm[i]]),
   transform rot[i] (D x D, row-major), trans[i]. Each point is moved to x = R p + t and matched to its nearest
   target point q_j (the search of NN_ROWS on coordinates centred at the target centre). Outputs, with sums in
   double: err[i] = mean ||x - q_j||^2; pbar[i], qbar[i] = mean p, mean q_j; cov[i] = sum (q_j - qbar)(p - pbar)^T;
   and, when idx is not NULL, the indices j in row orow[i] of idx (row stride i_stride). */
#define ICP_STEP(NAME, ROWS, GRID, T, D)                                                        \
void NAME(const T* src, int64_t s_stride, const int64_t* sb, const int64_t* n, const int64_t* tm, \
          int64_t n_pairs, const T* rot, const T* trans, const T* tgt, int64_t t_stride,          \
          const T* centers, const T* a, const T* sq, const int64_t* p_off, const int64_t* p_len,  \
          int64_t* idx, const int64_t* orow, int64_t i_stride, T* err, T* pbar, T* qbar, T* cov,  \
          const T* g_par, const int64_t* g_dims, const int64_t* g_cell, const int64_t* g_start,   \
          const int64_t* g_order, const T* g_box) {                                               \
    int64_t* jj = (int64_t*)malloc((size_t)(s_stride / D + RB) * sizeof(int64_t));             \
    if (!jj) return;                                                                            \
    for (int64_t i = 0; i < n_pairs; ++i) {                                                     \
        const T* p = src + sb[i] * s_stride; const int64_t np = n[i], m = tm[i];                \
        const T* q = tgt + m * t_stride; const T* c = centers + m * D;                          \
        const T* R = rot + i * D * D; const T* t = trans + i * D;                               \
        double e = 0.0;                                                                         \
        for (int64_t i0 = 0; i0 < np; i0 += RB) {                                               \
            int r = np - i0 < RB ? (int)(np - i0) : RB;                                         \
            T xs[RB][D], xi[RB][D];                                                             \
            for (int k = 0; k < RB; ++k) {                                                      \
                const T* pk = p + (i0 + (k < r ? k : r - 1)) * D;                               \
                for (int d = 0; d < D; ++d) {                                                   \
                    T v = 0;                                                                    \
                    for (int f = 0; f < D; ++f) v += pk[f] * R[d * D + f];                      \
                    xs[k][d] = v + t[d]; xi[k][d] = xs[k][d] - c[d];                            \
                }                                                                               \
            }                                                                                   \
            if (D >= 3 && g_dims && g_dims[3 * m] > 0)                                          \
                for (int k = 0; k < r; ++k)                                                     \
                    jj[i0 + k] = GRID(xi[k], a + D * p_off[m], sq + p_off[m], p_len[m], g_par + 5 * m, \
                                      g_dims + 3 * m, g_start + g_cell[m], g_order, g_box + 6 * g_cell[m]); \
            else                                                                                \
                ROWS(xi, r, a + D * p_off[m], sq + p_off[m], p_len[m], jj + i0);                \
            for (int k = 0; k < r; ++k)                                                         \
                for (int d = 0; d < D; ++d) {                                                   \
                    T diff = xs[k][d] - q[jj[i0 + k] * D + d];                                  \
                    e += (double)diff * (double)diff;                                           \
                }                                                                               \
        }                                                                                       \
        double pb[D], qb[D], h[D][D];                                                           \
        for (int d = 0; d < D; ++d) { pb[d] = 0; qb[d] = 0; for (int f = 0; f < D; ++f) h[d][f] = 0; } \
        for (int64_t k = 0; k < np; ++k)                                                        \
            for (int d = 0; d < D; ++d) { pb[d] += p[k * D + d]; qb[d] += q[jj[k] * D + d]; }   \
        for (int d = 0; d < D; ++d) { pb[d] /= (double)np; qb[d] /= (double)np; }               \
        for (int64_t k = 0; k < np; ++k)                                                        \
            for (int d = 0; d < D; ++d) {                                                       \
                double qd = q[jj[k] * D + d] - qb[d];                                           \
                for (int f = 0; f < D; ++f) h[d][f] += qd * (p[k * D + f] - pb[f]);             \
            }                                                                                   \
        err[i] = (T)(e / (double)np);                                                           \
        for (int d = 0; d < D; ++d) {                                                           \
            pbar[i * D + d] = (T)pb[d]; qbar[i * D + d] = (T)qb[d];                             \
            for (int f = 0; f < D; ++f) cov[(i * D + d) * D + f] = (T)h[d][f];                  \
        }                                                                                       \
        if (idx) for (int64_t k = 0; k < np; ++k) idx[orow[i] * i_stride + k] = jj[k];          \
    }                                                                                           \
    free(jj);                                                                                   \
}

#define ALL(T, IT, TN, D, BIG, EPS)                                                             \
NN_ROWS(rows_##TN##_##D, T, IT, D, BIG)                                                         \
GRID_NN(grid_##TN##_##D, rows_##TN##_##D, T, D, EPS)                                            \
KERNEL(nn_##TN##_##D, rows_##TN##_##D, T, D)                                                    \
ICP_STEP(icp_##TN##_##D, rows_##TN##_##D, grid_##TN##_##D, T, D)                                \
void gnn_##TN##_##D(const T* x, int64_t rows, const T* a, const T* sq, int64_t p, const T* g,   \
                    const int64_t* dims, const int64_t* start, const int64_t* order, const T* box, \
                    int64_t* out) {                                                             \
    for (int64_t i = 0; i < rows; ++i) out[i] = grid_##TN##_##D(x + i * D, a, sq, p, g, dims, start, order, box); \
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
#define PL 8
#define POLAR3(NAME, T)                                                                         \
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
        for (int64_t it = 0; it < steps; ++it) {                                                \
            double change = 0;                                                                  \
            for (int l = 0; l < PL; ++l) {                                                      \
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
                change = c > change ? c : change;                                               \
            }                                                                                   \
            if (change < 1e-20) break;                                                          \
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
POLAR3(polar3_f32, float)
POLAR3(polar3_f64, double)
"""

_LOCK = threading.Lock()
_LIB: ctypes.CDLL | None = None
_REASON: str | None = None  # why the kernel is unavailable (None: not tried yet, or available)
_TRIED = False
_POOL: ThreadPoolExecutor | None = None
_POOL_SIZE = 0
_MIN_ROWS_PER_THREAD = 512
#: largest point dimension D the kernel is compiled for (5: x, y, z and the 2-D PCA labels of labels="pca")
MAX_DIM = 5
COMPILE_TIMEOUT_S = 900  # -O3 takes ~10 s on an idle core and over 120 s on a 2-core machine at load 20
FLAGS = (
    "-O3",
    "-march=native",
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
        for d in range(1, MAX_DIM + 1):
            fn = getattr(lib, f"nn_{dt}_{d}")
            fn.restype = None
            fn.argtypes = [ptr, i64, ptr, ptr, i64, ptr]
            fn = getattr(lib, f"icp_{dt}_{d}")
            fn.restype = None
            fn.argtypes = [ptr, i64, ptr, ptr, ptr, i64, ptr, ptr, ptr, i64] + [ptr] * 7 + [i64] + [ptr] * 10
            fn = getattr(lib, f"gnn_{dt}_{d}")
            fn.restype = None
            fn.argtypes = [ptr, i64, ptr, ptr, i64] + [ptr] * 6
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


GRID_MIN_POINTS: int | None = None
"""Targets with at least this many points (and D >= 3) are searched through the uniform grid (:class:`Grid`);
None (the default): the index is off and every target is brute-forced. Opt-in for now: the search is exact
(tested), but inside ICP most queries lie far from the wrong models' surfaces, where the ring search visits up
to 12 rings of cells before its brute-force fallback; measured in docs/benchmarks.md, 0.13x the brute force at
P = 3000 in ICP (while 5-10x faster at 30,000 points for queries near the surface)."""
GRID_POINTS_PER_CELL = 2.0
GRID_MAX_CELLS_PER_POINT = 4


class Grid:
    """Uniform grid over the x, y, z columns of one centred target cloud, for the exact search of the kernel.

    Built from ``qc = -a / 2`` (exactly the centred coordinates the kernel's distance expansion uses). Cells of
    size ``h`` from ``origin``: about :data:`GRID_POINTS_PER_CELL` points per cell of the bounding box, at most
    :data:`GRID_MAX_CELLS_PER_POINT` cells per point; each point goes into the cell of
    ``floor((q - origin) / h)`` (clamped), and each cell keeps the exact bounding box of its points, so the
    search's lower bounds hold whatever the rounding of the cell assignment.

    Attributes:
        params: (5,) ``origin x, y, z, h, max_j ||q_j - center||^2`` (all D columns).
        dims: (3,) int64 cells per axis; start: (ncell + 1,) int64 offsets into ``order``; order: (P,) int64
            point indices sorted by cell (increasing within a cell); box: (ncell + 1, 6) per-cell
            (min xyz, max xyz) (the last row unused).
    """

    def __init__(self, neg2_qt: torch.Tensor) -> None:
        qc = (-0.5 * neg2_qt).T  # exact: a = -2 qc
        xyz = qc[:, :3].double()
        n = xyz.shape[0]
        lo, hi = xyz.min(0).values, xyz.max(0).values
        ext = hi - lo
        longest = float(ext.max())
        if longest <= 0:
            h, dims = 1.0, torch.ones(3, dtype=torch.int64)
        else:
            eff = ext.clamp_min(longest * 1e-3)
            h = float((eff.prod() * GRID_POINTS_PER_CELL / n) ** (1 / 3))
            # Surfaces fill few cells of their box: shrink the cells (a few times, as the cell budget allows)
            # until the occupied cells hold about GRID_POINTS_PER_CELL points each.
            for _ in range(4):
                occupied = torch.unique(torch.floor((xyz - lo) / h).to(torch.int64), dim=0).shape[0]
                fill = n / occupied
                if fill <= 2 * GRID_POINTS_PER_CELL:
                    break
                smaller = h / math.sqrt(fill / GRID_POINTS_PER_CELL)
                if float((torch.floor(ext / smaller) + 1).prod()) > GRID_MAX_CELLS_PER_POINT * n + 8:
                    break
                h = smaller
            while True:
                dims = (torch.floor(ext / h).to(torch.int64) + 1).clamp(1, 1 << 20)
                if int(dims.prod()) <= GRID_MAX_CELLS_PER_POINT * n + 8:
                    break
                h *= 1.25
        cell3 = torch.floor((xyz - lo) / h).to(torch.int64).clamp_min(0).minimum(dims - 1)
        cell = (cell3[:, 0] * dims[1] + cell3[:, 1]) * dims[2] + cell3[:, 2]
        ncell = int(dims.prod())
        self.order = torch.sort(cell, stable=True).indices.contiguous()
        counts = torch.bincount(cell, minlength=ncell)
        self.start = torch.cat([torch.zeros(1, dtype=torch.int64), torch.cumsum(counts, 0)]).contiguous()
        dtype = neg2_qt.dtype
        big = torch.finfo(dtype).max
        pts = qc[:, :3]
        box = torch.empty(ncell + 1, 6, dtype=dtype)
        box[:, :3], box[:, 3:] = big, -big
        idx = cell.unsqueeze(1).expand(-1, 3)
        box[:, :3] = box[:, :3].scatter_reduce(0, idx, pts, "amin")
        box[:, 3:] = box[:, 3:].scatter_reduce(0, idx, pts, "amax")
        self.box = box.contiguous()
        self.dims = dims.contiguous()
        max_sq = float((qc * qc).sum(1).max())
        self.params = torch.tensor([float(lo[0]), float(lo[1]), float(lo[2]), h, max_sq], dtype=dtype)

    @property
    def cells(self) -> int:
        return int(self.dims.prod())


class PackedTargets:
    """All prepared targets in one buffer for :func:`icp_step`, each padded to whole lanes of the kernel.

    Attributes:
        centers: (M, D) per-target centres (queries are centred with them).
        a: concatenated (D, P'_m) blocks of ``-2 (q - center)^T``; sq: concatenated ``||q - center||^2``;
            P'_m = P_m rounded up to a multiple of LANES, the padding has a = 0 and a huge sq (never chosen).
        p_off, p_len: (M,) int64 offsets and padded sizes P'_m.
        g_*: the concatenated :class:`Grid` of the targets with at least ``grid_min_points`` points (D >= 3;
            ``g_dims`` is 0 for the others, which the brute force searches).
    """

    LANES = 16  # W of the C source

    def __init__(self, prepared, grid_min_points: int | None = None) -> None:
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
        min_points = GRID_MIN_POINTS if grid_min_points is None else int(grid_min_points)
        dim = self.centers.shape[1]
        use = min_points is not None and dim >= 3
        grids = [Grid(t.neg2_qt) if use and t.size >= min_points else None for t in prepared]
        self.grids = grids
        self.has_grid = any(g is not None for g in grids)
        if not self.has_grid:
            return
        par, dims, cell_off, starts, orders, boxes = [], [], [], [], [], []
        n_cells, n_pts = 0, 0
        for g in grids:
            if g is None:
                par.append(torch.zeros(5, dtype=dtype))
                dims.append(torch.zeros(3, dtype=torch.int64))
                cell_off.append(n_cells)
                continue
            par.append(g.params)
            dims.append(g.dims)
            cell_off.append(n_cells)
            starts.append(g.start + n_pts)
            orders.append(g.order)
            boxes.append(g.box)
            n_cells += g.cells + 1
            n_pts += g.order.numel()
        self.g_par = torch.stack(par).contiguous()
        self.g_dims = torch.stack(dims).contiguous()
        self.g_cell = torch.tensor(cell_off, dtype=torch.int64)
        self.g_start = torch.cat(starts).contiguous()
        self.g_order = torch.cat(orders).contiguous()
        self.g_box = torch.cat(boxes).contiguous()

    def grid_pointers(self) -> list[int | None]:
        """The six grid arguments of the C ``icp_*`` step (NULL when no target has a grid)."""
        if not self.has_grid:
            return [None] * 6
        return [t.data_ptr() for t in (self.g_par, self.g_dims, self.g_cell, self.g_start, self.g_order, self.g_box)]


def nearest_indices_grid(
    queries: torch.Tensor, neg2_qt: torch.Tensor, sq_norm: torch.Tensor, grid: Grid | None = None
) -> torch.Tensor:
    """(Q,) int64 nearest indices of (Q, D >= 3) centred ``queries`` through a :class:`Grid` (the kernel's
    indexed search, exposed for tests: the same answer as :func:`nearest_indices_fused`)."""
    x = queries.contiguous()
    rows, dim = x.shape
    grid = Grid(neg2_qt) if grid is None else grid
    a = neg2_qt.contiguous()
    sq = sq_norm.reshape(-1).contiguous()
    out = torch.empty(rows, dtype=torch.int64)
    fn = getattr(_LIB, f"gnn_{'f32' if x.dtype == torch.float32 else 'f64'}_{dim}")
    fn(
        x.data_ptr(),
        rows,
        a.data_ptr(),
        sq.data_ptr(),
        a.shape[1],
        grid.params.data_ptr(),
        grid.dims.data_ptr(),
        grid.start.data_ptr(),
        grid.order.data_ptr(),
        grid.box.data_ptr(),
        out.data_ptr(),
    )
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
    s_stride, t_stride = source[0].numel(), target[0].numel()
    grid = packed.grid_pointers()

    def call(i0, i1):
        fn(
            source.data_ptr(),
            s_stride,
            _ptr(sb, i0),
            _ptr(n, i0),
            _ptr(tm, i0),
            i1 - i0,
            _ptr(rot, i0),
            _ptr(trans, i0),
            target.data_ptr(),
            t_stride,
            packed.centers.data_ptr(),
            packed.a.data_ptr(),
            packed.sq.data_ptr(),
            packed.p_off.data_ptr(),
            packed.p_len.data_ptr(),
            _ptr(idx_out),
            _ptr(orow, i0),
            0 if idx_out is None else idx_out.shape[1],
            _ptr(err, i0),
            _ptr(p_bar, i0),
            _ptr(q_bar, i0),
            _ptr(cov, i0),
            *grid,
        )

    threads = max(1, min(torch.get_num_threads(), n_pairs // 64))
    _split_calls(call, n_pairs, threads)
    return err, p_bar, q_bar, cov


def polar3(m: torch.Tensor, steps: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Scaled Newton orthogonal polar factor of (A, 3, 3) CPU ``m`` in double: ``(R (A, 3, 3), ok (A,) bool)``."""
    m = m.contiguous()
    n = m.shape[0]
    r = torch.empty_like(m)
    ok = torch.empty(n, dtype=torch.uint8)
    if n:
        fn = getattr(_LIB, f"polar3_{'f32' if m.dtype == torch.float32 else 'f64'}")
        fn(m.data_ptr(), n, torch.finfo(m.dtype).eps, steps, r.data_ptr(), ok.data_ptr())
    return r, ok.bool()
