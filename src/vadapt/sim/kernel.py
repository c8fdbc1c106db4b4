"""Compiled fixed-step RK4 over a batch of closed loops (batch axis first).

One scenario per ``prange`` iteration; each scenario has its own parameter segments (failures),
command schedule and gains. The closed-loop right-hand side calls the single adaptive law
:func:`vadapt.control.law.law_rhs`. Parameters and commands are held constant over each step
(commands at their mid-step value), so events and switches on the step grid are exact.
"""

from __future__ import annotations

import numba as nb
import numpy as np

from vadapt.control.law import law_rhs

# Columns of the per-scenario metrics array.
ERR_SQ_SUM, ERR_MAX, ERR_FINAL, ERR_COUNT = 0, 1, 2, 3


@nb.njit(cache=True)
def closed_loop_rhs(
    y, dy, r, n, m, l,
    A, Bp, lam, f, d, E,
    Am, Bm, Bs, BsTP, Gu, Gw, Gl, Kxn, Krn, umin, umax, sat_kind, adaptive, tsh, adapt_lambda,
    work, u_c, u,
):  # fmt: skip
    """``dy = F(y, r)`` for the closed loop; also leaves ``u_c`` and ``u`` at ``y``."""
    p = n + l + 1
    o_th = 3 * n
    o_lh = 3 * n + m * p
    x = y[:n]
    law_rhs(
        x, r, y[n : 2 * n], y[2 * n : 3 * n], y[o_th:o_lh].reshape(m, p), y[o_lh:],
        Am, Bm, Bs, BsTP, Gu, Gw, Gl, Kxn, Krn, umin, umax, sat_kind, adaptive, tsh, adapt_lambda,
        work, u_c, u, dy[n : 2 * n], dy[2 * n : 3 * n], dy[o_th:o_lh].reshape(m, p), dy[o_lh:],
    )  # fmt: skip
    for k in range(n):
        acc = d[k]
        for j in range(n):
            acc += A[k, j] * x[j]
        for i in range(m):
            acc += Bp[k, i] * (lam[i] * u[i] + f[i])
        for j in range(l):
            acc += E[k, j] * r[j]
        dy[k] = acc


@nb.njit(parallel=True, cache=True)
def rk4_batch(
    y0, dt, nsteps, save_every, n, m, l,
    seg_t, seg_A, seg_lam, seg_f, seg_d, Bp, E,
    Am, Bm, Bs, BsTP, Gu, Gw, Gl, Kxn, Krn, umin, umax, sat_kind, adaptive, tsh, adapt_lambda,
    cmd_t, cmd_v, t_metric, div_bound,
    Y, U, UC, metrics, sat_steps, t_div,
):  # fmt: skip
    """Integrate every scenario of the batch; write saved samples, metrics and divergence times.

    Shapes: ``y0 (B, N)``; ``seg_* (B, S, ...)`` with ``seg_t`` padded by ``inf``; ``cmd_t (B, K)``
    padded by ``inf``, ``cmd_v (B, K, l)``; outputs ``Y (B, T, N)``, ``U``/``UC (B, T, m)`` (T may be
    0 to keep metrics only), ``metrics (B, 4)``, ``sat_steps (B, m)``, ``t_div (B,)`` (NaN if none).
    """
    nb_batch, N = y0.shape
    nseg = seg_t.shape[1]
    ncmd = cmd_t.shape[1]
    T = Y.shape[1]
    p = n + l + 1
    for b in nb.prange(nb_batch):
        y = y0[b].copy()
        k1 = np.empty(N)
        k2 = np.empty(N)
        k3 = np.empty(N)
        k4 = np.empty(N)
        yt = np.empty(N)
        work = np.empty(2 * p + 3 * m + n)
        u_c = np.empty(m)
        u = np.empty(m)
        r = np.zeros(l)
        seg = 0
        ck = -1
        isave = 0
        err_sq = 0.0
        err_max = 0.0
        count = 0.0
        diverged = False
        for k in range(nsteps + 1):
            t = k * dt
            while seg + 1 < nseg and seg_t[b, seg + 1] <= t + 1e-9 * dt:
                seg += 1
            tm = t + 0.5 * dt if k < nsteps else t
            while ck + 1 < ncmd and cmd_t[b, ck + 1] <= tm:
                ck += 1
            for j in range(l):
                r[j] = cmd_v[b, ck, j] if ck >= 0 else 0.0
            A = seg_A[b, seg]
            lam = seg_lam[b, seg]
            f = seg_f[b, seg]
            d = seg_d[b, seg]
            closed_loop_rhs(
                y, k1, r, n, m, l, A, Bp[b], lam, f, d, E[b],
                Am[b], Bm[b], Bs[b], BsTP[b], Gu[b], Gw[b], Gl[b], Kxn[b], Krn[b], umin[b],
                umax[b], sat_kind[b], adaptive[b], tsh[b], adapt_lambda[b], work, u_c, u,
            )  # fmt: skip
            if k % save_every == 0 and isave < T:
                for j in range(N):
                    Y[b, isave, j] = y[j]
                for i in range(m):
                    U[b, isave, i] = u[i]
                    UC[b, isave, i] = u_c[i]
                isave += 1
            if t >= t_metric[b] - 1e-9 * dt:
                e2 = 0.0
                for j in range(n):
                    e2 += (y[j] - y[n + j]) ** 2
                err_sq += e2
                count += 1.0
                e_norm = np.sqrt(e2)
                if e_norm > err_max:
                    err_max = e_norm
                metrics[b, ERR_FINAL] = e_norm
                for i in range(m):
                    if u[i] != u_c[i]:
                        sat_steps[b, i] += 1
            if k == nsteps:
                break
            for j in range(N):
                yt[j] = y[j] + 0.5 * dt * k1[j]
            closed_loop_rhs(
                yt, k2, r, n, m, l, A, Bp[b], lam, f, d, E[b],
                Am[b], Bm[b], Bs[b], BsTP[b], Gu[b], Gw[b], Gl[b], Kxn[b], Krn[b], umin[b],
                umax[b], sat_kind[b], adaptive[b], tsh[b], adapt_lambda[b], work, u_c, u,
            )  # fmt: skip
            for j in range(N):
                yt[j] = y[j] + 0.5 * dt * k2[j]
            closed_loop_rhs(
                yt, k3, r, n, m, l, A, Bp[b], lam, f, d, E[b],
                Am[b], Bm[b], Bs[b], BsTP[b], Gu[b], Gw[b], Gl[b], Kxn[b], Krn[b], umin[b],
                umax[b], sat_kind[b], adaptive[b], tsh[b], adapt_lambda[b], work, u_c, u,
            )  # fmt: skip
            for j in range(N):
                yt[j] = y[j] + dt * k3[j]
            closed_loop_rhs(
                yt, k4, r, n, m, l, A, Bp[b], lam, f, d, E[b],
                Am[b], Bm[b], Bs[b], BsTP[b], Gu[b], Gw[b], Gl[b], Kxn[b], Krn[b], umin[b],
                umax[b], sat_kind[b], adaptive[b], tsh[b], adapt_lambda[b], work, u_c, u,
            )  # fmt: skip
            x_norm2 = 0.0
            finite = True
            for j in range(N):
                y[j] += dt / 6.0 * (k1[j] + 2.0 * k2[j] + 2.0 * k3[j] + k4[j])
                if not np.isfinite(y[j]):
                    finite = False
            for j in range(n):
                x_norm2 += y[j] * y[j]
            if not finite or x_norm2 > div_bound * div_bound:
                diverged = True
                t_div[b] = t + dt
                break
        metrics[b, ERR_SQ_SUM] = err_sq
        metrics[b, ERR_MAX] = err_max
        metrics[b, ERR_COUNT] = count
        if diverged:
            metrics[b, ERR_FINAL] = np.nan
        for s in range(isave, T):
            for j in range(N):
                Y[b, s, j] = np.nan
            for i in range(m):
                U[b, s, i] = np.nan
                UC[b, s, i] = np.nan
