"""Flying-qualities specs: relative margins derived by hand, infinite limits, verdicts against the intervals."""

from __future__ import annotations

import numpy as np
import pytest

from vadapt.analysis.flying_qualities import ModeSpec, get_spec
from vadapt.analysis.modes import modal_table
from vadapt.errors import ScenarioError


def _modes(zeta: float, omega_n: float, *real: float):
    """Modes of a pair (``zeta``, ``omega_n`` rad/s) and real roots ``real`` (1/s)."""
    return modal_table(np.r_[np.roots([1.0, 2 * zeta * omega_n, omega_n**2]), real])


def _values(spec: ModeSpec, modes) -> dict[tuple[int, str], float]:
    return {(m.mode, m.limit): m.value for m in spec.margins(modes)}


def test_margins_by_hand_thesis_3_10():
    """zeta 0.5, omega_n 2 rad/s and tau 4 s against (3.10) with tau_max = 2 s."""
    spec = get_spec("thesis-3.10", tau_max=2.0)
    modes = _modes(0.5, 2.0, -0.25)  # slowest first: the real root (|lambda| 0.25), then the pair
    assert [md.kind for md in modes] == ["first_order", "oscillatory"]
    hand = {
        (0, "tau <= 2 s"): -0.5,  # sigma tau_max - 1 = 0.25 * 2 - 1
        (1, "zeta >= 0.35"): 3 / 7,  # 0.5 / 0.35 - 1
        (1, "zeta <= 1.35"): 17 / 27,  # 1 - 0.5 / 1.35
        (1, "omega_n >= 0.653 rad/s"): 1347 / 653,  # 2 / 0.653 - 1
        (1, "omega_n <= 8.39 rad/s"): 639 / 839,  # 1 - 2 / 8.39
    }
    got = _values(spec, modes)
    assert got.keys() == hand.keys()
    for key, value in hand.items():
        assert got[key] == pytest.approx(value, rel=1e-12), key
    assert spec.margin(modes) == pytest.approx(-0.5)
    verdict = spec.check(modes)
    assert not verdict["pass"] and [r["pass"] for r in verdict["modes"]] == [False, True]
    assert verdict["modes"][1]["margin"] == pytest.approx(3 / 7)


def test_infinite_limits_are_no_constraint():
    """MIL-F-8785C level 3 has no upper limits: only the finite ones give (finite) margins."""
    spec = get_spec("mil-f-8785c-A3", n_alpha=25.0)  # zeta >= 0.15; CAP >= 0.16: omega_n >= 2 rad/s
    assert spec.zeta_max == np.inf and spec.omega_max == np.inf and spec.tau_max == np.inf
    modes = _modes(0.3, 4.0, -2.0)
    hand = {(1, "zeta >= 0.15"): 1.0, (1, "omega_n >= 2 rad/s"): 1.0}  # 0.3 / 0.15 - 1, 4 / 2 - 1
    got = _values(spec, modes)
    assert got.keys() == hand.keys() and all(np.isfinite(v) for v in got.values())
    for key, value in hand.items():
        assert got[key] == pytest.approx(value, rel=1e-12), key
    verdict = spec.check(modes)
    assert verdict["pass"] and verdict["modes"][0]["margin"] is None  # the real root: no limit applies
    # without tau_max an unstable real root is still a failure, and says so
    unstable = _modes(0.3, 4.0, 0.5)
    assert _values(spec, unstable)[(0, "stable")] == -1.0
    assert not spec.check(unstable)["pass"] and spec.check(unstable)["modes"][0]["reason"] == "unstable"


def test_unstable_pair_margin_below_minus_one():
    spec = get_spec("thesis-3.10")
    got = _values(spec, _modes(-0.1, 3.0))
    assert got[(0, "zeta >= 0.35")] == pytest.approx(-0.1 / 0.35 - 1) and got[(0, "zeta >= 0.35")] < -1


@pytest.mark.parametrize(("name", "tau_max"), [("thesis-3.10", 2.0), ("thesis-3.10", None), ("mil-f-8785c-B3", None)])
def test_verdict_is_the_interval_test(name, tau_max):
    """``check`` (all margins >= 0) agrees with the limits read as intervals, on random mode sets."""
    spec = get_spec(name, n_alpha=20.0, tau_max=tau_max)
    rng = np.random.default_rng(0)
    for _ in range(300):
        zeta, wn, sigma = rng.uniform(-0.2, 2.5), rng.uniform(0.1, 12.0), rng.uniform(-0.5, 3.0)
        modes = _modes(zeta, wn, -sigma)
        if not any(md.kind == "oscillatory" for md in modes):
            continue  # zeta >= 1: two real roots
        inside = (
            spec.zeta_min <= zeta <= spec.zeta_max
            and spec.omega_min <= wn <= spec.omega_max
            and sigma > 0
            and 1 / sigma <= spec.tau_max
        )
        assert spec.check(modes)["pass"] == inside, (zeta, wn, sigma)
        assert (spec.margin(modes) >= 0) == inside


def test_malformed_limits_are_refused():
    with pytest.raises(ScenarioError, match="zeta limits"):
        ModeSpec("bad", zeta_min=0.5, zeta_max=0.3, omega_min=1.0, omega_max=2.0)
    with pytest.raises(ScenarioError, match="tau_max"):
        get_spec("thesis-3.10", tau_max=0.0)


# --- lateral-directional requirements (MIL-F-8785C 3.3.1) and picking modes by axis ---------------


def _lateral_modes(zeta: float, omega_n: float, roll: float, spiral: float):
    """A Dutch roll pair (``zeta``, ``omega_n`` rad/s), a roll root and a spiral root (1/s)."""
    return _modes(zeta, omega_n, roll, spiral)


def test_lateral_margins_by_hand():
    """Dutch roll zeta 0.12, omega_n 1.5 rad/s; roll tau 0.5 s; spiral diverging at 0.05 1/s.

    Class III, category B, level 1 (Tables VI-VIII): zeta_d >= 0.08, zeta_d omega_nd >= 0.15 rad/s,
    omega_nd >= 0.4 rad/s, tau_R <= 1.4 s, spiral time to double >= 20 s. Here ln 2 / 0.05 = 13.86 s.
    """
    spec = get_spec("mil-f-8785c-lat-III-B1")
    modes = _lateral_modes(0.12, 1.5, -2.0, 0.05)
    values = {m.limit: m.value for m in spec.margins(modes)}
    hand = {
        "Dutch roll zeta >= 0.08": 0.12 / 0.08 - 1,
        "Dutch roll zeta_omega_n >= 0.15 rad/s": 0.18 / 0.15 - 1,
        "Dutch roll omega_n >= 0.4 rad/s": 1.5 / 0.4 - 1,
        "roll mode tau <= 1.4 s": 2.0 * 1.4 - 1,
        "spiral time to double >= 20 s": np.log(2) / 0.05 / 20 - 1,
    }
    assert values == pytest.approx(hand, rel=1e-9)
    verdict = spec.check(modes)
    assert verdict["pass"] is False
    assert {r["role"]: r["pass"] for r in verdict["modes"]} == {"dutch roll": True, "roll": True, "spiral": False}
    # category A, level 1 (class III): spiral >= 12 s passes, but zeta_d >= 0.19 and zeta_d omega_nd >= 0.35 fail
    a1 = {m.limit: m.value for m in get_spec("mil-f-8785c-lat-III-A1").margins(modes)}
    assert a1["spiral time to double >= 12 s"] == pytest.approx(np.log(2) / 0.05 / 12 - 1)
    assert a1["Dutch roll zeta >= 0.19"] == pytest.approx(0.12 / 0.19 - 1)
    assert a1["Dutch roll zeta_omega_n >= 0.35 rad/s"] == pytest.approx(0.18 / 0.35 - 1)
    # class IV, category A, level 1: omega_nd >= 1 rad/s and tau_R <= 1 s; a stable spiral always passes
    iv = {m.limit: m.value for m in get_spec("mil-f-8785c-lat-IV-A1").margins(_lateral_modes(0.3, 0.8, -0.8, -0.01))}
    assert iv == pytest.approx({"Dutch roll zeta >= 0.19": 0.3 / 0.19 - 1, "Dutch roll zeta_omega_n >= 0.35 rad/s":
                                0.24 / 0.35 - 1, "Dutch roll omega_n >= 1 rad/s": 0.8 - 1,
                                "roll mode tau <= 1 s": 0.8 - 1})  # fmt: skip


def test_lateral_spec_table_values():
    """Level 2 and 3 rows of Tables VI-VIII and class-dependent level 1 rows (category C)."""
    l2 = get_spec("mil-f-8785c-lat-I-C2")
    row = lambda sp: (sp.zeta_min, sp.zeta_omega_min, sp.omega_min, sp.tau_roll_max, sp.t_double_min)  # noqa: E731
    assert row(l2) == (0.02, 0.05, 0.4, 1.4, 8.0)
    l3 = get_spec("mil-f-8785c-lat-III-B3")
    assert row(l3) == (0.0, 0.0, 0.4, 10.0, 4.0)
    c_heavy, c_light = get_spec("mil-f-8785c-lat-III-C1"), get_spec("mil-f-8785c-lat-IV-C1")
    assert (c_heavy.zeta_omega_min, c_heavy.omega_min, c_heavy.tau_roll_max) == (0.10, 0.4, 1.4)
    assert (c_light.zeta_omega_min, c_light.omega_min, c_light.tau_roll_max) == (0.15, 1.0, 1.0)
    for bad in ("mil-f-8785c-lat-V-A1", "mil-f-8785c-lat-III-D1", "mil-f-8785c-lat-III-A4", "mil-f-8785c-lat-A1"):
        with pytest.raises(ScenarioError, match="lateral"):
            get_spec(bad)


def test_a_spec_is_refused_on_a_loop_without_its_states():
    """thesis-3.10 (short period) on a beta, p, r loop: an error, not a verdict; and the reverse."""
    from vadapt.analysis.flying_qualities import select_modes

    A = np.diag([-1.0, -2.0, -3.0])
    with pytest.raises(ScenarioError, match=r"needs the states alpha, q.*mil-f-8785c-lat"):
        select_modes(get_spec("thesis-3.10"), A, 3, ("beta", "p", "r"))
    with pytest.raises(ScenarioError, match="needs the states beta, p, r"):
        select_modes(get_spec("mil-f-8785c-lat-III-B1"), A[:2, :2], 2, ("alpha", "q"))


def test_modes_are_picked_by_axis_on_a_coupled_loop():
    """States alpha, q, beta, p, r: a short-period pair (zeta 0.6, omega_n 2 rad/s) and a lateral set
    (Dutch roll zeta 0.1, omega_n 1.2 rad/s; roll -1.5 1/s) with weak cross-coupling (1e-3): each spec
    sees exactly its own axis's modes."""
    from vadapt.analysis.flying_qualities import select_modes

    def companion(zeta, wn):
        return np.array([[0.0, 1.0], [-(wn**2), -2 * zeta * wn]])

    A = np.zeros((5, 5))
    A[:2, :2] = companion(0.6, 2.0)
    A[2:4, 2:4] = companion(0.1, 1.2)
    A[4, 4] = -1.5
    A[0, 2] = A[3, 1] = A[4, 0] = 1e-3
    names = ("alpha", "q", "beta", "p", "r")
    sp = select_modes(get_spec("thesis-3.10"), A, 5, names)
    lat = select_modes(get_spec("mil-f-8785c-lat-III-B1"), A, 5, names)
    assert [(md.kind, round(md.zeta or 0, 3), round(md.omega_n or 0, 3)) for md in sp] == [("oscillatory", 0.6, 2.0)]
    lateral = sorted((md.kind, round(md.zeta or md.tau, 3)) for md in lat)
    assert lateral == [("first_order", 0.667), ("oscillatory", 0.1)]


def test_mil_f_8785c_frequency_floors_of_figs_1_and_3():
    """MIL-F-8785C 3.2.2.1.1: fig 1 (Category A) draws omega_n >= 1.0 rad/s at Level 1 and 0.6 at
    Level 2 below the CAP band; fig 3 (Category C) 0.87 / 0.6 rad/s for classes I, II-C, IV and
    0.7 / 0.4 for II-L, III; fig 2 (Category B) none. At n/alpha = 1.5 g/rad the CAP bounds alone
    give sqrt(0.28 * 1.5) = 0.648 rad/s (A1), sqrt(0.16 * 1.5) = 0.490 (A2, C1), sqrt(0.096 * 1.5)
    = 0.379 (C2), all below the floors, and sqrt(0.085 * 1.5) = 0.357 rad/s (B1)."""
    n_alpha = 1.5
    floors = {"A1": 1.0, "A2": 0.6, "C1": 0.87, "C2": 0.6, "III-C1": 0.7, "II-L-C2": 0.4, "IV-C1": 0.87}
    cap = {"A1": 0.28, "A2": 0.16, "C1": 0.16, "C2": 0.096, "III-C1": 0.16, "II-L-C2": 0.096, "IV-C1": 0.16}
    for name, floor in floors.items():
        assert np.sqrt(cap[name] * n_alpha) < floor  # the floor binds at this n/alpha
        spec = get_spec(f"mil-f-8785c-{name}", n_alpha=n_alpha)
        assert spec.name == f"mil-f-8785c-{name}" and spec.omega_min == floor
        inside_cap_band = _modes(0.7, 0.5 * (floor + np.sqrt(cap[name] * n_alpha)))
        verdict = spec.check(inside_cap_band)
        assert not verdict["pass"], name  # CAP met, floor not: the specification fails it
        reason = verdict["modes"][0]["reason"]
        assert f"minimum frequency {floor:g} rad/s" in reason and "rad/s" in reason, reason
        assert spec.check(_modes(0.7, floor))["pass"]  # the band edge is inclusive
    # Category B has no floor: the CAP bound is the limit
    b1 = get_spec("mil-f-8785c-B1", n_alpha=n_alpha)
    assert b1.omega_min == pytest.approx(np.sqrt(0.085 * n_alpha), rel=1e-12)
    assert b1.check(_modes(0.7, 0.36))["pass"] and not b1.check(_modes(0.7, 0.35))["pass"]
    # where the CAP bound is above the floor it still rules: A1 at 20 g/rad, sqrt(5.6) = 2.37 rad/s
    assert get_spec("mil-f-8785c-A1", n_alpha=20.0).omega_min == pytest.approx(np.sqrt(5.6), rel=1e-12)
    with pytest.raises(ScenarioError, match="class"):
        get_spec("mil-f-8785c-V-C1", n_alpha=3.0)


def _rlas_with_a_zero_mode():
    """An RLAS-shaped matrix ``[[A, B Lambda], [C, 0]]`` (states alpha, q; m = 2 inputs) built by hand:
    ``A = diag(-2, 0)``, ``B Lambda = [[1, 1], [0, 0]]`` (rank 1: one structural zero, ``delta_a``
    along ``[1, -1]``), ``C = [[-2, 0], [-2, 0]]``. With ``d = delta_1 + delta_2``, ``e_1' = -2 e_1 + d``
    and ``d' = -4 e_1``: ``s^2 + 2 s + 4``, a pair with zeta 0.5 and omega_n 2 rad/s that meets (3.10).
    The column of ``q`` is zero: ``q`` is a second zero eigenvalue, a mode that does not decay."""
    from vadapt.analysis.rlas import RLAS

    matrix = np.array([[-2.0, 0, 1, 1], [0, 0, 0, 0], [-2, 0, 0, 0], [-2, 0, 0, 0]])
    return RLAS(matrix, 1.0, np.zeros(1), np.zeros(3), np.zeros((2, 2)), 2, ("alpha", "q"), ("de1", "de2"))


def test_a_zero_mode_beyond_the_structural_ones_fails_the_spec():
    from vadapt.analysis.flying_qualities import select_modes
    from vadapt.analysis.modes import near_zero

    model = _rlas_with_a_zero_mode()
    assert model.structural_zeros == 1 and near_zero(model.eigenvalues) == 2
    spec = get_spec("thesis-3.10")
    # every zero eigenvalue left out (the old behaviour): the pair alone passes, silently
    assert spec.check(modal_table(model.eigenvalues))["pass"]
    modes = select_modes(spec, model.matrix, model.n, model.state_names, structural_zeros=model.structural_zeros)
    assert [md.kind for md in modes] == ["zero", "oscillatory"] and model.judged_modes == modes
    pair = modes[1]
    assert pair.zeta == pytest.approx(0.5, rel=1e-9) and pair.omega_n == pytest.approx(2.0, rel=1e-9)
    verdict = spec.check(modes)
    assert not verdict["pass"] and [r["pass"] for r in verdict["modes"]] == [False, True]
    assert "does not decay" in verdict["modes"][0]["reason"] and "1/s" in verdict["modes"][0]["reason"]
    assert spec.margin(modes) == -1.0
    lateral = get_spec("mil-f-8785c-lat-III-B1")  # every spec fails a zero mode, the lateral ones too
    assert lateral.margins(modes[:1]) == [(0, "stable", "decays (|lambda| >= 1e-09 1/s)", -1.0)]
    assert lateral.check(modes[:1])["modes"][0]["role"] == "zero"
    # with both zeros structural (say, B Lambda of rank 0) nothing is left to flag
    assert spec.check(select_modes(spec, model.matrix, 2, ("alpha", "q"), structural_zeros=2))["pass"]


@pytest.mark.parametrize("failure", [1, 2, 3])
def test_transport_rlas_zero_eigenvalues_are_the_structural_ones(failure):
    """On the chapter-5 transport every zero RLAS eigenvalue is one of the ``m - rank(B Lambda)``
    structural ones (none is flagged), and those are ``m`` less the rank of the failed plant's ``B Lambda``."""
    import vadapt as va
    from vadapt.analysis.modes import near_zero

    sc = va.load_scenario(va.example(f"transport_failure{failure}"))
    model = va.rlas(sc.case, list(sc.rlas.delta_c))
    plant = sc.case.final_plant
    b_lambda = plant.B * plant.Lambda  # Lambda: the diagonal, one effectiveness per input
    assert model.structural_zeros == b_lambda.shape[1] - np.linalg.matrix_rank(b_lambda)
    assert near_zero(model.eigenvalues) == model.structural_zeros
    assert all(md.kind != "zero" for md in model.judged_modes)
