"""Shared fixtures: the chapter-3 short-period example built from the shipped scenario file, and a
real Dask scheduler with one worker."""

from __future__ import annotations

import socket
import subprocess
import sys
from collections.abc import Iterator

import pytest

from vadapt.experiments.chapter3 import load_example
from vadapt.scenario import Scenario


@pytest.fixture(scope="session")
def sp() -> Scenario:
    """The thesis's short-period scenario (section 3.4)."""
    return load_example()


@pytest.fixture
def dask_scheduler(tmp_path) -> Iterator[str]:
    """The address of a real Dask scheduler (separate processes) with one single-threaded worker
    connected; both are stopped afterwards, their logs in ``tmp_path``."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    address = f"tcp://127.0.0.1:{port}"
    dask = [sys.executable, "-m", "dask"]
    logs = [open(tmp_path / f"{name}.log", "w") for name in ("scheduler", "worker")]
    procs = [subprocess.Popen([*dask, "scheduler", "--host", "127.0.0.1", "--port", str(port), "--no-dashboard"],
                              stdout=logs[0], stderr=subprocess.STDOUT)]  # fmt: skip
    try:
        worker = [*dask, "worker", address, "--host", "127.0.0.1", "--nthreads", "1", "--no-nanny", "--no-dashboard"]
        procs.append(subprocess.Popen(worker, stdout=logs[1], stderr=subprocess.STDOUT))
        from distributed import Client

        with Client(address, timeout="60s") as client:
            client.wait_for_workers(1, timeout=60)
        yield address
    finally:
        for proc in reversed(procs):
            proc.terminate()
        for proc in procs:
            try:
                proc.wait(timeout=20)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
        for log in logs:
            log.close()
