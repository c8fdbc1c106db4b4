"""Compiled fixed-step RK4 over a batch of closed loops.

The batch is cut into chunks of ``lanes`` scenarios that share one adaptive law (gains, reference
model, input matrix); each ``prange`` iteration of :func:`rk4_batch` integrates one chunk. Each
lane has its own parameter segments (failures), command schedule and divergence state.

One RK4 step of a chunk is a generated function (:func:`step_source`): a loop over the lanes whose
body is the whole step of one scenario in straight-line scalar code, the plant (5.1) around the one
adaptive law (:class:`vadapt.control.law.LawSource`), so that LLVM vectorises it across scenarios
(SIMD lanes = scenarios) with the states in registers. The step uses the structure of the law:
``Theta_dot = -v w^T`` is rank one, so RK4's stage values of ``Theta`` are never formed,
``Theta_stage omega = Theta_n omega - c v (w^T omega)``, and ``Theta`` is written once per step
(a robustness modification that makes ``Theta_dot`` a full matrix, sigma, e or projection,
integrates the adapted entries of ``Theta`` as RK4 states instead; the dead zone keeps rank one);
terms of the command (held at its mid-step value, so switches on the step grid are exact) are
computed once per step. This is RK4 on the whole state, to rounding. The step also sums each
lane's metrics while the lane's input row ``on`` is 1, so that between steps the driver only
switches a lane's inputs at its events (command switches, failures, the start of the metrics,
its own end: each lane may have its own horizon) and tests the chunk for divergence: the bound
after every step, the finiteness of the state once per window of steps (run again, checked step
by step, when either fails; :func:`rk4_batch`).
:func:`vadapt.codegen.wide_kernel` has LLVM use the vector width of the CPU
(:func:`vadapt.codegen.vector_target`: 512 bits, one vector for the 8 lanes, on AVX-512; 256 on
AVX2) and align the stack its spills go to.
"""

from __future__ import annotations

import functools
import inspect
import re
from collections.abc import Callable, Sequence

import numba as nb
import numpy as np
from llvmlite import ir as llvm_ir
from numba.core import cgutils, types
from numba.core.errors import TypingError
from numba.extending import intrinsic

from vadapt.codegen import (
    Entry,
    Packed,
    array_noalias_works,
    compile_source,
    count,
    dot,
    fingerprint,
    needed,
    pairwise_sum,
    plus,
    probed,
    schedule,
    vector_target,
    wide_kernel,
)
from vadapt.control.law import LawSource
from vadapt.control.saturation import clip, ellipse_scale, rate_limit
from vadapt.errors import ModelError
from vadapt.sim.result import ERR_COUNT, ERR_FINAL, ERR_MAX, ERR_SQ_SUM
from vadapt.sim.solver import RK4, Solver

# scenarios per generated step, from the CPU's vector unit (a compile-time constant: fixed strides vectorise)
LANES = vector_target().lanes
# steps between rk4_batch's checks of the finiteness of the state (a window run again if one fails)
WINDOW = 64
# inputs per row of the step's packed saturation counts (10 bits each: exact in a double), and the
# most steps between two drain(buf) calls of rk4_batch (below 2^10)
SAT_FIELDS = 5
DRAIN = 512

# The signatures of a generated module's entries (step, report, check, drain), written into its
# source so that numba compiles them, or loads them from its cache, when the module is imported.
# The batch driver calls them through their addresses (call_entry), and a caller compiled in the
# module (the JSBSim flight step; the batch driver where entry_pointers_work() is false) calls
# these, never a copy of its own: numba links a copy of a callee into its caller's machine code
# (linkonce_odr, optimised again with the caller), and the JIT linker binds the call to a
# definition of that symbol already loaded in the process. Compiled lazily, the step was loaded on
# its own only in the process that compiled its caller, which then called it; a process loading
# the caller from the cache called the caller's copy, whose machine code differs (other fused
# multiply-adds) and moved results in the last bits (tests/test_kernel_cache.py).
STEP_SIGNATURE = "void(float64[::1], float64[::1], float64)"
REPORT_SIGNATURE = "void(float64[::1], float64[::1])"  # report(buf, par)
BUF_SIGNATURE = "void(float64[::1])"  # check(buf), drain(buf)
# the entries, in the order of the addresses rk4_batch is given
ENTRIES = ("step", "report", "check", "drain")


# names of the step's multiples of h; RK4's h, h/2, h/3, h/6 are always defined
_H = {1.0: "h", 0.5: "h2", 1.0 / 3.0: "h3", 1.0 / 6.0: "h6"}


def _tableau(solver: Solver) -> tuple[dict[int, tuple[str, int]], dict[int, str], list[str]]:
    """The solver's tableau as names: (name of ``c_s h``, stage whose derivative it uses) for stages
    2..S, the names of ``b_s h``, and the lines defining multiples of ``h`` beyond RK4's."""
    names = dict(_H)
    extra = []
    for v in [*solver.c.values(), *solver.b.values()]:
        if v not in names:
            names[v] = f"hc{len(extra)}"
            extra.append(f"{names[v]} = {float(v)!r} * h")
    return {s: (names[c], s - 1) for s, c in solver.c.items()}, {s: names[b] for s, b in solver.b.items()}, extra


def step_source(loop, lanes: int = LANES, a_pattern: np.ndarray | None = None, width: int | None = None,
                delay: bool = False, solver: Solver = RK4, specialize: bool = False) -> tuple[str, Packed]:  # fmt: skip
    """Source of ``step(buf, par, h)``: one RK4 step of size ``h`` for ``lanes`` scenarios, in place.

    ``buf`` is one flat array: rows ``y`` (N + ``out_rows(m)["size"]``), the state then what the step
    reports of the lanes; rows ``q`` (:func:`lane_rows`), the lanes' commands and plant
    parameters. ``par`` holds the packed gains. Row ``k`` holds lane ``b`` at ``k * lanes + b``.
    One array with constant offsets lets LLVM prove that the lanes do not overlap, so it
    vectorises the lane loop without run-time alias checks (``par`` is declared apart from
    ``buf`` by :func:`~vadapt.codegen.wide_kernel`). Where the CPU's arithmetic takes broadcast
    memory operands (:attr:`~vadapt.codegen.VectorTarget.broadcast_operands`, AVX-512; and
    :func:`~vadapt.codegen.array_noalias_works`), every use
    of a gain reads its own entry of ``par`` (the returned :class:`~vadapt.codegen.Packed` holds
    the copies); elsewhere the gains are read into scalars before the loop. ``a_pattern`` (n, n)
    marks the entries of the lanes' ``A`` that may be nonzero (default all). ``width`` (bits) is
    the vector width LLVM is asked to use (default :func:`~vadapt.codegen.vector_target`'s).
    ``solver`` gives the tableau (:mod:`vadapt.sim.solver`). The statements are emitted in the
    order of :func:`~vadapt.codegen.schedule` (fewer spills; the same results, bitwise). The
    source also defines ``check(buf)``, which writes the row ``fin`` of :func:`out_rows` from the
    states in ``buf`` (the step writes ``x2`` only; :func:`rk4_batch` calls ``check`` at the end
    of a window of steps), and ``report(buf, par)``, which writes the rows ``uc`` and ``u`` (the
    law's ``u_c`` and ``u`` at the state in ``buf``) from the same statements as the step's first
    stage, so bitwise the values the step computes: the step does not store them (20 stores of the
    chapter-5 step, about 2 % of its time), and :func:`rk4_batch` calls ``report`` only before a
    step whose reports it reads (a saved sample, a lane's end). A modified law's step
    (:attr:`~vadapt.control.law.LawSource.explicit`) stores them itself, and its ``report`` does
    nothing. The step counts the steps each input saturates packed, ``SAT_FIELDS`` inputs to a row
    (``satp``: 2 rows of loads and stores instead of 10 for chapter 5); ``drain(buf)`` adds them
    into the rows ``sat`` (:func:`out_rows`).

    ``delay``: the plant reads a delayed input (an exact delay of ``d`` whole steps, per lane).
    With ``tau = d h`` the stage times of step ``k`` minus ``tau`` are those of step ``k - d``,
    so the plant's input at stage ``s`` is the law's input ``u`` at stage ``s`` of step ``k - d``:
    the step reads it from the rows ``ud`` of ``q`` (:func:`lane_rows`) where the lane's row
    ``dl`` is 1 (0: no delay, the current ``u``) and reports its own stage inputs in the rows
    ``us`` (:func:`out_rows`), which :func:`rk4_batch` keeps in a ring per lane.
    The law (its hedge, its metrics) sees its own undelayed ``u``. Without ``delay`` none of
    this is generated.

    ``specialize`` (where :func:`specializes_gains`): the gains (the law's, the plant's ``B`` and
    ``E``, the rate limits) are written into the source as constants
    (:class:`~vadapt.codegen.Packed`'s ``literals``) instead of being read into scalars before the
    loop, so the kernel serves these values only. The result is RK4 to rounding, not bitwise the
    generic kernel's: LLVM folds the products by 1 and -1, shares equal products and fuses other
    multiply-adds around the constants."""
    width = vector_target().width if width is None else int(width)
    stage_of, acc_of, h_extra = _tableau(solver)
    S = len(solver.b)
    law, plant = loop.law, loop.plant
    per_use = gains_per_use()
    pk = Packed(literals=specialize and not per_use)
    src = LawSource(law, pk)
    pk.add("B_p", plant.B)
    pk.add("E", plant.E)
    g, sat = law.gains, law.saturation
    n, m, l, p = law.n, law.m, law.l, law.p
    act = sat.rate_limited
    if act:
        pk.add("rate_max", sat.rate_max)
        pk.add("rate_bandwidth", np.array([sat.rate_bandwidth]))
    lay = loop.layout  # the rows of the state, by name
    o_th, o_lh, o_ed = lay.theta.start, lay.lambda_hat.start, lay.e_delta.start
    # evolving states other than Theta: (name, row in y, size)
    blocks = [("x", lay.x.start, n), ("xm", lay.x_m.start, n)] + ([("ed", o_ed, n)] if g.tsh else [])
    blocks += [("lh", o_lh, m)] if g.adapt_lambda else []
    blocks += [("act", lay.actuator.start, m)] if act else []
    fixed = ([] if g.tsh else [("ed", o_ed, n)]) + ([] if g.adapt_lambda else [("lh", o_lh, m)])
    nd = S * m if delay else 0  # delayed stage inputs per lane
    rows = lane_rows(n, m, l, nd)
    N = loop.layout.size
    rep = {k: N + v for k, v in out_rows(m, nd).items()}  # rows of the reports, after the state
    R = rep["size"]
    body = [f"r_{j} = q[{rows['r'] + j}, b]" for j in range(l)]
    a_nz = np.ones((n, n), dtype=bool) if a_pattern is None else np.asarray(a_pattern, dtype=bool)
    body += [f"A_{j}_{k} = q[{rows['A'] + j * n + k}, b]" for j in range(n) for k in range(n) if a_nz[j, k]]
    body += [f"lam_{i} = q[{rows['lam'] + i}, b]" for i in range(m)]
    body += [f"f_{i} = q[{rows['f'] + i}, b]" for i in range(m)]
    body += [f"d_{j} = q[{rows['d'] + j}, b]" for j in range(n)]
    body += [f"{name}1_{j} = y[{row + j}, b]" for name, row, size in blocks + fixed for j in range(size)]
    explicit = src.explicit  # a modified law (sigma, e, projection): Theta's stage values are formed
    theta_rk4 = [(i, j) for i in range(m) for j in range(p) if src.adapted(j)] if explicit else []
    if explicit:
        body += [f"th1_{k} = y[{o_th + k}, b]" for k in range(m * p)]
    body += src.step_terms(lambda i, j: f"y[{o_th + i * p + j}, b]", lambda j: f"r_{j}")
    er = [dot([(pk.ref("E", j, k), f"r_{k}") for k in range(l)]) for j in range(n)]  # E r, held over the step
    body += [f"er_{j} = {e}" for j, e in enumerate(er) if e != "0.0"]
    body += [f"dl = q[{rows['dl']}, b]"] if delay else []
    for s in range(1, S + 1):

        def at(name: str, s: int = s) -> Callable[[int], str]:
            evolving = any(b[0] == name for b in blocks)
            return lambda idx: f"{name}{s if evolving else 1}_{idx}"

        corr = (stage_of[s] if s > 1 else None) if g.adaptive and not explicit else None
        theta = (lambda i, j, s=s: f"th{s if src.adapted(j) else 1}_{i * p + j}") if explicit else None
        body += src.stage(s, at("x"), at("xm"), at("ed"), at("lh"), at("act") if act else None, corr, theta)
        if s == 1:  # the reports at the step's start: u_c and u of the law
            reports = [f"out[{rep['uc'] + i}, b] = uc1_{i}" for i in range(m)]
            reports += [f"out[{rep['u'] + i}, b] = u1_{i}" for i in range(m)]
            # written by the module's report(buf, par), which computes them from what the step reads
            # and the law's first stage (the same statements: bitwise the step's values), called by
            # rk4_batch only before the steps whose reports it reads; a modified law's step writes
            # them itself (its held K_nom_r r may be a lone product, which LLVM fuses into a sum
            # where it is read once, as in report, but not where it is read at every stage)
            report = [] if explicit else needed(body + reports, "out")
            body += reports if explicit else []
        up = "u"  # what reaches the plant: the law's u, or its value d steps earlier
        if delay:
            up = "up"
            k0 = (s - 1) * m
            body += [f"out[{rep['us'] + k0 + i}, b] = u{s}_{i}" for i in range(m)]
            body += [f"up{s}_{i} = u{s}_{i} if dl == 0.0 else q[{rows['ud'] + k0 + i}, b]" for i in range(m)]
        for j in range(n):  # plant (5.1)
            inputs = [(pk.ref("B_p", j, i), f"(lam_{i}*{up}{s}_{i} + f_{i})") for i in range(m)]
            states = [(f"A_{j}_{k}" if a_nz[j, k] else None, f"x{s}_{k}") for k in range(n)]
            held = f"er_{j}" if er[j] != "0.0" else None
            body.append(f"dx{s}_{j} = {plus(f'd_{j}', dot(states), dot(inputs), held)}")
        if act:
            body += [f"dact{s}_{i} = rate_limit(us{s}_{i} - act{s}_{i}, {pk.get('rate_max', i)}, "
                     f"{pk.get('rate_bandwidth', 0)})" for i in range(m)]  # fmt: skip
        if s == 1:  # metrics at the step's start, taken while the lane's row `on` is 1
            body.append(f"on = q[{rows['on']}, b]")
            us = "us" if act else "u"
            for row in range(-(-m // SAT_FIELDS)):  # the saturated inputs, packed: 2^(10 k) for field k
                flags = [f"({float(1 << (10 * k))!r} if {us}1_{i} != uc1_{i} else 0.0)"
                         for k, i in enumerate(range(row * SAT_FIELDS, min(m, (row + 1) * SAT_FIELDS)))]  # fmt: skip
                body.append(f"out[{rep['satp'] + row}, b] = y[{rep['satp'] + row}, b] + on*({' + '.join(flags)})")
            body += [f"e2 = ({' + '.join(f'(x1_{j} - xm1_{j})**2' for j in range(n))}) if on != 0.0 else 0.0",
                     f"out[{rep['sq']}, b] = y[{rep['sq']}, b] + e2",
                     f"out[{rep['max']}, b] = max(y[{rep['max']}, b], e2)",
                     f"out[{rep['last']}, b] = e2 if on != 0.0 else y[{rep['last']}, b]",
                     f"out[{rep['count']}, b] = y[{rep['count']}, b] + on"]  # fmt: skip
        for name, row, size in blocks:
            deriv = "dlh" if name == "lh" else f"d{name}"
            for j in range(size):
                k = f"{deriv}{s}_{j}"
                if s == 1:
                    body.append(f"acc_{name}_{j} = {name}1_{j} + {acc_of[1]}*{k}")
                else:
                    body.append(f"acc_{name}_{j} = acc_{name}_{j} + {acc_of[s]}*{k}")
                if s < S:
                    body.append(f"{name}{s + 1}_{j} = {name}1_{j} + {stage_of[s + 1][0]}*{k}")
                else:
                    body.append(f"out[{row + j}, b] = acc_{name}_{j}")
        for i, j in theta_rk4:  # the solver on the entries of Theta of a modified law
            k, rate = i * p + j, src.theta_rate(s, i, j)
            body.append(f"acc_th_{k} = " + (f"th1_{k} + {acc_of[1]}*{rate}" if s == 1
                                            else f"acc_th_{k} + {acc_of[s]}*{rate}"))  # fmt: skip
            body.append(f"th{s + 1}_{k} = th1_{k} + {stage_of[s + 1][0]}*{rate}" if s < S
                        else f"out[{o_th + k}, b] = acc_th_{k}")  # fmt: skip
    if explicit:  # entries that do not adapt keep Theta0
        body += [
            f"out[{o_th + i * p + j}, b] = th1_{i * p + j}" for i in range(m) for j in range(p) if not src.adapted(j)
        ]
    elif g.adaptive:  # Theta_{n+1} = Theta_n - sum_s c_s v_s w_s^T, row by row (short live ranges)
        for i in range(m):
            body += [f"a{s}_{i} = {acc_of[s]}*v{s}_{i}" for s in range(1, S + 1)]
            body.append(f"asum_{i} = {' + '.join(f'a{s}_{i}' for s in range(1, S + 1))}")
            for j in range(p):
                k = o_th + i * p + j
                if not src.adapted(j):  # an entry that does not adapt keeps Theta0 (in place)
                    continue
                if src.weight_is_held(j):  # w_j is the same at every stage
                    upd = [f"asum_{i}*{src.wr(j)}"] if src.wr(j) else []
                else:  # one multiply-add per stage
                    upd = [f"a{s}_{i}*w{s}_{j}" for s in range(1, S + 1)]
                body.append(f"out[{k}, b] = {' - '.join([f'y[{k}, b]', *upd])}")
    # divergence: |x_{n+1}|^2 (tested by rk4_batch after every step); the finiteness of the new
    # state is checked by the module's check(buf), which rk4_batch calls at the end of a window
    # of steps (an update z + increment keeps a NaN or infinite z so; see rk4_batch)
    body.append(f"out[{rep['x2']}, b] = {' + '.join(f'acc_x_{j}**2' for j in range(n))}")
    # check(buf): 0 times a sum of the states the step writes, NaN when one of them is not finite
    # (a sum with a NaN term is NaN; with an infinite one, infinite or NaN, and 0 * inf is NaN; in
    # any order of the additions). Theta must be in it: an overflowed Theta gives u_c = inf, which
    # a magnitude limit turns back into a finite u. Balanced sums, each row of Theta apart
    theta_rows = [f"fth_{i}" for i in range(m)] if g.adaptive and not explicit else []
    check = [
        f"fth_{i} = {pairwise_sum([f'y[{o_th + i * p + j}, b]' for j in range(p)])}" for i in range(len(theta_rows))
    ]
    new = [f"y[{row + j}, b]" for _, row, size in blocks for j in range(size)] + theta_rows
    new += [f"y[{o_th + i * p + j}, b]" for i, j in theta_rk4]
    check.append(f"out[{rep['fin']}, b] = 0.0 * {pairwise_sum(new)}")
    # drain(buf): the packed saturation counts added into the rows sat, one input at a time
    drain = []
    for row in range(-(-m // SAT_FIELDS)):
        drain.append(f"v = np.int64(y[{rep['satp'] + row}, b])")
        drain += [f"out[{rep['sat'] + i}, b] = y[{rep['sat'] + i}, b] + float((v >> {10 * k}) & 1023)"
                  for k, i in enumerate(range(row * SAT_FIELDS, min(m, (row + 1) * SAT_FIELDS)))]  # fmt: skip
        drain.append(f"out[{rep['satp'] + row}, b] = 0.0")
    # rows of lanes: array[row, b] is array[row * lanes + b] of the flat arrays the step takes
    base = {"y": 0, "out": 0, "q": R * lanes}

    def flat(mt: re.Match) -> str:
        return f"buf[{base[mt[1]] + int(mt[2]) * lanes} + b]"

    body, check, report, drain = ([re.sub(r"\b(y|out|q)\[(\d+), b\]", flat, line) for line in lines]
                                  for lines in (body, check, report, drain))  # fmt: skip
    body = schedule(body)  # an order LLVM compiles with fewer spills (bitwise the same results)
    # the gains: where arithmetic takes a broadcast operand from memory (AVX-512), each use reads
    # its own entry of par (the load folds into the instruction: no broadcast held in a register
    # across the step, none spilled); elsewhere each is read once, into a scalar before the loop
    if per_use:
        both, pk = _per_use_copies(body + report, pk)
        body, report = both[: len(body)], both[len(body) :]
        head = report_head = []
    else:
        head, body = _read_once(body)
        report_head, report = _read_once(report)
    source = "\n".join([
        '"""Generated by vadapt.sim.kernel.step_source: one RK4 step of a closed loop over lanes."""',
        "import numba as nb",
        "import numpy as np",
        "from vadapt.codegen import wide_kernel",
        "from vadapt.control.saturation import clip, ellipse_scale, rate_limit  # noqa: F401",
        "",
        "",
        f'@nb.njit("{BUF_SIGNATURE}", cache=True)',
        "def check(buf):",
        '    """Row fin of each lane: 0.0 where every state the step writes is finite, else NaN."""',
        f"    wide_kernel({width})",
        f"    for b in range(np.uint64({lanes})):",
        *("        " + line for line in check),
        "",
        "",
        f'@nb.njit("{BUF_SIGNATURE}", cache=True)',
        "def drain(buf):",
        f'    """Rows sat of each lane: the counts the step packs in the rows satp ({SAT_FIELDS} inputs of 10 bits '
        'each) added in, those rows zeroed."""',
        f"    for b in range({lanes}):",
        *("        " + line for line in drain),
        "",
        "",
        f'@nb.njit("{REPORT_SIGNATURE}", cache=True, fastmath={{"contract"}})  # as the step',
        "def report(buf, par):",
        '    """Rows uc and u of each lane: the law\'s u_c and u at the state in buf, as the step computes them."""',
        *(["    pass  # the step writes them (a modified law)"] if not report else [
            f"    wide_kernel({width})",
            *("    " + line for line in report_head),
            f"    for b in range(np.uint64({lanes})):",
            *("        " + line for line in report)]),
        "",
        "",
        # compiled (or loaded from the cache) on import, before the driver: see STEP_SIGNATURE
        f'@nb.njit("{STEP_SIGNATURE}", cache=True, fastmath={{"contract"}})  # fused multiply-adds',
        "def step(buf, par, h):",
        f"    wide_kernel({width})  # {width}-bit vectors, aligned spills",
        *("    " + line for line in head),
        "    h2 = 0.5 * h",
        "    h3 = h / 3.0",
        "    h6 = h / 6.0",
        *("    " + line for line in h_extra),
        f"    for b in range(np.uint64({lanes})):  # unsigned: no negative-index wraparound",
        *("        " + line for line in body),
        "",
    ])  # fmt: skip
    return source, pk


def _read_once(lines: list[str]) -> tuple[list[str], list[str]]:
    """``p_k = par[k]`` for each gain ``lines`` read, to run before the lane loop, and ``lines``
    reading ``p_k`` instead."""
    used = sorted({int(k) for line in lines for k in re.findall(r"\bpar\[(\d+)\]", line)})
    return [f"p_{k} = par[{k}]" for k in used], [re.sub(r"\bpar\[(\d+)\]", r"p_\1", line) for line in lines]


def gains_per_use() -> bool:
    """Whether the generated step reads each gain where it uses it (the CPU's arithmetic takes
    broadcast memory operands, AVX-512, and :func:`~vadapt.codegen.array_noalias_works`) rather
    than once, into a scalar before the lane loop."""
    return vector_target().broadcast_operands and array_noalias_works()


def specializes_gains() -> bool:
    """Whether ``simulate(..., specialize_gains=True)`` compiles the gains in on this CPU: where
    gains are read once before the loop (AVX2, NEON, SSE): 9-14 % faster measured on AVX2. Not where
    they are read per use (:func:`gains_per_use`, AVX-512): there LLVM merges equal constants and
    holds them in registers across the step instead of folding a per-use read into the
    arithmetic, and no specialised variant measured faster than the generic step
    (docs/performance.md), so the generic kernel serves and nothing is compiled again."""
    return not gains_per_use()


def _per_use_copies(body: list[str], pk: Packed) -> tuple[list[str], Packed]:
    """``body`` with every ``par[k]`` renumbered to read its own entry, and the packed values in that
    order (a gain used ``u`` times is copied ``u`` times)."""
    order: list[int] = []

    def one(mt: re.Match) -> str:
        order.append(int(mt[1]))
        return f"par[{len(order) - 1}]"

    body = [re.sub(r"\bpar\[(\d+)\]", one, line) for line in body]
    copies = Packed()
    copies.add("per_use", pk.values[np.array(order, dtype=np.int64)])
    return body, copies


def lane_rows(n: int, m: int, l: int, nd: int = 0) -> dict[str, int]:
    """First rows of the per-lane inputs in ``q``: ``r`` (l), ``A`` (n n, row-major), ``lam``,
    ``f`` (m), ``d`` (n), then ``on`` (1.0 while the lane's metrics are taken, else 0.0); with
    ``nd`` delayed stage inputs (:func:`step_source`'s ``delay``), ``dl`` (1.0 for a delayed
    lane) and ``ud`` (``nd``: stage ``s``, input ``i`` at ``(s - 1) m + i``)."""
    d = l + n * n + 2 * m
    out = {"r": 0, "A": l, "lam": l + n * n, "f": l + n * n + m, "d": d, "on": d + n, "size": d + n + 1}
    if nd:
        out |= {"dl": d + n + 1, "ud": d + n + 2, "size": d + n + 2 + nd}
    return out


def divergence_bound_checked(bound: float) -> float:
    """``bound`` (plant-state units), the norm ``|x|`` above which the driver stops a run as
    diverged, after checking it is positive: it is compared as ``|x|^2 <= bound^2``, so a
    negative bound would act as its absolute value and NaN would stop every run at its first
    step. ``inf`` is allowed: only a non-finite state stops the run then."""
    b = float(bound)
    if not b > 0:
        raise ModelError(f"divergence_bound = {bound} must be a positive norm of the plant state (plant-state units; "
                         "inf: stop only on a non-finite state)")  # fmt: skip
    return b


def out_rows(m: int, nd: int = 0) -> dict[str, int]:
    """Rows the step writes after the state (offsets from N): ``uc``, ``u`` (m each) at the
    step's start (written by the module's ``report(buf, par)``, :func:`step_source`); ``sat`` (m;
    steps with ``sat(u_c) != u_c``: the module's ``drain(buf)`` adds in ``satp``, in which the
    step counts them packed, ``SAT_FIELDS`` inputs of 10 bits per row, exact; rk4_batch drains
    at least every ``DRAIN`` steps); what the step sums while the lane's ``on`` is 1: ``satp``, ``sq``
    (``|x - x_m|^2`` at the step's start), its ``max`` and ``last`` value, ``count`` (steps);
    then ``x2`` (``|x|^2`` at the step's end) and ``fin`` (written by the module's
    ``check(buf)``, not by the step: 0 when every state the step writes is finite, NaN
    otherwise); with ``nd`` delayed stage inputs, ``us`` (``nd``: the law's ``u`` at each stage,
    for the delay ring)."""
    o = 3 * m + -(-m // SAT_FIELDS)
    out = {"uc": 0, "u": m, "sat": 2 * m, "satp": 3 * m, "sq": o, "max": o + 1, "last": o + 2, "count": o + 3,
           "x2": o + 4, "fin": o + 5, "size": o + 6}  # fmt: skip
    if nd:
        out |= {"us": o + 6, "size": o + 6 + nd}
    return out


def compile_batch(loop, lanes: int = LANES, a_pattern: np.ndarray | None = None, delay: bool = False,
                  solver: Solver = RK4, specialize: bool = False) -> tuple[BatchKernel, np.ndarray]:  # fmt: skip
    """:func:`rk4_batch` for the step of :func:`step_source` for ``loop``, and the packed parameters.

    The step and its companions (``report``, ``check``, ``drain``) live in one generated module,
    compiled (or loaded from numba's cache) when it is imported; the driver :func:`rk4_batch`
    lives in a module of its own, compiled once for every loop structure (per set of argument
    types) and cached on disk the same way, and calls them through their addresses
    (:func:`call_entry`). Where :func:`entry_pointers_work` is false, the driver's source is
    compiled inside the generated module instead, calling them directly (each structure then
    compiles a driver of its own; the same results).
    ``delay``, ``solver`` and ``specialize`` are :func:`step_source`'s (``specialize`` only where
    :func:`specializes_gains`; a specialised kernel's source holds the gains' values, so its
    file, and numba's cache of it, differ per value).

    Generating the source takes milliseconds (a regex pass over ~2,000 lines for chapter 5), so
    it is memoised per process, keyed on exactly what :func:`step_source` is given: the law (its
    :attr:`~vadapt.control.law.AdaptiveLaw.fingerprint`: every field, values included), the
    plant's ``B`` and ``E`` (bytes and shapes), the state size, ``lanes``, ``a_pattern``, the
    vector width, ``delay`` and the solver."""
    width = vector_target().width
    a_nz = None if a_pattern is None else np.asarray(a_pattern, dtype=bool)
    key = (*loop_key(loop), int(lanes), None if a_nz is None else (a_nz.tobytes(), a_nz.shape), width)
    if delay or solver is not RK4:
        key += (fingerprint(bool(delay), solver.name, dict(solver.c), dict(solver.b)),)
    specialize = bool(specialize) and specializes_gains()
    if specialize:  # the values are in the key already (the law's fingerprint, B and E)
        key += ("specialized",)
    if key not in _SOURCES:
        source, pk = step_source(loop, lanes, a_nz, width, bool(delay), solver, specialize)
        what = f"{structure(loop)}; {count(int(lanes), 'lane')}" + (", input delay" if delay else "")
        what += "; specialised to these gains: a new gain value compiles again" if specialize else ""
        depends = (clip, ellipse_scale, rate_limit, wide_kernel)
        rows = driver_rows(loop, bool(delay), solver)
        if entry_pointers_work():
            step = compile_source("batch", source, depends, what, entry="step")
            fn = _kernel(_shared_driver(), step, rows)
        else:  # the driver compiled with the entries it calls, in their module
            module = f"{source}\n{_DRIVER_IMPORTS}\n\n\n@nb.njit(parallel=True, cache=True)\n{_driver_source(False)}"
            fn = _kernel(compile_source("batch", module, (*depends, claim), what, entry="rk4_batch"), None, rows)
        if len(_SOURCES) >= 64:  # bounded: a long search over many gain values
            _SOURCES.pop(next(iter(_SOURCES)))
        _SOURCES[key] = (fn, pk.values)
    return _SOURCES[key]


class BatchKernel:
    """:func:`rk4_batch` for one generated module, called with rk4_batch's arguments less the
    last two, which it adds: the module's ``rows`` (:func:`driver_rows`) and the addresses of its
    entries (:data:`ENTRIES`; zeros where the driver is compiled in the module and calls them
    directly). ``driver`` is the driver's :class:`~vadapt.codegen.Entry`, ``step`` the generated
    step's (None where the driver is in the module)."""

    __slots__ = ("driver", "entries", "rows", "step")

    def __init__(self, driver: Entry, step: Entry | None, rows: np.ndarray) -> None:
        self.driver, self.step, self.rows = driver, step, rows
        if step is None:
            self.entries = np.zeros(len(ENTRIES), dtype=np.int64)
        else:  # the entries of the step's module, by name
            namespace = step.dispatcher.py_func.__globals__
            self.entries = entry_addresses([namespace[name] for name in ENTRIES])

    def __call__(self, *args) -> None:
        self.driver(*args, self.rows, self.entries)

    def __reduce__(self):
        raise TypeError("a BatchKernel holds the addresses of machine code in this process; call "
                        "compile_batch in the process that runs it")  # fmt: skip


def _kernel(driver: Entry, step: Entry | None, rows: np.ndarray) -> BatchKernel:
    """One :class:`BatchKernel` per generated module and rows in a process (the entries' addresses
    are taken once)."""
    key = (driver, step, rows.tobytes())
    if key not in _KERNELS:
        _KERNELS[key] = BatchKernel(driver, step, rows)
    return _KERNELS[key]


_KERNELS: dict[tuple, BatchKernel] = {}


def driver_rows(loop, delay: bool = False, solver: Solver = RK4) -> np.ndarray:
    """What :func:`rk4_batch` reads of the generated module for ``loop`` (``delay`` and ``solver``
    as :func:`step_source`'s), in its order: the rows ``on``, ``dl``, ``ud`` of :func:`lane_rows`
    in ``q`` (0 where absent); the rows ``us``, ``uc``, ``u``, ``sat``, ``sq``, ``max``, ``last``,
    ``count``, ``x2``, ``fin`` of :func:`out_rows` in ``y``; the stage inputs per lane and step of
    the delay ring (0: no delay); :data:`WINDOW`."""
    law = loop.law
    nd = len(solver.b) * law.m if delay else 0
    q = lane_rows(law.n, law.m, law.l, nd)
    rep = {k: loop.layout.size + v for k, v in out_rows(law.m, nd).items()}
    names = ("us", "uc", "u", "sat", "sq", "max", "last", "count", "x2", "fin")
    values = [q["on"], q.get("dl", 0), q.get("ud", 0), *(rep.get(k, 0) for k in names), nd, WINDOW]
    return np.array(values, dtype=np.int64)


_SOURCES: dict[tuple, tuple[BatchKernel, np.ndarray]] = {}  # compile_batch's memo


def loop_key(loop) -> tuple:
    """What :func:`step_source` reads from ``loop``: the law (its
    :attr:`~vadapt.control.law.AdaptiveLaw.fingerprint`: every field, values included), the
    plant's ``B`` and ``E`` (bytes and shapes) and the state size. Scenarios whose loops have equal
    keys run as lanes of one kernel, with the gains packed from any one of them."""
    plant = loop.plant
    return (loop.law.fingerprint, plant.B.tobytes(), plant.B.shape, plant.E.tobytes(), plant.E.shape,
            loop.layout.size)  # fmt: skip


def structure(loop) -> str:
    """The loop's structure in words, for the first-compile line: states, inputs, commands,
    saturation (and rate limits)."""
    law = loop.law
    sat = law.saturation
    text = f"{count(law.n, 'state')}, {count(law.m, 'input')}, {count(law.l, 'command')}, {_saturation(sat.kind)}"
    return text + (" with rate limits" if sat.rate_limited else "")


def _saturation(kind: str) -> str:
    return "no saturation" if kind == "none" else f"{kind} saturation"


@intrinsic
def claim(typingctx, counter):
    """``claim(counter)``: add 1 to ``counter[0]`` (an int64 array) atomically and return the value
    before, so that threads sharing ``counter`` each get a different number (the next chunk of
    :func:`rk4_batch`). Relaxed ordering: the chunks share no data, and the end of the parallel
    region orders their results before the caller reads them."""
    if not (isinstance(counter, types.Array) and counter.dtype == types.int64):
        return None

    def lower(context, builder, sig, args):
        data = context.make_array(sig.args[0])(context, builder, args[0]).data
        return builder.atomic_rmw("add", data, llvm_ir.Constant(llvm_ir.IntType(64), 1), "monotonic")

    return types.int64(counter), lower


@intrinsic
def call_entry(typingctx, address, *args):
    """``call_entry(address, *args)``: call the numba function compiled at ``address`` (an int64,
    :func:`entry_addresses`) with ``args``, in numba's own calling convention, and pass on an error
    status it returns as a direct call does. Its machine code is the one compiled on its own: no
    copy is linked into the caller and optimised with it. The caller vouches that the function
    takes exactly these types and returns nothing (numba internals, checked with numba 0.68:
    :func:`entry_pointers_work`); only the entries' own types are accepted (float64, and 1-d
    C-contiguous float64 arrays): anything else would be read as those through the pointer."""
    if not isinstance(address, types.Integer):
        return None
    for a in args:
        exact = a == types.float64 or (
            isinstance(a, types.Array) and a.dtype == types.float64 and a.ndim == 1 and a.layout == "C"
        )
        if not exact:
            raise TypingError(f"call_entry passes float64 and 1-d C-contiguous float64 arrays only, not {a}")

    def lower(context, builder, sig, llargs):
        argtys = tuple(sig.args[1])
        values = cgutils.unpack_tuple(builder, llargs[1], len(argtys))
        fnty = context.call_conv.get_function_type(types.none, argtys)
        fn = builder.inttoptr(llargs[0], fnty.as_pointer())
        status, _ = context.call_conv.call_function(builder, fn, types.none, argtys, values)
        with cgutils.if_unlikely(builder, status.is_error):
            context.call_conv.return_status_propagate(builder, status)
        return context.get_dummy_value()

    return types.none(address, types.StarArgTuple(args)), lower


def entry_addresses(functions: Sequence) -> np.ndarray:
    """The addresses of the machine code of numba dispatchers compiled for one signature each
    (an explicit one: compiled, or loaded from numba's cache, on import), for :func:`call_entry`."""
    out = []
    for fn in functions:
        (cres,) = fn.overloads.values()
        out.append(cres.library.get_pointer_to_function(cres.fndesc.llvm_func_name))
    if not all(out):
        raise RuntimeError("a compiled entry has no address")
    return np.array(out, dtype=np.int64)


@functools.cache
def entry_pointers_work() -> bool:
    """Whether :func:`rk4_batch` can call a generated module's entries through their addresses
    (:func:`call_entry`, :func:`entry_addresses`: numba internals, checked with numba 0.68), so that
    one driver, compiled once, serves every generated module.

    Probed once per numba and llvmlite version on two throw-away functions (the answer is kept in
    :func:`~vadapt.codegen.cache_dir`). If a later numba changes what they rely on, the driver's
    source is compiled inside each generated module, calling the entries directly (as before: a
    driver compile per loop structure, the same results) and one line says so, never an error.
    """
    refused = (
        f"this numba ({nb.__version__}) does not let vadapt call the generated kernels through their "
        "addresses; each loop structure compiles its own batch driver (slower to compile, the same results)"
    )
    return probed("entry-pointers", _entry_pointers_probe, refused)


def _entry_pointers_probe() -> bool:
    """Calls through an address where the driver makes them: in the body of a ``prange``, which
    numba outlines into a function of its own."""

    @nb.njit(STEP_SIGNATURE)
    def probe_step(buf, par, h):
        buf[0] = buf[0] * par[0] + h

    @nb.njit(parallel=True)
    def probe(bufs, par, entries):
        for i in nb.prange(bufs.shape[0]):
            for _ in range(2):
                call_entry(entries[0], bufs[i], par, 0.5)

    bufs = np.ones((2, 1))
    probe(bufs, np.array([3.0]), entry_addresses([probe_step]))
    return bool(np.all(bufs == 11.0))  # (1 * 3 + 0.5) * 3 + 0.5


# the driver's imports, and its constants by value (numba freezes them into the machine code: in
# the source, a changed value changes the module's hash, so a stale cached driver is never loaded)
_DRIVER_IMPORTS = "\n".join([
    "from vadapt.sim.kernel import call_entry, claim  # noqa: F401",
    *(f"{name} = {value}" for name, value in (("DRAIN", DRAIN), ("ERR_SQ_SUM", ERR_SQ_SUM), ("ERR_MAX", ERR_MAX),
                                              ("ERR_COUNT", ERR_COUNT), ("ERR_FINAL", ERR_FINAL))),
])  # fmt: skip


@functools.cache
def _driver_source(shared: bool = True) -> str:
    """:func:`rk4_batch`'s source (read once: a few ms of tokenising per call otherwise); not
    ``shared``: calling the entries of its own module directly."""
    source = inspect.getsource(rk4_batch)
    if shared:
        return source
    direct = re.sub(r"\bcall_entry\(at_(\w+), ", r"\1(", source)
    assert "call_entry(" not in direct, "a call through an address the fallback does not rewrite"
    return direct


def _shared_driver() -> Entry:
    """The driver of every generated module (:func:`compile_batch`): compiled on its first call for
    the arguments' types, or loaded from numba's cache, under the lock of its module."""
    module = "\n".join([
        '"""Generated by vadapt.sim.kernel.compile_batch: the batch driver, which calls the entries of the '
        'generated modules through their addresses."""',
        "import numba as nb",
        "import numpy as np",
        _DRIVER_IMPORTS,
        "",
        "",
        "@nb.njit(parallel=True, cache=True)",
        _driver_source(),
    ])  # fmt: skip
    return compile_source("driver", module, (claim, call_entry), "the parallel batch driver, shared by every loop "
                          "structure", entry="rk4_batch", cost="about 15 s of CPU, once")  # fmt: skip


def rk4_batch(
    y0, dt, nsteps, save_every, m, l,
    lanes, nr, nq, seg_t, seg_q, par, cmd_t, cmd_v, t_metric, div_bound, delay_steps, u_hold, k_end,
    Y, U, UC, metrics, sat_steps, t_div, Y_end, U_end, UC_end, rows, entries,
):  # fmt: skip
    """Integrate every scenario of a batch sharing one law; write samples, metrics, divergence.

    Compiled once (``parallel=True``, in a module of its own, :func:`compile_batch`) for every
    generated module: it calls the module's ``step``, ``report``, ``check`` and ``drain``
    through their addresses ``entries`` (:data:`ENTRIES`, :func:`call_entry`) and reads its
    rows from ``rows`` (:func:`driver_rows`), for ``lanes`` lanes, ``nr`` rows of state and
    reports (N + ``out_rows(m)["size"]``) and ``nq`` rows of lane inputs; ``par`` holds the
    packed gains. (Where :func:`entry_pointers_work` is false, the same source is compiled
    inside each generated module, calling its entries directly.)
    Shapes: ``y0 (B, N)``; ``seg_t (B, S)`` segment start times padded by ``inf``, ``seg_q (B, S,
    Q)`` their plant parameters in the rows of :func:`lane_rows` (the command rows unused);
    ``cmd_t (B, K)`` padded by ``inf``, ``cmd_v (B, K, l)``; outputs ``Y (B, T, N)``, ``U``/``UC
    (B, T, m)`` (T may be 0 to keep metrics only), ``metrics (B, 4)``, ``sat_steps (B, m)``,
    ``t_div (B,)`` (NaN if none). A diverged lane stops being recorded (its later samples are NaN).
    The inputs ``u``, ``u_c`` of a saved sample or a lane's end are written by the module's
    ``report(buf, par)`` before that step (:func:`step_source`).

    Each lane ends at its own step ``k_end (B,)`` (``<= nsteps``; ``nsteps`` for the longest):
    one more event, at which its command is taken at ``t`` (as at a run's last sample, not at
    the mid-step time) and its state saved into ``Y_end (B, N)`` before the step, whose reports
    at the step's start (``u``, ``u_c`` into ``U_end``/``UC_end (B, m)``, the last metric terms)
    are those of a step of size 0. The lane is then zeroed as a diverged one is (its metrics
    held, its later samples NaN), so each lane's outputs are bitwise those of a run to its own
    ``k_end``. A diverged lane's ``Y_end``, ``U_end``, ``UC_end`` are left as given (NaN).

    Divergence: a lane stops after the first step whose new state has ``|x| >`` ``div_bound`` or
    a state that is not finite, with ``t_div`` the time at that step's end. ``|x|^2`` is tested
    after every step (the step writes it); the finiteness of the state is checked (the module's
    ``check(buf)``, which writes the row ``fin`` as the step once did) at the end of a window of
    up to ``WINDOW`` steps. A NaN or infinite state stays so to the window's end: every state
    the step writes is ``z + increment`` (RK4's sums, ``Theta``'s rank-one update, the rate
    limiter's position; a clip or a limit acts on ``u`` only, never on a state), and a state the
    step does not write keeps its value. Only a lane's zeroing (its end, or its divergence) could
    make it finite again, and neither happens inside a window: a window ends before any lane's
    last step, and those steps are checked one by one. If the bound or the check fails, the
    chunk goes back to its snapshot at the window's start (``buf``: states, metric sums, lane
    inputs; the segments, commands, next event and sample index; the delay ring needs none, see
    below) and runs the window again with every step checked and handled as before (zeroing the
    lane, ``t_div``), rewriting the window's samples. So the outputs are bitwise those of a check
    after every step, and a lane runs a window again at most once, when it diverges.

    Input delay (a module generated with ``delay``: ``rows`` gives its ``nu`` stage inputs per
    step): ``delay_steps (B,)`` whole steps (0: none), ``u_hold (B, m)`` the plant input before
    ``t = tau``. Each lane keeps a ring of ``D = d + WINDOW`` steps' ``nu`` stage inputs: before
    step ``k`` slot ``(k - d) mod D`` (written at step ``k - d``, or ``u_hold``) goes to the rows
    ``ud`` of ``q``, after it the step's own stage inputs (rows ``us`` of ``y``) go to slot
    ``k mod D``. A window's steps overwrite only slots the window itself reads later, so a
    window run again finds its inputs unchanged.
    Without a delay (``nu`` = 0) both arrays are unused.
    """
    # the generated module's rows (driver_rows) and its entries' addresses (ENTRIES)
    row_on, row_dl, row_ud, row_us = rows[0], rows[1], rows[2], rows[3]
    row_uc, row_u, row_sat, row_sq, row_max = rows[4], rows[5], rows[6], rows[7], rows[8]
    row_last, row_count, row_x2, row_fin = rows[9], rows[10], rows[11], rows[12]
    nu, window = rows[13], rows[14]
    delay = nu > 0
    at_step, at_report, at_check, at_drain = entries[0], entries[1], entries[2], entries[3]
    nb_batch, N = y0.shape
    nseg = seg_t.shape[1]
    ncmd = cmd_t.shape[1]
    T = Y.shape[1]
    bound2 = div_bound * div_bound
    nchunks = (nb_batch + lanes - 1) // lanes
    # chunks are taken one at a time, the next that no thread has taken (claim): the OpenMP layer
    # splits a prange statically (in halves on 2 threads, whatever numba.parallel_chunksize says),
    # so a thread on a busier core held up the call. The first iteration a thread runs takes
    # chunks until none is left; its other iterations find none
    taken = np.zeros(1, dtype=np.int64)
    for _ in nb.prange(nchunks):
        c = claim(taken)
        while c < nchunks:
            b0 = c * lanes
            L = min(lanes, nb_batch - b0)
            # lanes beyond L stay zero (a zero lane stays zero); the buffer starts on a 64-byte
            # boundary, and so does every row when lanes is a multiple of 8 (the default 8)
            size = (nr + nq) * lanes
            whole = np.zeros(size + 8)
            skip = (-whole.ctypes.data % 64) // 8
            buf = whole[skip : skip + size]
            y = buf[: nr * lanes].reshape((nr, lanes))  # state, then the reports (out_rows)
            q = buf[nr * lanes :].reshape((nq, lanes))
            for lane in range(L):
                for j in range(N):
                    y[j, lane] = y0[b0 + lane, j]
                for j in range(l, row_on):
                    q[j, lane] = seg_q[b0 + lane, 0, j]
            d_max = 0
            for lane in range(L):
                d_max = max(d_max, delay_steps[b0 + lane]) if delay else 0
            # d + window slots: a window run again finds the inputs of the d steps before it unchanged
            ring = np.empty((L, d_max + window, nu))
            if delay:
                for lane in range(L):
                    q[row_dl, lane] = 1.0 if delay_steps[b0 + lane] > 0 else 0.0
                    for j in range(nu):
                        ring[lane, :, j] = u_hold[b0 + lane, j % m]
            seg = np.zeros(L, dtype=np.int64)
            ck = np.full(L, -1, dtype=np.int64)
            alive = np.ones(L, dtype=np.bool_)  # integrated still: neither diverged nor ended
            ending = np.zeros(L, dtype=np.bool_)  # the lanes whose last step this is
            diverged = np.zeros(L, dtype=np.bool_)
            n_ending = 0
            t_event = -1.0  # the lanes are visited (switches, metrics start, ends) only at the next event
            isave = 0
            # windows of steps k_chk..k_stop-1: |x|^2 tested after each step, the finiteness of the
            # state (check) at the end; if either fails, the window runs again from its snapshot
            # with every step checked (exact), as each step was before
            saved = np.empty(size)
            seg_s = np.empty(L, dtype=np.int64)
            ck_s = np.empty(L, dtype=np.int64)
            t_event_s = t_event
            isave_s = isave
            k_chk = 0  # the state before step k_chk is checked
            k_stop = 0  # the end of the window
            k_exact = 0  # the steps before it are checked one by one (a window run again)
            failed = False
            k = 0
            while True:
                if k == k_stop and k > k_chk:  # the end of a window
                    call_entry(at_check, buf)
                    flag = 0.0
                    for lane in range(lanes):
                        flag += y[row_fin, lane]
                    if failed or not flag == 0.0:  # back to its start, to run it step by step
                        buf[:] = saved
                        seg[:] = seg_s
                        ck[:] = ck_s
                        t_event = t_event_s
                        isave = isave_s
                        k_exact = k
                        k = k_chk
                        failed = False
                    k_chk = k
                exact = k < k_exact
                if k == k_chk and not exact:  # a window starts; it ends before any lane's last step
                    k_stop = min(nsteps, k + window)
                    for lane in range(L):
                        if alive[lane]:
                            k_stop = min(k_stop, k_end[b0 + lane])
                    exact = k_stop == k
                    if not exact:  # what the window can change (loops: a slice assignment took 5x longer)
                        for i in range(size):
                            saved[i] = buf[i]
                        for lane in range(L):
                            seg_s[lane] = seg[lane]
                            ck_s[lane] = ck[lane]
                        t_event_s = t_event
                        isave_s = isave
                t = k * dt
                tm = t + 0.5 * dt if k < nsteps else t
                if t + 0.25 * dt >= t_event:  # early rather than late: the lanes test exactly
                    t_event = np.inf
                    for lane in range(L):
                        if not alive[lane]:
                            continue
                        b = b0 + lane
                        tl = tm
                        if k == k_end[b]:  # its last sample: the command at t, as at a run's end
                            tl = t
                            ending[lane] = True
                            n_ending += 1
                        else:
                            t_event = min(t_event, k_end[b] * dt)
                        s = seg[lane]
                        while s + 1 < nseg and seg_t[b, s + 1] <= t + 1e-9 * dt:
                            s += 1
                        if s != seg[lane]:
                            seg[lane] = s
                            for j in range(l, row_on):
                                q[j, lane] = seg_q[b, s, j]
                        r = ck[lane]
                        while r + 1 < ncmd and cmd_t[b, r + 1] <= tl:
                            r += 1
                        if r != ck[lane]:
                            ck[lane] = r
                            for j in range(l):
                                q[j, lane] = cmd_v[b, r, j]
                        if t >= t_metric[b] - 1e-9 * dt:
                            q[row_on, lane] = 1.0
                        else:
                            t_event = min(t_event, t_metric[b])
                        if s + 1 < nseg:
                            t_event = min(t_event, seg_t[b, s + 1])
                        if r + 1 < ncmd:  # cmd_t is compared with the mid-step time tm
                            t_event = min(t_event, cmd_t[b, r + 1] - 0.5 * dt)
                saving = isave < T and k % save_every == 0  # no division when nothing is saved
                if saving:
                    for lane in range(L):
                        for j in range(N):
                            Y[b0 + lane, isave, j] = y[j, lane] if alive[lane] else np.nan
                if n_ending > 0:
                    for lane in range(L):
                        if ending[lane]:
                            for j in range(N):
                                Y_end[b0 + lane, j] = y[j, lane]
                if delay:
                    for lane in range(L):
                        d = delay_steps[b0 + lane]
                        if d > 0 and alive[lane]:
                            for j in range(nu):
                                q[row_ud + j, lane] = ring[lane, (k - d) % (d + window), j]
                if k % DRAIN == 0:  # the packed saturation counts into the rows sat (fields below 2^10)
                    call_entry(at_drain, buf)
                if saving or n_ending > 0:  # u_c and u at the step's start, read after it
                    call_entry(at_report, buf, par)
                # the last call only evaluates the inputs at t_final (a step of size 0)
                call_entry(at_step, buf, par, dt if k < nsteps else 0.0)
                if delay:
                    for lane in range(L):
                        d = delay_steps[b0 + lane]
                        if d > 0:
                            for j in range(nu):
                                ring[lane, k % (d + window), j] = y[row_us + j, lane]
                if saving:
                    for lane in range(L):
                        ok = alive[lane]
                        for i in range(m):
                            UC[b0 + lane, isave, i] = y[row_uc + i, lane] if ok else np.nan
                            U[b0 + lane, isave, i] = y[row_u + i, lane] if ok else np.nan
                    isave += 1
                if n_ending > 0:  # the reports of the step's start are those of a step of size 0
                    for lane in range(L):
                        if ending[lane]:
                            ending[lane] = False
                            alive[lane] = False
                            for i in range(m):
                                UC_end[b0 + lane, i] = y[row_uc + i, lane]
                                U_end[b0 + lane, i] = y[row_u + i, lane]
                            for j in range(N):  # zeroed as a diverged lane; the metric rows are kept
                                y[j, lane] = 0.0
                            for j in range(nq):
                                q[j, lane] = 0.0
                            y[row_x2, lane] = 0.0
                    n_ending = 0
                if k == nsteps:
                    break
                if exact:  # divergence: |x| above the bound, or a state not finite (the row is NaN);
                    # one test for the chunk, lane by lane only when it fails
                    call_entry(at_check, buf)
                    flag = 0.0
                    for lane in range(lanes):
                        flag += y[row_fin, lane] + (0.0 if y[row_x2, lane] <= bound2 else 1.0)
                    if not flag == 0.0:
                        for lane in range(L):
                            fin, x2 = y[row_fin, lane], y[row_x2, lane]
                            if alive[lane] and not (fin == 0.0 and x2 <= bound2):
                                alive[lane] = False
                                diverged[lane] = True
                                t_div[b0 + lane] = t + dt
                                for j in range(N):  # a zero lane with a zero plant (and on = 0) stays zero
                                    y[j, lane] = 0.0
                                for j in range(nq):
                                    q[j, lane] = 0.0
                    k_chk = k + 1
                else:  # in a window: |x| above the bound ends it (and it runs again)
                    flag = 0.0
                    for lane in range(lanes):
                        flag += 0.0 if y[row_x2, lane] <= bound2 else 1.0
                    if not flag == 0.0:
                        failed = True
                        k_stop = k + 1
                k += 1
            call_entry(at_drain, buf)
            for lane in range(L):
                b = b0 + lane
                metrics[b, ERR_SQ_SUM] = y[row_sq, lane]
                metrics[b, ERR_MAX] = np.sqrt(y[row_max, lane])
                metrics[b, ERR_COUNT] = y[row_count, lane]
                metrics[b, ERR_FINAL] = np.nan if diverged[lane] else np.sqrt(y[row_last, lane])
                for i in range(m):
                    sat_steps[b, i] = y[row_sat + i, lane]
            c = claim(taken)
