"""``mrpca eval OUT --truth TRUTH``: accuracy of a denoised cloud against a truth.

A mesh truth (OBJ, OFF or PLY with faces) gives exact point-to-triangle distances
(:class:`mrpca.core.metrics.TriangleSurface`); a point truth gives nearest-point
distances. Figures are also given as fractions of the truth's bounding-box diagonal.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
from mrpca.core.errors import InvalidInput
from mrpca.core.io import open_reader, read_truth
from mrpca.core.metrics import TriangleSurface, evaluate
from mrpca.core.mrpca import check_finite

__all__ = ["NAME", "HELP", "add_arguments", "run", "accuracy"]

NAME = "eval"
HELP = "RMSE and Chamfer distance of a cloud against a true mesh or cloud"
_FIGURES = ("rmse", "mean_distance", "max_distance", "chamfer")


def add_arguments(p: argparse.ArgumentParser) -> None:
    """The options of ``mrpca eval``."""
    p.add_argument("cloud", type=Path, metavar="OUT", help="the cloud to evaluate")
    p.add_argument("--truth", type=Path, required=True, metavar="TRUTH",
                   help="ground truth: a mesh (.obj, .off, .ply with faces) or a cloud")
    p.add_argument("--json", action="store_true", help="print the figures as JSON")


def _points(path: Path) -> np.ndarray:
    with open_reader(path) as r:
        pts = r.xyz(r.read(r.count))
    if not len(pts):
        raise InvalidInput(f"{path.name}: the cloud is empty")
    check_finite(pts, name=path.name)
    return pts


def accuracy(cloud: Path, truth: Path) -> dict:
    """The figures of ``mrpca eval`` as a dict (absolute and relative to the truth's
    bounding-box diagonal)."""
    pts = _points(cloud)
    verts, faces = read_truth(truth)
    if not len(verts):
        raise InvalidInput(f"{truth.name}: the truth has no vertices")
    check_finite(verts, "vertex(es)" if faces is not None else "point(s)", truth.name)
    d = float(np.linalg.norm(verts.max(axis=0) - verts.min(axis=0)))
    if not d > 0:
        raise InvalidInput(f"{truth.name}: the truth is a single point (its bounding box "
                           "has no size)")
    surface = TriangleSurface(verts, faces) if faces is not None else None
    if surface is not None and not surface.area.sum() > 0:
        raise InvalidInput(f"{truth.name}: the truth mesh has no area (every face is "
                           "degenerate)")
    rep = evaluate(pts, verts, surface)
    out = rep.to_dict()
    out["bbox_diagonal"] = d
    for k in _FIGURES:
        out[f"{k}_relative"] = out[k] / d
    margin = FAR * d  # a flat truth's box has no depth: the cloud's noise is beside it
    apart = (pts.min(axis=0) > verts.max(axis=0) + margin) | \
        (pts.max(axis=0) < verts.min(axis=0) - margin)
    if apart.any() or out["rmse_relative"] > FAR:
        out["warning"] = (f"{cloud.name} is {out['rmse_relative']:.3g} of the truth's "
                          f"diagonal from {truth.name} (RMSE)"
                          + (", outside its bounding box" if apart.any() else "")
                          + ": are the two in the same units and the same frame?")
    return out


#: an RMSE beyond this share of the truth's diagonal is not a denoising error: the cloud
#: and the truth are in other units or frames (mm against m, a missing offset)
FAR = 0.25


def run(args: argparse.Namespace) -> int:
    """``mrpca eval``: print the accuracy figures."""
    out = accuracy(args.cloud, args.truth)
    if "warning" in out:
        print(f"mrpca: warning: {out['warning']}", file=sys.stderr)
    if args.json:
        print(json.dumps(out, indent=2))
        return 0
    print(f"{args.cloud.name}: {out['n']} points against the {out['truth']} truth "
          f"{args.truth.name} (bounding-box diagonal {out['bbox_diagonal']:.6g})")
    for k in _FIGURES:
        print(f"  {k:<14} {out[k]:.6g}  ({out[f'{k}_relative']:.4g} of the diagonal)")
    return 0
