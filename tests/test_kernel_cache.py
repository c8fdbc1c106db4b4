"""The kernel cache across processes: processes starting together from an empty cache folder compile
a kernel once, and a process that compiled a kernel computes bitwise what one loading it computes."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
import time

import numpy as np

# 2 states, 2 inputs, no saturation: the smallest loop found whose step numba did not inline into
# the driver and whose driver's own copy of the step computed other last bits (the chapter-3
# short-period loop of 1 input computed the same either way)
RUN = textwrap.dedent("""
    import sys
    import numpy as np
    from vadapt.control.commands import Constant
    from vadapt.control.law import adaptive_law
    from vadapt.control.saturation import saturation
    from vadapt.models.gains import NominalGains, adaptive_gains
    from vadapt.models.plant import ReferenceModel, linear_plant
    from vadapt.sim.closed_loop import closed_loop
    from vadapt.sim import kernel
    from vadapt.sim.simulate import simulate

    G = np.random.default_rng(3).normal(size=(5, 5))
    law = adaptive_law(ReferenceModel(np.array([[-1.0, 0.5], [0.0, -2.0]]), np.eye(2)),
                       adaptive_gains(B_s=np.array([[1.0, 0.2], [0.1, 0.8]]), n_commands=2, Q=[1.0, 3.0],
                                      Gamma=G @ G.T + np.eye(5), Gamma_u=[0.3, 0.7], Gamma_lambda=[0.4, 0.9]),
                       NominalGains(np.array([[0.1, 0.2], [0.3, -0.1]]), np.eye(2) * 0.5))
    plant = linear_plant(np.array([[0.2, 1.0], [-1.0, -0.5]]), np.array([[1.0, 0.3], [0.0, 1.0]]),
                         E=np.zeros((2, 2)), x0=[0.1, -0.2])
    ds = simulate([closed_loop(plant, law)] * 8, Constant([0.7, -0.2]), t_final=1.0, dt=0.01)
    # a second structure (saturated inputs): its own step, the same driver
    law2 = adaptive_law(law.reference, law.gains, law.nominal, saturation("rectangular", 2, u_max=[0.3, 0.2]))
    ds2 = simulate([closed_loop(plant, law2)] * 8, Constant([0.7, -0.2]), t_final=1.0, dt=0.01)
    out = {name: ds[name].values for name in ds.data_vars} | {"sat " + name: ds2[name].values for name in ds2.data_vars}
    np.savez(sys.argv[1], **out)
    (one, _), (two, _) = kernel._SOURCES.values()
    assert kernel.entry_pointers_work() and one.step is not two.step and one.driver is two.driver
    stats = one.driver.dispatcher.stats  # numba's: machine code loaded from its cache, or not found there
    hits, misses = sum(stats.cache_hits.values()), sum(stats.cache_misses.values())
    print("loaded" if (hits, misses) == (1, 0) else "compiled" if (hits, misses) == (0, 1) else (hits, misses))
""")


def _start(tmp_path, name: str) -> tuple[subprocess.Popen, str]:
    env = os.environ | {"VADAPT_KERNEL_CACHE": str(tmp_path / "kernels")}
    out = str(tmp_path / f"{name}.npz")
    proc = subprocess.Popen([sys.executable, "-c", RUN, out], env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)  # fmt: skip
    return proc, out


def _finish(proc: subprocess.Popen) -> str:
    """``compiled`` or ``loaded``: how the process got the driver's machine code."""
    out, err = proc.communicate(timeout=600)
    assert proc.returncode == 0, err
    return out.strip()


def test_processes_sharing_an_empty_cache_compile_once_and_agree_bitwise(tmp_path):
    """Two processes started together on an empty cache folder: one compiles the batch driver,
    the other waits for it and loads it from numba's cache; a third, later, loads it too. Each
    runs two loop structures on the one driver, compiled (or loaded) once, which calls each
    structure's step; the generated modules hold the steps only. The three results are bitwise
    equal: before the step was compiled on import, the compiling process called the step
    compiled on its own and the loading ones the driver's copy of it, which differed in the last
    bits of the trajectories."""
    (a, out_a), (b, out_b) = _start(tmp_path, "a"), _start(tmp_path, "b")
    assert sorted([_finish(a), _finish(b)]) == ["compiled", "loaded"]
    steps, drivers = (sorted((tmp_path / "kernels").glob(f"_vadapt_{p}_*.py")) for p in ("batch", "driver"))
    assert len(steps) == 2 and len(drivers) == 1
    assert "prange" in drivers[0].read_text() and not any("prange" in p.read_text() for p in steps)
    c, out_c = _start(tmp_path, "c")
    assert _finish(c) == "loaded"
    runs = [np.load(out) for out in (out_a, out_b, out_c)]
    assert len(runs[0].files) > 4 and np.isfinite(runs[0]["x"]).all()
    for run in runs[1:]:
        assert run.files == runs[0].files
        for name in run.files:
            assert run[name].tobytes() == runs[0][name].tobytes(), name


def test_a_lock_that_cannot_be_taken_neither_stops_nor_hides_the_compile(tmp_path, monkeypatch, capsys):
    """The lock only spares a second compile: where it cannot be taken (a lock file of another
    user in a shared cache folder: PermissionError) the module is still written, imported and
    run; where another process holds it, one line says this one waits."""
    import threading

    import filelock

    from vadapt import codegen, progress

    monkeypatch.setenv("VADAPT_KERNEL_CACHE", str(tmp_path / "kernels"))
    src = "import numba as nb\n\n\n@nb.njit(cache=True)\ndef twice(x):\n    return 2.0 * x\n"

    def refused(self, *args, **kwargs):
        raise PermissionError(13, "Permission denied", self.lock_file)

    with monkeypatch.context() as m:
        m.setattr(filelock.FileLock, "acquire", refused)
        assert codegen.compile_source("locktest", src, entry="twice")(1.5) == 3.0
    lock = str(tmp_path / "held.lock")
    held = threading.Event()

    def hold() -> None:  # another holder (filelock refuses a second holder in one thread)
        with filelock.FileLock(lock):
            held.set()
            time.sleep(0.3)

    holder = threading.Thread(target=hold)
    holder.start()
    held.wait(10)
    capsys.readouterr()
    monkeypatch.setattr(progress, "_ENABLED", True)  # the CLI's setting: messages on
    with codegen.module_lock(lock):
        pass
    holder.join()
    assert "waiting for another process compiling the kernel held" in capsys.readouterr().err
