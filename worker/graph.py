"""The stencil graph of a tiled run, driven stage by stage with Dask futures.

Stage k of tile T depends on stage k-1 of T and of the tiles near it. The driver
submits every tile's stage k, gathers the small summaries as they finish (calling
``progress`` in the caller's thread), reruns at once a tile whose own balls did not
fit its halo (check (b) of :mod:`.halo`), and, when the stage is complete, compares
each tile's halo with what its neighbours' points need (check (a)); a tile short of
halo is rerun with ``GROWTH`` times the need. Other tiles' stage-k results stay valid:
they depend on stage k-1 only. Only when every tile passes is the stage recorded as
done and the next one submitted.

Resume: finished attempts are found again in the work directory (:mod:`.storage`), so
a rerun of the same job skips every tile-stage that completed and reports it with
``reused=True``. ``cancel`` (a :class:`threading.Event`) is polled while waiting; when
set, the in-flight futures are cancelled and the driver waits (up to ``STOP_WAIT_S``) for
the tasks already executing on the workers to end before it raises
:class:`~.errors.Cancelled`, so that the caller may remove the work directory. A failed
run stops its tasks the same way. Every future is released as soon as its summary is
read: after a run the scheduler holds none of its tasks.

Without a Dask client the same graph runs in the caller's process, one task at a time
(:class:`InlineRunner`): a cloud of one tile needs no cluster.
"""

from __future__ import annotations

import logging
import threading
import time
import uuid
import warnings
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from mrpca.core import IterationStats, MRPCAWarning
from mrpca.core.density import LEVELS, level_k
from mrpca.core.mrpca import keeps_first_score
from mrpca.core.sides import side_width

from . import halo
from .bounds import Bounds, grow, intersecting
from .errors import ClusterUnavailable, WorkerLost, check_cancel
from .stages import PrepareSpec, StageSpec, prepare_tile, run_stage
from .storage import RunDir, computes_as, halo_key, read_json, save_array, write_json

__all__ = ["InlineRunner", "DaskRunner", "Outcome", "drive", "stage_name"]

#: the first stage's halo points per owned point past which the run warns that its tiles
#: are too small: a synthetic aerial cloud of 5,000 points in 1, 17, 50 and 167 tiles ran
#: 4.5, 5.1, 10.1 and 34.3 s on 2 workers, its halos 0, 5.8, 14 and 47 times its points
#: over the stages (``python -m benchmarks.scale --n 5e3 --workers 2 --tile-points 5000
#: --tile-points 300 --tile-points 100 --tile-points 30``)
HALO_WARN = 10.0
#: progress(done, total, info): info has ``tile``, ``stage``, ``reused``, ``rerun``,
#: ``iterations`` (the run's outer iteration count, resolved: the job's may be 'auto'),
#: ``spreading`` (the stage is one of the spreading moves after the last iteration,
#: stages ``iterations`` + 1 ...), ``spread_iterations`` (how many there are),
#: ``bilateral`` (the stage is one of the bilateral passes after them) and
#: ``bilateral_passes`` (how many there are)
ProgressFn = Callable[[int, int, dict], None]


def stage_name(info: dict) -> str:
    """What a progress report's stage is, for people: 'iteration 3 of 6', 'spreading
    2 of 5' (the moves after the last iteration) or 'bilateral pass 1 of 1' (after
    them)."""
    if info.get("bilateral"):
        done = (int(info["stage"]) - int(info["iterations"])
                - int(info.get("spread_iterations") or 0))
        return f"bilateral pass {done} of {info.get('bilateral_passes')}"
    if info.get("spreading"):
        return (f"spreading {int(info['stage']) - int(info['iterations'])} of "
                f"{info.get('spread_iterations')}")
    return f"iteration {info.get('stage')} of {info.get('iterations')}"

_POLL = 0.1  # seconds between checks of the cancel event while waiting
#: seconds a stopped run waits for its tasks that are still executing on the workers
STOP_WAIT_S = 30.0

log = logging.getLogger("mrpca.worker")


class _InlineFuture:
    def __init__(self, fn, spec):
        self.fn, self.spec = fn, spec
        self.done = False
        self.value = None

    def run(self) -> None:
        self.value = self.fn(self.spec)
        self.done = True

    def result(self):
        return self.value


class InlineRunner:
    """Runs tasks in the calling process, one per wait, in submission order."""

    def submit(self, fn, spec, key: str):
        return _InlineFuture(fn, spec)

    def wait_any(self, futures, timeout: float):
        for f in futures:
            if not f.done:
                f.run()
                return [f]
        return [f for f in futures if f.done]

    def release(self, futures) -> None:
        pass

    def stop(self, futures, prefix: str) -> None:
        pass

    @staticmethod
    def lost(exc: BaseException) -> bool:
        return False

    @staticmethod
    def cancelled(exc: BaseException) -> str:
        return ""

    @staticmethod
    def disconnected(exc: BaseException) -> bool:
        return False


def _busy_keys(prefix: str, dask_worker=None) -> list[str]:
    """(On a worker) the keys starting with ``prefix`` the worker still holds in any
    state: a task cancelled while executing stays until its function returns."""
    return [k for k in list(dask_worker.state.tasks)
            if isinstance(k, str) and k.startswith(prefix)]


class DaskRunner:
    """Submits tasks to a ``distributed.Client``, and waits on that client only (never
    on the process's default client)."""

    def __init__(self, client):
        self.client = client
        self._changed = threading.Condition()

    def submit(self, fn, spec, key: str):
        f = self.client.submit(fn, spec, key=key, pure=False)
        f.add_done_callback(self._wake)
        return f

    def _wake(self, _future) -> None:
        with self._changed:
            self._changed.notify_all()

    def wait_any(self, futures, timeout: float):
        """The finished (done, erred or cancelled) ones of ``futures``, waiting up to
        ``timeout`` seconds for one when none is."""
        with self._changed:
            done = [f for f in futures if f.done()]
            if not done:
                self._changed.wait(timeout)
                done = [f for f in futures if f.done()]
        return done

    def release(self, futures) -> None:
        """Let the scheduler forget these futures' tasks now (not when they are
        garbage-collected)."""
        for f in futures:
            f.release()

    def _busy(self, prefix: str) -> list[str]:
        try:
            seen = self.client.run(_busy_keys, prefix, on_error="return")
        except Exception:  # the client or the cluster is gone: nothing more to wait for
            return []
        return [k for v in seen.values() if isinstance(v, list) for k in v]

    def stop(self, futures, prefix: str, wait_s: float | None = None) -> None:
        """Cancel ``futures`` and wait (up to ``wait_s``, default STOP_WAIT_S) until no
        worker holds a task whose key starts with ``prefix``: a task that was already
        executing runs to its end (a thread cannot be stopped) and writes its files."""
        futures = list(futures)
        if futures:
            try:
                self.client.cancel(futures)
            except OSError as exc:  # the connection gone too: the error that stops the run
                log.info("stopping: the tasks could not be cancelled (%s)", exc)  # says why
            finally:
                self.release(futures)
        wait_s = STOP_WAIT_S if wait_s is None else wait_s
        busy = self._busy(prefix)
        if not busy:
            return
        t0 = time.monotonic()
        log.info("stopping: waiting up to %.0f s for %d task(s) still executing on the "
                 "workers", wait_s, len(busy))
        while busy and time.monotonic() - t0 < wait_s:
            time.sleep(_POLL)
            busy = self._busy(prefix)
        if busy:
            log.warning("stopping: %d task(s) still executing after %.0f s (%s); they "
                        "end on their own and do not recreate a removed work directory",
                        len(busy), wait_s, ", ".join(sorted(busy)[:3]))
        else:
            log.info("stopping: the workers' tasks ended after %.1f s",
                     time.monotonic() - t0)

    @staticmethod
    def lost(exc: BaseException) -> bool:
        """Whether ``exc`` says the scheduler gave up on a task whose workers died."""
        from distributed import KilledWorker

        return isinstance(exc, KilledWorker)

    @staticmethod
    def disconnected(exc: BaseException) -> bool:
        """Whether ``exc`` is the client's connection closing under a call (a finished
        task's result gathered as the scheduler went away: found by CI, a job failed as
        an internal error instead of waiting the loss out)."""
        from distributed.comm.core import CommClosedError

        return isinstance(exc, CommClosedError)

    @staticmethod
    def cancelled(exc: BaseException) -> str:
        """Why a task was cancelled, when ``exc`` says it was ('' otherwise): the
        connection to the scheduler lost, the cluster closed under the run."""
        from concurrent.futures import CancelledError

        if not isinstance(exc, CancelledError):  # distributed's FutureCancelledError too
            return ""
        reason = getattr(exc, "reason", "unknown")  # older distributed: no reason
        if reason == "scheduler-connection-lost":
            return "the connection to the Dask scheduler was lost during the run"
        return f"the Dask cluster cancelled the run's tasks ({reason})"


#: what a failed run's message ends with, where its work directory outlives it (the
#: service, which removes a failed job's, takes it off) and where it does not
KEPT = ("; the finished tile-stages are kept in the work directory: run the same job again "
        "to resume")
NOT_KEPT = ("; nothing is kept (no work directory: give one, work_dir or --work-dir, to keep "
            "the finished tile-stages for a rerun)")


@dataclass
class Outcome:
    """What a driven run produced: the final stage's chosen summary of every tile and
    the run's figures."""

    finals: dict[int, dict]
    stats: list[IterationStats]
    halo_overhead: list[float]       # per stage: halo points / owned points
    reruns: int = 0                  # tile-stages rerun with a wider halo
    reused: int = 0                  # tile-stages found finished in the work directory
    halo_widths: list[float] = field(default_factory=list)  # per stage: widest face
    task_seconds: float = 0.0        # time spent in the stage tasks (reruns included)


@dataclass
class _Driver:
    run: RunDir
    n_tiles: int
    n_points: int
    params: object
    lam: float
    eps: float
    runner: object
    progress: ProgressFn | None
    cancel: object | None
    halo_init: float | None
    cloud: tuple[float, ...]
    axes: tuple[int, ...]
    computes_as: str = ""  # storage.computes_as(params.engine), which every task checks
    kept: bool = True      # whether the work directory outlives a failed run
    nonce: str = field(default_factory=lambda: uuid.uuid4().hex[:8])
    done_count: int = 0
    reruns: int = 0
    reused: int = 0
    task_seconds: float = 0.0
    inflight: dict = field(default_factory=dict)  # future -> tile

    @property
    def stages(self) -> int:
        """The outer iterations, then one stage per spreading move and one per
        bilateral pass."""
        return (self.params.iterations + self.params.spread_iterations
                + self.params.bilateral_passes)

    @property
    def total(self) -> int:
        return self.n_tiles * self.stages

    # -- submitting, waiting and reporting -------------------------------------------------
    @property
    def prefix(self) -> str:
        """The start of every task key of this run."""
        return f"mrpca-{self.nonce}-"

    def _submit(self, fn, spec, name: str, meta: int) -> None:
        self.inflight[self.runner.submit(fn, spec, self.prefix + name)] = meta

    def _halt(self) -> None:
        """Cancel and release every in-flight task; return once the workers ended those
        already executing (bounded: :data:`STOP_WAIT_S`)."""
        futures = list(self.inflight)
        self.inflight.clear()
        self.runner.stop(futures, self.prefix)

    def _check_cancel(self) -> None:  # drive() halts the tasks
        check_cancel(self.cancel, f"after {self.done_count} of {self.total} tile-stages; "
                                  f"rerun with the same work directory to resume")

    def _collect(self, f) -> tuple[int, dict]:
        """(meta, summary) of a finished future, which is released at once."""
        meta = self.inflight.pop(f)
        try:
            return meta, f.result()
        except BaseException as exc:
            if self.runner.lost(exc):
                raise WorkerLost(
                    f"the task of tile {meta} killed its worker on every try (out of "
                    f"memory? try a smaller tile_points){self._kept()}") from None
            gone = self.runner.cancelled(exc)
            if gone:  # not by this run, which collects none it cancels (found by a user test)
                raise ClusterUnavailable(f"{gone}{self._kept()}", transient=True) from None
            if self.runner.disconnected(exc):
                raise ClusterUnavailable(f"the connection to the Dask scheduler was lost "
                                         f"during the run{self._kept()}",
                                         transient=True) from None
            if isinstance(exc, ClusterUnavailable):  # a task's check of its worker
                raise ClusterUnavailable(f"{exc}{self._kept()}",
                                         transient=exc.transient) from None
            raise
        finally:
            self.runner.release([f])

    def _kept(self) -> str:
        """What a failed run leaves for the next, said after its reason."""
        return KEPT if self.kept else NOT_KEPT

    def _wait(self) -> list[tuple[int, dict]]:
        """Wait for at least one in-flight task; return (meta, summary) of the finished."""
        while True:
            self._check_cancel()
            done = self.runner.wait_any(list(self.inflight), _POLL)
            if done:
                return [self._collect(f) for f in done]

    def _report(self, tile: int, stage: int, reused: bool, first: bool, rerun: bool) -> None:
        if first:
            self.done_count += 1
        if reused:
            self.reused += 1
        if self.progress is not None:
            spread_end = self.params.iterations + self.params.spread_iterations
            self.progress(self.done_count, self.total,
                          {"tile": tile, "stage": stage, "reused": reused, "rerun": rerun,
                           "iterations": int(self.params.iterations),
                           "spreading": self.params.iterations < stage <= spread_end,
                           "spread_iterations": int(self.params.spread_iterations),
                           "bilateral": stage > spread_end,
                           "bilateral_passes": int(self.params.bilateral_passes)})

    # -- preparation --------------------------------------------------------------------
    def prepare(self) -> dict[int, dict]:
        found: dict[int, dict] = {}
        self.run.stage_dir(0).mkdir(parents=True, exist_ok=True)
        for t in range(self.n_tiles):
            summary_path, rim_path = self.run.prepared(t)
            s = read_json(summary_path)
            if s is not None and rim_path.exists():
                found[t] = s
            else:
                # the halo is sized by the balls the neighbourhoods are chosen from
                # (the widest K level's, where the K is per point: mrpca.core.density)
                k = self.params.k if not self.params.density_ref else \
                    level_k(self.params.k, LEVELS[1])
                k = side_width(k, self.params.side_gate)
                spec = PrepareSpec(root=str(self.run.root), tile=t, k=k,
                                   eps=self.eps, cloud=self.cloud, axes=self.axes,
                                   computes_as=self.computes_as,
                                   engine=self.params.engine)
                self._submit(prepare_tile, spec, f"prep-t{t}", t)
        while self.inflight:
            for t, s in self._wait():
                found[t] = s
        return found

    def initial_halo(self, prep: dict[int, dict]) -> dict[int, np.ndarray]:
        """First-stage halo of each tile, face by face: INITIAL_FACTOR times the largest
        border kNN radius on either side of the face (the tile's own points near it, and
        the facing border of the tiles beyond it)."""
        if self.halo_init is not None:
            return {t: np.full(6, float(self.halo_init)) for t in prep}
        boxes = np.array([prep[t]["box"] for t in range(self.n_tiles)])
        r_near = np.array([prep[t]["r_near"] for t in range(self.n_tiles)])  # (T, 6)
        h = {}
        for t in range(self.n_tiles):
            reach = grow(Bounds.from_list(boxes[t]), halo.INITIAL_FACTOR * r_near[t].max())
            near = intersecting(boxes, reach)
            near[t] = False
            r = r_near[t].copy()
            for a in range(3):
                beyond_lo = near & (boxes[:, 3 + a] <= boxes[t, a])
                beyond_hi = near & (boxes[:, a] >= boxes[t, 3 + a])
                if beyond_lo.any():
                    r[a] = max(r[a], r_near[beyond_lo, 3 + a].max())
                if beyond_hi.any():
                    r[3 + a] = max(r[3 + a], r_near[beyond_hi, a].max())
            h[t] = halo.INITIAL_FACTOR * r
        return h

    # -- one stage -----------------------------------------------------------------------
    def _sources(self, t: int, h: np.ndarray, prev: dict[int, dict], boxes: np.ndarray,
                 full: Callable[[int], str]) -> tuple[str, ...]:
        """The neighbours' files tile ``t`` draws its halo from: the border strip where
        it holds every point the halo needs, the whole output otherwise."""
        g = grow(Bounds.from_list(boxes[t]), h)
        near = intersecting(boxes, g)
        near[t] = False
        out = []
        for u in np.flatnonzero(near):
            u = int(u)
            w = prev[u]["rim_w"]
            ilo, ihi = boxes[u, :3] + w, boxes[u, 3:] - w
            inner_meets = (ilo < ihi).all() and (g.lo_array < ihi).all() and \
                (ilo < g.hi_array).all()
            out.append(full(u) if inner_meets else prev[u]["rim"])
        return tuple(out)

    def _rim_widths(self, boxes: np.ndarray, h: dict[int, np.ndarray]) -> np.ndarray:
        """Per tile, the width of border strip its neighbours will likely need next:
        twice the widest face of any tile whose halo reaches it (halos are followed
        from stage to stage within NEXT_MAX, and a neighbour falls back to the whole
        output when the strip is not enough)."""
        widest = np.array([float(np.max(h[t])) for t in range(self.n_tiles)])
        grown = np.hstack([boxes[:, :3] - widest[:, None], boxes[:, 3:] + widest[:, None]])
        return np.array([2.0 * widest[intersecting(grown, Bounds.from_list(b))].max()
                         for b in boxes])

    def _needs(self, chosen: dict[int, dict]) -> dict[int, np.ndarray]:
        """The halo each tile needs, face by face: its own balls (b) and its
        neighbours' points (a)."""
        need = {t: np.asarray(s["need_own"]) for t, s in chosen.items()}
        for s in chosen.values():
            for j, v in s["need_of"].items():
                need[int(j)] = np.maximum(need[int(j)], v)
        return need

    def stage(self, k: int, prev: dict[int, dict], h: dict[int, np.ndarray]):
        """Run stage ``k`` to completion; return (chosen summaries, needs, seconds)."""
        t0 = time.perf_counter()
        key = "box" if k == 1 else "box_next"
        boxes = np.array([prev[t][key] for t in range(self.n_tiles)], dtype=np.float64)
        boxes_path = self.run.stage_dir(k) / "boxes.npy"
        save_array(boxes_path, boxes)
        rim_w = self._rim_widths(boxes, h)
        if k == 1:
            def full(u):
                return self.run.rel(self.run.tile(u))
        else:
            def full(u):
                return prev[u]["out"]

        found = self.run.summaries(k)
        attempts = {t: found.get(t, []) for t in range(self.n_tiles)}
        busy: set[int] = set()

        def submit(t: int, hh: np.ndarray) -> None:
            hh = tuple(float(v) for v in hh)
            spec = StageSpec(root=str(self.run.root), tile=t, stage=k, h=hh,
                             box=tuple(boxes[t].tolist()),
                             own=None if k == 1 else prev[t]["out"],
                             sources=self._sources(t, np.asarray(hh), prev, boxes, full),
                             boxes=self.run.rel(boxes_path), rim_w=rim_w[t], lam=self.lam,
                             params=self.params, eps=self.eps,
                             keep_score=keeps_first_score(self.params),
                             n_points=self.n_points, computes_as=self.computes_as)
            self._submit(run_stage, spec, f"s{k}-t{t}-{halo_key(hh)}", t)
            busy.add(t)

        def widened(h_used, need) -> np.ndarray:
            h_used = np.asarray(h_used)
            return np.where(need > h_used, halo.GROWTH * need, h_used)

        def latest(t: int) -> dict:
            # reruns only widen faces, so the widest attempt is the latest one
            return max(attempts[t], key=lambda a: sum(a["h"]))

        for t in range(self.n_tiles):
            if attempts[t]:
                self._report(t, k, reused=True, first=True, rerun=False)
            else:
                submit(t, h[t])
        while True:
            while self.inflight:
                for t, s in self._wait():
                    busy.discard(t)
                    self.task_seconds += s["seconds"]
                    first = not attempts[t]
                    attempts[t].append(s)
                    self._report(t, k, reused=False, first=first, rerun=not first)
                    best = latest(t)
                    own = np.asarray(best["need_own"])
                    if (own > best["h"]).any() and t not in busy:
                        self.reruns += 1
                        submit(t, widened(best["h"], own))
            chosen = {t: latest(t) for t in attempts}
            need = self._needs(chosen)
            failing = [t for t in chosen if (need[t] > chosen[t]["h"]).any()]
            if not failing:
                break
            for t in failing:
                self.reruns += 1
                submit(t, widened(chosen[t]["h"], need[t]))
        return chosen, need, time.perf_counter() - t0

    def stats_of(self, k: int, chosen: dict[int, dict], seconds: float) -> dict:
        n = self.n_points
        ss = list(chosen.values())
        return {
            "iteration": k,
            "mean_displacement": sum(s["disp_sum"] for s in ss) / n,
            "max_displacement": max(s["disp_max"] for s in ss),
            "rpca_iters_mean": sum(s["iters_sum"] for s in ss) / n,
            "rpca_iters_max": max(s["iters_max"] for s in ss),
            "outlier_fraction": sum(s["score_sum"] for s in ss) / n,
            "seconds": seconds,
        }

    # -- the whole run -------------------------------------------------------------------
    def resume_point(self) -> tuple[int, dict | None]:
        """The last stage recorded done whose outputs are all still on disk.

        With no stage recorded done, the run stopped during the first: its finished
        tile-stages are kept (``stage`` reuses every complete attempt it finds), as a
        later stage's are after its predecessor's record."""
        for k in range(self.stages, 0, -1):
            rec = read_json(self.run.done(k))
            if rec is None:
                continue
            chosen = rec["chosen"]
            if all((self.run.root / s[f]).exists() for s in chosen.values()
                   for f in ("out", "rim")):
                return k, rec
            break
        else:
            return 0, None
        for k in range(1, self.stages + 1):  # inconsistent: start afresh
            self.run.drop_stage(k)
            self.run.done(k).unlink(missing_ok=True)
        return 0, None

    def drive(self) -> Outcome:
        try:
            return self._drive()
        except BaseException:
            # cancelled, failed or interrupted: no task of the run is left executing (up
            # to STOP_WAIT_S) when the error reaches the caller
            self._halt()
            raise

    def _drive(self) -> Outcome:
        k0, rec = self.resume_point()
        stats: list[IterationStats] = []
        overhead: list[float] = []
        widths: list[float] = []
        for k in range(1, k0 + 1):
            r = rec if k == k0 else read_json(self.run.done(k))
            for t in range(self.n_tiles):
                self._report(t, k, reused=True, first=True, rerun=False)
            if r is None:  # an earlier stage's record was removed: its figures are lost
                continue
            if k <= self.params.iterations:  # the moves after are no outer iterations
                stats.append(IterationStats(**r["stats"]))
            overhead.append(r["halo_overhead"])
            widths.append(r["halo_width"])
        if k0 == 0:
            prev = self.prepare()
            h = self.initial_halo(prev)
        else:
            prev = {int(t): s for t, s in rec["chosen"].items()}
            h = {int(t): np.asarray(v) for t, v in rec["h_next"].items()}
        for k in range(k0 + 1, self.stages + 1):
            chosen, need, seconds = self.stage(k, prev, h)
            st = self.stats_of(k, chosen, seconds)
            over = sum(s["n_halo"] for s in chosen.values()) / self.n_points
            width = max(max(s["h"]) for s in chosen.values())
            # the next stage's positions differ little: its halo follows what this one
            # needed, counting the balls that poked past the cloud's edge (it moves too)
            h = {t: halo.next_halo(chosen[t]["h"], np.maximum(need[t], chosen[t]["need_fit"]))
                 for t in chosen}
            write_json(self.run.done(k), {
                "chosen": {str(t): s for t, s in chosen.items()}, "stats": st,
                "h_next": {str(t): v.tolist() for t, v in h.items()}, "halo_overhead": over,
                "halo_width": width})
            self.run.drop_attempts(k, {s["out"] for s in chosen.values()})
            self.run.drop_stage(k - 1)
            if k == 1 and over > HALO_WARN:
                warnings.warn(
                    f"the tiles' halos hold {over:.1f} times the points the tiles own "
                    f"({self.n_tiles} tiles of about {self.n_points // self.n_tiles} points):"
                    f" each point is gathered and queried that many times more in every "
                    f"stage, and the run is slower than with fewer, larger tiles "
                    f"(tile_points, --tile-points)", MRPCAWarning, stacklevel=4)
            if k <= self.params.iterations:
                stats.append(IterationStats(**st))
            overhead.append(over)
            widths.append(width)
            prev = chosen
        return Outcome(finals=prev, stats=stats, halo_overhead=overhead, reruns=self.reruns,
                       reused=self.reused, halo_widths=widths,
                       task_seconds=self.task_seconds)


def drive(run: RunDir, *, n_tiles: int, n_points: int, params, lam: float, eps: float,
          cloud: tuple[float, ...], runner, progress: ProgressFn | None = None, cancel=None,
          halo_init: float | None = None, axes: tuple[int, ...] = (0, 1, 2),
          kept: bool = True) -> Outcome:
    """Run (or resume) every stage of the tiled job whose tiles are in ``run``.

    Parameters
    ----------
    run : RunDir
        the job's work directory, tiles already written.
    n_tiles, n_points : int
    params : mrpca.core.Params
    lam, eps : float
        the whole cloud's absolute lambda; the absolute tie margin of the checks.
    cloud : 6 floats
        the whole cloud's box in the local frame.
    axes : the axes the tile plan split (sizes the first halo).
    runner : InlineRunner or DaskRunner
    progress : callable(done, total, info), optional
    cancel : threading.Event, optional
    halo_init : float, optional
        the first stage's halo width (default: measured from the tiles).
    kept : bool
        whether ``run`` outlives a failure (a work directory given), for the messages.
    """
    return _Driver(run=run, n_tiles=n_tiles, n_points=n_points, params=params, lam=lam,
                   eps=eps, runner=runner, progress=progress, cancel=cancel,
                   halo_init=halo_init, cloud=tuple(cloud), axes=tuple(axes),
                   computes_as=computes_as(params.engine), kept=kept).drive()
