"""What a user would write instead of vadapt: the whole closed loop by hand, two ways.

These are the benchmark's baselines, not part of the simulator: each writes the plant (5.1) and
the adaptive law of :mod:`vadapt.control.law` (command (5.4), rectangular saturation, the hedge
(4.18), ``Theta_dot = -Gamma_u s omega^T Gamma_omega`` (5.11)-(5.13), ``lambda_hat_dot`` (5.14))
again, from the law's design matrices, the way users of those tools write it:

- :func:`numpy_rhs`: a right-hand side in NumPy for ``control.nlsys`` /
  ``input_output_response`` (vectorised NumPy, one call per solver stage);
- :func:`plain_rk4`: an expert's numba RK4 of the whole loop, one scenario per call: the
  derivative inlined into the step, explicit loops over small matrices, preallocated work arrays
  (nothing allocated per step), ``fastmath=True`` (without it the dot products are chains of
  dependent additions), the loop sizes and the design's matrices compile-time constants (as a
  script with its design in module globals gets: numba freezes them; measured on the chapter-5
  loop, 2x faster than the same code with run-time sizes, 3x faster than with run-time sizes and
  matrices, 4x faster than the first version of this baseline), what is constant over a step
  or a failure segment (``B Lambda``, ``B f + d + E r``, ``B_m r``) computed once for it, inputs
  held over each step at their mid-step value, as vadapt's kernel holds them.

``tests/test_benchmark.py`` checks both against the one law: the right-hand side against
:func:`vadapt.benchmark.closed_loop_rhs` at random states, the RK4 trajectory against vadapt's.
"""

from __future__ import annotations

from dataclasses import dataclass

import numba as nb
import numpy as np

from vadapt.errors import ModelError
from vadapt.sim.closed_loop import ClosedLoop


@dataclass(frozen=True)
class LoopMatrices:
    """The design matrices a user takes from their design (Lyapunov ``P`` folded into ``B_s^T P``)."""

    K_x: np.ndarray
    K_r: np.ndarray
    A_m: np.ndarray
    B_m: np.ndarray
    B_s: np.ndarray
    BsTP: np.ndarray
    Gamma_u: np.ndarray
    Gamma_omega: np.ndarray
    Gamma_lambda: np.ndarray
    u_min: np.ndarray
    u_max: np.ndarray
    E: np.ndarray


def matrices(loop: ClosedLoop) -> LoopMatrices:
    """The matrices of ``loop``; only the chapter-5 kind of law (rectangular limits, TSH,
    adaptive ``lambda_hat``, no rate limits) is written out here."""
    law, g, sat = loop.law, loop.law.gains, loop.law.saturation
    if not (g.adaptive and g.tsh and g.adapt_lambda and sat.kind == "rectangular" and not sat.rate_limited):
        raise ModelError("the hand-written baselines cover the chapter-5 law only (TSH, lambda_hat, rectangular)")

    def c(a) -> np.ndarray:
        return np.ascontiguousarray(a, dtype=float)

    return LoopMatrices(c(law.nominal.K_x), c(law.nominal.K_r), c(law.reference.A_m), c(law.reference.B_m),
                        c(g.B_s), c(law.BsTP), c(g.Gamma_u), c(g.Gamma_omega), c(g.Gamma_lambda),
                        c(sat.u_min), c(sat.u_max), c(loop.plant.E))  # fmt: skip


def numpy_rhs(mt: LoopMatrices, n: int, m: int):
    """``f(t, z, plant, r)`` of the closed-loop state ``z = [x, x_m, e_Delta, vec(Theta), lambda_hat]``
    in NumPy for the plant ``(A, B, Lambda, f, d)`` and command ``r``, as a python-control user writes it."""
    p = mt.Gamma_omega.shape[0]

    def rhs(t, z, plant, r):
        A, B, Lam, f, d = plant
        x, xm, ed = z[:n], z[n : 2 * n], z[2 * n : 3 * n]
        Theta = z[3 * n : 3 * n + m * p].reshape(m, p)
        lh = z[3 * n + m * p :]
        omega = np.concatenate([x, r, [1.0]])
        uc = mt.K_x @ x + mt.K_r @ r + Theta @ omega
        u = np.clip(uc, mt.u_min, mt.u_max)
        du = u - uc
        s = mt.BsTP @ (x - xm - ed)
        dx = A @ x + B @ (Lam * u + f) + mt.E @ r + d
        dxm = mt.A_m @ xm + mt.B_m @ r
        ded = mt.A_m @ ed + mt.B_s @ (lh * du)
        dTheta = -np.outer(mt.Gamma_u @ s, mt.Gamma_omega.T @ omega)
        dlh = mt.Gamma_lambda @ (du * s)
        return np.concatenate([dx, dxm, ded, dTheta.ravel(), dlh])

    return rhs


def _compile(mt: LoopMatrices, n: int, m: int, l: int):
    """The expert's RK4 for one design: sizes and design matrices are compile-time constants.

    A numba user simulating one design writes its gains as module globals (or, as here, closure
    variables), which numba freezes into the compiled code: loop trip counts are known, zero
    entries fold away. The plant matrices of each segment (a failure changes them) and the
    command stay run-time inputs. The derivative is inlined into the step; every array is
    preallocated; ``fastmath`` lets LLVM reassociate and contract the dot products.
    """
    p = n + l + 1
    N = 3 * n + m * p + m
    o_th, o_lh = 3 * n, 3 * n + m * p
    K_w = np.concatenate((mt.K_x, mt.K_r, np.zeros((m, 1))), axis=1)  # u_nom = [K_x K_r 0] omega
    A_m, B_m, B_s, BsTP, Gu, Gl = mt.A_m, mt.B_m, mt.B_s, mt.BsTP, mt.Gamma_u, mt.Gamma_lambda
    GwT = np.ascontiguousarray(mt.Gamma_omega.T)
    umin, umax, E = mt.u_min, mt.u_max, mt.E

    @nb.njit(fastmath=True, error_model="numpy", inline="always")
    def deriv(z, A, BL, c, omega, du, s, gu, gw, tmp, dz):  # pragma: no cover - compiled
        """dz at z; c = [B f + d + E r, B_m r] of the step, BL = B diag(Lambda) of the segment."""
        for j in range(n):
            omega[j] = z[j]
            tmp[j] = z[j] - z[n + j] - z[2 * n + j]
            dz[j] = c[j]
            dz[n + j] = c[n + j]
            dz[2 * n + j] = 0.0
        for i in range(m):
            acc = 0.0
            row = o_th + i * p
            for j in range(p):
                acc += (K_w[i, j] + z[row + j]) * omega[j]
            u = min(max(acc, umin[i]), umax[i])
            d = u - acc
            du[i] = d
            ld = z[o_lh + i] * d
            for j in range(n):
                dz[j] += BL[j, i] * u
                dz[2 * n + j] += B_s[j, i] * ld
            acc = 0.0
            for j in range(n):
                acc += BsTP[i, j] * tmp[j]
            s[i] = acc
        for k in range(n):
            xk, xmk, edk = z[k], z[n + k], z[2 * n + k]
            for j in range(n):
                dz[j] += A[j, k] * xk
                dz[n + j] += A_m[j, k] * xmk
                dz[2 * n + j] += A_m[j, k] * edk
        for i in range(m):
            acc = 0.0
            for k in range(m):
                acc += Gu[i, k] * s[k]
            gu[i] = acc
        for j in range(p):
            acc = 0.0
            for k in range(p):
                acc += GwT[j, k] * omega[k]
            gw[j] = acc
        for i in range(m):
            row = o_th + i * p
            g = -gu[i]
            for j in range(p):
                dz[row + j] = g * gw[j]
        for i in range(m):
            acc = 0.0
            for k in range(m):
                acc += Gl[i, k] * (du[k] * s[k])
            dz[o_lh + i] = acc

    @nb.njit(fastmath=True, error_model="numpy")
    def rk4(z0, dt, nsteps, save_every, t_fail, A0, A1, BL0, BL1, c0, c1, cmd_t, cmd_v, Z):  # pragma: no cover
        z = z0.copy()
        k1, k2, k3, k4, zs = np.empty(N), np.empty(N), np.empty(N), np.empty(N), np.empty(N)
        omega, gw = np.empty(p), np.empty(p)
        du, s, gu, tmp, c = np.empty(m), np.empty(m), np.empty(m), np.empty(n), np.empty(2 * n)
        no_r = np.zeros(l)
        isave = 0
        for k in range(nsteps + 1):
            if k % save_every == 0:
                Z[isave] = z
                isave += 1
            if k == nsteps:
                break
            tm = (k + 0.5) * dt  # inputs held over the step at their mid-step value
            failed = k * dt >= t_fail - 1e-9 * dt
            A = A1 if failed else A0
            BL = BL1 if failed else BL0
            ic = np.searchsorted(cmd_t, tm, side="right") - 1
            r = cmd_v[ic] if ic >= 0 else no_r
            for j in range(l):
                omega[n + j] = r[j]
            omega[p - 1] = 1.0
            for j in range(n):
                a1 = c1[j] if failed else c0[j]
                a2 = 0.0
                for q in range(l):
                    a1 += E[j, q] * r[q]
                    a2 += B_m[j, q] * r[q]
                c[j] = a1
                c[n + j] = a2
            deriv(z, A, BL, c, omega, du, s, gu, gw, tmp, k1)
            for j in range(N):
                zs[j] = z[j] + 0.5 * dt * k1[j]
            deriv(zs, A, BL, c, omega, du, s, gu, gw, tmp, k2)
            for j in range(N):
                zs[j] = z[j] + 0.5 * dt * k2[j]
            deriv(zs, A, BL, c, omega, du, s, gu, gw, tmp, k3)
            for j in range(N):
                zs[j] = z[j] + dt * k3[j]
            deriv(zs, A, BL, c, omega, du, s, gu, gw, tmp, k4)
            for j in range(N):
                z[j] += dt / 6.0 * (k1[j] + 2.0 * k2[j] + 2.0 * k3[j] + k4[j])

    return rk4


_COMPILED: dict[bytes, object] = {}  # the expert compiles once per design


def plain_rk4(loop: ClosedLoop, failure, command, *, t_final: float, dt: float, save_every: int) -> np.ndarray:
    """One scenario (a :class:`~vadapt.plants.failures.ParameterChange` and a
    :class:`~vadapt.control.commands.Schedule`) by the expert's RK4 (:func:`_compile`): samples ``(T, N)``."""
    mt = matrices(loop)
    lay = loop.layout
    key = b"|".join(np.asarray(a).tobytes() for a in vars(mt).values()) + repr((lay.n, lay.m, lay.l)).encode()
    if key not in _COMPILED:
        _COMPILED.clear()
        _COMPILED[key] = _compile(mt, lay.n, lay.m, lay.l)
    rk4 = _COMPILED[key]
    before, after = loop.plant, failure.apply(loop.plant)
    if not np.array_equal(before.B, after.B):
        raise ModelError("the plain RK4 baseline takes failures of A, Lambda, f and d only")
    nsteps = round(t_final / dt)
    Z = np.empty((nsteps // save_every + 1, lay.size))
    rk4(loop.initial_state(), dt, nsteps, save_every, failure.time, before.A, after.A,
        np.ascontiguousarray(before.B * before.Lambda), np.ascontiguousarray(after.B * after.Lambda),
        before.B @ before.f + before.d, after.B @ after.f + after.d, command.times,
        np.ascontiguousarray(command.values), Z)  # fmt: skip
    return Z
