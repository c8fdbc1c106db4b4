"""``vadapt bench``: the simulator against python-control and SciPy, in one run, at equal accuracy.

The workload is the chapter-5 closed loop (transport aircraft, adaptive allocation with TSH,
125 states) under random single-actuator lock failures and random pilot doublets over 30 s.

Every method is checked against one reference: SciPy's DOP853 at rtol 1e-10, integrated
piecewise between command switches, on the right-hand side a user of ``solve_ivp`` or
``control.nlsys`` would write (:func:`closed_loop_rhs`: the plant in NumPy around the one
compiled law). All methods integrate the same equations, so the deviations measure integration
error; the law itself is checked against hand-written formulas in ``tests/test_simulator.py``.
Beside them, the baselines a user would write without vadapt (:mod:`vadapt.benchmark.baselines`):
python-control on the whole loop written in NumPy, and a plain numba RK4 of the whole loop, one
scenario per call. The adaptive baselines get the loosest tolerance (a ladder of half decades)
whose deviation is no larger than vadapt's at ``dt`` = 2 ms. Timings are medians over
interleaved rounds in this process; ratios are against python-control (whole machine) and, per
core, against each baseline. The campaign rows (:mod:`vadapt.benchmark.campaign`) give
scenarios per second of a whole campaign, kernel only and end to end; the JSBSim rows
(:mod:`vadapt.benchmark.jsbsim`) bare JSBSim stepping against vadapt's closed loop on the B747, and
JSBSim campaigns in flights per second.
"""

from __future__ import annotations

import itertools
import os
import platform
import subprocess
import sys
import tempfile
import time
import timeit
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from vadapt.benchmark import baselines
from vadapt.benchmark import jsbsim as jsbsim_bench
from vadapt.codegen import vector_target
from vadapt.control.commands import Doublets, Schedule
from vadapt.plants.failures import ParameterChange, failure_event, lock_at_fraction
from vadapt.plants.transport_aircraft import load_transport
from vadapt.scenario.transport import adaptive_loop
from vadapt.sim import kernel
from vadapt.sim.closed_loop import ClosedLoop
from vadapt.sim.simulate import simulate
from vadapt.strict_json import dumps

T_FINAL = 30.0
DT = 0.002
SAMPLE = 0.01  # s between compared samples
TOLERANCES = tuple(float(f"{10.0 ** (-k / 2):.0e}") for k in range(6, 23))  # 1e-3, 3e-4, ... 1e-11


@dataclass(frozen=True)
class Case:
    """One scenario: a lock failure and a doublet command."""

    failure: ParameterChange
    command: Schedule


def cases(count: int, seed: int = 0, t_final: float = T_FINAL) -> tuple[ClosedLoop, list[Case]]:
    """``count`` random single-actuator locks (at 2-8 s on a 10 ms grid, -80..80 % of travel)
    with a pair of doublets on a random pilot channel."""
    model = load_transport()
    loop = adaptive_loop(model, tsh=True)
    rng = np.random.default_rng(seed)
    names = model.actuator_names
    amplitude = {0: 0.1, 1: 0.1, 2: 0.1, 3: 0.1}
    out = []
    for _ in range(count):
        act = names[int(rng.integers(len(names)))]
        fail = failure_event(model, round(float(rng.uniform(2.0, 8.0)), 2),
                             lock_at_fraction(model, act, float(rng.uniform(-0.8, 0.8))))  # fmt: skip
        ch = int(rng.integers(4))
        cmd = Doublets(float(rng.uniform(0.3, 1.0)) * amplitude[ch], 2.0, (1.0, 12.0), channel=ch)
        out.append(Case(fail, cmd.to_schedule(t_final, 4)))
    return loop, out


def closed_loop_rhs(loop: ClosedLoop, case: Case):
    """The closed loop as a function ``f(t, z)`` for ``solve_ivp`` / ``control.nlsys``: the plant
    (5.1) in NumPy around the one compiled law (:meth:`~vadapt.control.law.AdaptiveLaw.evaluate`),
    as a user of those tools would wire it."""
    law, n = loop.law, loop.law.n
    before, after = loop.plant, case.failure.apply(loop.plant)

    def rhs(t: float, z: np.ndarray) -> np.ndarray:
        pl = after if t >= case.failure.time else before
        r = case.command(t)
        x = z[:n]
        u, _, d_law = law.evaluate(x, r, z[n:])
        return np.concatenate([pl.A @ x + pl.B @ (pl.Lambda * u + pl.f) + pl.E @ r + pl.d, d_law])

    return rhs


def _breaks(case: Case) -> np.ndarray:
    t = np.r_[0.0, case.command.times, case.failure.time, T_FINAL]
    return np.unique(t[(t >= 0) & (t <= T_FINAL)])


def reference(loop: ClosedLoop, case: Case, t_eval: np.ndarray) -> np.ndarray:
    """DOP853, rtol 1e-10, piecewise between switches: (samples, states)."""
    from scipy.integrate import solve_ivp

    rhs = closed_loop_rhs(loop, case)
    z = loop.initial_state()
    out = np.empty((t_eval.size, z.size))
    b = _breaks(case)
    for t0, t1 in itertools.pairwise(b):
        sel = (t_eval >= t0) & (t_eval <= t1)
        # inputs are constant on [t0, t1): keep the solver's last stage off the next switch
        sol = solve_ivp(lambda t, y, t0=t0, t1=t1: rhs(min(max(t, t0), t1 - 1e-9), y), (t0, t1), z,
                        method="DOP853", rtol=1e-10, atol=1e-12, dense_output=True)  # fmt: skip
        out[sel] = sol.sol(t_eval[sel]).T
        z = sol.y[:, -1]
    return out


def run_scipy(loop: ClosedLoop, case: Case, t_eval: np.ndarray, rtol: float) -> np.ndarray:
    """What a user writes: one ``solve_ivp`` RK45 call over the horizon."""
    from scipy.integrate import solve_ivp

    sol = solve_ivp(closed_loop_rhs(loop, case), (0.0, T_FINAL), loop.initial_state(), method="RK45",
                    rtol=rtol, atol=rtol * 1e-2, t_eval=t_eval)  # fmt: skip
    return sol.y.T


def run_python_control(loop: ClosedLoop, case: Case, t_eval: np.ndarray, rtol: float | None) -> np.ndarray:
    """``control.nlsys`` + ``input_output_response`` (default tolerances when ``rtol`` is None)."""
    import control as ct

    rhs = closed_loop_rhs(loop, case)
    z0 = loop.initial_state()
    sys_ = ct.nlsys(lambda t, x, u, params: rhs(t, x), None, states=z0.size, inputs=0, outputs=z0.size)
    kw = {} if rtol is None else {"solve_ivp_kwargs": {"rtol": rtol, "atol": rtol * 1e-2}}
    res = ct.input_output_response(sys_, T=t_eval, X0=z0, **kw)
    return np.asarray(res.states).T


def run_python_control_numpy(loop: ClosedLoop, case: Case, t_eval: np.ndarray, rtol: float) -> np.ndarray:
    """``control.nlsys`` + ``input_output_response`` on the whole loop written in NumPy
    (:func:`~vadapt.benchmark.baselines.numpy_rhs`), the way python-control's users write it."""
    import control as ct

    rhs = baselines.numpy_rhs(baselines.matrices(loop), loop.law.n, loop.law.m)
    before, after = loop.plant, case.failure.apply(loop.plant)
    pieces = [(pl.A, pl.B, pl.Lambda, pl.f, pl.d) for pl in (before, after)]

    def update(t, x, u, params):
        return rhs(t, x, pieces[int(t >= case.failure.time)], case.command(t))

    z0 = loop.initial_state()
    sys_ = ct.nlsys(update, None, states=z0.size, inputs=0, outputs=z0.size)
    res = ct.input_output_response(sys_, T=t_eval, X0=z0, solve_ivp_kwargs={"rtol": rtol, "atol": rtol * 1e-2})
    return np.asarray(res.states).T


def run_numba_plain(loop: ClosedLoop, case: Case) -> np.ndarray:
    """The plain numba RK4 of the whole loop (:func:`~vadapt.benchmark.baselines.plain_rk4`), one
    scenario, at vadapt's ``dt``; samples every :data:`SAMPLE` s."""
    return baselines.plain_rk4(loop, case.failure, case.command, t_final=T_FINAL, dt=DT,
                               save_every=max(1, round(SAMPLE / DT)))  # fmt: skip


def run_vadapt(loop: ClosedLoop, batch: list[Case], *, save: str = "metrics", dt: float = DT,
               t_final: float = T_FINAL, specialize_gains: bool = False):  # fmt: skip
    """The batched simulator (``specialize_gains``: the kernel with the gains compiled in)."""
    return simulate(loop, [c.command for c in batch], [[c.failure] for c in batch], t_final=t_final,
                    dt=dt, save=save, save_every=max(1, round(SAMPLE / dt)),
                    specialize_gains=specialize_gains)  # fmt: skip


def _stats(seconds: list[float]) -> dict[str, float]:
    """Median, min and max of ``seconds`` and how many there are (``rounds``)."""
    return {"median": float(np.median(seconds)), "min": float(np.min(seconds)), "max": float(np.max(seconds)),
            "rounds": len(seconds)}  # fmt: skip


def _timed(fn, repeats: int) -> tuple[list[float], object]:
    out, times = None, []
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
    return times, out


_VECTOR_FEATURES = ("sse", "ssse", "avx", "fma", "f16c", "neon", "asimd", "sve", "amx")


def machine() -> dict:
    """CPU model, core count, the host's vector features and those the kernels are compiled for
    (``NUMBA_CPU_NAME`` / ``NUMBA_CPU_FEATURES`` can differ from the host), and the vector unit
    the kernels use."""
    from numba.core import config as numba_config

    from vadapt.codegen import host_features

    host = host_features()
    flags = numba_config.CPU_FEATURES
    compiled = frozenset(f[1:] for f in flags.split(",") if f.startswith("+")) if flags is not None else host
    vector = lambda fs: sorted(f for f in fs if f.startswith(_VECTOR_FEATURES))  # noqa: E731
    model = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    target = vector_target()
    return {"cpu": model, "cores": os.cpu_count(), "python": platform.python_version(),
            "compiled_for": target.cpu, "vector_isa": target.isa, "vector_bits": target.width,
            "lanes": target.lanes, "numba_cpu_name": os.environ.get("NUMBA_CPU_NAME"),
            "host_vector_features": vector(host), "compiled_vector_features": vector(compiled)}  # fmt: skip


def peak_memory_mb(batch: int, t_final: float = 3.0) -> float:
    """Peak RSS (MB) of a fresh process simulating ``batch`` scenarios, metrics only.

    In metrics mode memory does not depend on the horizon, so a short one keeps this quick.
    """
    code = ("import resource; from vadapt.benchmark import cases, run_vadapt; "
            f"loop, cs = cases({batch}, seed=5, t_final={t_final}); run_vadapt(loop, cs, t_final={t_final}); "
            "print(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss)")  # fmt: skip
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    return int(out.stdout.strip().splitlines()[-1]) / 1024.0


def startup_seconds(runs: int = 3) -> dict[str, float]:
    """A second ``vadapt simulate`` of a small scenario (kernels cached on disk): wall time and CPU
    time of the process (s), medians of ``runs``."""
    import resource

    from vadapt.experiments.chapter3 import example_path

    text = Path(example_path()).read_text().replace("t_final = 100.0", "t_final = 5.0")
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "small.toml"
        path.write_text(text)
        exe = str(Path(sys.executable).with_name("vadapt"))
        subprocess.run([exe, "simulate", str(path), "--json"], capture_output=True, check=True)
        wall, cpu = [], []
        for _ in range(runs):
            r0, t0 = resource.getrusage(resource.RUSAGE_CHILDREN), time.perf_counter()
            subprocess.run([exe, "simulate", str(path), "--json"], capture_output=True, check=True)
            wall.append(time.perf_counter() - t0)
            r1 = resource.getrusage(resource.RUSAGE_CHILDREN)
            cpu.append(r1.ru_utime - r0.ru_utime + r1.ru_stime - r0.ru_stime)
    return {"wall_s": float(np.median(wall)), "cpu_s": float(np.median(cpu)), "runs": runs}


def law_latency_us(loop: ClosedLoop) -> float:
    """Median wall time of one ``AdaptiveLaw.evaluate`` call from Python (us)."""
    law = loop.law
    st, x, r = law.initial_state(), np.zeros(law.n), np.zeros(law.l)
    law.evaluate(x, r, st)
    runs = [timeit.timeit(lambda: law.evaluate(x, r, st), number=2000) / 2000 for _ in range(5)]
    return float(np.median(runs) * 1e6)


def run(*, batch: int = 1000, accuracy_cases: int = 3, rounds: int = 5, quick: bool = False,
        out_dir: Path | None = None) -> dict:  # fmt: skip
    """Run the whole benchmark; return the JSON-ready result.

    Timings come in ``rounds`` interleaved rounds (in each, vadapt's batch on 1 and on all
    threads, in alternating order, then one scenario of every baseline; the batch run once
    before, untimed), so that every method sees the same phases of
    a machine whose speed drifts (on the 2-core CI machine by about 25 % over minutes); the
    ratios are of the medians over rounds. ``quick`` runs a smaller batch, 3 rounds and a
    campaign of 240 scenarios.
    """
    import numba

    if quick:
        batch, rounds = min(batch, 320), min(rounds, 3)
    loop, cs = cases(batch)
    t_eval = np.arange(0.0, T_FINAL + 1e-9, SAMPLE)
    acc = cs[:accuracy_cases]
    refs = [reference(loop, c, t_eval) for c in acc]

    def deviation(trajs) -> float:
        return float(max(np.nanmax(np.abs(t - r)) for t, r in zip(trajs, refs, strict=False)))

    def vadapt_deviation(specialize_gains: bool) -> float:
        full = run_vadapt(loop, acc, save="full", specialize_gains=specialize_gains)
        return deviation([np.concatenate([full.x[i], full.x_m[i], full.e_delta[i],
                                          full.theta[i].values.reshape(t_eval.size, -1), full.lambda_hat[i]], axis=1)
                          for i in range(len(acc))])  # fmt: skip

    dev_vadapt, dev_specialized = vadapt_deviation(False), vadapt_deviation(True)
    threads_all = numba.config.NUMBA_NUM_THREADS
    # outside the timing, on all threads: the kernel loaded, the thread team started, and what
    # a first call of this batch does once (its step-size checks, its Dataset template), which
    # fell in the first round's 1-thread run; the same for the specialised kernel
    numba.set_num_threads(threads_all)
    run_vadapt(loop, cs)
    run_vadapt(loop, cs, specialize_gains=True)
    run_numba_plain(loop, acc[0])

    def ladder(fn) -> float:
        for tol in TOLERANCES:
            if deviation([fn(acc[0], tol)]) <= dev_vadapt:
                return tol
        return TOLERANCES[-1]

    solvers = (("python-control", lambda c, tol: run_python_control(loop, c, t_eval, tol)),
               ("python-control-numpy", lambda c, tol: run_python_control_numpy(loop, c, t_eval, tol)),
               ("scipy", lambda c, tol: run_scipy(loop, c, t_eval, tol)))  # fmt: skip
    tols = {name: ladder(fn) for name, fn in solvers}
    thread_counts = sorted({1, threads_all})
    times: dict = {("vadapt", t): [] for t in thread_counts} | {name: [] for name, _ in solvers}
    times["numba-plain"], times["vadapt-specialized"] = [], []
    cores: dict[int, list[float]] = {t: [] for t in thread_counts}  # process CPU time / wall time of vadapt's runs
    trajs: dict[str, list] = {name: [] for name, _ in solvers} | {"numba-plain": []}
    for k in range(max(rounds, len(acc))):
        for threads in thread_counts[:: 1 if k % 2 == 0 else -1]:  # 1 thread first, then last: no order bias
            numba.set_num_threads(threads)
            c0 = time.process_time()
            t, _ = _timed(lambda: run_vadapt(loop, cs), 1)
            times["vadapt", threads].append(t[0] / batch)
            cores[threads].append((time.process_time() - c0) / t[0])
        numba.set_num_threads(1)  # the kernel with the gains compiled in, 1 thread
        t, _ = _timed(lambda: run_vadapt(loop, cs, specialize_gains=True), 1)
        times["vadapt-specialized"].append(t[0] / batch)
        numba.set_num_threads(threads_all)
        case = acc[k % len(acc)]
        t, traj = _timed(lambda case=case: run_numba_plain(loop, case), 3)  # one scenario per call
        times["numba-plain"].append(float(np.median(t)))
        if k < len(acc):
            trajs["numba-plain"].append(traj)
        for name, fn in solvers:
            t, traj = _timed(lambda fn=fn, name=name, case=case: fn(case, tols[name]), 1)
            times[name].append(t[0])
            if k < len(acc):
                trajs[name].append(traj)
    results = [{"method": "vadapt", "batch": batch, "threads": t, "seconds_per_scenario": _stats(times["vadapt", t]),
                "max_deviation": dev_vadapt, "settings": f"RK4, dt = {DT * 1e3:g} ms, {vector_target().describe()}"}
               for t in thread_counts]  # fmt: skip
    for r in results:  # the cores the runs had: about `threads` on an idle machine, fewer when others work
        r["cores_used"] = _stats(cores[r["threads"]])
    for r in results[1:]:  # the speed-up over 1 thread in each round (both ran back to back in it)
        r["speedup_vs_1_thread"] = _stats([a / b for a, b in zip(times["vadapt", 1], times["vadapt", r["threads"]],
                                                                 strict=True)])  # fmt: skip
    results.append({"method": "vadapt-specialized", "batch": batch, "threads": 1,
                    "seconds_per_scenario": _stats(times["vadapt-specialized"]), "max_deviation": dev_specialized,
                    "time_vs_vadapt_1_thread": _stats([a / b for a, b in zip(times["vadapt-specialized"],
                                                                        times["vadapt", 1], strict=True)]),
                    "settings": f"RK4, dt = {DT * 1e3:g} ms, {vector_target().describe()}; simulate("
                                "specialize_gains=True): " + ("the kernel compiled with this design's gains as "
                                "constants (one compile per set of gain values)" if kernel.specializes_gains() else
                                "the generic kernel (gains read per use on this CPU: specialising measured no "
                                "faster)")})  # fmt: skip
    results.append({"method": "numba-plain", "batch": 1, "threads": 1,
                    "seconds_per_scenario": _stats(times["numba-plain"]),
                    "max_deviation": deviation(trajs["numba-plain"]),
                    "settings": f"RK4, dt = {DT * 1e3:g} ms, one scenario per call, explicit loops, "
                                "sizes and design matrices compile-time constants"})  # fmt: skip
    for name, _ in solvers:
        tol = tols[name]
        results.append({"method": name, "batch": len(acc), "threads": 1,
                        "seconds_per_scenario": _stats(times[name]), "max_deviation": deviation(trajs[name]),
                        "settings": f"RK45, rtol = {tol:g}, atol = {tol * 1e-2:g}"})  # fmt: skip
    t0 = time.perf_counter()
    default = run_python_control(loop, acc[0], t_eval, None)
    results.append({"method": "python-control (default tolerances)", "batch": 1, "threads": 1,
                    "seconds_per_scenario": _stats([time.perf_counter() - t0]),
                    "max_deviation": float(np.nanmax(np.abs(default - refs[0]))),
                    "settings": "RK45, solve_ivp defaults"})  # fmt: skip
    median = {r["method"]: r["seconds_per_scenario"]["median"] for r in results if r["threads"] == 1}
    for r in results:
        own = r["seconds_per_scenario"]["median"]
        r["ratio_to_python_control"] = median["python-control"] / own
        # per core: a method on k threads uses k cores' time per scenario
        r["ratio_per_core"] = {
            name: median[name] / (own * r["threads"])
            for name in ("python-control", "python-control-numpy", "numba-plain", "scipy")
        }
    results += campaign_rows(rounds=1 if quick else 3, samples=40 if quick else 200)
    results += jsbsim_bench.rows(quick=quick)
    extra = {
        "law_evaluation_us": law_latency_us(loop),
        "second_simulate": startup_seconds(),
        "single_scenario": single_scenario(loop),
        "peak_memory_mb": {str(b): peak_memory_mb(b) for b in ((10_000,) if quick else (100_000,))},
        "scaling": scaling(loop, quick=quick, out_dir=out_dir),
    }
    return {"machine": machine(), "workload": f"chapter-5 lock failure + doublets, {T_FINAL:g} s",
            "results": results, **extra}  # fmt: skip


def campaign_rows(*, rounds: int, samples: int) -> list[dict]:
    """Rows ``campaign-local`` and ``campaign-dask``: the campaign of :mod:`vadapt.benchmark.campaign`
    (6 ``samples`` scenarios), kernel only and end to end, in interleaved rounds."""
    from distributed import LocalCluster

    from vadapt.benchmark import campaign as cb

    camp = cb.campaign(samples)
    cb.warm_up(camp)
    # two single-threaded worker processes; numba in each on one thread (the cores are theirs)
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None,
                      env={"NUMBA_NUM_THREADS": "1"}) as cluster:  # fmt: skip
        cb.end_to_end_seconds(camp, cluster.scheduler_address)  # workers load the kernels
        times: dict[str, list[float]] = {"kernel": [], "local": [], "dask": []}
        for _ in range(rounds):
            times["kernel"].append(cb.kernel_seconds(camp))
            times["local"].append(cb.end_to_end_seconds(camp))
            times["dask"].append(cb.end_to_end_seconds(camp, cluster.scheduler_address))
    kernel = float(np.median(times["kernel"]))
    rows = []
    for where, label in (("local", "this process, all cores"), ("dask", "2-worker Dask LocalCluster")):
        e2e = float(np.median(times[where]))
        rows.append(
            {
                "method": f"campaign-{where}",
                "batch": camp.size,
                "threads": os.cpu_count() or 1,
                "seconds_per_scenario": _stats([t / camp.size for t in times[where]]),
                "scenarios_per_second": {"kernel": camp.size / kernel, "end_to_end": camp.size / e2e},
                "outside_kernel_ms_per_scenario": (e2e - kernel) / camp.size * 1e3 if where == "local" else None,
                "settings": f"{camp.name}: {camp.size} scenarios of 40 s, specs envelope + divergence, "
                f"chunk {camp.chunk}, {label}; kernel: the simulator alone in this process",
            }
        )
    return rows


def single_scenario(loop: ClosedLoop, t_final: float = 10.0, rounds: int = 5, per_round: int = 3) -> dict:
    """A second ``simulate`` of a new single scenario of a known structure vs the per-scenario cost
    of a batch of 256 (both ``t_final`` s, metrics only), in ``rounds`` interleaved rounds: the
    batch on all threads, on 1 thread, then ``per_round`` new single scenarios (each a new failure
    and command: its step-size check is new). Singles: wall and process CPU time (CPU time shows
    threads spinning beside the call, and is what a loaded machine does not change); the batch:
    wall time. Medians over all; the goal of issue 16 is 3x the batch's cost (all threads) + 2 ms."""
    import numba

    threads = numba.get_num_threads()
    _, cs = cases(256 + 1 + rounds * per_round, seed=13, t_final=t_final)
    batch_cases, singles = cs[:256], iter(cs[257:])
    run_vadapt(loop, cs[256:257], t_final=t_final)
    run_vadapt(loop, batch_cases, t_final=t_final)  # its first call's checks and Dataset template: untimed
    wall, cpu, batch, batch_1 = [], [], [], []
    for _ in range(rounds):
        for k, out in ((threads, batch), (1, batch_1)):
            numba.set_num_threads(k)
            out.append(_timed(lambda: run_vadapt(loop, batch_cases, t_final=t_final), 1)[0][0] / 256)
        numba.set_num_threads(threads)
        for _ in range(per_round):
            c = next(singles)
            c0, t0 = time.process_time(), time.perf_counter()
            run_vadapt(loop, [c], t_final=t_final)
            wall.append(time.perf_counter() - t0)
            cpu.append(time.process_time() - c0)
    per = float(np.median(batch))
    return {"horizon_s": t_final, "single_s": float(np.median(wall)), "single_min_s": float(np.min(wall)),
            "single_cpu_s": float(np.median(cpu)), "singles": len(wall), "batch_per_scenario_s": per,
            "batch_threads": threads, "batch_per_scenario_1_thread_s": float(np.median(batch_1)), "rounds": rounds,
            "goal_s": 3.0 * per + 2e-3}  # fmt: skip


SCALING_HORIZON = 10.0  # s, horizon of the batch-size sweep


def scaling(loop: ClosedLoop, *, quick: bool, out_dir: Path | None) -> dict:
    """Seconds per scenario vs batch size (10 s horizon; batches up to 100: the median of 3 calls)
    and vs horizon (batch 200)."""
    batches = (1, 10, 100, 1000) if quick else (1, 10, 100, 1000, 10_000, 100_000)
    horizons = (10.0, 30.0, 100.0) if quick else (10.0, 30.0, 100.0, 300.0)
    by_batch, by_horizon = {}, {}
    _, cs = cases(max(batches), seed=9, t_final=SCALING_HORIZON)
    for b in batches:  # small batches: the median of 3 calls, each on new scenarios
        runs = [_timed(lambda k=k, b=b: run_vadapt(loop, cs[k * b : (k + 1) * b], t_final=SCALING_HORIZON), 1)[0][0]
                for k in range(3 if 3 * b <= len(cs) and b <= 100 else 1)]  # fmt: skip
        by_batch[b] = float(np.median(runs)) / b
    for h in horizons:
        _, ch = cases(200, seed=11, t_final=h)
        t, _ = _timed(lambda ch=ch, h=h: run_vadapt(loop, ch, t_final=h), 1)
        by_horizon[h] = t[0] / len(ch)
    if out_dir is not None:
        from vadapt.plotting import figure, save

        fig, ax = figure(1, 2, width=10, height=3.6)
        ax[0, 0].loglog(list(by_batch), np.array(list(by_batch.values())) * 1e3, "o-")
        ax[0, 0].set_xlabel(f"batch size [scenarios], {SCALING_HORIZON:g} s horizon")
        ax[0, 0].set_ylabel("time per scenario [ms]")
        ax[0, 1].plot(list(by_horizon), np.array(list(by_horizon.values())) * 1e3, "o-")
        ax[0, 1].set_xlabel("horizon [s], batch 200")
        ax[0, 1].set_ylabel("time per scenario [ms]")
        save(fig, out_dir, "bench_scaling", "vadapt: cost per scenario vs batch size and horizon")
    return {"seconds_per_scenario_by_batch": {str(k): v for k, v in by_batch.items()},
            "seconds_per_scenario_by_horizon_s": {str(k): v for k, v in by_horizon.items()}}  # fmt: skip


def print_table(res: dict) -> None:
    """Rich table of the results."""
    from rich.console import Console
    from rich.table import Table

    con = Console(width=200)
    m = res["machine"]
    table = Table(title=f"{res['workload']} on {m['cpu']} ({m['cores']} cores)")
    for col in ("method", "threads", "batch", "rounds", "s/scenario median", "min", "max", "x python-control",
                "x numba-plain per core", "max deviation", "settings"):  # fmt: skip
        table.add_column(col)
    for r in res["results"]:
        if r["method"].startswith(("campaign", "jsbsim")):
            continue
        s = r["seconds_per_scenario"]
        table.add_row(r["method"], str(r["threads"]), str(r["batch"]), str(s["rounds"]), f"{s['median'] * 1e3:.3f} ms",
                      f"{s['min'] * 1e3:.3f} ms", f"{s['max'] * 1e3:.3f} ms", f"{r['ratio_to_python_control']:.1f}",
                      f"{r['ratio_per_core']['numba-plain']:.2f}", f"{r['max_deviation']:.2e}",
                      r["settings"])  # fmt: skip
    con.print(table)
    con.print(
        f"kernels compiled for {m['compiled_for']}: {m['vector_isa']}, {m['vector_bits']}-bit vectors, "
        f"{m['lanes']} lanes; vector features compiled for: {', '.join(m['compiled_vector_features'])} "
        f"(host: {', '.join(m['host_vector_features'])})"
    )
    for r in res["results"]:
        if r["method"].startswith("campaign"):
            rate = r["scenarios_per_second"]
            outside = r["outside_kernel_ms_per_scenario"]
            extra = "" if outside is None else f", {outside:.3f} ms per scenario outside the kernel"
            con.print(
                f"{r['method']}: {rate['end_to_end']:.0f} scenarios/s end to end, {rate['kernel']:.0f} "
                f"scenarios/s kernel only{extra} ({r['settings']})"
            )
    for line in jsbsim_bench.lines(res["results"]):
        con.print(line)
    vad = [r for r in res["results"] if r["method"] == "vadapt" and "speedup_vs_1_thread" in r]
    for r in vad:
        sp = r["speedup_vs_1_thread"]
        con.print(
            f"vadapt on {r['threads']} threads vs 1: {sp['median']:.2f}x faster (median of {sp['rounds']} "
            f"interleaved rounds, range {sp['min']:.2f}-{sp['max']:.2f}x; cores it had: process CPU time / wall "
            f"time {r['cores_used']['median']:.2f}, range {r['cores_used']['min']:.2f}-{r['cores_used']['max']:.2f})"
        )
    for r in res["results"]:
        if r["method"] == "vadapt-specialized":
            sp = r["time_vs_vadapt_1_thread"]
            con.print(
                f"vadapt-specialized (the gains compiled in) takes {sp['median']:.3f}x the time of vadapt on 1 thread "
                f"(median of {sp['rounds']} interleaved rounds, range {sp['min']:.3f}-{sp['max']:.3f}); "
                f"{r['ratio_per_core']['numba-plain']:.2f}x numba-plain per core"
            )
    one = res["single_scenario"]
    con.print(
        f"second simulate of a new single scenario ({one['horizon_s']:g} s): {one['single_s'] * 1e3:.2f} ms wall "
        f"(median of {one['singles']}, min {one['single_min_s'] * 1e3:.2f} ms; process CPU "
        f"{one['single_cpu_s'] * 1e3:.2f} ms); per scenario in a batch of 256: "
        f"{one['batch_per_scenario_s'] * 1e3:.3f} ms on {one['batch_threads']} thread(s), "
        f"{one['batch_per_scenario_1_thread_s'] * 1e3:.3f} ms on 1; goal 3x + 2 ms = {one['goal_s'] * 1e3:.2f} ms"
    )
    con.print(f"one law evaluation from Python: {res['law_evaluation_us']:.2f} us (median)")
    second = res["second_simulate"]
    con.print(
        f"second `vadapt simulate` (small scenario): {second['wall_s']:.2f} s wall, {second['cpu_s']:.2f} s CPU "
        f"(medians of {second['runs']})"
    )
    for b, mb in res["peak_memory_mb"].items():
        con.print(f"peak memory, {b} scenarios, metrics only: {mb:.0f} MB")
    for k, v in res["scaling"]["seconds_per_scenario_by_batch"].items():
        con.print(f"batch {k} ({SCALING_HORIZON:g} s horizon): {v * 1e3:.3f} ms per scenario")
    for k, v in res["scaling"]["seconds_per_scenario_by_horizon_s"].items():
        con.print(f"horizon {k} s (batch 200): {v * 1e3:.3f} ms per scenario")


def main(argv: list[str] | None = None) -> None:
    """``python -m vadapt.benchmark [--quick] [--json] [--out DIR]``."""
    import argparse

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="smaller sweeps (about 2 minutes)")
    ap.add_argument("--json", action="store_true", help="print JSON")
    ap.add_argument("--out", type=Path, default=Path("docs"), help="folder for bench.json and bench_scaling.png")
    args = ap.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    res = run(quick=args.quick, out_dir=args.out)
    (args.out / "bench.json").write_text(dumps(res, indent=2))
    if args.json:
        print(dumps(res, indent=2))
    else:
        print_table(res)
