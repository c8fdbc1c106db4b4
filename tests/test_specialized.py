"""The kernel specialised to its gains (``simulate(..., specialize_gains=True)``): the generic step
with the gains' values written into the source. Checked against the generic kernel: bitwise in
plain Python (where nothing is fused), to rounding compiled (LLVM folds the products by 1 and -1
and fuses multiply-adds around the constants), and per value (a changed gain, its own kernel)."""

from __future__ import annotations

import re

import numpy as np
import pytest

import vadapt as va
from vadapt import codegen
from vadapt.benchmark import cases
from vadapt.campaign import execute
from vadapt.campaign.space import load_campaign
from vadapt.control.commands import Constant, SquareWave
from vadapt.control.law import adaptive_law
from vadapt.control.saturation import clip, ellipse_scale, rate_limit
from vadapt.errors import ScenarioError
from vadapt.models.gains import NominalGains, adaptive_gains
from vadapt.models.plant import ReferenceModel, linear_plant
from vadapt.sim import kernel
from vadapt.sim.closed_loop import closed_loop
from vadapt.sim.simulate import simulate

AVX512 = codegen.VectorTarget("probe", "AVX-512", 512, 8, broadcast_operands=True)
AVX2 = codegen.VectorTarget("probe", "AVX2", 256, 8, broadcast_operands=False)


def _loop(Gamma):
    """A 2-state loop (the simulator tests' own) with adaptation rates ``Gamma``."""
    ref = ReferenceModel([[-1.0, 1.0], [-4.0, -2.0]], [[0.0], [2.0]])
    g = adaptive_gains(B_s=[[0.0], [1.5]], n_commands=1, Q=[1.0, 2.0], Gamma=list(Gamma))
    law = adaptive_law(ref, g, NominalGains(np.array([[0.3, -0.2]]), [[0.4]]))
    return closed_loop(
        linear_plant([[-0.5, 1.0], [-2.0, -0.3]], [[0.0], [1.5]], Lambda=0.8, f=0.05, x0=[0.1, -0.2]), law
    )


def _body(source: str) -> list[str]:
    """The statements of the generated step (the gains read before the loop, then the lane loop's
    body for lane 0), less its LLVM attributes."""
    lines = source.split("\n")
    start = lines.index("def step(buf, par, h):")
    out = []
    for t in lines[start + 1 :]:
        if not t.startswith("    ") or "wide_kernel" in t:
            continue
        if t.startswith("    for b in range"):
            out.append("b = 0")
            continue
        out.append(t.strip())
    return out


def _run_python(source: str, par: np.ndarray, buf0: np.ndarray) -> np.ndarray:
    env = {"buf": buf0.copy(), "par": par, "h": 0.01, "np": np}
    env |= {f.__name__: f.py_func for f in (clip, ellipse_scale, rate_limit)}
    exec(compile("\n".join(_body(source)), "step", "exec"), env)
    return env["buf"]


@pytest.mark.parametrize("target, noalias", [(AVX2, True), (AVX512, False), (AVX512, True)],
                         ids=["gains read once", "per-use refused", "per-use gains"])  # fmt: skip
def test_specialised_step_computes_what_the_generic_step_computes(monkeypatch, target, noalias):
    """The chapter-5 step (125 states, TSH, saturation) with the gains written in gives, run in
    plain Python, bitwise the generic step's buffer: each literal reads back as its double and
    sits where the generic step reads it. Where gains are read per use (AVX-512 with noalias)
    nothing is specialised: the source is the generic one."""
    monkeypatch.setattr(kernel, "vector_target", lambda: target)
    monkeypatch.setattr(kernel, "array_noalias_works", lambda: noalias)
    loop, _ = cases(1)
    generic, pk = kernel.step_source(loop, lanes=1)
    special, pk_s = kernel.step_source(loop, lanes=1, specialize=True)
    if target.broadcast_operands and noalias:
        assert not kernel.specializes_gains() and special == generic
        return
    assert kernel.specializes_gains()
    assert "par[" not in special.split("def step(buf, par, h):")[1]
    assert len(re.findall(r"\bpar\[\d+\]", generic)) > 200
    n_rows = 1 + max(int(k) for k in re.findall(r"buf\[(\d+) \+ b\]", generic))
    buf0 = np.random.default_rng(7).uniform(-0.5, 0.5, n_rows)
    got, want = _run_python(special, pk_s.values, buf0), _run_python(generic, pk.values, buf0)
    assert np.array_equal(got, want) and not np.array_equal(want, buf0)


def _state(ds) -> np.ndarray:
    return np.concatenate([ds.x.values, ds.x_m.values, ds.e_delta.values,
                           ds.theta.values.reshape(*ds.x.shape[:2], -1), ds.lambda_hat.values], axis=2)  # fmt: skip


def test_specialised_kernel_equals_the_generic_one_to_rounding_on_the_short_period_loop():
    """The shipped short-period example (severe failure, rectangular saturation, square wave):
    the specialised kernel's trajectory and metrics equal the generic kernel's to rounding, in a
    batch of 8 lanes and for a single scenario (the one-lane kernel). The specialised kernel is
    compiled for the gains-read-once path (AVX2's) on any CPU."""
    sc = va.load_scenario(va.example("short_period_severe"))
    commands = [SquareWave(a, 4.0, seed=k) for k, a in enumerate(np.linspace(0.05, 0.15, 9))]
    for batch in (commands, commands[:1]):
        kw = {"t_final": 20.0, "dt": sc.dt, "save_every": 10}
        a = simulate([sc.loop] * len(batch), batch, [list(sc.failures)] * len(batch), **kw)
        with pytest.MonkeyPatch.context() as mp:
            mp.setattr(kernel, "vector_target", lambda: AVX2)
            b = simulate([sc.loop] * len(batch), batch, [list(sc.failures)] * len(batch), specialize_gains=True, **kw)
        za, zb = _state(a), _state(b)
        assert np.abs(za - zb).max() <= 1e-12 * np.abs(za).max()
        assert np.ptp(za[:, :, 4:]) > 1e-3  # Theta adapted
        for v in ("error_rms", "error_max", "saturated_fraction"):
            assert np.allclose(a[v].values, b[v].values, rtol=1e-11, atol=1e-15)


def test_a_changed_gain_gets_its_own_specialised_kernel(monkeypatch):
    """Specialised, a new gain value compiles its own kernel (the values are in the memo key and in
    the source, hence in its file name) whose results follow that value; an equal loop (another
    object) reuses it; the generic kernel serves both values. The first-compile line says the
    kernel is specialised to the gains. (On the gains-read-once path, where every gain is written
    in; where gains are read per use only a change to or from 1 or -1 changes the source.)"""
    monkeypatch.setattr(kernel, "vector_target", lambda: AVX2)
    seen: list[str] = []
    original = kernel.compile_source

    def spy(prefix, source, depends=(), what="", **kw):
        if prefix == "batch":  # the generated modules (the batch driver, shared, is compiled apart)
            seen.append(what)
        return original(prefix, source, depends, what, **kw)

    monkeypatch.setattr(kernel, "compile_source", spy)
    kernel._SOURCES.clear()
    g1, g2 = (5.0, 5.0, 5.0, 1.0), (5.0, 5.0, 7.0, 1.0)
    fn1, _ = kernel.compile_batch(_loop(g1), specialize=True)
    fn1b, _ = kernel.compile_batch(_loop(g1), specialize=True)
    fn2, _ = kernel.compile_batch(_loop(g2), specialize=True)
    gen1, _ = kernel.compile_batch(_loop(g1))
    gen2, _ = kernel.compile_batch(_loop(g2))
    assert fn1 is fn1b and fn1 is not fn2 and gen1 is gen2 and gen1 is not fn1
    assert fn1.step.dispatcher.py_func.__module__ != fn2.step.dispatcher.py_func.__module__
    assert len(seen) == 4 and all("specialised to these gains" in w for w in seen[:2])
    assert not any("specialised" in w for w in seen[2:])  # the generic kernel: one module for both
    run = {}
    for name, g in (("g1", g1), ("g2", g2)):
        for special in (False, True):
            ds = simulate(_loop(g), Constant(0.3), t_final=3.0, dt=0.01, specialize_gains=special)
            run[name, special] = _state(ds)
    for name in ("g1", "g2"):
        a, b = run[name, False], run[name, True]
        assert np.abs(a - b).max() <= 1e-12 * np.abs(a).max()
    assert np.abs(run["g1", True] - run["g2", True]).max() > 1e-6


def test_scenario_and_campaign_key_specialize_gains(tmp_path, monkeypatch):
    """``[simulation] specialize_gains = true`` reaches the simulator from a scenario and from a
    campaign (each chunk's call), and a value that is not a boolean is a one-line error."""
    monkeypatch.setattr(kernel, "vector_target", lambda: AVX2)
    path = va.example("short_period_severe")
    text = open(path).read()
    assert "[simulation]" in text
    on = tmp_path / "on.toml"
    on.write_text(text.replace("[simulation]", "[simulation]\nspecialize_gains = true"))
    sc = va.load_scenario(on)
    assert sc.specialize_gains and not va.load_scenario(path).specialize_gains
    bad = tmp_path / "bad.toml"
    bad.write_text(text.replace("[simulation]", "[simulation]\nspecialize_gains = 1"))
    with pytest.raises(ScenarioError, match="specialize_gains"):
        va.load_scenario(bad)
    jsb = tmp_path / "b747.toml"  # a JSBSim aircraft runs no batched kernel: refused, not ignored
    b747 = open(va.example("b747_severe")).read()
    jsb.write_text(b747.replace("[simulation]", "[simulation]\nspecialize_gains = true"))
    with pytest.raises(ScenarioError, match=r"specialize_gains.*JSBSim"):
        va.load_scenario(jsb)
    calls: list[bool] = []
    original = execute.simulate

    def spy(*args, **kw):
        calls.append(kw.get("specialize_gains", False))
        return original(*args, **kw)

    monkeypatch.setattr(execute, "simulate", spy)
    cfile = tmp_path / "campaign.toml"
    cfile.write_text(f"""
name = "fixed gains"
scenario = "{path}"
samples = 3

[set]
"simulation.t_final" = 10.0
"simulation.specialize_gains" = true

[space]
"failures.0.lambda_alpha" = {{ uniform = [-1.0, 0.0] }}

[specs.divergence]
kind = "divergence"
""")
    camp = load_campaign(cfile)
    params = camp.parameters[:3]
    out = execute.simulate_params(camp, params, [f"s{i}" for i in range(3)])
    assert calls == [True] and len(out) == 3
