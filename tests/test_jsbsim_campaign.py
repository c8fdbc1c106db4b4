"""JSBSim campaigns on the real B747: worker processes, a real Dask scheduler, resume after SIGKILL, and a
flight condition that does not trim recorded as a row with its reason."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd
import psutil
import pyarrow.parquet as pq
import pytest

from vadapt.campaign.execute import run_campaign
from vadapt.campaign.space import load_campaign
from vadapt.campaign.store import ResultStore
from vadapt.scenario import example

pytestmark = pytest.mark.filterwarnings("ignore:typing.io is deprecated:DeprecationWarning")
# 4 failure times x 2 severities x 3 Mach numbers: 16 flights, and 8 rows at Mach 0.05, which does not trim
CAMPAIGN = f"""
name = "B747 test campaign"
scenario = "{example("b747_severe")}"

[set]
"simulation.t_final" = 15.0

[space]
"failures.0.time" = {{ grid = [2.0, 4.0, 6.0, 8.0] }}
"failures.0.lambda_delta" = {{ grid = [0.5, 0.8] }}
"plant.mach" = {{ grid = [0.3, 0.35, 0.05] }}

[specs.peak]
kind = "peak_error"
bound = 0.05

[specs.divergence]
kind = "divergence"

[run]
chunk = 1
"""
N_ROWS, N_FLOWN = 24, 16


@pytest.fixture(scope="module")
def campaign_file(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("b747") / "campaign.toml"
    path.write_text(CAMPAIGN)
    return path


@pytest.fixture(scope="module")
def serial_store(campaign_file, tmp_path_factory) -> ResultStore:
    """The campaign computed in this process (one worker)."""
    camp = load_campaign(campaign_file)
    store = ResultStore.create(tmp_path_factory.mktemp("serial") / "results", camp, ["test"])
    summary = run_campaign(camp, store, workers=1)
    assert (summary.scenarios, summary.computed) == (N_ROWS, N_ROWS)
    return store


@pytest.fixture(scope="module")
def serial(serial_store) -> pd.DataFrame:
    return serial_store.read()


def test_untrimmable_condition_is_a_failing_row_with_its_reason(serial) -> None:
    df = serial
    rejected = df[df["param.plant.mach"] == 0.05]
    flown = df[df["param.plant.mach"] != 0.05]
    assert len(rejected) == N_ROWS - N_FLOWN and len(flown) == N_FLOWN
    assert rejected.rejected.str.contains("could not trim B747 at Mach 0.05").all()
    assert (flown.rejected == "").all()
    for spec in ("peak", "divergence"):
        assert not rejected[f"pass.{spec}"].any() and rejected[f"robustness.{spec}"].isna().all()
        assert rejected[f"detail.{spec}"].str.contains("could not trim").all()
    assert rejected.error_max.isna().all() and not rejected.diverged.any()
    assert flown.error_max.notna().all() and flown["pass.divergence"].all()


def test_a_row_is_the_flight_vadapt_simulate_flies(campaign_file, serial) -> None:
    """Bit for bit: each flight starts from the restored trimmed state, whatever was flown before."""
    camp = load_campaign(campaign_file)
    for i in (3, 22):  # Mach 0.3 and 0.35 (the Mach number varies fastest)
        sc = camp.scenario(camp.parameters[i])
        ds = sc.run(save="metrics")
        row = serial.iloc[i]
        assert row["param.plant.mach"] != 0.05
        assert row.error_max == ds.error_max.item() and row.error_rms == ds.error_rms.item()
        assert row["robustness.peak"] == pytest.approx(0.05 - ds.error_max.item(), abs=1e-15)
        assert row.t_fail_s == camp.parameters[i]["failures.0.time"]


def test_worker_processes_give_the_serial_rows(campaign_file, serial_store, serial, tmp_path) -> None:
    camp = load_campaign(campaign_file)
    store = ResultStore.create(tmp_path / "results", camp, ["test"])
    run_campaign(camp, store, workers=2)
    pd.testing.assert_frame_equal(store.read(), serial)
    hist = serial_store.read_histories()
    assert len(hist) and set(hist.scenario) <= set(serial.scenario[serial.rejected == ""])
    pd.testing.assert_frame_equal(store.read_histories(), hist)


def test_dask_scheduler_gives_the_serial_rows(campaign_file, serial, tmp_path, dask_scheduler) -> None:
    camp = load_campaign(campaign_file)
    store = ResultStore.create(tmp_path / "results", camp, ["test"])
    run_campaign(camp, store, scheduler=dask_scheduler)
    pd.testing.assert_frame_equal(store.read(), serial)


def test_resume_after_sigkill_loses_and_repeats_nothing(campaign_file, serial, tmp_path) -> None:
    out = tmp_path / "results"
    cmd = [sys.executable, "-m", "vadapt.campaign.cli", "campaign", "run", str(campaign_file), "--out", str(out),
           "--workers", "2"]  # fmt: skip
    with open(tmp_path / "killed.log", "w") as log:
        proc = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT)
        deadline = time.monotonic() + 180
        while not list((out / "chunks").glob("chunk-*.parquet")) and time.monotonic() < deadline:
            assert proc.poll() is None, (tmp_path / "killed.log").read_text()
            time.sleep(0.005)
        workers = psutil.Process(proc.pid).children(recursive=True)
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait()
    _, alive = psutil.wait_procs(workers, timeout=10)  # the worker processes follow their campaign
    assert not alive, alive
    before = {p.name: p.stat() for p in (out / "chunks").glob("chunk-*.parquet")}
    assert 0 < len(before) < N_ROWS, f"{len(before)} of {N_ROWS} chunks when killed"
    for name in before:
        assert pq.read_table(out / "chunks" / name).num_rows == 1  # a chunk exists whole or not at all
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr
    assert f"{N_ROWS - len(before)} run" in res.stdout and f"{len(before)} already done" in res.stdout
    for name, st in before.items():  # finished chunks were not recomputed
        now = (out / "chunks" / name).stat()
        assert (now.st_ino, now.st_mtime_ns) == (st.st_ino, st.st_mtime_ns)
    resumed = ResultStore(out).read()
    assert not resumed.scenario.duplicated().any()
    pd.testing.assert_frame_equal(resumed, serial)
    assert np.isfinite(resumed.error_max[resumed.rejected == ""]).all()


def test_report_lists_the_flights_not_flown(serial_store, tmp_path) -> None:
    from vadapt.campaign.report import render_report

    page = render_report(serial_store.root, tmp_path / "report.html").read_text()
    assert "Not flown" in page and page.count("could not trim B747 at Mach 0.05") >= N_ROWS - N_FLOWN
    assert "8 scenarios could not be flown" in page


def test_shipped_b747_campaign_is_valid() -> None:
    camp = load_campaign(Path(__file__).resolve().parents[1] / "examples" / "campaign_b747.toml")
    assert camp.size == 64 and not camp.batched and camp.chunk == 4
    assert {p["failures.0.actuator"] for p in camp.parameters} == {"e1", "a1", "r1", "t1"}


def test_worst_case_search_flies_jsbsim_and_replays(campaign_file, tmp_path) -> None:
    from vadapt.campaign.search import worst_case, write_worst
    from vadapt.scenario import load_scenario

    camp = load_campaign(campaign_file)
    result = worst_case(camp, "peak", 10, seed=1)
    worst = min((result.optimiser, result.random), key=lambda o: o.robustness)
    assert result.optimiser.evaluations == 10 and np.isfinite(worst.robustness)
    assert worst.params["plant.mach"] != 0.05  # a condition that does not trim is not the worst case
    sc = load_scenario(write_worst(camp, result, tmp_path / "worst.toml"))
    assert 0.05 - sc.run(save="metrics").error_max.item() == pytest.approx(worst.robustness, abs=1e-15)


def test_a_worker_that_cannot_start_is_one_campaign_error(campaign_file, tmp_path) -> None:
    """Under spawn a script without a __main__ guard starts workers that fail: one CampaignError, no hang."""
    script = tmp_path / "unguarded.py"
    script.write_text(f"""
from vadapt.campaign.execute import run_campaign
from vadapt.campaign.space import load_campaign
from vadapt.campaign.store import ResultStore
camp = load_campaign({str(campaign_file)!r})
run_campaign(camp, ResultStore.create({str(tmp_path / "results")!r}, camp, ["test"]), workers=2)
""")
    res = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, timeout=300)
    assert res.returncode != 0
    assert "CampaignError: a worker process of the JSBSim campaign died" in res.stderr
    assert "__main__" in res.stderr.splitlines()[-1]


def test_worst_case_search_on_worker_processes_is_the_serial_search(campaign_file) -> None:
    """The same search flown in this process and on 2 worker processes: the same points in the same
    order, so the same best point and value, for the optimiser and the random baseline."""
    from vadapt.campaign.search import worst_case

    camp = load_campaign(campaign_file)
    serial = worst_case(camp, "peak", 10, seed=2, workers=1)
    parallel = worst_case(camp, "peak", 10, seed=2, workers=2)
    for a, b in ((serial.optimiser, parallel.optimiser), (serial.random, parallel.random)):
        assert a.params == b.params and a.robustness == b.robustness
        np.testing.assert_array_equal(a.history, b.history)
    assert np.isfinite(serial.optimiser.robustness)


def test_a_search_whose_workers_cannot_start_is_one_campaign_error(campaign_file, tmp_path) -> None:
    """A script without the __main__ guard: the search's workers fail to start; one CampaignError."""
    script = tmp_path / "unguarded_search.py"
    script.write_text(f"""
from vadapt.campaign.search import worst_case
from vadapt.campaign.space import load_campaign
worst_case(load_campaign({str(campaign_file)!r}), "peak", 10, seed=1, workers=2)
""")
    res = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, timeout=300)
    assert res.returncode != 0
    assert "CampaignError: a worker process of the JSBSim campaign died" in res.stderr
    assert "the search stopped" in res.stderr.splitlines()[-1]


def test_metrics_only_flights_give_the_rows_of_sampled_flights(campaign_file) -> None:
    """A campaign whose specs read metrics only flies without samples (no Dataset variables but the
    metrics); its rows equal those of the same flights sampled for an envelope spec, bit for bit."""
    from dataclasses import replace

    from vadapt.campaign.execute import evaluate
    from vadapt.campaign.specs import Envelope, PeakError, SaturationTime

    camp = load_campaign(campaign_file)
    metrics = replace(camp, specs=(PeakError("peak", 0.05), SaturationTime("sat", 0.2)))
    sampled = replace(camp, specs=(*metrics.specs, Envelope("env", "e_alpha", 0.01)))
    assert not any(s.samples for s in metrics.specs) and sampled.specs[-1].samples
    params = [p for p in camp.parameters if p["plant.mach"] != 0.05][:3]
    params += [p for p in camp.parameters if p["plant.mach"] == 0.05][:1]
    a, b = evaluate(metrics, params), evaluate(sampled, params)
    assert list(a["rejected"]) == list(b["rejected"]) and a["rejected"][-1] != ""  # Mach 0.05 does not trim
    for col in a:
        np.testing.assert_array_equal(a[col], b[col], err_msg=col)


def test_a_metrics_only_campaign_keeps_the_worst_flights_histories(tmp_path) -> None:
    """Its flights keep no samples, so the worst ones are flown again, sampled, for histories.parquet."""
    text = CAMPAIGN.replace("{ grid = [0.3, 0.35, 0.05] }", "{ grid = [0.3] }").replace("[0.5, 0.8]", "[0.5]")
    text = text.replace('[specs.divergence]\nkind = "divergence"\n', "")
    path = tmp_path / "metrics.toml"
    path.write_text(text)
    camp = load_campaign(path)
    assert camp.size == 4 and [s.kind for s in camp.specs] == ["peak_error"]
    store = ResultStore.create(tmp_path / "results", camp, ["test"])
    run_campaign(camp, store, workers=1)
    hist = pq.read_table(store.histories_path).to_pandas()
    assert len(set(hist.scenario)) == 3  # the 3 worst of the 4 flights
    assert (hist.groupby("scenario").size() == round(15.0 / 0.05) + 1).all() and np.isfinite(hist.e_norm).all()
