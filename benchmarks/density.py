"""A study: clouds whose density varies, and what one K for the whole cloud costs there.

    python -m benchmarks.density                        # fandisk, 150K drawn, 1% along the normals
    python -m benchmarks.density --offset 0.3           # a scanner farther off: density varies less
    python -m benchmarks.density --dataset stanford-bunny --mults 0.5,1,2
    python -m benchmarks.density --spread               # how much the density varies, here
                                                        # and on every cloud of the table
    python -m benchmarks.density --compare fandisk,spot # one K against the default's K per point

The accuracy table's clouds are sampled uniformly by area. A terrestrial scan or a
photogrammetric cloud is not: its density falls with the distance from the scanner or
the cameras. This study draws a case's noisy cloud (``benchmarks.datasets``, the same
noise, ground truth the mesh), then keeps each point with probability (r_min / r)^2, r
the distance of its clean position from a "scanner" placed ``offset`` x the box's
extent beyond its lowest corner (lo - offset x (hi - lo)). The kept cloud is split into quartiles by
its own density (the distance from each noisy point to its 16th nearest, which is what
a per-region rule could read), and denoised by the default and by the default with K
times each multiplier (every other parameter automatic). Printed: RMSE to the true
surface per quartile (1e-3 x d_bb, densest first), and the RMSE each quartile's best
multiplier would give the whole cloud, an oracle bound on a K chosen per region; then,
for each ``--gammas`` exponent, a rule that needs no ground truth: K x
:func:`density_multiplier`, K growing as the density to the power gamma, approximated by
each point taking the run whose multiplier is nearest its own (in log). The figures and
why gamma 2/3: docs/benchmarks/README.md, "Clouds whose density varies".
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

if __package__ in (None, ""):
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from mrpca.core import CloudFrame, Params, denoise  # noqa: E402
from mrpca.core import density as core_density  # noqa: E402
from mrpca.core.density import SPREAD_GATE  # noqa: E402
from mrpca.core.knn import KnnIndex  # noqa: E402

from benchmarks.datasets import Case, make_cloud  # noqa: E402
from benchmarks.scoring import UNIT  # noqa: E402

#: the density a per-region rule would read: the distance to the 16th nearest point
DENSITY_K = 16


def thinned(case: Case, offset: float, seed: int = 1):
    """``case``'s noisy cloud, each point kept with probability (r_min / r)^2 (r: from a
    scanner ``offset`` x the box's extent beyond its lowest corner)."""
    cloud = make_cloud(case)
    lo, hi = cloud.clean.min(axis=0), cloud.clean.max(axis=0)
    r = np.linalg.norm(cloud.clean - (lo - offset * (hi - lo)), axis=1)
    keep = np.random.default_rng(seed).random(len(r)) < (r.min() / r) ** 2
    return dataclasses.replace(cloud, points=cloud.points[keep], clean=cloud.clean[keep],
                               normals=cloud.normals[keep], is_outlier=cloud.is_outlier[keep])


def spacing(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Each point's distance to its :data:`DENSITY_K`-th nearest, and that distance's
    median over the point's DENSITY_K nearest (itself first): the spacing a rule reads
    over a patch (one point's own distance scatters more), from one query."""
    dist, near = cKDTree(points).query(points, DENSITY_K + 1, workers=-1)
    own = dist[:, -1]
    return own, np.median(own[near[:, :DENSITY_K]], axis=1)


def inplane_density(points: np.ndarray) -> np.ndarray:
    """Each point's density read in its surface's plane, as the default's per-point K
    reads it (:func:`mrpca.core.density.inplane_density`): unlike the distance to the
    16th nearest (which the noise and a thin part's second side both shorten) it reads
    the sampling alone."""
    return core_density.inplane_density(KnnIndex(np.asarray(points, dtype=np.float64)))[0]


def density_spread(points: np.ndarray) -> tuple[float, float]:
    """How much a cloud's density varies: the 90th over the 10th percentile of
    :func:`inplane_density`, and the same of the density the distance to the 16th
    nearest gives (its median over the 16 nearest, squared inverse), for comparison."""
    return (core_density.density_spread(inplane_density(points)),
            core_density.density_spread(spacing(points)[1] ** -2.0))


def table_spread() -> int:
    """Print :func:`density_spread` of every noisy cloud of the full accuracy table, its
    gross outliers included (what the default would read)."""
    from benchmarks.accuracy import full_cases

    worst, on = 0.0, 0
    for case in full_cases():
        points = make_cloud(case).points
        plane, knn = density_spread(points)
        worst = max(worst, plane)
        # what the default decides, from the frame's own sample (mrpca.core.density)
        gate = CloudFrame.of(points, Params()).noise.density > 0
        on += gate
        print(f"  {case.dataset:18s} {case.n:6d} {case.noise_kind:9s} {case.sigma:.3f} "
              f"outliers {case.outliers:g}: in-plane {plane:.2f}, from the 16th nearest "
              f"{knn:.2f}; K per point {'on' if gate else 'off'}", flush=True)
    print(f"  the table's largest in-plane spread: {worst:.2f} (gate {SPREAD_GATE}); K per "
          f"point on in {on} of its clouds")
    return 0


def compare(datasets: list[str], n: int, sigma: float, offset: float) -> int:
    """For each case (along the normals and isotropic) thinned as :func:`thinned` does:
    the RMSE (1e-3 x d_bb) of one K (``density_ref=0``) and of the default, K per point
    where the density varies (:mod:`mrpca.core.density`)."""
    print(f"{n} drawn, noise {sigma:g} of d_bb, scanner offset {offset:g}; RMSE in 1e-3 d_bb")
    for name in datasets:
        for kind in ("normal", "isotropic"):
            cloud = thinned(Case(name, n=n, noise_kind=kind, sigma=sigma), offset)
            unit = UNIT * cloud.d_bb
            got = []
            for params in (Params(density_ref=0.0), Params()):
                res = denoise(cloud.points, params)
                got.append(rmse(cloud.surface.distance(res.positions) / unit))
            print(f"  {name:16s} {kind:9s} {len(cloud.points):6d} kept: one K {got[0]:6.3f}, "
                  f"K per point {got[1]:6.3f} (x{got[1] / got[0]:.3f}"
                  f"{'' if res.params.density_ref else '; off: too even'})", flush=True)
    return 0


def density_multiplier(smooth: np.ndarray, gamma: float) -> np.ndarray:
    """The rule's multiplier of K at each point: (the median spacing over the point's
    own)^(2 gamma), K growing as the density to the power ``gamma``; ``smooth`` the
    patch spacing of :func:`spacing`. On a uniform plane the multiplier at gamma 2/3 is
    still x 0.82-1.26 over 90% of the points."""
    return (np.median(smooth) / smooth) ** (2 * gamma)


def rmse(dist: np.ndarray, where: np.ndarray | None = None) -> float:
    """RMS of ``dist`` (over ``where``)."""
    return float(np.sqrt(np.mean((dist if where is None else dist[where]) ** 2)))


def by_quartile(dist: np.ndarray, band: np.ndarray) -> str:
    """The RMSE of ``dist`` in each density quartile (``band`` 0..3) and over all."""
    return (" ".join(f"{rmse(dist, band == b):6.3f}" for b in range(4))
            + f" | all {rmse(dist):.3f}")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m benchmarks.density",
                                 description=__doc__.split("\n\n")[0])
    ap.add_argument("--dataset", default="fandisk")
    ap.add_argument("--n", type=int, default=150_000, help="points drawn before thinning")
    ap.add_argument("--sigma", type=float, default=0.01, help="noise, a fraction of d_bb")
    ap.add_argument("--noise-kind", default="normal", choices=("normal", "isotropic"))
    ap.add_argument("--offset", type=float, default=0.03,
                    help="the scanner's distance beyond the box's corner, in box extents")
    ap.add_argument("--mults", default="0.5,0.75,1,1.5,2,3", help="multipliers of the default K")
    ap.add_argument("--gammas", type=lambda t: [float(g) for g in t.split(",")],
                    default=[0.5, 2 / 3, 1.0], help="exponents of the density rule")
    ap.add_argument("--spread", action="store_true",
                    help="print how much the density varies (density_spread) on the thinned "
                         "cloud and on every cloud of the accuracy table, then stop")
    ap.add_argument("--compare", type=lambda t: t.split(","), metavar="DATASET,...",
                    help="only print one K against the default's K per point on each of "
                         "these cases, along the normals and isotropic, then stop")
    args = ap.parse_args(argv)
    if args.compare:
        return compare(args.compare, args.n, args.sigma, args.offset)
    mults = sorted({float(m) for m in args.mults.split(",")})
    cloud = thinned(Case(args.dataset, n=args.n, noise_kind=args.noise_kind,
                         sigma=args.sigma), args.offset)
    pts, unit = cloud.points, UNIT * cloud.d_bb
    d, smooth = spacing(pts)
    band = np.digitize(d, np.quantile(d, [0.25, 0.5, 0.75]))  # 0: the densest quartile
    spread = (np.median(d[band == 3]) / np.median(d[band == 0])) ** 2
    print(f"{args.dataset}: {len(pts)} of {args.n} points kept; density of the sparsest "
          f"quartile over the densest's (medians): 1/{spread:.1f}")
    if args.spread:
        plane, knn = density_spread(pts)
        print(f"  density spread (90th / 10th percentile): in-plane {plane:.2f}, from the "
              f"16th nearest {knn:.2f}; the accuracy table's clouds:", flush=True)
        return table_spread()
    k0, dist = 0, {}
    # one K for the whole cloud (density_ref=0; a K given is every point's anyway)
    for m in [1.0] + [m for m in mults if m != 1.0]:  # K x m needs the default's K
        t0 = time.perf_counter()
        res = denoise(pts, Params(density_ref=0.0) if m == 1.0 else
                      Params(k=max(8, round(k0 * m))))
        k0 = k0 or res.params.k
        dist[m] = cloud.surface.distance(res.positions) / unit
        print(f"  K {res.params.k:4d} (x{m:g}): RMSE by quartile, densest first "
              f"{by_quartile(dist[m], band)}  ({time.perf_counter() - t0:.0f} s)", flush=True)
    best = [min(dist, key=lambda m, b=b: rmse(dist[m], band == b)) for b in range(4)]
    oracle = np.choose(band, [dist[m] for m in best])
    print("  best multiplier per quartile: " + " ".join(f"x{m:g}" for m in best)
          + f"; each quartile at its best: RMSE {rmse(oracle):.3f} against one K's "
          f"{rmse(dist[1.0]):.3f}")
    t0 = time.perf_counter()
    res = denoise(pts, Params())  # the default: K per point where the density varies
    own = cloud.surface.distance(res.positions) / unit
    print(f"  the default, K per point (density_ref {res.params.density_ref:.4g}"
          f"{': off, the density varies too little' if not res.params.density_ref else ''})"
          f": RMSE by quartile {by_quartile(own, band)}  ({time.perf_counter() - t0:.0f} s)",
          flush=True)
    # a rule, no oracle: K x (median spacing / own spacing)^(2 gamma), i.e. K growing as
    # density^gamma, each point taking the run whose multiplier is nearest its own (in log)
    runs = np.array(sorted(dist))
    for gamma in args.gammas:
        want = np.log(density_multiplier(smooth, gamma))
        pick = np.abs(want[:, None] - np.log(runs)[None, :]).argmin(axis=1)
        ruled = np.array([dist[m] for m in runs])[pick, np.arange(len(d))]
        print(f"  K x density^{gamma:g} (x{runs[0]:g}-x{runs[-1]:g}): RMSE by quartile "
              f"{by_quartile(ruled, band)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
