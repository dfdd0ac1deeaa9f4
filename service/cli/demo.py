"""``mrpca demo``: the quick-start job, end to end on this machine.

Generates a noisy cloud with exact ground truth (two planes meeting at a crease, or a
cube), writes it to a binary PLY file, denoises it through the tiled Dask path
(:func:`mrpca.worker.denoise_file`) on an embedded local cluster, reads the result back
and prints one before/after accuracy line against the true surface.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path

import numpy as np
from mrpca.core import Params, synthetic
from mrpca.core.errors import InvalidParameters
from mrpca.core.io import make_folder, read_cloud

from .progress import ProgressBar

NAME = "demo"
HELP = "denoise a generated cloud through the tiled Dask path and print its accuracy"

SHAPES = {"planes": lambda n, noise, seed: synthetic.two_planes(n, 150.0, noise=noise,
                                                                seed=seed),
          "cube": lambda n, noise, seed: synthetic.cube(n, noise=noise, seed=seed)}


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--shape", choices=tuple(SHAPES), default="planes",
                   help="two planes at 150 degrees, or a cube [default: planes]")
    p.add_argument("--points", type=int, default=100_000,
                   help="points in the cloud, at least 1000 [default: 100000]")
    p.add_argument("--noise", type=float, default=0.005,
                   help="noise sigma along the normals, as a fraction of the bounding-box "
                        "diagonal, in (0, 0.2) [default: 0.005]")
    p.add_argument("--tiles", type=int, default=4,
                   help="split the cloud into about this many tiles, at least 1 "
                        "[default: 4]")
    p.add_argument("--workers", type=int, default=None,
                   help="worker processes of the embedded cluster [default: one per core]")
    p.add_argument("--scheduler", metavar="ADDRESS",
                   help="use this Dask scheduler instead of an embedded cluster")
    p.add_argument("--seed", type=int, default=0,
                   help="seed of the noise (an integer >= 0) [default: 0]")
    p.add_argument("--keep", type=Path, metavar="DIR",
                   help="keep the input and output PLY files in DIR")
    p.add_argument("--progress", action=argparse.BooleanOptionalAction, default=None,
                   help="a progress bar on stderr [default: when stderr is a terminal]")
    p.add_argument("--json", action="store_true", help="print the figures as JSON")


def write_ply(path: Path, points: np.ndarray) -> None:
    """A minimal binary PLY of float64 x, y, z."""
    header = (f"ply\nformat binary_little_endian 1.0\nelement vertex {len(points)}\n"
              "property double x\nproperty double y\nproperty double z\nend_header\n")
    with open(path, "wb") as fh:
        fh.write(header.encode("ascii"))
        fh.write(np.ascontiguousarray(points, dtype="<f8").tobytes())


def _rmse(cloud, positions) -> float:
    d = cloud.surface.distance(positions)
    return float(np.sqrt(np.mean(d * d)))


def run(args: argparse.Namespace) -> int:
    from mrpca.worker import denoise_file

    if args.points < 1000:
        raise InvalidParameters(f"--points must be at least 1000, got {args.points}")
    if not 0 < args.noise < 0.2:
        raise InvalidParameters(f"--noise must be in (0, 0.2), got {args.noise}")
    if args.seed < 0:
        raise InvalidParameters(f"--seed must be at least 0, got {args.seed}")
    if args.tiles < 1:
        raise InvalidParameters(f"--tiles must be at least 1, got {args.tiles}")
    cloud = SHAPES[args.shape](args.points, args.noise, args.seed)
    show = args.progress if args.progress is not None else sys.stderr.isatty()
    bar = ProgressBar("tile-stages") if show else None
    with tempfile.TemporaryDirectory(prefix="mrpca-demo-") as tmp:
        folder = make_folder(args.keep, "--keep") if args.keep else Path(tmp)
        src, dst = folder / f"{args.shape}-noisy.ply", folder / f"{args.shape}-denoised.ply"
        write_ply(src, cloud.points)

        def progress(done, total, info):
            if bar is not None:
                bar.update(done, total, f"tile {info.get('tile')} stage {info.get('stage')}")

        try:
            res = denoise_file(src, dst, Params(), scheduler=args.scheduler,
                               workers=args.workers,
                               tile_points=max(1, -(-args.points // args.tiles)),
                               progress=progress)
        finally:
            if bar is not None:
                bar.close()
        out = read_cloud(dst).points
    before, after = _rmse(cloud, cloud.points), _rmse(cloud, out)
    d_bb = cloud.d_bb
    figures = dict(shape=args.shape, points=res.count, tiles=res.tiles, k=res.params.k,
                   iterations=res.params.iterations, seconds=res.seconds,
                   rmse_before=before / d_bb, rmse_after=after / d_bb,
                   improvement=before / after if after > 0 else float("inf"))
    if args.json:
        print(json.dumps(figures, indent=2))
    else:
        tiles = f"{res.tiles} tile{'s' * (res.tiles != 1)}"
        print(f"{args.shape}: {res.count} points, {tiles}, K={res.params.k}, "
              f"{res.params.iterations} iterations, {res.seconds:.1f} s | RMSE to the true "
              f"surface {before / d_bb:.2e} -> "
              f"{after / d_bb:.2e} x d_bb ({figures['improvement']:.1f}x lower)")
    return 0
