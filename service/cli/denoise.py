"""``mrpca denoise IN OUT``: denoise a point-cloud file.

The options of the algorithm are generated from :data:`mrpca.core.params.PARAMETERS`
(one source for names, symbols, defaults and ranges). The work itself is one call,
:func:`execute`, on a :class:`DenoiseJob`: today it runs in-process through
:func:`mrpca.core.denoise`; a tiled Dask executor can take its place behind the same
command without touching the argument handling or the reporting.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from mrpca.core import Params, denoise
from mrpca.core.errors import InvalidInput, InvalidParameters
from mrpca.core.io import check_output, codec_for, read_cloud, write_cloud
from mrpca.core.mrpca import IterationStats
from mrpca.core.orient import METHODS, orient_normals
from mrpca.core.params import PARAMETERS, TABLE1, ParamSpec

from .progress import ProgressBar

__all__ = ["NAME", "HELP", "DenoiseJob", "DenoiseOutcome", "add_arguments", "execute",
           "run", "run_in_process"]

NAME = "denoise"
HELP = "denoise a point-cloud file (LAS/LAZ, PLY, XYZ/TXT/CSV, OFF)"
PRESETS = ("default", "paper", "faithful", *TABLE1)


@dataclass
class DenoiseJob:
    """Everything one denoising run needs, independent of how it is executed."""

    src: Path
    dst: Path
    params: Params
    orient: str = "none"
    viewpoint: tuple[float, float, float] | None = None
    normals: bool = False
    outlier_score: bool = False


@dataclass
class DenoiseOutcome:
    """What a run reports back."""

    points: int
    seconds: float
    mean_displacement: float
    lam: float
    params: Params          # as run: automatic choices (K = 'auto') resolved
    stats: list[IterationStats] = field(default_factory=list)


ProgressFn = Callable[[int, int, IterationStats], None]


def run_in_process(job: DenoiseJob, progress: ProgressFn | None = None) -> DenoiseOutcome:
    """Read the whole cloud, denoise it with :func:`mrpca.core.denoise`, write it."""
    t0 = time.perf_counter()
    cloud = read_cloud(job.src)
    try:
        result = denoise(cloud.points, job.params, progress=progress)
    except InvalidInput as exc:  # say which file cannot be denoised
        raise InvalidInput(f"{job.src.name}: {exc}") from None
    normals = None
    if job.normals:
        normals = orient_normals(result.positions, result.normals, job.orient,
                                 viewpoint=job.viewpoint)
    write_cloud(job.dst, cloud, result.positions, normals=normals,
                outlier_score=result.outlier_score if job.outlier_score else None)
    disp = np.linalg.norm(result.positions - cloud.points, axis=1)
    return DenoiseOutcome(points=len(cloud), seconds=time.perf_counter() - t0,
                          mean_displacement=float(disp.mean()), lam=result.lam,
                          params=result.params, stats=result.stats)


def execute(job: DenoiseJob, progress: ProgressFn | None = None) -> DenoiseOutcome:
    """Run a job: the one place that chooses how (today: in-process)."""
    return run_in_process(job, progress)


# -- arguments --------------------------------------------------------------------------

def _flag(name: str) -> str:
    return "--" + name.replace("_", "-")


def _converter(spec: ParamSpec) -> Callable[[str], object]:
    """Text to the parameter's type ('auto' passes through where the spec allows it);
    the range itself is checked by :class:`Params`, with its own message."""

    def convert(text: str) -> object:
        if getattr(spec, "auto", False) and text == "auto":
            return text
        try:
            return spec.type(text)
        except ValueError:
            raise argparse.ArgumentTypeError(
                f"expected {spec.range_text()}, got {text!r}") from None

    convert.__name__ = spec.type.__name__
    return convert


def _viewpoint(text: str) -> tuple[float, float, float]:
    try:
        v = tuple(float(t) for t in text.split(","))
    except ValueError:
        v = ()
    if len(v) != 3 or not all(np.isfinite(v)):
        raise argparse.ArgumentTypeError(f"expected X,Y,Z (three numbers), got {text!r}")
    return v  # type: ignore[return-value]


def add_arguments(p: argparse.ArgumentParser) -> None:
    """The options of ``mrpca denoise``."""
    p.add_argument("input", type=Path, metavar="IN", help="input point cloud")
    p.add_argument("output", type=Path, metavar="OUT",
                   help="output file; its extension chooses the format")
    g = p.add_argument_group("algorithm parameters (override the preset)")
    for spec in PARAMETERS:
        symbol = f"{spec.symbol}; " if spec.symbol else ""
        kw: dict = dict(dest=spec.name, default=None,
                        help=f"{spec.help} [{symbol}default: {spec.default}]")
        if spec.choices:
            kw["choices"] = spec.choices
        else:
            kw["type"] = _converter(spec)
            kw["metavar"] = spec.symbol.upper() if spec.symbol.isascii() and spec.symbol \
                else spec.name.upper()
        g.add_argument(_flag(spec.name), **kw)
    g.add_argument("--preset", choices=PRESETS, default="default", metavar="PRESET",
                   help="starting values: 'default', 'paper' (the paper's recommended "
                        "values), 'faithful' (the paper's algorithm exactly) or a Table 1 "
                        f"model ({', '.join(TABLE1)}) [default: default]")
    g.add_argument("--faithful", action="store_true",
                   help="shorthand for --preset faithful")
    o = p.add_argument_group("outputs")
    o.add_argument("--normals", action=argparse.BooleanOptionalAction, default=None,
                   help="write the normals as extra attributes (normal_x/y/z in LAS, "
                        "nx/ny/nz elsewhere) [default: only with --orient]")
    o.add_argument("--orient", choices=METHODS, default=None,
                   help="orient the written normals: 'mst' (propagation, closed "
                        "objects), 'up' (n_z >= 0, aerial scans), 'viewpoint' (toward "
                        "--viewpoint) or 'none' [default: none]")
    o.add_argument("--viewpoint", type=_viewpoint, metavar="X,Y,Z",
                   help="orient normals toward this point (implies --orient viewpoint; "
                        "write --viewpoint=-1,2,3 when the first number is negative)")
    o.add_argument("--outlier-score", action=argparse.BooleanOptionalAction, default=False,
                   help="write the outlier score (mrpca_outlier, 0..1) [default: no]")
    r = p.add_argument_group("reporting")
    r.add_argument("--progress", action=argparse.BooleanOptionalAction, default=None,
                   help="a progress bar on stderr [default: when stderr is a terminal]")
    r.add_argument("--json", action="store_true",
                   help="print the run and its per-iteration statistics as JSON")
    r.add_argument("-q", "--quiet", action="store_true", help="print no summary")


def job_from_args(args: argparse.Namespace) -> DenoiseJob:
    """Validate the arguments (before any file is read) into a job."""
    preset = args.preset
    if args.faithful:
        if preset not in ("default", "faithful"):
            raise InvalidParameters(f"--faithful conflicts with --preset {preset}")
        preset = "faithful"
    overrides = {s.name: getattr(args, s.name) for s in PARAMETERS
                 if getattr(args, s.name) is not None}
    params = Params.preset(preset, **overrides)
    orient = args.orient or ("viewpoint" if args.viewpoint is not None else "none")
    if args.viewpoint is not None and orient != "viewpoint":
        raise InvalidParameters(f"--viewpoint goes with --orient viewpoint, not {orient}")
    if orient == "viewpoint" and args.viewpoint is None:
        raise InvalidParameters("--orient viewpoint needs --viewpoint X,Y,Z")
    normals = args.normals if args.normals is not None else orient != "none"
    if orient != "none" and not normals:
        raise InvalidParameters(f"--orient {orient} orients the written normals; it "
                                "cannot go with --no-normals")
    # what cannot be read or written fails now, not after the work
    codec_for(args.input)
    check_output(args.output, normals=normals, outlier_score=args.outlier_score)
    return DenoiseJob(src=args.input, dst=args.output, params=params, orient=orient,
                      viewpoint=args.viewpoint, normals=normals,
                      outlier_score=args.outlier_score)


def run(args: argparse.Namespace) -> int:
    """``mrpca denoise``: validate, execute, report."""
    job = job_from_args(args)
    show = args.progress if args.progress is not None else sys.stderr.isatty()
    bar = ProgressBar("iterations") if show else None

    def progress(it: int, total: int, st: IterationStats) -> None:
        if bar is not None:
            bar.update(it, total, f"moved {st.mean_displacement:.3g}")

    try:
        out = execute(job, progress)
    finally:
        if bar is not None:
            bar.close()
    if args.json:
        doc = dict(input=str(job.src), output=str(job.dst), points=out.points,
                   seconds=out.seconds, mean_displacement=out.mean_displacement,
                   lam=out.lam, params=out.params.to_dict(),
                   iterations=[s.to_dict() for s in out.stats])
        print(json.dumps(doc, indent=2))
    elif not args.quiet:
        its = len(out.stats)
        print(f"denoised {out.points} points in {out.seconds:.2f} s ({its} iteration"
              f"{'s' if its != 1 else ''}, mean displacement {out.mean_displacement:.4g}) "
              f"-> {job.dst}")
    return 0
