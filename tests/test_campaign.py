"""Campaigns: file validation, local and Dask runs, resume after SIGKILL, worst-case search, HTML report."""

from __future__ import annotations

import copy
import json
import math
import os
import re
import shutil
import signal
import subprocess
import sys
import time
import tomllib
from dataclasses import fields, is_dataclass
from html.parser import HTMLParser
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow.parquet as pq
import pytest
from typer.testing import CliRunner

from vadapt.campaign import CampaignError
from vadapt.campaign.cli import campaign_app
from vadapt.campaign.execute import HISTORIES_PER_SPEC, run_campaign, worst_histories
from vadapt.campaign.search import random_search, worst_case, write_worst
from vadapt.campaign.space import load_campaign, parse_campaign
from vadapt.campaign.store import ResultStore, lowest, worst_rows
from vadapt.errors import ScenarioError, VadaptError
from vadapt.experiments.chapter3 import example_path
from vadapt.scenario import load_scenario, parse_scenario
from vadapt.sim.simulate import simulate

# rtamt's ANTLR runtime imports typing.io
pytestmark = pytest.mark.filterwarnings("ignore:typing.io is deprecated:DeprecationWarning")
CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")

# 48 scenarios in 16 chunks of 3: long enough to be killed mid-run, short enough for CI.
CAMPAIGN = f"""
name = "test campaign"
scenario = "{example_path()}"
seed = 7
samples = 8

[set]
"simulation.t_final" = 20.0
"failures.0.time" = 2.0

[space]
"failures.0.lambda_alpha" = {{ uniform = [-1.5, 0.0] }}
"failures.0.lambda_delta" = {{ grid = [0.5, 1.0] }}
"command.amplitude" = {{ normal = [0.1, 0.02], clip = [0.05, 0.15] }}
"command.seed" = {{ seeds = [0, 5, 9] }}

[specs.envelope]
kind = "envelope"
signal = "e_alpha"
bound = 0.05
delay = 5.0
until = 15.0

[specs.stl]
kind = "stl"
formula = "always[5:15](abs(e_alpha) < 0.05)"

[specs.peak]
kind = "peak_error"
bound = 0.15

[specs.reconverge]
kind = "reconverge"
tolerance = 0.05
within = 10.0

[specs.divergence]
kind = "divergence"

[specs.fq]
kind = "rlas"
theta_xc = "zero"

[run]
chunk = 3
"""

# A violating region built on purpose: peak error > 0.29 only in the corner of strong pitch
# instability, weak elevator and large commands (about 0.1 % of the box, measured with 4000
# uniform samples), while the peak error grows smoothly towards that corner.
CORNER = f"""
name = "constructed corner"
scenario = "{example_path()}"

[set]
"simulation.t_final" = 20.0
"failures.0.time" = 2.0

[space]
"failures.0.lambda_alpha" = {{ uniform = [-2.0, 0.0] }}
"failures.0.lambda_delta" = {{ uniform = [0.3, 1.0] }}
"command.amplitude" = {{ uniform = [0.02, 0.2] }}

[specs.peak]
kind = "peak_error"
bound = 0.29

[run]
chunk = 60
"""


def _write(folder: Path, text: str, name: str = "campaign.toml") -> Path:
    path = folder / name
    path.write_text(text)
    return path


@pytest.fixture(scope="module")
def campaign_file(tmp_path_factory) -> Path:
    return _write(tmp_path_factory.mktemp("campaign"), CAMPAIGN)


@pytest.fixture(scope="module")
def local(campaign_file, tmp_path_factory) -> tuple[ResultStore, pd.DataFrame]:
    """The test campaign run locally, uninterrupted."""
    campaign = load_campaign(campaign_file)
    store = ResultStore.create(tmp_path_factory.mktemp("local") / "results", campaign, ["test"])
    summary = run_campaign(campaign, store)
    assert (summary.scenarios, summary.resumed, summary.computed) == (48, 0, 48)
    return store, store.read()


@pytest.mark.parametrize(
    ("change", "key"),
    [
        (("seed = 7", "seed = 7\ncolour = 1"), "'colour'"),
        (("[run]", "[run]\nlanes = 4"), "'run.lanes'"),
        (("clip = [0.05, 0.15]", 'clip = [0.05, 0.15], mode = "x"'), "'space.\"command.amplitude\".mode'"),
        (("samples = 8", 'samples = "8"'), "'samples'"),
        (("chunk = 3", "chunk = 3.5"), "'run.chunk'"),
        (("uniform = [-1.5, 0.0]", "uniform = [0.0, -1.5]"), "'space.\"failures.0.lambda_alpha\".uniform'"),
        (("uniform = [-1.5, 0.0]", 'uniform = ["a", "b"]'), "'space.\"failures.0.lambda_alpha\".uniform'"),
        (("grid = [0.5, 1.0]", "grid = []"), "'space.\"failures.0.lambda_delta\".grid'"),
        (("normal = [0.1, 0.02]", "normal = [0.1, -0.02]"), "'space.\"command.amplitude\".normal'"),
        (("failures.0.lambda_alpha", "failures.0.lambda_x"), "'space.\"failures.0.lambda_x\"'"),
        (("failures.0.lambda_alpha", "failures.3.lambda_alpha"), "'space.\"failures.3.lambda_alpha\"'"),
        (("grid = [0.5, 1.0]", "grid = [0.5, -1.0]"), "'space.\"failures.0.lambda_delta\"'"),
        (('kind = "divergence"', 'kind = "vibes"'), "'specs.divergence.kind'"),
        (("bound = 0.15", "bound = -0.15"), "'specs.peak.bound'"),
        (("always[5:15]", "always[5:15]("), "'specs.stl.formula'"),
        (("abs(e_alpha) < 0.05)", "abs(e_beta) < 0.05)"), "'specs.stl.formula'"),
    ],
)
def test_malformed_campaign_is_one_line_naming_the_key(tmp_path, change, key):
    path = _write(tmp_path, CAMPAIGN.replace(*change, 1))
    with pytest.raises(CampaignError) as err:
        load_campaign(path)
    message = str(err.value)
    assert key in message and "\n" not in message, message
    res = CliRunner().invoke(campaign_app, ["run", str(path), "--out", str(tmp_path / "out")])
    assert res.exit_code == 2 and res.output.strip().count("\n") == 0 and key in res.output


def test_empty_space_is_an_error(tmp_path):
    text = re.sub(r"\[space\].*?\n\n", "[space]\n\n", CAMPAIGN, flags=re.S)
    with pytest.raises(CampaignError, match="key 'space' is empty"):
        load_campaign(_write(tmp_path, text))


def test_local_run_rows_and_specs(campaign_file, local):
    store, df = local
    campaign = load_campaign(campaign_file)
    assert df.scenario.tolist() == list(range(48))
    assert len(list(store.chunks.glob("*.parquet"))) == 16
    params = pd.DataFrame(campaign.parameters)
    for key in params:
        assert df[f"param.{key}"].tolist() == params[key].tolist()
    assert sorted(set(df["param.command.seed"])) == [0, 5, 9]
    assert df["param.command.amplitude"].between(0.05, 0.15).all()
    for spec in campaign.specs:
        assert (df[f"pass.{spec.name}"] == (df[f"robustness.{spec.name}"] > 0)).all()
    # rtamt's robustness of the STL formula equals the envelope computed here on the same samples
    np.testing.assert_allclose(df["robustness.stl"], df["robustness.envelope"], atol=1e-12)
    assert 0 < df["pass.envelope"].sum() < 48 and 0 < df["pass.peak"].sum() < 48
    # one scenario, simulated directly: the envelope robustness is bound - max |e_alpha| on the window
    row = df.iloc[13]
    sc = campaign.scenario(campaign.parameters[13])
    ds = simulate(sc.loop, sc.command, list(sc.failures), t_final=sc.t_final, dt=sc.dt, save_every=10)
    e = (ds.x - ds.x_m).sel(state="alpha")[0]
    window = e.where((ds.time >= 7.0 - 1e-9) & (ds.time <= 17.0 + 1e-9), drop=True)
    assert row["robustness.envelope"] == pytest.approx(0.05 - float(abs(window).max()), abs=1e-12)
    assert row["error_max"] == pytest.approx(float(ds.error_max[0]))


def test_run_stores_the_worst_time_histories(campaign_file, local):
    """The run keeps the worst scenarios' histories; they are the samples the specs were judged on."""
    store, df = local
    campaign = load_campaign(campaign_file)
    hist = store.read_histories()
    worst = {spec.name: [int(df.scenario[i]) for i in worst_rows(df, spec.name, HISTORIES_PER_SPEC)]
             for spec in campaign.specs}  # fmt: skip
    assert sorted(set(hist.scenario)) == sorted({s for picks in worst.values() for s in picks})
    # envelope: bound - max |e_alpha| over t_fail + [5, 15] s, recomputed from the stored samples
    k = worst["envelope"][0]
    h = hist[hist.scenario == k]
    assert h.time_s.is_monotonic_increasing and h.time_s.iloc[1] - h.time_s.iloc[0] == pytest.approx(0.05)
    t = h.time_s - df.loc[df.scenario == k, "t_fail_s"].item()
    window = (t >= 5.0 - 1e-9) & (t <= 15.0 + 1e-9)
    rob = 0.05 - np.abs(h.e_alpha[window]).max()
    assert rob == pytest.approx(df.loc[df.scenario == k, "robustness.envelope"].item(), abs=1e-12)
    # kept from the chunks as they were computed: the same as simulating those scenarios again
    pd.testing.assert_frame_equal(hist, worst_histories(campaign, df).to_pandas())


def test_a_chunk_runs_blas_on_one_thread(monkeypatch):
    """Inside a chunk BLAS (NumPy's and SciPy's OpenBLAS) runs on one thread, outside as before."""
    from threadpoolctl import threadpool_info

    from vadapt.campaign import execute

    def blas_threads() -> set[int]:
        return {lib["num_threads"] for lib in threadpool_info() if lib["user_api"] == "blas"}

    seen, real = [], execute.simulate_params
    monkeypatch.setattr(execute, "simulate_params", lambda *a, **k: seen.append(blas_threads()) or real(*a, **k))
    before = blas_threads()
    execute.run_chunk(_varied_campaign(("command.amplitude",)), 0)
    assert seen == [{1}] and blas_threads() == before


def test_lowest_robustness_nan_last_ties_in_order():
    rng = np.random.default_rng(4)
    for _ in range(50):
        r = rng.choice([-1.0, 0.0, 0.5, np.nan, -2.5], size=int(rng.integers(0, 12)))
        k = int(rng.integers(0, 5))
        expected = sorted(range(r.size), key=lambda i: (np.inf if np.isnan(r[i]) else r[i], i))[:k]
        assert lowest(r, k).tolist() == expected


def test_results_of_another_campaign_are_refused(local, tmp_path):
    other = load_campaign(_write(tmp_path, CAMPAIGN.replace("seed = 7", "seed = 8")))
    with pytest.raises(CampaignError, match="holds results of another campaign"):
        ResultStore.create(local[0].root, other, ["test"])


def test_resume_after_sigkill(campaign_file, local, tmp_path):
    out = tmp_path / "results"
    cmd = [sys.executable, "-m", "vadapt.campaign.cli", "campaign", "run", str(campaign_file), "--out", str(out)]
    with open(tmp_path / "killed.log", "w") as log:
        proc = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT)
        deadline = time.monotonic() + 120
        while not list((out / "chunks").glob("chunk-*.parquet")) and time.monotonic() < deadline:
            assert proc.poll() is None, (tmp_path / "killed.log").read_text()
            time.sleep(0.01)
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait()
    before = {p.name: p.stat() for p in (out / "chunks").glob("chunk-*.parquet")}
    assert 0 < len(before) < 16, f"{len(before)} of 16 chunks when killed"
    for name in before:
        assert pq.read_table(out / "chunks" / name).num_rows == 3  # a chunk exists whole or not at all
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr
    said = " ".join(res.stdout.split())  # the table's line wraps where the terminal is narrow
    assert f"{48 - 3 * len(before)} run" in said and f"{3 * len(before)} already done" in said
    for name, st in before.items():  # finished chunks were not recomputed
        now = (out / "chunks" / name).stat()
        assert (now.st_ino, now.st_mtime_ns) == (st.st_ino, st.st_mtime_ns)
    assert not [p for p in (out / "chunks").iterdir() if not p.name.startswith("chunk-")]
    resumed = ResultStore(out).read()
    assert not resumed.scenario.duplicated().any()
    pd.testing.assert_frame_equal(resumed, local[1])
    pd.testing.assert_frame_equal(ResultStore(out).read_histories(), local[0].read_histories())
    # a run killed after the last chunk but before the histories: resuming writes them, recomputes nothing
    (out / "histories.parquet").unlink()
    finished = {p.name: p.stat() for p in (out / "chunks").glob("chunk-*.parquet")}
    campaign = load_campaign(campaign_file)
    summary = run_campaign(campaign, ResultStore.create(out, campaign, ["test"]))
    assert (summary.resumed, summary.computed) == (48, 0)
    for name, st in finished.items():
        now = (out / "chunks" / name).stat()
        assert (now.st_ino, now.st_mtime_ns) == (st.st_ino, st.st_mtime_ns)
    pd.testing.assert_frame_equal(ResultStore(out).read_histories(), local[0].read_histories())


def _same(a, b, where: str = "scenario") -> None:
    """``a`` and ``b`` equal field by field (dataclasses, arrays, containers; callables: the same)."""
    if a is b:
        return
    assert type(a) is type(b), where
    if is_dataclass(a):
        for f in fields(a):
            _same(getattr(a, f.name), getattr(b, f.name), f"{where}.{f.name}")
    elif isinstance(a, np.ndarray):
        assert a.shape == b.shape and np.array_equal(a, b, equal_nan=True), where
    elif isinstance(a, tuple | list):
        assert len(a) == len(b), where
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            _same(x, y, f"{where}[{i}]")
    elif isinstance(a, dict):
        assert a.keys() == b.keys(), where
        for k in a:
            _same(a[k], b[k], f"{where}[{k!r}]")
    elif callable(a):
        raise AssertionError(f"{where}: two different callables")
    else:
        assert a == b or (a != a and b != b), f"{where}: {a!r} != {b!r}"


VARIED = {
    "simulation.t_final": {"grid": [10.0, 12.0]},
    "plant.input_delay_s": {"values": [0.0, 0.01]},
    "failures.0.lambda_alpha": {"uniform": [-1.5, 0.0]},
    "failures.1.time": {"uniform": [3.0, 9.5]},
    "command.amplitude": {"uniform": [0.05, 0.15]},
    "command.seed": {"seeds": 2},
}


def _varied_campaign(keys=tuple(VARIED)):
    """A campaign over ``keys`` of :data:`VARIED` (failures, command, horizon, input delay) of a
    base scenario with a second failure, whose ``rlas.delta_c`` follows the command (no ``delta_c``)."""
    base = tomllib.loads(example_path().read_text())
    del base["rlas"]["delta_c"]
    base["failures"].append({"time": 9.0, "lambda_delta": 0.5})
    document = {"scenario": "base.toml", "seed": 3, "samples": 3, "space": {k: VARIED[k] for k in keys},
                "set": {"simulation.t_final": 12.0, "failures.0.time": 2.0}}  # fmt: skip
    return parse_campaign(document, base)


@pytest.mark.parametrize(
    "keys",
    [
        ("command.amplitude", "command.seed"),
        ("failures.0.lambda_alpha", "failures.1.time"),
        ("simulation.t_final", "failures.0.lambda_alpha"),
        ("plant.input_delay_s", "command.amplitude"),
        tuple(VARIED),
    ],
)
def test_campaign_scenarios_equal_a_full_parse_field_by_field(keys):
    """A campaign reads again only the tables its space changes: each scenario equals the full
    parse of its document (a deep copy, no memo), also after a scenario that failed to build."""
    campaign = _varied_campaign(keys)
    params = campaign.parameters
    bad = params[1] | {"failures.1.time": 12.5}  # after t_final: refused, naming the key
    for i, p in enumerate([*params, bad, *params[:4], bad, params[-1]]):
        data = copy.deepcopy(campaign.scenario_data(p))
        try:
            full = parse_scenario(data, name=f"scenario {i}", limits=campaign.limits)
        except VadaptError as exc:
            with pytest.raises(CampaignError) as fast:
                campaign.scenario(p, name=f"scenario {i}")
            assert str(fast.value).endswith(f"): {exc}") and "failures[1].time" in str(exc), str(fast.value)
            continue
        _same(campaign.scenario(p, name=f"scenario {i}"), full)
    if "command.amplitude" in keys:  # delta_c, each scenario's largest command, follows the command
        delta_c = [campaign.scenario(p).rlas.delta_c[0] for p in params]
        assert len(set(delta_c)) == len(params)
        assert all(0 < abs(d) <= p["command.amplitude"] for d, p in zip(delta_c, params, strict=True))


@pytest.mark.parametrize(
    ("key", "value", "named"),
    [
        ("command.amplitude", "big", "command.amplitude"),
        ("command.period", 0.001, "command.period"),
        ("failures.0.lambda_alpha", float("nan"), "failures[0].lambda_alpha"),
        ("simulation.dt", -1.0, "simulation.dt"),
        ("plant.input_delay_s", 0.0123, "plant.input_delay_s"),
        ("rlas.verify_window", True, "rlas.verify_window"),
    ],
)
def test_bad_value_in_a_campaign_scenario_is_the_full_parse_error(key, value, named):
    """A value the scenario refuses gives, after valid scenarios (their tables reused), the full
    parse's one-line error, naming the key; the next valid scenario is built as before."""
    campaign = _varied_campaign()
    good = campaign.parameters[1]
    campaign.scenario(good)
    p = good | {key: value}
    with pytest.raises(VadaptError) as full:
        parse_scenario(copy.deepcopy(campaign.scenario_data(p)), limits=campaign.limits)
    for _ in range(2):  # an error is not remembered
        with pytest.raises(CampaignError) as fast:
            campaign.scenario(p)
        assert str(fast.value).endswith(f"): {full.value}") and named in str(fast.value), str(fast.value)
    _same(campaign.scenario(good), parse_scenario(copy.deepcopy(campaign.scenario_data(good)), limits=campaign.limits))


def test_search_beats_random_on_a_constructed_region(tmp_path):
    campaign = load_campaign(_write(tmp_path, CORNER))
    result = worst_case(campaign, "peak", 120, seed=0)
    opt, rnd = result.optimiser, result.random
    assert opt.evaluations == rnd.evaluations == 120
    assert opt.robustness < 0 < rnd.robustness, (opt.robustness, rnd.robustness)
    assert opt.params["failures.0.lambda_alpha"] < -1.2 and opt.params["failures.0.lambda_delta"] < 0.45
    # random sampling at the same budget usually misses the region: 2 more seeds
    hits = [random_search(campaign, "peak", 120, seed=s).robustness <= 0 for s in (1, 2)]
    assert not any(hits), hits
    # the worst case is a replayable scenario file with the same peak error
    path = write_worst(campaign, result, tmp_path / "worst.toml")
    sc = load_scenario(path)
    ds = simulate(sc.loop, sc.command, list(sc.failures), t_final=sc.t_final, dt=sc.dt, save="metrics")
    assert 0.29 - float(ds.error_max[0]) == pytest.approx(opt.robustness, abs=1e-12)


def test_dask_cluster_matches_local(campaign_file, local, tmp_path, dask_scheduler):
    out = tmp_path / "results"
    args = ["run", str(campaign_file), "--out", str(out), "--scheduler", dask_scheduler]
    res = CliRunner().invoke(campaign_app, args)
    assert res.exit_code == 0, res.output
    pd.testing.assert_frame_equal(ResultStore(out).read(), local[1])


class _Page(HTMLParser):
    """The structure of a report page: ids, in-page links, headings, tables, images."""

    def __init__(self, text: str) -> None:
        super().__init__()
        self.ids: dict[str, str] = {}
        self.links: list[str] = []
        self.h2: list[str] = []
        self.images: list[dict] = []
        self.tables: dict[str, list[list[str]]] = {}
        self._table: str | None = None
        self._cell: list[str] | None = None
        self._heading = False
        self.feed(text)

    def handle_starttag(self, tag, attrs):
        a = dict(attrs)
        if "id" in a:
            self.ids[a["id"]] = tag
        if tag == "a" and a.get("href", "").startswith("#"):
            self.links.append(a["href"][1:])
        if tag == "img":
            self.images.append(a)
        if tag == "table":
            self._table = a.get("id", f"table{len(self.tables)}")
            self.tables[self._table] = []
        if tag == "tr" and self._table is not None:
            self.tables[self._table].append([])
        if tag in ("td", "th"):
            self._cell = []
        self._heading = tag == "h2"

    def handle_endtag(self, tag):
        if tag in ("td", "th") and self._cell is not None and self._table is not None:
            self.tables[self._table][-1].append("".join(self._cell).strip())
            self._cell = None
        if tag == "table":
            self._table = None
        if tag == "h2":
            self._heading = False

    def handle_data(self, data):
        if self._cell is not None:
            self._cell.append(data)
        if self._heading:
            self.h2.append(data.strip())


def _check_structure(text: str, specs: list[str]) -> _Page:
    page = _Page(text)
    assert page.h2[0] == "Overall verdict"  # the verdict comes first, then the contents
    assert page.ids["toc"] == "nav" and page.h2[1] == "Contents"
    missing = sorted(set(page.links) - set(page.ids))
    assert not missing, f"links to missing anchors: {missing}"
    for section in ("verdict", "run", "maps", "distributions", "worst"):
        assert section in page.links and section in page.ids
    verdict = page.tables["verdict-table"]
    assert verdict[0] == ["spec", "requirement", "verdict", "passed", "pass rate", "not verified", "worst robustness",
                          "worst scenario"]  # fmt: skip
    assert [row[0] for row in verdict[1:]] == specs
    assert all(row[2] in ("pass", "FAIL") for row in verdict[1:])
    for name in specs:  # each spec's worst scenario links to its plot, which is a figure
        assert f"worst-{name}" in page.links and page.ids[f"worst-{name}"] == "img"
        assert f"spec-{name}" in page.links
    assert page.ids["map-parallel"] == "img"  # more than two dimensions: parallel coordinates
    cells = [c for t in page.tables.values() for row in t[1:] for c in row]
    assert not [c for c in cells if c == "-" or c.endswith(" -")], "a '-' unit reads as a minus sign"
    return page


def test_report_structure_and_rendering_in_headless_chromium(local, tmp_path, monkeypatch):
    import vadapt.campaign.execute
    from vadapt.campaign.report import render_report

    def no_simulation(*args, **kwargs):
        raise AssertionError("the report simulated; it must read the stored histories")

    monkeypatch.setattr(vadapt.campaign.execute, "simulate", no_simulation)
    store = local[0]
    specs = [s.name for s in store.campaign().specs]
    page = render_report(store.root, tmp_path / "report.html")
    text = page.read_text()
    figures = text.count("<img ")
    # two failure maps (first two dimensions, parallel coordinates), distributions, one per spec
    assert figures == 3 + len(specs) and text.count('src="data:image/png;base64,') == figures
    assert "http://" not in text and "https://" not in text
    for needle in ("vadapt version", "omega_n [rad/s]", "vadapt campaign run", "e_alpha"):
        assert needle in text
    static = _check_structure(text, specs)
    # the STL spec's plot shows its signal and bound: the formula's 0.05 and window [5, 15] s
    stl = next(i for i in static.images if i["id"] == "worst-stl")
    assert "robustness" in stl["alt"] and "rad" in stl["alt"]
    if CHROMIUM is None:
        pytest.skip("chromium is not installed (apt-get install chromium); the report was written, not rendered")
    flags = [
        "--headless",
        "--no-sandbox",
        "--disable-gpu",
        "--disable-background-networking",
        "--disable-quic",
        "--no-first-run",
        "--disable-component-update",
        "--disable-sync",
        f"--user-data-dir={tmp_path / 'p'}",
    ]
    dom = subprocess.run([CHROMIUM, *flags, "--dump-dom", page.as_uri()], capture_output=True, text=True,
                         timeout=120)  # fmt: skip
    assert dom.returncode == 0, dom.stderr[-2000:]
    body = re.search(r"<body[^>]*>", dom.stdout).group(0)
    assert f'data-figures="{figures}"' in body and f'data-figures-loaded="{figures}"' in body, body
    assert "data-errors" not in body, body
    rendered = _check_structure(dom.stdout, specs)  # the structure as the browser built it
    assert len(rendered.images) == figures
    shot = tmp_path / "report.png"
    subprocess.run([CHROMIUM, *flags, "--hide-scrollbars", "--window-size=1200,2400", f"--screenshot={shot}",
                    page.as_uri()], capture_output=True, timeout=120, check=True)  # fmt: skip
    from matplotlib.image import imread

    pixels = imread(shot)[..., :3]
    coloured = (pixels.max(axis=2) - pixels.min(axis=2)) > 0.3  # the verdict's colours, links, figures
    assert coloured.mean() > 0.001, coloured.mean()


@pytest.mark.parametrize("formula", [
    "always[5:30](abs(e_alpha) < 0.05)",
    "eventually[0:2](e_norm <= 0.1) and always(x_q > -0.3)",
    "always[0:10](eventually[0:1.5](abs(e_alpha) < 0.02 or e_q >= 0.05))",
    "not (eventually[1:3](x_alpha - 2 * e_q > 0.01)) implies always[2:39](e_norm < 0.2)",
    "always[0:5](x_alpha == 0.01 or e_q < 0.1)",
])  # fmt: skip
def test_batched_stl_equals_rtamt(formula):
    """The chunk-at-once STL robustness equals rtamt's, trace by trace, to 1e-9: random signals,
    windows that run past the end of the trace, failures at different times (other origins)."""
    from vadapt.campaign.specs import Stl, Trace

    names = ("e_alpha", "e_q", "x_alpha", "x_q", "e_norm")
    rng = np.random.default_rng(3)
    time = np.round(np.arange(0.0, 40.0 + 1e-9, 0.05), 9)
    traces = [Trace(None, time, {k: rng.normal(0.0, 0.05, time.size).cumsum() * 0.1 for k in names},
                    t_fail, 40.0, np.nan, 0.0, 0.0, 0.0, 0.0, 0.0, 1e3)
              for t_fail in (5.0, 5.0, 5.0, 12.5, 0.0)]  # fmt: skip
    for origin in ("failure", "start"):
        spec = Stl("s", formula, origin, names)
        batched = [e.robustness for e in spec.evaluate_many(traces)]
        one_by_one = [spec.evaluate(t).robustness for t in traces]
        np.testing.assert_allclose(batched, one_by_one, rtol=0, atol=1e-9)
        assert len(set(np.round(one_by_one, 12))) > 1  # not a constant formula


def test_margin_spec_checks_free_inputs_at_the_converged_gains_of_a_chunk(monkeypatch):
    """The transport after failure 1 (rank(B Lambda) = 5 < 10: every input free) with theta_xc =
    "zero": the margin rows of a chunk over the failure time check every input's limits at the
    gains the loop converges to, from one batched fig 2-1 iteration for the chunk, as ``vadapt
    margins`` does for each scenario (``converged_gains``, ``predicted_margins``) alone."""
    import vadapt as va
    from vadapt.analysis import rlas as rlas_module
    from vadapt.analysis.margins import converged_gains, predicted_margins
    from vadapt.campaign.execute import simulate_params

    base = tomllib.loads(Path(va.example("transport_failure1")).read_text())
    doc = {"name": "free inputs", "scenario": "x", "set": {"simulation.t_final": 8.0, "command.amplitude": 0.01},
           "space": {"failures.0.time": {"grid": [6.0, 7.25]}},
           "specs": {"dm": {"kind": "margin", "required_s": 0.05, "theta_xc": "zero"}},
           "run": {"chunk": 2}}  # fmt: skip
    campaign = parse_campaign(doc, base)
    runs = simulate_params(campaign, campaign.parameters, ["a", "b"])
    (dm,) = campaign.specs
    calls, real = [], rlas_module.estimate_theta_xc_batch
    monkeypatch.setattr(
        rlas_module, "estimate_theta_xc_batch", lambda c, *a, **k: calls.append(len(c)) or real(c, *a, **k)
    )
    rows = dm.evaluate_many(runs)
    monkeypatch.undo()
    assert calls == [2]  # one iteration for the chunk
    for run, row in zip(runs, rows, strict=True):
        sc = run.scenario
        dc = list(sc.rlas.delta_c)
        assert dc == [0.0, 0.01, 0.0, 0.0]
        theta_eq, why = converged_gains(sc.case, dc, dt=sc.dt)
        assert why == "" and theta_eq.shape == (10, 10)
        alone = predicted_margins(sc.case, dc, np.zeros((10, 5)), theta_eq=theta_eq)
        assert alone.saturation_note == ""  # every input checked
        same = alone.adaptive.delay_margin_all_inputs_s  # the same delay at every input, what the spec judges
        assert row.robustness == same - 0.05
        assert row.detail.startswith(f"delay margin, same delay at every input {same:.4g} s")
        assert "not checked" not in row.detail
        blind = predicted_margins(sc.case, dc, np.zeros((10, 5)))  # the fixed inputs only, as before
        assert "were not checked" in blind.saturation_note


def test_report_draws_category_labels_as_plain_text(tmp_path):
    """A '$' in a categorical value is a dollar sign, not matplotlib math-text (which crashed)."""
    from vadapt.campaign.report import render_report

    text = CORNER.replace('"command.amplitude" = { uniform = [0.02, 0.2] }',
                          '"failures.0.label" = { values = ["cost $1", "lock $_$", "50%$"] }')  # fmt: skip
    assert "failures.0.label" in text  # "$_$" is invalid math-text: matplotlib raised ValueError
    campaign = load_campaign(_write(tmp_path, text.replace("[run]\nchunk = 60", "[run]\nchunk = 3")))
    store = ResultStore.create(tmp_path / "results", campaign, ["test"])
    run_campaign(campaign, store)
    page = render_report(store.root, tmp_path / "report.html").read_text()
    assert "cost $1" in page and page.count("<img ") == 2 + 1 + 1  # maps 2-d and parallel, distributions, peak


def test_operating_point_specs_of_a_chunk_equal_each_scenario_alone(monkeypatch):
    """The ``rlas`` and ``margin`` specs iterate theta_xc (fig 2-1) for a whole chunk together: on a
    chunk of failures and commands where the iteration converges for some scenarios, diverges for
    others (an elevator offset d_trm = 1e3 rad) and the step check refuses a command (delta_c =
    1e4 rad), every row equals the spec evaluated on its scenario alone (its own simulations); the
    refused scenario's margin row says why, and the rlas spec stops with the same error as alone.
    A chunk's rows with both specs come from one iteration."""
    from vadapt.campaign import specs as specs_module
    from vadapt.campaign.execute import evaluate, simulate_params
    from vadapt.errors import StepSizeError

    base = tomllib.loads(Path(example_path()).read_text())
    doc = {"name": "operating points", "scenario": "x", "set": {"simulation.t_final": 10.0, "failures.0.time": 1.0},
           "space": {"failures.0.lambda_alpha": {"grid": [-1.0, 30.0]}, "failures.0.d_trm": {"grid": [0.1, 1e3]},
                     "rlas.delta_c": {"grid": [0.1, 1e4, 0.3]}},
           "specs": {"fq": {"kind": "rlas"}, "dm": {"kind": "margin", "required_s": 0.05}},
           "run": {"chunk": 12}}  # fmt: skip
    campaign = parse_campaign(doc, base)
    runs = simulate_params(campaign, campaign.parameters, [f"s{i}" for i in range(campaign.size)])
    refused = [i for i, p in enumerate(campaign.parameters) if p["rlas.delta_c"] == 1e4]
    fq, dm = campaign.specs
    kept = [i for i in range(campaign.size) if i not in refused]
    alone = {}
    for spec, chunk in ((dm, runs), (fq, [runs[i] for i in kept])):
        together = spec.evaluate_many(chunk)
        alone[spec.name] = [spec.evaluate(t) for t in chunk]
        np.testing.assert_array_equal([e.robustness for e in together], [e.robustness for e in alone[spec.name]])
        assert [e.detail for e in together] == [e.detail for e in alone[spec.name]]
    calls, real = [], specs_module.estimate_theta_xc_batch
    monkeypatch.setattr(
        specs_module, "estimate_theta_xc_batch", lambda c, *a, **k: calls.append(len(c)) or real(c, *a, **k)
    )
    cols = evaluate(campaign, [campaign.parameters[i] for i in kept])
    assert calls == [len(kept)]  # both specs: one iteration of the chunk's scenarios
    np.testing.assert_array_equal(cols["robustness.fq"], [e.robustness for e in alone["fq"]])
    np.testing.assert_array_equal(cols["robustness.dm"], [alone["dm"][i].robustness for i in kept])
    assert list(cols["detail.dm"]) == [alone["dm"][i].detail for i in kept]
    details = [e.detail for e in spec.evaluate_many(chunk)]
    assert any('"theta_xc_converged": false' in d for d in details) and any("converged" not in d for d in details)
    # a run that diverged fails (as an unstable mode); one that is undecided is not verified (NaN)
    verdicts = [(e.robustness, json.loads(e.detail)) for e in fq.evaluate_many([runs[i] for i in kept])]
    assert any(d.get("diverged") for _, d in verdicts)
    for r, d in verdicts:
        if d.get("diverged"):
            assert r <= -1.0 and "not_verified" not in d
        else:
            assert np.isnan(r) == ("not_verified" in d)
    margins = dm.evaluate_many(runs)
    for i in refused:
        assert np.isnan(margins[i].robustness) and margins[i].detail.startswith("no predicted margin: dt = 0.005 s")
    with pytest.raises(StepSizeError) as alone:
        fq.evaluate(runs[refused[0]])
    with pytest.raises(StepSizeError, match=re.escape(str(alone.value))):
        fq.evaluate_many(runs)


def test_report_lists_the_scenarios_a_spec_could_not_verify():
    """A NaN robustness (not computed) is a failing verdict the report counts and explains per
    scenario: the detail, or an ``rlas`` spec's ``not_verified`` reason; rows with a robustness
    and rows that were not flown (listed under "Not flown") are left out."""
    import pandas as pd

    from vadapt.campaign.report import _not_verified
    from vadapt.campaign.specs import DelayMargin, RlasModes

    df = pd.DataFrame({"scenario": [0, 1, 2, 3], "rejected": ["", "", "no trim", ""],
                       "robustness.s": [0.1, np.nan, np.nan, np.nan],
                       "detail.s": ["delay margin 0.2 s", "not verified: why 1", "no trim",
                                    '{"modes": [], "not_verified": "not verified: why 3"}']})  # fmt: skip
    text = _not_verified(DelayMargin("s"), df)
    assert text.startswith("<p>2 scenarios not verified (no robustness: not computed, counted as failed):</p>")
    assert "<td>1</td><td>not verified: why 1</td>" in text and "<td>3</td><td>not verified: why 3</td>" in text
    assert "no trim" not in text and "0.2 s" not in text
    assert _not_verified(RlasModes("s"), df.iloc[:1]) == ""


def test_every_scenario_fails_within_its_horizon_before_anything_runs():
    """A space over both the horizon and the failure time: each dimension alone, checked at scenario
    0's other values, is fine, but scenario 3 (t_final 2 s, failure at 4 s) fails after its horizon
    (metrics that count from the failure would have no step). It stopped the run there, mid-way; it is
    refused when the file is read, naming the scenario. The same space with failures within every
    horizon is accepted."""
    from vadapt.experiments.chapter3 import example_path

    base = tomllib.loads(Path(example_path()).read_text())
    doc = {"name": "horizons", "scenario": "x",
           "space": {"simulation.t_final": {"grid": [6.0, 2.0]}, "failures.0.time": {"grid": [1.0, 4.0]}}}  # fmt: skip
    with pytest.raises(CampaignError, match=re.escape(
        "scenario 3 (simulation.t_final = 2.0, failures.0.time = 4.0): failures.0.time = 4 s is not before "
        "simulation.t_final = 2 s; every scenario's failures must happen within its horizon")):  # fmt: skip
        parse_campaign(doc, base)
    doc["space"]["failures.0.time"]["grid"] = [1.0, 1.5]
    assert parse_campaign(doc, base).size == 4


def test_search_counts_the_simulations_it_could_not_verify():
    """A NaN robustness (not computed) is neither the worst nor a pass: the search's outcome counts
    them apart, and with none verified its worst robustness is NaN (shown as n/a), not a number."""
    from vadapt.campaign.search import _Objective

    obj = _Objective.__new__(_Objective)  # outcome() reads the evaluations only
    obj.params, obj.values = [{"a": k} for k in range(4)], [0.5, np.nan, -0.2, np.nan]
    obj.details = ["", "why 1", "", "why 3"]
    o = obj.outcome("m")
    assert (o.params, o.robustness, o.not_verified, o.first_violation) == ({"a": 2}, -0.2, 2, 3)
    listed = [(u.params, u.reason, u.simulations) for u in o.unverified]
    assert listed == [({"a": 1}, "why 1", 1), ({"a": 3}, "why 3", 1)]
    obj.values, obj.params = [np.nan] * 4, [{"a": 0}, {"a": 1}, {"a": 0}, {"a": 0}]
    o = obj.outcome("m")
    assert np.isnan(o.robustness) and o.not_verified == 4 and o.first_violation is None
    assert [(u.params, u.simulations) for u in o.unverified] == [({"a": 0}, 3), ({"a": 1}, 1)]  # listed once each


def test_worst_scenario_file_takes_the_method_with_a_robustness(tmp_path):
    """The optimiser verified nothing (NaN), the random baseline found -0.3: the file is the random
    one's (min() compared -0.3 < nan, false, and kept the NaN)."""
    from vadapt.campaign.search import Outcome, SearchResult, Unverified, write_worst
    from vadapt.campaign.specs import Divergence
    from vadapt.experiments.chapter3 import example_path

    base = tomllib.loads(Path(example_path()).read_text())
    doc = {"name": "w", "scenario": "x", "space": {"failures.0.lambda_alpha": {"uniform": [-1.0, 0.0]}}}
    campaign = parse_campaign(doc, base)
    point = {"failures.0.lambda_alpha": -0.1}
    opt = Outcome("differential evolution", point, math.nan, np.full(3, np.inf), (Unverified(point, "why", 3),))
    rnd = Outcome("uniform random", {"failures.0.lambda_alpha": -0.9}, -0.3, np.array([0.2, -0.3, -0.3]))
    path = write_worst(campaign, SearchResult(Divergence("divergence"), 0, opt, rnd), tmp_path / "w.toml")
    text = path.read_text()
    assert "found by uniform random" in text and "lambda_alpha = -0.9" in text


def test_an_infinite_robustness_is_verified(tmp_path):
    """+inf (a margin spec without gain crossover: unbounded) and -inf (an STL window without a
    sample: violated) are verified results; only NaN is not verified. The file and the CLI said
    "NOT VERIFIED ... the first scenario evaluated" for them."""
    from vadapt.campaign.search import Outcome, SearchResult, robustness_text, write_worst
    from vadapt.campaign.specs import Divergence
    from vadapt.experiments.chapter3 import example_path

    base = tomllib.loads(Path(example_path()).read_text())
    doc = {"name": "w", "scenario": "x", "space": {"failures.0.lambda_alpha": {"uniform": [-1.0, 0.0]}}}
    campaign = parse_campaign(doc, base)
    for value, text in ((-math.inf, "-inf (violated)"), (math.inf, "+inf (unbounded)")):
        hit = Outcome("m", {"failures.0.lambda_alpha": -0.4}, value, np.full(2, value))
        other = Outcome("r", {"failures.0.lambda_alpha": -0.2}, math.inf, np.full(2, math.inf))
        described = tomllib.loads(write_worst(campaign, SearchResult(Divergence("d"), 0, hit, other),
                                              tmp_path / "w.toml").read_text())["description"]  # fmt: skip
        assert f"robustness {text}" in described and "NOT VERIFIED" not in described and "-0.4" in described
        assert robustness_text(value, "s") == text
    assert robustness_text(-0.25, "s") == "-0.25 s"


def test_sample_dt_longer_than_a_horizon_is_refused():
    """run.sample_dt over a scenario's horizon left the specs the sample at t = 0 only: refused when
    the file is read, naming the base scenario's horizon, or the scenario of the shortest where the
    space sets t_final; a sample_dt within every horizon is accepted."""
    from vadapt.experiments.chapter3 import example_path

    base = tomllib.loads(Path(example_path()).read_text())  # t_final = 100 s
    doc = {"name": "s", "scenario": "x", "run": {"sample_dt": 150.0},
           "space": {"failures.0.lambda_alpha": {"uniform": [-1.0, 0.0]}}}  # fmt: skip
    with pytest.raises(CampaignError, match=re.escape("key 'run.sample_dt' = 150 s is longer than the base "
                                                      "scenario's simulation.t_final = 100 s")):  # fmt: skip
        parse_campaign(doc, base)
    doc["run"]["sample_dt"] = 3.0
    doc["space"]["simulation.t_final"] = {"grid": [6.0, 2.0]}
    with pytest.raises(CampaignError, match=re.escape("longer than scenario 1's simulation.t_final = 2 s")):
        parse_campaign(doc, base)
    doc["run"]["sample_dt"] = 1.0
    assert parse_campaign(doc, base).size == 2
    with pytest.raises(ScenarioError, match=re.escape("key 'simulation.save_every' = 401 steps (2.005 s) is longer "
                                                      "than simulation.t_final = 2 s (400 steps")):  # fmt: skip
        parse_scenario(base | {"simulation": {"t_final": 2.0, "dt": 0.005, "save_every": 401}})


@pytest.mark.parametrize("seed", range(12))
def test_two_random_dimensions_coupled_by_the_horizon(seed):
    """t_final and a failure time both random: the space is valid exactly when every scenario's
    failure is before its horizon (the draws recomputed here with NumPy, in file order, 8 each).
    The per-dimension check refused some valid ones: it paired a range end of one with scenario 0's
    draw of the other, a scenario the campaign does not have. An invalid one is refused naming its
    first bad scenario; a value bad on its own is still refused beside another random dimension."""
    from vadapt.experiments.chapter3 import example_path

    base = tomllib.loads(Path(example_path()).read_text())
    space = {"simulation.t_final": {"uniform": [6.0, 12.0]}, "failures.0.time": {"uniform": [1.0, 8.0]}}
    doc = {"name": "h", "scenario": "x", "samples": 8, "seed": seed, "space": space}
    rng = np.random.default_rng(seed)
    t_final, t_fail = rng.uniform(6.0, 12.0, 8), rng.uniform(1.0, 8.0, 8)
    bad = np.flatnonzero(t_fail >= t_final)
    if bad.size == 0:
        assert parse_campaign(doc, base).size == 8
    else:
        with pytest.raises(CampaignError, match=rf"^scenario {bad[0]} \(simulation.t_final = .*is not before"):
            parse_campaign(doc, base)
    doc["space"]["simulation.dt"] = {"uniform": [-0.01, 0.005]}
    with pytest.raises(CampaignError, match=re.escape("""key 'space."simulation.dt"' = -0.01: key 'simulation.dt'""")):
        parse_campaign(doc, base)


ENVELOPE_CUT = f"""
name = "window cut by the horizon"
scenario = "{example_path()}"

[space]
"simulation.t_final" = {{ uniform = [2.0, 10.0] }}
"failures.0.lambda_alpha" = {{ uniform = [-1.0, 0.0] }}

[specs.envelope]
kind = "envelope"
bound = 10.0
until = 5.0
"""


def test_search_steers_towards_what_it_cannot_verify_and_lists_it(tmp_path):
    """An envelope up to t = 5 s (failure at 0) far above the error (10): every scenario with t_final
    >= 5 s passes (a number), every one with t_final < 5 s is not verified (the window is cut by the
    horizon; NaN): 3/8 of the box. The objective ranked NaN best, so the optimiser steered away from
    it; it must rank it worst: the optimiser then evaluates more of them than the random baseline at
    the same budget. Each listed scenario is one of the cut ones; the worst verified one is not; the
    worst-scenario file says how many and lists them."""
    campaign = load_campaign(_write(tmp_path, ENVELOPE_CUT))
    result = worst_case(campaign, "envelope", 120, seed=0)
    opt, rnd = result.optimiser, result.random
    for o in (opt, rnd):
        assert o.unverified and all(u.params["simulation.t_final"] < 5.0 for u in o.unverified)
        assert all("not verified" in u.reason for u in o.unverified)
        assert math.isfinite(o.robustness) and o.params["simulation.t_final"] >= 5.0 and o.first_violation is None
    assert opt.not_verified > rnd.not_verified, (opt.not_verified, rnd.not_verified)
    assert 0.2 * 120 < rnd.not_verified < 0.55 * 120  # about 3/8 of uniform draws
    d = result.as_dict()["optimiser"]
    assert d["not_verified"] == opt.not_verified == sum(u["simulations"] for u in d["not_verified_scenarios"])
    text = write_worst(campaign, result, tmp_path / "worst.toml").read_text()
    total = opt.not_verified + rnd.not_verified
    assert f"# NOT VERIFIED: {total} of 240 simulations ({len(opt.unverified) + len(rnd.unverified)} scenarios)" in text
    listed = [line for line in text.splitlines() if line.startswith("#   ")]
    assert len(listed) == len(opt.unverified) + len(rnd.unverified)
    assert f"{total} of 240 simulations not verified" in load_scenario(tmp_path / "worst.toml").description


def test_the_unit_of_a_norm_over_mixed_states_says_what_it_sums(tmp_path):
    """peak_error and e_norm are 2-norms of x - x_m over alpha (rad) and q (rad/s): their unit says
    so (it read "alpha: rad, q: rad/s", as if each were a number of its own); states of one unit
    keep that unit."""
    from vadapt.sim.trajectory import norm_unit

    campaign = load_campaign(_write(tmp_path, CORNER))
    assert campaign.units(campaign.specs[0]) == "2-norm over (alpha rad, q rad/s)"
    assert campaign.signal_units["e_norm"] == "2-norm over (alpha rad, q rad/s)"
    assert campaign.signal_units["e_alpha"] == "rad" and campaign.signal_units["e_q"] == "rad/s"
    assert norm_unit(["x1", "x2"], ["m", "m"]) == "m" and norm_unit(["x1", "x2"], ["", "m"]) == (
        "2-norm over (x1 unit not given, x2 m)"
    )


def test_search_refuses_a_box_with_failures_after_the_horizon():
    """A valid campaign (every scenario's failure before its horizon: t_final from 6 s, failures by
    5 s) whose search box is valid too, and one whose box is not: t_final from 6 s and failures up to
    8 s, all drawn scenarios valid (seed 1, the test above) but the box's corner (6 s, 8 s) is not a
    scenario; the search stopped where the optimiser reached such a point. Refused before it starts."""
    from vadapt.campaign.search import _problem
    from vadapt.experiments.chapter3 import example_path

    base = tomllib.loads(Path(example_path()).read_text())
    space = {"simulation.t_final": {"uniform": [6.0, 12.0]}, "failures.0.time": {"uniform": [1.0, 5.0]}}
    doc = {"name": "h", "scenario": "x", "samples": 8, "seed": 1, "space": space}
    _problem(parse_campaign(doc, base), "divergence")
    space["failures.0.time"] = {"uniform": [1.0, 8.0]}
    campaign = parse_campaign(doc, base)
    with pytest.raises(CampaignError, match=re.escape(
        "the search box holds scenarios whose failure is not before the horizon (simulation.t_final = 6.0, "
        "failures.0.time = 8.0: failures.0.time = 8 s is not before simulation.t_final = 6 s)")):  # fmt: skip
        _problem(campaign, "divergence")
