"""Tile planning: balanced recursive median splits of the original coordinates.

A cloud of N points is cut into ``ceil(N / tile_points)`` tiles by recursive splits
along the longest axis of each node, at the quantile that gives the two children point
counts in proportion to the tiles they will hold (so the leaves are balanced by point
count, not by metres). ``split="2d"`` cuts only x and y (aerial scans: every tile spans
all z); ``"3d"`` cuts all three axes (objects); ``"auto"`` picks 2-D when the cloud's z
extent is under a quarter of its larger horizontal extent.

Ownership is half-open: a split at ``s`` gives ``x < s`` to the left child and ``x >= s``
to the right, and the root's faces are at +-inf, so every point (even one outside the
planning sample's box) is owned by exactly one tile. Every tile holds at least one
sample point, so no tile is empty.

The plan is computed from a sample when the cloud is streamed from a file (the
quantiles of a large sample are within a few per cent of the cloud's) and from every
point when the cloud is in memory.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from mrpca.core.errors import InvalidParameters

from .bounds import EVERYWHERE, Bounds

__all__ = ["Tile", "TilePlan", "plan_tiles", "choose_split", "check_split", "check_tile_points",
           "SPLITS"]

SPLITS = ("auto", "2d", "3d")

# z extent below this fraction of the larger x/y extent: the cloud is "aerial" (2-D split)
_FLAT = 0.25


@dataclass(frozen=True)
class Tile:
    """One tile of a plan: its index and the half-open region it owns."""

    index: int
    bounds: Bounds


@dataclass(frozen=True)
class TilePlan:
    """The tiles of a cloud and the split tree that assigns points to them.

    The tree is stored as flat arrays (node 0 is the root): ``axis[n]`` is the split
    axis of node ``n`` (-1 for a leaf), ``value[n]`` its split value, ``left[n]`` and
    ``right[n]`` its children, ``leaf_tile[n]`` the tile of a leaf.
    """

    tiles: tuple[Tile, ...]
    split: str
    axis: tuple[int, ...]
    value: tuple[float, ...]
    left: tuple[int, ...]
    right: tuple[int, ...]
    leaf_tile: tuple[int, ...]

    def __len__(self) -> int:
        return len(self.tiles)

    def assign(self, points: np.ndarray) -> np.ndarray:
        """Tile index of each point ((N, 3) in the plan's coordinates): (N,) intp."""
        axis = np.asarray(self.axis)
        value = np.asarray(self.value)
        left = np.asarray(self.left)
        right = np.asarray(self.right)
        node = np.zeros(len(points), dtype=np.intp)
        rows = np.arange(len(points))
        while True:
            inner = axis[node] >= 0
            if not inner.any():
                break
            ax = np.where(inner, axis[node], 0)
            go_right = points[rows, ax] >= value[node]
            node = np.where(inner, np.where(go_right, right[node], left[node]), node)
        return np.asarray(self.leaf_tile)[node]

    def to_dict(self) -> dict:
        return {"split": self.split, "axis": list(self.axis), "value": list(self.value),
                "left": list(self.left), "right": list(self.right),
                "leaf_tile": list(self.leaf_tile),
                "tiles": [t.bounds.to_list() for t in self.tiles]}

    @classmethod
    def from_dict(cls, d: dict) -> TilePlan:
        tiles = tuple(Tile(i, Bounds.from_list(b)) for i, b in enumerate(d["tiles"]))
        return cls(tiles=tiles, split=d["split"], axis=tuple(d["axis"]),
                   value=tuple(float(v) for v in d["value"]), left=tuple(d["left"]),
                   right=tuple(d["right"]), leaf_tile=tuple(d["leaf_tile"]))


def check_split(split) -> None:
    """Raise InvalidParameters unless ``split`` is one of :data:`SPLITS`."""
    if split not in SPLITS:
        raise InvalidParameters(f"split must be one of {', '.join(SPLITS)}, got {split!r}")


def check_tile_points(tile_points) -> None:
    """Raise InvalidParameters unless ``tile_points`` is an integer >= 1."""
    if isinstance(tile_points, bool) or not isinstance(tile_points, (int, np.integer)) \
            or tile_points < 1:
        raise InvalidParameters(f"tile_points must be an integer >= 1, got {tile_points!r}")


def choose_split(extent, split: str) -> str:
    """Resolve ``split`` ('auto', '2d' or '3d') for a cloud of bounding-box ``extent``."""
    check_split(split)
    if split != "auto":
        return split
    ex = np.asarray(extent, dtype=np.float64)
    return "2d" if ex[2] < _FLAT * max(ex[0], ex[1]) else "3d"


def _split_value(v: np.ndarray, frac: float) -> float | None:
    """A value s splitting the sorted ``v`` so that about ``frac`` of it is < s and both
    sides are non-empty; None when ``v`` is constant."""
    if v[0] == v[-1]:
        return None
    i = min(max(int(round(frac * len(v))), 1), len(v) - 1)
    s = v[i]
    if s == v[0]:  # many duplicates of the minimum: split just above them
        s = v[np.searchsorted(v, v[0], side="right")]
    return float(s)


def plan_tiles(sample: np.ndarray, n_points: int, tile_points: int,
               split: str = "auto") -> TilePlan:
    """Plan ``ceil(n_points / tile_points)`` balanced tiles from ``sample``.

    Parameters
    ----------
    sample : (S, 3) float64
        the cloud's points, or a uniform sample of them, in the coordinates the plan
        will assign.
    n_points : int
        the cloud's point count N (the sample may be smaller).
    tile_points : int
        target points per tile.
    split : {'auto', '2d', '3d'}

    Returns
    -------
    TilePlan
        fewer tiles than asked only when the sample cannot be split further
        (all remaining points identical on the allowed axes).
    """
    check_tile_points(tile_points)
    sample = np.asarray(sample, dtype=np.float64)
    split = choose_split(np.ptp(sample, axis=0), split)
    axes = [0, 1] if split == "2d" else [0, 1, 2]
    n_tiles = max(1, math.ceil(n_points / int(tile_points)))

    axis: list[int] = []
    value: list[float] = []
    left: list[int] = []
    right: list[int] = []
    leaf_tile: list[int] = []
    tiles: list[Tile] = []

    def new_node() -> int:
        for lst, v in ((axis, -1), (value, 0.0), (left, -1), (right, -1), (leaf_tile, -1)):
            lst.append(v)
        return len(axis) - 1

    # depth-first, left child first: neighbouring tiles get neighbouring indices
    root = new_node()
    stack = [(root, sample, n_tiles, EVERYWHERE)]
    while stack:
        node, pts, m, box = stack.pop()
        cut = None
        if m > 1 and len(pts) > 1:
            order = sorted(axes, key=lambda a: -np.ptp(pts[:, a]))
            for a in order:
                v = np.sort(pts[:, a])
                s = _split_value(v, (m // 2) / m)
                if s is not None:
                    cut = (a, s)
                    break
        if cut is None:
            leaf_tile[node] = len(tiles)
            tiles.append(Tile(len(tiles), box))
            continue
        a, s = cut
        lo_hi = list(box.hi)
        lo_hi[a] = s
        hi_lo = list(box.lo)
        hi_lo[a] = s
        mask = pts[:, a] < s
        # tile counts in proportion to the points each side got (duplicates on the
        # split value can make the sides unequal); a side with too few sample points
        # takes fewer tiles
        n_left = int(mask.sum())
        m_left = min(max(int(round(m * n_left / len(pts))), 1), m - 1, n_left)
        m_right = min(max(m - m_left, 1), len(pts) - n_left)
        ln, rn = new_node(), new_node()
        axis[node], value[node], left[node], right[node] = a, s, ln, rn
        stack.append((rn, pts[~mask], m_right, Bounds(tuple(hi_lo), box.hi)))
        stack.append((ln, pts[mask], m_left, Bounds(box.lo, tuple(lo_hi))))
    return TilePlan(tiles=tuple(tiles), split=split, axis=tuple(axis), value=tuple(value),
                    left=tuple(left), right=tuple(right), leaf_tile=tuple(leaf_tile))
