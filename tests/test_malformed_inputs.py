"""Malformed inputs, generated here: each is exit code 2, one line on stderr naming the key or the
file, no traceback. Requests over a limit are refused before they start, and the limit is an option.
``--json`` output is parsed with a strict parser (no NaN, no Infinity)."""

from __future__ import annotations

from pathlib import Path

import pytest
import strict_json
from typer.testing import CliRunner

from vadapt.cli import app
from vadapt.experiments.chapter3 import example_path

runner = CliRunner()
BASE = Path(example_path()).read_text()
CAMPAIGN = f"""
name = "bad inputs"
scenario = "{example_path()}"
seed = 1
samples = 2

[set]
"simulation.t_final" = 4.0

[space]
"failures.0.lambda_alpha" = {{ uniform = [-1.0, 0.0] }}

[specs.divergence]
kind = "divergence"
"""


def one_line_error(res, *names: str, code: int = 2) -> str:
    """The error line of ``res``, checked: exit ``code``, one line, no traceback, ``names`` in it."""
    assert res.exit_code == code, res.output
    assert not isinstance(res.exception, Exception) or isinstance(res.exception, SystemExit), res.exception
    assert "Traceback" not in res.output
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), res.stderr
    for name in names:
        assert name in lines[0], lines[0]
    return lines[0]


def scenario(tmp_path: Path, text: str | bytes, name: str = "s.toml") -> str:
    path = tmp_path / name
    path.write_bytes(text if isinstance(text, bytes) else text.encode())
    return str(path)


def nested(levels: int) -> str:
    return "[" * levels + "0.0" + "]" * levels


def setting(key: str, value: str) -> str:
    """The example with ``[simulation]`` / ``[rlas]`` / ``[command]`` key ``key`` set to ``value``."""
    section, _, name = key.partition(".")
    lines = BASE.splitlines()
    start = lines.index(f"[{section}]")
    for i in range(start + 1, len(lines)):
        if lines[i].startswith("["):
            break
        if lines[i].split("=")[0].strip() == name:
            lines[i] = f"{name} = {value}"
            return "\n".join(lines) + "\n"
    lines.insert(start + 1, f"{name} = {value}")
    return "\n".join(lines) + "\n"


# (scenario text, the key or phrase the message must name); each goes through every command below
BAD_SCENARIOS = {
    "t_final nan": (setting("simulation.t_final", "nan"), "'simulation.t_final'"),
    "t_final inf": (setting("simulation.t_final", "inf"), "'simulation.t_final'"),
    "t_final negative": (setting("simulation.t_final", "-5.0"), "'simulation.t_final'"),
    "t_final zero": (setting("simulation.t_final", "0.0"), "'simulation.t_final'"),
    "dt nan": (setting("simulation.dt", "nan"), "'simulation.dt'"),
    "dt zero": (setting("simulation.dt", "0.0"), "'simulation.dt'"),
    "divergence_bound nan": (setting("simulation.divergence_bound", "nan"), "'simulation.divergence_bound'"),
    "divergence_bound negative": (setting("simulation.divergence_bound", "-0.01"), "'simulation.divergence_bound'"),
    "save_every zero": (setting("simulation.save_every", "0"), "'simulation.save_every'"),
    "save_every over the horizon": (setting("simulation.save_every", "20001"), "'simulation.save_every' = 20001"),
    "amplitude nan": (setting("command.amplitude", "nan"), "'command.amplitude'"),
    "period below two steps": (setting("command.period", "0.001"), "'command.period'"),
    "Gamma string": (
        BASE.replace("Gamma = [100.0, 100.0, 100.0, 1.0]", 'Gamma = ["100", 100, 100, 1]'),
        "'adaptive.Gamma'",
    ),
    "Q nan": (BASE.replace("Q = [2.0, 1.0]\nGamma", "Q = [2.0, nan]\nGamma"), "'adaptive.Q'"),
    "failure after t_final": (BASE.replace("time = 0.0", "time = 1e6"), "'failures[0].time'"),
    "failure before 0": (BASE.replace("time = 0.0", "time = -1.0"), "'failures[0].time'"),
    "verify_window negative": (setting("rlas.verify_window", "-2.0"), "'rlas.verify_window'"),
    "verify_t1 negative": (setting("rlas.verify_t1", "[-1.0, 2.0]"), "'rlas.verify_t1'"),
    "x0 nested 20": (
        BASE.replace('model = "short_period"', f'model = "short_period"\nx0 = {nested(20)}'),
        "nested more than",
    ),
    "x0 nested 1000": (
        BASE.replace('model = "short_period"', f'model = "short_period"\nx0 = {nested(1000)}'),
        "nested more than",
    ),
    "non-UTF-8": (BASE.replace("thesis 3.4)", "caf\xe9)").encode("latin-1"), "not UTF-8"),
    "t_final 1e9": (setting("simulation.t_final", "1e9"), "--max-steps"),
}


@pytest.mark.parametrize("command", ["simulate", "rlas", "verify"])
@pytest.mark.parametrize("case", list(BAD_SCENARIOS))
def test_bad_scenario_is_one_line_error(tmp_path, command, case):
    text, name = BAD_SCENARIOS[case]
    path = scenario(tmp_path, text)
    line = one_line_error(runner.invoke(app, [command, path, "--json"]), name)
    if case in ("non-UTF-8", "x0 nested 1000"):
        assert path in line  # the file is named


@pytest.mark.filterwarnings("error::RuntimeWarning")  # the overflow is refused in one line, not warned of first
def test_huge_command_is_one_line_error(tmp_path):
    path = scenario(tmp_path, setting("command.amplitude", "1e300"))
    one_line_error(runner.invoke(app, ["simulate", path, "--json"]), "command", "largest channel")


def linear_plant(n: int) -> str:
    """A stable diagonal ``n``-state plant with one input and a fixed-gain reference model."""
    rows = ", ".join("[" + ", ".join("-1.0" if i == j else "0.0" for j in range(n)) + "]" for i in range(n))
    ones = ", ".join("[1.0]" for _ in range(n))
    return (f"[plant]\nA = [{rows}]\nB = [{ones}]\n\n[adaptive]\nenabled = false\n\n"
            "[command]\nkind = \"constant\"\nvalue = 0.0\n\n[simulation]\nt_final = 1.0\n")  # fmt: skip


def test_state_limit_is_an_option(tmp_path):
    path = scenario(tmp_path, linear_plant(3))
    one_line_error(runner.invoke(app, ["--max-states", "2", "simulate", path, "--json"]), "'plant.A'", "--max-states")
    res = runner.invoke(app, ["simulate", path, "--json"])
    assert res.exit_code == 0, res.output
    assert strict_json.loads(res.stdout)["diverged"] is False
    big = scenario(tmp_path, linear_plant(300), "big.toml")  # refused at once, before any compile or solve
    one_line_error(runner.invoke(app, ["simulate", big, "--json"]), "'plant.A'", "300 states", "--max-states")


def test_step_limit_is_an_option(tmp_path):
    path = scenario(tmp_path, setting("simulation.t_final", "20.0"))  # 4000 steps
    one_line_error(runner.invoke(app, ["--max-steps", "1000", "simulate", path, "--json"]), "--max-steps",
                   "'simulation.t_final'")  # fmt: skip
    res = runner.invoke(app, ["--max-steps", "5000", "simulate", path, "--json"])
    assert res.exit_code == 0, res.output
    one_line_error(runner.invoke(app, ["--max-steps", "-1", "simulate", path]), "--max-steps")


def test_memory_limit_of_a_saved_trajectory(tmp_path):
    path = scenario(tmp_path, BASE)
    out = tmp_path / "traj.nc"
    one_line_error(runner.invoke(app, ["--max-memory-gb", "1e-6", "simulate", path, "--out", str(out)]),
                   "--max-memory-gb", "GB")  # fmt: skip
    assert not out.exists()


def test_output_paths(tmp_path):
    path = scenario(tmp_path, BASE)
    one_line_error(runner.invoke(app, ["simulate", path, "--out", str(tmp_path)]), "--out", "folder")
    one_line_error(runner.invoke(app, ["simulate", path, "--out", str(tmp_path / "no" / "t.nc")]), "--out")


# ---- campaigns -------------------------------------------------------------------------------


def campaign(tmp_path: Path, text: str, base: str | bytes | None = None) -> str:
    if base is not None:
        scenario(tmp_path, base, "base.toml")
        text = text.replace(f'scenario = "{example_path()}"', 'scenario = "base.toml"')
    return scenario(tmp_path, text, "c.toml")


BAD_CAMPAIGNS = {
    "base not UTF-8": (CAMPAIGN, BAD_SCENARIOS["non-UTF-8"][0], "base.toml"),
    "base nested": (CAMPAIGN, BAD_SCENARIOS["x0 nested 1000"][0], "base.toml"),
    "campaign nested": (CAMPAIGN.replace("[space]", f'"plant.x0" = {nested(1000)}\n[space]'), None, "c.toml"),
    "set dt zero": (CAMPAIGN.replace("[set]", '[set]\n"simulation.dt" = 0.0'), None, "'simulation.dt'"),
    "set t_final nan": (CAMPAIGN.replace("= 4.0", "= nan"), None, "'simulation.t_final'"),
    "seed negative": (CAMPAIGN.replace("seed = 1", "seed = -1"), None, "'seed'"),
    "chunk zero": (CAMPAIGN + "\n[run]\nchunk = 0\n", None, "'run.chunk'"),
    "sample_dt nan": (CAMPAIGN + "\n[run]\nsample_dt = nan\n", None, "'run.sample_dt'"),
    "samples 1e8": (CAMPAIGN.replace("samples = 2", "samples = 100000000"), None, "--max-memory-gb"),
    "uniform string": (CAMPAIGN.replace("[-1.0, 0.0]", '["-1.0", 0.0]'), None, "uniform"),
}


@pytest.mark.parametrize("case", list(BAD_CAMPAIGNS))
def test_bad_campaign_is_one_line_error(tmp_path, case):
    text, base, name = BAD_CAMPAIGNS[case]
    path = campaign(tmp_path, text, base)
    out = tmp_path / "results"
    one_line_error(runner.invoke(app, ["campaign", "run", path, "--out", str(out)]), name)
    assert not out.exists()  # nothing written for a refused campaign
    if case != "samples 1e8":
        one_line_error(runner.invoke(app, ["campaign", "search", path, "--spec", "divergence", "--budget", "4",
                                           "--out", str(tmp_path / "w.toml")]), name)  # fmt: skip


def test_campaign_out_and_scheduler(tmp_path):
    path = campaign(tmp_path, CAMPAIGN)
    afile = tmp_path / "a_file"
    afile.write_text("mine")
    one_line_error(runner.invoke(app, ["campaign", "run", path, "--out", str(afile)]), "--out")
    assert afile.read_text() == "mine"
    for address in ("notaurl", "http://127.0.0.1:1", "tcp://127.0.0.1:notaport"):
        one_line_error(runner.invoke(app, ["campaign", "run", path, "--out", str(tmp_path / "r"),
                                           "--scheduler", address]), "--scheduler")  # fmt: skip
    one_line_error(runner.invoke(app, ["campaign", "search", path, "--spec", "divergence", "--out", str(tmp_path)]),
                   "--out")  # fmt: skip


def test_report_out(tmp_path):
    one_line_error(runner.invoke(app, ["report", str(tmp_path), "--out", str(tmp_path)]), "--out")
    one_line_error(runner.invoke(app, ["report", str(tmp_path), "--out", str(tmp_path / "no" / "r.html")]), "--out")


# ---- no clean verdict on a broken run; strict JSON -------------------------------------------


@pytest.mark.parametrize(
    "edit",
    [
        lambda s: s.replace('model = "short_period"', 'model = "short_period"\nx0 = [1e300, 0.0]'),
        lambda s: s.replace("lambda_alpha = -1.0", "lambda_alpha = 1e300"),
        lambda s: s.replace("Gamma = [100.0, 100.0, 100.0, 1.0]", "Gamma = [1e300, 1e300, 1e300, 1.0]"),
    ],
)
def test_diverged_run_never_passes(tmp_path, edit):
    path = scenario(tmp_path, edit(BASE))
    sim = strict_json.loads(runner.invoke(app, ["simulate", path, "--json"]).stdout)
    assert sim["diverged"] is True
    res = runner.invoke(app, ["rlas", path, "--json"])
    assert res.exit_code == 0, res.output
    data = strict_json.loads(res.stdout)
    assert data["converged"] is False and data["spec"]["pass"] is False
    assert "diverged" in data["spec"]["reason"]
    one_line_error(runner.invoke(app, ["verify", path, "--json"]), "theta_xc", code=1)
    one_line_error(runner.invoke(app, ["margins", path, "--json"]), "theta_xc", code=1)


def test_json_is_strict(tmp_path):
    path = scenario(tmp_path, BASE)
    baseline = strict_json.loads(runner.invoke(app, ["simulate", path, "--json", "--baseline"]).stdout)
    assert baseline["diverged"] is True and baseline["t_diverged"] > 0  # the error metrics after it: null
    elliptical = str(Path(example_path()).parent / "chapter4_elliptical.toml")
    bounds = strict_json.loads(runner.invoke(app, ["bounds", elliptical, "--json"]).stdout)
    assert bounds["theorem"] == "4.2"
