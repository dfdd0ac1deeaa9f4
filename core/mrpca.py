"""Algorithm 2 (Moving RPCA) on in-memory arrays.

One outer iteration (:func:`iterate`) takes the current positions P_{k-1}, the
previous iteration's normals and the original positions P, and

1. finds every point's K-neighbourhood on the current positions (:mod:`mrpca.core.knn`);
2. weighs each neighbourhood's columns by normal similarity, eq. (2), on the unoriented
   angle theta = arccos|n_i . n_l| (all weights 1 in the first iteration);
3. solves Algorithm 1 on every neighbourhood with thresholds lambda * w (:mod:`.rpca`);
4. updates every point as the diagonal solve of (P6):
   p_j = (tau p_j^0 + sum_i w_ij^2 L_i[j]) / (tau + sum_i w_ij^2),
   summing over the neighbourhoods i that contain j.

The sums of step 4 are accumulated sequentially in the order of the points' global ids,
so that a tile that holds the same neighbourhoods as the whole cloud produces the same
bits (the worker relies on this).

:func:`denoise` runs the full loop on a whole cloud (:func:`denoise_steps`, one iteration
at a time).
"""

from __future__ import annotations

import math
import time
import warnings
from collections.abc import Callable, Iterator
from dataclasses import asdict, dataclass, field, replace

import numpy as np

from .accumulate import Accumulator
from .bilateral import auto_bilateral_passes, bilateral
from .crease import MIN_MEMBERS as CREASE_MIN_MEMBERS
from .crease import auto_crease_k, crease_models, crease_project
from .curvature import curvature_shift, curvature_vectors
from .density import level_k, levels_of
from .errors import InvalidInput, InvalidParameters, MRPCAWarning, TooFewPoints
from .knn import KnnIndex, Neighbourhoods
from .moments import CloudMoments
from .noise import (
    Cells,
    NoiseEstimate,
    auto_iterations,
    auto_k,
    cloud_sample,
    curved_surface,
    estimate_noise,
    thin_parts,
)
from .params import Params, as_params
from .rpca import solve_neighbourhoods
from .sides import auto_side_gate, side_members, side_width
from .spread import auto_spread_iterations, spread
from .weights import fit_weights

#: the 'mad' outlier rule flags residuals beyond this many robust scales (Iglewicz and
#: Hoaglin's 3.5 modified-z-score cut-off)
MAD_CUTOFF = 3.5

__all__ = [
    "DenoiseResult",
    "IterationResult",
    "IterationStats",
    "CloudFrame",
    "automatic",
    "check_point_count",
    "denoise",
    "denoise_steps",
    "iterate",
    "keeps_first_score",
    "min_points",
    "validate_points",
]


#: the open-boundary step (:mod:`.boundary`) runs in this many first outer iterations
BOUNDARY_ITERATIONS = 2

#: output normals (normal_source="best"): a point keeps its own neighbourhood's normal
#: unless the best-fitting neighbourhood containing it is this many times thinner ...
OWN_FIT_FACTOR = 4.0
#: ... among the neighbourhoods that hold it in this inner fraction of their members (by
#: distance from the centre): one whose rim reaches over a crease is no witness for the
#: points there (docs/algorithm.md, step 6)
OWN_FIT_INNER = 0.5
#: the crease step's fits are made this many members (rows x Kc) at a time
CREASE_CHUNK = 250_000
#: normal_source="own": the weights of eq. (2) use a point's own neighbourhood's normal
#: unless the best-fitting neighbourhood containing it is this many times thinner
WEIGHT_FIT_FACTOR = 3.0
#: what sigma_theta, similarity and normal_source 'auto' resolve to, by what the facet
#: statistic reads (:func:`mrpca.core.noise.curved_surface`): on flat faces the paper's
#: eq. (2) and bandwidth with best-fit normals, on curved surfaces the curvature taken out
#: of the angle, a wider bandwidth and the points' own normals (docs/algorithm.md, step 12)
WEIGHTING = {
    "flat": dict(sigma_theta=15.0, similarity="angle", normal_source="best"),
    "curved": dict(sigma_theta=20.0, similarity="curved", normal_source="own"),
}


@dataclass
class IterationStats:
    """Figures of one outer iteration."""

    iteration: int
    mean_displacement: float
    max_displacement: float
    rpca_iters_mean: float
    rpca_iters_max: int
    outlier_fraction: float
    seconds: float

    def to_dict(self) -> dict:
        return asdict(self)


@dataclass
class DenoiseResult:
    """Output of :func:`denoise`.

    Attributes
    ----------
    positions : (N, 3) float64
        denoised points, in the input's frame and order.
    normals : (N, 3) float64
        unit normals of each point's own neighbourhood plane in the last iteration, or,
        after a bilateral pass (``bilateral_passes``), the pass's (unoriented unless
        :func:`mrpca.core.orient_normals` is applied). With
        ``normal_source='best'`` the best-fitting neighbourhood's normal steers the
        weights of eq. (2) between iterations (with 'own', only where it fits 3 times
        better than the point's own), but with either it is the output only where it
        fits more than ``OWN_FIT_FACTOR`` (4) times better than the point's own (next to
        a crease, an outlier) and holds the point in its nearest ``OWN_FIT_INNER``
        (half): on curved surfaces it is off by the angle between that
        neighbourhood's centre and the point (mean normal error, sphere at 2% noise:
        9.98 deg as the output, 4.60 with this rule; docs/algorithm.md).
    outlier_score : (N,) float64
        fraction of the neighbourhoods containing the point that flag it as an outlier
        (0 = never, 1 = always), by ``params.outlier_rule``: 'mad', the first iteration's
        neighbourhoods (the input as given), residual beyond 3.5 robust residual scales,
        and 1 for a point that no neighbourhood centred elsewhere holds (no other point at
        another position has it among its K nearest: a stray return far from the rest,
        stored once or more); 'lambda' (the paper), the
        last iteration's, outlier column o_l non-zero.
    stats : list of IterationStats
    lam : float
        the lambda used (absolute, or the local-scale multiplier for ``scale="local"``).
    params : Params
        the parameters the run used, automatic choices resolved (e.g. the K picked).
    frame : CloudFrame
        the whole-cloud figures (origin, noise estimate).
    """

    positions: np.ndarray
    normals: np.ndarray
    outlier_score: np.ndarray
    stats: list[IterationStats]
    lam: float
    params: Params = field(repr=False, default_factory=Params)
    frame: CloudFrame | None = field(repr=False, default=None)


@dataclass
class IterationResult:
    """Output of one outer iteration for the requested target points."""

    positions: np.ndarray      # (T, 3) new positions of the targets
    normals: np.ndarray        # (T, 3) normals for the next iteration's weights (eq. 2):
    #                            the best-fitting neighbourhood's for normal_source="best"
    #                            (for "own" where it fits WEIGHT_FIT_FACTOR times better)
    own_normals: np.ndarray    # (T, 3) normals of the targets' own neighbourhoods
    best_fit: np.ndarray | None  # (T,) thinnest fit among the neighbourhoods containing
    #                            each target (the next iteration's fit_ratio reference;
    #                            None when neither fit_ratio nor normal_source='best' asks)
    outlier_score: np.ndarray  # (T,)
    rpca_iters: np.ndarray     # (T,) RPCA iterations of the targets' own neighbourhoods
    radius: np.ndarray         # (M,) distance of every candidate to the farthest point its
    #                            neighbourhood was chosen from (nan if none): the K-th, or
    #                            with side_gate the SIDE_WIDTH x K-th (mrpca.core.sides)
    crease_radius: np.ndarray | None  # (T,) the crease step's Kc-th-neighbour distance,
    #                            where its fits reach past the K nearest (Kc > K), else None
    n_solved: int              # neighbourhoods solved (targets and context)
    n_one_side: int = 0        # of them, those that kept their centre's side only
    levels: np.ndarray | None = None  # (M,) int8 each point's K level (mrpca.core.density;
    #                            the ones given, or read this iteration for the candidates),
    #                            None where every point has the same K (density_ref 0)
    level_radius: np.ndarray | None = None  # (M,) where the levels were read this
    #                            iteration: the ball each candidate's was read from (nan
    #                            for the rest), which the tiled run's halo must hold


def _lambda(params: Params, n: int, lower, upper, rms: float) -> float:
    """The absolute lambda (for ``scale="local"`` the multiplier of each neighbourhood's
    residual scale): lambda0 x d / sqrt(N), d the bounding-box diagonal or sqrt(12) x the
    RMS radius."""
    if params.scale == "local":
        return params.lambda0  # multiplied by each neighbourhood's residual scale
    d = float(np.linalg.norm(np.subtract(upper, lower))) if params.scale == "bbox" else \
        math.sqrt(12.0) * rms
    return params.lambda0 * d / math.sqrt(n)


@dataclass(frozen=True)
class CloudFrame:
    """Whole-cloud quantities, computed once and handed to every tile.

    ``origin`` is subtracted from all coordinates before any arithmetic (LAS offsets of
    1e5-1e6 m would otherwise cost float precision); ``lam`` is the absolute lambda (for
    ``scale="local"``, the multiplier of each neighbourhood's residual scale); ``k`` the
    neighbourhood size, resolved from the measured noise when ``Params.k == "auto"``;
    ``boundary_blur`` the in-plane noise of the open-boundary step (:mod:`.boundary`), the
    measured noise when its parameter is ``"auto"``; ``curvature_sigma`` the noise of the
    curvature-bias correction (:mod:`.curvature`), for ``"auto"`` the part of the measured
    noise beyond ``boundary_blur`` (0 when that is ``"auto"`` too).
    Use :meth:`resolve` to get the concrete parameters every tile runs with.
    """

    n: int
    origin: tuple[float, float, float]
    lower: tuple[float, float, float]
    upper: tuple[float, float, float]
    rms_radius: float
    lam: float
    k: int
    noise: NoiseEstimate | None = None
    boundary_blur: float = 0.0
    curvature_sigma: float = 0.0

    @property
    def bbox_diagonal(self) -> float:
        return float(np.linalg.norm(np.subtract(self.upper, self.lower)))

    def resolve(self, params: Params) -> Params:
        """``params`` with every automatic choice replaced by this cloud's value (a value
        given explicitly is kept)."""
        auto = automatic(params)
        if auto and self.noise is None:
            raise ValueError(f"{', '.join(auto)}='auto' needs the noise estimate, and this "
                             "frame was built without it: build the frame with these "
                             "parameters (CloudFrame.of or from_moments with the sample)")
        # from the noise estimate, not from the values the frame was built with (a frame
        # built for an explicit K or blur holds those)
        changes = {}
        if params.k == "auto":
            changes["k"] = auto_k(self.noise, self.n)
        if params.iterations == "auto":
            changes["iterations"] = auto_iterations(self.noise)
        weighing = [name for name in WEIGHTING["flat"] if getattr(params, name) == "auto"]
        if weighing:
            chosen = WEIGHTING["curved" if curved_surface(self.noise) else "flat"]
            changes.update({name: chosen[name] for name in weighing})
        if params.crease_k == "auto":
            k = changes.get("k", params.k)
            changes["crease_k"] = auto_crease_k(int(k), not curved_surface(self.noise))
        if params.boundary_blur == "auto":
            changes["boundary_blur"] = self.noise.measured_sigma
        if params.curvature_sigma == "auto":
            # from these params' in-plane noise, not the one the frame was built with
            blur = changes.get("boundary_blur", params.boundary_blur)
            changes["curvature_sigma"] = _normal_excess(self.noise, float(blur))
        if params.side_gate == "auto":
            changes["side_gate"] = auto_side_gate(self.noise)
        if params.spread_iterations == "auto":
            changes["spread_iterations"] = auto_spread_iterations(self.noise.ratio)
        if params.bilateral_passes == "auto":
            changes["bilateral_passes"] = auto_bilateral_passes(
                curved_surface(self.noise), thin_parts(self.noise), self.noise.copies)
        for name in ("curvature_sigma", "boundary_blur"):
            # a noise wider than the cloud means nothing (sigma^2 x H of it overflows; a
            # blur as wide moves every point of an open boundary by a cloud's width)
            width = getattr(params, name)
            if width != "auto" and width > self.bbox_diagonal:
                raise InvalidParameters(f"{name} {width:g} is wider than the whole cloud (its "
                                        f"bounding box's diagonal: {self.bbox_diagonal:.6g}); "
                                        "it is a noise width in the cloud's units")
        if params.density_ref == "auto":
            # a K given is every point's: the per-point K scales the automatic one only
            # (automatic() does not count it then: no noise estimate needed for it)
            changes["density_ref"] = self.noise.density if params.k == "auto" else 0.0
        return params.replace(**changes) if changes else params

    def holding(self, resolved: Params) -> CloudFrame:
        """This frame with the values ``resolved`` (:meth:`resolve`'s result) gave its own
        fields ``k``, ``boundary_blur`` and ``curvature_sigma``: a frame reused with other
        params reports what the run used, not what it was built with."""
        return replace(self, k=int(resolved.k), boundary_blur=float(resolved.boundary_blur),
                       curvature_sigma=float(resolved.curvature_sigma))

    @staticmethod
    def needs_sample(params: Params) -> bool:
        """Whether building the frame needs the noise subsample (see :mod:`.noise`)."""
        return bool(automatic(params))

    @classmethod
    def from_moments(cls, n, lower, upper, sum_, sumsq, params: Params,
                     sample: np.ndarray | None = None,
                     sample_counts: np.ndarray | None = None,
                     sample_cells: Cells | None = None) -> CloudFrame:
        """Build from streaming figures.

        Parameters
        ----------
        n, lower, upper : the point count and bounding box.
        sum_, sumsq : the sum of the coordinates and of their squared norms, taken
            relative to the bounding-box centre; exact sums
            (:class:`mrpca.core.moments.CloudMoments`) give every split of the cloud
            into chunks the same frame, bit for bit.
        sample : (S, 3) float64, optional
            the points ``noise.in_sample(local, noise.sample_stride(n), sample_cells)``
            picks, in id order and relative to the bounding-box centre; needed when
            :meth:`needs_sample`.
        sample_counts : (S,) int, optional
            the sample given as positions with counts (a streamed file's: each chunk's
            distinct positions, :func:`mrpca.core.noise.distinct_positions`, one row per
            position and chunk however often a position repeats).
        sample_cells : noise.Cells, optional
            past ``noise.MAX_SAMPLE`` points, the cells the sample holds whole
            (``noise.patch_cells``, see :meth:`of`).
        """
        lower = np.asarray(lower, dtype=np.float64)
        upper = np.asarray(upper, dtype=np.float64)
        origin = 0.5 * (lower + upper)
        mean = np.asarray(sum_, dtype=np.float64) / n
        rms = math.sqrt(max(float(sumsq) / n - float(mean @ mean), 0.0))
        lam = _lambda(params, n, lower, upper, rms)
        noise = None
        if cls.needs_sample(params):
            if sample is None:
                raise ValueError(f"{', '.join(automatic(params))}='auto' need the noise "
                                 "subsample (see mrpca.core.noise)")
            try:
                noise = estimate_noise(sample, int(n), sample_counts, sample_cells)
            except InvalidInput as exc:  # name what is still to give
                raise InvalidInput(f"{exc}: {', '.join(automatic(params))} (or the "
                                   "'faithful' preset, which leaves none)") from None
        frame = cls(n=int(n), origin=tuple(origin.tolist()), lower=tuple(lower.tolist()),
                    upper=tuple(upper.tolist()), rms_radius=rms, lam=lam, k=0, noise=noise)
        return frame.holding(frame.resolve(params))

    @classmethod
    def of(cls, points: np.ndarray, params: Params) -> CloudFrame:
        """The frame of an in-memory cloud (the same figures a streaming run computes)."""
        points = np.asarray(points, dtype=np.float64)  # float32 would set the origin's bits
        lower, upper = points.min(axis=0), points.max(axis=0)
        local = points - 0.5 * (lower + upper)
        sample, cells = None, None
        if cls.needs_sample(params):
            hit, cells = cloud_sample(points, local, lower, upper)
            sample = local[hit]
        moments = CloudMoments().add(local)
        return cls.from_moments(len(points), lower, upper, moments.sum_, moments.sumsq,
                                params, sample=sample, sample_cells=cells)


#: the parameters whose 'auto' the cloud's noise estimate decides (CloudFrame.resolve)
AUTOMATIC = ("k", "iterations", "sigma_theta", "similarity", "normal_source",
             "boundary_blur", "curvature_sigma", "crease_k", "side_gate", "spread_iterations",
             "bilateral_passes", "density_ref")


def automatic(params: Params) -> list[str]:
    """The names of the parameters left at 'auto', which the cloud's noise estimate
    decides (:meth:`CloudFrame.resolve`)."""
    return [name for name in AUTOMATIC if getattr(params, name) == "auto"
            and not (name == "density_ref" and params.k != "auto")]  # then 0: resolve()


#: an explicit noise width (curvature_sigma, boundary_blur) over this many times the noise
#: the cloud measures is warned of: the curvature correction moves a point by sigma^2 x H
#: (at 3x the noise, 9x the bias it takes back; on a sphere of 1% noise, curvature_sigma
#: 2.9x the measured noise made the RMSE 1.7x and 8.6x made it 15x), the open-boundary step
#: moves edge points back by up to that width
WIDTH_WARN = 3.0

_WIDTH_EFFECT = {"curvature_sigma": "the curvature correction moves points along their "
                                    "normals by its square times the curvature",
                 "boundary_blur": "the open-boundary step moves points at open edges back by "
                                  "up to that width"}


def width_warnings(frame: CloudFrame, params: Params) -> list[str]:
    """Sentences, one per explicit noise width of ``params`` (``curvature_sigma``,
    ``boundary_blur``) over :data:`WIDTH_WARN` times the noise ``frame`` measured (none
    where it measured none: no parameter was 'auto')."""
    if frame.noise is None or not frame.noise.measured_sigma > 0:
        return []
    sigma = frame.noise.measured_sigma
    out = []
    for name, effect in _WIDTH_EFFECT.items():
        width = getattr(params, name)
        if width != "auto" and width > WIDTH_WARN * sigma:
            out.append(f"{name} {width:g} is {width / sigma:.3g} times the noise this cloud "
                       f"measures ({sigma:.3g}): {effect}, so a width far above the noise "
                       f"moves them off the surface ('auto' uses the measured noise)")
    return out


def _normal_excess(noise: NoiseEstimate, blur: float) -> float:
    """``curvature_sigma='auto'``: the part of the measured noise beyond the in-plane part
    ``blur``. In-plane noise on a curved surface moves points out by as much as the kNN
    balls move the planes in (docs/algorithm.md, step 11), so isotropic noise needs no
    correction."""
    measured = noise.measured_sigma
    return math.sqrt(max(measured * measured - blur * blur, 0.0))


def min_points(params: Params) -> int:
    """The fewest points a cloud needs for ``params``: one K-neighbourhood (K points, the
    point itself included), or 4 when K is chosen automatically."""
    return 4 if params.k == "auto" else params.k


def check_point_count(n: int, params: Params, name: str | None = None) -> None:
    """Raise InvalidInput when a cloud of ``n`` points is empty or too small for
    ``params`` (:func:`min_points`); ``name``, when given, starts the message."""
    head = f"{name}: " if name else ""
    if n == 0:
        raise InvalidInput(f"{head}the cloud is empty")
    need = min_points(params)
    if n < need:
        raise InvalidInput(f"{head}the cloud has {n} point(s); K={params.k} needs at least "
                           f"{need}")


def keeps_first_score(params: Params) -> bool:
    """Whether a run reports the first iteration's outlier score (``outlier_rule='mad'``:
    measured on the input as given) rather than the last iteration's ('lambda')."""
    return params.outlier_rule != "lambda"


def _named(name: str | None) -> str:
    """The opening of a message about the file ``name`` ('' for no file)."""
    return f"{name}: " if name else ""


def check_finite(xyz: np.ndarray, what: str = "point(s)", name: str | None = None) -> None:
    """InvalidInput naming how many rows of ``xyz`` have a NaN or infinite coordinate,
    and the first of them (after the file's ``name``, where there is one)."""
    bad = ~np.isfinite(xyz).all(axis=1)
    if bad.any():
        first = int(np.flatnonzero(bad)[0])
        raise InvalidInput(f"{_named(name)}{int(bad.sum())} {what} have NaN or infinite "
                           f"coordinates (first at index {first})")


def validate_points(points, params: Params) -> np.ndarray:
    """Check a cloud can be denoised with ``params``; return it as (N, 3) float64."""
    try:
        raw = np.asarray(points)  # (no copy of an array)
        if raw.dtype.kind not in "bcUSMm":  # booleans, complex, text, dates: no coordinates
            pts = raw.astype(np.float64, copy=False)
    except (TypeError, ValueError) as exc:
        raise InvalidInput(f"points must be an (N, 3) array of numbers: {exc}") from None
    if raw.dtype.kind in "bcUSMm":
        raise InvalidInput(f"points must be an (N, 3) array of real numbers, got "
                           f"{raw.dtype} values")
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise InvalidInput(f"points must be an (N, 3) array, got shape {pts.shape}")
    n = len(pts)
    check_finite(pts)
    check_point_count(n, params)
    check_extent(pts.min(axis=0), pts.max(axis=0))
    check_spread(np.cov(pts, rowvar=False))
    return pts


#: a cloud whose second principal spread is below this fraction of its first is a line
LINE_RATIO = 1e-7
#: the extents of a cloud's bounding box it computes with: beyond them the squared
#: distances, and their sums over a neighbourhood, leave float64's range (a cloud
#: 2^120 or 2^-120 times a unit one gives its result scaled, 2^130 or 2^-130 does not)
EXTENT_RANGE = (1e-30, 1e30)


def check_extent(lo, hi, name: str | None = None) -> None:
    """InvalidInput where a cloud's bounding box (``lo``, ``hi``) is a point (all its
    points identical), or its largest extent lies outside :data:`EXTENT_RANGE` (the
    file's ``name`` opens the message)."""
    extent = float(np.max(np.asarray(hi, dtype=np.float64) - np.asarray(lo, dtype=np.float64)))
    if extent == 0:
        raise InvalidInput(f"{_named(name)}all points are identical: there is no surface "
                           "to fit")
    if not EXTENT_RANGE[0] <= extent <= EXTENT_RANGE[1]:
        raise InvalidInput(f"{_named(name)}the cloud is {extent:.3g} units across, outside "
                           f"the {EXTENT_RANGE[0]:g} to {EXTENT_RANGE[1]:g} that float64 "
                           f"distances are computed with here: rescale the coordinates "
                           f"(to metres, say)")


def check_spread(covariance: np.ndarray, name: str | None = None) -> None:
    """InvalidInput where a cloud's points lie on one line (or at two places): its
    second principal standard deviation under :data:`LINE_RATIO` of its first, beyond
    what float coordinates resolve; planes fitted to it would be any plane through the
    line, and the output the input unchanged (the file's ``name`` opens the message)."""
    covariance = np.asarray(covariance, dtype=np.float64)
    scale = float(np.max(np.diag(covariance)))  # the test in the cloud's own units
    ev = np.linalg.eigvalsh(covariance / scale if scale > 0 else covariance)   # ascending
    if ev[1] <= LINE_RATIO ** 2 * ev[2]:
        raise InvalidInput(f"{_named(name)}the points lie on one line: there is no "
                           "surface to fit")


def iterate(current: np.ndarray, original: np.ndarray, prev_normals: np.ndarray | None,
            lam: float, params: Params, *, ids: np.ndarray | None = None,
            targets: np.ndarray | None = None,
            centre_filter: Callable[[np.ndarray, np.ndarray], np.ndarray] | None = None,
            candidates: np.ndarray | None = None,
            chunk: int | None = None, workers: int = -1,
            iteration: int | None = None,
            prev_fit: np.ndarray | None = None,
            n_total: int | None = None,
            levels: np.ndarray | None = None) -> IterationResult:
    """One outer MRPCA iteration over ``current`` (M points, local frame).

    Parameters
    ----------
    current : (M, 3) float64
        positions P_{k-1} of every available point, sorted by ``ids``.
    original : (T, 3) float64
        original positions P of the targets (the tau term).
    prev_normals : (M, 3) float64 or None
        normals of iteration k-1; None in the first iteration (all weights 1).
    lam : float
        absolute lambda.
    ids : (M,) int64, optional
        ascending global ids (tie-breaking in kNN); default ``arange(M)``.
    targets : (T,) intp, optional
        indices of the points to update (default all). Each target's own neighbourhood
        must be solved (the filter must keep it).
    centre_filter : callable(indices, radius) -> bool mask, optional
        which candidate neighbourhoods to solve, from their radius (the K-th neighbour's,
        the 3K-th's with the two-sides test: the ball it is chosen from); the
        worker uses it to solve only neighbourhoods that reach its tile. Default: all.
    candidates : (C,) intp, ascending, optional
        the points that may be centres (default all): only these are queried for their
        kNN (and passed to ``centre_filter``); the others are neighbours only, with a nan
        radius. Must include every target.
    iteration : int, optional
        which outer iteration this is (1-based; decides whether the open-boundary step
        runs, see :data:`BOUNDARY_ITERATIONS`, and whether it is the last, the one that
        makes the curvature-bias correction); default: 1 without ``prev_normals``, else 2.
    prev_fit : (M,) float64, optional
        the previous iteration's ``best_fit`` of every available point: the reference of
        the ``fit_ratio`` weights (:func:`mrpca.core.weights.fit_weights`); without it, or
        without ``prev_normals``, no neighbourhood is down-weighted for its fit.
    n_total : int, optional
        the whole cloud's point count, where ``current`` is a tile and its halo (default
        M): every query's count is held to it (the K, the two-sides test's min(3K,
        n_total), the crease fits, the K levels' densities), and where M is fewer than
        one needs, TooFewPoints is raised (the caller widens the halo), never a
        neighbourhood chosen from fewer points than the untiled run's.
    levels : (M,) int8, optional
        every available point's K level (:mod:`mrpca.core.density`), read in an earlier
        iteration (the result's ``levels``); where ``params.density_ref`` > 0 and they
        are not given, they are read now, on ``current``, for the candidates. A
        candidate of level j solves its K x 2^(j / 2) nearest (its two-sides test and
        crease step as wide, in proportion).
    """
    current = np.ascontiguousarray(current, dtype=np.float64)
    m = len(current)
    k = params.k
    unresolved = automatic(params)
    if unresolved:
        raise ValueError(f"iterate() needs concrete {', '.join(unresolved)} (got 'auto'): "
                         "resolve the parameters with CloudFrame.resolve first")
    if targets is None:
        targets = np.arange(m)
    # the open-boundary step reads the input's noise, so it runs in the first
    # BOUNDARY_ITERATIONS only: on points it has already moved it would read a sharper
    # boundary as a blurred one further in, and erode it iteration by iteration
    # (docs/algorithm.md)
    if iteration is None:
        iteration = 1 if prev_normals is None else 2
    boundary = params.boundary_blur if iteration <= BOUNDARY_ITERATIONS else 0.0
    # the curvature-bias correction is made once, on the last iteration's neighbourhoods
    # (the smoothest surface, whose quadrics see curvature rather than noise)
    curvature = params.curvature_sigma if iteration == params.iterations else 0.0
    # the crease step too, on the previous iteration's positions and normals of each
    # target's crease_k nearest (mrpca.core.crease)
    # every query's count is held to the whole cloud's, not the tile's (a tile and halo
    # of fewer points than a query needs raise TooFewPoints: its halo is widened)
    n_cloud = n_total or m
    crease_k = min(params.crease_k, n_cloud) if (iteration == params.iterations
                                                 and prev_normals is not None) else 0
    if crease_k < CREASE_MIN_MEMBERS:
        crease_k = 0  # too few members for the step (nor a query wider than K for it)
    index = KnnIndex(current, ids=ids, workers=workers)
    centres = np.arange(m) if candidates is None else np.asarray(candidates, dtype=np.intp)
    if len(centres) > 1 and not (np.diff(centres) > 0).all():
        raise ValueError("iterate(): candidates must be ascending indices")
    density_ref = 0.0 if params.density_ref == "auto" else float(params.density_ref)
    level_radius = None
    if density_ref > 0 and levels is None:
        read = levels_of(index, centres, density_ref, n_total)
        levels = np.zeros(m, dtype=np.int8)
        levels[centres] = read.level
        level_radius = np.full(m, np.nan)
        level_radius[centres] = read.radius
    elif density_ref <= 0:
        levels = None
    # one group of centres per K level (all of them at K where the K is every point's)
    groups = [(0, centres)] if levels is None else \
        [(int(j), centres[levels[centres] == j]) for j in np.unique(levels[centres])]

    best_normals = params.normal_source in ("best", "own")
    fit_ref = None
    if params.fit_ratio > 0 and prev_fit is not None and prev_normals is not None:
        fit_ref = np.asarray(prev_fit, dtype=np.float64)
    acc = Accumulator(m, best=best_normals or params.fit_ratio > 0, engine=params.engine,
                      inner=OWN_FIT_INNER if best_normals else 0.0)
    gid = np.arange(m, dtype=np.int64) if ids is None else np.asarray(ids, np.int64)
    normals = np.full((m, 3), np.nan)
    iters = np.zeros(m, dtype=np.int32)
    radius = np.full(m, np.nan)
    own_fit = np.full(m, np.inf)
    shift = np.zeros((m, 3)) if boundary > 0 else None
    solved = one_side = 0
    # how many neighbourhoods centred elsewhere hold each point (the 'mad' score's stray
    # rule: a copy of a stray holds it too, so its own and its copies' do not count); in
    # the first iteration only, whose score 'mad' reports (keeps_first_score)
    held = np.zeros(m, dtype=np.int64) if params.outlier_rule == "mad" and iteration == 1 \
        else None
    creased = []  # (target positions, models) of the crease step
    crease_radius = None
    if crease_k:
        target_row = np.full(m, -1, dtype=np.intp)
        target_row[np.asarray(targets)] = np.arange(len(targets))
    base_k, base_crease, caller_chunk = k, crease_k, chunk
    for level, members in groups:
        # held to the whole cloud's count, not the tile's: a tile and halo of fewer
        # points than a level's K must not solve it with fewer (the untiled would not)
        k = level_k(base_k, level, n_cloud)
        crease_k = base_crease if not level or not base_crease else \
            min(max(int(round(base_crease * k / base_k)), CREASE_MIN_MEMBERS), n_cloud)
        # the two-sides test reads each centre's SIDE_WIDTH x K nearest (mrpca.core.sides):
        # they are the query, and their ball is the neighbourhood's for the tiled halos
        width = max(k, side_width(k, params.side_gate, n_cloud))
        if max(width, crease_k) > m:
            raise TooFewPoints(max(width, crease_k), m)
        # fits wider than that need their own query (and a halo that holds it): the
        # targets' crease_k nearest, whose first `width` are their width-nearest bit for
        # bit (mrpca.core.knn orders by a total order), so it replaces their query
        wide = crease_k > width
        if wide and crease_radius is None:
            crease_radius = np.full(len(targets), np.nan)
        # about 1.5M members per chunk (fewer than 256 rows only for a very wide
        # crease_k; a caller's chunk too is held to that in the wide query)
        chunk = caller_chunk or max(256, 1_500_000 // width)
        if wide:
            chunk = min(chunk, max(1, 1_500_000 // crease_k))
        for start in range(0, len(members), chunk):
            cand = members[start:start + chunk]
            if wide:
                own = target_row[cand] >= 0
                far = index.query(crease_k, cand[own], inner=width)
                in_far = np.cumsum(own) - 1  # a target's row of far
                nbh = Neighbourhoods(np.empty((len(cand), width), np.intp), np.empty(len(cand)))
                nbh.idx[own], nbh.radius[own] = far.idx[:, :width], far.inner_radius
                if not own.all():
                    rest = index.query(width, cand[~own])
                    nbh.idx[~own], nbh.radius[~own] = rest.idx, rest.radius
            else:
                nbh = index.query(width, cand)
            radius[cand] = nbh.radius
            c, near_idx, at = cand, nbh.idx, np.arange(len(cand))
            if centre_filter is not None:
                keep = np.asarray(centre_filter(cand, nbh.radius), dtype=bool)
                c, near_idx, at = cand[keep], near_idx[keep], at[keep]
            if not len(c):
                continue
            solved += len(c)
            if width > k:
                idx, kept = side_members(current, near_idx, k, params.side_gate)
                one_side += kept
            else:
                idx = near_idx
            if held is not None:  # members of a neighbourhood centred at another position
                apart = (current[idx] != current[c][:, None, :]).any(-1)
                held += np.bincount(idx[apart], minlength=m)
            res = solve_neighbourhoods(
                current, c, idx, prev_normals, lam, sigma_theta=params.sigma_theta,
                similarity=params.similarity,
                solver=params.solver, init=params.init, max_iter=params.rpca_iters,
                tol=params.tol, local_scale=params.scale == "local",
                mad_cutoff=None if params.outlier_rule == "lambda" else MAD_CUTOFF,
                boundary_sigma=boundary, engine=params.engine)
            w2 = res.w * res.w
            if fit_ref is not None:
                w2 *= fit_weights(res.fit, fit_ref[idx], params.fit_ratio)
            acc.add(idx, current[c], res.L, w2, res.flagged, res.fit, gid[c],
                    res.normal)
            if curvature > 0:
                acc.add_curvature(idx, curvature_vectors(current[idx], res.normal, ~res.flagged,
                                                         compiled=acc.compiled))
            if crease_k:
                mine = np.flatnonzero(target_row[c] >= 0)
                # in pieces of CREASE_CHUNK members: the fits hold a few (rows, Kc, 3) arrays
                step = max(1, CREASE_CHUNK // crease_k)
                for rows in (mine[i:i + step] for i in range(0, len(mine), step)):
                    if wide:
                        f = in_far[at[rows]]
                        near = far.idx[f]
                        crease_radius[target_row[c[rows]]] = far.radius[f]
                    else:
                        near = near_idx[rows, :crease_k]  # the nearest, whatever side
                    models = crease_models(current[near], prev_normals[near],
                                           prev_normals[c[rows]], compiled=acc.compiled)
                    creased.append((target_row[c[rows]][models.rows], models))
                far = None  # the wide query's members, before the next chunk's
            normals[c] = res.normal
            if res.shift is not None:
                shift[c] = res.shift
            own_fit[c] = res.fit
            iters[c] = res.iters

    if crease_radius is not None:
        # a level whose crease fits lie within its query: their ball is the query's
        crease_radius = np.where(np.isnan(crease_radius), radius[np.asarray(targets)],
                                 crease_radius)
    t = np.asarray(targets)
    tau = params.tau
    pos = (acc.num[t] + tau * np.asarray(original, dtype=np.float64)) / (acc.den[t] + tau)[:, None]
    if shift is not None:
        pos += shift[t]
    if curvature > 0 and acc.curv_sum is not None:
        pos += curvature_shift(acc.curv_sum[t], acc.curv_n[t], curvature)
    for rows, models in creased:
        if len(rows):
            pos[rows] = crease_project(pos[rows], models)
    if np.isnan(normals[t]).any():
        raise RuntimeError("internal error: a target's own neighbourhood was not solved")
    score = np.divide(acc.n_out[t], acc.n_mem[t], out=np.zeros(len(t)),
                      where=acc.n_mem[t] > 0)
    if held is not None:
        # a point that no neighbourhood centred elsewhere holds is one that no other point
        # has among its K nearest: a stray return far from the rest (a bird, multipath),
        # whose own neighbourhood's plane, spanned by it and its far neighbours, passes
        # through it, so that neighbourhood never flags it (nor its copies', stored twice)
        score[held[t] == 0] = 1.0
    own = normals[t]
    if best_normals:
        # a point's own plane, unless a neighbourhood containing it fits far better (a
        # crease, an outlier's blob of a neighbourhood): see DenoiseResult.normals
        better = acc.inner_fit[t] * OWN_FIT_FACTOR < own_fit[t]
        own = np.where(better[:, None], acc.inner_normal[t], own)
        if params.normal_source == "own":
            # the weights' normal: the point's own plane unless a neighbourhood holding
            # it fits WEIGHT_FIT_FACTOR times better (docs/algorithm.md, step 12)
            swap = acc.best_fit * WEIGHT_FIT_FACTOR < own_fit
            normals = np.where(swap[:, None], acc.best_normal, normals)
        else:
            normals = acc.best_normal
    return IterationResult(positions=pos, normals=normals[t], own_normals=own,
                           best_fit=acc.best_fit[t] if acc.best else None,
                           outlier_score=score,
                           rpca_iters=iters[t], radius=radius, n_solved=solved, n_one_side=one_side,
                           crease_radius=crease_radius, levels=levels,
                           level_radius=level_radius)


ProgressFn = Callable[[int, int, IterationStats], None]


def denoise(points, params: Params | None = None, *,
            progress: ProgressFn | None = None, frame: CloudFrame | None = None,
            workers: int = -1) -> DenoiseResult:
    """Denoise a whole point cloud in memory (Algorithm 2).

    Parameters
    ----------
    points : (N, 3) array_like of float
    params : Params, optional
        default ``Params()``.
    progress : callable(iteration, total, stats), optional
        called after each outer iteration.
    frame : CloudFrame, optional
        whole-cloud origin and lambda; computed from ``points`` when omitted.

    Returns
    -------
    DenoiseResult

    Examples
    --------
    >>> from mrpca.core import Params, denoise, synthetic
    >>> cloud = synthetic.two_planes(2000, angle=150, noise=0.01, seed=0)
    >>> result = denoise(cloud.points, Params(k=30, iterations=2))
    >>> result.positions.shape
    (2000, 3)
    """
    _check_workers(workers)
    if progress is not None and not callable(progress):
        raise InvalidParameters(f"progress must be a callable(iteration, total, stats), "
                                f"got {type(progress).__name__}")
    params, frame, pts = _prepare(points, params, frame)
    last = None
    for last in _outer_loop(pts, params, frame, workers):
        stats = last[2]
        if progress is not None:
            progress(len(stats), params.iterations, stats[-1])
    assert last is not None
    return _result(last, params, frame)


def denoise_steps(points, params: Params | None = None, *, frame: CloudFrame | None = None,
                  workers: int = -1) -> Iterator[DenoiseResult]:
    """:func:`denoise` one outer iteration at a time: yields the result after each (its
    ``stats`` so far; the last is what :func:`denoise` returns). The input is checked,
    and the frame computed, before the first iteration is asked for.

    Examples
    --------
    >>> from mrpca.core import Params, synthetic
    >>> cloud = synthetic.two_planes(2000, angle=150, noise=0.01, seed=0)
    >>> [len(r.stats) for r in denoise_steps(cloud.points, Params(k=30, iterations=3))]
    [1, 2, 3]
    """
    _check_workers(workers)
    params, frame, pts = _prepare(points, params, frame)
    return (_result(step, params, frame, copy=True)
            for step in _outer_loop(pts, params, frame, workers))


def _prepare(points, params: Params | None, frame: CloudFrame | None
             ) -> tuple[Params, CloudFrame, np.ndarray]:
    params = as_params(params)
    pts = validate_points(points, params)
    if frame is None:
        frame = CloudFrame.of(pts, params)
    else:
        _check_frame(frame, pts, params)
    for line in width_warnings(frame, params):
        warnings.warn(line, MRPCAWarning, stacklevel=3)
    resolved = frame.resolve(params)
    return resolved, frame.holding(resolved), pts


def _check_frame(frame: CloudFrame, pts: np.ndarray, params: Params) -> None:
    """InvalidParameters where a caller's ``frame`` is not one these points and params
    make (another cloud's: its count or bounding box; or other lambda0 / scale /
    automatic choices')."""
    if not isinstance(frame, CloudFrame):
        raise InvalidParameters(f"frame must be a CloudFrame (CloudFrame.of(points, "
                                f"params)), got {type(frame).__name__}")
    n = len(pts)
    if frame.n != n:
        raise InvalidParameters(f"the frame is a cloud of {frame.n} points, these are {n}")
    if tuple(pts.min(axis=0).tolist()) != frame.lower or \
            tuple(pts.max(axis=0).tolist()) != frame.upper:
        raise InvalidParameters("the frame is another cloud's (its bounding box is not "
                                "these points'): make it with CloudFrame.of(points, params)")
    if frame.lam != _lambda(params, frame.n, frame.lower, frame.upper, frame.rms_radius):
        raise InvalidParameters("the frame was made with another lambda0 or scale than "
                                "these params: make it with CloudFrame.of(points, params)")
    unresolved = automatic(params)
    if unresolved and frame.noise is None:
        raise InvalidParameters(f"{', '.join(unresolved)}='auto' need the frame's noise "
                                "estimate, which this frame was made without: make it with "
                                "CloudFrame.of(points, params)")


def _check_workers(workers) -> None:
    if isinstance(workers, bool) or not isinstance(workers, (int, np.integer)) or \
            not (workers == -1 or workers >= 1):
        raise InvalidParameters(f"workers must be -1 (every core) or an integer >= 1, "
                                f"got {workers!r}")


def _outer_loop(pts: np.ndarray, params: Params, frame: CloudFrame, workers: int):
    """Algorithm 2's loop: yields (positions in the local frame, the iteration's
    IterationResult, the stats so far, the outlier score) after each outer iteration."""
    original = pts - np.asarray(frame.origin)
    current = original.copy()
    normals = fit = levels = None
    stats: list[IterationStats] = []
    score = None
    for it in range(1, params.iterations + 1):
        t0 = time.perf_counter()
        res = iterate(current, original, normals, frame.lam, params, workers=workers,
                      iteration=it, prev_fit=fit, levels=levels)
        disp = np.linalg.norm(res.positions - current, axis=1)
        current, normals, fit, levels = res.positions, res.normals, res.best_fit, res.levels
        if score is None or not keeps_first_score(params):
            score = res.outlier_score
        stats.append(IterationStats(
            iteration=it, mean_displacement=float(disp.mean()),
            max_displacement=float(disp.max()),
            rpca_iters_mean=float(res.rpca_iters.mean()),
            rpca_iters_max=int(res.rpca_iters.max()),
            outlier_fraction=float(res.outlier_score.mean()),
            seconds=time.perf_counter() - t0))
        if it == params.iterations and params.spread_iterations:
            # after the last iteration: the points evened out along the surface
            # (mrpca.core.spread; the iteration's figures are MRPCA's own)
            current = spread(current, res.own_normals, params.spread_iterations,
                             workers=workers)
        if it == params.iterations and params.bilateral_passes:
            # then the bilateral pass (mrpca.core.bilateral), whose normals are the output's
            current, nrm = bilateral(current, params.bilateral_passes, res.own_normals,
                                     workers=workers)
            res = replace(res, own_normals=nrm)
        yield current, res, stats, score


def _result(step, params: Params, frame: CloudFrame, copy: bool = False) -> DenoiseResult:
    current, res, stats, score = step
    return DenoiseResult(positions=current + np.asarray(frame.origin), normals=res.own_normals,
                         outlier_score=score.copy() if copy else score,
                         stats=list(stats), lam=frame.lam, params=params, frame=frame)
