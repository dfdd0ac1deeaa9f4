"""Axis-aligned boxes: a small frozen value type and pure functions over it.

A :class:`Bounds` is the region a tile owns (half-open, ``lo <= p < hi``, outer faces at
+-inf so that every point of the cloud is owned exactly once) or the tight box around
some points (closed). The functions are vectorised over points, in the style of
``rasterio.windows``: they never mutate a box, they return a new one.

>>> b = Bounds((0.0, 0.0, 0.0), (1.0, 1.0, 1.0))
>>> grow(b, 0.5).lo
(-0.5, -0.5, -0.5)
>>> contains(b, np.array([[0.0, 0.5, 0.5], [1.0, 0.5, 0.5]])).tolist()
[True, False]
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = [
    "Bounds",
    "EVERYWHERE",
    "of_points",
    "grow",
    "contains",
    "within",
    "distance",
    "linf_distance",
    "intersects",
    "intersecting",
    "union",
]


@dataclass(frozen=True)
class Bounds:
    """A box ``[lo, hi)`` in 3-D; ``lo``/``hi`` may be -inf/+inf (unbounded faces)."""

    lo: tuple[float, float, float]
    hi: tuple[float, float, float]

    @property
    def lo_array(self) -> np.ndarray:
        return np.asarray(self.lo, dtype=np.float64)

    @property
    def hi_array(self) -> np.ndarray:
        return np.asarray(self.hi, dtype=np.float64)

    @property
    def is_empty(self) -> bool:
        return bool((self.hi_array < self.lo_array).any())

    def to_list(self) -> list[float]:
        """``[lo..., hi...]``: six floats, for JSON and arrays of boxes."""
        return [*self.lo, *self.hi]

    @classmethod
    def from_list(cls, v) -> Bounds:
        v = [float(x) for x in v]
        return cls(tuple(v[:3]), tuple(v[3:6]))


#: the whole space (the single tile of an unsplit cloud)
EVERYWHERE = Bounds((-np.inf,) * 3, (np.inf,) * 3)


def of_points(points: np.ndarray) -> Bounds:
    """The tight closed box of ``points`` ((N, 3), N >= 1)."""
    return Bounds(tuple(points.min(axis=0).tolist()), tuple(points.max(axis=0).tolist()))


def grow(b: Bounds, h) -> Bounds:
    """``b`` grown by ``h`` on every face, or face by face when ``h`` holds six widths
    ``[lo_x, lo_y, lo_z, hi_x, hi_y, hi_z]`` (infinite faces stay infinite)."""
    w = np.broadcast_to(np.asarray(h, dtype=np.float64).reshape(-1), (6,)) \
        if np.ndim(h) else np.full(6, float(h))
    return Bounds(tuple((b.lo_array - w[:3]).tolist()), tuple((b.hi_array + w[3:]).tolist()))


def contains(b: Bounds, points: np.ndarray) -> np.ndarray:
    """Half-open ownership test ``lo <= p < hi`` on every axis: (N,) bool."""
    return ((points >= b.lo_array) & (points < b.hi_array)).all(axis=1)


def within(b: Bounds, points: np.ndarray) -> np.ndarray:
    """Closed membership test ``lo <= p <= hi`` on every axis: (N,) bool."""
    return ((points >= b.lo_array) & (points <= b.hi_array)).all(axis=1)


def _gaps(b: Bounds, points: np.ndarray) -> np.ndarray:
    """Per-axis distance from each point to the closed box: (N, 3), 0 inside."""
    return np.maximum(np.maximum(b.lo_array - points, points - b.hi_array), 0.0)


def distance(b: Bounds, points: np.ndarray) -> np.ndarray:
    """Euclidean distance from each point to the closed box (0 inside): (N,)."""
    g = _gaps(b, points)
    return np.sqrt((g * g).sum(axis=1))


def linf_distance(b: Bounds, points: np.ndarray) -> np.ndarray:
    """Chebyshev distance to the closed box: the smallest ``h`` with the point in
    ``grow(b, h)`` (0 inside): (N,)."""
    return _gaps(b, points).max(axis=1)


def intersects(a: Bounds, b: Bounds) -> bool:
    """Whether the closed boxes ``a`` and ``b`` share at least one point."""
    return bool((a.lo_array <= b.hi_array).all() and (b.lo_array <= a.hi_array).all())


def intersecting(boxes: np.ndarray, b: Bounds) -> np.ndarray:
    """Which of many closed boxes (rows ``[lo..., hi...]`` of an (M, 6) array) share a
    point with ``b``: (M,) bool."""
    return ((boxes[:, :3] <= b.hi_array) & (b.lo_array <= boxes[:, 3:])).all(axis=1)


def union(boxes) -> Bounds:
    """The smallest box holding every box of ``boxes`` (an iterable, at least one)."""
    boxes = list(boxes)
    lo = np.min([b.lo for b in boxes], axis=0)
    hi = np.max([b.hi for b in boxes], axis=0)
    return Bounds(tuple(lo.tolist()), tuple(hi.tolist()))
