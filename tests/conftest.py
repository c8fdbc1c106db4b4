"""Shared fixtures: the chapter-3 short-period example built from the shipped scenario file, and a
real Dask scheduler with one worker; and the order in which the test workers take the files."""

from __future__ import annotations

import socket
import subprocess
import sys
from collections.abc import Iterator

import pytest

from vadapt.experiments.chapter3 import load_example
from vadapt.scenario import Scenario

# The test files by their cost from an empty kernel cache (CPU seconds, most of it numba compiling
# kernels), the costliest first: `make test` runs pytest-xdist with `--dist loadfile
# --no-loadscope-reorder`, which hands the files to the workers in collection order, so the long files
# start first, on different workers, and the short ones fill in at the end (xdist's own order, by
# number of tests, left a few-test file of minutes for last, with the other worker idle). A file not
# listed runs after these, in pytest's order.
COSTLIEST_FIRST = (
    "test_simulator.py", "test_modifications.py", "test_jsbsim_transport.py", "test_input_path.py",
    "test_margins.py", "test_campaign.py", "test_chapter4.py", "test_chapter5.py", "test_docs.py",
    "test_reproduce.py", "test_kernel_cache.py", "test_packaging.py", "test_dask_faults.py", "test_cli.py",
    "test_jsbsim.py", "test_malformed_inputs.py", "test_jsbsim_campaign.py", "test_rate_limits.py",
    "test_jsbsim_loop.py", "test_specialized.py", "test_mrac_example.py", "test_scenario_transport.py",
    "test_rlas.py", "test_progress.py", "test_api.py",
)  # fmt: skip


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    """Sort the tests by file in the order of :data:`COSTLIEST_FIRST` (stable: a file's own order kept)."""
    rank = {name: k for k, name in enumerate(COSTLIEST_FIRST)}
    items.sort(key=lambda item: rank.get(item.path.name, len(rank)))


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
