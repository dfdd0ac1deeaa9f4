"""The crease step (a departure from the paper): in the last outer iteration, a point
whose neighbourhood holds two flat faces is put on the nearer of the two.

MRPCA fits one plane per neighbourhood, so a point within a neighbourhood's reach of a
sharp crease comes out on a blend of both faces' planes: the crease is rounded over a
band some noise widths wide (edge RMSE is where mrpca lost to CGAL's bilateral filter).
This step fits the *two* planes instead, where the previous iteration's normals say a
neighbourhood spans two faces:

1. Candidates: a point some of whose ``k`` nearest neighbours (``crease_k``; 'auto' is
   twice K, :data:`CREASE_FRACTION`: fits of K/2 stayed tilted by the fillet) have
   normals more than :data:`CANDIDATE_DEG` off its own.
2. Two planes by alternating fits (Lloyd): members split by which of two normals (the
   centre's and the member normal furthest from it) theirs is nearer, each group's
   least-squares plane fitted (a group left with under three members keeps its plane),
   members reassigned to the plane they are nearer; then
   each plane fitted again without the half of its members nearest the line where the
   planes meet (the rounded band, which tilts the fit).
3. Gates (otherwise the point is left as the iteration put it): the planes at least
   :data:`MIN_SEPARATION_DEG` apart, each holding at least :data:`MIN_SHARE` of the
   members, their residual under :data:`MAX_RESIDUAL_RATIO` of one plane's; and no
   member normal more than :data:`CORNER_DEG` off the great circle through the two
   planes' normals -- a third face's normal is, and two planes are the wrong model at a
   corner (on the PU-Net icosahedron at 2 % noise the step without this gate raised RMSE
   from 3.33 to 4.27, all of it within 3 sigma of a vertex); and under
   :data:`MAX_BETWEEN_SHARE` of the member normals more than a third of the planes'
   angle from both (a crease's normals jump from one face's to the other's, a smooth
   bend's spread between them: two planes fit a bend too, and cost the curved clouds
   1-3 % RMSE without this gate).
4. The point (the iteration's new position) goes to the nearer of its projections onto
   the two half-planes (each face's side of the line, read from its members; a
   projection past the line goes onto the line).

The fits use the previous iteration's positions and normals, the ones this iteration
solves with, of the point's ``crease_k`` nearest: within its own K-neighbourhood where
``crease_k`` <= K, else from a wider query that also gives the K-neighbourhoods (its
first K members), whose balls the tiled run's halo check counts too
(:mod:`mrpca.worker.halo`), so the tiled result stays equal to the untiled one.
Measured over the 38 flat-face rows of the accuracy table, and the rest left alone, in
docs/benchmarks/README.md (item "Creases rounded to a fillet").
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .rpca import frames_of_scatter

__all__ = ["CreaseModels", "crease_models", "crease_project", "auto_crease_k",
           "CREASE_FRACTION"]

#: crease_k='auto': this multiple of K where the cloud is made of flat faces (else off)
CREASE_FRACTION = 2.0
#: a candidate has a neighbour whose normal is more than this far from its own (degrees)
CANDIDATE_DEG = 5.0
#: alternating fits of the two planes, then refits without the band next to the line
LLOYD_ITERATIONS, BAND_REFITS, BAND_SHARE = 6, 2, 0.5
#: gates: the planes' angle (degrees), each plane's share of the members, the two-plane
#: residual over the one-plane residual, and a third face's normal (degrees)
MIN_SEPARATION_DEG, MIN_SHARE, MAX_RESIDUAL_RATIO, CORNER_DEG = 10.0, 0.15, 0.7, 10.0
#: gate: the share of member normals more than a third of the planes' angle from both
#: (a crease's normals jump from one face's to the other's; a smooth bend's spread)
MAX_BETWEEN_SHARE = 0.1
#: fewest members a neighbourhood needs for the step, and each face's plane
MIN_MEMBERS, MIN_FACE = 16, 6


def auto_crease_k(k: int, flat_faces: bool) -> int:
    """crease_k='auto': :data:`CREASE_FRACTION` times K, at least :data:`MIN_MEMBERS`, on
    flat-face clouds; else 0 (off)."""
    return max(int(round(CREASE_FRACTION * k)), MIN_MEMBERS) if flat_faces else 0


@dataclass
class CreaseModels:
    """Two half-planes per accepted centre: ``rows`` index the centres given to
    :func:`crease_models`; each plane by a point ``c`` and unit normal ``n``, and the
    unit in-plane direction ``u`` away from the line (through ``l0``, direction ``d``)
    on the face's side."""

    rows: np.ndarray
    ca: np.ndarray
    na: np.ndarray
    ua: np.ndarray
    cb: np.ndarray
    nb: np.ndarray
    ub: np.ndarray
    l0: np.ndarray
    d: np.ndarray


class _Members:
    """The members of each row in the form that makes a weighted plane fit one matrix
    product: coordinates relative to the row's first member, with their squares and
    cross products (the fits repeat a dozen times over the same members)."""

    def __init__(self, X: np.ndarray):
        self.o = X[:, 0, :].copy()
        self.Y = X - self.o[:, None, :]
        x, y, z = self.Y[..., 0], self.Y[..., 1], self.Y[..., 2]
        self.F = np.stack([np.ones_like(x), x, y, z, x * x, y * y, z * z, x * y, x * z,
                           y * z], axis=1)  # (M, 10, k)
        self.all = self.moments(np.ones(x.shape))

    def moments(self, w: np.ndarray) -> np.ndarray:
        """The weighted sums of each row's members' F: (M, 10) for weights (M, k), (M, 10,
        G) for G sets of them (M, k, G)."""
        if w.ndim == 2:
            return np.matmul(self.F, w[:, :, None])[..., 0]
        return np.matmul(self.F, w)

    def fit(self, mom: np.ndarray):
        """Weighted least-squares planes of each row from its weighted :meth:`moments`:
        centroid, unit normal, RMS residual. The normal is the RPCA solver's PCA frame of
        the weighted scatter, with its convention for degenerate members (collinear or
        identical points)."""
        sw = np.maximum(mom[:, 0], 1e-300)
        mean = mom[:, 1:4] / sw[:, None]
        C = np.empty((len(mom), 3, 3))
        for col, (a, b) in enumerate(((0, 0), (1, 1), (2, 2), (0, 1), (0, 2), (1, 2))):
            C[:, a, b] = C[:, b, a] = mom[:, 4 + col] - sw * mean[:, a] * mean[:, b]
        _, n = frames_of_scatter(C)
        r2 = np.maximum(np.einsum("mi,mij,mj->m", n, C, n), 0.0) / sw
        return self.o + mean, n, np.sqrt(r2)

    def fit_groups(self, lab: np.ndarray, a, b):
        """The planes (centroid, normal) of the members in ``lab`` and of the others, each
        group's moments summed from its own members; a group of fewer than three members
        has no plane and keeps its previous one, ``a`` or ``b``."""
        mom = self.moments(np.stack([lab, ~lab], axis=2).astype(float))
        planes = []
        for g, (c0, n0) in enumerate((a, b)):
            c, n, _ = self.fit(mom[..., g])
            few = (mom[:, 0, g] < 3)[:, None]
            planes.append((np.where(few, c0, c), np.where(few, n0, n)))
        return planes

    def dists(self, ca: np.ndarray, na: np.ndarray, cb: np.ndarray, nb: np.ndarray):
        """Each member's distances to its row's two planes (through ``c``, normal ``n``)."""
        off = np.stack([((ca - self.o) * na).sum(1), ((cb - self.o) * nb).sum(1)], axis=1)
        D = np.abs(np.matmul(self.Y, np.stack([na, nb], axis=2)) - off[:, None, :])
        return D[..., 0], D[..., 1]

    def nearer_a(self, ca, na, cb, nb) -> np.ndarray:
        da, db = self.dists(ca, na, cb, nb)
        return da <= db


def _line(ca, na, cb, nb):
    """The line where the planes meet: a point on it nearest ``ca``, its direction, and
    whether the planes are far enough from parallel to have one."""
    d = np.cross(na, nb)
    norm = np.linalg.norm(d, axis=1)
    ok = norm > 1e-6
    d = d / np.where(ok, norm, 1.0)[:, None]
    A = np.stack([na, nb, d], axis=1)
    rhs = np.stack([(na * ca).sum(1), (nb * cb).sum(1), (d * ca).sum(1)], axis=1)
    l0 = ca.copy()
    if ok.any():
        l0[ok] = np.linalg.solve(A[ok], rhs[ok][..., None])[..., 0]
    return l0, d, ok


def crease_models(X: np.ndarray, normals: np.ndarray, centre_normal: np.ndarray,
                  compiled: bool = False) -> CreaseModels:
    """Two-face models of the neighbourhoods ``X`` (M, k, 3), with their members' normals
    ``normals`` (M, k, 3) and the centres' ``centre_normal`` (M, 3); only the rows that
    are candidates and pass the gates are returned (module docstring). ``compiled``: the
    numba kernel (:mod:`.crease_numba`) instead of numpy."""
    M, k = X.shape[:2]
    empty = np.zeros((0, 3))
    none = CreaseModels(np.zeros(0, np.intp), *([empty] * 8))
    if M == 0 or k < MIN_MEMBERS:
        return none
    if compiled:
        from .crease_numba import crease_rows

        ok, out = crease_rows(*(np.ascontiguousarray(a, dtype=np.float64)
                                for a in (X, normals, centre_normal)))
        rows = np.flatnonzero(ok)
        return CreaseModels(rows, *(out[rows, i] for i in range(8)))
    cos = np.abs(np.einsum("mkj,mj->mk", normals, centre_normal))
    rows = np.flatnonzero(cos.min(1) < np.cos(np.radians(CANDIDATE_DEG)))
    if not len(rows):
        return none
    X, Nm, cos = X[rows], normals[rows], cos[rows]
    na = centre_normal[rows]
    nb = Nm[np.arange(len(rows)), np.argmin(cos, axis=1)]
    lab = np.abs(np.einsum("mkj,mj->mk", Nm, na)) >= np.abs(np.einsum("mkj,mj->mk", Nm, nb))
    mem = _Members(X)
    # before the first fit: both planes through the members' centroid, with the seeds'
    # normals (what a group too small for a plane keeps)
    ca = cb = mem.o + mem.all[:, 1:4] / k
    for _ in range(LLOYD_ITERATIONS):
        (ca, na), (cb, nb) = mem.fit_groups(lab, (ca, na), (cb, nb))
        lab = mem.nearer_a(ca, na, cb, nb)
    for _ in range(BAND_REFITS):
        l0, d, _ = _line(ca, na, cb, nb)
        R = X - l0[:, None, :]
        along = np.einsum("mkj,mj->mk", R, d)
        off = np.linalg.norm(R - along[..., None] * d[:, None, :], axis=2)
        planes = []
        for member, c, n in ((lab, ca, na), (~lab, cb, nb)):
            # the members beyond the group's median distance from the line
            cut = np.sort(np.where(member, off, -np.inf), axis=1)
            idx = np.clip(k - member.sum(1) + (member.sum(1) * BAND_SHARE).astype(int), 0, k - 1)
            w = member & (off > cut[np.arange(len(off)), idx][:, None])
            c2, n2, _ = mem.fit(mem.moments(w.astype(float)))
            keep = (w.sum(1) >= MIN_FACE)[:, None]  # too few beyond the band: it stays
            planes.append((np.where(keep, c2, c), np.where(keep, n2, n)))
        (ca, na), (cb, nb) = planes
        lab = mem.nearer_a(ca, na, cb, nb)
    count = lab.sum(1)
    share = count / k
    _, _, r1 = mem.fit(mem.all)
    r2 = np.sqrt((np.minimum(*mem.dists(ca, na, cb, nb)) ** 2).mean(1))
    sep = np.degrees(np.arccos(np.clip(np.abs((na * nb).sum(1)), 0.0, 1.0)))
    l0, d, has_line = _line(ca, na, cb, nb)
    corner = (np.abs(np.einsum("mkj,mj->mk", Nm, d))
              > np.sin(np.radians(CORNER_DEG))).any(1)
    # member normals more than a third of the planes' angle from both planes' normals
    third = np.cos(np.radians(sep / 3.0))[:, None]
    between = ((np.abs(np.einsum("mkj,mj->mk", Nm, na)) < third)
               & (np.abs(np.einsum("mkj,mj->mk", Nm, nb)) < third)).mean(1)
    ok = (has_line & (sep > MIN_SEPARATION_DEG) & (share > MIN_SHARE)
          & (share < 1.0 - MIN_SHARE) & (np.minimum(count, k - count) >= MIN_FACE)
          & (between < MAX_BETWEEN_SHARE) & (r2 < MAX_RESIDUAL_RATIO * r1) & ~corner)

    def side(n, member):
        u = np.cross(n, d)
        s = np.einsum("mkj,mj->mk", X - l0[:, None, :], u)
        sign = np.sign((s * member).sum(1))
        return u * np.where(sign == 0, 1.0, sign)[:, None]

    ua, ub = side(na, lab), side(nb, ~lab)
    sel = np.flatnonzero(ok)
    return CreaseModels(rows[sel], ca[sel], na[sel], ua[sel], cb[sel], nb[sel], ub[sel],
                        l0[sel], d[sel])


def crease_project(x: np.ndarray, m: CreaseModels) -> np.ndarray:
    """Each point of ``x`` (one per model) on the nearer of its model's half-planes."""

    def onto(c, n, u):
        p = x - ((x - c) * n).sum(1)[:, None] * n
        past = ((p - m.l0) * u).sum(1) < 0
        on_line = m.l0 + ((x - m.l0) * m.d).sum(1)[:, None] * m.d
        return np.where(past[:, None], on_line, p)

    pa, pb = onto(m.ca, m.na, m.ua), onto(m.cb, m.nb, m.ub)
    nearer_a = np.linalg.norm(pa - x, axis=1) <= np.linalg.norm(pb - x, axis=1)
    return np.where(nearer_a[:, None], pa, pb)
