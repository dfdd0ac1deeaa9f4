"""The work directory: tile shards and stage outputs on disk, written atomically.

Big arrays never pass through the Dask scheduler: tasks read and write files here and
exchange paths and small summaries. Layout of one run (``<key>`` is a hash of the input
and of every setting that changes the result, so a rerun with the same inputs finds its
own files again and a different run never does)::

    <work_dir>/<key>/
        manifest.json                   the plan, the cloud frame, ingest complete
        tiles/t00007.npy                tile 7: ids and original positions (local frame)
        stages/s000/t00007.json         preparation of tile 7 (box, kNN radii near borders)
        stages/s000/t00007.rim.npy      its border strip (neighbours' stage-1 halo)
        stages/s003/t00007-h<hex>.npy   stage 3 of tile 7 run with halo width h
        stages/s003/t00007-h<hex>.rim.npy
        stages/s003/t00007-h<hex>.json  its summary: the exactness figures, statistics
        stages/s003/done.json           every tile of stage 3 passed its checks

Every file is written to a temporary name and renamed into place, so a reader sees a
whole file or none; a stage output counts as present only once its summary exists (the
summary is written last). Files are immutable: a stage rerun with a wider halo writes
new names (the halo width is part of them), so a task killed and rerun by Dask, or a
resumed run, can only ever find complete results of the same computation.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import struct
import uuid
from pathlib import Path

import numpy as np

__all__ = ["TILE_DTYPE", "OUT_DTYPE", "RunDir", "run_key", "file_identity",
           "array_identity", "save_array", "load_array", "write_json", "read_json"]

#: a tile shard: global id (index in the input) and original position in the local frame
TILE_DTYPE = np.dtype([("id", "<i8"), ("xyz", "<f8", (3,))])
#: a stage output (and its rim): id, new position, normal, outlier score
OUT_DTYPE = np.dtype([("id", "<i8"), ("xyz", "<f8", (3,)), ("normal", "<f8", (3,)),
                      ("score", "<f8")])

#: bump when the layout or the meaning of a file changes (old work dirs are then ignored)
LAYOUT_VERSION = 1


def _tmp_name(path: Path) -> Path:
    return path.with_name(f".{path.name}.{os.getpid()}.{uuid.uuid4().hex[:8]}.tmp")


def save_array(path: str | os.PathLike, array: np.ndarray) -> None:
    """Write ``array`` as a ``.npy`` file atomically (temporary name, then rename)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = _tmp_name(path)
    try:
        with open(tmp, "wb") as f:
            np.save(f, array, allow_pickle=False)
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def load_array(path: str | os.PathLike, mmap: bool = True) -> np.ndarray:
    """Read a ``.npy`` file written by :func:`save_array` (memory-mapped by default)."""
    return np.load(path, mmap_mode="r" if mmap else None, allow_pickle=False)


def write_json(path: str | os.PathLike, obj) -> None:
    """Write ``obj`` as JSON atomically."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = _tmp_name(path)
    try:
        tmp.write_text(json.dumps(obj, sort_keys=True, allow_nan=True))
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def read_json(path: str | os.PathLike) -> dict | None:
    """The JSON object at ``path``, or None when it is missing or unreadable."""
    try:
        return json.loads(Path(path).read_text())
    except (OSError, ValueError):
        return None


def file_identity(path: str | os.PathLike) -> dict:
    """What identifies an input file's content cheaply: size, modification time and
    hashes of its first and last MiB."""
    p = Path(path)
    st = p.stat()
    h = hashlib.sha256()
    with open(p, "rb") as f:
        h.update(f.read(1 << 20))
        if st.st_size > 2 << 20:
            f.seek(-(1 << 20), os.SEEK_END)
            h.update(f.read(1 << 20))
    return {"size": st.st_size, "mtime_ns": st.st_mtime_ns, "sha256_ends": h.hexdigest()}


def array_identity(points: np.ndarray) -> dict:
    """What identifies an in-memory cloud: its shape and a hash of its bytes."""
    a = np.ascontiguousarray(points, dtype=np.float64)
    return {"shape": list(a.shape), "blake2b": hashlib.blake2b(memoryview(a).cast("B"),
                                                               digest_size=16).hexdigest()}


def run_key(**parts) -> str:
    """A short stable hash of the JSON-serialisable ``parts``."""
    blob = json.dumps({"layout": LAYOUT_VERSION, **parts}, sort_keys=True, default=str)
    return hashlib.sha256(blob.encode()).hexdigest()[:20]


def _hkey(h: float) -> str:
    """The exact bits of a halo width, as a file-name part."""
    return struct.pack(">d", float(h)).hex()


class RunDir:
    """Paths of one run's work directory (see the module docstring)."""

    def __init__(self, root: str | os.PathLike):
        self.root = Path(root)

    @property
    def manifest(self) -> Path:
        return self.root / "manifest.json"

    @property
    def tiles_dir(self) -> Path:
        return self.root / "tiles"

    def tile(self, t: int) -> Path:
        return self.tiles_dir / f"t{t:05d}.npy"

    def stage_dir(self, k: int) -> Path:
        return self.root / "stages" / f"s{k:03d}"

    def prepared(self, t: int) -> tuple[Path, Path]:
        """(summary, rim) of tile ``t``'s preparation."""
        d = self.stage_dir(0)
        return d / f"t{t:05d}.json", d / f"t{t:05d}.rim.npy"

    def output(self, k: int, t: int, h: float) -> tuple[Path, Path, Path]:
        """(summary, output, rim) of stage ``k`` of tile ``t`` run with halo ``h``."""
        base = self.stage_dir(k) / f"t{t:05d}-h{_hkey(h)}"
        return (base.with_name(base.name + ".json"), base.with_name(base.name + ".npy"),
                base.with_name(base.name + ".rim.npy"))

    def summaries(self, k: int) -> dict[int, list[dict]]:
        """Every complete attempt of stage ``k``, by tile (summaries whose files are all
        present)."""
        found: dict[int, list[dict]] = {}
        for p in sorted(self.stage_dir(k).glob("t*-h*.json")):
            s = read_json(p)
            if s is not None and all((self.root / s[f]).exists() for f in ("out", "rim")):
                found.setdefault(int(s["tile"]), []).append(s)
        return found

    def done(self, k: int) -> Path:
        return self.stage_dir(k) / "done.json"

    def drop_stage(self, k: int) -> None:
        """Delete stage ``k``'s files except its ``done.json`` record."""
        d = self.stage_dir(k)
        if not d.exists():
            return
        for p in d.iterdir():
            if p.name != "done.json":
                if p.is_dir():
                    shutil.rmtree(p, ignore_errors=True)
                else:
                    p.unlink(missing_ok=True)

    def rel(self, path: Path) -> str:
        """``path`` relative to the run's root (what summaries and task specs store, so
        that a shared work directory may be mounted anywhere)."""
        return str(Path(path).relative_to(self.root))

    def drop_attempts(self, k: int, keep: set[str]) -> None:
        """Delete the files of stage ``k`` attempts whose output (relative path) is not
        in ``keep``."""
        for p in self.stage_dir(k).glob("t*-h*.json"):
            s = read_json(p)
            if s is not None and s["out"] in keep:
                continue
            if s is not None:
                for f in ("out", "rim"):
                    (self.root / s[f]).unlink(missing_ok=True)
            p.unlink(missing_ok=True)

    def remove(self) -> None:
        shutil.rmtree(self.root, ignore_errors=True)
