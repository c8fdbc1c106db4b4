"""Compiled fixed-step RK4 over a batch of closed loops.

The batch is cut into chunks of ``lanes`` scenarios that share one adaptive law (gains, reference
model, input matrix); each ``prange`` iteration integrates one chunk. Inside a chunk the
scenario ("lane") axis is innermost in every working array, so the loops of the law and the
plant vectorise across scenarios (SIMD lanes = scenarios). Each lane has its own parameter
segments (failures), command schedule and divergence state. The right-hand side calls the one
adaptive law :func:`vadapt.control.law.law_rhs`. Parameters and commands are held constant
over each step (commands at their mid-step value), so switches on the step grid are exact.
"""

from __future__ import annotations

import numba as nb
import numpy as np

from vadapt.control.law import _matvec_add, law_rhs
from vadapt.control.saturation import actuator_rate, saturate

# Columns of the per-scenario metrics array.
ERR_SQ_SUM, ERR_MAX, ERR_FINAL, ERR_COUNT = 0, 1, 2, 3


@nb.njit(cache=True)
def closed_loop_rhs(
    y, dy, r, n, m, l,
    A, Bp, lam, f, d, E,
    Am, Bm, Bs, BsTP, Gu, Gw, Gl, Kxn, Krn, umin, umax, sat_kind, adaptive, tsh, adapt_lambda,
    rate_max, rate_bw, work, u_c, u, u_sat, pu,
):  # fmt: skip
    """``dy = F(y, r)`` for L lanes (``y`` is (N, L)); also leaves ``u_c``, ``u`` (m, L) and, with
    rate-limited actuators, the magnitude-limited command ``u_sat = sat(u_c)`` they follow.

    Plant (5.1): ``x_dot = A x + B (Lambda u + f) + E r + d`` with per-lane ``A`` (n, n, L),
    ``lam``, ``f`` (m, L), ``d`` (n, L) and shared ``Bp``, ``E``. With rate-limited actuators
    (``rate_max`` of length m, else empty) ``u`` is the actuator state ``delta`` of
    :func:`vadapt.control.saturation.saturation`.
    """
    L = y.shape[1]
    p = n + l + 1
    o_th = 3 * n
    o_lh = 3 * n + m * p
    o_act = o_lh + m
    x = y[:n]
    has_act = rate_max.shape[0] > 0
    law_rhs(
        x, r, y[n : 2 * n], y[2 * n : 3 * n], y[o_th:o_lh].reshape(m, p, L), y[o_lh:o_act],
        Am, Bm, Bs, BsTP, Gu, Gw, Gl, Kxn, Krn, umin, umax, sat_kind, adaptive, tsh, adapt_lambda,
        y[o_act:] if has_act else u, has_act, work, u_c, u, dy[n : 2 * n], dy[2 * n : 3 * n],
        dy[o_th:o_lh].reshape(m, p, L), dy[o_lh:o_act],
    )  # fmt: skip
    if has_act:
        saturate(sat_kind, u_c, umin, umax, u_sat)
        actuator_rate(u_sat, y[o_act:], rate_max, rate_bw, dy[o_act:])
    for i in range(m):
        for b in range(L):
            pu[i, b] = lam[i, b] * u[i, b] + f[i, b]
    for k in range(n):
        for b in range(L):
            dy[k, b] = d[k, b]
        for j in range(n):
            for b in range(L):
                dy[k, b] += A[k, j, b] * x[j, b]
    _matvec_add(dy[:n], Bp, pu, 1.0)
    _matvec_add(dy[:n], E, r, 1.0)


@nb.njit(cache=True)
def _load_segment(b, lane, s, seg_A, seg_lam, seg_f, seg_d, A, lam, f, d):
    n = A.shape[0]
    for i in range(n):
        d[i, lane] = seg_d[b, s, i]
        for j in range(n):
            A[i, j, lane] = seg_A[b, s, i, j]
    for i in range(lam.shape[0]):
        lam[i, lane] = seg_lam[b, s, i]
        f[i, lane] = seg_f[b, s, i]


@nb.njit(parallel=True, cache=True)
def rk4_batch(
    y0, dt, nsteps, save_every, n, m, l, lanes,
    seg_t, seg_A, seg_lam, seg_f, seg_d, Bp, E,
    Am, Bm, Bs, BsTP, Gu, Gw, Gl, Kxn, Krn, umin, umax, sat_kind, adaptive, tsh, adapt_lambda,
    rate_max, rate_bw, cmd_t, cmd_v, t_metric, div_bound,
    Y, U, UC, metrics, sat_steps, t_div,
):  # fmt: skip
    """Integrate every scenario of a batch sharing one law; write samples, metrics, divergence.

    Shapes: ``y0 (B, N)``; ``seg_* (B, S, ...)`` with ``seg_t`` padded by ``inf``; ``cmd_t (B, K)``
    padded by ``inf``, ``cmd_v (B, K, l)``; outputs ``Y (B, T, N)``, ``U``/``UC (B, T, m)`` (T may
    be 0 to keep metrics only), ``metrics (B, 4)``, ``sat_steps (B, m)``, ``t_div (B,)`` (NaN if
    none). A diverged lane stops being recorded (its later samples are NaN).
    """
    nb_batch, N = y0.shape
    nseg = seg_t.shape[1]
    ncmd = cmd_t.shape[1]
    T = Y.shape[1]
    p = n + l + 1
    nchunks = (nb_batch + lanes - 1) // lanes
    for c in nb.prange(nchunks):
        b0 = c * lanes
        L = min(lanes, nb_batch - b0)
        y = np.empty((N, L))
        for lane in range(L):
            for j in range(N):
                y[j, lane] = y0[b0 + lane, j]
        yt = np.empty((N, L))
        kk = np.empty((N, L))
        acc = np.empty((N, L))
        A = np.empty((n, n, L))
        lam = np.empty((m, L))
        f = np.empty((m, L))
        d = np.empty((n, L))
        r = np.zeros((l, L))
        work = np.empty((2 * p + 3 * m + n, L))
        u_c = np.empty((m, L))
        u = np.empty((m, L))
        pu = np.empty((m, L))
        u_sat = np.empty((m, L))
        clipped = u_sat if rate_max.shape[0] > 0 else u  # magnitude saturation of the command
        seg = np.zeros(L, dtype=np.int64)
        ck = np.full(L, -1, dtype=np.int64)
        alive = np.ones(L, dtype=np.bool_)
        err_sq = np.zeros(L)
        err_max = np.zeros(L)
        count = np.zeros(L)
        tot = np.empty(L)
        xn2 = np.empty(L)
        for lane in range(L):
            _load_segment(b0 + lane, lane, 0, seg_A, seg_lam, seg_f, seg_d, A, lam, f, d)
        isave = 0
        for k in range(nsteps + 1):
            t = k * dt
            tm = t + 0.5 * dt if k < nsteps else t
            for lane in range(L):
                b = b0 + lane
                s = seg[lane]
                while s + 1 < nseg and seg_t[b, s + 1] <= t + 1e-9 * dt:
                    s += 1
                if s != seg[lane]:
                    seg[lane] = s
                    _load_segment(b, lane, s, seg_A, seg_lam, seg_f, seg_d, A, lam, f, d)
                q = ck[lane]
                while q + 1 < ncmd and cmd_t[b, q + 1] <= tm:
                    q += 1
                ck[lane] = q
                for j in range(l):
                    r[j, lane] = cmd_v[b, q, j] if q >= 0 else 0.0
            closed_loop_rhs(
                y, kk, r, n, m, l, A, Bp, lam, f, d, E, Am, Bm, Bs, BsTP, Gu, Gw, Gl, Kxn, Krn,
                umin, umax, sat_kind, adaptive, tsh, adapt_lambda, rate_max, rate_bw, work, u_c, u, u_sat, pu,
            )  # fmt: skip
            if k % save_every == 0 and isave < T:
                for lane in range(L):
                    b = b0 + lane
                    ok = alive[lane]
                    for j in range(N):
                        Y[b, isave, j] = y[j, lane] if ok else np.nan
                    for i in range(m):
                        U[b, isave, i] = u[i, lane] if ok else np.nan
                        UC[b, isave, i] = u_c[i, lane] if ok else np.nan
                isave += 1
            for lane in range(L):
                b = b0 + lane
                if alive[lane] and t >= t_metric[b] - 1e-9 * dt:
                    e2 = 0.0
                    for j in range(n):
                        e2 += (y[j, lane] - y[n + j, lane]) ** 2
                    err_sq[lane] += e2
                    count[lane] += 1.0
                    e_norm = np.sqrt(e2)
                    err_max[lane] = max(err_max[lane], e_norm)
                    metrics[b, ERR_FINAL] = e_norm
                    for i in range(m):
                        if clipped[i, lane] != u_c[i, lane]:
                            sat_steps[b, i] += 1
            if k == nsteps:
                break
            h2 = 0.5 * dt
            for j in range(N):
                for lane in range(L):
                    acc[j, lane] = y[j, lane] + dt / 6.0 * kk[j, lane]
                    yt[j, lane] = y[j, lane] + h2 * kk[j, lane]
            for stage in range(3):
                closed_loop_rhs(
                    yt, kk, r, n, m, l, A, Bp, lam, f, d, E, Am, Bm, Bs, BsTP, Gu, Gw, Gl, Kxn,
                    Krn, umin, umax, sat_kind, adaptive, tsh, adapt_lambda, rate_max, rate_bw, work,
                    u_c, u, u_sat, pu,
                )  # fmt: skip
                if stage < 2:
                    wy = h2 if stage == 0 else dt
                    for j in range(N):
                        for lane in range(L):
                            acc[j, lane] += dt / 3.0 * kk[j, lane]
                            yt[j, lane] = y[j, lane] + wy * kk[j, lane]
                else:
                    for j in range(N):
                        for lane in range(L):
                            y[j, lane] = acc[j, lane] + dt / 6.0 * kk[j, lane]
            # divergence: a non-finite entry makes the lane's sum of |y| non-finite
            for lane in range(L):
                tot[lane] = 0.0
                xn2[lane] = 0.0
            for j in range(N):
                for lane in range(L):
                    tot[lane] += abs(y[j, lane])
            for j in range(n):
                for lane in range(L):
                    xn2[lane] += y[j, lane] * y[j, lane]
            for lane in range(L):
                if alive[lane] and (not np.isfinite(tot[lane]) or xn2[lane] > div_bound * div_bound):
                    alive[lane] = False
                    t_div[b0 + lane] = t + dt
                    for j in range(N):
                        y[j, lane] = 0.0
        for lane in range(L):
            b = b0 + lane
            metrics[b, ERR_SQ_SUM] = err_sq[lane]
            metrics[b, ERR_MAX] = err_max[lane]
            metrics[b, ERR_COUNT] = count[lane]
            if not alive[lane]:
                metrics[b, ERR_FINAL] = np.nan
