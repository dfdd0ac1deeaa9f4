"""Pictures of the accuracy benchmark (matplotlib PNGs under docs/benchmarks/).

* ``transect.png``: the paper's Figure 1 view -- a thin slab across the crease of the two
  planes at 140, 150 and 160 deg (1% noise along the normals), seen along the crease: the
  input and every method at its setting of the accuracy table.
* ``histograms.png``: the paper's Figure 11 view -- histograms of each point's distance to
  the true surface, per method, on planes 150 deg and fandisk at 1%.
* ``fandisk.png``: fandisk at 1% before and after, coloured by distance to the mesh.
* ``thin.png``: where mrpca is behind on Chamfer -- a slab across the PU-Net camel's body
  and neck at 1% and 2% noise along the normals: the input, mrpca after 1, 2 and 6 (the default)
  outer iterations, and CGAL bilateral; each panel names the cloud's "cover" half of the
  Chamfer distance (surface to nearest output point).
* ``autzen.png``: a real aerial LAS tile (no ground truth) before and after, coloured by
  how far MRPCA moved each point, with a profile across a roof.

Run from the repository root: ``python -m benchmarks.pictures [--only transect,...]``.
Baselines run at the setting the accuracy table chose (from its cache).
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path

import numpy as np

if __package__ in (None, ""):  # run as a script: make `benchmarks` importable
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
from mrpca.core import Params, denoise, denoise_steps  # noqa: E402
from mrpca.core.metrics import chamfer_halves  # noqa: E402

from benchmarks import datasets as D  # noqa: E402
from benchmarks.accuracy import MRPCA_PRESETS, OUT_DIR, BaselineCache, _available, _Context  # noqa: E402
from benchmarks.baselines import BASELINES, Output  # noqa: E402
from benchmarks.scoring import UNIT, _inlier_rows  # noqa: E402

__all__ = ["method_outputs", "transect", "histograms", "fandisk", "thin", "autzen", "main"]

DPI = 72
PICTURE_METHODS = ("mrpca", "mrpca_paper")


def method_outputs(case: D.Case, ctx: _Context | None = None) -> dict[str, tuple[Output, str]]:
    """Each method's output on ``case`` (input first), with a label naming its setting."""
    ctx = ctx or _Context(BaselineCache())
    truth = ctx.truth(case)
    pts = truth.cloud.points
    outs: dict[str, tuple[Output, str]] = {"input": (Output(pts, None, np.arange(len(pts))),
                                                     "input")}
    for name in PICTURE_METHODS:
        res = denoise(pts, MRPCA_PRESETS[name]())
        outs[name] = (Output(res.positions, res.normals, np.arange(len(pts))), name)
    for b in _available(BASELINES):
        row = ctx.best(case, b)
        if row is None or "error" in row:
            continue
        setting = row["setting"]
        text = ", ".join(f"{k}={v:g}" if isinstance(v, float) else f"{k}={v}"
                         for k, v in setting.items() if k not in ("lam", "mu", "select"))
        outs[b.name] = (b.fn(pts, **setting), f"{b.name} ({text})")
    return outs


def transect(path: Path, angles: Sequence[float] = (140, 150, 160), sigma: float = 0.01,
             half_width: float = 0.01) -> Path:
    """Figure 1 of the paper: the slab |y - 0.5| < half_width of each two-plane cloud."""
    ctx = _Context(BaselineCache())
    per_angle = {a: method_outputs(D.Case(f"planes{a:g}", sigma=sigma), ctx) for a in angles}
    methods = list(per_angle[angles[0]])
    fig, axes = plt.subplots(len(methods), len(angles), figsize=(3.2 * len(angles),
                                                                 1.15 * len(methods)),
                             squeeze=False, sharex="col")
    for j, a in enumerate(angles):
        beta = np.radians((180.0 - a) / 2.0)
        xs = np.array([-np.cos(beta), 0.0, np.cos(beta)])
        zs = np.array([-np.sin(beta), 0.0, -np.sin(beta)])
        for i, m in enumerate(methods):
            out, label = per_angle[a][m]
            slab = np.abs(out.points[:, 1] - 0.5) < half_width
            ax = axes[i, j]
            ax.plot(xs, zs, color="0.6", lw=0.6)
            ax.scatter(out.points[slab, 0], out.points[slab, 2], s=1.0, color="C0",
                       rasterized=True)
            ax.set_ylim(zs.min() - 0.12, 0.1)
            ax.set_yticks([])
            ax.tick_params(labelsize=6)
            ax.text(0.01, 0.04, label, transform=ax.transAxes, fontsize=6)
            if i == 0:
                ax.set_title(f"{a:g} deg, noise {sigma:.0%} of d_bb", fontsize=8)
    fig.tight_layout(h_pad=0.2, w_pad=0.2)
    fig.savefig(path, dpi=DPI)
    plt.close(fig)
    return path


def _distances(case: D.Case, outs: dict[str, tuple[Output, str]], ctx: _Context):
    cloud = ctx.truth(case).cloud
    d_bb = cloud.d_bb
    return {m: cloud.surface.distance(o.points) / (UNIT * d_bb) for m, (o, _) in outs.items()}


def histograms(path: Path, cases: Sequence[D.Case] | None = None) -> Path:
    """Figure 11 of the paper: per-method histograms of distances to the true surface
    (default: planes 150 deg and fandisk at 1% noise along the normals)."""
    cases = cases or (D.Case("planes150", sigma=0.01), D.Case("fandisk", sigma=0.01))
    ctx = _Context(BaselineCache())
    fig, axes = plt.subplots(1, len(cases), figsize=(5.2 * len(cases), 3.4), squeeze=False)
    for ax, case in zip(axes[0], cases, strict=True):
        dist = _distances(case, method_outputs(case, ctx), ctx)
        rms = {m: float(np.sqrt(np.mean(d * d))) for m, d in dist.items()}
        top = min(float(np.quantile(dist["input"], 0.95)),
                  4.0 * max(v for m, v in rms.items() if m != "input"))
        bins = np.linspace(0.0, top, 60)
        for i, (m, d) in enumerate(dist.items()):
            ax.hist(np.minimum(d, top), bins=bins, histtype="step", density=True,
                    lw=1.6 if "mrpca" in m else 0.9, color=f"C{i % 10}",
                    label=f"{m} (RMSE {rms[m]:.2f})")
        ax.set_xlabel("distance to the true surface (1e-3 d_bb; the last bin holds the "
                      "rest)", fontsize=8)
        ax.set_title(case.label, fontsize=9)
        ax.tick_params(labelsize=7)
        ax.legend(fontsize=6)
    fig.tight_layout()
    fig.savefig(path, dpi=DPI)
    plt.close(fig)
    return path


def _view(ax, pts: np.ndarray, colour: np.ndarray, vmax: float, title: str) -> None:
    ax.scatter(pts[:, 0], pts[:, 1], pts[:, 2], c=colour, s=0.6, cmap="viridis", vmin=0.0,
               vmax=vmax, rasterized=True, linewidths=0)
    ax.set_title(title, fontsize=8, y=0.92)
    ax.set_axis_off()
    ax.view_init(elev=15, azim=40)
    ax.set_box_aspect(np.ptp(pts, axis=0), zoom=1.35)


def fandisk(path: Path, case: D.Case | None = None) -> Path:
    """Fandisk before/after (1% noise along the normals): input, MRPCA default and the
    best baseline by RMSE, coloured by distance to the mesh."""
    case = case or D.Case("fandisk", sigma=0.01)
    ctx = _Context(BaselineCache())
    outs = method_outputs(case, ctx)
    dist = _distances(case, outs, ctx)
    base = [m for m in outs if m in BASELINES]
    best = min(base, key=lambda m: np.mean(dist[m] ** 2)) if base else None
    show = ["input", "mrpca"] + ([best] if best else [])
    vmax = float(np.sqrt(np.mean(dist["input"] ** 2)))
    fig = plt.figure(figsize=(4.4 * len(show), 4.2))
    for i, m in enumerate(show, 1):
        ax = fig.add_subplot(1, len(show), i, projection="3d")
        rms = float(np.sqrt(np.mean(dist[m] ** 2)))
        _view(ax, outs[m][0].points, dist[m], vmax, f"{outs[m][1]}\nRMSE {rms:.2f}e-3 d_bb")
    fig.subplots_adjust(left=0.0, right=0.9, bottom=0.0, top=1.0, wspace=0.0)
    cax = fig.add_axes((0.92, 0.2, 0.012, 0.6))
    sm = plt.cm.ScalarMappable(cmap="viridis", norm=plt.Normalize(0, vmax))
    fig.colorbar(sm, cax=cax, label="distance to the mesh (1e-3 d_bb)")
    fig.savefig(path, dpi=DPI)
    plt.close(fig)
    return path


def thin(path: Path, sigmas: Sequence[float] = (0.01, 0.02), steps: Sequence[int] = (1, 2, 6),
         level: float = 0.745, half_width: float = 0.011) -> Path:
    """The PU-Net camel's body and neck cut across (the slab of the vertical axis at ``level`` of
    its extent, +- ``half_width`` of it), over the reference samples of the true surface:
    the input, mrpca after each of ``steps`` outer iterations, and CGAL bilateral at its
    table setting when the cgal package is installed."""
    ctx = _Context(BaselineCache())
    bilateral = next((b for b in _available(BASELINES) if b.name == "cgal_bilateral"), None)
    cols = 2 + len(steps) + (bilateral is not None)
    fig, axes = plt.subplots(len(sigmas), cols, figsize=(2.0 * cols, 2.9 * len(sigmas)),
                             squeeze=False)
    for row, sigma in zip(axes, sigmas, strict=True):
        case = D.Case("punet_camel", sigma=sigma)
        truth = ctx.truth(case)
        pts, ref, unit = truth.cloud.points, truth.reference, UNIT * truth.d_bb
        centre, span = ref[:, 1].min() + level * np.ptp(ref[:, 1]), np.ptp(ref[:, 1])
        ref_slab = ref[np.abs(ref[:, 1] - centre) < half_width * span]
        every = np.arange(len(pts))
        panels = [(f"{sigma:.0%} along normals\ntrue surface", None),
                  ("input", Output(pts, None, every))]
        for res in denoise_steps(pts, Params(iterations=max(steps))):
            if len(res.stats) in steps:
                panels.append((f"mrpca, {len(res.stats)} it.", Output(res.positions, None, every)))
        if bilateral is not None:
            best = ctx.best(case, bilateral)
            if best is not None and "error" not in best:
                panels.append(("cgal_bilateral", bilateral.fn(pts, **best["setting"])))
        for ax, (name, out) in zip(row, panels, strict=False):
            ax.scatter(ref_slab[:, 0], ref_slab[:, 2], s=0.4, color="0.75", rasterized=True)
            if out is not None:
                q = out.points
                m = np.abs(q[:, 1] - centre) < half_width * span
                ax.scatter(q[m, 0], q[m, 2], s=1.2, color="C3", rasterized=True)
                # the inliers' outputs, found as the scorer finds them (CGAL may drop or
                # reorder points)
                used = q[np.unique(_inlier_rows(truth, out)[1])]
                cover = chamfer_halves(used, ref)[1] / unit
                name = f"{name}\ncover {cover:.2f}"
            ax.set_title(name, fontsize=7)
            ax.set_aspect("equal")
            ax.set_xticks([])
            ax.set_yticks([])
    fig.tight_layout(w_pad=0.3)
    fig.savefig(path, dpi=DPI)
    plt.close(fig)
    return path


def autzen(path: Path, las: Path | None = None, params: Params | None = None) -> Path:
    """A real LAS tile (no ground truth): top views coloured by height and by how far
    MRPCA moved each point, and a profile across the scene before and after."""
    import laspy

    las = las or D.data_dir() / "las" / "autzen_trim.las"
    if not las.exists():
        raise D.DataUnavailable(f"LAS file not found: {las}")
    pts = np.asarray(laspy.read(las).xyz, dtype=np.float64)
    origin = pts.min(axis=0)
    pts = pts - origin
    out = denoise(pts, params or Params()).positions
    moved = np.linalg.norm(out - pts, axis=1)
    fig, axes = plt.subplots(1, 3, figsize=(14, 4.2),
                             gridspec_kw=dict(width_ratios=(1, 1, 1.2)))
    a, b, c = axes
    sc = a.scatter(pts[:, 0], pts[:, 1], c=pts[:, 2], s=0.05, cmap="terrain", rasterized=True)
    fig.colorbar(sc, ax=a, shrink=0.8, label="height (ft)")
    a.set_title("input, coloured by height", fontsize=9)
    vmax = float(np.quantile(moved, 0.98))
    sc = b.scatter(pts[:, 0], pts[:, 1], c=moved, s=0.05, cmap="magma", vmin=0, vmax=vmax,
                   rasterized=True)
    fig.colorbar(sc, ax=b, shrink=0.8, label="displacement (ft)")
    b.set_title(f"mrpca default: displacement (median {np.median(moved):.2f} ft)", fontsize=9)
    for ax in (a, b):
        ax.set_aspect("equal")
        ax.tick_params(labelsize=7)
    y0 = float(np.median(pts[:, 1]))
    slab = np.abs(pts[:, 1] - y0) < 2.0
    c.scatter(pts[slab, 0], pts[slab, 2], s=0.6, color="0.6", label="input", rasterized=True)
    c.scatter(out[slab, 0], out[slab, 2], s=0.6, color="C3", label="mrpca", rasterized=True)
    c.set_title(f"profile |y - {y0:.0f}| < 2 ft (x vs height)", fontsize=9)
    c.legend(fontsize=7, markerscale=8)
    c.tick_params(labelsize=7)
    fig.suptitle(f"{las.name}: {len(pts):,} points, no ground truth", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=DPI)
    plt.close(fig)
    return path


PICTURES = {"transect": transect, "histograms": histograms, "fandisk": fandisk,
            "thin": thin, "autzen": autzen}


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m benchmarks.pictures", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--only", help=f"comma-separated subset of {', '.join(PICTURES)}")
    args = ap.parse_args(argv)
    names = [n.strip() for n in args.only.split(",") if n.strip()] if args.only \
        else list(PICTURES)
    if unknown := [n for n in names if n not in PICTURES]:
        ap.error(f"--only: no picture named {', '.join(map(repr, unknown))}; the pictures "
                 f"are {', '.join(PICTURES)}")
    OUT_DIR.mkdir(parents=True, exist_ok=True)
    for name in names:
        try:
            p = PICTURES[name](OUT_DIR / f"{name}.png")
        except D.DataUnavailable as exc:
            print(f"skipping {name}: {exc}", file=sys.stderr)
            continue
        print(f"wrote {p.relative_to(OUT_DIR.parents[1])}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
