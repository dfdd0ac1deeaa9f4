"""Open boundaries: where a surface ends, put the points that noise carried past it back.

MRPCA moves a point only across its neighbourhoods' fitted planes. Where the surface has
an open boundary (the rim of a scanned patch, a roof edge without its wall) noise with an
in-plane part carries points past the boundary, and projection leaves them there, at
their in-plane overshoot from the true surface: on two squares at 150 deg with isotropic
noise of 1% of the box diagonal that strip (19% of the points) had an RMSE of 3.1e-3 d_bb
against 0.63e-3 inside (docs/benchmarks/README.md).

This step (a departure from the paper; ``Params.boundary_blur = 0`` turns it off) finds
the boundary in each neighbourhood that has one and, when the neighbourhood's centre lies
beyond it, the in-plane move that puts the centre back on it (the outer iteration adds
that move to the centre's updated position, in its first iterations only):

1. (neighbourhoods with a plane: the solver's fit quality is finite) the columns on
   the plane the solver fitted (within ``ON_PLANE`` sigmas of it) and
   their in-plane coordinates relative to the centre; R is the largest in-plane distance
   among them (the K-nearest-neighbour disk's radius); the other columns take no part;
2. a neighbourhood is a boundary candidate when its centroid is off the centre by more
   than ``MIN_OFFSET`` x R (a full disk's centroid is at the centre; a half disk's at
   0.42 R); s is the columns' coordinate along the offset's opposite (outward) direction;
3. the boundary is a line s = e: a uniform half-plane e - s >= 0 inside the disk,
   blurred by in-plane Gaussian noise of the given ``sigma`` (the cloud's measured noise,
   i.e. isotropic noise assumed), so that s has the density
   f(s) = sqrt(1 - s^2) Phi((e - s) / sigma) / Z(e, sigma) on [-R, R];
   e is its maximum-likelihood value from the columns other than the centre (the point
   being judged would pull the line toward itself), searched on a grid over [-R, R]
   (coarse, then finer around the best) and refined by a parabola through the best three
   (e = R: no boundary in the disk);
4. unless more than ``FOLD_FRACTION`` of the columns lie past the line off the plane (a
   crease or the side of a thin part: the surface goes on there) or the columns on the
   plane reach less than ``INNER_REACH`` x R inward (a strip narrower than the disk, not
   a half disk: a thin part seen flat), a centre past the line (e < 0; the centre is at
   s = 0) is moved by -e inward, onto it, by at most ``MAX_OVERSHOOT`` sigmas.

Only where the edge can be placed finer than the noise (``SPARSE_GAP``: on a cloud whose
spacing is many noise widths the outermost point cannot be told from one that noise
carried out, and the step is skipped).

Each neighbourhood is handled on its own, from its own columns and the one cloud-wide
sigma, so a tile that holds the same neighbourhoods gets the same bits as the whole cloud.
Z (the normaliser, an integral over the disk) depends only on e / R and sigma / R and is
tabulated once.
"""

from __future__ import annotations

import functools

import numpy as np
from scipy.special import erfc

__all__ = ["boundary_shift", "FOLD_FRACTION", "INNER_REACH", "MAX_OVERSHOOT", "MIN_OFFSET",
           "ON_PLANE", "SPARSE_GAP"]

#: centroid offset (over the disk radius R) from which a neighbourhood is a boundary
#: candidate: a full disk of K uniform points has its centroid about 0.5 R / sqrt(K)
#: off the centre, a half disk (centre on the boundary) 4 / (3 pi) R = 0.42 R
MIN_OFFSET = 0.1
#: a column is on the fitted plane (and may show or cross its boundary) within this many
#: sigmas of it; the others (another face past a crease, the far side of a thin part, an
#: outlier) are left where the solver put them
ON_PLANE = 3.0
#: a boundary with more than this fraction of the columns past it off the plane is a
#: fold (a crease, the side of a thin part): the surface goes on there, nothing is moved
FOLD_FRACTION = 0.05
#: the columns on the plane must reach this far inward (times R): a boundary of a half
#: disk, not one side of a strip narrower than the disk (a thin part seen flat)
INNER_REACH = 0.8
#: the boundary is looked for only where it can be placed finer than the noise: the
#: expected gap between a uniform half disk's edge and its nearest column along the
#: normal of the edge, pi R / (2 count), at most this many sigmas. Clouds of the accuracy
#: table are at 0.02-0.63 where the step moves a point (the PU-Net camel at 10K points
#: and 1% the highest); a cloud whose spacing is many noise widths (a few hundred points,
#: sparse lidar) cannot tell a point carried past its edge from its outermost point: the
#: step moved the rim points of 200 points on a unit square with 1% noise by up to 0.05
#: in-plane, of 4-10 points by 0.36-0.45
SPARSE_GAP = 1.0
#: nor further than noise carries a point past the edge (this many sigmas; clouds of
#: the table move at most 3.4)
MAX_OVERSHOOT = 4.0
#: boundary positions: a grid of FINE + 1 values over [-1, 1] x R, searched in stages:
#: every STEPS[0]-th of them, then every STEPS[i]-th within one step of the stage
#: before (11 values a stage; the last step is 0.008 R, a fraction of the noise at every
#: K the automatic choice makes)
FINE = 1000
STEPS = (100, 20, 4)

_E = np.linspace(-1.0, 1.0, FINE + 1)
#: a first-stage best at or past this grid index leaves the line at e > 0 whatever the
#: finer stages find (they reach at most STEPS[0] + STEPS[1] indices back, the parabola
#: one last step more; one more step of margin)
_INSIDE = FINE // 2 + sum(STEPS) + STEPS[-1]
#: sigma / R at which log Z is tabulated (log-spaced); outside it the ends are used
_SIG = np.geomspace(1e-3, 4.0, 72)
_LOG_SIG = np.log(_SIG)
_LOG_SIG_STEP = (_LOG_SIG[-1] - _LOG_SIG[0]) / (len(_SIG) - 1)
#: log Phi is floored here (Phi underflows below -37.5): a column further out than that
#: many sigmas costs no more than there
_LOG_PHI_FLOOR = -37.0


def _log_phi(x: np.ndarray) -> np.ndarray:
    """log of the standard normal CDF; half the time of scipy's log_ndtr, equal to it to
    1e-14 above the floor."""
    return np.log(0.5 * erfc(np.maximum(x, _LOG_PHI_FLOOR) * -0.7071067811865476))


@functools.cache
def log_z_table() -> np.ndarray:
    """log Z(e, sigma) = log int_{-1}^{1} sqrt(1 - s^2) Phi((e - s) / sigma) ds, on the
    (FINE + 1, len(_SIG)) grid; midpoint rule on 2000 cells. Made on first use (about a
    second), not at import: every command of the CLI imports this module."""
    cells = 2000
    s = -1.0 + (np.arange(cells) + 0.5) * (2.0 / cells)
    chord = np.sqrt(1.0 - s * s) * (2.0 / cells)
    # e - s takes a few thousand distinct values on the two grids: Phi is evaluated once
    # per value and sigma, and gathered (the same bits as on the whole (e, s) grid)
    diff, where = np.unique(_E[:, None] - s[None, :], return_inverse=True)
    where = where.reshape(len(_E), cells)
    out = np.empty((len(_E), len(_SIG)))
    for j, sig in enumerate(_SIG):
        z = np.exp(_log_phi(diff / sig))[where]
        out[:, j] = np.log((z * chord).sum(-1))
    return out


def _sigma_position(sig):
    """Fractional index of sigma / R in the table's sigma axis (clamped to its ends)."""
    t = (np.log(sig) - _LOG_SIG[0]) / _LOG_SIG_STEP
    return np.minimum(np.maximum(t, 0.0), len(_SIG) - 1.0)


def _log_likelihood(s: np.ndarray, on: np.ndarray, sig: np.ndarray,
                    cols: np.ndarray) -> np.ndarray:
    """(B, G) log-likelihood of the boundary at grid positions ``cols`` (B, G) of _E,
    for each row of s (B, K) over its columns ``on`` (B, K) and its sigma / R (B,)."""
    t = _sigma_position(sig)
    i = np.minimum(t.astype(np.intp), len(_SIG) - 2)[:, None]
    f = (t - i[:, 0])[:, None]
    table = log_z_table()
    log_z = table[cols, i] * (1.0 - f) + table[cols, i + 1] * f
    x = (_E[cols][:, :, None] - s[:, None, :]) / sig[:, None, None]
    return (_log_phi(x) * on[:, None, :]).sum(-1) - on.sum(axis=1)[:, None] * log_z


def _edge(s: np.ndarray, on: np.ndarray, sig: np.ndarray) -> np.ndarray:
    """Maximum-likelihood boundary position (units of R) for each row of s (B, K), from
    its columns ``on``."""
    rows = np.arange(len(s))
    cols = np.broadcast_to(np.arange(0, FINE + 1, STEPS[0]), (len(s), FINE // STEPS[0] + 1))
    out = np.empty(len(s))
    for stage, (prev, step) in enumerate(zip(STEPS[:-1], STEPS[1:], strict=True)):
        best = cols[rows, _log_likelihood(s, on, sig, cols).argmax(axis=1)]
        if stage == 0:
            # no later stage can bring the line to the centre's side: it stays inside
            # (e >= 0, no move), and the finer stages are not needed
            inside = best >= _INSIDE
            out[inside] = _E[best[inside]]
            keep = np.flatnonzero(~inside)
            if not len(keep):
                return out
            s, on, sig, best = s[keep], on[keep], sig[keep], best[keep]
            rows = np.arange(len(keep))
        cols = np.clip(best[:, None] + np.arange(-prev, prev + 1, step), 0, FINE)
    ll = _log_likelihood(s, on, sig, cols)
    j = ll.argmax(axis=1)
    at = cols[rows, j]
    jj = np.clip(j, 1, cols.shape[1] - 2)
    a, b, c = (ll[rows, jj + d] for d in (-1, 0, 1))
    curv = a - 2.0 * b + c
    nudge = np.where(curv < 0, 0.5 * (a - c) / np.where(curv < 0, curv, -1.0), 0.0)
    e = _E[cols[rows, jj]] + np.clip(nudge, -1.0, 1.0) * (_E[STEPS[-1]] - _E[0])
    # at the ends of the range (no boundary in the disk, or beyond its far side) no
    # parabola: the end itself
    end = (at == 0) | (at == FINE)
    out[keep] = np.where(end, _E[at], e)
    return out


def boundary_shift(Y: np.ndarray, L: np.ndarray, normal: np.ndarray, sigma: float,
                   fit: np.ndarray | None = None) -> np.ndarray:
    """How far each neighbourhood's centre lies past the boundary its columns show, as the
    in-plane vector that moves it back onto it ((B, 3) float64, zero where none).

    Parameters
    ----------
    Y : (B, K, 3) float64
        the columns, relative to each neighbourhood's centre (column 0).
    L : (B, K, 3) float64
        the solver's estimates, same frame (their distance to the columns says which
        columns are on the plane).
    normal : (B, 3) float64
        unit normals of the fitted planes.
    sigma : float
        the in-plane noise (cloud units); <= 0 gives zeros.
    fit : (B,) float64, optional
        the solver's fit quality: a neighbourhood without a plane (inf: a needle, a
        cluster of copies) has no boundary either.
    """
    shift = np.zeros((len(Y), 3))
    if sigma <= 0 or not len(Y):
        return shift
    from .rpca import _perp_basis  # rpca imports this module

    ea, eb = _perp_basis(normal)
    on = np.abs(((Y - L) * normal[:, None, :]).sum(-1)) <= ON_PLANE * sigma
    xa = (Y * ea[:, None, :]).sum(-1)
    ya = (Y * eb[:, None, :]).sum(-1)
    x, y = xa * on, ya * on
    R = np.sqrt((x * x + y * y).max(axis=1))
    count = on.sum(axis=1)
    gx, gy = x.sum(axis=1), y.sum(axis=1)
    g = np.hypot(gx, gy)
    planar = np.ones(len(Y), dtype=bool) if fit is None else np.isfinite(fit)
    # the edge must be placed finer than the noise: its expected gap to the nearest
    # column, pi R / (2 count), at most SPARSE_GAP sigma (sparse clouds have no say)
    located = np.pi * R <= 2.0 * SPARSE_GAP * sigma * count
    cand = np.flatnonzero((g > MIN_OFFSET * R * count) & (R > 0) & planar & located)
    if not len(cand):
        return shift
    R, g, on = R[cand], g[cand], on[cand]
    dx, dy = -gx[cand] / g, -gy[cand] / g               # outward, in the plane
    s = (x[cand] * dx[:, None] + y[cand] * dy[:, None]) / R[:, None]
    others = on.copy()
    others[:, 0] = False                                # the centre is what is judged
    e = _edge(s, others, sigma / R)
    # a fold, not an open boundary: the surface goes on past the line, off the plane
    beyond = ~on & ((xa[cand] * dx[:, None] + ya[cand] * dy[:, None]) > e[:, None] * R[:, None])
    # a half disk reaches R inward; a strip narrower than the disk (a thin part, seen
    # flat) does not, and is left alone
    reach = np.where(on, s, np.inf).min(axis=1) < -INNER_REACH
    open_ = (beyond.sum(axis=1) <= FOLD_FRACTION * Y.shape[1]) & reach
    # the centre is at s = 0; no further than noise carries a point
    over = np.where(open_, np.minimum(np.maximum(-e, 0.0) * R, MAX_OVERSHOOT * sigma), 0.0)
    outward = dx[:, None] * ea[cand] + dy[:, None] * eb[cand]
    shift[cand] = -over[:, None] * outward
    return shift
