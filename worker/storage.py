"""The work directory: tile shards and stage outputs on disk, written atomically.

Big arrays never pass through the Dask scheduler: tasks read and write files here and
exchange paths and small summaries. Layout of one run (``<key>`` is a hash of the input,
of every setting that changes the result and of the code that computes it, so a rerun
with the same inputs finds its own files again and a different run, or one by another
version of mrpca, never does)::

    <work_dir>/<key>/
        lock                            held (flock) while a run uses the folder
        manifest.json                   the plan and tile counts: ingest complete
        frame.pickle                    the whole cloud's CloudFrame
        tiles/t00007.bin                tile 7: ids and original positions (local frame),
                                        raw TILE_DTYPE records in ascending id order
        stages/s000/t00007.json         preparation of tile 7 (box, kNN radii near borders)
        stages/s000/t00007.rim.npy      its border strip (neighbours' stage-1 halo)
        stages/s003/t00007-h<hex>.npy   stage 3 of tile 7 run with halo widths h
        stages/s003/t00007-h<hex>.rim.npy
        stages/s003/t00007-h<hex>.json  its summary: the exactness figures, statistics
        stages/s003/done.json           every tile of stage 3 passed its checks

Every file is written to a temporary name and renamed into place, so a reader sees a
whole file or none; a stage output counts as present only once its summary exists (the
summary is written last). Files are immutable: a stage rerun with a wider halo writes
new names (the halo width is part of them), so a task killed and rerun by Dask, or a
resumed run, can only ever find complete results of the same computation. Two runs
of the same key at once would remove each other's files: the second is refused
(:class:`~mrpca.worker.errors.RunBusy`) while the first holds ``lock``.
"""

from __future__ import annotations

import contextlib
import errno
import hashlib
import json
import os
import pickle
import shutil
import uuid
import warnings
from pathlib import Path

import numpy as np
from mrpca.core.errors import InvalidParameters

from .errors import ClusterUnavailable, RunBusy

__all__ = ["TILE_DTYPE", "OUT_DTYPE", "RunDir", "RowReader", "code_version", "run_key",
           "library_versions", "lock_file", "file_identity", "array_identity", "halo_key",
           "save_array", "save_raw", "append_raw", "load_array", "write_json", "read_json",
           "write_pickle", "read_pickle"]

#: a tile shard: global id (index in the input) and original position in the local frame
TILE_DTYPE = np.dtype([("id", "<i8"), ("xyz", "<f8", (3,))])
#: a stage output (and its rim): id, new position, normal, outlier score, and the
#: thinnest fit among the neighbourhoods containing the point (the next stage's
#: fit_ratio reference, inf where none)
OUT_DTYPE = np.dtype([("id", "<i8"), ("xyz", "<f8", (3,)), ("normal", "<f8", (3,)),
                      ("score", "<f8"), ("fit", "<f8"), ("level", "i1")])

#: bump when the layout or the meaning of a file changes (old work dirs are then ignored)
LAYOUT_VERSION = 3


def _tmp_name(path: Path) -> Path:
    return path.with_name(f".{path.name}.{os.getpid()}.{uuid.uuid4().hex[:8]}.tmp")


def _folder(path: str | os.PathLike, parents: bool) -> Path:
    path = Path(path)
    if parents:
        path.parent.mkdir(parents=True, exist_ok=True)
    return path


def save_array(path: str | os.PathLike, array: np.ndarray, *, parents: bool = True) -> None:
    """Write ``array`` as a ``.npy`` file atomically (temporary name, then rename).
    With ``parents=False`` the folder must exist (a task never recreates a work
    directory its caller removed: the write fails instead)."""
    path = _folder(path, parents)
    tmp = _tmp_name(path)
    try:
        with open(tmp, "wb") as f:
            np.save(f, array, allow_pickle=False)
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def save_raw(path: str | os.PathLike, records: np.ndarray) -> None:
    """Write records as a raw binary file atomically (a tile shard)."""
    path = _folder(path, True)
    tmp = _tmp_name(path)
    try:
        records.tofile(tmp)
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def append_raw(path: str | os.PathLike, records: np.ndarray) -> None:
    """Append records to a raw binary file (a tile shard being ingested)."""
    with open(path, "ab") as f:
        f.write(np.ascontiguousarray(records).data)


def load_array(path: str | os.PathLike, mmap: bool = True) -> np.ndarray:
    """Read a ``.npy`` file written by :func:`save_array` or a raw tile shard (``.bin``
    of :data:`TILE_DTYPE`), memory-mapped by default."""
    if Path(path).suffix == ".bin":
        if mmap:
            return np.memmap(path, dtype=TILE_DTYPE, mode="r")
        return np.fromfile(path, dtype=TILE_DTYPE)
    return np.load(path, mmap_mode="r" if mmap else None, allow_pickle=False)


class RowReader:
    """Reads row ranges of a ``.npy`` record file with plain reads (no memory map, so
    the pages read do not stay in the process's resident set)."""

    def __init__(self, path: str | os.PathLike):
        self.path = Path(path)
        with open(self.path, "rb") as f:
            fmt = np.lib.format
            read_header = fmt.read_array_header_1_0 if fmt.read_magic(f) == (1, 0) \
                else fmt.read_array_header_2_0
            shape, _, dtype = read_header(f)
            self.offset = f.tell()
        self.dtype = dtype
        self.n = int(shape[0])

    def read(self, start: int, stop: int) -> np.ndarray:
        """Rows ``start:stop``."""
        stop = min(stop, self.n)
        if stop <= start:
            return np.zeros(0, self.dtype)
        return np.fromfile(self.path, dtype=self.dtype, count=stop - start,
                           offset=self.offset + start * self.dtype.itemsize)

    def column_cuts(self, name: str, edges: np.ndarray, chunk: int) -> np.ndarray:
        """``searchsorted(column, edges)`` for a sorted column, read ``chunk`` rows at a
        time."""
        cuts = np.zeros(len(edges), dtype=np.int64)
        for start in range(0, self.n, chunk):
            cuts += np.searchsorted(self.read(start, start + chunk)[name], edges)
        return cuts


def write_json(path: str | os.PathLike, obj, *, parents: bool = True) -> None:
    """Write ``obj`` as JSON atomically (``parents`` as for :func:`save_array`)."""
    path = _folder(path, parents)
    tmp = _tmp_name(path)
    try:
        tmp.write_text(json.dumps(obj, sort_keys=True, allow_nan=True))
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def write_pickle(path: str | os.PathLike, obj) -> None:
    """Pickle ``obj`` atomically (values of other layers the worker passes through, such
    as the CloudFrame, whose fields it does not depend on)."""
    path = _folder(path, True)
    tmp = _tmp_name(path)
    try:
        tmp.write_bytes(pickle.dumps(obj))
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def read_pickle(path: str | os.PathLike):
    """The object pickled at ``path`` by this layer, or None when missing or unreadable."""
    try:
        return pickle.loads(Path(path).read_bytes())
    except (OSError, pickle.UnpicklingError, EOFError, AttributeError, TypeError):
        return None


def read_json(path: str | os.PathLike) -> dict | None:
    """The JSON object at ``path``, or None when it is missing or unreadable."""
    try:
        return json.loads(Path(path).read_text())
    except (OSError, ValueError):
        return None


def file_identity(path: str | os.PathLike) -> dict:
    """What identifies an input file's content cheaply: size, modification time and
    hashes of its first and last MiB (all of it up to 2 MiB)."""
    p = Path(path)
    st = p.stat()
    h = hashlib.sha256()
    with open(p, "rb") as f:
        h.update(f.read(1 << 20))
        if st.st_size > 1 << 20:  # found by review: 1-2 MiB files hashed their first only
            f.seek(max(1 << 20, st.st_size - (1 << 20)))
            h.update(f.read(1 << 20))
    return {"size": st.st_size, "mtime_ns": st.st_mtime_ns, "sha256_ends": h.hexdigest()}


def array_identity(points: np.ndarray) -> dict:
    """What identifies an in-memory cloud: its shape and a hash of its bytes."""
    a = np.ascontiguousarray(points, dtype=np.float64)
    return {"shape": list(a.shape), "blake2b": hashlib.blake2b(memoryview(a).cast("B"),
                                                               digest_size=16).hexdigest()}


def code_version() -> str:
    """A hash of the source of mrpca.core and mrpca.worker and of the versions of the
    libraries their figures come from (numpy, scipy; numba's kernels are checked by
    engine): what computes a run's files. A work directory left by other code (another
    automatic K, another stage, a numpy upgraded in between) is then never resumed,
    where its frame and stage files would mix two versions' results; and a Dask worker
    of other code is refused (:func:`mrpca.worker.cluster.check_workers`). Read when
    this module is imported, so that it is the code the process runs, not what an
    upgrade since has put on disk."""
    return _CODE_VERSION


def computes_as(engine: str) -> str:
    """What a task's files depend on besides its inputs, in this process: its mrpca code
    version (numpy's and scipy's in it) and, where ``engine`` would run numba's kernels
    here, numba's version. Every task is given the run's and checks it against its
    worker's (:func:`check_computes_as`)."""
    from mrpca.core.rpca import numba_version

    numba = numba_version() if engine in ("auto", "numba") else ""
    return f"{code_version()} numba {numba or '-'}"


def check_computes_as(expected: str, engine: str) -> None:
    """In a task: ClusterUnavailable where this process would compute otherwise than the
    run's client (``expected``: its :func:`computes_as`). The run's check of the workers
    (:func:`mrpca.worker.cluster.check_workers`) sees those there at its start; a worker
    that joins later (an adaptive cluster's, one restarted from another image) is seen
    here, before it writes anything (found by a user test: its tiles were taken)."""
    mine = computes_as(engine)
    if expected and mine != expected:
        try:
            from distributed import get_worker

            who = f"Dask worker {get_worker().address}"
        except (ImportError, ValueError):
            who = "a worker"
        raise ClusterUnavailable(
            f"{who}, which joined the cluster after the run's check of its workers, runs "
            f"other mrpca code or libraries than the run (code version and numba "
            f"{mine}; the run's {expected}): its tiles would not give the run's result; "
            f"install the run's mrpca on every worker")


def library_versions() -> dict[str, str]:
    """The versions of the libraries a run's figures come from (numpy, scipy), as this
    process imported them; part of :func:`code_version`."""
    return dict(_LIBRARIES)


def _library_versions() -> dict[str, str]:
    import importlib.metadata

    out = {}
    for lib in ("numpy", "scipy"):
        try:
            out[lib] = importlib.metadata.version(lib)
        except importlib.metadata.PackageNotFoundError:
            out[lib] = "-"
    return out


def _code_version() -> str:
    import mrpca.core

    h = hashlib.sha256()
    for pkg in (Path(mrpca.core.__file__).parent, Path(__file__).parent):
        for p in sorted(pkg.rglob("*.py")):
            h.update(f"{pkg.name}/{p.relative_to(pkg).as_posix()}\0".encode())
            h.update(p.read_bytes())
    for lib, version in _LIBRARIES.items():
        h.update(f"{lib} {version}\0".encode())
    return h.hexdigest()[:16]


_LIBRARIES = _library_versions()
_CODE_VERSION = _code_version()


def run_key(**parts) -> str:
    """A short stable hash of the JSON-serialisable ``parts``, the layout version and
    the code version (:func:`code_version`)."""
    blob = json.dumps({"layout": LAYOUT_VERSION, "code": code_version(), **parts},
                      sort_keys=True, default=str)
    return hashlib.sha256(blob.encode()).hexdigest()[:20]


def halo_key(h) -> str:
    """A file-name part naming the exact bits of a halo's face widths."""
    w = np.asarray(h, dtype=">f8").reshape(-1)
    return hashlib.sha1(w.tobytes()).hexdigest()[:16]


#: what flock raises where the file system has no locks
_NO_FLOCK = {errno.ENOSYS, errno.ENOLCK, errno.EOPNOTSUPP, errno.EINVAL}


def lock_file(path: Path, where: str, risk: str) -> int | None:
    """Open ``path`` (created) and take an exclusive flock on it without waiting: the
    descriptor, whose closing releases it. BlockingIOError when another process holds
    it; InvalidParameters (``where`` its opening words) when it cannot be written. Where
    flock is missing (not POSIX, or a file system without locks: Lustre without -o flock,
    some FUSE and CIFS mounts: ENOSYS, ENOLCK, EOPNOTSUPP) None, with a RuntimeWarning
    saying the ``risk`` of going on unlocked."""
    try:
        import fcntl
    except ImportError:  # pragma: no cover - POSIX everywhere mrpca is tested
        return None
    try:
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
    except OSError as exc:
        raise InvalidParameters(f"{where}: cannot write {path.name} there "
                                f"({exc.strerror or exc})") from None
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError as exc:
        os.close(fd)
        if isinstance(exc, BlockingIOError):
            raise
        if exc.errno not in _NO_FLOCK:
            raise
        warnings.warn(f"{where}: its file system has no file locks ({exc.strerror}); "
                      f"{risk}", RuntimeWarning, stacklevel=4)
        return None
    return fd


class RunDir:
    """Paths of one run's work directory (see the module docstring)."""

    def __init__(self, root: str | os.PathLike):
        self.root = Path(root)

    @property
    def manifest(self) -> Path:
        return self.root / "manifest.json"

    @property
    def frame(self) -> Path:
        return self.root / "frame.pickle"

    @property
    def tiles_dir(self) -> Path:
        return self.root / "tiles"

    def tile(self, t: int) -> Path:
        return self.tiles_dir / f"t{t:05d}.bin"

    def stage_dir(self, k: int) -> Path:
        return self.root / "stages" / f"s{k:03d}"

    def prepared(self, t: int) -> tuple[Path, Path]:
        """(summary, rim) of tile ``t``'s preparation."""
        d = self.stage_dir(0)
        return d / f"t{t:05d}.json", d / f"t{t:05d}.rim.npy"

    def output(self, k: int, t: int, h) -> tuple[Path, Path, Path]:
        """(summary, output, rim) of stage ``k`` of tile ``t`` run with halo ``h`` (its
        six face widths)."""
        base = self.stage_dir(k) / f"t{t:05d}-h{halo_key(h)}"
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

    @contextlib.contextmanager
    def locked(self):
        """Hold this run's ``lock`` (an exclusive flock) for the block: RunBusy at once
        when another process holds it, InvalidParameters when the folder cannot be
        written. Where flock is missing (not POSIX, or a file system without locks:
        ENOSYS, ENOLCK, EOPNOTSUPP) the block runs unlocked, with a warning."""
        path = self.root / "lock"
        while True:
            # again each time: a finished run of the same job may have removed the folder
            # since it was made (found by review: then "cannot write lock there", exit 2)
            self.root.mkdir(parents=True, exist_ok=True)
            try:
                fd = lock_file(path, f"work_dir {self.root}", "two runs of one job there at "
                               "once would remove each other's files")
            except BlockingIOError:
                raise RunBusy(f"another run of the same input and parameters is using "
                              f"{self.root}: wait for it to finish, or give another "
                              f"work directory (work_dir, --work-dir)") from None
            except InvalidParameters:
                if not self.root.is_dir():  # removed between the mkdir and the open
                    continue
                raise
            if fd is None:  # no file locks here: run unlocked, as before there was a lock
                yield
                return
            try:
                same = os.fstat(fd).st_ino == os.stat(path).st_ino
            except FileNotFoundError:
                same = False
            if same:
                break
            # the folder went (a finished run removed it) between the open and the lock
            os.close(fd)
        try:
            yield
        finally:
            os.close(fd)  # releases the lock

    def remove(self) -> None:
        shutil.rmtree(self.root, ignore_errors=True)
