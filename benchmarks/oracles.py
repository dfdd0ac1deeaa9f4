"""Studies with an oracle: what a choice could give if the true surface or noise told it.

    python -m benchmarks.oracles k        # K / 2 where the surface bends most
    python -m benchmarks.oracles stop     # an earlier iteration where the part is thin
    python -m benchmarks.oracles sigma    # the true noise in place of the measured one
    python -m benchmarks.oracles k --cases "spot nrm 1.0%,stanford-bunny nrm 1.0%"

The notes (docs/benchmarks/README.md) had named a per-point K chosen from the local
curvature against the noise, and a per-point stop at thin parts, as the leads for the
organic and thin rows, and the noise estimate reads high on most of those clouds. Each study
bounds one of these with the ground truth (the noise-free surface, the true sigma):

* ``k``: the default is run once with its K and once with K / 2, and each point takes
  the second run's position where |H| r_K (the mean curvature of the noise-free surface
  at its clean position, from a quadric fitted to its 30 nearest clean points, times the
  distance to its K-th nearest) is above the cloud's 50th, 70th, 85th or 95th percentile;
* ``stop``: the default's positions after iteration 1, 2 or 3 (before the spreading
  step, which runs after the last) where the point's part is thinner than 2, 3 or 4
  sigma (the distance from its clean position to the nearest of its 200 nearest clean
  points whose normal is over 134 deg from its own: at 2% noise a part's other side can
  lie past them, the camel 2% reads 32% of its surface thinner than 3 sigma where the
  exact ``Truth.thin`` reads 49%), the default's output elsewhere;
* ``sigma``: the default, then the default as a perfect noise estimate would resolve
  it, ``boundary_blur`` (the in-plane noise, whose 'auto' is the measured sigma) the
  case's true sigma and ``curvature_sigma`` 0 (its 'auto' is the measured noise beyond
  the blur, which the true blur alone would leave on where the estimate reads high),
  then ``boundary_blur`` 0 (told the noise lies along the normals, which turns the
  curvature correction fully on): on curved clouds with thin parts or tight bends the
  estimate reads up to 1.4x the true noise; this bounds what a truer estimate would
  give.

Printed: each figure over the best baseline (< 1 ahead), a star where behind.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

if __package__ in (None, ""):
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from mrpca.core import Params, denoise, denoise_steps  # noqa: E402
from mrpca.core.curvature import mean_curvature  # noqa: E402

from benchmarks.accuracy import case_from  # noqa: E402
from benchmarks.scoring import prepare, thickness  # noqa: E402
from benchmarks.table import check_labels, fmt, output_margins, table_cases  # noqa: E402

CASES = {
    "k": ("punet_camel iso 1.0%", "spot nrm 1.0%", "punet_camel nrm 1.0%",
          "punet_camel 10K iso 2.0%r", "stanford-bunny nrm 1.0%", "fandisk nrm 1.0%"),
    "stop": ("punet_chair nrm 1.0%", "punet_chair 10K iso 2.0%r", "punet_camel nrm 2.0%"),
    "sigma": ("rocker-arm nrm 1.0%", "rocker-arm nrm 2.0%", "rocker-arm iso 1.0%",
              "punet_chair nrm 1.0%", "punet_chair iso 1.0%", "punet_chair 10K iso 2.0%r",
              "fertility nrm 1.0%", "fertility iso 1.0%", "fandisk iso 2.0%",
              "spot nrm 1.0%", "punet_camel iso 1.0%"),
}
PERCENTILES = (50, 70, 85, 95)
THIN_SIGMAS = (2, 3, 4)


def bend(clean: np.ndarray, normals: np.ndarray, k: int) -> np.ndarray:
    """|H| x r_K at each clean point: how far its K-ball bends off a plane, in units of
    its own radius."""
    tree = cKDTree(clean)
    _, idx = tree.query(clean, 30, workers=-1)
    n = np.nan_to_num(normals)
    H = np.abs(np.nan_to_num(mean_curvature(clean[idx], n, np.ones(idx.shape, bool))))
    return H * tree.query(clean, [k], workers=-1)[0][:, 0]


def _k_study(truth, ev) -> None:
    pts = truth.cloud.points
    full = denoise(pts, Params())
    k = full.params.k
    half = denoise(pts, Params(k=max(8, k // 2)))
    q = bend(truth.cloud.clean, truth.cloud.normals, k)
    print(f"{truth.case.label} K {k} | K: {ev(full.positions)} | K/2: {ev(half.positions)}")
    for p in PERCENTILES:
        mix = np.where((q > np.percentile(q, p))[:, None], half.positions, full.positions)
        print(f"    K/2 on the {100 - p}% that bend most: {ev(mix)}", flush=True)


def _stop_study(truth, ev) -> None:
    steps = [r.positions for r in denoise_steps(truth.cloud.points, Params())]
    th = thickness(truth.cloud.clean, truth.cloud.normals) / truth.cloud.sigma
    print(f"{truth.case.label} iterations {len(steps)} | default: {ev(steps[-1])}")
    for it in (1, 2, 3):
        print(f"    all after iteration {it}: {ev(steps[it - 1])}")
        for t in THIN_SIGMAS:
            thin = th < t
            mix = np.where(thin[:, None], steps[it - 1], steps[-1])
            print(f"    after {it} where thinner than {t} sigma ({thin.mean():.2f} of "
                  f"points): {ev(mix)}", flush=True)


def _sigma_study(truth, ev) -> None:
    pts, sigma = truth.cloud.points, truth.cloud.sigma
    default = denoise(pts, Params())
    measured = default.frame.noise.measured_sigma / sigma
    print(f"{truth.case.label} measured sigma {measured:.2f} x true | default: "
          f"{ev(default.positions)}")
    exact = Params(boundary_blur=sigma, curvature_sigma=0.0)
    print(f"    boundary_blur = true sigma, curvature_sigma = 0: "
          f"{ev(denoise(pts, exact).positions)}")
    print(f"    boundary_blur = 0: {ev(denoise(pts, Params(boundary_blur=0.0)).positions)}",
          flush=True)


STUDIES = {"k": _k_study, "stop": _stop_study, "sigma": _sigma_study}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m benchmarks.oracles",
                                 description=__doc__.split("\n\n")[0])
    ap.add_argument("study", choices=sorted(STUDIES))
    ap.add_argument("--cases", default="", help="comma-separated labels (default: the "
                    "study's rows behind and a few ahead)")
    args = ap.parse_args(argv)
    labels = [c.strip() for c in args.cases.split(",") if c.strip()] or list(CASES[args.study])
    check_labels(ap, labels)
    for key, _label, base in table_cases(labels):
        truth = prepare(case_from(key))

        def ev(pos, truth=truth, base=base):
            return fmt(output_margins(truth, pos, base))

        STUDIES[args.study](truth, ev)
    return 0


if __name__ == "__main__":
    sys.exit(main())
