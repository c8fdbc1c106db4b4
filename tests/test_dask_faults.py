"""Dask faults end in one line after a bounded wait, the store consistent, and a rerun finishes the rest:
a port answered by something other than a scheduler, every worker lost, the scheduler lost."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from vadapt.campaign.execute import DASK_WAIT_S
from vadapt.campaign.store import ResultStore
from vadapt.experiments.chapter3 import example_path

pytestmark = pytest.mark.filterwarnings("ignore:typing.io is deprecated:DeprecationWarning")
CAMPAIGN = f"""
name = "dask faults"
scenario = "{example_path()}"
samples = 40

[set]
"simulation.t_final" = 10.0

[space]
"failures.0.lambda_alpha" = {{ uniform = [-1.5, 0.0] }}

[specs.peak]
kind = "peak_error"
bound = 0.15

[run]
chunk = 1
"""


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _run(campaign: Path, out: Path, address: str) -> list[str]:
    return [sys.executable, "-m", "vadapt.campaign.cli", "campaign", "run", str(campaign), "--out", str(out),
            "--scheduler", address]  # fmt: skip


@pytest.fixture(autouse=True)
def _no_periodic_progress(monkeypatch):
    """The campaign runs below print their error as the one stderr line; a periodic progress line
    (every 10 s, which a loaded machine reaches before the cluster is lost) is not what is tested."""
    monkeypatch.setenv("VADAPT_PROGRESS_INTERVAL_S", "1e9")


def _one_line(stderr: str, *names: str) -> None:
    lines = stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and "Traceback" not in stderr, stderr
    for name in names:
        assert name in lines[0], lines[0]


def test_port_answered_by_something_else(tmp_path):
    server = socket.socket()
    server.bind(("127.0.0.1", 0))
    server.listen()
    accepted = []
    threading.Thread(target=lambda: accepted.append(server.accept()), daemon=True).start()  # never answers
    campaign = tmp_path / "c.toml"
    campaign.write_text(CAMPAIGN)
    address = f"tcp://127.0.0.1:{server.getsockname()[1]}"
    start = time.monotonic()
    res = subprocess.run(_run(campaign, tmp_path / "r", address), capture_output=True, text=True, timeout=120)
    assert time.monotonic() - start < DASK_WAIT_S + 30
    assert res.returncode == 2
    _one_line(res.stderr, "--scheduler", address)
    server.close()


class Cluster:
    """A scheduler and a worker (no nanny: a killed worker stays dead) as subprocesses."""

    def __init__(self, tmp_path: Path) -> None:
        self.port = _free_port()
        self.address = f"tcp://127.0.0.1:{self.port}"
        self.tmp = tmp_path
        self.procs: list[subprocess.Popen] = []
        self.logs: list = []
        self.scheduler = self._start("scheduler", "scheduler", "--host", "127.0.0.1", "--port", str(self.port))
        self.worker = self.start_worker()

    def _start(self, name: str, *args: str) -> subprocess.Popen:
        log = open(self.tmp / f"{name}-{len(self.procs)}.log", "w")
        self.logs.append(log)
        proc = subprocess.Popen([sys.executable, "-m", "dask", *args, "--no-dashboard"], stdout=log,
                                stderr=subprocess.STDOUT)  # fmt: skip
        self.procs.append(proc)
        return proc

    def start_worker(self) -> subprocess.Popen:
        worker = self._start("worker", "worker", self.address, "--host", "127.0.0.1", "--nthreads", "1", "--no-nanny")
        from distributed import Client

        with Client(self.address, timeout="60s") as client:
            client.wait_for_workers(1, timeout=60)
        return worker

    def close(self) -> None:
        for proc in reversed(self.procs):
            if proc.poll() is None:
                proc.kill()
            proc.wait()
        for log in self.logs:
            log.close()


@pytest.mark.parametrize("lost", ["worker", "scheduler"])
def test_cluster_lost_mid_run(tmp_path, lost):
    campaign = tmp_path / "c.toml"
    campaign.write_text(CAMPAIGN)
    out = tmp_path / "results"
    cluster = Cluster(tmp_path)
    try:
        run = subprocess.Popen(_run(campaign, out, cluster.address), stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                               text=True)  # fmt: skip
        deadline = time.monotonic() + 120
        while len(list((out / "chunks").glob("chunk-*.parquet"))) < 2 and time.monotonic() < deadline:
            assert run.poll() is None, run.communicate()
            time.sleep(0.02)
        os.kill((cluster.worker if lost == "worker" else cluster.scheduler).pid, signal.SIGKILL)
        start = time.monotonic()
        _, stderr = run.communicate(timeout=DASK_WAIT_S + 60)
        assert time.monotonic() - start < DASK_WAIT_S + 40  # a bounded wait, not a hang
        assert run.returncode == 2
        _one_line(stderr, "Dask run stopped", "rerun the same command")
        stored = ResultStore(out).read()  # consistent: every stored chunk whole, none twice
        assert 2 <= len(stored) < 40 and not stored.scenario.duplicated().any()
    finally:
        cluster.close()
    cluster = Cluster(tmp_path)  # a new cluster: the rerun finishes the rest
    try:
        res = subprocess.run(_run(campaign, out, cluster.address), capture_output=True, text=True, timeout=300)
        assert res.returncode == 0, res.stderr
        assert f"{len(stored)} already done" in res.stdout
        assert list(ResultStore(out).read().scenario) == list(range(40))
    finally:
        cluster.close()
