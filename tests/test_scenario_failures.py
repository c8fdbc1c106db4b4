"""The actuator failure words, the same on every plant (docs/scenarios.md), read from scenario files."""

from __future__ import annotations

import numpy as np
import pytest

from vadapt.errors import VadaptError
from vadapt.scenario import parse_scenario


def _scenario(failure: dict, saturation: str = "rectangular") -> dict:
    """A two-input linear plant with limits u in [-0.5, 0.3] (first input) and [-1, 2] (second)."""
    plant = {"model": "linear", "A": [[-1.0, 0.0], [0.0, -2.0]], "B": [[1.0, 0.0], [0.0, 1.0]],
             "input_names": ["ail", "rud"], "Lambda": [1.0, 0.8], "saturation": saturation}  # fmt: skip
    if saturation != "none":
        plant |= {"u_min": [-0.5, -1.0], "u_max": [0.3, 2.0]}
    return {"plant": plant, "adaptive": {"Gamma": [1.0, 1.0, 1.0, 1.0], "Q": [1.0, 1.0]},
            "failures": [{"time": 2.0} | failure]}  # fmt: skip


@pytest.mark.parametrize(
    ("failure", "Lambda", "f"),
    [
        ({"actuator": "ail", "kind": "lock", "fraction": -0.4}, [0.0, 0.8], [-0.2, 0.0]),  # 0.4 of u_min
        ({"actuator": "ail", "kind": "lock", "position": 0.1}, [0.0, 0.8], [0.1, 0.0]),
        ({"actuator": "rud", "kind": "hardover"}, [1.0, 0.0], [0.0, 2.0]),  # stuck at u_max
        ({"actuator": "rud", "kind": "hardover", "fraction": -1}, [1.0, 0.0], [0.0, -1.0]),
        ({"actuator": "ail", "kind": "float"}, [0.0, 0.8], [0.0, 0.0]),
        ({"actuator": "rud", "kind": "effectiveness", "effectiveness": 0.25}, [1.0, 0.25], [0.0, 0.0]),
    ],
)
def test_actuator_failure_on_a_linear_plant(failure, Lambda, f):
    sc = parse_scenario(_scenario(failure))
    (event,) = sc.failures
    assert event.time == 2.0
    np.testing.assert_array_equal(event.Lambda, Lambda)
    np.testing.assert_allclose(event.f, f, rtol=0, atol=1e-15)
    before, after = sc.case.segments[0][1], sc.case.final_plant
    np.testing.assert_array_equal(after.A, before.A)  # an actuator failure leaves A alone


def test_actuator_failures_accumulate_with_earlier_ones():
    data = _scenario({"actuator": "ail", "kind": "float"})
    data["failures"].append({"time": 3.0, "actuator": "rud", "kind": "effectiveness", "effectiveness": 0.5})
    plant = parse_scenario(data).case.final_plant
    np.testing.assert_array_equal(plant.Lambda, [0.0, 0.5])


@pytest.mark.parametrize(
    ("failure", "saturation", "message"),
    [
        ({"actuator": "ail", "kind": "engine_out"}, "rectangular", "not an engine"),
        ({"actuator": "ail", "kind": "lock", "fraction": 0.5}, "none", "no finite travel limit"),
        ({"actuator": "ail", "kind": "lock", "position": 0.9}, "rectangular", "cannot lock at 0.9"),
        ({"actuator": "flap", "kind": "float"}, "rectangular", "unknown actuator 'flap'"),
        ({"actuator": "ail", "kind": "hardover", "fraction": 0.5}, "rectangular", "fraction = 1 or -1"),
        ({"actuator": "ail", "kind": "jam"}, "rectangular", "unknown failure kind 'jam'"),
    ],
)
def test_refused_actuator_failures(failure, saturation, message):
    with pytest.raises(VadaptError, match=message):
        parse_scenario(_scenario(failure, saturation))


def test_parameter_change_is_a_plain_value_with_its_memo_hidden():
    """The memo of ParameterChange.apply (the last plant and its failed plant) is no dataclass field:
    fields, asdict, replace, equality and pickling see the six parameters only, while a second
    apply to the same plant still returns the same failed plant object (the campaigns' reuse)."""
    import dataclasses
    import pickle

    import vadapt as va
    from vadapt.plants.failures import ParameterChange

    plant = va.linear_plant([[-1.0, 0.0], [0.0, -2.0]], [[1.0, 0.0], [0.0, 1.0]])
    fail = ParameterChange(5.0, Lambda=np.array([0.0, 1.0]), f=np.array([0.1, 0.0]), label="stuck")
    twin = ParameterChange(5.0, Lambda=np.array([0.0, 1.0]), f=np.array([0.1, 0.0]), label="stuck")
    failed = fail.apply(plant)
    assert fail.apply(plant) is failed  # remembered
    assert fail.apply(va.linear_plant([[-1.0, 0.0], [0.0, -2.0]], [[1.0, 0.0], [0.0, 1.0]])) is not failed
    assert fail.apply(plant) is not failed and fail.apply(plant).Lambda.tolist() == [0.0, 1.0]  # last plant only
    names = ["time", "A", "Lambda", "f", "d", "label"]
    assert [f.name for f in dataclasses.fields(fail)] == names
    assert list(dataclasses.asdict(fail)) == names
    assert "_applied" not in repr(fail)
    assert fail == twin and twin == fail  # applied or not
    assert fail != dataclasses.replace(fail, label="other") and fail != dataclasses.replace(fail, f=np.zeros(2))
    assert fail != ParameterChange(5.0, Lambda=np.array([0.0, 1.0]), label="stuck")  # f given vs not
    moved = dataclasses.replace(fail, time=6.0)
    assert moved.time == 6.0 and "_applied" not in vars(moved)
    assert moved.apply(plant).f.tolist() == [0.1, 0.0]
    back = pickle.loads(pickle.dumps(fail))
    assert back == fail and "_applied" not in vars(back)
    assert len(pickle.dumps(fail)) == len(pickle.dumps(twin))  # no plants in the pickle
    assert back.apply(plant).Lambda.tolist() == [0.0, 1.0]
    assert hash(ParameterChange(1.0, label="x")) == hash(ParameterChange(1.0, label="x"))
    assert hash(fail) == hash(twin) == hash(back)  # arrays hash by value, consistent with ==
    neg = ParameterChange(5.0, Lambda=[-0.0, 1], f=np.array([0.1, 0.0]), label="stuck")  # equal by array_equal
    assert neg == fail and hash(neg) == hash(fail)
    assert len({fail, twin, neg, moved}) == 2
