"""CPU time per scenario of the shipped short-period campaign with the operating-point specs over
the failure time (docs/performance.md, "Horizons per scenario").

The campaign is examples/campaign_short_period.toml with ``failures.0.time`` drawn uniformly in
[2, 15] s (``fixed``: kept at 5 s), the specs ``flying_qualities`` (``rlas``, ``theta_xc =
"auto"``) and a ``margin`` spec, ``samples`` draws per grid cell (6 ``samples`` scenarios) and
``chunk`` scenarios per chunk. One warm-up run, then ``rounds`` runs of ``run_campaign`` into new
results folders (the step-size checks forgotten first, as a new run starts), numba and BLAS on
one thread; prints the thread CPU time per scenario (ms) of each run as JSON. Compare two
checkouts by running it alternately with each one's ``src`` first on ``PYTHONPATH``:

    PYTHONPATH=src python benchmarks/failure_time_campaign.py . 40 2 8 [fixed]
"""

import copy
import json
import sys
import tempfile
import time
import tomllib
from pathlib import Path

import numba
from threadpoolctl import threadpool_limits

from vadapt.campaign.execute import run_campaign
from vadapt.campaign.space import parse_campaign
from vadapt.campaign.store import ResultStore
from vadapt.sim import simulate

root, samples, rounds, chunk = Path(sys.argv[1]), int(sys.argv[2]), int(sys.argv[3]), int(sys.argv[4])
numba.set_num_threads(1)
example = root / "examples/campaign_short_period.toml"
doc = copy.deepcopy(tomllib.loads(example.read_text()))
base = tomllib.loads((example.parent / doc["scenario"]).read_text())
if sys.argv[5:] != ["fixed"]:
    del doc["set"]["failures.0.time"]
    doc["space"]["failures.0.time"] = {"uniform": [2.0, 15.0]}
doc["specs"] = {"flying_qualities": doc["specs"]["flying_qualities"], "dm": {"kind": "margin", "required_s": 0.0}}
doc["samples"], doc["run"]["chunk"] = samples, chunk
camp = parse_campaign(doc, base)
per_scenario = []
with threadpool_limits(1):
    for r in range(rounds + 1):
        with tempfile.TemporaryDirectory() as tmp:
            store = ResultStore.create(Path(tmp) / "results", camp, ["bench"])
            simulate._PASSED.clear()
            t0 = time.thread_time()
            run_campaign(camp, store)
            seconds = time.thread_time() - t0
        if r:  # the first run compiles or loads the kernels
            per_scenario.append(seconds / camp.size * 1e3)
print(json.dumps({"scenarios": camp.size, "ms_per_scenario": per_scenario}))
