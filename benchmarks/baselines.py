"""Classical point-cloud denoisers to compare MRPCA with, each with its sweep grid.

Every baseline is a function ``(points, **setting) -> Output``. An :class:`Output` carries
the new points, the method's own normals where it gives them, and ``index``: the input
row each output row came from (``None`` when the method makes new points, as WLOP does).
CGAL can drop points (MST orientation does) and does not promise to keep the order, so the
CGAL wrappers carry each point's input row through CGAL as a property and read it back;
nothing here assumes that order survives.

The sweep grids are data, in :data:`BASELINES` (a figure in a table is the best setting of
its grid by RMSE); ``docs/benchmarks/README.md`` lists them. Bilateral smoothing starts
from PCA normals (same k) oriented by CGAL's MST propagation, as CGAL's own example does.
WLOP outputs 20% of the input's points: its RMSE at 20% and at 100% agree within 1% and
100% costs about 16 times as long, but its Chamfer distance then includes the sparser
sampling. Its radius is a fraction of the input's bounding-box diagonal so that one grid
serves every shape.
"""

from __future__ import annotations

import hashlib
import importlib.metadata
import inspect
import tempfile
import time
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from functools import cached_property
from itertools import product
from pathlib import Path
from typing import Any

import numpy as np
from scipy.spatial import cKDTree

__all__ = [
    "Output",
    "Baseline",
    "BASELINES",
    "available_baselines",
    "pca_normals",
    "pca_projection",
    "cgal_jet",
    "cgal_bilateral",
    "cgal_wlop",
    "o3d_mls",
    "o3d_laplacian",
    "o3d_taubin",
]

_CHUNK = 1_500_000  # neighbour entries per batch (bounded memory for big clouds)


@dataclass
class Output:
    """What a baseline returns.

    points : (M, 3) float64
    normals : (M, 3) float64 or None -- the method's own unit normals, if it has them
    index : (M,) intp or None -- input row of each output row; None for new points
    """

    points: np.ndarray
    normals: np.ndarray | None = None
    index: np.ndarray | None = None


# -- local PCA (numpy) --------------------------------------------------------------------
def _local_planes(points: np.ndarray, k: int) -> Iterator[tuple[slice, np.ndarray, np.ndarray]]:
    """Per chunk of points: (rows, neighbourhood centroids, unit normals) of kNN PCA."""
    tree = cKDTree(points)
    step = max(1, _CHUNK // k)
    for s in range(0, len(points), step):
        rows = slice(s, min(s + step, len(points)))
        _, idx = tree.query(points[rows], k=k, workers=-1)
        nb = points[idx.reshape(-1, k)]
        centroid = nb.mean(axis=1)
        d = nb - centroid[:, None, :]
        cov = np.einsum("nki,nkj->nij", d, d)
        _, vec = np.linalg.eigh(cov)          # ascending eigenvalues
        yield rows, centroid, vec[:, :, 0]


def pca_normals(points: np.ndarray, k: int = 30) -> np.ndarray:
    """Unoriented unit normals of each point's k-nearest-neighbour PCA plane."""
    points = np.asarray(points, np.float64)
    out = np.empty_like(points)
    for rows, _, n in _local_planes(points, k):
        out[rows] = n
    return out


def pca_projection_steps(points: np.ndarray, k: int = 30) -> Iterator[Output]:
    """Iterated PCA projection, one output per iteration: move every point onto its kNN
    PCA plane (the plane through the neighbourhood centroid), repeat.

    All points move at once (Jacobi): each iteration fits the planes on the previous
    iteration's positions.
    """
    p = np.array(points, np.float64)
    while True:
        new, normals = np.empty_like(p), np.empty_like(p)
        for rows, c, n in _local_planes(p, k):
            off = ((p[rows] - c) * n).sum(axis=1)
            new[rows] = p[rows] - off[:, None] * n
            normals[rows] = n
        p = new
        yield Output(p, normals, np.arange(len(p)))


def _nth(steps: Iterator[Output], n: int) -> Output:
    """The ``n``-th output (1-based) of a per-iteration generator."""
    if n < 1:
        raise ValueError(f"iterations must be >= 1, got {n}")
    for i, out in enumerate(steps, 1):
        if i == n:
            steps.close()
            return out
    raise RuntimeError("the iteration generator stopped early")


def pca_projection(points: np.ndarray, k: int = 30, iterations: int = 3) -> Output:
    """Iterated PCA projection (see :func:`pca_projection_steps`)."""
    return _nth(pca_projection_steps(points, k), iterations)


# -- CGAL (optional: the `cgal` package) --------------------------------------------------
def _ply_write(path: Path, points: np.ndarray, normals: np.ndarray | None = None) -> None:
    """Binary PLY with x y z [nx ny nz] and each row's number as int property ``pid``."""
    fields = [("x", "<f8"), ("y", "<f8"), ("z", "<f8")]
    if normals is not None:
        fields += [("nx", "<f8"), ("ny", "<f8"), ("nz", "<f8")]
    fields.append(("pid", "<i4"))
    rec = np.empty(len(points), dtype=fields)
    for i, c in enumerate("xyz"):
        rec[c] = points[:, i]
        if normals is not None:
            rec["n" + c] = normals[:, i]
    rec["pid"] = np.arange(len(points))
    types = {"<f8": "double", "<i4": "int"}
    header = ["ply", "format binary_little_endian 1.0", f"element vertex {len(points)}"]
    header += [f"property {types[t]} {name}" for name, t in fields] + ["end_header", ""]
    with open(path, "wb") as f:
        f.write("\n".join(header).encode())
        f.write(rec.tobytes())


_PLY_TYPES = {"double": "<f8", "float": "<f4", "int": "<i4", "uint": "<u4", "uchar": "u1",
              "char": "i1", "short": "<i2", "ushort": "<u2", "float64": "<f8",
              "float32": "<f4", "int32": "<i4", "uint8": "u1"}


def _ply_read(path: Path) -> np.ndarray:
    """The vertex records of a binary little-endian PLY with one element (as CGAL writes)."""
    data = path.read_bytes()
    end = data.index(b"end_header\n") + len(b"end_header\n")
    lines = data[:end].decode("ascii").splitlines()
    if "format binary_little_endian 1.0" not in lines:
        raise RuntimeError(f"unexpected PLY format from CGAL: {lines[:3]}")
    fields, n = [], None
    for line in lines:
        parts = line.split()
        if parts[:2] == ["element", "vertex"]:
            n = int(parts[2])
        elif parts[:1] == ["property"]:
            fields.append((parts[2], _PLY_TYPES[parts[1]]))
    return np.frombuffer(data, dtype=np.dtype(fields), count=n, offset=end)


def _xyz(rec: np.ndarray, prefix: str = "") -> np.ndarray:
    return np.stack([rec[prefix + c] for c in "xyz"], axis=1).astype(np.float64)


def _cgal():
    try:
        from CGAL import CGAL_Point_set_processing_3 as psp
        from CGAL.CGAL_Point_set_3 import Point_set_3
    except ImportError as exc:
        raise RuntimeError("the `cgal` package (CGAL's Python bindings) is not installed: "
                           "pip install cgal") from exc
    return psp, Point_set_3


@contextmanager
def _cgal_points(points: np.ndarray) -> Iterator[tuple[Any, Any, Callable[[Any], Output]]]:
    """``points`` as a CGAL Point_set_3: yields (CGAL's point-set processing module, the
    point set, read) where ``read(point_set)`` returns positions, normals (if any) and
    each point's input row (if it carries one) as an :class:`Output`."""
    psp, Point_set_3 = _cgal()
    with tempfile.TemporaryDirectory() as tmp:
        src, dst = Path(tmp) / "in.ply", Path(tmp) / "out.ply"
        _ply_write(src, np.asarray(points, np.float64))
        ps = Point_set_3(str(src))
        if ps.size() != len(points):
            raise RuntimeError(f"CGAL read {ps.size()} of {len(points)} points")

        def read(point_set) -> Output:
            point_set.collect_garbage()
            if not point_set.write(str(dst)):
                raise RuntimeError("CGAL could not write its point set")
            rec = _ply_read(dst)
            names = rec.dtype.names
            normals = _xyz(rec, "n") if "nx" in names else None
            index = np.asarray(rec["pid"], np.intp) if "pid" in names else None
            return Output(_xyz(rec), normals, index)

        yield psp, ps, read


def cgal_jet_steps(points: np.ndarray, k: int = 24) -> Iterator[Output]:
    """CGAL jet smoothing (degree-2 jet fit, projection on it), one output per pass."""
    with _cgal_points(points) as (psp, ps, read):
        while True:
            psp.jet_smooth_point_set(ps, k)
            yield read(ps)


def cgal_jet(points: np.ndarray, k: int = 24, iterations: int = 1) -> Output:
    """CGAL jet smoothing applied ``iterations`` times."""
    return _nth(cgal_jet_steps(points, k), iterations)


def cgal_bilateral_steps(points: np.ndarray, k: int = 48,
                         sharpness: float = 30.0) -> Iterator[Output]:
    """CGAL bilateral smoothing from PCA normals (same k) oriented by CGAL's MST
    propagation, one output per iteration."""
    with _cgal_points(points) as (psp, ps, read):
        psp.pca_estimate_normals(ps, k)
        psp.mst_orient_normals(ps, k)        # may drop points: rows travel as `pid`
        ps.collect_garbage()
        while True:
            psp.bilateral_smooth_point_set(ps, k, 0.0, float(sharpness))
            yield read(ps)


def cgal_bilateral(points: np.ndarray, k: int = 48, sharpness: float = 30.0,
                   iterations: int = 3) -> Output:
    """CGAL bilateral smoothing, ``iterations`` times (see :func:`cgal_bilateral_steps`)."""
    return _nth(cgal_bilateral_steps(points, k, sharpness), iterations)


def cgal_wlop(points: np.ndarray, radius: float = 0.045, select: float = 20.0,
              iterations: int = 35) -> Output:
    """CGAL WLOP (weighted locally optimal projection: simplify and regularise).

    ``radius`` is a fraction of the input's bounding-box diagonal; ``select`` the
    percentage of the input's point count it outputs. The output points are new points
    (no input row).
    """
    pts = np.asarray(points, np.float64)
    d_bb = float(np.linalg.norm(pts.max(axis=0) - pts.min(axis=0)))
    with _cgal_points(pts) as (psp, ps, read):
        out = type(ps)()
        psp.wlop_simplify_and_regularize_point_set(ps, out, float(select), radius * d_bb,
                                                   int(iterations), False)
        return read(out)


# -- Open3D (optional: `open3d` >= 0.20, which has point-cloud smoothing) -----------------
def _o3d():
    try:
        import open3d as o3d
    except ImportError as exc:
        raise RuntimeError("open3d is not installed: pip install open3d") from exc
    if not hasattr(o3d.geometry.PointCloud, "smooth_mls"):
        raise RuntimeError(f"open3d {o3d.__version__} has no point-cloud smoothing "
                           "(PointCloud.smooth_mls and friends came with 0.20)")
    return o3d


def _o3d_cloud(points: np.ndarray):
    o3d = _o3d()
    return o3d, o3d.geometry.PointCloud(
        o3d.utility.Vector3dVector(np.asarray(points, np.float64)))


def _o3d_output(pc, n: int) -> Output:
    p = np.asarray(pc.points, dtype=np.float64)
    if len(p) != n:
        raise RuntimeError(f"open3d returned {len(p)} of {n} points")
    # Open3D's smoothers move each point in place: same count, same order
    return Output(p, None, np.arange(n))


def o3d_mls(points: np.ndarray, k: int = 40) -> Output:
    """Open3D MLS-style smoothing: projection on the kNN PCA plane (KNN search)."""
    o3d, pc = _o3d_cloud(points)
    return _o3d_output(pc.smooth_mls(o3d.geometry.KDTreeSearchParamKNN(k)), len(points))


def o3d_laplacian(points: np.ndarray, k: int = 20, iterations: int = 10, lam: float = 0.5,
                  fixed: bool = False) -> Output:
    """Open3D uniform kNN-graph Laplacian smoothing; ``fixed`` keeps the initial kNN graph
    (Open3D's ``use_fixed_neighborhoods``) instead of rebuilding it every iteration."""
    _, pc = _o3d_cloud(points)
    return _o3d_output(pc.smooth_laplacian(iterations=iterations, lambda_=lam, knn=k,
                                           use_fixed_neighborhoods=fixed), len(points))


def o3d_taubin(points: np.ndarray, k: int = 20, iterations: int = 10, lam: float = 0.5,
               mu: float = -0.53, fixed: bool = True) -> Output:
    """Open3D Taubin smoothing (a lambda then a mu Laplacian pass per iteration)."""
    _, pc = _o3d_cloud(points)
    return _o3d_output(pc.smooth_taubin(iterations=iterations, lambda_=lam, mu=mu, knn=k,
                                        use_fixed_neighborhoods=fixed), len(points))


# -- the registry ------------------------------------------------------------------------
def _grid(**axes: tuple) -> tuple[dict[str, Any], ...]:
    """Every combination of the axes' values, as setting dicts."""
    names = list(axes)
    return tuple(dict(zip(names, values, strict=True)) for values in product(*axes.values()))


def _dist_version(name: str) -> str:
    try:
        return importlib.metadata.version(name)
    except importlib.metadata.PackageNotFoundError:
        return "absent"


_HELPERS = (_local_planes, _nth, _cgal_points, _ply_write, _ply_read, _xyz, _o3d_cloud,
            _o3d_output)


@dataclass(frozen=True)
class Baseline:
    """A baseline: its function, its sweep grid and the distribution it needs (if any).

    ``steps``, where given, is a generator ``(points, **setting without iterations)``
    yielding the output after each iteration, so that a sweep over ``iterations`` runs
    each other setting once, to the largest iteration count, instead of once per count.
    """

    name: str
    fn: Callable[..., Output]
    grid: tuple[dict[str, Any], ...]
    needs: str | None = None                 # the distribution it needs, e.g. "cgal"
    probe: Callable[[], Any] | None = field(default=None, compare=False)
    steps: Callable[..., Iterator[Output]] | None = field(default=None, compare=False)

    def unavailable(self) -> str | None:
        """None when the baseline can run here, else why not."""
        if self.probe is None:
            return None
        try:
            self.probe()
        except RuntimeError as exc:
            return str(exc)
        return None

    @cached_property
    def version(self) -> str:
        """Hash of its code (and its library's version): part of every cache key."""
        src = inspect.getsource(self.fn)
        if self.steps is not None:
            src += inspect.getsource(self.steps)
        src += "".join(inspect.getsource(h) for h in _HELPERS if h.__name__ in src)
        lib = f"{self.needs}-{_dist_version(self.needs)}" if self.needs else "numpy"
        return f"{hashlib.sha1(src.encode()).hexdigest()[:10]}/{lib}"

    def sweep(self, points: np.ndarray, settings: Sequence[dict[str, Any]] | None = None
              ) -> Iterator[tuple[dict[str, Any], Output, float]]:
        """Run ``settings`` (default: the grid); yield (setting, output, seconds).

        With ``steps``, settings that differ only in ``iterations`` share one run; the
        seconds of each are the run's time up to that iteration.
        """
        settings = list(self.grid if settings is None else settings)
        if self.steps is None:
            for s in settings:
                t0 = time.perf_counter()
                out = self.fn(points, **s)
                yield s, out, time.perf_counter() - t0
            return
        groups: dict[str, list[dict[str, Any]]] = {}
        for s in settings:
            rest = {k: v for k, v in s.items() if k != "iterations"}
            groups.setdefault(repr(sorted(rest.items())), []).append(s)
        for group in groups.values():
            rest = {k: v for k, v in group[0].items() if k != "iterations"}
            wanted = {s["iterations"]: s for s in group}
            elapsed, t0 = 0.0, time.perf_counter()
            steps = self.steps(points, **rest)
            for i, out in enumerate(steps, 1):
                elapsed += time.perf_counter() - t0
                if i in wanted:
                    yield wanted[i], out, elapsed
                if i >= max(wanted):
                    steps.close()
                    break
                t0 = time.perf_counter()


_LAM_MU = ({"lam": 0.5, "mu": -0.53}, {"lam": 0.9, "mu": -0.95})

BASELINES: dict[str, Baseline] = {b.name: b for b in (
    Baseline("pca_projection", pca_projection,
             _grid(k=(20, 40, 80, 160, 240), iterations=(1, 2, 3, 5)),
             steps=pca_projection_steps),
    Baseline("cgal_jet", cgal_jet, _grid(k=(24, 48, 96, 192), iterations=(1, 2, 3)),
             "cgal", _cgal, cgal_jet_steps),
    Baseline("cgal_bilateral", cgal_bilateral,
             _grid(k=(48, 96, 160), sharpness=(15.0, 30.0), iterations=(2, 5)),
             "cgal", _cgal, cgal_bilateral_steps),
    Baseline("cgal_wlop", cgal_wlop,
             _grid(radius=(0.03, 0.045, 0.06, 0.09, 0.12), select=(20.0,)), "cgal", _cgal),
    Baseline("o3d_mls", o3d_mls, _grid(k=(40, 80, 160, 320, 640)), "open3d", _o3d),
    Baseline("o3d_laplacian", o3d_laplacian,
             _grid(k=(10, 20, 40, 80), iterations=(3, 10, 30, 100), lam=(0.5,), fixed=(True,))
             + _grid(k=(20, 40, 80), iterations=(3, 10, 30), lam=(0.5,), fixed=(False,)),
             "open3d", _o3d),
    Baseline("o3d_taubin", o3d_taubin,
             tuple({**g, **lm} for g in _grid(k=(20, 40, 80, 160, 320),
                                             iterations=(10, 30, 100), fixed=(True,))
                   for lm in _LAM_MU),
             "open3d", _o3d),
)}


def available_baselines() -> dict[str, str | None]:
    """Each baseline's name -> None (runs here) or the reason it cannot."""
    return {name: b.unavailable() for name, b in BASELINES.items()}
