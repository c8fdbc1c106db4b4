"""The result store: one folder of Parquet chunks, written atomically, resumable after any kill.

Layout of ``RESULTS/``::

    manifest.json          campaign name, fingerprint, size, chunk size, seed, vadapt version, command,
                           and per finished chunk its row count and SHA-256
    campaign.toml          the campaign as run, its base scenario pointing to scenario.toml
    scenario.toml          the base scenario as run (with the campaign's [set] applied)
    chunks/chunk-000000.parquet   scenarios 0 .. chunk-1, one row each, keyed by ``scenario``
    chunks/chunk-000001.parquet   ...
    histories.parquet      time histories of the worst scenarios per spec, written once every
                           chunk is done (long format: ``scenario``, ``time_s``, one column per signal)
    .vadapt-lock           while a run writes: its pid, host and start time (an exclusive lock)

The store writes only these names and temporary files named ``.vadapt-tmp-*``; it refuses a
non-empty folder that is not a store, and never touches a file it does not own.

Chunk ``k`` holds exactly the scenarios ``k * chunk .. (k + 1) * chunk - 1``. It is written to a
temporary file in ``chunks/`` and renamed into place (``os.replace``, atomic on POSIX), so a chunk
file either exists complete or not at all; its row count and checksum then go into
``manifest.json``. The store flushes to disk (``fsync``) at most every :data:`SYNC_INTERVAL_S` s
and at the end of a run: first the files written since the last flush, then the manifest
(flushed before its rename), then their folders; an ``fsync`` costs 1-6 ms, as much as the rest
of the work on 20 short-period scenarios. A run restarted on the same
folder checks every chunk (checksum, or for a chunk killed before its checksum was recorded the
Parquet footer and the row count), recomputes a damaged one and says so, skips the rest and
removes leftover temporary files. After a killed process (SIGKILL included: its written files
outlive it) nothing finished is recomputed, nothing is lost, no row appears twice; after a power
loss the same holds except for the chunks written in its last :data:`SYNC_INTERVAL_S` s, which
the checksums find damaged or missing and the rerun recomputes.
``histories.parquet`` is written (atomically) by the run that finds every chunk done and the file
missing, so a run killed before it writes it on restart without recomputing any chunk.

One run writes at a time: :meth:`ResultStore.locked` takes an exclusive ``flock`` on
``.vadapt-lock`` (released by the kernel when its process dies, even by SIGKILL) and records the
owner in it; a second run is refused in one line naming the owner, and a lock left by a dead
process is broken with a message.
"""

from __future__ import annotations

import contextlib
import fcntl
import hashlib
import json
import os
import shlex
import socket
import time
from collections.abc import Callable, Collection, Iterator
from concurrent.futures import ThreadPoolExecutor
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
from vadapt.output import output_folder

FORMAT = 2
_TMP = ".vadapt-tmp-"
LOCK = ".vadapt-lock"
MANIFEST = "manifest.json"
HISTORIES = "histories.parquet"
OWNED = {MANIFEST, "campaign.toml", "scenario.toml", "chunks", HISTORIES, LOCK}
Notify = Callable[[str], None]


def worst_rows(df: pd.DataFrame, spec: str, k: int) -> list:
    """Row labels of the ``k`` lowest-robustness rows of ``spec`` in ``df`` (NaN last, ties in row order)."""
    return list(df.index[lowest(df[f"robustness.{spec}"].to_numpy(dtype=float), k)])


def not_verified(df: pd.DataFrame, spec: str) -> pd.Series:
    """Rows of the results whose scenario was flown but where ``spec`` has no robustness (NaN: not
    computed, a failing verdict); a JSBSim scenario that was not flown (``rejected``) is counted
    apart, as not flown."""
    gone = df[f"robustness.{spec}"].isna()
    return gone & (df.rejected == "") if "rejected" in df else gone


def lowest(robustness: np.ndarray, k: int) -> np.ndarray:
    """Positions of the ``k`` lowest values of ``robustness`` (NaN last, ties in order)."""
    return np.argsort(np.where(np.isnan(robustness), np.inf, robustness), kind="stable")[:k]


SYNC_INTERVAL_S = 2.0  # longest time a written chunk file and its manifest entry wait for their flush to disk


def _temporary(path: Path, data: bytes) -> Path:
    """``data`` written to a temporary file beside ``path`` (to be renamed into place)."""
    tmp = path.with_name(f"{_TMP}{path.name}.{os.getpid()}")
    with open(tmp, "wb") as fh:
        fh.write(data)
    return tmp


def _write_atomic(path: Path, data: bytes, *, sync: bool = True, sync_dir: bool = True) -> None:
    """Write ``path`` through a temporary file renamed into place; ``sync``: the file flushed to disk
    before its rename, ``sync_dir`` then its folder (else the caller flushes the folder)."""
    tmp = _temporary(path, data)
    if sync:
        _sync(tmp)
    os.replace(tmp, path)
    if sync and sync_dir:
        _sync(path.parent)


def _sync(path: Path) -> None:
    """Flush the file or folder at ``path`` to disk (``fsync``)."""
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _sync_all(paths: Collection[Path]) -> None:
    """:func:`_sync` of every path, at once (in threads): the file system commits them together
    (four files: 1-9 ms instead of 11-16 ms one after the other, on ext4)."""
    if len(paths) <= 1:
        for path in paths:
            _sync(path)
        return
    with ThreadPoolExecutor(len(paths)) as pool:
        list(pool.map(_sync, paths))


def _parquet(table: pa.Table) -> bytes:
    sink = pa.BufferOutputStream()
    pq.write_table(table, sink)
    return sink.getvalue().to_pybytes()


def _sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


class ResultStore:
    """A campaign's results folder (see the module docstring for the layout)."""

    def __init__(self, root: str | Path) -> None:
        self.root = Path(root)
        self.chunks = self.root / "chunks"
        self._unsynced: list[Path] = []  # files written since the last flush
        self._chunks: dict[str, dict] | None = None  # the manifest's chunk entries not yet flushed
        self._synced_at = time.monotonic()

    @property
    def manifest(self) -> dict:
        """The parsed ``manifest.json``."""
        path = self.root / MANIFEST
        if not path.is_file():
            raise CampaignError(f"{self.root} is not a campaign results folder (no {MANIFEST})")
        try:
            data = json.loads(path.read_text())
        except (UnicodeDecodeError, json.JSONDecodeError):
            data = None
        if not isinstance(data, dict) or "fingerprint" not in data or not isinstance(data.get("chunks", {}), dict):
            raise CampaignError(f"{path} is not a vadapt campaign manifest; give a folder of vadapt campaign run")
        return data

    @classmethod
    def create(cls, root: str | Path, campaign: Campaign, command: list[str],
               notify: Notify | None = None) -> ResultStore:  # fmt: skip
        """Open ``root`` for ``campaign``: new (absent or empty), or resuming the same campaign.

        A folder holding anything else, or another campaign's results, is refused; ``notify``
        receives the message of a stale lock broken (see :meth:`locked`).
        """
        store = cls(output_folder(root))
        if (store.root / MANIFEST).is_file():
            old = store.manifest
            if old.get("fingerprint") != campaign.fingerprint:
                raise CampaignError(
                    f"{store.root} holds results of another campaign ({old.get('name')!r}, fingerprint "
                    f"{str(old.get('fingerprint'))[:12]}); give a new --out folder"
                )
            with store.locked(notify):
                store._write_sources(campaign, old.get("command", ""), missing_only=True)
            return store
        if store.root.exists() and not store._unstarted():
            raise CampaignError(f"{store.root} is not empty and not a campaign results folder; "
                                "give a new or empty --out folder")  # fmt: skip
        store.chunks.mkdir(parents=True, exist_ok=True)
        with store.locked(notify):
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
                "chunks": {},
            }
            _write_atomic(store.root / MANIFEST, json.dumps(manifest, indent=2).encode(), sync_dir=False)
            store._write_sources(campaign, manifest["command"])
        return store

    def _write_sources(self, campaign: Campaign, command: str, *, missing_only: bool = False) -> None:
        """``campaign.toml`` and ``scenario.toml`` (after the manifest: a kill between them is resumed)."""
        header = f"# As run by: {command}\n"
        files = {"campaign.toml": header + tomli_w.dumps(campaign.source | {"scenario": "scenario.toml"}),
                 "scenario.toml": tomli_w.dumps(campaign.base)}  # fmt: skip
        for name, text in files.items():
            if not (missing_only and (self.root / name).is_file()):
                _write_atomic(self.root / name, text.encode(), sync_dir=False)
        _sync(self.root)  # the renames of the manifest and of these files

    def _unstarted(self) -> bool:
        """True if the folder holds nothing, or only what a run killed before its manifest left."""
        names = {p.name for p in self.root.iterdir() if not p.name.startswith(_TMP)}
        return names <= {"chunks", LOCK} and not any(self.chunks.glob("*"))

    @contextlib.contextmanager
    def locked(self, notify: Notify | None = None) -> Iterator[ResultStore]:
        """Hold the store's exclusive lock (``.vadapt-lock``: pid, host, start time) while writing.

        A lock held by a live run is a :class:`CampaignError` naming it; a lock file left by a
        dead run is broken, with a message through ``notify``.
        """
        path = self.root / LOCK
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                owner = os.pread(fd, 512, 0).decode(errors="replace").strip() or "another process"
                raise CampaignError(f"{self.root} is in use by another run ({owner}); wait for it to end, "
                                    "or stop it and rerun") from None  # fmt: skip
            stale = os.pread(fd, 512, 0).decode(errors="replace").strip()
            if stale and notify is not None:
                notify(f"breaking a stale lock on {self.root} ({stale}: that process is gone)")
            stamp = datetime.now(UTC).isoformat(timespec="seconds")
            os.ftruncate(fd, 0)
            os.pwrite(fd, f"pid {os.getpid()} on host {socket.gethostname()}, since {stamp}".encode(), 0)
            try:
                yield self
            finally:
                os.ftruncate(fd, 0)  # a clean exit leaves an empty lock file: nothing stale
        finally:
            os.close(fd)  # releases the flock

    def verify(self, campaign: Campaign, notify: Notify | None = None) -> None:
        """Check every chunk file (checksum, or footer and row count) and delete a damaged one.

        Call under :meth:`locked`. A deleted chunk is then recomputed by the run, and ``notify``
        says so; a complete chunk without a recorded checksum (killed in between) gets one.
        """
        manifest = self.manifest
        recorded = manifest.get("chunks", {})
        changed = False
        for chunk in sorted(self.done()):
            path = self.chunk_path(chunk)
            rows = min(campaign.chunk, campaign.size - chunk * campaign.chunk)
            entry = recorded.get(str(chunk))
            problem = self._problem(path, rows, entry)
            if problem is None and entry is None:
                recorded[str(chunk)] = {"rows": rows, "sha256": _sha256(path)}
                changed = True
            elif problem is not None:
                if notify is not None:
                    notify(f"chunk {chunk} ({path.relative_to(self.root)}) is damaged ({problem}); recomputing it")
                path.unlink()
                if recorded.pop(str(chunk), None) is not None:
                    changed = True
        if changed:
            self._save_manifest(manifest | {"chunks": recorded})

    @staticmethod
    def _problem(path: Path, rows: int, entry: dict | None) -> str | None:
        """Why the chunk file at ``path`` is not the complete chunk of ``rows`` rows, or None."""
        if entry is not None:
            if _sha256(path) != entry.get("sha256"):
                return "its checksum differs from the manifest's"
            return None
        try:
            found = pq.read_metadata(path).num_rows
        except (OSError, pa.ArrowException) as exc:
            return f"unreadable: {str(exc).splitlines()[0]}"
        return None if found == rows else f"{found} rows instead of {rows}"

    def _save_manifest(self, manifest: dict) -> None:
        _write_atomic(self.root / MANIFEST, json.dumps(manifest, indent=2).encode())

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
        """Delete temporary files (``.vadapt-tmp-*``) left by a killed run; call under :meth:`locked`."""
        for folder in (self.root, self.chunks):
            for p in folder.glob(f"{_TMP}*"):
                p.unlink(missing_ok=True)

    def write(self, chunk: int, table: pa.Table) -> None:
        """Write one chunk atomically and record its row count and checksum for the manifest.

        The chunk file and the manifest are flushed to disk with the others written since the
        last flush once :data:`SYNC_INTERVAL_S` s have passed (:meth:`flush` at the end of a
        run). Killed before, the chunk file is complete or absent, and a rerun checks it without
        its checksum (its footer and row count, :meth:`verify`)."""
        path = self.chunk_path(chunk)
        data = _parquet(table)
        _write_atomic(path, data, sync=False)
        self._unsynced.append(path)
        if self._chunks is None:
            self._chunks = dict(self.manifest.get("chunks", {}))
        self._chunks[str(chunk)] = {"rows": table.num_rows, "sha256": hashlib.sha256(data).hexdigest()}
        if time.monotonic() - self._synced_at >= SYNC_INTERVAL_S:
            self.flush()

    def flush(self) -> None:
        """Flush to disk the files written since the last flush and the manifest with their entries
        (its new version before its rename), then their folders."""
        files = [path for path in self._unsynced if path.is_file()]
        if self._chunks is None:
            _sync_all(files)
        else:
            manifest = self.root / MANIFEST
            text = json.dumps(self.manifest | {"chunks": self._chunks}, indent=2)
            tmp = _temporary(manifest, text.encode())
            _sync_all([*files, tmp])
            os.replace(tmp, manifest)
            files.append(manifest)
        _sync_all({path.parent for path in files})
        self._unsynced.clear()
        self._chunks = None
        self._synced_at = time.monotonic()

    @property
    def histories_path(self) -> Path:
        """Path of the worst scenarios' time histories."""
        return self.root / HISTORIES

    def write_histories(self, table: pa.Table) -> None:
        """Write the worst scenarios' time histories atomically (flushed to disk by :meth:`flush`)."""
        _write_atomic(self.histories_path, _parquet(table), sync=False)
        self._unsynced.append(self.histories_path)

    def read_histories(self) -> pd.DataFrame | None:
        """The stored time histories (``None`` until the run has completed and written them)."""
        if not self.histories_path.is_file():
            return None
        return pq.read_table(self.histories_path).to_pandas()

    def read(self) -> pd.DataFrame:
        """Every finished row, sorted by scenario index (checked unique, each chunk checked whole)."""
        paths = sorted(self.chunks.glob("chunk-*.parquet"))
        if not paths:
            return pd.DataFrame({"scenario": pd.Series(dtype="int64")})
        recorded = self.manifest.get("chunks", {})
        for path in paths:
            entry = recorded.get(str(int(path.stem.split("-")[1])))
            problem = self._problem(path, entry["rows"] if entry else -1, entry) if entry else None
            if entry is None:
                try:
                    pq.read_metadata(path)
                except (OSError, pa.ArrowException) as exc:
                    problem = f"unreadable: {str(exc).splitlines()[0]}"
            if problem is not None:
                raise CampaignError(f"{path} is damaged ({problem}); rerun vadapt campaign run on "
                                    f"{self.root} to recompute it")  # fmt: skip
        df = pa.concat_tables([pq.read_table(p) for p in paths]).to_pandas()
        df = df.sort_values("scenario", kind="stable").reset_index(drop=True)
        twice = df.scenario[df.scenario.duplicated()]
        if not twice.empty:
            raise CampaignError(f"{self.root}: scenario {int(twice.iloc[0])} appears twice")
        return df
