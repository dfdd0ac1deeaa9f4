"""MRPCA parameters: one validated, immutable value object and its presets.

Every parameter is described once, in :data:`PARAMETERS` (name, the paper's symbol,
type, range, default, help); the CLI's ``--help``, the service's process description
and validation all read that table, so they cannot drift apart.

Presets
-------
``Params()``
    the project's default: rotation- and translation-invariant, adapted to the cloud: K
    from the measured noise-to-spacing ratio (wider, and 8 outer iterations instead of 6,
    where the normals say the cloud is made of flat faces; 4 on a curved cloud with thin
    parts), lambda in units of each
    neighbourhood's robust residual scale, IRLS planes, best-fit normals on flat
    faces and eq. (2) measured against a fitted normal field, with the points' own normals
    and sigma_theta 20 instead of 15, on curved surfaces, planes that fit far worse than a
    point's best down-weighted, open boundaries put back (isotropic noise assumed; with
    ``boundary_blur=0``, noise along the normals, the bias of kNN balls on curved surfaces
    is taken back instead), a neighbourhood that holds two sheets (a thin part's two
    sides) solved on its centre's sheet only, and the points spread evenly within the
    surface after the last iteration (docs/algorithm.md has the measurements behind each
    choice).
``Params.paper()``
    the paper's recommended values (its Section 3.3: K=30, t=50, tol=1e-6 and sigma_theta=15
    deg, the low ends of K in (30, 100), t in {50, 100}, tol in {1e-6, 1e-12} and sigma_theta
    in (15, 30); tau=1e-6, 'in most of the results'; lambda0=1, Table 1's usual value; r=5,
    ours: the paper recommends no r, only 'as small as possible', and 5 is Table 1's value
    for four of its models) and its lambda rule lambda0 * d / sqrt(N), with the invariant
    choices of the default (local-PCA start, IRLS planes, d = sqrt(12) x RMS radius instead of the
    axis-aligned diagonal, the weights' normals and similarity, the fit tolerance, the
    open-boundary step, the curvature-bias correction and the spreading as the default has
    them; its neighbourhoods are Algorithm 2's K nearest, without the two-sides test).
``Params.faithful()``
    Algorithm 1 and 2 exactly as written in the paper: U initialised to [e1, e2], one
    Procrustes step per RPCA iteration, lambda = lambda0 * d_bb / sqrt(N) with the axis-aligned
    bounding-box diagonal, none of the project's additions (fit tolerance, open-boundary
    step, curvature-bias correction, curved similarity), the paper's recommended values.
``Params.table1(model)``
    one row of the paper's Table 1 (faithful algorithm, that row's values).
"""

from __future__ import annotations

import dataclasses
import functools
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .errors import InvalidParameters

__all__ = ["Params", "ParamSpec", "PARAMETERS", "PRESETS", "TABLE1", "as_params"]


@dataclass(frozen=True)
class ParamSpec:
    """Description of one parameter: what the CLI, the service and validation share."""

    name: str
    symbol: str
    type: type
    default: Any
    help: str
    minimum: float | None = None
    maximum: float | None = None
    exclusive_minimum: bool = False
    choices: tuple[str, ...] | None = None
    auto: bool = False  # also accepts the string "auto" (chosen from the cloud)

    def range_text(self) -> str:
        if self.choices:
            return "one of " + ", ".join(repr(c) for c in self.choices)
        if self.auto:
            return "'auto' or " + dataclasses.replace(self, auto=False).range_text()
        lo = "" if self.minimum is None else (
            f"> {self.minimum:g}" if self.exclusive_minimum else f">= {self.minimum:g}")
        hi = "" if self.maximum is None else f"<= {self.maximum:g}"
        kind = "an integer" if self.type is int else "a finite number"
        return " ".join(p for p in (kind, lo, "and" if lo and hi else "", hi) if p)


# Upper bounds on the iteration counts: five and ten times the largest of the paper's
# Table 1 (r = 20, t = 100). A run is stopped between outer iterations only, so a
# request for a billion iterations would hold a service's job slot and worker for good.
MAX_ITERATIONS = 100
MAX_RPCA_ITERS = 1000
#: tangential spreading moves after the last iteration (each is one kNN query of the cloud)
MAX_SPREAD_ITERATIONS = 20
#: the most bilateral passes (each one is a stage of a tiled run, and more than a few
#: smooth a curved surface away from itself)
MAX_BILATERAL_PASSES = 5

PARAMETERS: tuple[ParamSpec, ...] = (
    ParamSpec("k", "K", int, "auto", "neighbourhood size: points in each local RPCA fit, the "
              "point itself included; 'auto' picks it from the measured noise-to-spacing ratio, "
              "kept below the scales where features, curvature or thin parts show and up to 1.5x "
              "wider where the normals say the cloud is made of flat faces (20-400; down to "
              "16 where the flat-plane cap asks for 10 or fewer; times the points per "
              "position where the cloud repeats points exactly; at most the cloud's point "
              "count); a K given is taken from 3 up",
              minimum=3, auto=True),
    ParamSpec("iterations", "r", int, "auto", "outer MRPCA iterations (Algorithm 2); 'auto' "
              "is 6, or 8 where the normals say the cloud is made of flat faces (as for K), or 4 "
              "where thin parts turn its neighbourhoods into needles; at most 100", minimum=1,
              maximum=MAX_ITERATIONS, auto=True),
    ParamSpec("rpca_iters", "t", int, 50, "maximum RPCA iterations per neighbourhood "
              "(Algorithm 1; at most 1000)", minimum=1, maximum=MAX_RPCA_ITERS),
    ParamSpec("tol", "tol", float, 1e-6, "RPCA stop: relative change of the objective (P5) "
              "between two iterations", minimum=0.0),
    ParamSpec("lambda0", "λ0", float, 1.5, "outlier-sparsity multiplier (see scale): λ = λ0·d/√N, "
              "or λ0 × the local residual scale", minimum=0.0),
    ParamSpec("sigma_theta", "σθ", float, "auto", "normal-similarity bandwidth of eq. (2), "
              "degrees; 'auto' is the paper's 15 where the normals say the cloud is made of "
              "flat faces (as for K), 20 on curved surfaces, where the curved similarity "
              "leaves the normals' noise as the angle's main part", minimum=0.0,
              exclusive_minimum=True, auto=True),
    ParamSpec("similarity", "", str, "auto", "what eq. (2)'s angle is measured against: "
              "'angle' (the paper: the centre's normal), 'curved' (a departure: the normal "
              "that the centre's linear normal field, fitted to its columns' normals with "
              "eq. (2)'s weights, predicts at the column, so that curvature alone does not "
              "down-weight a curved neighbourhood's far columns) or 'auto' ('angle' where "
              "the normals say the cloud is made of flat faces, as for K, else 'curved')",
              choices=("auto", "curved", "angle")),
    ParamSpec("tau", "τ", float, 1e-6, "data-fidelity weight pulling each point toward its "
              "original position (P6); at most 1e9 (the paper's largest is 100; past about "
              "1e3 the RPCA average hardly moves the points, the open-boundary, crease and "
              "spreading steps still do)", minimum=0.0, maximum=1e9),
    ParamSpec("init", "U₀", str, "pca", "RPCA start of the procrustes solver (the others "
              "start from local PCA whatever it says): 'pca' (local PCA, rotation invariant) "
              "or 'canonical' (the paper's [e1, e2])", choices=("pca", "canonical")),
    ParamSpec("solver", "", str, "irls", "RPCA update: 'irls' (reweighted least-squares "
              "planes, the fastest), 'exact' (closed-form block updates of m, U, S and of O) or "
              "'procrustes' (the paper's single Procrustes step); all three minimise (P5)",
              choices=("irls", "exact", "procrustes")),
    ParamSpec("scale", "d", str, "local", "what λ0 multiplies: 'bbox' (the paper: λ = λ0·d_bb/√N, "
              "d_bb the axis-aligned box diagonal), 'rms' (λ = λ0·d/√N with d = √12 × the RMS "
              "radius, rotation invariant) or 'local' (λ = λ0 × each neighbourhood's robust "
              "residual scale, 1.4826 × median distance to its PCA plane)",
              choices=("rms", "bbox", "local")),
    ParamSpec("normal_source", "n̂", str, "auto", "which neighbourhood gives a point the normal "
              "eq. (2) weighs with: 'centre' (the paper: the one centred at the point), "
              "'best' (the best-fitting neighbourhood that contains the point, which keeps "
              "normals sharp next to creases), 'own' (the point's own unless one containing "
              "it fits 3x better: no facets on curved surfaces) or 'auto' ('best' where the "
              "normals say the cloud is made of flat faces, as for K, else 'own'); with "
              "'best' and 'own' the output normals are the point's own neighbourhood's "
              "unless the best fits 4x better", choices=("auto", "centre", "best", "own")),
    ParamSpec("fit_ratio", "c_fit", float, 2.5, "fit tolerance of the weights (a departure "
              "from the paper): a neighbourhood whose plane is more than this many times "
              "thicker than the thinnest plane that contained a point in the previous "
              "iteration adds its estimate of that point with its weight times (c_fit x "
              "thinnest / its thickness)^2, so planes straddling a crease stop rounding it; "
              "0 turns it off", minimum=0.0),
    ParamSpec("outlier_rule", "", str, "mad", "what the outlier score counts, per point, over "
              "the neighbourhoods containing it: 'mad' (first iteration, on the input: residual "
              "above 3.5 robust residual scales of the neighbourhood, and 1 for a point no point "
              "at another position has among its K nearest) or 'lambda' (the paper: last "
              "iteration, outlier column o_l non-zero)", choices=("mad", "lambda")),
    ParamSpec("boundary_blur", "σb", float, "auto", "the in-plane part of the noise, in the "
              "cloud's units: at open boundaries a point that its neighbourhood shows past "
              "the edge of the surface is moved back onto it, in the first two iterations (a "
              "departure from the paper); 'auto' uses the measured noise (isotropic noise "
              "assumed), 0 says the noise is along the normals only (range noise), which "
              "turns the step off and the curvature correction fully on; a width over 3 × the "
              "measured noise is warned of",
              minimum=0.0, auto=True),
    ParamSpec("curvature_sigma", "σc", float, "auto", "curvature-bias correction (a "
              "departure from the paper): a kNN ball around a noisy point holds more of the "
              "points that noise moved to the surface's concave side, so the planes sit "
              "σc² × H that way (H the mean curvature), and the last iteration moves each "
              "point back by it; in-plane noise moves points the other way by as much, so "
              "'auto' is the part of the measured noise beyond boundary_blur, √(σ² − σb²): "
              "0 for isotropic noise (the default), σ with boundary_blur=0; 0 turns it off; a "
              "width over 3 × the measured noise is warned of",
              minimum=0.0, auto=True),
    ParamSpec("crease_k", "Kc", int, "auto", "crease step (a departure from the paper): in "
              "the last iteration, a point whose Kc nearest neighbours hold two flat faces "
              "goes onto the nearer face's plane, fitted to that face's members, instead "
              "of their blend, which rounds the crease; not at corners, where a third face "
              "shows, nor on smooth bends, whose normals spread instead of jumping; 'auto' "
              "is 2K (at least 16) where the normals say the cloud is made of flat faces "
              "(as for K), else 0; 0, or any value under 16, turns it off",
              minimum=0, auto=True),
    ParamSpec("side_gate", "", float, "auto", "two sides of a thin part (a departure from "
              "the paper): where the heights of a centre's 3K nearest over their plane split "
              "in two groups more than this many of their pooled deviations apart (one noisy "
              "sheet: about 2.7) that cover the same patch of the plane (two sheets one "
              "above the other, not a crease or a cap), the neighbourhood solved is the K "
              "nearest on the centre's side, so the two sides of a part a few noise widths "
              "thick are not fitted by one plane; 'auto' is 3 where the noise estimate sees "
              "thin parts (legs, slats: needles), else 0; 3 for a cloud of thin sheets that "
              "are not needles (walls, plates); 0 turns it off (the paper)", minimum=0.0,
              auto=True),
    ParamSpec("spread_iterations", "", int, "auto", "tangential spreading (a departure "
              "from the paper): after the last iteration each point moves within its "
              "tangent plane away from its 10 nearest neighbours, this many times, evening "
              "out the spacing that projection leaves clumped (not next to creases, nor on "
              "an open rim); 'auto' is 5 where the measured noise is at least half the "
              "point spacing, else 0 (the input's in-plane positions are still the "
              "samples'); 0 turns it off (the paper); at most 20",
              minimum=0, maximum=MAX_SPREAD_ITERATIONS, auto=True),
    ParamSpec("bilateral_passes", "", int, "auto", "a final bilateral pass (a departure "
              "from the paper): after the last iteration and the spreading moves, each "
              "point is projected onto the tangent planes of its 32 nearest neighbours "
              "(their normals from their own 33 nearest), weighed by distance and by how "
              "far their normals turn from its own (30 degrees), this many times; 'auto' "
              "is 1 where the facet statistic reads curved surfaces and the noise estimate "
              "sees no thin parts nor repeated points, else 0; 0 turns it off (the "
              "paper); at most 5",
              minimum=0, maximum=MAX_BILATERAL_PASSES, auto=True),
    ParamSpec("density_ref", "ρ_ref", float, "auto", "K per point where the density "
              "varies (a departure from the paper): each point's neighbourhood holds K x "
              "(its density / density_ref)^(2/3) points, rounded to a factor of 2^(j/2) "
              "from 1 to 2.8 (K grows where the cloud is denser than density_ref, never "
              "shrinks), its density read in its surface's plane on the input (the "
              "64 nearest's spread, its 16 nearest's median), in points per squared unit of "
              "the cloud; 'auto' is the cloud's median density where it varies (its 90th "
              "percentile over its 10th above 2.6: a scan whose density falls with the "
              "distance), else 0, and 0 wherever K is given; 0 gives every point the same K "
              "(the paper)", minimum=0.0, auto=True),
    ParamSpec("engine", "", str, "auto", "kernels of the RPCA solve, open-boundary step, "
              "curvature and accumulation: 'numba' (compiled; an error where numba is not "
              "installed), 'numpy' (batched arrays) or 'auto' (numba when installed); the "
              "two agree to rounding", choices=("auto", "numba", "numpy")),
)

_SPECS = {p.name: p for p in PARAMETERS}

_PAPER = dict(k=30, iterations=5, rpca_iters=50, tol=1e-6, lambda0=1.0, sigma_theta=15.0,
              tau=1e-6, scale="rms", side_gate=0.0, density_ref=0.0)
_FAITHFUL_ALGO = dict(init="canonical", solver="procrustes", scale="bbox",
                      normal_source="centre", outlier_rule="lambda", boundary_blur=0.0,
                      fit_ratio=0.0, curvature_sigma=0.0, similarity="angle", crease_k=0,
                      spread_iterations=0, side_gate=0.0, density_ref=0.0,
                      bilateral_passes=0)

#: The paper's Table 1: K, lambda0, r, t, tol, sigma_theta, tau per model.
TABLE1: dict[str, dict[str, float]] = {
    "fandisk": dict(k=30, lambda0=1, iterations=20, rpca_iters=100, tol=1e-12, sigma_theta=15,
                    tau=1e-6),
    "box": dict(k=100, lambda0=1, iterations=10, rpca_iters=50, tol=1e-6, sigma_theta=15,
                tau=1e-6),
    "armadillo": dict(k=30, lambda0=1, iterations=5, rpca_iters=50, tol=1e-6, sigma_theta=30,
                      tau=1e-6),
    "anchor": dict(k=30, lambda0=1.0, iterations=5, rpca_iters=50, tol=1e-6, sigma_theta=45,
                   tau=100),
    "ramesses": dict(k=100, lambda0=1, iterations=10, rpca_iters=100, tol=1e-12,
                     sigma_theta=20, tau=1e-6),
    "ball": dict(k=100, lambda0=1, iterations=3, rpca_iters=100, tol=1e-12, sigma_theta=15,
                 tau=1e-6),
    "face": dict(k=30, lambda0=1.0, iterations=10, rpca_iters=50, tol=1e-6, sigma_theta=30,
                 tau=1e-6),
    "fertility": dict(k=30, lambda0=0.5, iterations=3, rpca_iters=50, tol=1e-6,
                      sigma_theta=30, tau=1e-6),
    "carter": dict(k=300, lambda0=0.35, iterations=5, rpca_iters=100, tol=1e-12,
                   sigma_theta=15, tau=1e-6),
    "iron-vise": dict(k=100, lambda0=0.1, iterations=20, rpca_iters=100, tol=1e-12,
                      sigma_theta=20, tau=1e-4),
    "vienna-cathedral": dict(k=150, lambda0=1.0, iterations=5, rpca_iters=50, tol=1e-6,
                             sigma_theta=20, tau=0.1),
    "shutter": dict(k=100, lambda0=1.0, iterations=10, rpca_iters=100, tol=1e-12,
                    sigma_theta=15, tau=0.1),
    "octahedron": dict(k=100, lambda0=2, iterations=12, rpca_iters=100, tol=1e-12,
                       sigma_theta=15, tau=1e-6),
}


#: every name :meth:`Params.preset` accepts
PRESETS: tuple[str, ...] = ("default", "paper", "faithful", *TABLE1)


def _check(spec: ParamSpec, value: Any) -> Any:
    """Validate and normalise one value against its spec; raise InvalidParameters."""
    bad = f"{spec.name} ({spec.symbol}) must be {spec.range_text()}, got {value!r}" \
        if spec.symbol else f"{spec.name} must be {spec.range_text()}, got {value!r}"
    if isinstance(value, str):
        value = value.lower()  # words in any case, as the CLI and the server take them
    if spec.auto and value == "auto":
        return value
    if spec.choices is not None:
        if not isinstance(value, str) or value not in spec.choices:
            raise InvalidParameters(bad)
        return value
    if isinstance(value, bool):
        raise InvalidParameters(bad)
    if spec.type is int:
        if isinstance(value, np.integer):
            value = int(value)
        elif isinstance(value, (float, np.floating)) and float(value).is_integer() and \
                abs(value) <= 2.0 ** 53:
            value = int(value)  # 40.0 is 40 (numpy's float32 too); 1e30 is no count
        if not isinstance(value, int):
            raise InvalidParameters(bad)
    else:
        if isinstance(value, (str, bytes)) or type(value).__name__ in ("bool", "bool_"):
            raise InvalidParameters(bad)
        try:
            value = float(value)
        except (TypeError, ValueError, OverflowError):  # 10**400 is no float
            raise InvalidParameters(bad) from None
        if not math.isfinite(value):
            raise InvalidParameters(bad)
    if spec.minimum is not None:
        if value < spec.minimum or (spec.exclusive_minimum and value == spec.minimum):
            raise InvalidParameters(bad)
    if spec.maximum is not None and value > spec.maximum:
        raise InvalidParameters(bad)
    return value


@dataclass(frozen=True)
class Params:
    """Validated MRPCA parameters (see :data:`PARAMETERS` for every field's meaning).

    >>> Params(k=40).k
    40
    >>> Params(k=2)
    Traceback (most recent call last):
    ...
    mrpca.core.errors.InvalidParameters: k (K) must be 'auto' or an integer >= 3, got 2
    """

    k: int = _SPECS["k"].default
    iterations: int = _SPECS["iterations"].default
    rpca_iters: int = _SPECS["rpca_iters"].default
    tol: float = _SPECS["tol"].default
    lambda0: float = _SPECS["lambda0"].default
    sigma_theta: float = _SPECS["sigma_theta"].default
    similarity: str = _SPECS["similarity"].default
    tau: float = _SPECS["tau"].default
    init: str = _SPECS["init"].default
    solver: str = _SPECS["solver"].default
    scale: str = _SPECS["scale"].default
    normal_source: str = _SPECS["normal_source"].default
    fit_ratio: float = _SPECS["fit_ratio"].default
    outlier_rule: str = _SPECS["outlier_rule"].default
    boundary_blur: float = _SPECS["boundary_blur"].default
    curvature_sigma: float = _SPECS["curvature_sigma"].default
    crease_k: int = _SPECS["crease_k"].default
    side_gate: float = _SPECS["side_gate"].default
    spread_iterations: int = _SPECS["spread_iterations"].default
    bilateral_passes: int = _SPECS["bilateral_passes"].default
    density_ref: float = _SPECS["density_ref"].default
    engine: str = field(default=_SPECS["engine"].default, compare=False)

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            object.__setattr__(self, f.name, _check(_SPECS[f.name], getattr(self, f.name)))

    # -- presets ---------------------------------------------------------------------
    @classmethod
    def paper(cls, **overrides: Any) -> Params:
        """The paper's recommended values with the default (invariant) algorithm."""
        return cls(**{**_PAPER, **overrides})

    @classmethod
    def faithful(cls, **overrides: Any) -> Params:
        """Algorithms 1 and 2 exactly as the paper writes them, its recommended values."""
        return cls(**{**_PAPER, **_FAITHFUL_ALGO, **overrides})

    @classmethod
    def table1(cls, model: str, **overrides: Any) -> Params:
        """A row of the paper's Table 1 (faithful algorithm)."""
        key = model.lower().replace(" ", "-") if isinstance(model, str) else model
        if key not in TABLE1:
            raise InvalidParameters(
                f"unknown Table 1 model {model!r}; known: {', '.join(sorted(TABLE1))}")
        return cls(**{**_PAPER, **_FAITHFUL_ALGO, **TABLE1[key], **overrides})

    @classmethod
    def preset(cls, name: str, **overrides: Any) -> Params:
        """A preset by name (any case): 'default', 'paper', 'faithful' or a Table 1
        model."""
        key = name.lower() if isinstance(name, str) else name
        if key == "default":
            return cls(**overrides)
        if key in ("paper", "faithful"):
            return getattr(cls, key)(**overrides)
        if key not in TABLE1 and not (isinstance(key, str)
                                      and key.replace(" ", "-") in TABLE1):
            raise InvalidParameters(f"unknown preset {name!r}; known: default, paper, "
                                    f"faithful, {', '.join(sorted(TABLE1))}")
        return cls.table1(name, **overrides)

    # -- helpers ---------------------------------------------------------------------
    @property
    def is_faithful(self) -> bool:
        """True when every algorithmic choice is the paper's."""
        return all(getattr(self, k) == v for k, v in _FAITHFUL_ALGO.items())

    def replace(self, **changes: Any) -> Params:
        """A copy with some fields changed (validated again)."""
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> Params:
        if not isinstance(data, Mapping):
            raise InvalidParameters(f"parameters must be a mapping of names to values, "
                                    f"got {type(data).__name__}")
        unknown = set(data) - set(_SPECS)
        if unknown:
            raise InvalidParameters(
                f"unknown parameter(s) {', '.join(sorted(unknown))}; known: "
                f"{', '.join(_SPECS)}")
        return cls(**data)


_dataclass_init = Params.__init__


@functools.wraps(_dataclass_init)
def _checked_init(self, *args: Any, **kwargs: Any) -> None:
    unknown = set(kwargs) - set(_SPECS)
    if unknown:  # InvalidParameters naming the known ones, not a TypeError
        raise InvalidParameters(f"unknown parameter(s) {', '.join(sorted(unknown))}; "
                                f"known: {', '.join(_SPECS)}")
    _dataclass_init(self, *args, **kwargs)


Params.__init__ = _checked_init


def as_params(params: Params | None) -> Params:
    """``params``, or the defaults for None; InvalidParameters for anything else (a dict
    is not taken silently: ``Params(**d)`` or ``Params.from_dict(d)`` makes one)."""
    if params is None:
        return Params()
    if not isinstance(params, Params):
        hint = " (Params(**d) or Params.from_dict(d) makes one)" \
            if isinstance(params, Mapping) else ""
        raise InvalidParameters(f"params must be an mrpca.core.Params{hint}, got "
                                f"{type(params).__name__}")
    return params
