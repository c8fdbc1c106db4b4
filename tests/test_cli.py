"""The command line: JSON keys, one-line errors with exit code 2, scenario-file validation."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
import strict_json
from typer.testing import CliRunner

from vadapt.cli import app
from vadapt.errors import NotHurwitzError
from vadapt.experiments.chapter3 import example_path
from vadapt.scenario import load_scenario

runner = CliRunner()


def _run(*args: str):
    return runner.invoke(app, list(args))


def test_simulate_json_keys():
    res = _run("simulate", str(example_path()), "--json")
    assert res.exit_code == 0, res.output
    data = strict_json.loads(res.stdout)
    for key in ("diverged", "t_diverged", "t_final", "error_rms", "error_max", "error_final"):
        assert key in data
    assert data["diverged"] is False and data["t_final"] == pytest.approx(100.0)
    base = strict_json.loads(_run("simulate", str(example_path()), "--json", "--baseline").stdout)
    assert base["diverged"] is True and base["t_diverged"] > 0


def test_rlas_json_keys():
    data = strict_json.loads(_run("rlas", str(example_path()), "--json").stdout)
    assert {"gamma", "theta_xc", "eigenvalues", "modes", "spec"} <= set(data)
    assert data["spec"]["name"] == "thesis-3.10" and isinstance(data["spec"]["pass"], bool)
    assert {m["kind"] for m in data["modes"]} <= {"oscillatory", "first_order"}
    assert data["theta_xc_source"].startswith("iterated")
    over = strict_json.loads(_run("rlas", str(example_path()), "--json", "--theta-xc", "0,0").stdout)
    assert over["theta_xc"] == [0.0, 0.0]


def test_verify_json_windows():
    data = strict_json.loads(_run("verify", str(example_path()), "--json").stdout)
    assert [set(w) for w in data["windows"]] == [{"t1", "relative_mismatch", "skill"}] * len(data["windows"])
    for w in data["windows"]:  # per state, 1 - the RLAS's error / the reference model's (x = x_m)
        assert set(w["skill"]) == {"alpha", "q"}
        assert all(s <= 1.0 for s in w["skill"].values())


def _rlas_by_hand(sc, gamma_diag, Q, theta_xc, r_c):
    """The RLAS matrix (2.15) of a single-input scenario's failed plant, written out here with
    SciPy's Lyapunov solver: [[A_m + b lambda theta_xc, b lambda], [-gamma b_s^T P, 0]]."""
    import numpy as np
    from scipy.linalg import solve_continuous_lyapunov

    law = sc.loop.law
    plant = sc.failures[-1].apply(sc.loop.plant)
    A_m, B_m = law.reference.A_m, law.reference.B_m
    P = solve_continuous_lyapunov(A_m.T, -np.diag(Q))
    omega_mc = np.r_[-np.linalg.solve(A_m, B_m @ np.atleast_1d(r_c)), r_c, 1.0]
    gamma = float(omega_mc @ np.diag(gamma_diag) @ omega_mc)
    bl = (plant.B * plant.Lambda)[:, 0]
    n = A_m.shape[0]
    M = np.zeros((n + 1, n + 1))
    M[:n, :n] = A_m + np.outer(bl, theta_xc)
    M[:n, n] = bl
    M[n, :n] = -gamma * law.gains.B_s[:, 0] @ P
    return M, omega_mc


def test_verify_windows_match_an_rlas_propagated_by_hand():
    """Each window's mismatch is ||e_sim - e_rlas|| / ||e_sim|| with e_rlas = expm(M t) [e; delta_a]
    started from the simulated state (section 2.6), recomputed here from a separate simulation."""
    import numpy as np
    from scipy.linalg import expm

    from vadapt.control.commands import Constant
    from vadapt.control.nominal import ideal_gains
    from vadapt.sim.simulate import simulate

    data = strict_json.loads(_run("verify", str(example_path()), "--json").stdout)
    sc = load_scenario(example_path())
    law = sc.loop.law
    M, omega_mc = _rlas_by_hand(sc, np.diag(law.gains.Gamma_omega), np.diag(law.gains.Q), data["theta_xc"], 0.1)
    theta_star = ideal_gains(sc.failures[-1].apply(sc.loop.plant), law.reference, law.nominal)
    ds = simulate(sc.loop, Constant(0.1), list(sc.failures), t_final=25.0, dt=sc.dt, save="full").isel(scenario=0)
    t = ds.time.values
    e = (ds.x - ds.x_m).values
    assert [w["t1"] for w in data["windows"]] == [0.0, 1.0, 2.0, 5.0, 10.0, 20.0]
    for w in data["windows"]:
        k = np.flatnonzero((t >= w["t1"] - 1e-9) & (t <= w["t1"] + 5.0 + 1e-9))
        z0 = np.r_[e[k[0]], (ds.theta.values[k[0], 0] - theta_star[0]) @ omega_mc]
        e_rlas = np.array([(expm(M * (t[j] - t[k[0]])) @ z0)[:2] for j in k])
        mismatch = np.linalg.norm(e[k] - e_rlas) / np.linalg.norm(e[k])
        assert w["relative_mismatch"] == pytest.approx(mismatch, rel=1e-6, abs=1e-9)
    # the RLAS holds once the gains have settled (Theorem 2.2), not in the first seconds
    assert data["windows"][0]["relative_mismatch"] > 0.5 and data["windows"][-1]["relative_mismatch"] < 1e-4


def _write(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "s.toml"
    path.write_text(text)
    return path


BASE = Path(example_path()).read_text()


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (lambda s: s.replace("[adaptive]", "[adaptive]\ncolour = 1"), "unknown key 'adaptive.colour'"),
        (lambda s: s.replace("t_final = 100.0", 't_final = "long"'), "'simulation.t_final' must be"),
        (lambda s: s.replace("lambda_delta = 0.7", "lambda_delta = -0.7"), "lambda_delta = -0.7"),
        (lambda s: s.replace("Q = [2.0, 1.0]", "Q = [2.0, -1.0]"), "Q is not positive definite"),
        (lambda s: s.replace("dt = 0.005", "dt = 1.5"), "too coarse"),
        (lambda s: s.replace('kind = "square"', 'kind = "sine"'), "command.kind"),
        (lambda s: s.replace("seed = 3", "seed = -3"), "'command.seed' = -3 must be an integer >= 0"),
        (lambda s: s.replace("verify_t1 = [0.0, 1.0, 2.0, 5.0, 10.0, 20.0]", 'verify_t1 = ["a"]'), "rlas.verify_t1"),
        (
            lambda s: s.replace("[nominal]", "[nominal]\nK_x = [[1.0]]").replace('kind = "lq"', 'kind = "gains"'),
            "'nominal.K_x' has 1 numbers but must be 1x2",
        ),
        (lambda s: s + '\n[[failures]]\ntime = "late"\n', "'failures[1].time' must be"),
    ],
)
def test_bad_scenarios_give_one_line_errors(tmp_path, edit, message):
    path = _write(tmp_path, edit(BASE))
    res = _run("simulate", str(path))
    assert res.exit_code == 2
    assert message in res.output
    assert "Traceback" not in res.output
    assert len(res.output.strip().splitlines()) == 1


def test_installed_entry_point_prints_no_traceback(tmp_path):
    path = _write(tmp_path, BASE.replace("[plant]", "[plant]\nbogus = 2"))
    exe = Path(sys.executable).with_name("vadapt")
    proc = subprocess.run([str(exe), "simulate", str(path)], capture_output=True, text=True)
    assert proc.returncode == 2
    assert proc.stderr.startswith("error: ") and "Traceback" not in proc.stderr


def test_non_hurwitz_reference_in_file(tmp_path):
    text = BASE.replace("[adaptive]", "[reference]\nA_m = [[-1.0, 0.0], [0.0, 1.0]]\n\n[adaptive]")
    with pytest.raises(NotHurwitzError, match="not Hurwitz"):
        load_scenario(_write(tmp_path, text))


def _example(name: str) -> str:
    return str(Path(example_path()).with_name(name))


def test_chapter4_scenario_files_reproduce_the_claims():
    rect = strict_json.loads(_run("simulate", _example("chapter4_rectangular.toml"), "--json").stdout)
    ellip = strict_json.loads(_run("simulate", _example("chapter4_elliptical.toml"), "--json").stdout)
    assert rect["diverged"] is False and rect["error_final"] < 0.01
    assert ellip["diverged"] is True


def test_bounds_json_keys():
    data = strict_json.loads(_run("bounds", _example("chapter4_elliptical.toml"), "--json").stdout)
    assert data["theorem"] == "4.2" and isinstance(data["conditions_hold"], bool)
    for key in ("x_min", "x_max", "K_max_bar", "rho", "P_B", "a_0", "beta"):
        assert key in data
    assert data["V0"] == pytest.approx(30.0)  # ||Theta*||^2 / 0.5 with zero initial gains
    res = _run("bounds", _example("chapter4_rectangular.toml"))
    assert res.exit_code == 2 and "elliptical" in res.output
    table = _run("bounds", _example("chapter4_elliptical.toml"))  # a dimensionless example: no "state units"
    assert table.exit_code == 0, table.output
    assert "x_max" in table.output and "dimensionless" in table.output and "state units" not in table.output


def test_design_margin_is_the_spec_margin_of_its_own_gains():
    """The reported margin and modes follow from the returned Gamma, Q and theta_xc: the RLAS (2.15)
    built by hand, its eigenvalues, and the thesis-3.10 limits (zeta in [0.35, 1.35], omega_n in
    [0.653, 8.39] rad/s) as relative margins."""
    import numpy as np

    res = _run("design", str(example_path()), "--maxiter", "3", "--json")
    assert res.exit_code == 0, res.output
    data = strict_json.loads(res.stdout)
    d = data["design"]
    sc = load_scenario(example_path())
    M, _ = _rlas_by_hand(sc, d["Gamma_omega_diag"], d["Q_diag"], d["worst_corner"]["theta_xc"][0], 0.1)
    eig = np.linalg.eigvals(M)
    margins = []
    for lam in eig:
        if lam.imag > 1e-9:
            zeta, wn = -lam.real / abs(lam), abs(lam)
            margins += [zeta / 0.35 - 1, 1 - zeta / 1.35, wn / 0.653 - 1, 1 - wn / 8.39]
    assert d["margin"] == pytest.approx(min(margins), rel=1e-6)
    assert d["margin"] > 0  # a passing design, found in 3 generations
    key = lambda z: (z.real, z.imag)  # noqa: E731
    got = sorted((complex(*m["eigenvalue"]) for m in d["worst_modes"]), key=key)
    assert np.allclose(got, sorted((e for e in eig if e.imag >= -1e-12), key=key), rtol=1e-8)
    assert "verification" in data
    bad = _run("design", str(example_path()), "--range", "lambda_scale=a:b")
    assert bad.exit_code == 2 and "NAME=LO:HI" in bad.output


def test_trim_json_keys():
    data = strict_json.loads(_run("trim", "B747", "--mach", "0.3", "--altitude-m", "1000", "--json").stdout)
    assert {"alpha_rad", "elevator_rad", "throttle", "short_period", "modes"} <= set(data)
    assert set(data["short_period"]) == {"L_alpha", "L_q", "M_alpha", "M_q", "M_delta"}
    assert 0.12 < data["alpha_rad"] < 0.17  # about 8.6 deg, as measured before issue 5
    # (3.1): alpha_dot = -L_alpha alpha - L_q q maps rad/s to rad/s, so L_q has no unit
    assert data["units"]["short_period"]["L_q"] == "dimensionless"
    assert data["units"]["short_period"]["L_alpha"] == "1/s"
    table = _run("trim", "B747", "--mach", "0.3", "--altitude-m", "1000").output
    assert "{" not in table and "m/s" in table and "dimensionless" in table
    assert f"{data['alpha_rad']:.4f} rad" in table
    bad = _run("trim", "NoSuchPlane")
    assert bad.exit_code == 2 and "Traceback" not in bad.output


def test_jsbsim_scenario_severe_failure():
    path = _example("b747_severe.toml")
    ad = strict_json.loads(_run("simulate", path, "--json").stdout)
    nom = strict_json.loads(_run("simulate", path, "--json", "--baseline").stdout)
    assert ad["diverged"] is False and nom["diverged"] is True
    assert ad["error_final"] < 0.05
    assert ad["saturated_fraction"] == {"delta": 0.0}  # the law has no saturation
    res = strict_json.loads(_run("rlas", path, "--json", "--theta-xc", "0,0,0").stdout)
    assert "design model" in res["model"] and res["delta_c"] == [0.02]  # the largest doublet


def test_simulate_out_folder_is_checked_first(tmp_path):
    res = _run("simulate", str(example_path()), "--out", str(tmp_path / "missing" / "t.nc"))
    assert res.exit_code == 2 and "does not exist" in res.output


def test_rlas_on_multi_channel_scenarios():
    data = strict_json.loads(_run("rlas", _example("chapter4_rectangular.toml"), "--json").stdout)
    assert data["delta_c"] == [-1.0, 1.0]  # the scenario's command by default
    over = strict_json.loads(_run("rlas", _example("chapter4_rectangular.toml"), "--json", "--delta-c", "0.5,0").stdout)
    assert over["delta_c"] == [0.5, 0.0]
    bad = _run("rlas", _example("chapter4_rectangular.toml"), "--delta-c", "1")
    assert bad.exit_code == 2 and "needs 2" in bad.output


def test_simulate_out_carries_the_lyapunov_function(tmp_path):
    """With TSH and matched ideal gains V (4.20) never increases, saturation or not (V_dot = -e_u^T Q e_u)."""
    import numpy as np

    from vadapt.sim.simulate import load_trajectory

    path = tmp_path / "t.nc"
    assert _run("simulate", _example("chapter4_rectangular.toml"), "--out", str(path)).exit_code == 0
    ds = load_trajectory(str(path))
    V = ds.lyapunov[0].values
    assert V[0] == pytest.approx(30.0)  # ||Theta*||_F^2 / 0.5 with zero initial gains
    assert np.nanmax(np.diff(V)) <= 1e-9 * V[0]
    assert float(ds.saturated_fraction[0].max()) > 0.02  # the inputs did saturate


def test_design_prints_a_verdict_and_fails_when_no_design_meets_the_spec():
    """Without --json: tables and PASS; a spec nothing can meet (tau <= 0.05 s): exit 1 and why."""
    ok = _run("design", str(example_path()))
    assert ok.exit_code == 0, ok.output
    assert "PASS: every corner meets thesis-3.10" in ok.output and "<- best" in ok.output
    assert not ok.output.lstrip().startswith("{")  # a table, not JSON
    # tau <= 0.05 s needs every real root at or left of -20 1/s; the search reaches about -5 1/s
    bad = _run("design", str(example_path()), "--tau-max", "0.05", "--maxiter", "5", "--json")
    assert bad.exit_code == 1
    data = strict_json.loads(bad.stdout)
    assert data["verdict"]["pass"] is False and data["design"]["margin"] < 0
    assert "no design found meets thesis-3.10" in bad.output and "tau <= 0.05 s" in bad.output


LATERAL_SCENARIO = """
name = "lateral loop"
[plant]
model = "linear"
A = [[-0.1, 0.0, -1.0], [-5.0, -1.5, 0.3], [2.0, -0.05, -0.2]]
B = [[0.0], [1.5], [0.1]]
E = [[0.0], [1.0], [0.0]]
state_names = ["beta", "p", "r"]
[nominal]
kind = "lq"
Q_J = [1.0, 1.0, 1.0]
R_J = 1.0
feedforward = "none"
[adaptive]
Q = [1.0, 1.0, 1.0]
Gamma = [1.0, 1.0, 1.0, 1.0, 1.0]
[command]
kind = "step"
value = 0.1
time = 1.0
[[failures]]
time = 0.0
Lambda = [0.6]
[rlas]
theta_xc = [[0.0, 0.0, 0.0]]
"""


def test_rlas_refuses_a_short_period_spec_on_a_lateral_loop(tmp_path):
    """thesis-3.10 on a beta, p, r loop is refused (exit 2); a MIL-F-8785C lateral spec judges it;
    without a spec the modes come without a verdict."""
    path = tmp_path / "lateral.toml"
    path.write_text(LATERAL_SCENARIO)
    res = _run("rlas", str(path), "--json")  # no [rlas] spec: no spec applies, the modes only
    assert res.exit_code == 0 and strict_json.loads(res.stdout)["spec"] is None
    path.write_text(LATERAL_SCENARIO + 'spec = "thesis-3.10"\n')
    res = _run("rlas", str(path), "--json")
    assert res.exit_code == 2 and "needs the states alpha, q" in res.output
    path.write_text(LATERAL_SCENARIO + 'spec = "mil-f-8785c-lat-III-B1"\n')
    res = _run("rlas", str(path), "--json")
    assert res.exit_code == 0, res.output
    data = strict_json.loads(res.stdout)
    roles = sorted(m["role"] for m in data["spec"]["modes"])
    assert roles == ["dutch roll", "roll", "spiral"]
    # the Dutch roll row is judged against Table VI's class III, category B, level 1 minima
    dr = next(m for m, c in zip(data["modes"], data["spec"]["modes"], strict=True) if c["role"] == "dutch roll")
    expect = dr["zeta"] >= 0.08 and dr["zeta"] * dr["omega_n"] >= 0.15 and dr["omega_n"] >= 0.4
    assert next(c["pass"] for c in data["spec"]["modes"] if c["role"] == "dutch roll") is expect


def test_version_is_the_installed_distributions():
    from importlib.metadata import version

    res = _run("--version")
    assert res.exit_code == 0 and res.output.strip() == f"vadapt {version('vadapt')}"


def test_importing_the_figures_keeps_the_callers_backend():
    """A notebook's backend survives ``import vadapt.plotting``; only the CLI selects Agg."""
    code = ("import matplotlib; matplotlib.use('svg'); import vadapt.plotting, vadapt.campaign.report; "
            "print(matplotlib.get_backend())")  # fmt: skip
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert proc.stdout.strip() == "svg"


def test_the_tours_outputs_are_git_ignored():
    root = Path(__file__).resolve().parents[1]
    if not (root / ".git").exists():
        pytest.skip("not a git checkout")
    names = ["results/campaign.toml", "report.html", "worst.toml", "traj.nc"]
    proc = subprocess.run(["git", "-C", str(root), "check-ignore", *names], capture_output=True, text=True)
    assert sorted(proc.stdout.split()) == sorted(names)


def test_numbers_carry_the_states_units(tmp_path):
    """The short period's x = (alpha rad, q rad/s): the metrics, 2-norms of x - x_m over both, say
    so (they said "alpha: rad, q: rad/s", as if each had its own), and every variable of the netCDF
    trajectory (and time) has a units attribute."""
    from vadapt.sim.simulate import load_trajectory

    res = _run("simulate", str(example_path()))
    rms = next(line for line in res.output.splitlines() if "RMS of ||x - x_m||_2" in line)
    assert "(2-norm over (alpha rad, q rad/s))" in rms and "state units" not in res.output
    data = strict_json.loads(_run("simulate", str(example_path()), "--json").stdout)
    assert data["units"]["error_rms"] == data["units"]["error_max"] == "2-norm over (alpha rad, q rad/s)"
    path = tmp_path / "t.nc"
    assert _run("simulate", str(example_path()), "--out", str(path)).exit_code == 0
    ds = load_trajectory(str(path))
    assert ds.time.attrs["units"] == "s"
    assert all("units" in ds[v].attrs for v in ds.data_vars), [v for v in ds.data_vars if "units" not in ds[v].attrs]
    assert ds.x.attrs["units"] == "alpha: rad, q: rad/s" and ds.u.attrs["units"] == "rad"
    assert ds.state_units.values.tolist() == ["rad", "rad/s"]
    dimless = strict_json.loads(_run("simulate", _example("chapter4_rectangular.toml"), "--json").stdout)
    assert dimless["units"]["error_rms"] == "dimensionless"


def test_rlas_spec_option_gives_mil_f_8785c_verdicts():
    """Category A level 1: CAP = omega_n^2 / n_alpha >= 0.28, so omega_n >= sqrt(0.28 * 20) = 2.37 rad/s
    at n_alpha = 20 g/rad; the RLAS's 1.18 rad/s short-period-like mode fails it, thesis 3.10 passes it."""
    import math

    base = strict_json.loads(_run("rlas", str(example_path()), "--json").stdout)
    mil = strict_json.loads(
        _run("rlas", str(example_path()), "--json", "--spec", "mil-f-8785c-A1", "--n-alpha", "20").stdout
    )
    assert base["spec"]["name"] == "thesis-3.10" and base["spec"]["pass"] is True
    assert mil["spec"]["name"] == "mil-f-8785c-A1" and mil["spec"]["pass"] is False
    (osc,) = [m for m in mil["modes"] if m["kind"] == "oscillatory"]
    assert osc["omega_n"] < math.sqrt(0.28 * 20)
    assert f"{math.sqrt(0.28 * 20):.3g}" in mil["spec"]["modes"][0]["reason"]
    assert mil["units"] == base["units"] and base["units"]["omega_n"] == "rad/s" and base["units"]["tau"] == "s"
    assert base["units"]["theta_xc"] == ["rad/rad", "rad/(rad/s)"]  # rad of elevator per rad of alpha, per rad/s of q
    text = _run("rlas", str(example_path())).output
    assert "rad/s" in text and " s " in text and "(rad)" in text and "command units" not in text
    bad = _run("rlas", str(example_path()), "--spec", "mil-f-8785c-A1")
    assert bad.exit_code == 2 and "n_alpha" in bad.output


def test_rlas_says_which_zero_eigenvalues_it_left_out():
    """m = 1 with a nonzero B Lambda has no structural zero; the transport's 10 actuators span 5
    directions (rank 5), so 10 - 5 = 5 zero eigenvalues are structural and left out, and named so."""
    one = strict_json.loads(_run("rlas", str(example_path()), "--json").stdout)
    assert one["zero_modes"] == {"structural": 0, "left_out": 0, "beyond_structural": 0, "tolerance": 1e-9}
    path = str(example_path()).replace("short_period_severe", "transport_failure1")
    ten = strict_json.loads(_run("rlas", path, "--json").stdout)
    assert ten["zero_modes"] == {"structural": 5, "left_out": 5, "beyond_structural": 0, "tolerance": 1e-9}
    assert "left out: 5 zero eigenvalue(s)" in _run("rlas", path).output


def test_rlas_at_a_saturating_operating_point_never_passes():
    """The linear transport after the engine out at its default RLAS command (the doublets' 0.3 rad of
    virtual rudder, held) drives the throttles into their limits: the RLAS (2.15) has no limits, so
    the verdict fails and the reason names the saturated inputs and what to change."""
    path = str(example_path()).replace("short_period_severe", "transport_failure3")
    res = runner.invoke(app, ["rlas", path, "--json"])
    assert res.exit_code == 0, res.output
    data = strict_json.loads(res.stdout)
    assert data["converged"] is True and {"t1", "t2", "t3", "t4"} <= set(data["saturated_inputs"])
    assert data["spec"]["pass"] is False
    assert "saturates t1, t2, t3, t4" in data["spec"]["reason"] and "smaller delta_c" in data["spec"]["reason"]
    res = runner.invoke(app, ["rlas", path])
    assert "saturates t1" in res.stdout and "[rlas] delta_c" in " ".join(res.stdout.split())


def test_verify_windows_before_a_late_failure_have_no_skill(tmp_path):
    """The severe failure at 12 s: before it the loop follows x_m to rounding (|x - x_m| of about
    1e-17 on signals of order 0.1), so the windows at 0 and 5 s have no skill or mismatch (JSON null
    with the reason; the table says n/a), not the ratio of two rounding errors (about -1e15 before).
    The window at 15 s is a result: its skill is recomputed here from the trajectory."""
    text = BASE.replace("time = 0.0", "time = 12.0").replace(
        "verify_t1 = [0.0, 1.0, 2.0, 5.0, 10.0, 20.0]", "verify_t1 = [0.0, 5.0, 15.0]\ntheta_xc = [-2.262, 0.0829]"
    )
    path = _write(tmp_path, text)
    data = strict_json.loads(_run("verify", str(path), "--json").stdout)  # strict: a NaN would fail here
    assert data["last_failure_s"] == 12.0
    early, late = data["windows"][:2], data["windows"][2]
    for w in early:
        assert w["relative_mismatch"] is None and w["skill"] == {"alpha": None, "q": None}
        assert w["undefined"]["states"] == ["alpha", "q"] and "rounding" in w["undefined"]["reason"]
    assert "undefined" not in late and 0.5 < late["skill"]["alpha"] <= 1.0
    table = _run("verify", str(path)).stdout
    assert "n/a, n/a" in table and "x = x_m to rounding" in table and "before the last failure" in table
    # the late window's skill from the trajectory: 1 - ||e - e_rlas|| / ||e||, the RLAS written out here
    import numpy as np
    from scipy.linalg import expm

    from vadapt.control.commands import Constant
    from vadapt.control.nominal import ideal_gains
    from vadapt.sim.simulate import simulate

    sc = load_scenario(path)
    law = sc.loop.law
    M, omega_mc = _rlas_by_hand(sc, np.diag(law.gains.Gamma_omega), np.diag(law.gains.Q), data["theta_xc"], 0.1)
    theta_star = ideal_gains(sc.failures[-1].apply(sc.loop.plant), law.reference, law.nominal)
    ds = simulate(sc.loop, Constant(0.1), list(sc.failures), t_final=20.0, dt=sc.dt).isel(scenario=0)
    t, e = ds.time.values, (ds.x - ds.x_m).values
    k = np.flatnonzero((t >= 15.0 - 1e-9) & (t <= 20.0 + 1e-9))
    z0 = np.r_[e[k[0]], (ds.theta.values[k[0]] - theta_star[0]) @ omega_mc]
    e_rlas = np.array([(expm(M * (t[j] - t[k[0]])) @ z0)[:2] for j in k])
    skill = 1.0 - np.linalg.norm(e[k] - e_rlas, axis=0) / np.linalg.norm(e[k], axis=0)
    assert [late["skill"]["alpha"], late["skill"]["q"]] == pytest.approx(skill.tolist(), rel=1e-6)
    assert np.abs(e[t < 12.0]).max() < 1e-15  # the premise: x = x_m to rounding before the failure
