"""Accuracy figures of one method's output on one case, against the exact ground truth.

Units: every distance is in 1e-3 * d_bb (d_bb: the clean cloud's bounding-box diagonal),
as the issue's figures are; normal errors in degrees; times in seconds. The PU-Net
protocol's two figures are in its own units (squared distances in the unit bounding
sphere, times 1e4).

Which output point stands for which input point
-----------------------------------------------
Every figure is taken over the **inlier** input points (all points when the case has no
gross outliers). Each inlier's output is:

* by index, when the method keeps track of its points (``Output.index``: MRPCA, iterated
  PCA projection, Open3D, and CGAL jet/bilateral, whose rows are carried through CGAL as a
  point property); an inlier the method dropped has no output and is counted in
  ``dropped``;
* otherwise (WLOP, which makes new points) the output point nearest to the inlier's input
  position.

Figures
-------
rmse
    RMS distance of the inliers' outputs to the true surface.
chamfer
    symmetric Chamfer distance (mean nearest-neighbour distance both ways,
    :func:`mrpca.core.metrics.chamfer`) between the set of inlier outputs and a uniform
    sample of the true surface with as many points as the clean cloud (at least 20K).
edge_rmse
    RMSE over the inliers whose clean position lies within 2 sigma of a sharp crease (none
    for shapes without creases).
normal_deg
    mean unoriented angle between the output normal and the true normal of the inlier:
    the method's own normals where it gives them (``normal_source = "own"``), else PCA
    normals of the output with k = :data:`NORMAL_K` (``"pca30"``).
punet_cd, punet_p2m (PU-Net cases only)
    Chamfer = mean squared nearest-neighbour distance output -> clean cloud plus clean
    cloud -> output, x 1e4; P2M = mean squared point-to-triangle distance output -> mesh
    plus mean squared distance from a dense uniform mesh sample (:data:`P2M_SAMPLE`
    points) to the output, x 1e4.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass
from functools import cached_property

import numpy as np
from mrpca.core import metrics, synthetic
from scipy.spatial import cKDTree

from benchmarks.baselines import Output, pca_normals
from benchmarks.datasets import Case, make_cloud, surface_sample

__all__ = ["NORMAL_K", "UNIT", "Truth", "prepare", "score", "thickness",
           "SCORING_VERSION"]

UNIT = 1e-3            # distances reported in units of 1e-3 * d_bb
NORMAL_K = 30          # k of the PCA normals for methods without their own
EDGE_SIGMAS = 2.0      # edge points: clean position within 2 sigma of a crease
P2M_SAMPLE = 100_000   # dense mesh sample for the PU-Net P2M surface -> cloud term
REFERENCE_SEED = 1     # seed of the Chamfer reference sample (Truth.reference)
THIN_SIGMAS = 3.0      # Truth.thin: a part thinner than this many sigma
#: a clean point whose normal is this far from a point's lies on the other side of its part
OPPOSITE_COS = -0.7




@dataclass
class Truth:
    """A case's noisy cloud and the ground-truth quantities every score needs."""

    case: Case
    cloud: synthetic.SyntheticCloud

    @cached_property
    def d_bb(self) -> float:
        return self.cloud.d_bb

    @cached_property
    def inliers(self) -> np.ndarray:
        return np.flatnonzero(~self.cloud.is_outlier)

    @cached_property
    def edge(self) -> np.ndarray | None:
        """Boolean mask over the inliers: clean position within 2 sigma of a crease."""
        if len(self.cloud.creases) == 0:
            return None
        d = synthetic.crease_distance(self.cloud.clean[self.inliers], self.cloud.creases)
        mask = d <= EDGE_SIGMAS * self.cloud.sigma
        return mask if mask.any() else None

    @cached_property
    def thin(self) -> np.ndarray:
        """Boolean mask over the inliers: the clean position lies within
        :data:`THIN_SIGMAS` sigma of a part of the surface facing the other way (a thin
        part: its two sides fall inside one another's noise). Not a figure of any method;
        the table's reading of how hard a case is (``python -m benchmarks.table``)."""
        c, inl = self.cloud, self.inliers
        return thickness(c.clean[inl], c.normals[inl],
                         within=THIN_SIGMAS * c.sigma) < THIN_SIGMAS * c.sigma

    @cached_property
    def reference(self) -> np.ndarray:
        return surface_sample(self.cloud, max(len(self.inliers), 20_000),
                              seed=REFERENCE_SEED)

    @cached_property
    def fingerprint(self) -> str:
        """Hash of everything a figure depends on besides the output: the noisy input, the
        clean positions, the outlier mask, the sharp creases (the edge band), sigma and
        the true surface (which the reference samples come from; the true normals of the
        normal error follow from it and the clean positions). Cached results are valid
        only for the same case; the creases are in it because a crease fix once left the
        cube's cached baseline rows without an edge figure while its key stayed the same.

        Arrays are rounded to float32: a cloud made on another CPU (numpy's SIMD paths
        differ in the last bit between AVX2 and AVX-512 machines; baseline figures on the
        two agreed to 1e-15) is the same cloud.
        """
        c = self.cloud
        surf = c.surface
        parts = [c.points, c.clean, c.creases, np.array([c.sigma])]
        if isinstance(surf, metrics.TriangleSurface):
            parts += [surf.vertices, surf.faces.astype(np.int64)]
        else:
            parts += [np.asarray(surf.centre), np.array([surf.radius])]
        h = hashlib.sha1()
        for a in parts:
            a = np.asarray(a)
            h.update(str(a.shape).encode())
            h.update(np.ascontiguousarray(
                a if a.dtype.kind in "iu" else a.astype(np.float32)).tobytes())
        h.update(np.packbits(c.is_outlier).tobytes())
        return h.hexdigest()[:12]


def thickness(clean: np.ndarray, normals: np.ndarray, reach: int = 200,
              within: float | None = None) -> np.ndarray:
    """Distance from each clean point to the other side of its part: the nearest clean
    point whose normal faces the other way (more than ``OPPOSITE_COS`` apart; the
    normals must be oriented, as a closed mesh's are); inf where none is found.

    Without ``within``, among each point's ``reach`` nearest. With it, exact up to that
    distance: a point whose search finds no other side while its farthest neighbour is
    still nearer than ``within`` searches again with twice the neighbours.
    """
    tree = cKDTree(clean)
    n = np.nan_to_num(normals)
    out = np.full(len(clean), np.inf)
    todo, k = np.arange(len(clean)), min(reach, len(clean))
    while len(todo):
        d, j = tree.query(clean[todo], k, workers=-1,
                          distance_upper_bound=np.inf if within is None else within)
        d, j = d.reshape(len(todo), -1), j.reshape(len(todo), -1)   # k = 1 gives 1-D
        found = np.isfinite(d)
        other = found & (np.einsum("ij,ikj->ik", n[todo], n[np.where(found, j, 0)])
                         < OPPOSITE_COS)
        out[todo] = np.where(other, d, np.inf).min(axis=1)
        if within is None or k >= len(clean):
            break
        todo = todo[~other.any(axis=1) & found[:, -1]]
        k = min(2 * k, len(clean))
    return out


def prepare(case: Case) -> Truth:
    """Build a case's cloud and its ground truth."""
    return Truth(case, make_cloud(case))


def _inlier_rows(truth: Truth, out: Output) -> tuple[np.ndarray, np.ndarray]:
    """(positions in truth.inliers that have an output, their output rows)."""
    inl = truth.inliers
    if out.index is not None:
        where = np.full(len(truth.cloud.points), -1, dtype=np.intp)
        where[np.asarray(out.index, np.intp)] = np.arange(len(out.index))
        rows = where[inl]
        keep = np.flatnonzero(rows >= 0)
        return keep, rows[keep]
    _, rows = cKDTree(out.points).query(truth.cloud.points[inl], workers=-1)
    return np.arange(len(inl)), np.asarray(rows, np.intp)


def score(truth: Truth, out: Output, seconds: float) -> dict:
    """All figures of ``out`` on ``truth`` (see the module docstring)."""
    cloud, unit = truth.cloud, UNIT * truth.d_bb
    keep, rows = _inlier_rows(truth, out)
    uniq, back = np.unique(rows, return_inverse=True)
    used = out.points[uniq]
    used_dist = cloud.surface.distance(used)   # the costly part: once per output point
    dist = used_dist[back.reshape(-1)]
    row: dict = dict(
        rmse=metrics.rmse(dist) / unit,
        chamfer=metrics.chamfer(used, truth.reference) / unit,
        edge_rmse=None,
        n_out=int(len(out.points)),
        dropped=int(len(truth.inliers) - len(keep)),
        seconds=float(seconds),
    )
    if truth.edge is not None:
        e = truth.edge[keep]
        if e.any():
            row["edge_rmse"] = metrics.rmse(dist[e]) / unit
    if out.normals is not None:
        nrm, row["normal_source"] = out.normals[rows], "own"
    else:
        nrm, row["normal_source"] = pca_normals(out.points, NORMAL_K)[rows], f"pca{NORMAL_K}"
    true_n = cloud.normals[truth.inliers[keep]]
    row["normal_deg"] = float(np.mean(metrics.normal_error_deg(nrm, true_n)))
    if truth.case.protocol == "punet":
        row.update(_punet(truth, used, used_dist))
    return row


def _punet(truth: Truth, pts: np.ndarray, dist_to_mesh: np.ndarray) -> dict:
    """PU-Net Chamfer and P2M (squared distances x 1e4) of the output points ``pts``."""
    clean = truth.cloud.clean[truth.inliers]
    a, _ = cKDTree(clean).query(pts, workers=-1)
    b, _ = cKDTree(pts).query(clean, workers=-1)
    dense, _ = truth.cloud.surface.sample(P2M_SAMPLE, np.random.default_rng(2))
    c, _ = cKDTree(pts).query(dense, workers=-1)
    return dict(punet_cd=float((a * a).mean() + (b * b).mean()) * 1e4,
                punet_p2m=float((dist_to_mesh ** 2).mean() + (c * c).mean()) * 1e4)


def _version() -> str:
    """A fingerprint of what the scoring code *computes*: the figures of a fixed small
    output on a fixed small case of each kind, rounded to 9 digits, plus the constants.

    Part of every cache key. Taken from results rather than from source text, so that a
    faster or reworded metric (core/metrics.py is shared) keeps the cache, while any change
    in a figure invalidates it.
    """
    rng = np.random.default_rng(7)
    figures = []
    for case, cloud in (
            (Case("probe"), synthetic.two_planes(1500, 150.0, noise=0.01, outliers=0.05,
                                                 seed=3)),
            (Case("probe", protocol="punet"), synthetic.octahedron(1500, noise=0.01,
                                                                    seed=4))):
        truth = Truth(case, cloud)
        moved = cloud.points + 0.002 * rng.standard_normal(cloud.points.shape)
        for out in (Output(moved, None, np.arange(len(moved))),
                    Output(moved[::-2], cloud.normals[::-2], np.arange(len(moved))[::-2]),
                    Output(moved[::3], None, None)):
            row = score(truth, out, 0.0)
            figures.append({k: v if isinstance(v, str) or v is None else float(f"{v:.9g}")
                            for k, v in sorted(row.items())})
    text = repr((figures, UNIT, NORMAL_K, EDGE_SIGMAS, P2M_SAMPLE))
    return hashlib.sha1(text.encode()).hexdigest()[:10]


SCORING_VERSION = _version()
