"""Exact sums of float64 values, the same bits however the values are split into chunks.

A cloud's whole-cloud figures (the RMS radius behind ``scale='rms'``'s lambda) are sums
over every point. Summed in floating point they depend on the order and grouping of the
additions: the streaming run (:mod:`mrpca.worker.ingest`, file chunks) and the in-memory
one (:meth:`mrpca.core.CloudFrame.of`, one array) would then differ in the last bits,
and so would their results. :class:`ExactSum` keeps the sum exactly instead (each value
is an integer multiple of 2**-1074) and rounds once, when asked: any split of the same
values gives the same float, the correctly rounded sum.

Vectorised: each value is split into its exponent and two integer halves of its
mantissa, and the halves are added per exponent by ``np.bincount``, whose float64 sums
of integers below 2**27 stay exact for up to 2**26 values a call; the per-exponent
totals are folded into one Python integer.
"""

from __future__ import annotations

import numpy as np

__all__ = ["ExactSum", "CloudMoments"]

#: frexp exponents of finite float64 values lie in [-1073, 1024]
_E_MIN, _E_MAX = -1073, 1024
#: values per bincount call: 2**26 values of magnitude below 2**27 sum exactly in float64
_PIECE = 1 << 25
_LOW_BITS = 26
#: scale of the integer total: 2**(e - 53) >= 2**-_SHIFT for every exponent
_SHIFT = 53 - _E_MIN


class ExactSum:
    """The exact sum of every value added, in any number of calls; ``value()`` rounds it
    to the nearest float64 (ties to even). Values must be finite."""

    def __init__(self) -> None:
        self._total = 0  # the sum times 2**_SHIFT, an integer

    def add(self, values) -> ExactSum:
        v = np.ascontiguousarray(values, dtype=np.float64).ravel()
        for start in range(0, len(v), _PIECE):
            self._add(v[start:start + _PIECE])
        return self

    def _add(self, v: np.ndarray) -> None:
        if not len(v):
            return
        if not np.isfinite(v).all():
            raise ValueError("ExactSum: values must be finite")
        m, e = np.frexp(v)  # v = m * 2**e, 0.5 <= |m| < 1 (m = e = 0 for zeros)
        mant = np.ldexp(m, 53).astype(np.int64)  # exact: |mant| < 2**53
        hi = (mant >> _LOW_BITS).astype(np.float64)  # floor: mant = hi * 2**26 + lo
        lo = (mant & ((1 << _LOW_BITS) - 1)).astype(np.float64)
        slot = e.astype(np.intp) - _E_MIN
        n_slots = _E_MAX - _E_MIN + 1
        sum_hi = np.bincount(slot, weights=hi, minlength=n_slots)
        sum_lo = np.bincount(slot, weights=lo, minlength=n_slots)
        for s in np.flatnonzero((sum_hi != 0) | (sum_lo != 0)):
            part = (int(sum_hi[s]) << _LOW_BITS) + int(sum_lo[s])  # exact integers
            self._total += part << int(s)  # 2**(e - 53) * 2**_SHIFT = 2**(e - _E_MIN)

    def value(self) -> float:
        """The sum, correctly rounded to float64."""
        return self._total / (1 << _SHIFT)  # int / int: correctly rounded


class CloudMoments:
    """The sum of a cloud's coordinates and of their squared norms, exactly (see
    :class:`ExactSum`), fed with (M, 3) chunks in any split: what
    :meth:`mrpca.core.CloudFrame.from_moments` takes as ``sum_`` and ``sumsq``. Also
    the sum of the coordinates' outer products, in plain floating point (its last bits
    depend on the split; it feeds no figure of the run, only :meth:`covariance`'s test
    of whether the cloud has a surface at all)."""

    def __init__(self) -> None:
        self._axes = [ExactSum() for _ in range(3)]
        self._sq = ExactSum()
        self._outer = np.zeros((3, 3))
        self._n = 0

    def add(self, local) -> CloudMoments:
        xyz = np.asarray(local, dtype=np.float64)
        sq = np.zeros(len(xyz))
        for a, acc in enumerate(self._axes):
            col = xyz[:, a]
            acc.add(col)
            sq += col * col  # x*x + y*y + z*z in this order, point by point
        self._sq.add(sq)
        self._outer += xyz.T @ xyz
        self._n += len(xyz)
        return self

    def covariance(self) -> np.ndarray:
        """The (3, 3) covariance of every point added (the coordinates should be near
        the cloud's centre, as a local frame's are, so that it is not lost to
        cancellation)."""
        mean = self.sum_ / max(self._n, 1)
        return self._outer / max(self._n, 1) - np.outer(mean, mean)

    @property
    def sum_(self) -> np.ndarray:
        return np.array([acc.value() for acc in self._axes])

    @property
    def sumsq(self) -> float:
        return self._sq.value()
