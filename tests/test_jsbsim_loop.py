"""The generic compiled JSBSim closed loop (vadapt.sim.jsbsim_loop) on the real B747, checked against
independent paths: the law stepped by RK4 in Python from AdaptiveLaw.evaluate, and the recorded inputs
replayed open loop into a fresh aircraft through the plant classes' own step/set_inputs/state reads."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.linalg import solve_continuous_are

import vadapt as va
from vadapt.control.commands import Schedule
from vadapt.errors import ModelError, ScenarioError
from vadapt.plants.jsbsim_effectors import JSBSimEffectorPlant
from vadapt.plants.jsbsim_plant import JSBSimPlant
from vadapt.scenario import example, load_scenario
from vadapt.sim.jsbsim_loop import run_jsbsim
from vadapt.sim.simulate import simulate
from vadapt.sim.solver import RK4

T_FINAL = 12.0  # s: the severe failure at 7 s and the first doublet at 10 s


@pytest.fixture(scope="module")
def severe():
    return load_scenario(example("b747_severe"))


def _trimmed(cls=JSBSimPlant) -> JSBSimPlant:
    plant = cls("B747")
    plant.trim(0.3, 1000.0)
    return plant


def _applied(u: np.ndarray, delay: int, gain: np.ndarray) -> np.ndarray:
    """What the aircraft should receive at each step: gain * u(k - delay), at rest (0) before."""
    out = np.zeros_like(u)
    out[delay:] = u[: u.shape[0] - delay]
    return out * gain


def test_law_state_is_rk4_of_the_one_law_with_the_plant_held(severe) -> None:
    loop, (t_fail, unc) = severe.loop, severe.runner.failure
    ds = run_jsbsim(_trimmed(), loop, severe.command, T_FINAL, (t_fail, unc))
    lay, dt = loop.layout, ds.attrs["dt_s"]
    x, u = ds.x.values[0], ds.u.values[0]
    s = np.concatenate([ds.x_m.values[0], ds.e_delta.values[0], ds.theta.values[0].reshape(x.shape[0], -1),
                        ds.lambda_hat.values[0]], axis=1)  # fmt: skip
    r = ds.r.values[0]
    assert s.shape[1] == lay.controller.stop - lay.controller.start
    for k in range(x.shape[0] - 1):
        u_k, _, k1 = loop.law.evaluate(x[k], r[k], s[k])
        np.testing.assert_allclose(u[k], u_k, rtol=1e-12, atol=1e-14)
        expect = RK4.step(lambda st, k=k: loop.law.evaluate(x[k], r[k], st)[2], s[k], dt, k1=k1)
        np.testing.assert_allclose(s[k + 1], expect, rtol=1e-11, atol=1e-13)
    # the AOA integrator of (3.11): trapezoid rule on the measured alpha, command of the step
    e_I = np.concatenate([[0.0], np.cumsum(dt * (0.5 * (x[:-1, 0] + x[1:, 0]) - r[:-1, 0]))])
    np.testing.assert_allclose(x[:, 2], e_I, rtol=1e-9, atol=1e-13)
    assert ds.metrics_from.item() == t_fail
    assert np.abs(x[:, 0]).max() > 0.01  # the failure and the doublet moved the aircraft


@pytest.mark.parametrize(("delay_s", "gain"), [(0.0, 1.0), (0.05, 0.9)])
def test_replayed_inputs_reproduce_the_short_period_flight(severe, delay_s: float, gain: float) -> None:
    loop, (t_fail, unc) = severe.loop, severe.runner.failure
    ds = run_jsbsim(_trimmed(), loop, severe.command, T_FINAL, (t_fail, unc), input_delay=delay_s,
                    input_gain=gain)  # fmt: skip
    if delay_s or gain != 1.0:  # the input path as simulate writes it: data variables (scenario, input)
        assert ds.input_delay.dims == ("scenario",) and ds.input_delay.attrs["units"] == "s"
        assert float(ds.input_delay[0]) == pytest.approx(delay_s) and ds.input_gain.values.tolist() == [[gain]]
    else:
        assert "input_delay" not in ds and "input_gain" not in ds
    x, u = ds.x.values[0], ds.u.values[0]
    applied = _applied(u, round(delay_s * 120), np.array([gain]))
    replay = _trimmed()
    replay.schedule_failure(unc, t_fail)
    alpha_trim = replay.trim_point.alpha_rad
    for k in range(x.shape[0]):
        alpha, q = replay.short_period_state()
        assert alpha == pytest.approx(x[k, 0], abs=1e-11)
        assert q == pytest.approx(x[k, 1], abs=1e-11)
        assert replay.fdm["aero/alpha-rad"] - alpha_trim == pytest.approx(alpha, abs=1e-15)
        assert replay.altitude_m == pytest.approx(ds.altitude.values[0, k], abs=1e-8)
        if k < x.shape[0] - 1:
            replay.step(float(applied[k, 0]))
    if delay_s:
        assert np.all(applied[:6] == 0.0) and np.any(u[:6] != 0.0)  # at rest before t = tau


def _six_dof_loop(plant: JSBSimEffectorPlant) -> va.ClosedLoop:
    """A law on the effector plant's 6-state model, every effector an input: LQR inner loop (the
    reference model is that loop), TSH, rectangular limits; commands on alpha and the bank angle."""
    model = plant.effector_model
    A, B = model.A, model.B
    R = np.diag([10.0] * 4 + [1.0] * 6)
    P = solve_continuous_are(A, B, np.eye(6), R)
    K_x = -np.linalg.solve(R, B.T @ P)
    A_m = A + B @ K_x
    K_r = np.linalg.pinv(B) @ -A_m[:, [0, 5]]  # about unit steady-state alpha and phi per unit command
    B_m = B @ K_r  # matched: the nominal loop is the reference model
    ref = va.ReferenceModel(A_m, B_m, command_names=("alpha_c", "phi_c"))
    gains = va.adaptive_gains(B_s=B, n_commands=2, Q=np.eye(6), Gamma=0.5 * np.eye(9), tsh=True)
    law = va.adaptive_law(ref, gains, va.NominalGains(K_x, K_r),
                          va.saturation("rectangular", 10, u_max=0.2))  # fmt: skip
    design = va.linear_plant(A, B, n_commands=2, state_names=model.state_names, input_names=model.input_names)
    return va.closed_loop(design, law)


def test_six_dof_law_drives_every_effector_and_reads_the_model_state() -> None:
    plant = _trimmed(JSBSimEffectorPlant)
    loop = _six_dof_loop(plant)
    gain = np.linspace(0.8, 1.0, 10)
    command = Schedule([0.0, 0.5, 1.5], [[0.0, 0.0], [0.02, 0.05], [0.0, 0.05]])
    ds = run_jsbsim(plant, loop, command, 4.0, input_delay=1.0 / 60.0, input_gain=gain)
    x, u = ds.x.values[0], ds.u.values[0]
    assert ds.diverged.item() == 0
    assert np.all(np.abs(u).max(axis=0) > 1e-5)  # every effector commanded
    assert np.abs(u).max() <= 0.2 + 1e-12  # inside the limits
    applied = _applied(u, 2, gain)
    replay = _trimmed(JSBSimEffectorPlant)
    for k in range(x.shape[0]):
        np.testing.assert_allclose(replay.model_state(), x[k], atol=1e-11)
        np.testing.assert_allclose(replay.positions(), ds.actuator_position.values[0, k], atol=1e-11)
        if k < x.shape[0] - 1:
            replay.set_inputs(applied[k])
            replay.step()
    assert np.abs(x[:, 0]).max() > 0.005 and np.abs(x[:, 5]).max() > 0.02  # alpha and bank commands flown


def test_metrics_only_flight_has_the_full_flights_metrics(severe) -> None:
    loop, failure = severe.loop, severe.runner.failure
    full = run_jsbsim(_trimmed(), loop, severe.command, T_FINAL, failure)
    brief = run_jsbsim(_trimmed(), loop, severe.command, T_FINAL, failure, save="metrics")
    assert "time" not in brief.dims
    on = full.time.values >= failure[0] - 1e-9
    e2 = ((full.x - full.x_m) ** 2).sum("state").values[0][on]
    assert brief.error_rms.item() == pytest.approx(np.sqrt(e2.mean()), rel=1e-12)
    assert brief.error_max.item() == pytest.approx(np.sqrt(e2.max()), rel=1e-12)
    assert brief.error_final.item() == pytest.approx(np.sqrt(e2[-1]), rel=1e-12)
    for name in ("error_rms", "error_max", "error_final", "saturated_fraction", "diverged"):
        np.testing.assert_array_equal(full[name].values, brief[name].values)


def test_departure_is_flagged_at_the_sample_beyond_the_bound(severe) -> None:
    ds = run_jsbsim(_trimmed(), severe.baseline, severe.command, severe.t_final, severe.runner.failure)
    assert ds.diverged.item() == 1
    alpha = ds.x.values[0, :, 0]
    k = int(np.flatnonzero(np.isnan(alpha))[0]) - 1  # the last sample saved
    assert abs(alpha[k]) > 0.25 >= np.abs(alpha[:k]).max()
    assert ds.t_diverged.item() == pytest.approx(ds.time.values[k])


def test_laws_the_aircraft_cannot_fly_and_bad_input_paths_are_one_line_errors(severe, monkeypatch) -> None:
    plant = _trimmed()
    loop = severe.loop
    with pytest.raises(ModelError, match="whole number of JSBSim steps"):
        run_jsbsim(plant, loop, severe.command, 1.0, input_delay=0.003)
    with pytest.raises(ModelError, match="input gain"):
        run_jsbsim(plant, loop, severe.command, 1.0, input_gain=[1.0, 2.0])
    from vadapt.sim import jsbsim_loop

    def compiled(*args):
        raise AssertionError("the flight step compiled before save_every was checked")

    monkeypatch.setattr(jsbsim_loop, "_compiled", compiled)
    with pytest.raises(ModelError, match=r"save_every = 0 must be a whole number of steps >= 1"):
        run_jsbsim(plant, loop, severe.command, 1.0, save_every=0)
    steps = round(1.0 / plant.dt)  # a second of JSBSim steps: saving every steps + 1 would save t = 0 only
    with pytest.raises(ModelError, match=rf"save_every = {steps + 1} steps .* longer than the horizon t_final = 1 s"):
        run_jsbsim(plant, loop, severe.command, 1.0, save_every=steps + 1)
    renamed = va.closed_loop(va.linear_plant(loop.plant.A, loop.plant.B, E=loop.plant.E,
                                             state_names=("alpha", "h", "e_I")), loop.law)  # fmt: skip
    with pytest.raises(ModelError, match="state 'h'"):
        run_jsbsim(plant, renamed, severe.command, 1.0)
    effector = va.closed_loop(va.linear_plant(loop.plant.A, loop.plant.B, E=loop.plant.E, input_names=("e1",),
                                              state_names=("alpha", "q", "e_I")), loop.law)  # fmt: skip
    with pytest.raises(ModelError, match=r"input 'e1'.*JSBSimEffectorPlant"):
        run_jsbsim(plant, effector, severe.command, 1.0)
    assert plant.time == 0.0  # refused before flying


def test_restored_trim_flies_the_same_flight_whatever_flew_before(severe) -> None:
    """restore_trim (what campaigns and scenarios fly from) is exact: bit for bit, after any flight."""
    effector = load_scenario(example("b747_effector_failures"))
    plant = _trimmed(JSBSimEffectorPlant)
    physical = effector.runner.effector_failures

    def fly_effector():
        plant.restore_trim()
        return run_jsbsim(plant, effector.loop, effector.command, T_FINAL, None, physical)

    first = fly_effector()
    plant.restore_trim()
    other = run_jsbsim(plant, severe.loop, severe.command, T_FINAL, (1.0, severe.runner.failure[1]))
    assert plant.fdm["vadapt/lambda-delta"] == severe.runner.failure[1].lambda_delta
    again = fly_effector()
    assert plant.fdm["vadapt/lambda-delta"] == 1.0 and plant.fdm["propulsion/engine[0]/seized"] == 1.0
    assert not np.array_equal(first.x.values, other.x.values)
    for name in ("x", "x_m", "theta", "u", "actuator_position", "altitude"):
        np.testing.assert_array_equal(first[name].values, again[name].values)


def test_scenario_input_path_keys_reach_the_flight(tmp_path) -> None:
    text = example("b747_severe").read_text().replace('mach = 0.3\n', 'mach = 0.3\ninput_delay_s = 0.1\n'
                                                      'input_gain = 0.9\n')  # fmt: skip
    text = text.replace("t_final = 40.0", "t_final = 9.0")
    path = tmp_path / "delayed.toml"
    path.write_text(text)
    sc = load_scenario(path)
    ds = sc.run()
    assert float(ds.input_delay[0]) == pytest.approx(0.1) and float(ds.input_gain[0, 0]) == pytest.approx(0.9)
    linear = simulate(sc.loop, sc.command, list(sc.failures), t_final=0.5, dt=sc.dt, **sc.input_path.kwargs())
    for name in ("input_delay", "input_gain"):  # one convention: the linear simulator's variables, alike
        assert ds[name].dims == linear[name].dims and ds[name].attrs == linear[name].attrs
        np.testing.assert_allclose(ds[name].values, linear[name].values, rtol=1e-12)
    replay = _trimmed()
    replay.restore_trim()
    replay.schedule_failure(sc.runner.failure[1], sc.runner.failure[0])
    applied = _applied(ds.u.values[0], 12, np.array([0.9]))
    for k in range(ds.time.size - 1):
        replay.step(float(applied[k, 0]))
    assert replay.short_period_state() == pytest.approx(ds.x.values[0, -1, :2], abs=1e-12)
    for bad, key in (("input_delay_s = 0.003", "plant.input_delay_s"), ("input_gain = -1.0", "plant.input_gain"),
                     ("input_gain = [1.0, 2.0]", "plant.input_gain")):  # fmt: skip
        path.write_text(text.replace("input_delay_s = 0.1\ninput_gain = 0.9\n", bad + "\n"))
        with pytest.raises(ScenarioError, match=key):
            load_scenario(path)


def test_flights_reading_other_properties_run_one_compiled_step(severe, monkeypatch) -> None:
    """Sampled flights, flights without the aircraft's extras and metrics-only flights of one law
    read different JSBSim properties but run one generated module: two modules' steps, compiled
    apart from the same source, have differed in their fused multiply-adds (a compile in a
    long-running process), and the rows of a metrics-only campaign then differed in the last bit
    from the sampled flights of the same scenarios."""
    from vadapt import codegen
    from vadapt.sim import jsbsim_loop

    monkeypatch.setattr(codegen, "_LOADED", {})
    monkeypatch.setattr(jsbsim_loop, "_MEMO", {})
    loop, failure = severe.loop, severe.runner.failure
    runs = [run_jsbsim(_trimmed(), loop, severe.command, 8.0, failure, save=save, extras=extras)
            for save, extras in (("full", True), ("full", False), ("metrics", True), ("metrics", False))]  # fmt: skip
    assert len(jsbsim_loop._MEMO) == 1 and [k[0] for k in codegen._LOADED] == ["jsbsim"]
    assert "airspeed" in runs[0] and "airspeed" not in runs[1]  # the extras: read and kept, or not
    for ds in runs[1:]:
        for name in ("error_rms", "error_max", "error_final", "saturated_fraction"):
            np.testing.assert_array_equal(ds[name].values, runs[0][name].values, err_msg=name)


def test_the_flight_step_calls_the_kernels_every_process_loads(severe, tmp_path, monkeypatch) -> None:
    """The flight step calls the module's report and step compiled on their own (loaded first in
    every process), never a copy inlined into it and optimised again with the caller."""
    import re

    from vadapt import codegen
    from vadapt.sim import jsbsim_loop

    # compiled here, in an empty cache (numba cannot show the code of a cached function)
    monkeypatch.setenv("VADAPT_KERNEL_CACHE", str(tmp_path))
    monkeypatch.setattr(codegen, "_LOADED", {})
    monkeypatch.setattr(jsbsim_loop, "_MEMO", {})
    severe.run(save="metrics")
    assert jsbsim_loop._MEMO
    for comp in jsbsim_loop._MEMO.values():
        disp = comp.fly.dispatcher
        asm = disp.inspect_asm(disp.signatures[0])
        # a call: the callee's address into a register, then callq *%reg (numba's large code model)
        called = set(re.findall(r"movabsq\s+\$_ZN\S*?\d(report|step)B\d", asm))
        assert called == {"report", "step"}, called
