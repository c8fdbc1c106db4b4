"""The result store: one folder of Parquet chunks, written atomically, resumable after any kill.

Layout of ``RESULTS/``::

    manifest.json          campaign name, fingerprint, size, chunk size, seed, vadapt version, command
    campaign.toml          the campaign as run, its base scenario pointing to scenario.toml
    scenario.toml          the base scenario as run (with the campaign's [set] applied)
    chunks/chunk-000000.parquet   scenarios 0 .. chunk-1, one row each, keyed by ``scenario``
    chunks/chunk-000001.parquet   ...
    histories.parquet      time histories of the worst scenarios per spec, written once every
                           chunk is done (long format: ``scenario``, ``time_s``, one column per signal)

Chunk ``k`` holds exactly the scenarios ``k * chunk .. (k + 1) * chunk - 1``. It is written to a
temporary file in ``chunks/``, flushed to disk and renamed into place (``os.replace``, atomic on
POSIX), so a chunk file either exists complete or not at all. A run restarted on the same
folder skips the chunks that exist and removes leftover temporary files: nothing finished is
recomputed, nothing is lost, no row appears twice. Every other file is written the same way,
``manifest.json`` last, so a run killed while creating the folder starts afresh on restart;
``histories.parquet`` is written (atomically) by the run that finds every chunk done and the file
missing, so a run killed before it writes it on restart without recomputing any chunk.
"""

from __future__ import annotations

import json
import os
import shlex
from datetime import UTC, datetime
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq
import tomli_w

import vadapt
from vadapt.campaign import CampaignError
from vadapt.campaign.space import Campaign, load_campaign

FORMAT = 1
_TMP = ".tmp-"
HISTORIES = "histories.parquet"


def worst_rows(df: pd.DataFrame, spec: str, k: int) -> list:
    """Row labels of the ``k`` lowest-robustness rows of ``spec`` in ``df`` (NaN last, ties in row order)."""
    return list(df[f"robustness.{spec}"].fillna(np.inf).sort_values(kind="stable").index[:k])


def _write_atomic(path: Path, data: bytes) -> None:
    tmp = path.with_name(f"{_TMP}{path.name}.{os.getpid()}")
    with open(tmp, "wb") as fh:
        fh.write(data)
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)
    _sync_dir(path.parent)


def _sync_dir(folder: Path) -> None:
    fd = os.open(folder, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _parquet(table: pa.Table) -> bytes:
    sink = pa.BufferOutputStream()
    pq.write_table(table, sink)
    return sink.getvalue().to_pybytes()


class ResultStore:
    """A campaign's results folder (see the module docstring for the layout)."""

    def __init__(self, root: str | Path) -> None:
        self.root = Path(root)
        self.chunks = self.root / "chunks"

    @property
    def manifest(self) -> dict:
        """The parsed ``manifest.json``."""
        path = self.root / "manifest.json"
        if not path.is_file():
            raise CampaignError(f"{self.root} is not a campaign results folder (no manifest.json)")
        return json.loads(path.read_text())

    @classmethod
    def create(cls, root: str | Path, campaign: Campaign, command: list[str]) -> ResultStore:
        """Open ``root`` for ``campaign``: new, or resuming the same campaign (else an error)."""
        store = cls(root)
        if (store.root / "manifest.json").is_file():
            old = store.manifest
            if old.get("fingerprint") != campaign.fingerprint:
                raise CampaignError(
                    f"{store.root} holds results of another campaign ({old.get('name')!r}, fingerprint "
                    f"{str(old.get('fingerprint'))[:12]}); give a new --out folder"
                )
            store.remove_temporaries()
            return store
        if store.root.exists() and not store._unstarted():
            raise CampaignError(f"{store.root} exists and is not a campaign results folder; give a new --out folder")
        store.chunks.mkdir(parents=True, exist_ok=True)
        header = f"# As run by: {shlex.join(command)}\n"
        text = tomli_w.dumps(campaign.source | {"scenario": "scenario.toml"})
        _write_atomic(store.root / "campaign.toml", (header + text).encode())
        _write_atomic(store.root / "scenario.toml", tomli_w.dumps(campaign.base).encode())
        manifest = {
            "format": FORMAT,
            "name": campaign.name,
            "fingerprint": campaign.fingerprint,
            "scenarios": campaign.size,
            "chunk": campaign.chunk,
            "seed": campaign.seed,
            "vadapt_version": vadapt.__version__,
            "created_utc": datetime.now(UTC).isoformat(timespec="seconds"),
            "command": shlex.join(command),
        }
        _write_atomic(store.root / "manifest.json", json.dumps(manifest, indent=2).encode())
        return store

    def _unstarted(self) -> bool:
        """True if the folder holds at most what :meth:`create` writes before ``manifest.json``."""
        names = {p.name for p in self.root.iterdir() if not p.name.startswith(_TMP)}
        return names <= {"campaign.toml", "scenario.toml", "chunks"} and not any(self.chunks.glob("chunk-*"))

    def campaign(self) -> Campaign:
        """The campaign as run, rebuilt from the stored files."""
        return load_campaign(self.root / "campaign.toml")

    def chunk_path(self, chunk: int) -> Path:
        """Path of chunk number ``chunk``."""
        return self.chunks / f"chunk-{chunk:06d}.parquet"

    def done(self) -> set[int]:
        """Numbers of the chunks already written."""
        return {int(p.stem.split("-")[1]) for p in self.chunks.glob("chunk-*.parquet")}

    def remove_temporaries(self) -> None:
        """Delete temporary files left by a killed run (never a finished chunk or file)."""
        for folder in (self.root, self.chunks):
            for p in folder.glob(f"{_TMP}*"):
                p.unlink(missing_ok=True)

    def write(self, chunk: int, table: pa.Table) -> None:
        """Write one chunk atomically."""
        _write_atomic(self.chunk_path(chunk), _parquet(table))

    @property
    def histories_path(self) -> Path:
        """Path of the worst scenarios' time histories."""
        return self.root / HISTORIES

    def write_histories(self, table: pa.Table) -> None:
        """Write the worst scenarios' time histories atomically."""
        _write_atomic(self.histories_path, _parquet(table))

    def read_histories(self) -> pd.DataFrame | None:
        """The stored time histories (``None`` until the run has completed and written them)."""
        if not self.histories_path.is_file():
            return None
        return pq.read_table(self.histories_path).to_pandas()

    def read(self) -> pd.DataFrame:
        """Every finished row, sorted by scenario index (checked unique)."""
        paths = sorted(self.chunks.glob("chunk-*.parquet"))
        if not paths:
            return pd.DataFrame({"scenario": pd.Series(dtype="int64")})
        df = pa.concat_tables([pq.read_table(p) for p in paths]).to_pandas()
        df = df.sort_values("scenario", kind="stable").reset_index(drop=True)
        twice = df.scenario[df.scenario.duplicated()]
        if not twice.empty:
            raise CampaignError(f"{self.root}: scenario {int(twice.iloc[0])} appears twice")
        return df
