"""Benchmark cases: which cloud, how many points, which noise, which seed.

A :class:`Case` names one noisy cloud completely; :func:`make_cloud` builds it, always the
same bits for the same case. Two protocols:

``dbb``
    the project's: noise sigma given as a fraction of the clean cloud's bounding-box
    diagonal d_bb, along the true normals (the paper's protocol) or isotropic, optionally
    with 5% gross outliers drawn uniformly in the box grown by 5% per side.
``punet``
    as published PU-Net denoising tables use it: the mesh scaled into the unit bounding
    sphere (centre of its vertices' box at the origin, farthest vertex at radius 1),
    isotropic Gaussian noise of sigma = 1%, 2% or 3% of that radius.

Ground truth is exact: the generator's own surface for the synthetic shapes, the mesh for
the mesh datasets (sampled uniformly by area).
"""

from __future__ import annotations

import os
from collections.abc import Callable
from dataclasses import asdict, dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np
from mrpca.core import synthetic
from mrpca.core.metrics import TriangleSurface

__all__ = [
    "Case",
    "DataUnavailable",
    "SYNTHETIC",
    "MESHES",
    "SHARP_MESHES",
    "PUNET_MESHES",
    "SIGMAS",
    "NOISE_KINDS",
    "OUTLIER_FRACTION",
    "data_dir",
    "load_mesh",
    "make_cloud",
    "mesh_available",
]

REPO = Path(__file__).resolve().parents[1]

#: synthetic shapes with exact ground truth: name -> generator(n, noise=, noise_kind=,
#: outliers=, seed=)
SYNTHETIC: dict[str, Callable[..., synthetic.SyntheticCloud]] = {
    "planes140": lambda n, **kw: synthetic.two_planes(n, 140.0, **kw),
    "planes150": lambda n, **kw: synthetic.two_planes(n, 150.0, **kw),
    "planes160": lambda n, **kw: synthetic.two_planes(n, 160.0, **kw),
    "cube": synthetic.cube,
    "octahedron": synthetic.octahedron,
    "sphere": synthetic.sphere,
}

#: mesh datasets: name -> file under the shared data folder
MESHES: dict[str, str] = {
    "fandisk": "meshes/fandisk.obj",
    "rocker-arm": "meshes/rocker-arm.obj",
    "punet_chair": "meshes/punet_chair.off",
    "punet_icosahedron": "meshes/punet_icosahedron.off",
    "punet_camel": "meshes/punet_camel.off",
    "stanford-bunny": "meshes/stanford-bunny.obj",
    "armadillo": "meshes/armadillo.obj",
    "spot": "meshes/spot.obj",
    "fertility": "meshes/fertility.off",
}
SHARP_MESHES = ("fandisk", "rocker-arm", "punet_chair", "punet_icosahedron")
PUNET_MESHES = ("punet_icosahedron", "punet_chair", "punet_camel", "fandisk")

SIGMAS = (0.005, 0.01, 0.02)          # fractions of d_bb
PUNET_SIGMAS = (0.01, 0.02, 0.03)     # fractions of the unit bounding sphere's radius
PUNET_SIZES = (10_000, 50_000)
NOISE_KINDS = ("normal", "isotropic")
OUTLIER_FRACTION = 0.05
#: dihedral angle above which a mesh edge counts as a sharp crease (edge RMSE)
CREASE_ANGLE = 30.0


class DataUnavailable(RuntimeError):
    """A case's input data (a mesh file, or the mesh reader) is not available here."""


def data_dir() -> Path:
    """The shared data folder: ``$MRPCA_SHARED_DATA`` or ``../shared/data`` beside the repo."""
    return Path(os.environ.get("MRPCA_SHARED_DATA", REPO.parent / "shared" / "data"))


@dataclass(frozen=True)
class Case:
    """One noisy cloud, named completely.

    ``sigma`` is a fraction of d_bb (protocol ``dbb``) or of the unit bounding sphere's
    radius (protocol ``punet``); ``outliers`` the fraction of gross outliers added.
    """

    dataset: str
    n: int = 20_000
    noise_kind: str = "normal"
    sigma: float = 0.01
    outliers: float = 0.0
    seed: int = 0
    protocol: str = "dbb"

    @property
    def key(self) -> str:
        """A stable string key (cache files, JSON rows)."""
        return (f"{self.protocol}/{self.dataset}/n{self.n}/{self.noise_kind}/"
                f"s{self.sigma:g}/o{self.outliers:g}/seed{self.seed}")

    @property
    def label(self) -> str:
        """A short human label for tables."""
        unit = "r" if self.protocol == "punet" else ""
        out = f" +{self.outliers:.0%} outl." if self.outliers else ""
        kind = "iso" if self.noise_kind == "isotropic" else "nrm"
        size = f" {self.n // 1000}K" if self.protocol == "punet" or self.n != 20_000 else ""
        return f"{self.dataset}{size} {kind} {self.sigma:.1%}{unit}{out}"

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict) -> Case:
        return cls(**data)


def _read_truth() -> Callable[[Path], tuple[np.ndarray, np.ndarray]]:
    try:
        from mrpca.core.io import read_truth
    except ImportError as exc:
        raise DataUnavailable(
            "mesh datasets need mrpca.core.io.read_truth, which this checkout lacks") from exc
    return read_truth


def _merge_duplicate_vertices(v: np.ndarray, f: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Weld vertices at identical positions (UV seams split them) so the mesh is closed."""
    uniq, inverse = np.unique(v, axis=0, return_inverse=True)
    return uniq, inverse.reshape(-1)[f]


@lru_cache(maxsize=16)
def load_mesh(name: str) -> TriangleSurface:
    """A mesh dataset as a ground-truth surface (duplicate vertex positions welded)."""
    if name not in MESHES:
        raise KeyError(f"unknown mesh dataset {name!r}; known: {', '.join(MESHES)}")
    path = data_dir() / MESHES[name]
    if not path.exists():
        raise DataUnavailable(f"mesh file not found: {path} (set MRPCA_SHARED_DATA)")
    v, f = _read_truth()(path)
    if f is None:
        raise DataUnavailable(f"{path} has no faces: a mesh dataset needs triangles")
    v, f = _merge_duplicate_vertices(np.asarray(v, np.float64), np.asarray(f, np.intp))
    return TriangleSurface(v, f)


def mesh_available(name: str) -> str | None:
    """None when the mesh dataset can be built here, else the reason it cannot."""
    try:
        load_mesh(name)
    except DataUnavailable as exc:
        return str(exc)
    return None


def _unit_sphere(surface: TriangleSurface) -> TriangleSurface:
    v = surface.vertices
    centre = 0.5 * (v.min(axis=0) + v.max(axis=0))
    radius = float(np.linalg.norm(v - centre, axis=1).max())
    return TriangleSurface((v - centre) / radius, surface.faces)


def _clean_dbb(surface: TriangleSurface, n: int, seed: int) -> float:
    # synthetic.from_mesh draws the clean sample first from default_rng(seed): the same
    # draw here gives its d_bb, so an absolute sigma can be asked for exactly
    clean, _ = surface.sample(n, np.random.default_rng(seed))
    return float(np.linalg.norm(clean.max(axis=0) - clean.min(axis=0)))


def make_cloud(case: Case) -> synthetic.SyntheticCloud:
    """Build the noisy cloud of ``case`` with its exact ground truth."""
    kw = dict(noise_kind=case.noise_kind, outliers=case.outliers, seed=case.seed)
    if case.protocol == "punet":
        surface = _unit_sphere(load_mesh(case.dataset))
        noise = case.sigma / _clean_dbb(surface, case.n, case.seed)
        cloud = synthetic.from_mesh(surface, case.n, noise=noise, crease_angle=CREASE_ANGLE,
                                    name=case.dataset, **kw)
        if not np.isclose(cloud.sigma, case.sigma, rtol=1e-9):
            raise RuntimeError(f"punet noise came out {cloud.sigma}, asked {case.sigma}")
        return cloud
    if case.protocol != "dbb":
        raise ValueError(f"unknown protocol {case.protocol!r}")
    if case.dataset in SYNTHETIC:
        return SYNTHETIC[case.dataset](case.n, noise=case.sigma, **kw)
    surface = load_mesh(case.dataset)
    return synthetic.from_mesh(surface, case.n, noise=case.sigma, crease_angle=CREASE_ANGLE,
                               name=case.dataset, **kw)


def surface_sample(cloud: synthetic.SyntheticCloud, n: int, seed: int = 0) -> np.ndarray:
    """``n`` points uniformly on the true surface (the reference for Chamfer distances)."""
    rng = np.random.default_rng(seed)
    surf = cloud.surface
    if isinstance(surf, synthetic.Sphere):
        x = rng.standard_normal((n, 3))
        return surf.centre + surf.radius * x / np.linalg.norm(x, axis=1, keepdims=True)
    pts, _ = surf.sample(n, rng)
    return pts
