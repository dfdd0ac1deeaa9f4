"""Noise level and point spacing of a cloud, measured from a deterministic subsample.

The default parameters adapt to the cloud: the neighbourhood size K follows the ratio of
the noise sigma to the point spacing h (a noisy cloud needs wider neighbourhoods before a
plane fit averages the noise away; a clean one keeps them small so features stay sharp).

Both are measured on the whole cloud up to :data:`MAX_SAMPLE` points, beyond on whole
cells of it, about one in s (s such that the sample is about MAX_SAMPLE points; the cells
from :func:`patch_cells`, :func:`in_sample` picks them by a hash of their index), so that
the in-memory engine and a tiled run, which streams the file to collect those points,
measure exactly the same thing, and the sample's neighbourhoods (at centres in their
cells' cores, :data:`CORE`) are the cloud's own at any size:

* spacing: h = 1 / sqrt(rho), rho = K / (pi R_K^2) the surface density from the median
  K-th-neighbour radius at a scale wide enough to see the surface, not the noise slab;
* noise: the median over sample centres of the RMS distance of a neighbourhood to its PCA
  plane, sqrt(lambda_3 / K), at the smallest scale where the neighbourhood is flat (its
  radius at least :data:`FLATNESS` times that thickness). Curvature and creases inflate
  the thickness of some neighbourhoods; the median ignores them.

Where a cloud is sparse for its noise (thin parts only a few spacings across, noise near
the spacing), its neighbourhoods never look flat before they span whole parts and the
rule above reads the parts' thickness as noise. A second measurement holds the sample
against a flat noisy plane instead (:func:`flat_profile`, tabulated below): the ratio
sigma/h is read off the smallest scale whose thickness-to-radius ratio still depends on it,
and the **crossing** scale is where the cloud's median thickness first exceeds the flat
plane's by :data:`CROSSING_EXCESS`: past it, the surface's shape, not the noise, makes the
neighbourhoods thick. The automatic K stays below :data:`CROSSING_FRACTION` of it. On the
PU-Net protocol's chair (10K points, 1% noise) this is K = 20 instead of 128 (RMSE 7.06 ->
2.90 in 1e-3 d_bb), on fandisk at 1% K = 43 instead of 64 (2.85 -> 2.57 when it came in;
docs/algorithm.md, step 7).

Where the noise is as wide as the thin parts, the cloud looks like a flat noisy plane at
every scale and neither cap acts; but a neighbourhood wider than a leg or a slat is a
*needle* (its middle principal variance under :data:`NEEDLE_RATIO` of its largest), which
a surface patch never is. K stays below :data:`NEEDLE_FRACTION` of the scale from which
on :data:`NEEDLE_SHARE` of the neighbourhoods are needles: the PU-Net chair at 10K points and
2% noise K = 20 instead of 70 (RMSE 6.41 -> 3.98).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, replace

import numpy as np
from scipy.spatial import cKDTree

from .density import reference_density
from .errors import InvalidInput
from .interrupts import tree_query

__all__ = ["NoiseEstimate", "estimate_noise", "sample_stride", "in_sample", "cell_every",
           "patch_cells", "Cells", "cloud_sample", "distinct_positions", "auto_k",
           "auto_iterations", "facet_gain", "facet_density", "curved_surface",
           "flat_profile", "thin_parts", "MAX_SAMPLE"]

#: about this many points (one in sample_stride(n), picked by in_sample) are used for the
#: estimate, each distinct position once (whole cells hold more or fewer: 0.9-1.2 times
#: this on the terrain below; none over CELL_CAP x PATCH_POINTS points). Past it the
#: sample is whole cells of the cloud (:func:`patch_cells`), so that its neighbourhoods
#: are the cloud's own: a
#: sample of scattered points (one position in s) is s times sparser, its smallest scale
#: (16 sample points) covers 16 x s points of the cloud, and once that patch is wide
#: enough to see the terrain's relief the "noise" is the relief. On the synthetic aerial
#: terrain of benchmarks/scale.py scattered samples of a 1e8- and a 1e9-point cloud (s 100
#: and 1000) measured sigma 0.057 and 2.5 (true 0.05, 0.044 on the whole cloud) and chose K
#: 30 and 400 (30 on the whole cloud); whole cells measure 0.044 and K 30 at both sizes
#: (``python -m benchmarks.scale --noise-sample --n 1e8 --n 1e9``).
MAX_SAMPLE = 1_000_000
#: at most this many of them serve as neighbourhood centres
MAX_CENTRES = 6_000
#: past MAX_SAMPLE points, the sample is whole cells (cubes) of the cloud, about one in
#: the stride, each holding about this many of the cloud's distinct points where a surface
#: crosses it: the widest neighbourhood (SCALES[-1] points) then has a radius r of about
#: 0.1 of the cell's side L (the cells are centred on the bounding box's centre, so a
#: cloud thinner than a cell along an axis lies mid-cell along it)
PATCH_POINTS = 16_384
#: the cells' side is read off about CELL_SAMPLE distinct positions, picked by a hash of
#: the position (cell_every: one in every ceil(n / CELL_SAMPLE), but at least one in
#: CELL_CAP x PATCH_POINTS / 16, so that a crowded cell shows as 16 of them or more:
#: 2.4M positions at 1e10 points)
CELL_SAMPLE = 200_000
#: ... from their median distance to the CELL_K-th nearest of them
CELL_K = 16
#: a cell that those positions say holds more than CELL_CAP x PATCH_POINTS distinct
#: points is split in sub-cells (a terrestrial scan's cells by the scanner: the sample
#: stays near MAX_SAMPLE points however unevenly the cloud is spread), at most
#: 2^MAX_LEVEL a side
CELL_CAP = 4
MAX_LEVEL = 12
#: the sample's centres are the points at least CORE x L from their (sub-)cell's faces
#: in cells holding at least PATCH_POINTS / 4 of the sample (there the widest
#: neighbourhood's radius is under CORE x L on a surface, so its neighbourhoods are the
#: cloud's; (1 - 2 CORE)^2 = 0.36 of a flat patch mid-cell), all its points where fewer
#: than MIN_INSIDE are such (the cloud spread too unevenly for its cells: neighbourhoods
#: cut by their cell's faces among them, the estimate approximate)
CORE = 0.2
MIN_INSIDE = 500
#: neighbourhood scales tried, smallest first
SCALES = (16, 32, 64, 128, 256, 512)
#: a neighbourhood is flat when its radius is at least this many times its thickness
FLATNESS = 4.0
#: K = K_REF * (sigma / h) ** K_EXPONENT, clipped to [K_MIN, K_MAX] (docs/algorithm.md)
K_REF, K_EXPONENT, K_MIN, K_MAX = 100.0, 0.85, 20, 400
#: ... but where the flat-plane crossing comes so early that its cap asks for at most half
#: of K_MIN (sparse clouds with thin parts), K may go down to the smallest scale the
#: estimate measures (docs/algorithm.md, step 7)
THIN_K_MIN = SCALES[0]
#: the scales of the flat-plane comparison (those of the table below)
MODEL_SCALES = (8, 16, 32, 64, 128, 256, 512)
#: sigma/h is read at the first scale where d log(t/R) / d log(sigma/h) is at least this
#: (at smaller scales a noisy neighbourhood is a ball whatever the noise: t/R saturates)
MIN_SENSITIVITY = 0.3
#: the crossing: the cloud's median thickness this many times the flat plane's
CROSSING_EXCESS = 1.25
#: the automatic K is at most this fraction of the crossing scale (full-cloud points)
CROSSING_FRACTION = 0.2
#: ... and at most this fraction of the feature scale, where the spread of the
#: neighbourhoods' thickness is narrowest (docs/algorithm.md, step 7)
FEATURE_FRACTION = 0.75
#: a neighbourhood is a needle (a strip, a leg, a rod: no plane to fit) when its middle
#: principal variance is below this fraction of its largest
NEEDLE_RATIO = 0.3
#: the needle scale: where this share of the neighbourhoods are needles (at scales past
#: the smallest, whose 16 points are too few to tell)
NEEDLE_SHARE = 0.05
#: ... and the automatic K is at most this fraction of it (docs/algorithm.md, step 7)
NEEDLE_FRACTION = 0.4
#: the facet statistic: how many more of the centres' PCA normals (at the automatic K)
#: lie within this angle of a centre's normal, either sign, than a uniform spread of
#: normals would put there (the median over centres)
FACET_CAP_DEG = 3.0
#: at or below this density the cloud is read as curved (organic meshes, the sphere,
#: the CAD parts: 1.0-2.2 on the benchmark table) and K is left as the caps give it ...
FACET_LOW = 2.5
#: ... from this density on (flat faces make up the cloud: the planes, 28-108) K is
#: FACET_GAIN times more, and between the two the gain grows with log density (the
#: polyhedra, 2.5-10): flat faces want wider fits than the noise law and the feature
#: cap, set as compromises with curved surfaces, give them (docs/algorithm.md, step 7)
FACET_HIGH = 25.0
FACET_GAIN = 1.5
#: at or below this density the curved similarity and the own normals are used
#: (similarity / normal_source 'auto'): below FACET_LOW, for the polyhedron nearest to
#: it, the PU-Net icosahedron at 2% noise, measures 2.48 and its creases lose to the own
#: normals (RMSE 3.33 -> 5.54), while the CAD parts reach 2.04 (fandisk, 10K points)
CURVED_MAX = 2.3
#: the statistic needs this many centres (below it, one shared normal already reads as a
#: face: the median share moves in steps of 1 / centres) and neighbourhoods of at most
#: half the sample (else every centre's holds nearly the same points); else it is 0
FACET_MIN_CENTRES = 300
#: outer iterations for iterations='auto': ITERATIONS, and FACET_ITERATIONS where the
#: facet gain applies (flat faces and creases keep gaining from further iterations where
#: curved surfaces lose shape to them; docs/algorithm.md, step 7)
ITERATIONS, FACET_ITERATIONS = 6, 8
#: ... and THIN_ITERATIONS on a cloud without the facet gain whose neighbourhoods turn
#: into needles past some scale (``needle_k``: thin parts, legs and slats a few noise
#: widths across), where each further iteration pulls the two sides of a part towards
#: its mid-surface (docs/algorithm.md, step 7); only where the facet statistic read a
#: surface (a cloud of needles alone, a wire, or one too small for the statistic keeps
#: ITERATIONS)
THIN_ITERATIONS = 4

# The flat noisy plane, h = 1: points uniform on a plane (200K, density 1), Gaussian noise
# of the ratio's sigma along the normal; medians over 8000 centres away from the border of
# the RMS thickness sqrt(lambda_3) and of the distance to the K-th neighbour, for K in
# MODEL_SCALES. Made by flat_profile(ratio) (tests/test_noise_estimate.py checks it).
_FLAT_RATIOS = (
    0, 0.025, 0.0315, 0.0397, 0.05, 0.0629, 0.0793, 0.0998, 0.1257, 0.1584, 0.1995, 0.2513,
    0.3165, 0.3986, 0.5021, 0.6325, 0.7966, 1.0034, 1.2638, 1.5919, 2.0051, 2.5255, 3.1811,
    4.0068, 5.0468, 6.3568, 8.0068, 10.0851, 12.7028, 16,
)
_FLAT_THICKNESS = (  # median RMS thickness / h, one row per ratio, one column per scale
    (0, 0, 0, 0, 0, 0, 0),
    (0.01934, 0.02213, 0.02352, 0.02426, 0.02461, 0.02479, 0.02488),
    (0.0242, 0.02786, 0.02962, 0.03063, 0.03107, 0.03131, 0.03142),
    (0.03044, 0.03513, 0.03745, 0.03849, 0.03911, 0.03935, 0.03951),
    (0.03813, 0.04414, 0.04703, 0.04856, 0.04924, 0.04968, 0.04984),
    (0.04855, 0.05576, 0.05948, 0.06119, 0.06205, 0.0625, 0.06274),
    (0.06148, 0.07047, 0.07498, 0.07731, 0.07849, 0.07911, 0.07924),
    (0.07655, 0.08789, 0.09412, 0.09713, 0.09844, 0.0991, 0.09954),
    (0.09605, 0.111, 0.1187, 0.1221, 0.1241, 0.125, 0.1254),
    (0.1197, 0.1392, 0.1486, 0.1531, 0.1556, 0.1568, 0.1575),
    (0.1494, 0.1743, 0.1866, 0.1926, 0.1957, 0.1973, 0.1979),
    (0.185, 0.2194, 0.2356, 0.2445, 0.2484, 0.2503, 0.2511),
    (0.226, 0.2732, 0.296, 0.3063, 0.312, 0.3146, 0.3162),
    (0.2742, 0.3397, 0.3695, 0.3843, 0.3916, 0.3952, 0.3968),
    (0.3175, 0.415, 0.4609, 0.4821, 0.4926, 0.4979, 0.501),
    (0.3654, 0.499, 0.5681, 0.6013, 0.6165, 0.6247, 0.6284),
    (0.4076, 0.5875, 0.6926, 0.7467, 0.7742, 0.7855, 0.7911),
    (0.4491, 0.675, 0.8346, 0.9215, 0.9657, 0.9871, 0.9969),
    (0.4913, 0.7559, 0.9698, 1.11, 1.193, 1.23, 1.248),
    (0.5336, 0.8373, 1.111, 1.324, 1.462, 1.533, 1.565),
    (0.5783, 0.9127, 1.242, 1.522, 1.736, 1.871, 1.941),
    (0.6372, 1.007, 1.388, 1.751, 2.051, 2.284, 2.418),
    (0.6773, 1.084, 1.518, 1.96, 2.359, 2.7, 2.936),
    (0.7396, 1.187, 1.67, 2.186, 2.686, 3.152, 3.539),
    (0.7986, 1.292, 1.817, 2.413, 3.022, 3.609, 4.16),
    (0.8599, 1.392, 1.976, 2.632, 3.357, 4.081, 4.793),
    (0.9232, 1.51, 2.143, 2.871, 3.702, 4.579, 5.469),
    (1.015, 1.629, 2.319, 3.102, 4.028, 5.07, 6.147),
    (1.093, 1.759, 2.512, 3.362, 4.379, 5.567, 6.869),
    (1.169, 1.903, 2.7, 3.635, 4.739, 6.063, 7.575),
)
_FLAT_RADIUS = (  # median K-th neighbour distance / h
    (1.557, 2.232, 3.17, 4.503, 6.37, 9.017, 12.75),
    (1.565, 2.232, 3.175, 4.5, 6.364, 9.015, 12.76),
    (1.566, 2.238, 3.178, 4.505, 6.371, 9.018, 12.77),
    (1.564, 2.235, 3.179, 4.503, 6.367, 9.014, 12.75),
    (1.571, 2.234, 3.175, 4.498, 6.368, 9.016, 12.76),
    (1.563, 2.24, 3.179, 4.503, 6.378, 9.024, 12.76),
    (1.574, 2.246, 3.187, 4.516, 6.386, 9.039, 12.78),
    (1.565, 2.231, 3.172, 4.5, 6.369, 9.014, 12.75),
    (1.571, 2.237, 3.173, 4.499, 6.378, 9.023, 12.76),
    (1.585, 2.246, 3.185, 4.509, 6.381, 9.017, 12.76),
    (1.585, 2.25, 3.185, 4.501, 6.375, 9.021, 12.75),
    (1.606, 2.264, 3.191, 4.507, 6.382, 9.026, 12.76),
    (1.626, 2.28, 3.205, 4.524, 6.389, 9.036, 12.77),
    (1.66, 2.304, 3.222, 4.543, 6.397, 9.042, 12.78),
    (1.719, 2.348, 3.261, 4.571, 6.431, 9.055, 12.78),
    (1.783, 2.404, 3.298, 4.589, 6.44, 9.061, 12.79),
    (1.875, 2.484, 3.363, 4.639, 6.475, 9.092, 12.81),
    (1.988, 2.6, 3.467, 4.721, 6.537, 9.149, 12.86),
    (2.111, 2.73, 3.592, 4.821, 6.616, 9.198, 12.89),
    (2.247, 2.885, 3.751, 4.969, 6.733, 9.291, 12.96),
    (2.38, 3.049, 3.94, 5.159, 6.886, 9.402, 13.04),
    (2.587, 3.285, 4.198, 5.424, 7.139, 9.61, 13.2),
    (2.75, 3.487, 4.446, 5.705, 7.429, 9.877, 13.42),
    (2.971, 3.769, 4.772, 6.083, 7.828, 10.25, 13.71),
    (3.208, 4.051, 5.124, 6.5, 8.319, 10.76, 14.2),
    (3.452, 4.357, 5.487, 6.943, 8.828, 11.35, 14.79),
    (3.715, 4.684, 5.91, 7.464, 9.455, 12.07, 15.58),
    (4.02, 5.058, 6.343, 7.991, 10.11, 12.86, 16.48),
    (4.341, 5.461, 6.857, 8.627, 10.88, 13.79, 17.57),
    (4.663, 5.87, 7.37, 9.256, 11.67, 14.76, 18.75),
)


@dataclass(frozen=True)
class NoiseEstimate:
    """What :func:`estimate_noise` measured."""

    sigma: float      # noise standard deviation across the surface (same units as points)
    spacing: float    # mean point spacing h of the full cloud
    scale_k: int      # subsample neighbourhood size at which the surface looked flat
    sample: int       # points in the subsample
    stride: int       # about one point in stride was sampled (in_sample)
    feature_k: int = 0  # full-cloud K where the thickness spread is narrowest: beyond
    #                     it features, not noise, thicken neighbourhoods (0: none seen)
    model_sigma: float = 0.0    # sigma read against the flat noisy plane (module docstring)
    model_spacing: float = 0.0  # h read the same way (full cloud)
    crossing_k: int = 0  # full-cloud K where the cloud stops looking flat (0: not seen)
    needle_k: int = 0    # full-cloud K where NEEDLE_SHARE of the neighbourhoods are
    #                      needles: thin parts narrower than the disk (0: not seen)
    facet_density: float = 0.0  # the facet statistic (FACET_CAP_DEG; 0: not measured)
    copies: float = 1.0  # median sample points per distinct position (exact duplicates);
    #                      the counts above (the K's, spacing) are the distinct points'
    cell: float = 0.0    # side of the cells the sample holds whole (0: every point or
    #                      scattered points; patch_cells)
    density: float = 0.0  # the cloud's median in-plane density where it varies past
    #                       mrpca.core.density.SPREAD_GATE, else 0 (reference_density)

    @property
    def ratio(self) -> float:
        return self.sigma / self.spacing if self.spacing > 0 else 0.0

    @property
    def measured_sigma(self) -> float:
        """The noise the automatic boundary_blur and curvature_sigma use: the flat-plane
        reading where there is one, else the first rule's."""
        return self.model_sigma or self.sigma

    def to_dict(self) -> dict:
        return asdict(self)


def sample_stride(n: int) -> int:
    """The stride s of the subsample for a cloud of n points: it holds about one point in
    s (:func:`in_sample`)."""
    return max(1, -(-n // MAX_SAMPLE))


_GOLDEN = np.uint64(0x9E3779B97F4A7C15)


def _mix64(z: np.ndarray) -> np.ndarray:
    """splitmix64's finaliser, elementwise on uint64 (wrapping arithmetic)."""
    z = (z ^ (z >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
    z = (z ^ (z >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
    return z ^ (z >> np.uint64(31))


def cell_every(n: int) -> int:
    """The stride of the positions :func:`patch_cells` reads from a cloud of n points
    (``in_sample(points, cell_every(n))``, on the coordinates as given: a streamed file
    picks them chunk by chunk before it knows its frame): about CELL_SAMPLE positions,
    more past 8e8 points (see CELL_SAMPLE)."""
    return max(1, min(-(-int(n) // CELL_SAMPLE), CELL_CAP * PATCH_POINTS // 16))


@dataclass(frozen=True)
class Cells:
    """The cells the noise sample holds whole: their side (0: none, the sample is
    scattered positions), and the crowded ones split in 2^level sub-cells a side
    (``crowded``: (hash of the cell's index, level) pairs, sorted by hash)."""

    side: float = 0.0
    crowded: tuple[tuple[int, int], ...] = ()


def patch_cells(rows: np.ndarray, every: int, lower, upper) -> Cells:
    """The cells of the noise sample of a cloud past :data:`MAX_SAMPLE` points
    (:func:`in_sample`), from ``rows``, the positions ``in_sample(points, every)`` picks
    (``every`` = :func:`cell_every`), in the local frame, and the bounding box: cells
    that a surface crosses hold about :data:`PATCH_POINTS` of its distinct points, the
    surface density rho = CELL_K / (pi r^2) x every, r the distinct positions' median
    distance to their :data:`CELL_K`-th nearest; but small enough that a cloud filling
    its box would hold at most 2 x PATCH_POINTS a cell (a cloud that fills a volume: its
    density read as a surface's made a few huge cells, eight for a cube). A cell the
    rows put over :data:`CELL_CAP` x PATCH_POINTS is split in 2^level sub-cells a side,
    level the least that leaves none of them over that (a terrestrial scan's cells by
    the scanner: picked whole, one would make the sample many times MAX_SAMPLE; its
    sub-cells are picked one in the stride as the cells are, so the sample stays near
    MAX_SAMPLE points and holds the crowded parts as often as the rest); where none up
    to :data:`MAX_LEVEL` does (a cluster of near-copies of one position), the cell is
    left out (level -1). No cells (side
    0: the sample is then scattered positions) where the rows have no such distance."""
    distinct = np.unique(np.asarray(rows, dtype=np.float64).reshape(-1, 3), axis=0)
    if len(distinct) <= CELL_K:  # (sorted: the same cells in any order of the points)
        return Cells()
    step = max(1, -(-len(distinct) // (4 * MAX_CENTRES)))
    d, _ = tree_query(cKDTree(distinct), distinct[::step], k=CELL_K + 1, workers=-1)
    r = float(np.median(d[:, -1]))
    if not r > 0:
        return Cells()
    side = math.sqrt(PATCH_POINTS * math.pi * r * r / (CELL_K * every))
    extent = np.asarray(upper, dtype=np.float64) - np.asarray(lower, dtype=np.float64)
    # a cloud filling its box would hold at most 2 PATCH_POINTS a cell (2: a surface
    # that spans its box, a square terrain, stays a little under the bound)
    wanted = len(distinct) * every / (2 * PATCH_POINTS)
    while float(np.prod(np.maximum(extent / side, 1.0))) < wanted:
        side *= 0.9
    cap = CELL_CAP * PATCH_POINTS / every  # in rows
    index, inverse, count = np.unique(_cell_index(distinct, side), axis=0,
                                      return_inverse=True, return_counts=True)
    inverse = inverse.reshape(-1)
    full = np.flatnonzero(count > cap)
    level = np.full(len(index), -1, dtype=np.int64)  # -1: over the cap at every level
    # the crowded cells' rows, each level for all of them at once, until no sub-cell of
    # a cell is over the cap
    rows = np.flatnonzero(np.isin(inverse, full))
    for j in range(1, MAX_LEVEL + 1):
        if not len(rows):
            break
        parent = inverse[rows]
        sub = _cell_index(distinct[rows], side, j)
        _, first, per = np.unique(np.column_stack([parent, sub]), axis=0,
                                  return_index=True, return_counts=True)
        worst = np.zeros(len(index), dtype=np.int64)
        np.maximum.at(worst, parent[first], per)
        done = np.intersect1d(full[worst[full] <= cap], parent)
        level[done] = j
        rows = rows[~np.isin(parent, done)]
    hashes = _hash_rows(index[full].view(np.uint64))
    crowded = sorted(zip((int(h) for h in hashes), (int(v) for v in level[full]),
                         strict=True))
    return Cells(side=side, crowded=tuple(crowded))


def _hash_rows(words: np.ndarray) -> np.ndarray:
    """A 64-bit hash of each row of (m, 3) uint64 words."""
    h = np.full(len(words), _GOLDEN)
    with np.errstate(over="ignore"):
        for axis in range(3):
            h = _mix64(h ^ words[:, axis]) + _GOLDEN
    return h


def _unit(local: np.ndarray, side: float, level=0) -> np.ndarray:
    """``local`` in units of the (sub-)cells of side ``side`` / 2^``level`` (a scalar or
    one per row, (m, 1)), from the lower corner of the cell of side ``side`` centred on
    the origin (the bounding box's centre: a cloud thinner than a cell along an axis lies
    mid-cell along it, not on a face); its floor is the (sub-)cell's index, and a
    sub-cell lies in the cell of the floor of ``_unit(local, side)`` (the power of two
    is exact)."""
    return np.ldexp(np.asarray(local, dtype=np.float64) / side + 0.5, level)


def _cell_index(local: np.ndarray, side: float, level=0) -> np.ndarray:
    """The (m, 3) integer index of the (sub-)cells (:func:`_unit`) ``local`` lie in."""
    return np.floor(_unit(local, side, level)).astype(np.int64)


def _cells_of(local: np.ndarray, cells: Cells
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(hash, position, out) of the (sub-)cell each row of ``local`` lies in: the hash
    picks it (:func:`in_sample`), the position is in units of its side from its lower
    corner (each coordinate in [0, 1): how far from its faces), out is where the cell
    is left out (crowded at every level)."""
    u = _unit(local, cells.side)
    index = np.floor(u).astype(np.int64)
    h = _hash_rows(index.view(np.uint64))
    pos = u - index
    out = np.zeros(len(h), dtype=bool)
    if cells.crowded:
        keys = np.array([c[0] for c in cells.crowded], dtype=np.uint64)
        at = np.minimum(np.searchsorted(keys, h), len(keys) - 1)
        rows = np.flatnonzero(keys[at] == h)
        level = np.array([c[1] for c in cells.crowded], dtype=np.int64)[at[rows]]
        out[rows[level < 0]] = True
        rows, level = rows[level >= 0], level[level >= 0]
        if len(rows):
            sub_u = np.ldexp(u[rows], level[:, None])  # _unit at the rows' levels
            sub = np.floor(sub_u).astype(np.int64)
            with np.errstate(over="ignore"):
                h[rows] = _mix64(_hash_rows(sub.view(np.uint64))
                                 ^ level.astype(np.uint64)) + _GOLDEN
            pos[rows] = sub_u - sub
    return h, pos, out


def in_sample(local: np.ndarray, stride: int, cells: Cells | None = None) -> np.ndarray:
    """Which rows of ``local`` ((m, 3), positions relative to the bounding-box centre) the
    noise subsample holds: all where ``stride`` is 1; else, with ``cells`` (the cloud's
    :func:`patch_cells`), the points of the (sub-)cells whose hash is 0 modulo
    ``stride`` (about one in ``stride``, each whole: the sample's neighbourhoods are the
    cloud's); without them, the points whose position's bits hash to 0 modulo ``stride``
    (about one in ``stride``, scattered). Either is a function of the position alone, so
    that a chunk of a streamed file picks what the whole cloud in memory picks, and a
    position stored several times is in the sample with all its copies or not at all:
    :func:`estimate_noise` counts exact duplicates on any cloud, whatever ids the copies
    have (a sample of every s-th id saw a copy only where both ids were multiples of s,
    so a cloud of every point twice, copies side by side, read as having none)."""
    if stride <= 1:
        return np.ones(len(local), dtype=bool)
    if cells is not None and cells.side > 0:
        h, _, out = _cells_of(local, cells)
        return (h % np.uint64(stride) == 0) & ~out
    # + 0.0: -0.0 and 0.0 are one position
    bits = (np.ascontiguousarray(local, dtype=np.float64) + 0.0).view(np.uint64)
    return _hash_rows(bits) % np.uint64(stride) == 0


def cloud_sample(points: np.ndarray, local: np.ndarray, lower, upper
                 ) -> tuple[np.ndarray, Cells | None]:
    """(which rows are in the noise sample, its cells) of an in-memory cloud: ``points``
    as given, ``local`` the same relative to the bounding box's centre, and the box. Up
    to MAX_SAMPLE points every row and no cells; beyond, the cells read off the positions
    ``in_sample(points, cell_every(n))`` picks, and :func:`in_sample` with them (what a
    streamed file collects chunk by chunk, :mod:`mrpca.worker.ingest`)."""
    n = len(points)
    stride = sample_stride(n)
    cells = None
    if stride > 1:
        every = cell_every(n)
        cells = patch_cells(local[in_sample(points, every)], every, lower, upper)
    return in_sample(local, stride, cells), cells


def auto_k(est: NoiseEstimate, n: int) -> int:
    """The neighbourhood size for a measured noise-to-spacing ratio, no larger than
    :data:`FEATURE_FRACTION` of the scale at which the cloud's features start to show
    (``feature_k``), :data:`CROSSING_FRACTION` of the scale where it stops looking like
    a flat noisy plane (``crossing_k``) and :data:`NEEDLE_FRACTION` of the scale where
    its thin parts make needles of the neighbourhoods (``needle_k``); then at least
    K_MIN (THIN_K_MIN where the crossing comes that early), times :func:`facet_gain`
    where the normals say the cloud is made of flat faces, at most K_MAX; times the
    ``copies`` of each position where the cloud holds exact duplicates; at most n (the
    whole cloud)."""
    k = K_REF * est.ratio ** K_EXPONENT
    if est.feature_k:
        k = min(k, FEATURE_FRACTION * est.feature_k)
    if est.crossing_k:
        k = min(k, CROSSING_FRACTION * est.crossing_k)
    if est.needle_k:
        k = min(k, NEEDLE_FRACTION * est.needle_k)
    floor = K_MIN
    if est.crossing_k and CROSSING_FRACTION * est.crossing_k <= K_MIN / 2:
        floor = THIN_K_MIN
    k = max(round(k), floor)
    gain = facet_gain(est.facet_density)
    if gain > 1.0:
        k = round(k * gain)
    k = min(k, K_MAX)
    if est.copies > 1.0:
        k = round(k * est.copies)
    return int(min(k, n))


def auto_iterations(est: NoiseEstimate) -> int:
    """The outer iteration count: :data:`FACET_ITERATIONS` where :func:`facet_gain`
    widens K, else :data:`THIN_ITERATIONS` where the cloud has thin parts (a needle
    scale), else :data:`ITERATIONS`."""
    if facet_gain(est.facet_density) > 1.0:
        return FACET_ITERATIONS
    return THIN_ITERATIONS if thin_parts(est) else ITERATIONS


def thin_parts(est: NoiseEstimate) -> bool:
    """Whether the cloud has thin parts: a needle scale (``needle_k``) on a cloud whose
    facet statistic does not widen K (legs and slats a few noise widths thick; it sets
    the iteration count, :func:`auto_iterations`, and turns the two-sides test on,
    :func:`mrpca.core.sides.auto_side_gate`)."""
    return (bool(est.needle_k) and est.facet_density > 0
            and not facet_gain(est.facet_density) > 1.0)


def curved_surface(est: NoiseEstimate) -> bool:
    """Whether the facet statistic says the cloud is curved surfaces rather than flat
    faces (at most :data:`CURVED_MAX`, or no statistic): such clouds get the curved
    similarity, sigma_theta 20 and their own normals, the others eq. (2) as written, 15
    and best-fit normals (``mrpca.core.mrpca.WEIGHTING``; docs/algorithm.md, step 12)."""
    return not est.facet_density > CURVED_MAX


def facet_gain(density: float) -> float:
    """The factor on K for a facet statistic ``density``: 1 up to :data:`FACET_LOW`,
    :data:`FACET_GAIN` from :data:`FACET_HIGH`, linear in log density between."""
    if not density > FACET_LOW:
        return 1.0
    t = min(math.log(density / FACET_LOW) / math.log(FACET_HIGH / FACET_LOW), 1.0)
    return 1.0 + (FACET_GAIN - 1.0) * t


def facet_density(nbr: np.ndarray, k: int) -> float:
    """The facet statistic of the neighbourhoods ``nbr`` (C, >=k, 3), each centre first:
    the median over centres of the share of the others' PCA normals (of the first k
    points) within :data:`FACET_CAP_DEG` of its own, either sign, over the share a
    uniform spread of normals puts there. About 1 on smooth curved surfaces, the share of
    its face over the cap's share on a polyhedron (docs/algorithm.md, step 7)."""
    k = min(max(int(k), 3), nbr.shape[1])
    if len(nbr) < FACET_MIN_CENTRES or k > len(nbr) / 2:
        return 0.0
    Y = nbr[:, :k]
    Yo = Y - Y.mean(axis=1, keepdims=True)
    ev, vec = np.linalg.eigh(np.einsum("cki,ckj->cij", Yo, Yo))
    # no plane, no normal: point clusters and needles (duplicates, wires) are left out
    normal = vec[ev[:, 1] > 1e-9 * ev[:, 2], :, 0]
    if len(normal) < FACET_MIN_CENTRES:
        return 0.0
    chord = 2.0 * math.sin(math.radians(FACET_CAP_DEG) / 2.0)
    count = cKDTree(np.vstack([normal, -normal])).query_ball_point(
        normal, chord, return_length=True)
    share = float(np.median(count - 1)) / (len(normal) - 1)
    return share / (1.0 - math.cos(math.radians(FACET_CAP_DEG)))


def distinct_positions(points: np.ndarray, counts: np.ndarray | None = None
                       ) -> tuple[np.ndarray, np.ndarray]:
    """(positions, counts): the distinct rows of ``points`` in the order they first occur,
    and how many times each occurs (each row counting ``counts[i]`` times where given:
    the distinct positions of chunks, merged)."""
    points = np.ascontiguousarray(points, dtype=np.float64)
    _, first, inverse = np.unique(points, axis=0, return_index=True, return_inverse=True)
    inverse = inverse.reshape(-1)
    total = np.bincount(inverse, weights=counts).astype(np.int64) if counts is not None \
        else np.bincount(inverse)
    order = np.argsort(first, kind="stable")
    return points[first[order]], total[order]


def estimate_noise(sample: np.ndarray, n_total: int, counts: np.ndarray | None = None,
                   cells: Cells | None = None) -> NoiseEstimate:
    """Measure noise and spacing on the subsample (the points :func:`in_sample` picks, in
    id order).

    Exact duplicates (a point stored twice: merged scans, a re-export) are measured once:
    the estimate is the distinct positions', and ``copies`` (the median count of points
    per distinct position of the sample) widens the automatic K by as much
    (:func:`auto_k`), so that a cloud of every point twice gets the neighbourhoods of the
    cloud once (its spacing read from the duplicates would be about zero, its noise
    half), while a few positions repeated many times widen nothing. The sample holds a
    position with all its copies or not at all (:func:`in_sample`), so its counts are
    the cloud's, and the cloud holds about ``stride`` times its distinct positions
    (however many copies one of them has: one position stored a million times is one
    position, in the sample or not).

    Parameters
    ----------
    sample : (S, 3) float64
        the subsample, in the cloud's local frame.
    n_total : int
        the number of points in the whole cloud.
    counts : (S,) int, optional
        the sample given as positions with counts (as a streamed file collects it: each
        chunk's :func:`distinct_positions`; a position in several rows is merged here);
        by default the rows are the sample's points, copies included.
    cells : Cells, optional
        the cells the sample holds whole (``in_sample(..., cells)``, past
        :data:`MAX_SAMPLE` points): its neighbourhoods are the cloud's, measured as they
        are (at centres in the cores of well-filled cells, :func:`_centres`); without
        them the sample is the whole cloud, or scattered positions standing for
        ``stride`` points each.

    Raises
    ------
    InvalidInput
        where a sample past MAX_SAMPLE points (cells or scattered positions) holds too
        few distinct points to measure (a cloud spread too unevenly for the automatic
        parameters).
    """
    sample = np.ascontiguousarray(sample, dtype=np.float64)
    stride = sample_stride(n_total)
    distinct, counts = distinct_positions(sample, counts)
    est = _estimate_distinct(distinct, counts, n_total, stride, cells)
    # the density the cloud's points have: copies included, and a scattered sample's
    # one in stride made up (a sample of whole cells holds the cloud's own)
    scale = est.copies * (stride if stride > 1 and not est.cell else 1)
    return replace(est, density=reference_density(distinct) * scale)


def _estimate_distinct(distinct: np.ndarray, counts: np.ndarray, n_total: int, stride: int,
                       cells: Cells | None) -> NoiseEstimate:
    """:func:`estimate_noise` of the sample's distinct positions and their counts."""
    if (counts == 1).all() and stride == 1:
        return _estimate(distinct, n_total, stride)
    if len(distinct) <= SCALES[-1] and stride > 1:
        what = f"whole cells of side {cells.side:.6g}" if cells and cells.side > 0 \
            else "scattered positions"
        raise InvalidInput(
            f"the noise estimate's sample of this cloud ({n_total} points: {what}, about "
            f"one in {stride}) holds only {len(distinct)} distinct points: the cloud is "
            "spread too unevenly for the automatic parameters; give a value to every "
            "parameter left at 'auto'")
    copies = float(np.median(counts))
    if cells is not None and cells.side > 0 and stride > 1:
        # whole cells: the cloud's density, its neighbourhoods at its own scales
        return replace(_estimate(distinct, len(distinct), 1, cells), stride=stride,
                       copies=copies, cell=float(cells.side))
    # the cloud's distinct positions: all of them in the sample up to MAX_SAMPLE points,
    # beyond about stride times the sample's (a position repeated throughout the cloud
    # that the sample misses must not count either)
    return replace(_estimate(distinct, len(distinct) * stride, stride), copies=copies)


def _centres(tree: cKDTree, sample: np.ndarray, k: int, cells: Cells | None
             ) -> np.ndarray:
    """The (C, k) neighbour ids of the estimate's centres, each centre first: every
    ceil(S / MAX_CENTRES)-th of the candidates. The candidates are the sample's points;
    on a sample of whole cells, those at least CORE of their (sub-)cell's side from its
    faces, in a cell that holds at least a quarter of PATCH_POINTS of the sample (the
    widest neighbourhood's radius is then under that margin on a surface: it holds the
    cloud's points, none of a cell left out); all the points where fewer than MIN_INSIDE
    are such. The margin is the same for every point, so the centres are where the cloud
    is, whatever its neighbourhoods' shape (a test on each neighbourhood's own radius
    kept the compact ones and left out those along a roof's edge, half-discs and wider)."""
    pick = np.arange(len(sample))
    if cells is not None and cells.side > 0:
        h, pos, _ = _cells_of(sample, cells)
        _, inverse, count = np.unique(h, return_inverse=True, return_counts=True)
        core = (np.minimum(pos, 1.0 - pos).min(axis=1) >= CORE) \
            & (count[inverse.reshape(-1)] >= PATCH_POINTS / 4)
        if core.sum() >= MIN_INSIDE:
            pick = np.flatnonzero(core)
    pick = pick[::max(1, -(-len(pick) // MAX_CENTRES))]
    return tree_query(tree, sample[pick], k=k, workers=-1)[1]


def _estimate(sample: np.ndarray, n_total: float, stride: int,
              cells: Cells | None = None) -> NoiseEstimate:
    """:func:`estimate_noise` of a sample of distinct points standing for ``n_total``
    (each for ``stride``) of the cloud; with ``cells``, of whole cells of it."""
    s = len(sample)
    scales = [k for k in SCALES if k < s] or [s - 1]
    model_scales = [k for k in MODEL_SCALES if k < s]
    tree = cKDTree(sample)
    idx = _centres(tree, sample, max([*scales, *model_scales]) + 1, cells)
    nbr = sample[idx]                      # (C, Kmax+1, 3), self first
    stats = {k: _thickness(nbr, k) for k in sorted({*scales, *model_scales})}
    rows = [(k, *stats[k]) for k in scales]
    # noise: the first scale at which the neighbourhoods are flat
    k, thick, radius, _, _ = next((r for r in rows if r[2] >= FLATNESS * r[1]), rows[-1])
    # features: the spread of the thickness across neighbourhoods narrows with scale as
    # long as the surface is flat at that scale (less sampling noise), and widens again
    # once curvature and creases reach into the neighbourhoods; where it is narrowest,
    # larger neighbourhoods stop helping. The scales double, so the minimum is placed
    # between them by the parabola through the log spreads around it (auto_k keeps K at
    # most FEATURE_FRACTION of it: at the minimum itself the features already bend the planes)
    spread = [r[3] for r in rows]
    best = int(np.argmin(spread))
    feature_k = 0.0 if best == len(rows) - 1 else rows[best][0] * stride
    if 0 < best < len(rows) - 1:
        feature_k *= 2.0 ** _vertex_offset(*np.log(spread[best - 1:best + 2]))
    needle_k = _needle_scale([r[0] for r in rows], [r[4] for r in rows]) * stride
    rho_sample = (k + 1) / (math.pi * radius * radius) if radius > 0 else math.inf
    spacing = 1.0 / math.sqrt(rho_sample * n_total / s) if radius > 0 else 0.0
    model = [(k, stats[k][0], stats[k][1]) for k in model_scales]
    ratio, h, crossing = _against_flat_plane(model)
    est = NoiseEstimate(sigma=thick, spacing=spacing, scale_k=k, sample=s, stride=stride,
                        feature_k=int(round(feature_k)), model_sigma=ratio * h,
                        model_spacing=h / math.sqrt(n_total / s),
                        crossing_k=int(round(crossing * stride)),
                        needle_k=int(round(needle_k)))
    # the facet statistic at the K the caps give (on scattered positions, the same number
    # of sample points: neighbourhoods stride times wider, normals no noisier)
    return replace(est, facet_density=facet_density(nbr, auto_k(est, n_total)))


def _vertex_offset(y0: float, y1: float, y2: float) -> float:
    """Where the parabola through (-1, y0), (0, y1), (1, y2) is lowest, for y1 the least
    of the three: an offset in [-0.5, 0.5] (the scales double, so this refines the
    minimum of the spread between the scales measured)."""
    curv = y0 - 2.0 * y1 + y2
    if not (math.isfinite(curv) and curv > 0):  # flat, or a neighbour scale with no spread
        return 0.0
    return 0.5 * (y0 - y2) / curv


def _needle_scale(scales: list[int], share: list[float]) -> float:
    """The scale (sample points) from which on the share of needle neighbourhoods is at
    least :data:`NEEDLE_SHARE` at every larger scale measured (thin parts: needles only
    get commoner with scale; a scan pattern's elongated small neighbourhoods turn into
    disks); 0 when there is none. The share is tested from the second scale on (16
    points are too few to tell) and the scale is placed between the first that passes
    and the one below it, in log scale (at the one below where its share passes too)."""
    for i in range(1, len(scales)):
        if min(share[i:]) >= NEEDLE_SHARE:
            # share[i] passes, so where share[i - 1] does not, a < NEEDLE_SHARE <= b
            a, b = share[i - 1], share[i]
            f = 0.0 if a >= NEEDLE_SHARE else (NEEDLE_SHARE - a) / (b - a)
            return scales[i - 1] * (scales[i] / scales[i - 1]) ** f
    return 0.0


def _thickness(nbr: np.ndarray, k: int) -> tuple[float, float, float, float]:
    """(median RMS thickness, median K-th neighbour distance, p90/p50 of the thickness,
    share of needles) of the neighbourhoods of k points (plus the centre) in ``nbr``
    (C, >k, 3)."""
    Y = nbr[:, : k + 1]
    Yo = Y - Y.mean(axis=1, keepdims=True)
    C = np.einsum("cki,ckj->cij", Yo, Yo) / (k + 1)
    ev = np.linalg.eigvalsh(C)
    t = np.sqrt(np.maximum(ev[:, 0], 0.0))
    p50, p90 = np.percentile(t, [50, 90])
    radius = float(np.median(np.linalg.norm(Y[:, -1] - Y[:, 0], axis=1)))
    needles = float(np.mean(ev[:, 1] < NEEDLE_RATIO * ev[:, 2]))
    return float(p50), radius, float(p90 / p50) if p50 > 0 else math.inf, needles


# the table as arrays, past its ratio-0 row (t/R and log interpolation need ratio > 0)
_LOG_RATIOS = np.log(_FLAT_RATIOS[1:])
_THICK = np.array(_FLAT_THICKNESS)[1:]
_RADIUS = np.array(_FLAT_RADIUS)[1:]
#: per scale, the plane's t/R against the ratio, made non-decreasing so it can be inverted
_T_OVER_R = np.maximum.accumulate(_THICK / _RADIUS, axis=0)


def _flat_column(table: np.ndarray, k: int, ratio: float) -> float:
    """The flat plane's figure (``_THICK`` or ``_RADIUS``) at scale k and a ratio
    sigma/h > 0, interpolated in log ratio."""
    return float(np.interp(math.log(ratio), _LOG_RATIOS, table[:, MODEL_SCALES.index(k)]))


def _against_flat_plane(model: list[tuple[int, float, float]]) -> tuple[float, float, float]:
    """(sigma/h, h, crossing scale) of the sample, from (k, thickness, radius) per scale;
    the crossing is in sample points, 0 when the cloud looks flat at every scale."""
    if not model or model[0][2] <= 0:
        return 0.0, 0.0, 0.0
    for j, (k, t, radius) in enumerate(model):  # noqa: B007 (j: the scale read)
        curve = _T_OVER_R[:, MODEL_SCALES.index(k)]
        log_c = np.log(curve)
        obs = t / radius
        if obs <= 0:
            ratio, sensitivity = 0.0, math.inf
        elif math.log(obs) <= log_c[0]:  # below the table: t/R is linear in the ratio
            ratio, sensitivity = _FLAT_RATIOS[1] * obs / curve[0], 1.0
        elif math.log(obs) >= log_c[-1]:
            ratio, sensitivity = _FLAT_RATIOS[-1], 0.0
        else:
            i = int(np.searchsorted(log_c, math.log(obs)))
            f = (math.log(obs) - log_c[i - 1]) / max(log_c[i] - log_c[i - 1], 1e-12)
            ratio = math.exp(_LOG_RATIOS[i - 1] + f * (_LOG_RATIOS[i] - _LOG_RATIOS[i - 1]))
            sensitivity = (log_c[i] - log_c[i - 1]) / (_LOG_RATIOS[i] - _LOG_RATIOS[i - 1])
        if sensitivity >= MIN_SENSITIVITY:
            break
    if ratio <= 0:  # noise-free: the plane's radius at ratio 0, no crossing
        return 0.0, radius / _FLAT_RADIUS[0][MODEL_SCALES.index(k)], 0.0
    h = radius / _flat_column(_RADIUS, k, ratio)
    excess = [t / (_flat_column(_THICK, kk, ratio) * h) for kk, t, _ in model]
    for i in range(j + 1, len(model)):
        if excess[i] > CROSSING_EXCESS:
            a, b = math.log(excess[i - 1]), math.log(excess[i])
            f = min(max((math.log(CROSSING_EXCESS) - a) / (b - a), 0.0), 1.0) if b > a else 1.0
            k0, k1 = model[i - 1][0], model[i][0]
            return ratio, h, math.exp(math.log(k0) + f * math.log(k1 / k0))
    return ratio, h, 0.0


def flat_profile(ratio: float, n: int = 200_000, centres: int = 8000,
                 seed: int = 1) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """(thickness, radius) per :data:`MODEL_SCALES` of a flat noisy plane with spacing 1
    and noise sigma = ``ratio`` along its normal: the figures tabulated in this module."""
    rng = np.random.default_rng(seed)
    side = math.sqrt(n)
    pts = np.column_stack([rng.uniform(0.0, side, (n, 2)), rng.normal(0.0, ratio, n)])
    inner = pts[(np.abs(pts[:, :2] - side / 2) < side / 2 - 40.0).all(axis=1)][:centres]
    _, idx = tree_query(cKDTree(pts), inner, k=MODEL_SCALES[-1] + 1, workers=-1)
    stats = [_thickness(pts[idx], k) for k in MODEL_SCALES]
    return tuple(s[0] for s in stats), tuple(s[1] for s in stats)
