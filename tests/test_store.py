"""The result store cannot be corrupted silently: damaged chunks are recomputed, one run writes at a
time (a second is refused while the first lives, allowed after it was SIGKILLed), user files stay."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import strict_json
from typer.testing import CliRunner

from vadapt.campaign import CampaignError
from vadapt.campaign.cli import campaign_app
from vadapt.campaign.execute import run_campaign
from vadapt.campaign.space import load_campaign
from vadapt.campaign.store import LOCK, ResultStore
from vadapt.experiments.chapter3 import example_path

pytestmark = pytest.mark.filterwarnings("ignore:typing.io is deprecated:DeprecationWarning")


def campaign_text(samples: int) -> str:
    return f"""
name = "store test"
scenario = "{example_path()}"
seed = 3
samples = {samples}

[set]
"simulation.t_final" = 10.0
"failures.0.time" = 1.0

[space]
"failures.0.lambda_alpha" = {{ uniform = [-1.5, 0.0] }}
"command.seed" = {{ seeds = 2 }}

[specs.peak]
kind = "peak_error"
bound = 0.15

[run]
chunk = 2
"""


@pytest.fixture(scope="module")
def finished(tmp_path_factory) -> tuple[Path, Path, pd.DataFrame]:
    """A finished 8-scenario campaign in 4 chunks: (campaign file, results folder, rows)."""
    root = tmp_path_factory.mktemp("store")
    path = root / "c.toml"
    path.write_text(campaign_text(4))
    campaign = load_campaign(path)
    out = root / "results"
    run_campaign(campaign, ResultStore.create(out, campaign, ["test"]))
    return path, out, ResultStore(out).read()


def _copy(src: Path, dst: Path) -> Path:
    subprocess.run(["cp", "-a", str(src), str(dst)], check=True)
    return dst


def _run(campaign: Path, out: Path):
    return CliRunner().invoke(campaign_app, ["run", str(campaign), "--out", str(out)])


def test_truncated_chunk_is_detected_and_recomputed(finished, tmp_path):
    campaign, src, rows = finished
    out = _copy(src, tmp_path / "results")
    chunk = out / "chunks" / "chunk-000001.parquet"
    data = chunk.read_bytes()
    chunk.write_bytes(data[: len(data) // 2])
    with pytest.raises(CampaignError, match=r"chunk-000001\.parquet is damaged"):
        ResultStore(out).read()  # the report reads through this: a clear error, not pyarrow's
    others = {p.name: p.stat().st_ino for p in (out / "chunks").iterdir() if p.name != chunk.name}
    res = _run(campaign, out)
    assert res.exit_code == 0, res.output
    assert "chunk 1 (chunks/chunk-000001.parquet) is damaged" in res.stderr and "recomputing it" in res.stderr
    assert "2 run" in res.stdout and "6 already done" in res.stdout
    pd.testing.assert_frame_equal(ResultStore(out).read(), rows)
    assert chunk.read_bytes() == data  # recomputed identically
    for name, ino in others.items():  # the healthy chunks were kept
        assert (out / "chunks" / name).stat().st_ino == ino


def test_chunk_altered_in_place_fails_its_checksum(finished, tmp_path):
    campaign, src, rows = finished
    out = _copy(src, tmp_path / "results")
    chunk = out / "chunks" / "chunk-000002.parquet"
    data = bytearray(chunk.read_bytes())
    data[len(data) // 3] ^= 0xFF  # same size, footer intact
    chunk.write_bytes(bytes(data))
    res = _run(campaign, out)
    assert res.exit_code == 0, res.output
    assert "chunk 2" in res.stderr and "checksum" in res.stderr
    pd.testing.assert_frame_equal(ResultStore(out).read(), rows)


def test_chunk_without_a_recorded_checksum_is_adopted(finished, tmp_path):
    """A run killed between a chunk's rename and the manifest update: the chunk is checked, kept."""
    campaign, src, rows = finished
    out = _copy(src, tmp_path / "results")
    manifest = strict_json.loads((out / "manifest.json").read_text())
    recorded = manifest["chunks"].pop("3")
    (out / "manifest.json").write_text(json.dumps(manifest))
    ino = (out / "chunks" / "chunk-000003.parquet").stat().st_ino
    res = _run(campaign, out)
    assert res.exit_code == 0 and "0 run" in res.stdout, res.output
    assert (out / "chunks" / "chunk-000003.parquet").stat().st_ino == ino
    assert strict_json.loads((out / "manifest.json").read_text())["chunks"]["3"] == recorded
    pd.testing.assert_frame_equal(ResultStore(out).read(), rows)


def test_user_files_are_never_touched(finished, tmp_path):
    campaign, src, _ = finished
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "campaign.toml").write_text("# my campaign\n")
    (mine / "scenario.toml").write_text("# my scenario\n")
    res = _run(campaign, mine)
    assert res.exit_code == 2 and "not empty and not a campaign results folder" in res.stderr, res.output
    assert (mine / "campaign.toml").read_text() == "# my campaign\n"
    assert (mine / "scenario.toml").read_text() == "# my scenario\n"
    assert sorted(p.name for p in mine.iterdir()) == ["campaign.toml", "scenario.toml"]
    # a store with the user's files in it, and a temporary file a killed run left
    out = _copy(src, tmp_path / "results")
    for folder in (out, out / "chunks"):
        (folder / ".tmp-notes.txt").write_text("notes")
        (folder / "notes.txt").write_text("notes")
    (out / "chunks" / ".vadapt-tmp-chunk-000000.parquet.99999").write_bytes(b"half a chunk")
    res = _run(campaign, out)
    assert res.exit_code == 0, res.output
    for folder in (out, out / "chunks"):
        assert (folder / ".tmp-notes.txt").read_text() == "notes" and (folder / "notes.txt").read_text() == "notes"
    assert not list((out / "chunks").glob(".vadapt-tmp-*"))
    # an empty folder is a new store
    empty = tmp_path / "empty"
    empty.mkdir()
    assert _run(campaign, empty).exit_code == 0


def test_second_run_refused_while_first_lives_allowed_after_sigkill(tmp_path):
    campaign = tmp_path / "c.toml"
    campaign.write_text(campaign_text(24))  # 48 scenarios in 24 chunks
    out = tmp_path / "results"
    cmd = [sys.executable, "-m", "vadapt.campaign.cli", "campaign", "run", str(campaign), "--out", str(out)]
    with open(tmp_path / "first.log", "w") as log:
        first = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT)
        try:
            deadline = time.monotonic() + 120
            while not list((out / "chunks").glob("chunk-*.parquet")) and time.monotonic() < deadline:
                assert first.poll() is None, (tmp_path / "first.log").read_text()
                time.sleep(0.01)
            owner = (out / LOCK).read_text()
            assert f"pid {first.pid} on host" in owner
            second = _run(campaign, out)
            assert first.poll() is None, "the first run ended before the second was tried"
            assert second.exit_code == 2, second.output
            lines = second.stderr.strip().splitlines()
            assert len(lines) == 1 and "in use by another run" in lines[0] and f"pid {first.pid}" in lines[0]
        finally:
            os.kill(first.pid, signal.SIGKILL)
            first.wait()
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr
    assert f"breaking a stale lock on {out} (pid {first.pid}" in res.stderr
    df = ResultStore(out).read()
    assert list(df.scenario) == list(range(48))
    assert (out / LOCK).read_text() == ""  # released: no owner recorded


def _unconverged_theta_xc_columns(tmp_path, spec: str) -> dict:
    """``spec`` evaluated on a diverging scenario (x0 = 1e300): the fig 2-1 iteration cannot converge."""
    from vadapt.campaign.execute import evaluate

    text = campaign_text(1).replace('[specs.peak]\nkind = "peak_error"\nbound = 0.15', spec)
    base = Path(example_path()).read_text()
    base = base.replace('model = "short_period"', 'model = "short_period"\nx0 = [1e300, 0.0]')
    (tmp_path / "base.toml").write_text(base)
    path = tmp_path / "c.toml"
    path.write_text(text.replace(f'scenario = "{example_path()}"', 'scenario = "base.toml"'))
    campaign = load_campaign(path)
    return evaluate(campaign, campaign.parameters[:1])


def test_rlas_spec_never_passes_on_an_unconverged_theta_xc(tmp_path):
    """A diverging scenario: the loop does not hold the operating point, so the rlas spec fails as
    an unstable mode would (-1, not NaN: a NaN would rank as the best value in a worst-case search)."""
    cols = _unconverged_theta_xc_columns(tmp_path, '[specs.fq]\nkind = "rlas"\ntheta_xc = "auto"')
    assert bool(cols["diverged"][0]) and cols["robustness.fq"][0] <= -1.0 and not cols["pass.fq"][0]
    detail = strict_json.loads(cols["detail.fq"][0])
    assert detail["theta_xc_converged"] is False and detail["diverged"] is True and "not_verified" not in detail


def test_margin_spec_never_passes_on_an_unconverged_theta_xc(tmp_path):
    """The same diverging scenario: no predicted margin (NaN, a failing verdict) and the reason."""
    cols = _unconverged_theta_xc_columns(tmp_path, '[specs.dm]\nkind = "margin"\nrequired_s = 0.0')
    assert bool(cols["diverged"][0]) and not cols["pass.dm"][0]
    assert "did not converge" in cols["detail.dm"][0]


def test_not_verified_counts_flown_scenarios_only():
    """A spec is not verified on a flown scenario without a robustness; a scenario not flown
    (JSBSim, ``rejected``) is counted apart, so the verdict table and the report's list agree."""
    import pandas as pd

    from vadapt.campaign.store import not_verified

    df = pd.DataFrame({"robustness.s": [np.nan, np.nan, 1.0, -0.5], "rejected": ["", "no trim", "", ""]})
    assert not_verified(df, "s").tolist() == [True, False, False, False]
    assert not_verified(df.drop(columns="rejected"), "s").tolist() == [True, True, False, False]
