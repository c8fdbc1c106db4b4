"""The direct adaptive law, written once (DESIGN.md; thesis (2.4)-(2.6), (4.15)-(4.19), (5.4)-(5.14)).

::

    omega = [x; r; 1],  u_c = K_nom_x x + K_nom_r r + Theta omega        (2.4), (5.4)
    u = sat(u_c),  Delta_u = u - u_c             (actual minus commanded, ERRATA 3)
    e_Delta_dot = A_m e_Delta + B_s diag(lambda_hat) Delta_u            (TSH, (4.18))
    e_u = (x - x_m) - e_Delta,   s = B_s^T P e_u,   A_m^T P + P A_m = -Q  (ERRATA 4)
    Theta_dot = -Gamma_u s omega^T Gamma_omega                          (2.6), (5.11)-(5.13)
                (a column of a regressor entry that does not adapt has no update)
    lambda_hat_dot = Gamma_lambda diag(Delta_u) s                       (5.14)

with the robustness modifications of :class:`~vadapt.models.gains.Modification` as switches of the
same equations (sigma, e, projection, dead zone; docs/modifications.md).

:class:`LawSource` writes these equations once, as source specialised to the law's dimensions
and sparsity; the batched simulator (:mod:`vadapt.sim.kernel`) and :meth:`AdaptiveLaw.evaluate`
(plants stepped from Python) are compiled from it. The controller state is
``[x_m, e_Delta, vec(Theta), lambda_hat]``.
"""

from __future__ import annotations

from dataclasses import dataclass, fields, is_dataclass
from functools import cached_property

import numpy as np
from numpy.typing import ArrayLike

from vadapt.codegen import Packed, compile_source, count, dot, fingerprint, plus
from vadapt.control.saturation import Saturation, clip, ellipse_scale
from vadapt.errors import ModelError
from vadapt.models.gains import AdaptiveGains, NominalGains
from vadapt.models.layout import StateLayout
from vadapt.models.plant import ReferenceModel
from vadapt.models.validation import Array, as_vector, check_spd


class LawSource:
    """The adaptive law as straight-line source for one lane: the one implementation of the law.

    The equations of the module docstring are emitted with every matrix entry that is
    structurally zero left out; matrices are read from the packed parameter vector at run time
    (:class:`~vadapt.codegen.Packed`), so one compiled kernel serves every gain value with the
    same pattern. The generated simulator step (:mod:`vadapt.sim.kernel`) and
    :meth:`AdaptiveLaw.evaluate` are both built from :meth:`step_terms` and :meth:`stage`.

    Names in the emitted code: ``u{s}_{i}``, ``uc{s}_{i}`` (input, command), ``v{s}_{i}``,
    ``w{s}_{j}`` (the factors of ``Theta_dot = -v w^T``), ``dxm{s}_{j}``, ``ded{s}_{j}``,
    ``dlh{s}_{i}`` for stage ``s``. The caller names the commands ``r_{j}``.

    A modification (:class:`~vadapt.models.gains.Modification`) that keeps ``Theta_dot`` rank one
    (the dead zone scales ``v``) keeps this form; the others (:attr:`explicit`) make
    ``Theta_dot`` a full matrix: the caller then gives each stage's ``Theta`` (``theta`` of
    :meth:`stage`) and reads ``dth{s}_{i}_{j}`` (:meth:`theta_rate`). Without a modification
    the emitted source is the thesis's law, unchanged.
    """

    def __init__(self, law: AdaptiveLaw, pack: Packed) -> None:
        self.law, self.pk = law, pack
        g, sat = law.gains, law.saturation
        self.n, self.m, self.l, self.p = law.n, law.m, law.l, law.p
        for key, value in (("A_m", law.reference.A_m), ("B_m", law.reference.B_m), ("B_s", g.B_s),
                           ("BsTP", law.BsTP), ("Gamma_u", g.Gamma_u), ("Gamma_omega", g.Gamma_omega),
                           ("Gamma_lambda", g.Gamma_lambda), ("K_x", law.nominal.K_x), ("K_r", law.nominal.K_r),
                           ("u_min", sat.u_min), ("u_max", sat.u_max)):  # fmt: skip
            pack.add(key, value)
        if sat.kind == "elliptical":
            pack.add("inv_u_max", 1.0 / sat.u_max)
        # the modification, where something adapts (a frozen law has none)
        mod = g.modification
        self.mod = mod.kind if (g.adaptive or g.adapt_lambda) else "none"
        #: Whether ``Theta_dot`` is a full matrix (sigma, e, projection): stage values of Theta are formed.
        self.explicit = g.adaptive and self.mod in ("sigma", "e", "projection")
        self.lambda_projection = self.mod == "projection" and g.adapt_lambda and np.isfinite(mod.lambda_max)
        if self.mod in ("sigma", "e"):
            pack.add("leak", np.array([mod.sigma if self.mod == "sigma" else mod.mu]))
            pack.add("Theta0", g.Theta0)
            pack.add("lambda_hat0", g.lambda_hat0)
        elif self.mod == "dead_zone":
            pack.add("P", law.P)
            pack.add("e0sq", np.array([mod.e0**2]))
        elif self.mod == "projection":
            # f(theta) = ((1 + eps) |theta|^2 - theta_max^2) / (eps theta_max^2) = a |theta|^2 - 1/eps
            eps = mod.tolerance
            pack.add("proj_a", (1.0 + eps) / (eps * mod.theta_max**2))
            pack.add("proj_b", np.array([1.0 / eps]))
            if self.lambda_projection:
                pack.add("lproj_a", np.array([(1.0 + eps) / (eps * mod.lambda_max**2)]))

    def step_terms(self, theta, r) -> list[str]:
        """Terms constant while the command ``r`` is held (over an RK4 step), (2.4):
        ``Mx_{i}_{j} = K_nom_x + Theta_x`` and ``c0_{i} = K_nom_r r + Theta_r r + k_f`` (so that
        ``u_c = Mx x + c0``), ``bmr_{j} = B_m r`` and ``wr_{j}``, the ``[r; 1]`` part of
        ``Gamma_omega^T omega``. ``theta(i, j)`` and ``r(j)`` give the source of an entry."""
        n, m, l, p, pk = self.n, self.m, self.l, self.p, self.pk
        out = []
        for i in range(m):
            if self.explicit:  # Theta changes from stage to stage: only K_nom_r r is held
                out.append(f"c0_{i} = {dot([(pk.ref('K_r', i, j), r(j)) for j in range(l)])}")
                continue
            for j in range(n):
                kx = pk.ref("K_x", i, j)
                out.append(f"Mx_{i}_{j} = {theta(i, j)}" + (f" + {kx}" if kx else ""))
            terms = [(pk.ref("K_r", i, j), r(j)) for j in range(l)] + [(theta(i, n + j), r(j)) for j in range(l)]
            out.append(f"c0_{i} = {dot(terms)} + {theta(i, p - 1)}")
        for j in range(n):
            if self.bmr(j):
                out.append(f"bmr_{j} = {dot([(pk.ref('B_m', j, k), r(k)) for k in range(l)])}")
        omega_r = [r(k) for k in range(l)] + ["1.0"]
        for j in range(p):
            if self.adapted(j) and self.wr(j):
                out.append(f"wr_{j} = {dot([(pk.ref('Gamma_omega', n + k, j), w) for k, w in enumerate(omega_r)])}")
        return out

    def bmr(self, j: int) -> str | None:
        """Name of ``(B_m r)_j`` in the step terms, None where row ``j`` of ``B_m`` is structurally zero."""
        return f"bmr_{j}" if any(self.pk.ref("B_m", j, k) for k in range(self.l)) else None

    def wr(self, j: int) -> str | None:
        """Name of ``wr_j``, the ``[r; 1]`` part of ``(Gamma_omega^T omega)_j``, None where it is
        structurally zero."""
        return f"wr_{j}" if any(self.pk.ref("Gamma_omega", self.n + k, j) for k in range(self.l + 1)) else None

    def adapted(self, j: int) -> bool:
        """Whether regressor entry ``j`` adapts (its column of ``Theta`` has an update)."""
        return bool(self.law.gains.adapted[j])

    def weight_is_held(self, j: int) -> bool:
        """Whether ``w_j = (Gamma_omega^T omega)_j`` has no ``x`` term (so it is ``wr_j``, held over a
        step)."""
        return all(self.pk.ref("Gamma_omega", k, j) is None for k in range(self.n))

    def theta_rate(self, s: int, i: int, j: int) -> str:
        """Source of ``Theta_dot[i, j]`` at stage ``s`` (``0.0`` for an entry that does not adapt)."""
        if not (self.law.gains.adaptive and self.adapted(j)):
            return "0.0"
        return f"dth{s}_{i}_{j}" if self.explicit else f"-v{s}_{i}*w{s}_{j}"

    def stage(self, s: int, x, xm, ed, lh, actual=None, correction: tuple[str, int] | None = None,
              theta=None) -> list[str]:  # fmt: skip
        """The law at one state (stage ``s``): command, saturation, hedge, derivatives.

        ``x(j)``, ``xm(j)``, ``ed(j)``, ``lh(i)`` give the sources of the states; ``Theta`` enters
        through the step terms, or, for an :attr:`explicit` law, as ``theta(i, j)`` (the stage's
        ``Theta``). ``actual(i)``, when given, is the actual actuator position
        (rate-limited actuators), else ``u = sat(u_c)``. ``correction = (c, q)`` adds the
        rank-one term of an RK4 stage, ``Theta = Theta_n - c v{q} w{q}^T``.
        """
        n, m, l, p, pk = self.n, self.m, self.l, self.p, self.pk
        g, sat = self.law.gains, self.law.saturation
        out = []
        if self.explicit and theta is None:
            raise ValueError("LawSource.stage: an explicit (modified) law needs each stage's theta(i, j)")
        if correction is not None:
            c, q = correction
            omega = [x(j) for j in range(n)] + [f"r_{j}" for j in range(l)]
            terms = [(f"w{q}_{j}", w) for j, w in enumerate(omega) if self.adapted(j)]
            bias = f" + w{q}_{p - 1}" if self.adapted(p - 1) else ""
            out.append(f"g{s} = {c}*({dot(terms)}{bias})")
        for i in range(m):
            if self.explicit:  # (2.4): u_c = K_nom_x x + K_nom_r r + Theta omega
                omega = [x(j) for j in range(n)] + [f"r_{j}" for j in range(l)]
                terms = [(pk.ref("K_x", i, j), x(j)) for j in range(n)] + [
                    (theta(i, j), w) for j, w in enumerate(omega)
                ]
                out.append(f"uc{s}_{i} = {dot(terms)} + {theta(i, p - 1)} + c0_{i}")
                continue
            uc = f"{dot([(f'Mx_{i}_{j}', x(j)) for j in range(n)])} + c0_{i}"
            if correction is not None:
                uc += f" - g{s}*v{correction[1]}_{i}"
            out.append(f"uc{s}_{i} = {uc}")
        # sat(u_c): (5.2), (4.12)
        sat_name = "us" if actual is not None else "u"
        if sat.kind == "rectangular":
            out += [f"{sat_name}{s}_{i} = clip(uc{s}_{i}, {pk.get('u_min', i)}, {pk.get('u_max', i)})"
                    for i in range(m)]  # fmt: skip
        elif sat.kind == "elliptical":
            q = " + ".join(f"(uc{s}_{i}*{pk.get('inv_u_max', i)})**2" for i in range(m))
            out.append(f"sc{s} = ellipse_scale({q})")
            out += [f"{sat_name}{s}_{i} = uc{s}_{i}*sc{s}" for i in range(m)]
        else:
            out += [f"{sat_name}{s}_{i} = uc{s}_{i}" for i in range(m)]
        if actual is not None:
            out += [f"u{s}_{i} = {actual(i)}" for i in range(m)]
        # Delta_u = u - u_c (ERRATA 3), e_u, s = B_s^T P e_u
        out += [f"du{s}_{i} = u{s}_{i} - uc{s}_{i}" for i in range(m)]
        out += [f"eu{s}_{j} = {x(j)} - {xm(j)} - {ed(j)}" for j in range(n)]
        out += [f"s{s}_{i} = {dot([(pk.ref('BsTP', i, j), f'eu{s}_{j}') for j in range(n)])}" for i in range(m)]
        out += [f"dxm{s}_{j} = {plus(dot([(pk.ref('A_m', j, k), xm(k)) for k in range(n)]), self.bmr(j))}"
                for j in range(n)]  # fmt: skip
        if g.tsh:  # (4.18)
            for j in range(n):
                hedge = [(pk.ref("B_s", j, i), f"({lh(i)}*du{s}_{i})") for i in range(m)]
                out.append(f"ded{s}_{j} = {plus(dot([(pk.ref('A_m', j, k), ed(k)) for k in range(n)]), dot(hedge))}")
        if self.mod == "dead_zone":  # no update while e_u^T P e_u < e0^2
            quad = [(pk.ref("P", j, k), f"(eu{s}_{j}*eu{s}_{k})") for j in range(n) for k in range(n)]
            out.append(f"dz{s} = 1.0 if {dot(quad)} >= {pk.get('e0sq', 0)} else 0.0")
        elif self.mod == "e":  # the leakage rate mu ||e_u||
            out.append(f"cl{s} = {pk.get('leak', 0)}*({' + '.join(f'eu{s}_{j}**2' for j in range(n))})**0.5")
        elif self.mod == "sigma":
            out.append(f"cl{s} = {pk.get('leak', 0)}")
        if g.adaptive:  # Theta_dot = -v w^T, (2.6), (5.11)-(5.13)
            for i in range(m):
                rate = dot([(pk.ref("Gamma_u", i, k), f"s{s}_{k}") for k in range(m)])
                out.append(f"v{s}_{i} = dz{s}*({rate})" if self.mod == "dead_zone" else f"v{s}_{i} = {rate}")
            out += [f"w{s}_{j} = {plus(dot([(pk.ref('Gamma_omega', k, j), x(k)) for k in range(n)]), self.wr(j))}"
                    for j in range(p) if self.adapted(j)]  # fmt: skip
            if self.explicit:
                out += self._theta_rates(s, theta)
        if g.adapt_lambda:  # (5.14)
            for i in range(m):
                terms = [(pk.ref("Gamma_lambda", i, k), f"(du{s}_{k}*s{s}_{k})") for k in range(m)]
                if self.mod in ("sigma", "e"):  # leakage towards lambda_hat0
                    terms = [(pk.ref("Gamma_lambda", i, k), f"(du{s}_{k}*s{s}_{k} - cl{s}*({lh(k)} - "
                              f"{pk.get('lambda_hat0', k)}))") for k in range(m)]  # fmt: skip
                rate = dot(terms)
                out.append(f"dlh{s}_{i} = dz{s}*({rate})" if self.mod == "dead_zone" else f"dlh{s}_{i} = {rate}")
            if self.lambda_projection:
                out += self._projection(s, "l", lh, [f"dlh{s}_{i}" for i in range(m)], "Gamma_lambda",
                                        range(m), "lproj_a", 0)  # fmt: skip
                out += [f"dlh{s}_{i} = dlh{s}_{i} - lk{s}_0*lg{s}_0_{i}" for i in range(m)]
        return out

    def _theta_rates(self, s: int, theta) -> list[str]:
        """``dth{s}_{i}_{j}``: the full ``Theta_dot`` of sigma-, e-modification or projection."""
        m, p, pk = self.m, self.p, self.pk
        cols = [j for j in range(p) if self.adapted(j)]
        out = []
        if self.mod in ("sigma", "e"):  # -Gamma_u (s omega^T + c (Theta - Theta0)) Gamma_omega
            for i in range(m):
                for j in cols:
                    th0 = pk.ref("Theta0", i, j)
                    out.append(f"dd{s}_{i}_{j} = {theta(i, j)}" + (f" - {th0}" if th0 else ""))
            for i in range(m):
                for j in cols:
                    out.append(
                        f"dg{s}_{i}_{j} = {dot([(pk.ref('Gamma_omega', k, j), f'dd{s}_{i}_{k}') for k in cols])}"
                    )
            for i in range(m):
                for j in cols:
                    leak = dot([(pk.ref("Gamma_u", i, k), f"dg{s}_{k}_{j}") for k in range(m)])
                    out.append(f"dth{s}_{i}_{j} = -(v{s}_{i}*w{s}_{j} + cl{s}*({leak}))")
            return out
        # projection of each row (Gamma_u diagonal): nominal rate -v_i w, metric Gamma_omega
        for i in range(m):
            nominal = [f"(-v{s}_{i}*w{s}_{j})" for j in range(p)]
            out += self._projection(s, f"t{i}_", lambda j, i=i: theta(i, j), nominal, "Gamma_omega", cols, "proj_a", i)
            out += [f"dth{s}_{i}_{j} = -v{s}_{i}*w{s}_{j} - t{i}_k{s}_0*t{i}_g{s}_0_{j}" for j in cols]
        return out

    def _projection(self, s: int, tag: str, value, rate: list[str], metric: str, idx, a_key: str, a_i: int
                    ) -> list[str]:  # fmt: skip
        """The smooth convex projection (Lavretsky & Wise) of the rate ``rate`` of the vector
        ``value(j)``, ``j`` in ``idx``, in the metric ``metric``: ``{tag}g{s}_0_{j} = (Gamma theta)_j``
        and the factor ``{tag}k{s}_0 = f (theta^T r) / (theta^T Gamma theta)`` where ``f > 0`` and
        ``theta^T r > 0`` (else 0), so that the projected rate is ``r - k Gamma theta``."""
        pk = self.pk
        g = f"{tag}g{s}_0"
        out = [f"{g}_{j} = {dot([(pk.ref(metric, j, k), f'({value(k)})') for k in idx])}" for j in idx]
        out.append(
            f"{tag}f{s} = {pk.get(a_key, a_i)}*({' + '.join(f'({value(j)})**2' for j in idx)}) - {pk.get('proj_b', 0)}"
        )
        out.append(f"{tag}r{s} = {' + '.join(f'({value(j)})*{rate[j]}' for j in idx)}")
        out.append(f"{tag}q{s} = {' + '.join(f'({value(j)})*{g}_{j}' for j in idx)}")
        out.append(f"{tag}k{s}_0 = max({tag}f{s}, 0.0)*max({tag}r{s}, 0.0)/max({tag}q{s}, 1e-300)")
        return out


def lyapunov_solution(A_m: Array, Q: Array) -> Array:
    """``P`` of ``A_m^T P + P A_m = -Q`` (2.6), by SciPy's Bartels-Stewart solver.

    (SciPy rather than python-control here keeps the CLI's start-up short; the tests check ``P``
    against the equation itself.)
    """
    from scipy.linalg import solve_continuous_lyapunov

    P = np.asarray(solve_continuous_lyapunov(A_m.T, -Q), dtype=float)
    P = 0.5 * (P + P.T)
    check_spd("P (solution of A_m^T P + P A_m = -Q)", P)
    return P


@dataclass(frozen=True)
class AdaptiveLaw:
    """The adaptive law bound to its reference model, nominal gains and saturation.

    Build with :func:`adaptive_law`. :meth:`evaluate` is compiled from the same
    :class:`LawSource` as the batched simulator's kernel, for plants stepped one step at a time
    from Python. The law is immutable: its dataclasses are frozen and every array in them is
    made read-only (a writable array or a view is replaced by a read-only copy of its own), so
    what is derived from it once (:attr:`fingerprint`, the compiled law) stays true.
    """

    reference: ReferenceModel
    gains: AdaptiveGains
    nominal: NominalGains
    saturation: Saturation
    P: Array

    def __post_init__(self) -> None:
        _freeze(self)

    def __setstate__(self, state: dict) -> None:  # unpickled (a Dask worker's copy): read-only again
        self.__dict__.update(state)
        _freeze(self)

    @cached_property
    def fingerprint(self) -> str:
        """:func:`~vadapt.codegen.fingerprint` of the law (every field, values included), computed
        once: a memo key for what is built from the law (the kernel, the step-size check)."""
        return fingerprint(self)

    @property
    def n(self) -> int:
        """Number of states."""
        return self.reference.n

    @property
    def m(self) -> int:
        """Number of inputs."""
        return self.gains.m

    @property
    def l(self) -> int:
        """Number of commands."""
        return self.reference.l

    @property
    def p(self) -> int:
        """Regressor length n + l + 1."""
        return self.gains.p

    def initial_state(self, x_m0: ArrayLike = 0.0) -> Array:
        """Controller state ``[x_m, e_Delta, vec(Theta), lambda_hat]`` at t0."""
        return np.concatenate(
            [
                as_vector("x_m0", x_m0, self.n),
                np.zeros(self.n),
                self.gains.Theta0.ravel(),
                self.gains.lambda_hat0,
            ]
        )

    @cached_property
    def _compiled(self) -> tuple[object, Array]:
        pack = Packed()
        src = LawSource(self, pack)
        n, m, p = self.n, self.m, self.p
        g = self.gains
        # offsets in the law's state st = z[controller] (and in its derivative, out[2 m:])
        lay = StateLayout(n, m, self.l)
        c = lay.controller.start
        xm, ed, th, lh = lay.x_m.start - c, lay.e_delta.start - c, lay.theta.start - c, lay.lambda_hat.start - c
        body = [f"r_{j} = r[{j}]" for j in range(self.l)]
        body += src.step_terms(lambda i, j: f"st[{th + i * p + j}]", lambda j: f"r_{j}")
        theta = (lambda i, j: f"st[{th + i * p + j}]") if src.explicit else None
        body += src.stage(1, lambda j: f"x[{j}]", lambda j: f"st[{xm + j}]", lambda j: f"st[{ed + j}]",
                          lambda i: f"st[{lh + i}]", theta=theta)  # fmt: skip
        body += [f"out[{i}] = u1_{i}" for i in range(m)] + [f"out[{m + i}] = uc1_{i}" for i in range(m)]
        d = 2 * m
        body += [f"out[{d + xm + j}] = dxm1_{j}" for j in range(n)]
        body += [f"out[{d + ed + j}] = {f'ded1_{j}' if g.tsh else '0.0'}" for j in range(n)]
        body += [f"out[{d + th + i * p + j}] = {src.theta_rate(1, i, j)}" for i in range(m) for j in range(p)]
        body += [f"out[{d + lh + i}] = {f'dlh1_{i}' if g.adapt_lambda else '0.0'}" for i in range(m)]
        source = "\n".join([
            '"""Generated by vadapt.control.law.AdaptiveLaw: the adaptive law for one lane."""',
            "import numba as nb",
            "from vadapt.control.saturation import clip, ellipse_scale  # noqa: F401",
            "",
            "",
            "@nb.njit(cache=True)",
            "def evaluate(x, r, st, par, out):",
            *("    " + line for line in body),
            "",
        ])  # fmt: skip
        kind = self.saturation.kind
        what = f"{count(n, 'state')}, {count(m, 'input')}, {count(self.l, 'command')}, "
        what += f"{'no' if kind == 'none' else kind} saturation; the one-lane law"
        return compile_source("law", source, (clip, ellipse_scale), what, entry="evaluate"), pack.values

    def evaluate(self, x: ArrayLike, r: ArrayLike, state: Array) -> tuple[Array, Array, Array]:
        """Return ``(u, u_c, d state/dt)`` for plant state ``x``, command ``r``, law ``state``.

        Compiled from the same :class:`LawSource` as the batched simulator's kernel. The returned
        arrays are views of one fresh output buffer. ``u`` is ``sat(u_c)``: rate-limited
        actuators (:func:`~vadapt.control.saturation.saturation`) are part of the plant a caller
        steps, and the caller hedges their ``Delta_u`` itself.
        """
        fn, par = self._compiled
        state = np.asarray(state, dtype=float)
        out = np.empty(2 * self.m + state.shape[0])
        fn(np.asarray(x, dtype=float), np.atleast_1d(np.asarray(r, dtype=float)), state, par, out)
        m = self.m
        return out[:m], out[m : 2 * m], out[2 * m :]

    @property
    def BsTP(self) -> Array:
        """``B_s^T P`` (m x n), the map from ``e_u`` to ``s``."""
        return self.gains.B_s.T @ self.P


def _freeze(obj: object) -> None:
    """Make every array in the dataclass ``obj`` and the dataclasses in its fields read-only and
    its own: a writable array, or a view (whose base could be written), becomes a read-only copy."""
    for f in fields(obj):
        value = getattr(obj, f.name)
        if isinstance(value, np.ndarray):
            if value.flags.writeable or not value.flags.owndata:
                value = value.copy()
                value.setflags(write=False)
                object.__setattr__(obj, f.name, value)
        elif is_dataclass(value) and not isinstance(value, type):
            _freeze(value)


def adaptive_law(
    reference: ReferenceModel,
    gains: AdaptiveGains,
    nominal: NominalGains | None = None,
    sat: Saturation | None = None,
) -> AdaptiveLaw:
    """Bind gains to a reference model; solve ``P`` of ``A_m^T P + P A_m = -Q``; check every dimension fits.

    Parameters
    ----------
    reference : ReferenceModel
        ``x_m_dot = A_m x_m + B_m r``.
    gains : AdaptiveGains
        ``Q``, the adaptation rates, ``B_s``, ``Theta0``, TSH (:func:`~vadapt.models.gains.adaptive_gains`).
    nominal : NominalGains, optional
        The fixed inner loop ``u_nom = K_x x + K_r r`` (default zero gains).
    sat : Saturation, optional
        The input limits (default none, :func:`~vadapt.control.saturation.saturation`).

    Returns
    -------
    AdaptiveLaw
        The law (2.4)-(2.6), (4.18), (5.11)-(5.14); ``law.P`` the Lyapunov solution.

    Raises
    ------
    ModelError
        When the gains', nominal gains' or limits' sizes do not fit the reference model.

    Examples
    --------
    >>> import vadapt as va
    >>> ref = va.ReferenceModel([[-2.0]], [[2.0]])
    >>> law = va.adaptive_law(ref, va.adaptive_gains(B_s=[[1.0]], n_commands=1, Q=2.0))
    >>> law.P.tolist()                                  # -2 P - 2 P = -2
    [[0.5]]
    """
    from vadapt.control.saturation import saturation

    n, l, m = reference.n, reference.l, gains.m
    if gains.n != n:
        raise ModelError(f"B_s has {gains.n} rows but the reference model has {n} states")
    if gains.p != n + l + 1:
        raise ModelError(
            f"Gamma has size {gains.p} but omega = [x; r; 1] has {n + l + 1} elements "
            f"(n = {n}, l = {l}); give a Gamma of size {n + l + 1}"
        )
    nominal = nominal or NominalGains(np.zeros((m, n)), np.zeros((m, l)))
    if nominal.K_x.shape != (m, n) or nominal.K_r.shape != (m, l):
        raise ModelError(
            f"nominal gains have shapes K_x {nominal.K_x.shape}, K_r {nominal.K_r.shape}; they "
            f"must be {(m, n)} and {(m, l)}"
        )
    sat = sat or saturation("none", m)
    if sat.u_max.shape != (m,):
        raise ModelError(f"saturation has {sat.u_max.size} limits for {m} inputs")
    return AdaptiveLaw(reference, gains, nominal, sat, lyapunov_solution(reference.A_m, gains.Q))
