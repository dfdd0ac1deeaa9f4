"""``mrpca denoise IN OUT``: denoise a point-cloud file.

The options of the algorithm are generated from :data:`mrpca.core.params.PARAMETERS`
(one source for names, symbols, defaults and ranges). The work itself is one call,
:func:`execute`, on a :class:`DenoiseJob`: :func:`mrpca.worker.denoise_file`, which runs a
cloud that fits in one tile in this process and a larger one tile by tile on a Dask
cluster (an embedded local one, or ``--scheduler``), streaming the file in and out.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from mrpca.core import Params
from mrpca.core.errors import InvalidInput, InvalidParameters
from mrpca.core.io import check_output, check_source, codec_for
from mrpca.core.io.tables import plural
from mrpca.core.orient import METHODS, written_normals
from mrpca.core.params import PARAMETERS, PRESETS, TABLE1, ParamSpec
from mrpca.core.rpca import numba_available

from .progress import ProgressBar

__all__ = ["NAME", "HELP", "DenoiseJob", "add_arguments", "execute", "run"]

NAME = "denoise"
HELP = "denoise a point-cloud file (LAS/LAZ, PLY, XYZ/TXT/CSV, OFF)"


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
    scheduler: str | None = None
    workers: int | None = None
    tile_points: int | None = None
    split: str = "auto"
    work_dir: Path | None = None
    classes: tuple[int, ...] | None = None


ProgressFn = Callable[[int, int, dict], None]


def execute(job: DenoiseJob, progress: ProgressFn | None = None):
    """Run a job through :func:`mrpca.worker.denoise_file`; returns its FileResult."""
    from mrpca.worker import DEFAULT_TILE_POINTS, denoise_file

    if job.scheduler is not None:
        # the client's own tracebacks of a lost scheduler (found by a user test: two of
        # them before the one line that says it; the embedded cluster's are silenced)
        logging.getLogger("distributed.client").setLevel(logging.CRITICAL)
    try:
        return denoise_file(
            job.src, job.dst, job.params, scheduler=job.scheduler, workers=job.workers,
            tile_points=job.tile_points or DEFAULT_TILE_POINTS, split=job.split,
            work_dir=job.work_dir, progress=progress, normals=job.normals,
            outlier_score=job.outlier_score, orient=job.orient, viewpoint=job.viewpoint,
            classes=job.classes)
    except InvalidInput as exc:  # say which file cannot be denoised
        if job.src.name in str(exc):
            raise
        raise InvalidInput(f"{job.src.name}: {exc}") from None


# -- arguments --------------------------------------------------------------------------

def _flag(name: str) -> str:
    return "--" + name.replace("_", "-")


def _converter(spec: ParamSpec) -> Callable[[str], object]:
    """Text to the parameter's type ('auto' passes through where the spec allows it);
    the range itself is checked by :class:`Params`, with its own message."""

    def convert(text: str) -> object:
        if getattr(spec, "auto", False) and text.strip().lower() == "auto":
            return "auto"
        try:
            return spec.type(text)
        except ValueError:
            raise argparse.ArgumentTypeError(
                f"expected {spec.range_text()}, got {text!r}") from None

    convert.__name__ = spec.type.__name__
    return convert


def _word(text: str) -> str:
    """A choice's text as the choices are spelled: words are case-insensitive, as the
    job server takes them (``--solver IRLS``, ``--preset Fandisk``)."""
    return text.strip().lower()


def _viewpoint(text: str) -> tuple[float, float, float]:
    try:
        v = tuple(float(t) for t in text.split(","))
    except ValueError:
        v = ()
    if len(v) != 3 or not all(np.isfinite(v)):
        raise argparse.ArgumentTypeError(f"expected X,Y,Z (three numbers), got {text!r}")
    return v  # type: ignore[return-value]


def _classes(text: str) -> tuple[int, ...]:
    try:
        codes = [int(t) for t in text.split(",")]
    except ValueError:
        codes = []
    if not codes or not all(0 <= c <= 255 for c in codes):
        raise argparse.ArgumentTypeError(f"expected classification codes 0-255 separated "
                                         f"by commas (2,6), got {text!r}")
    return tuple(sorted(set(codes)))


def add_arguments(p: argparse.ArgumentParser) -> None:
    """The options of ``mrpca denoise``."""
    p.add_argument("input", type=Path, metavar="IN", help="input point cloud")
    p.add_argument("output", type=Path, metavar="OUT",
                   help="output file; its extension chooses the format")
    add_algorithm_arguments(p)
    add_execution_arguments(p)
    add_reporting_arguments(p)


def add_algorithm_arguments(p: argparse.ArgumentParser) -> None:
    """The algorithm parameters, presets and output options (shared with ``mrpca submit``)."""
    g = p.add_argument_group("algorithm parameters (override the preset)")
    for spec in PARAMETERS:
        symbol = f"{spec.symbol}; " if spec.symbol else ""
        kw: dict = dict(dest=spec.name, default=None,
                        help=f"{spec.help} [{symbol}default: {spec.default}]")
        if spec.choices:
            kw["choices"], kw["type"] = spec.choices, _word
        else:
            kw["type"] = _converter(spec)
            kw["metavar"] = spec.symbol.upper() if spec.symbol.isascii() and spec.symbol \
                else spec.name.upper()
        g.add_argument(_flag(spec.name), **kw)
    g.add_argument("--preset", choices=PRESETS, type=_word, default="default",
                   metavar="PRESET",
                   help="starting values: 'default', 'paper' (the paper's recommended "
                        "values), 'faithful' (the paper's algorithm exactly) or a Table 1 "
                        f"model ({', '.join(TABLE1)}) [default: default]")
    g.add_argument("--faithful", action="store_true",
                   help="shorthand for --preset faithful")
    c = p.add_argument_group("points")
    c.add_argument("--classes", type=_classes, metavar="CODES",
                   help="denoise only the points of these classifications, e.g. 2,6 "
                        "(ground and buildings of a LAS file, leaving vegetation, wires and "
                        "noise as they are); the others are written unchanged and take no "
                        "part [default: every point]")
    o = p.add_argument_group("outputs")
    o.add_argument("--normals", action=argparse.BooleanOptionalAction, default=None,
                   help="write the normals as extra attributes (normal_x/y/z in LAS, "
                        "nx/ny/nz elsewhere) [default: only with --orient]")
    o.add_argument("--orient", choices=METHODS, type=_word, default=None,
                   help="orient the written normals: 'mst' (propagation, closed "
                        "objects), 'up' (n_z >= 0, aerial scans), 'viewpoint' (toward "
                        "--viewpoint), 'input' (each to the side of the input's own "
                        "normal, where the input has normals) or 'none' [default: none]")
    o.add_argument("--viewpoint", type=_viewpoint, metavar="X,Y,Z",
                   help="orient normals toward this point (implies --orient viewpoint; "
                        "write --viewpoint=-1,2,3 when the first number is negative)")
    o.add_argument("--outlier-score", action=argparse.BooleanOptionalAction, default=False,
                   help="write the outlier score (mrpca_outlier, 0..1) [default: no]")


def add_execution_arguments(p: argparse.ArgumentParser) -> None:
    """Where and how the work runs (``mrpca denoise`` only: a server decides for itself)."""
    x = p.add_argument_group("execution (clouds larger than one tile run on Dask)")
    x.add_argument("--scheduler", metavar="ADDRESS",
                   help="address of a running Dask scheduler (tcp://host:8786) [default: an "
                        "embedded local cluster, started only when the cloud needs more "
                        "than one tile]")
    x.add_argument("--workers", type=int, metavar="N",
                   help="worker processes of the embedded cluster [default: one per core]")
    x.add_argument("--tile-points", type=int, metavar="N",
                   help="target points per tile [default: 1000000]")
    x.add_argument("--split", choices=("auto", "2d", "3d"), type=_word, default="auto",
                   help="tiles split x/y only ('2d', aerial scans), in 3-D, or 'auto' (2-D "
                        "when the cloud is flat) [default: auto]")
    x.add_argument("--work-dir", type=Path, metavar="DIR",
                   help="tile shards and stage outputs; a path every worker can reach for a "
                        "remote cluster; rerunning with the same folder resumes [default: a "
                        "temporary folder]")


def add_reporting_arguments(p: argparse.ArgumentParser, json_help: str = "print the run "
                            "and its per-iteration statistics as JSON") -> None:
    """Progress bar and summary options."""
    r = p.add_argument_group("reporting")
    r.add_argument("--progress", action=argparse.BooleanOptionalAction, default=None,
                   help="a progress bar on stderr [default: when stderr is a terminal]")
    r.add_argument("--json", action="store_true", help=json_help)
    r.add_argument("-q", "--quiet", action="store_true", help="print no summary")


def given_params(args: argparse.Namespace) -> tuple[str, dict]:
    """The preset named (--preset, --faithful) and the parameters given on the command
    line, as given (the rest are the preset's)."""
    preset = args.preset
    if args.faithful:
        if preset not in ("default", "faithful"):
            raise InvalidParameters(f"--faithful conflicts with --preset {preset}")
        preset = "faithful"
    return preset, {s.name: getattr(args, s.name) for s in PARAMETERS
                    if getattr(args, s.name) is not None}


def job_from_args(args: argparse.Namespace) -> DenoiseJob:
    """Validate the arguments (before any file is read) into a job."""
    preset, overrides = given_params(args)
    params = Params.preset(preset, **overrides)
    orient = args.orient or ("viewpoint" if args.viewpoint is not None else "none")
    if args.viewpoint is not None and orient != "viewpoint":
        raise InvalidParameters(f"--viewpoint goes with --orient viewpoint, not {orient}")
    if orient == "viewpoint" and args.viewpoint is None:
        raise InvalidParameters("--orient viewpoint needs --viewpoint X,Y,Z")
    normals = written_normals(orient, args.normals, f"--orient {orient}", "--no-normals")
    # what cannot be read or written fails now, not after the work
    on_server = getattr(args, "on_server", False)   # submit: IN is the server's, not here
    check_output(args.output, normals=normals, outlier_score=args.outlier_score,
                 source=None if on_server else args.input)
    if on_server:
        codec_for(args.input)  # a path on the server: only its name can be checked here
        # ... and where it is an absolute path to this very file (the server here too),
        # that it is not the output
        given = Path(args.input)
        if given.is_absolute() and args.output.exists() and given.exists() and \
                args.output.resolve() == given.resolve():
            raise InvalidParameters(f"the output {args.output} is the server's input "
                                    "(the same file here): choose another path")
    else:
        check_source(args.input)
    workers = getattr(args, "workers", None)
    tile_points = getattr(args, "tile_points", None)
    if workers is not None and workers < 1:
        raise InvalidParameters(f"--workers must be at least 1, got {workers}")
    if tile_points is not None and tile_points < 1:
        raise InvalidParameters(f"--tile-points must be at least 1, got {tile_points}")
    return DenoiseJob(src=args.input, dst=args.output, params=params, orient=orient,
                      viewpoint=args.viewpoint, normals=normals,
                      outlier_score=args.outlier_score,
                      scheduler=getattr(args, "scheduler", None), workers=workers,
                      tile_points=tile_points, split=getattr(args, "split", "auto"),
                      work_dir=getattr(args, "work_dir", None), classes=args.classes)


def run(args: argparse.Namespace) -> int:
    """``mrpca denoise``: validate, execute, report."""
    job = job_from_args(args)
    show = args.progress if args.progress is not None else sys.stderr.isatty()
    bar = ProgressBar("tile-stages") if show else None
    from mrpca.worker.graph import stage_name  # the worker loads with the run, not the CLI

    def progress(done: int, total: int, info: dict) -> None:
        if bar is not None:
            bar.update(done, total, stage_name(info))

    if bar is not None:  # the bar moves once a tile-stage has finished: say what comes first
        bar.note(f"reading {job.src.name}, estimating its noise, the first tile-stages ...")
    try:
        out = execute(job, progress)
    finally:
        if bar is not None:
            bar.close()
    if args.json:
        params = out.params.to_dict()
        if params["engine"] == "auto":  # the engine that ran
            params["engine"] = "numba" if numba_available() else "numpy"
        doc = dict(input=str(job.src), output=str(job.dst), points=out.count,
                   classes=out.classes, points_written=out.total, moved_mean=out.moved_mean,
                   moved_max=out.moved_max,
                   tiles=out.tiles, split=out.split, seconds=out.seconds, lam=out.lam,
                   params=params, halo_overhead=out.halo_overhead,
                   reruns=out.reruns, reused=out.reused, phases=out.phases,
                   iterations=[s.to_dict() for s in out.stats])
        print(json.dumps(doc, indent=2))
    elif not args.quiet:
        its = len(out.stats)
        last = out.stats[-1].mean_displacement if out.stats else 0.0
        which = "" if out.classes is None else \
            (f" of {out.total} (classes {','.join(map(str, out.classes))}; the other "
             f"{out.total - out.count} written as they were)")
        tiles = f", {out.tiles} tiles" if out.tiles > 1 else ""
        # where the density varies, K is the median density's (x1 to x2.8 per point)
        k = f"K={out.params.k}" + (" at the median density, scaled by each point's"
                                   if out.params.density_ref else "")
        sp, bp = out.params.spread_iterations, out.params.bilateral_passes
        after = [plural(n, what, many) for n, what, many in (
            (sp, "spreading move", None), (bp, "bilateral pass", "bilateral passes")) if n]
        spread = f", before {' and '.join(after)}" if after else ""
        print(f"denoised {out.count} points{which} in {out.seconds:.2f} s ({k}, {its} "
              f"iteration{'s' if its != 1 else ''}{spread}{tiles}; points moved "
              f"{out.moved_mean:.4g} on average, at most {out.moved_max:.4g}; the last "
              f"iteration {last:.4g}) -> {job.dst}")
    return 0
