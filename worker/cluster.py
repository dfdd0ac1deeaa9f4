"""Where the tasks run: the caller's client, a scheduler address, an embedded
``LocalCluster``, or the caller's own process for a cloud of one tile."""

from __future__ import annotations

import asyncio
import concurrent.futures
import contextlib
import logging
import math
import os
import pickle
import uuid
from collections.abc import Iterator
from pathlib import Path

from mrpca.core.errors import InvalidParameters

from .errors import ClusterUnavailable
from .graph import DaskRunner, InlineRunner

__all__ = ["runner_for", "local_client", "connect", "connect_timeout", "check_workers",
           "client_status", "check_worker_count", "check_scheduler_address",
           "probe_scheduler"]

#: seconds to wait for a scheduler address to answer, unless MRPCA_CONNECT_TIMEOUT says
CONNECT_TIMEOUT_S = 10.0
_WORKER_WAIT_S = 30


def connect_timeout() -> float:
    """Seconds to wait for a Dask scheduler to answer: ``MRPCA_CONNECT_TIMEOUT`` when set
    (a positive number), else :data:`CONNECT_TIMEOUT_S`."""
    text = os.environ.get("MRPCA_CONNECT_TIMEOUT", "").strip()
    if not text:
        return CONNECT_TIMEOUT_S
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not (math.isfinite(value) and value > 0):
        raise InvalidParameters(f"MRPCA_CONNECT_TIMEOUT must be a positive number of "
                                f"seconds, got {text!r}")
    return value


def check_scheduler_address(address) -> None:
    """InvalidParameters unless ``address`` is a Dask address Dask can connect to
    ("tcp://host:port", or another comm's scheme with what it needs)."""
    from distributed.comm.addressing import parse_address, parse_host_port
    from distributed.comm.registry import get_backend

    if not isinstance(address, str) or not address.strip():
        raise InvalidParameters(f"the scheduler address must be a text such as "
                                f"tcp://host:8786, got {address!r}")
    try:
        scheme, location = parse_address(address, strict=True)
        get_backend(scheme)
        if scheme == "inproc":
            raise ValueError("an inproc address reaches a scheduler of this process "
                             "only: pass its client instead")
        if scheme in ("tcp", "tls"):
            _, port = parse_host_port(location)
            if not 0 < int(port) < 65536:  # found by a user test: 99999 waited 10 s
                raise ValueError(f"port {port} is not one of 1 to 65535")
    except ValueError as exc:
        raise InvalidParameters(f"the scheduler address {address!r} is not one Dask can "
                                f"connect to ({exc}); expected tcp://host:port") from None


def probe_scheduler(address: str, timeout: float | None = None) -> None:
    """Check that a Dask scheduler answers at ``address`` within ``timeout`` seconds
    (:func:`connect_timeout` by default): a connection and one identity request, under
    one deadline, since a listener that accepts and never answers holds a
    ``distributed.Client`` far longer than its own timeout. ClusterUnavailable,
    naming the address, otherwise."""
    from distributed.comm import connect as comm_connect
    from distributed.security import Security

    check_scheduler_address(address)
    # TLS (tls://) from Dask's configuration, as distributed.Client takes it
    security = Security().get_connection_args("client")
    timeout = connect_timeout() if timeout is None else timeout

    async def ask():
        comm = await comm_connect(address, timeout=timeout, **security)
        try:
            await comm.write({"op": "identity", "reply": True})
            return await comm.read()
        finally:
            comm.abort()

    def run():
        return asyncio.run(asyncio.wait_for(ask(), timeout))

    # a thread of its own: the caller may be running an event loop
    with concurrent.futures.ThreadPoolExecutor(1) as pool:
        try:
            reply = pool.submit(run).result()
        except (asyncio.TimeoutError, TimeoutError):
            raise ClusterUnavailable(f"cannot reach the Dask scheduler at {address}: no "
                                     f"answer within {timeout:g} s (MRPCA_CONNECT_TIMEOUT)",
                                     transient=True) from None
        except Exception as exc:  # OSError, CommClosedError, a garbled reply
            raise ClusterUnavailable(f"cannot reach the Dask scheduler at {address}: "
                                     f"{exc}", transient=True) from None
    if not (isinstance(reply, dict) and reply.get("type") == "Scheduler"):
        raise ClusterUnavailable(f"{address} answered, but not as a Dask scheduler")


@contextlib.contextmanager
def connect(address: str, *, set_as_default: bool = False):
    """A ``distributed.Client`` connected to the scheduler at ``address``, closed on exit;
    InvalidParameters for an address Dask cannot use, ClusterUnavailable, naming the
    address, when it does not answer within :func:`connect_timeout` seconds
    (:func:`probe_scheduler` first)."""
    from distributed import Client

    timeout = connect_timeout()
    probe_scheduler(address, timeout)
    try:
        c = Client(address, timeout=timeout, set_as_default=set_as_default)
    except (OSError, TimeoutError) as exc:
        raise ClusterUnavailable(f"cannot reach the Dask scheduler at {address}: "
                                 f"{exc}", transient=True) from None
    try:
        yield c
    finally:
        c.close()


def check_worker_count(workers) -> None:
    """Raise InvalidParameters unless ``workers`` is None or an integer >= 1."""
    if workers is not None and (isinstance(workers, bool) or not isinstance(workers, int)
                                or workers < 1):
        raise InvalidParameters(f"workers must be an integer >= 1, got {workers!r}")


@contextlib.contextmanager
def runner_for(client=None, scheduler: str | None = None, workers: int | None = None,
               n_tiles: int = 2) -> Iterator[object]:
    """A task runner for one job, closed (with anything it started) on exit.

    ``client`` is used as given; ``scheduler`` ("tcp://host:port") is connected to and
    disconnected after; otherwise a cloud of one tile runs in this process and a larger
    one on an embedded ``LocalCluster`` of ``workers`` processes (default: one per core),
    one thread each, listening on 127.0.0.1 only. The clients this opens are not made
    the process's default client (the caller's own Dask work is not redirected).
    """
    check_worker_count(workers)
    if client is not None and scheduler is not None:
        raise InvalidParameters("give either client or scheduler, not both")
    if client is not None and workers is not None:  # found by review: ignored
        raise InvalidParameters("workers sizes the embedded cluster; with a client the "
                                "client's cluster runs: give one or the other")
    if client is not None:
        yield DaskRunner(client)
        return
    if scheduler is None and n_tiles <= 1:
        yield InlineRunner()
        return
    try:
        import distributed  # noqa: F401
    except ImportError:  # pragma: no cover - the extra is installed in every test env
        raise InvalidParameters("running more than one tile needs Dask: pip install "
                                "'mrpca[worker]'") from None
    if scheduler is not None:
        with connect(scheduler) as c:
            try:
                c.wait_for_workers(1, timeout=_WORKER_WAIT_S)
            except TimeoutError:
                raise ClusterUnavailable(f"the Dask scheduler at {scheduler} has no workers "
                                         f"(waited {_WORKER_WAIT_S} s)", transient=True) from None
            yield DaskRunner(c)
        return
    with local_client(workers, set_as_default=False) as c:
        yield DaskRunner(c)


@contextlib.contextmanager
def local_client(workers: int | None = None, *, set_as_default: bool = True):
    """A ``distributed.Client`` on a fresh ``LocalCluster`` of ``workers`` processes
    (default: one per core), one thread each, listening on 127.0.0.1 only; both are
    closed on exit. The scheduler's HTTP endpoint (health, dashboard) takes a free port
    of 127.0.0.1, never the fixed dashboard port 8787 (another cluster may hold it)."""
    check_worker_count(workers)
    from distributed import Client, LocalCluster

    n = workers or os.cpu_count() or 1
    with LocalCluster(n_workers=n, threads_per_worker=1, processes=True, host="127.0.0.1",
                      # CRITICAL: a worker's heartbeat racing the shutdown logs a
                      # CommClosedError traceback at ERROR; task errors reach us anyway,
                      # through the futures
                      dashboard_address="127.0.0.1:0", silence_logs=logging.CRITICAL,
                      # the workers ignore a terminal's Ctrl-C, which this process handles
                      preload=["mrpca.worker._sigint"]) as cluster, \
            Client(cluster, set_as_default=set_as_default) as c:
        yield c


def _probe(path: str) -> tuple[str, str, str, dict[str, str]]:
    """What a worker sees: the probe file's text ('' where it cannot read it), the
    version of its mrpca code, of its numba ('' without), its numpy and scipy versions."""
    from mrpca.core.rpca import numba_version

    from .storage import code_version, library_versions
    try:
        text = Path(path).read_text()
    except OSError:
        text = ""
    return text, code_version(), numba_version(), library_versions()


def client_status(client) -> str | None:
    """The status of a ``distributed.Client`` that is not (or no longer) connected to its
    scheduler ('closed' after losing it, ...); None for one that is, or is connecting."""
    status = getattr(client, "status", "running")
    return None if status in ("running", "connecting", "newly-created") else status


def check_workers(runner, root: Path, engine: str = "auto") -> None:
    """Make sure the workers see the work directory (a local temporary folder is
    invisible to a remote cluster: InvalidParameters naming it), and compute as this
    process would: the same mrpca code (:func:`.storage.code_version`) and, for
    ``engine``, the same kernels (numba's and numpy's agree only to rounding), else
    ClusterUnavailable naming the workers that differ. The tiled result is the untiled
    one only where every worker runs what this process runs."""
    if not isinstance(runner, DaskRunner):
        return
    status = client_status(runner.client)
    if status is not None:
        # found by a user test: a client closed by a lost scheduler failed the check
        # with an AttributeError, read as "the workers run other mrpca code"
        raise ClusterUnavailable(f"the Dask client is {status}, not connected to its "
                                 f"scheduler: connect again (its scheduler was lost?)",
                                 transient=True)
    if getattr(runner.client, "status", "running") == "connecting":
        # found by review: a client trying to get a lost scheduler back let the check
        # through, whose client.run then failed with "ConnectionPool is closed" once it
        # gave up, an internal error to the job server rather than a loss to wait out
        raise ClusterUnavailable("the Dask client is connecting to its scheduler again (it "
                                 "lost the connection)", transient=True)
    from mrpca.core.rpca import numba_version

    from . import storage
    probe = root / f".probe-{uuid.uuid4().hex[:8]}"
    token = uuid.uuid4().hex
    probe.write_text(token)
    try:
        info = runner.client.scheduler_info()
        addrs = list(info.get("workers", {}))
        try:
            seen = runner.client.run(_probe, str(probe), workers=addrs or None)
        except (AttributeError, ImportError, TypeError, pickle.UnpicklingError) as exc:
            # a worker of an older mrpca has no _probe to unpickle (or another one)
            raise ClusterUnavailable(
                f"the Dask workers could not run this mrpca's check of them "
                f"({type(exc).__name__}: {exc}): they run other mrpca code than this "
                f"process; install this mrpca on every worker") from None
        except (OSError, RuntimeError) as exc:  # CommClosedError, "ConnectionPool is closed"
            raise ClusterUnavailable(f"the connection to the Dask scheduler was lost while "
                                     f"the workers were checked ({type(exc).__name__}: "
                                     f"{exc})", transient=True) from None
    finally:
        probe.unlink(missing_ok=True)
    blind = [a for a, v in seen.items() if v[0] != token]
    if blind:
        raise InvalidParameters(
            f"the work directory {root.parent} is not visible to Dask worker(s) "
            f"{', '.join(blind)}: give a work directory (work_dir, --work-dir) every worker "
            f"can reach")

    def differing(field: int, mine) -> dict:
        """The workers whose answer ``field`` of :func:`_probe` is not ``mine``: theirs."""
        return {a: v[field] for a, v in seen.items() if v[field] != mine}

    libs = storage.library_versions()
    other_libs = differing(3, libs)
    if other_libs:
        theirs = sorted({", ".join(f"{k} {x}" for k, x in v.items()) for v in other_libs.values()})
        raise ClusterUnavailable(
            f"Dask worker(s) {', '.join(other_libs)} run {'; '.join(theirs)}, and this process "
            f"{', '.join(f'{k} {x}' for k, x in libs.items())}: their tiles would not "
            f"give this process's result bit for bit; install the same versions on every "
            f"worker")
    mine = storage.code_version()
    other = differing(1, mine)
    if other:
        raise ClusterUnavailable(
            f"Dask worker(s) {', '.join(other)} run other mrpca code than this process "
            f"(code version {', '.join(sorted(set(other.values())))}; here {mine}), and "
            f"their tiles would not give this version's result: install this mrpca on "
            f"every worker")

    def compiled(version: str) -> bool:  # 'numba' where it is not installed: refused there
        return bool(version) and engine in ("auto", "numba")
    numba = numba_version()
    here = compiled(numba)
    odd = [a for a, v in seen.items() if compiled(v[2]) != here]
    if odd:
        raise ClusterUnavailable(
            f"Dask worker(s) {', '.join(odd)} {'lack' if here else 'have'} numba, which "
            f"this process {'has' if here else 'lacks'}: engine {engine!r} would run other "
            f"kernels there, which agree with these only to rounding: install numba on "
            f"every worker or on none, or pass engine='numpy'")
    other_numba = differing(2, numba) if here else {}
    if other_numba:
        raise ClusterUnavailable(
            f"Dask worker(s) {', '.join(other_numba)} run numba "
            f"{', '.join(sorted(set(other_numba.values())))}, and this process numba "
            f"{numba}: engine {engine!r} runs its compiled kernels, which another numba "
            f"need not compile to the same bits; install numba {numba} on every worker, "
            f"or pass engine='numpy'")
