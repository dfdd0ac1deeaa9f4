"""Accuracy figures: distances to a true surface, RMSE, Chamfer distance, normal error.

A true surface is either a triangle mesh (exact point-to-triangle distance) or a point
cloud (nearest-point distance). :class:`TriangleSurface` answers exact unsigned distances
with a k-d tree over triangle centroids and a bound that guarantees the true closest
triangle was among the candidates.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from .interrupts import tree_query

__all__ = [
    "TriangleSurface",
    "point_triangle_distance",
    "rmse",
    "chamfer",
    "chamfer_halves",
    "normal_error_deg",
    "Report",
    "evaluate",
]


def _segment_sq(p, x, y):
    xy = y - x
    t = ((p - x) * xy).sum(-1) / np.maximum((xy * xy).sum(-1), 1e-300)
    q = x + xy * np.clip(t, 0.0, 1.0)[..., None]
    return ((p - q) ** 2).sum(-1)


def point_triangle_distance(p: np.ndarray, a: np.ndarray, b: np.ndarray, c: np.ndarray):
    """Exact distance from points to triangles, elementwise over broadcast shapes (..., 3).

    The closest point is the orthogonal projection when that falls inside the triangle,
    otherwise the closest point of one of its three edges (degenerate triangles have no
    inside and reduce to their edges).
    """
    ab, ac, ap = b - a, c - a, p - a
    n = np.cross(ab, ac)
    nn = (n * n).sum(-1)
    # barycentric coordinates of the projection: v along ab, w along ac
    with np.errstate(divide="ignore", invalid="ignore"):
        v = (np.cross(ap, ac) * n).sum(-1) / nn
        w = (np.cross(ab, ap) * n).sum(-1) / nn
        plane = (ap * n).sum(-1) ** 2 / nn
    inside = (nn > 0) & (v >= 0) & (w >= 0) & (v + w <= 1)
    edge = np.minimum(np.minimum(_segment_sq(p, a, b), _segment_sq(p, a, c)),
                      _segment_sq(p, b, c))
    return np.sqrt(np.where(inside, plane, edge))


@dataclass
class TriangleSurface:
    """A triangle mesh as a ground-truth surface.

    Parameters
    ----------
    vertices : (V, 3) float64
    faces : (F, 3) int
    """

    vertices: np.ndarray
    faces: np.ndarray

    def __post_init__(self):
        self.vertices = np.asarray(self.vertices, dtype=np.float64)
        self.faces = np.asarray(self.faces, dtype=np.intp)
        tri = self.vertices[self.faces]
        self._a, self._b, self._c = tri[:, 0], tri[:, 1], tri[:, 2]
        centroid = tri.mean(axis=1)
        reach = np.sqrt(((tri - centroid[:, None]) ** 2).sum(-1)).max(axis=1)
        # The candidate bound of a k-d tree over centroids is "centroid distance minus the
        # largest reach", useless for small triangles when a few are large: triangles are
        # grouped by reach (each group within a factor 4), one tree per group.
        self._groups = []
        order = np.argsort(reach, kind="stable")
        start = 0
        while start < len(order):
            lo = reach[order[start]]
            stop = int(np.searchsorted(reach[order], max(4.0 * lo, 1e-300), side="right"))
            stop = max(stop, start + 1)
            idx = order[start:stop]
            self._groups.append((idx, float(reach[idx].max()), cKDTree(centroid[idx])))
            start = stop

    @property
    def area(self) -> np.ndarray:
        return 0.5 * np.linalg.norm(np.cross(self._b - self._a, self._c - self._a), axis=1)

    def distance(self, points: np.ndarray, chunk: int = 20000) -> np.ndarray:
        """Exact unsigned distance of each point to the mesh."""
        points = np.asarray(points, dtype=np.float64)
        out = np.empty(len(points))
        for s in range(0, len(points), chunk):
            p = points[s:s + chunk]
            res = np.full(len(p), np.inf)
            for tri_idx, rmax, tree in self._groups:
                nf = len(tri_idx)
                todo = np.arange(len(p))
                k = min(16, nf)
                while len(todo):
                    dc, j = tree.query(p[todo], k=k)
                    dc, j = dc.reshape(len(todo), k), tri_idx[j.reshape(len(todo), k)]
                    d = point_triangle_distance(p[todo][:, None, :], self._a[j], self._b[j],
                                                self._c[j])
                    best = np.minimum(d.min(axis=1), res[todo])
                    # a triangle of this group not among the k has centroid distance
                    # >= dc[:, -1], hence distance >= dc[:, -1] - rmax: the best so far is
                    # final for this group when it is within that bound
                    ok = (k == nf) | (best <= np.maximum(dc[:, -1] - rmax, 0.0))
                    res[todo] = best
                    todo = todo[~ok]
                    k = min(4 * k, nf)
            out[s:s + chunk] = res
        return out

    def sample(self, n: int, rng: np.random.Generator):
        """n points uniformly by area, with the faces' unit normals."""
        area = self.area
        f = rng.choice(len(self.faces), size=n, p=area / area.sum())
        u, v = rng.random(n), rng.random(n)
        flip = u + v > 1
        u[flip], v[flip] = 1 - u[flip], 1 - v[flip]
        a, b, c = self._a[f], self._b[f], self._c[f]
        pts = a + (b - a) * u[:, None] + (c - a) * v[:, None]
        nrm = np.cross(b - a, c - a)
        nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
        return pts, nrm


def rmse(d: np.ndarray) -> float:
    """Root mean square of distances."""
    d = np.asarray(d, dtype=np.float64)
    return float(np.sqrt(np.mean(d * d)))


def chamfer(a: np.ndarray, b: np.ndarray) -> float:
    """Symmetric Chamfer distance: mean nearest-neighbour distance a->b plus b->a."""
    return sum(chamfer_halves(a, b))


def chamfer_halves(a: np.ndarray, b: np.ndarray) -> tuple[float, float]:
    """The two halves of :func:`chamfer`: mean distance from a point of ``a`` to its
    nearest in ``b`` (for a denoised ``a`` and a reference ``b``: how far the points are
    from the surface), and from ``b`` to ``a`` (how well they cover it)."""
    da, _ = tree_query(cKDTree(b), a, workers=-1)
    db, _ = tree_query(cKDTree(a), b, workers=-1)
    return float(da.mean()), float(db.mean())


def normal_error_deg(n_est: np.ndarray, n_true: np.ndarray) -> np.ndarray:
    """Unoriented angle between estimated and true normals, degrees."""
    dot = np.abs((n_est * n_true).sum(-1)) / (
        np.linalg.norm(n_est, axis=-1) * np.linalg.norm(n_true, axis=-1))
    return np.degrees(np.arccos(np.clip(dot, 0.0, 1.0)))


@dataclass
class Report:
    """Accuracy of a denoised cloud against a truth."""

    n: int
    rmse: float
    mean_distance: float
    max_distance: float
    chamfer: float
    truth: str  # 'mesh' or 'points'

    def to_dict(self) -> dict:
        return dict(n=self.n, rmse=self.rmse, mean_distance=self.mean_distance,
                    max_distance=self.max_distance, chamfer=self.chamfer, truth=self.truth)


#: the second word of the seed of :func:`evaluate`'s reference sample ("eval")
REFERENCE_STREAM = 0x6576616C


def evaluate(points: np.ndarray, truth_points: np.ndarray,
             surface: TriangleSurface | None = None, rng_seed: int = 0) -> Report:
    """RMSE (to the surface if given, else to the nearest truth point) and Chamfer.

    With a mesh, Chamfer is measured against a dense uniform sample of it (as many points
    as the cloud, at least 20K), since vertices alone undersample large flat faces. The
    sample's random stream is seeded by ``(rng_seed, REFERENCE_STREAM)``, which no single
    integer seed gives: a cloud sampled from the same mesh with any seed of
    :mod:`mrpca.core.synthetic` is not the reference itself (at seed 0 both were the same
    points, and a clean cloud's Chamfer read 0).
    """
    points = np.asarray(points, dtype=np.float64)
    if surface is not None:
        d = surface.distance(points)
        rng = np.random.default_rng([rng_seed, REFERENCE_STREAM])
        ref, _ = surface.sample(max(len(points), 20000), rng)
        kind = "mesh"
    else:
        d, _ = tree_query(cKDTree(truth_points), points, workers=-1)
        ref = truth_points
        kind = "points"
    return Report(n=len(points), rmse=rmse(d), mean_distance=float(d.mean()),
                  max_distance=float(d.max()), chamfer=chamfer(points, ref), truth=kind)
