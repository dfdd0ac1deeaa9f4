"""The job store: every job, upload and finished tile-stage in one SQLite file.

Standard-library ``sqlite3`` in WAL mode under the data directory. A job row holds its
owner (the SHA-256 of the API key that created it, never the key), process, parameters,
input, state, progress, timings, error and results; ``tile_stages`` has a row per
tile-stage a start of the job computed (the latest start that computed it: a stage
computed again, after a restart with another tiling say, belongs to the start that
computed it last), so a job resumed after a restart shows what it did not have to
redo. A stage finished while a start was being stopped may have no row (the stop came
between its end and its record): the report counts such stages apart. State changes
are conditional updates
(``... WHERE state = 'running'``): a job dismissed while it runs stays dismissed
whatever its thread does next.

States: ``accepted`` (queued) → ``running`` → ``successful`` | ``failed``; any state
→ ``dismissed``. A restart puts ``running`` jobs back to ``accepted``.
"""

from __future__ import annotations

import json
import sqlite3
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

__all__ = ["JobRecord", "JobStore", "UploadRecord", "STATES", "UNFINISHED"]

STATES = ("accepted", "running", "successful", "failed", "dismissed")
UNFINISHED = ("accepted", "running")

_SCHEMA = """
CREATE TABLE IF NOT EXISTS jobs (
    id TEXT PRIMARY KEY,
    owner TEXT NOT NULL,
    process TEXT NOT NULL,
    params TEXT NOT NULL,
    options TEXT NOT NULL,
    input_ref TEXT NOT NULL,
    input_path TEXT NOT NULL,
    input_name TEXT NOT NULL,
    state TEXT NOT NULL,
    progress INTEGER NOT NULL DEFAULT 0,
    message TEXT NOT NULL DEFAULT '',
    created REAL NOT NULL,
    started REAL,
    finished REAL,
    updated REAL NOT NULL,
    error TEXT,
    result_path TEXT,
    report TEXT,
    runs INTEGER NOT NULL DEFAULT 0,
    stages_done INTEGER NOT NULL DEFAULT 0,
    stages_total INTEGER NOT NULL DEFAULT 0
);
CREATE INDEX IF NOT EXISTS jobs_by_owner ON jobs (owner, created);
CREATE TABLE IF NOT EXISTS tile_stages (
    job_id TEXT NOT NULL REFERENCES jobs (id) ON DELETE CASCADE,
    stage INTEGER NOT NULL,
    tile INTEGER NOT NULL,
    run INTEGER NOT NULL,
    finished REAL NOT NULL,
    PRIMARY KEY (job_id, stage, tile)
);
CREATE TABLE IF NOT EXISTS uploads (
    id TEXT PRIMARY KEY,
    owner TEXT NOT NULL,
    name TEXT NOT NULL,
    path TEXT NOT NULL,
    size INTEGER NOT NULL,
    format TEXT NOT NULL,
    points INTEGER NOT NULL,
    created REAL NOT NULL
);
"""


@dataclass
class JobRecord:
    """One row of ``jobs`` (``params``, ``options`` and ``report`` decoded)."""

    id: str
    owner: str
    process: str
    params: dict[str, Any]
    options: dict[str, Any]
    input_ref: str
    input_path: str
    input_name: str
    state: str = "accepted"
    progress: int = 0
    message: str = ""
    created: float = field(default_factory=time.time)
    started: float | None = None
    finished: float | None = None
    updated: float = field(default_factory=time.time)
    error: str | None = None
    result_path: str | None = None
    report: dict[str, Any] | None = None
    runs: int = 0
    stages_done: int = 0
    stages_total: int = 0

    _JSON = ("params", "options", "report")

    @classmethod
    def from_row(cls, row: sqlite3.Row) -> JobRecord:
        d = dict(row)
        for k in cls._JSON:
            d[k] = None if d[k] is None else json.loads(d[k])
        return cls(**d)

    def to_row(self) -> dict[str, Any]:
        d = {k: getattr(self, k) for k in self.__dataclass_fields__}
        for k in self._JSON:
            d[k] = None if d[k] is None else json.dumps(d[k])
        return d


@dataclass
class UploadRecord:
    """One row of ``uploads``: a validated file spooled to the data directory."""

    id: str
    owner: str
    name: str
    path: str
    size: int
    format: str
    points: int
    created: float = field(default_factory=time.time)


class JobStore:
    """The SQLite store (thread-safe: one connection behind a lock; every call is one
    short transaction)."""

    def __init__(self, path: str | Path):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._lock = threading.Lock()
        self._db = sqlite3.connect(self.path, check_same_thread=False, isolation_level=None,
                                   timeout=30)
        self._db.row_factory = sqlite3.Row
        self._db.execute("PRAGMA journal_mode=WAL")
        self._db.execute("PRAGMA synchronous=NORMAL")
        self._db.execute("PRAGMA foreign_keys=ON")
        self._db.executescript(_SCHEMA)

    def close(self) -> None:
        with self._lock:
            self._db.close()

    @contextmanager
    def _tx(self) -> Iterator[sqlite3.Connection]:
        with self._lock:
            self._db.execute("BEGIN IMMEDIATE")
            try:
                yield self._db
            except BaseException:
                self._db.execute("ROLLBACK")
                raise
            self._db.execute("COMMIT")

    def _update(self, job_id: str, states: tuple[str, ...], **values: Any) -> bool:
        """Set ``values`` on the job if its state is one of ``states``; True if it was."""
        values.setdefault("updated", time.time())
        sets = ", ".join(f"{k} = :{k}" for k in values)
        marks = ", ".join(f":s{i}" for i in range(len(states)))
        with self._tx() as db:
            cur = db.execute(f"UPDATE jobs SET {sets} WHERE id = :id AND state IN ({marks})",
                             {**values, "id": job_id,
                              **{f"s{i}": s for i, s in enumerate(states)}})
            return cur.rowcount == 1

    # -- jobs ------------------------------------------------------------------------------
    def add_job(self, job: JobRecord) -> None:
        row = job.to_row()
        cols = ", ".join(row)
        with self._tx() as db:
            db.execute(f"INSERT INTO jobs ({cols}) VALUES ({', '.join(':' + k for k in row)})",
                       row)

    def get_job(self, job_id: str, owner: str | None = None) -> JobRecord | None:
        """The job, or None when it does not exist or belongs to another owner."""
        with self._lock:
            row = self._db.execute("SELECT * FROM jobs WHERE id = ?", (job_id,)).fetchone()
        if row is None or (owner is not None and row["owner"] != owner):
            return None
        return JobRecord.from_row(row)

    def list_jobs(self, owner: str, *, states: tuple[str, ...] = (), limit: int = 100,
                  offset: int = 0) -> tuple[list[JobRecord], int]:
        """The owner's jobs, newest first, and how many there are in all."""
        where, args = "owner = ?", [owner]
        if states:
            where += f" AND state IN ({', '.join('?' * len(states))})"
            args += list(states)
        with self._lock:
            total = self._db.execute(f"SELECT COUNT(*) FROM jobs WHERE {where}",
                                     args).fetchone()[0]
            rows = self._db.execute(
                f"SELECT * FROM jobs WHERE {where} ORDER BY created DESC, id LIMIT ? OFFSET ?",
                [*args, limit, offset]).fetchall()
        return [JobRecord.from_row(r) for r in rows], int(total)

    def unfinished(self) -> list[JobRecord]:
        """Jobs left ``accepted`` or ``running`` (by a stop), oldest first."""
        with self._lock:
            rows = self._db.execute("SELECT * FROM jobs WHERE state IN ('accepted', 'running') "
                                    "ORDER BY created, id").fetchall()
        return [JobRecord.from_row(r) for r in rows]

    def begin(self, job_id: str) -> bool:
        """``accepted`` → ``running`` (counts the start); False when it is not accepted."""
        now = time.time()
        with self._tx() as db:
            cur = db.execute("UPDATE jobs SET state = 'running', runs = runs + 1, updated = ?, "
                             "started = COALESCE(started, ?), message = 'started' "
                             "WHERE id = ? AND state = 'accepted'", (now, now, job_id))
            return cur.rowcount == 1

    def record_stage(self, job_id: str, *, stage: int, tile: int, reused: bool, done: int,
                     total: int, message: str) -> None:
        """A finished tile-stage (one row per stage and tile: the start that computed it
        last; ``reused`` ones were computed by an earlier start and keep its row) and the
        progress it brings: ``done`` of ``total`` tile-stages, whatever an earlier start
        had reached (a restart with another ``--tile-points`` plans other tiles and
        counts from its first: the progress follows the message's count, never the old
        percentage)."""
        now = time.time()
        pct = 0 if total <= 0 else min(99, int(100 * done / total))
        with self._tx() as db:
            if not reused:
                db.execute("INSERT OR REPLACE INTO tile_stages (job_id, stage, tile, run, "
                           "finished) SELECT id, ?, ?, runs, ? FROM jobs WHERE id = ?",
                           (stage, tile, now, job_id))
            db.execute("UPDATE jobs SET progress = ?, stages_done = ?, "
                       "stages_total = ?, message = ?, updated = ? "
                       "WHERE id = ? AND state = 'running'",
                       (pct, done, total, message, now, job_id))

    def stage_runs(self, job_id: str) -> dict[tuple[int, int], int]:
        """The start (1: the first) that last computed each recorded (stage, tile)."""
        with self._lock:
            rows = self._db.execute("SELECT stage, tile, run FROM tile_stages WHERE "
                                    "job_id = ?", (job_id,)).fetchall()
        return {(int(r[0]), int(r[1])): int(r[2]) for r in rows}

    def stage_counts(self, job_id: str) -> dict[int, int]:
        """Tile-stages recorded per start of the job (1: the first start)."""
        with self._lock:
            rows = self._db.execute("SELECT run, COUNT(*) FROM tile_stages WHERE job_id = ? "
                                    "GROUP BY run", (job_id,)).fetchall()
        return {int(r[0]): int(r[1]) for r in rows}

    def set_message(self, job_id: str, message: str) -> bool:
        return self._update(job_id, ("running",), message=message)

    def succeed(self, job_id: str, result_path: str, report: dict) -> bool:
        """Mark the job successful; the message names the report's ``warnings`` (what
        the output format dropped or changed), if any."""
        now = time.time()
        said = report.get("warnings") or []
        message = "finished" if not said else \
            f"finished with {len(said)} warning{'s' if len(said) > 1 else ''}: {'; '.join(said)}"
        return self._update(job_id, ("running",), state="successful", progress=100,
                            finished=now, updated=now, result_path=result_path,
                            report=json.dumps(report), message=message)

    def fail(self, job_id: str, error: str) -> bool:
        now = time.time()
        return self._update(job_id, UNFINISHED, state="failed", finished=now, updated=now,
                            error=error, message=f"failed: {error}")

    def requeue(self, job_id: str, message: str) -> bool:
        """Back to ``accepted`` (a restart, or a shutdown in the middle of the job)."""
        return self._update(job_id, UNFINISHED, state="accepted", message=message)

    def dismiss(self, job_id: str) -> bool:
        """Mark the job dismissed (from any other state); False if it already was. A job
        that had finished keeps its finishing time, a failed one its reason in the
        message ("dismissed; it had failed: ...")."""
        with self._tx() as db:
            cur = db.execute(
                "UPDATE jobs SET state = 'dismissed', updated = :now, result_path = NULL, "
                "finished = CASE WHEN state IN ('successful', 'failed') AND finished "
                "IS NOT NULL THEN finished ELSE :now END, "
                "message = CASE WHEN state = 'failed' THEN 'dismissed; it had failed: ' "
                "|| COALESCE(error, message, '') ELSE 'dismissed' END "
                "WHERE id = :id AND state != 'dismissed'", {"now": time.time(), "id": job_id})
            return cur.rowcount > 0

    # -- uploads ---------------------------------------------------------------------------
    def add_upload(self, up: UploadRecord) -> None:
        with self._tx() as db:
            db.execute("INSERT INTO uploads VALUES (:id, :owner, :name, :path, :size, "
                       ":format, :points, :created)", up.__dict__)

    def get_upload(self, upload_id: str, owner: str) -> UploadRecord | None:
        with self._lock:
            row = self._db.execute("SELECT * FROM uploads WHERE id = ? AND owner = ?",
                                   (upload_id, owner)).fetchone()
        return None if row is None else UploadRecord(**dict(row))

    def list_uploads(self, owner: str) -> list[UploadRecord]:
        """The owner's uploads, newest first."""
        with self._lock:
            rows = self._db.execute("SELECT * FROM uploads WHERE owner = ? "
                                    "ORDER BY created DESC, id", (owner,)).fetchall()
        return [UploadRecord(**dict(r)) for r in rows]

    def upload_ids(self) -> set[str]:
        """The ID of every recorded upload (whoever owns it)."""
        with self._lock:
            return {r[0] for r in self._db.execute("SELECT id FROM uploads").fetchall()}

    def delete_upload(self, upload_id: str) -> None:
        with self._tx() as db:
            db.execute("DELETE FROM uploads WHERE id = ?", (upload_id,))
