"""Accumulating neighbourhood estimates into per-point sums, in a fixed order.

The diagonal solve of (P6) needs, for each point j, sum_i w_ij^2 L_i[j] and sum_i w_ij^2
over the neighbourhoods i that contain j; the outlier score needs how many of them flag j;
``normal_source='best'`` needs the best-fitting of them. All are scatter operations over
the (neighbourhood, slot) pairs, done here sequentially in (neighbourhood, slot) order so
that the sums are the same bits however the neighbourhoods were batched. A compiled
kernel does it in one pass; the numpy path (``np.add.at``, a lexsort) is the reference
and is tested equal.
"""

from __future__ import annotations

import numpy as np

from .rpca import use_numba

__all__ = ["Accumulator"]


class Accumulator:
    """Per-point sums over all neighbourhoods of one outer iteration (M points)."""

    def __init__(self, m: int, best: bool, engine: str = "auto", inner: float = 0.0):
        """``inner`` > 0 also keeps, per point, the best-fitting neighbourhood among those
        holding it in their first ``ceil(inner * K)`` slots (the nearest members: the
        point in the inner part of the disk, not at its rim): ``inner_fit``,
        ``inner_normal``."""
        self.num = np.zeros((m, 3))
        self.den = np.zeros(m)
        self.n_out = np.zeros(m)
        self.n_mem = np.zeros(m)
        self.best = best
        self.inner = inner if best else 0.0
        if best:
            self.best_fit, self.best_gid, self.best_normal = _best_arrays(m)
        if self.inner > 0:
            self.inner_fit, self.inner_gid, self.inner_normal = _best_arrays(m)
        self.compiled = use_numba(engine)
        self.curv_sum = self.curv_n = None

    def add_curvature(self, idx, hn):
        """Add each neighbourhood's curvature vector (``hn`` (B, 3), nan rows: no fit) to
        the sums of its members (``idx`` (B, K)), in (neighbourhood, slot) order like
        everything else here (``np.add.at`` is sequential), so tiles get the same bits."""
        if self.curv_sum is None:
            self.curv_sum = np.zeros((len(self.den), 3))
            self.curv_n = np.zeros(len(self.den))
        if self.compiled:
            from .accumulate_numba import add_vectors

            add_vectors(idx, hn, self.curv_sum, self.curv_n)
            return
        ok = np.isfinite(hn).all(axis=1)
        idx, hn = idx[ok], hn[ok]
        k = idx.shape[1]
        np.add.at(self.curv_sum, idx.ravel(), np.repeat(hn, k, axis=0))
        np.add.at(self.curv_n, idx.ravel(), 1.0)

    def add(self, idx, centre, L, w2, flagged, fit=None, centre_gid=None, normal=None):
        """Add one batch of neighbourhoods.

        idx (B, K) member indices; centre (B, 3) the positions L is relative to;
        L (B, K, 3) estimates; w2 (B, K) squared weights; flagged (B, K) bool;
        fit, centre_gid, normal (B,), (B,), (B, 3): for the best-fit normals.
        """
        if self.compiled:
            from .accumulate_numba import add_batch

            add_batch(idx, centre, L, w2, flagged, self.num, self.den, self.n_out, self.n_mem)
        else:
            contrib = (L + centre[:, None, :]) * w2[..., None]
            flat = idx.ravel()
            np.add.at(self.num, flat, contrib.reshape(-1, 3))
            np.add.at(self.den, flat, w2.ravel())
            np.add.at(self.n_out, flat, flagged.ravel().astype(np.float64))
            np.add.at(self.n_mem, flat, 1.0)
        if self.best:
            self._keep_best(idx, fit, centre_gid, normal,
                            self.best_fit, self.best_gid, self.best_normal)
        if self.inner > 0:
            slots = max(1, int(np.ceil(self.inner * idx.shape[1])))
            self._keep_best(np.ascontiguousarray(idx[:, :slots]), fit, centre_gid, normal,
                            self.inner_fit, self.inner_gid, self.inner_normal)

    def _keep_best(self, idx, fit, centre_gid, normal, best_fit, best_gid, best_normal):
        """Each member of ``idx`` (B, K) keeps the best of its (fit, centre id) so far."""
        if self.compiled:
            from .accumulate_numba import keep_best

            keep_best(idx, fit, centre_gid, normal, best_fit, best_gid, best_normal)
            return
        k = idx.shape[1]
        _keep_best_numpy(idx.ravel(), np.repeat(fit, k), np.repeat(centre_gid, k),
                         np.repeat(normal, k, axis=0), best_fit, best_gid, best_normal)


def _best_arrays(m: int):
    return (np.full(m, np.inf), np.full(m, np.iinfo(np.int64).max, dtype=np.int64),
            np.full((m, 3), np.nan))


def _keep_best_numpy(member, fit, centre_gid, normal, best_fit, best_gid, best_normal):
    """For each member point keep the normal of its best-fitting neighbourhood so far.

    Candidates are (fit, centre's global id) pairs, compared lexicographically, so the
    choice does not depend on the order in which neighbourhoods arrive (tiles, chunks).
    """
    order = np.lexsort((centre_gid, fit, member))
    member, fit, centre_gid = member[order], fit[order], centre_gid[order]
    first = np.ones(len(member), dtype=bool)
    first[1:] = member[1:] != member[:-1]
    j, f, g = member[first], fit[first], centre_gid[first]
    better = (f < best_fit[j]) | ((f == best_fit[j]) & (g < best_gid[j]))
    j = j[better]
    best_fit[j] = f[better]
    best_gid[j] = g[better]
    best_normal[j] = normal[order[first][better]]
