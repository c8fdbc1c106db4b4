"""Chapter 5's reconfigurable controller built from, and flown on, JSBSim's B747 (the real aircraft, no mocks)."""

from __future__ import annotations

from importlib import resources

import numpy as np
import pytest
import strict_json
from typer.testing import CliRunner

from vadapt.cli import app
from vadapt.plants.jsbsim_effectors import EffectorFailure, JSBSimEffectorPlant
from vadapt.plants.jsbsim_transport import engine_out_position, identified_transport, linear_failure
from vadapt.plants.transport_aircraft import load_transport
from vadapt.scenario.transport import nominal_gains

EXAMPLE = resources.files("vadapt") / "examples" / "b747_transport_engine_out.toml"


@pytest.fixture(scope="module")
def plant() -> JSBSimEffectorPlant:
    p = JSBSimEffectorPlant("B747")
    p.trim(0.3, 1000.0)
    return p


def test_reference_model_is_matched_exactly_by_k_nom(plant: JSBSimEffectorPlant) -> None:
    """Built as Appendix A's (the p and r rows decoupled, B_m from the columns of B_p B_a), the
    reference model lies in the range of B_p B_a, so the pseudo-inverse K_nom matches it exactly:
    A_p + B_p K_nom_x = A_m and B_p K_nom_r = B_m (the transport's printed data leave a residual)."""
    model = identified_transport(plant)
    A, B = plant.effector_model.five_state
    np.testing.assert_array_equal(model.plant.A, A)
    K = nominal_gains(model)
    A_m, B_m = model.reference.A_m, model.reference.B_m
    assert np.abs(A + B @ K.K_x - A_m).max() < 1e-9 * np.abs(A_m).max()
    assert np.abs(B @ K.K_r - B_m).max() < 1e-9 * np.abs(B_m).max()
    np.testing.assert_array_equal(A_m[:3], A[:3])  # longitudinal and sideslip rows: the aircraft's
    np.testing.assert_array_equal(A_m[3:], -np.eye(5)[3:])  # roll and yaw rate: -p, -r (Appendix A)
    assert np.all(np.linalg.eigvals(A_m).real < 0)
    # limits: each effector's travel from trim (e1: -0.35 .. 0.175 rad absolute)
    trim = plant.trim_positions
    assert model.limits.u_min[4] == pytest.approx(-0.35 - trim[4]) and model.limits.u_max[4] == pytest.approx(
        0.175 - trim[4]
    )
    assert model.limits.u_min[0] == pytest.approx(-trim[0]) and model.limits.u_max[0] == pytest.approx(1.0 - trim[0])
    np.testing.assert_array_equal(model.Gamma_i, load_transport("corrected").Gamma_i)


def test_linear_engine_out_gives_the_aircrafts_yaw_acceleration(plant: JSBSimEffectorPlant) -> None:
    """The linear model's engine out (a lock at engine_out_position) yaws the aircraft as JSBSim's seized
    engine does, one step after the failure at trim; a lock at -throttle_trim (Appendix A's engine out)
    would overstate it (thrust goes as throttle squared)."""
    model = identified_transport(plant)
    failure = linear_failure(model, plant, EffectorFailure("t1", "engine_out"))
    assert failure.position == pytest.approx(engine_out_position(plant, "t1"))
    predicted = plant.effector_model.B[4, 0] * failure.position
    fresh = JSBSimEffectorPlant("B747")
    fresh.trim(0.3, 1000.0)
    fresh.schedule_effector_failure(EffectorFailure("t1", "engine_out"), 0.0)
    fresh.step()
    measured = fresh.fdm["accelerations/rdot-rad_sec2"]
    assert predicted == pytest.approx(measured, rel=0.05)
    assert abs(plant.effector_model.B[4, 0] * model.limits.u_min[0]) > 1.5 * abs(measured)


def test_engine_out_adaptive_allocation_regulates_sideslip_where_the_fixed_gain_loop_does_not() -> None:
    """Acceptance: after the left outboard engine out the adaptive allocation brings |beta - beta_m|
    below 2 mrad within 30 s on JSBSim; the fixed K_nom keeps tens of mrad (bounded, not regulated)."""
    from vadapt.experiments.chapter5_jsbsim import sideslip_after_engine_out

    check = sideslip_after_engine_out()
    assert not any(check[f"{n} diverged"][0] for n in ("nominal", "adaptive", "adaptive + TSH"))
    assert max(check["adaptive"][1:]) < 2e-3 and max(check["adaptive + TSH"][1:]) < 2e-3  # rad, 36-120 s
    assert min(check["nominal"]) > 0.02 and max(check["nominal"]) < 0.2  # rad: bounded, not regulated


def _scenario(tmp_path, failure: str, t_final: float = 8.0) -> str:
    text = EXAMPLE.read_text().split("[[failures]]")[0] + f"[[failures]]\ntime = 6.0\n{failure}\n"
    path = tmp_path / "s.toml"
    path.write_text(text + f"[simulation]\nt_final = {t_final}\n")
    return str(path)


def test_cli_simulates_the_transport_design_with_linear_keys(tmp_path) -> None:
    runner = CliRunner()
    path = _scenario(tmp_path, 'actuator = "t1"\nkind = "engine_out"\n[[failures]]\ntime = 6.5\nactuator = "e1"\n'
                     'kind = "lock"\nfraction = -0.2')  # fmt: skip
    res = runner.invoke(app, ["simulate", path, "--json"])
    assert res.exit_code == 0, res.output
    data = strict_json.loads(res.stdout)
    linear = resources.files("vadapt") / "examples" / "transport_failure3.toml"
    ref = strict_json.loads(runner.invoke(app, ["simulate", str(linear), "--json"]).stdout)
    assert set(data) == set(ref)
    assert set(data["saturated_fraction"]) == set(ref["saturated_fraction"])
    assert data["diverged"] is False and data["metrics_from"] == 6.0 and data["t_final"] == pytest.approx(8.0)


@pytest.mark.parametrize(
    ("failure", "key", "match"),
    [('actuator = "e3"\nkind = "lock"\nposition = 0.0', "failures[0].actuator", "no actuator 'e3'"),
     ('actuator = "e1"\nkind = "lock"\nposition = 0.5', "failures[0].position", "travel is"),
     ('actuator = "e1"\nkind = "engine_out"', "failures[0].kind", "cannot take kind 'engine_out'"),
     ('actuator = "t2"\nkind = "float"', "failures[0].kind", "cannot take kind 'float'"),
     ('actuator = "elevator"\nkind = "effectiveness"\neffectiveness = 0.5', "failures[0].actuator", "(3.1)")],
)  # fmt: skip
def test_cli_bad_failures_are_one_line_naming_the_key(tmp_path, failure: str, key: str, match: str) -> None:
    res = CliRunner().invoke(app, ["simulate", _scenario(tmp_path, failure), "--json"])
    assert res.exit_code == 2
    line = res.output.strip()
    assert "\n" not in line and f"key '{key}'" in line and match in line and "Traceback" not in line


def test_rlas_after_an_engine_out_predicts_the_linear_model_and_adds_information_on_jsbsim() -> None:
    """Theorem 2.2 on the linear prediction of failure 3: once the reference model has settled (24 s)
    the error follows the RLAS (skill above 0.99 on every state); on JSBSim the same RLAS, started
    from the flight, is worse (unmodelled bank angle, phugoid, nonlinearity)."""
    from vadapt.experiments.chapter5_jsbsim import CASES, fly, rlas_skill

    skill = rlas_skill(fly(CASES[2], ("adaptive",)))  # the RLAS is the adaptive loop's: only it is flown
    assert np.all(skill["linear"][-1] > 0.99)
    assert np.all(skill["JSBSim"][-1] < skill["linear"][-1])


def test_cli_transport_design_after_the_shared_aircraft_flew_an_engine_out(tmp_path) -> None:
    """Scenarios share one aircraft per flight condition: one that flew an engine out must not leave
    the next scenario's linear engine out undefined (it is read at trim)."""
    runner = CliRunner()
    path = _scenario(tmp_path, 'actuator = "t1"\nkind = "engine_out"')
    for _ in range(2):
        res = runner.invoke(app, ["simulate", path, "--json"])
        assert res.exit_code == 0, res.output


def test_cli_rlas_on_the_transport_design_converges_over_the_loops_slowest_mode() -> None:
    """The identified design's collective thrust barely moves alpha..r (the 5-state model holds the
    airspeed), so its adaptation is a mode of hours (RLAS time constant over 1e4 s): the fig 2-1 runs
    must cover five of them. At the example's 0.1 rad virtual rudder nothing saturates and the
    verdict is the modes' (the lightly damped oscillatory mode fails thesis-3.10, as on the linear
    transport); at the doublets' 0.3 rad held constant both rudder halves saturate, which the RLAS
    cannot describe: never a pass, and the reason names them."""
    runner = CliRunner()
    res = runner.invoke(app, ["rlas", str(EXAMPLE), "--json"])
    assert res.exit_code == 0, res.output
    data = strict_json.loads(res.stdout)
    assert data["delta_c"] == [0.0, 0.0, 0.0, 0.1] and data["converged"] is True
    assert data["saturated_inputs"] == [] and "reason" not in data["spec"]
    runs = data["runs"]
    assert runs[0]["slowest_tau_s"] > 1e4 and runs[-1]["t_final_s"] >= 5 * runs[0]["slowest_tau_s"]
    zetas = [m["zeta"] for m in data["modes"] if m["kind"] == "oscillatory"]
    assert data["spec"]["pass"] is False and min(zetas) < 0.35


def test_fly_refuses_a_loop_it_does_not_have() -> None:
    """A misspelt loop was skipped without a word, and its reader failed later on a bare KeyError."""
    from vadapt.errors import ModelError
    from vadapt.experiments.chapter5_jsbsim import CASES, fly

    with pytest.raises(ModelError, match="no loop named 'adaptve': the loops are 'nominal', 'fixed allocation'"):
        fly(CASES[2], ("adaptive", "adaptve"))
