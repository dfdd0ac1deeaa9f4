"""Synthetic clouds with exact ground truth: two planes at a dihedral angle, a cube, an
octahedron, a sphere, or samples of any triangle mesh.

Each generator returns a :class:`SyntheticCloud`: the noisy points, the clean points they
came from, the true normals, the true surface (exact distances), the sharp creases (for
edge error) and which points are gross outliers. Noise is Gaussian with standard
deviation ``noise`` times the clean cloud's bounding-box diagonal, along the true normals
(the paper's protocol) or isotropic. ``outliers`` adds that fraction of ``n`` points
scattered uniformly over the clean cloud's box padded by 5% (the cloud then holds
``n + round(outliers * n)`` points), marked in ``is_outlier``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .errors import InvalidParameters
from .metrics import TriangleSurface, _segment_sq

__all__ = ["SyntheticCloud", "Sphere", "two_planes", "cube", "octahedron", "sphere",
           "from_mesh", "crease_distance"]


@dataclass
class Sphere:
    """A sphere as a ground-truth surface (exact distance)."""

    centre: np.ndarray
    radius: float

    def distance(self, points: np.ndarray) -> np.ndarray:
        return np.abs(np.linalg.norm(points - self.centre, axis=1) - self.radius)


@dataclass
class SyntheticCloud:
    points: np.ndarray          # (N, 3) noisy input (outliers included)
    clean: np.ndarray           # (N, 3) noise-free positions (outliers: their own position)
    normals: np.ndarray         # (N, 3) true unit normals (outliers: nan)
    surface: object             # .distance(points) -> exact distances to the true surface
    creases: np.ndarray         # (S, 2, 3) sharp crease segments (may be empty)
    is_outlier: np.ndarray      # (N,) bool
    sigma: float                # absolute noise standard deviation
    name: str = ""

    @property
    def d_bb(self) -> float:
        c = self.clean[~self.is_outlier]
        return float(np.linalg.norm(c.max(axis=0) - c.min(axis=0)))


def crease_distance(points: np.ndarray, creases: np.ndarray) -> np.ndarray:
    """Distance of each point to the nearest crease segment (inf when there are none)."""
    if len(creases) == 0:
        return np.full(len(points), np.inf)
    best = np.full(len(points), np.inf)
    for s in creases:
        best = np.minimum(best, _segment_sq(points, s[0], s[1]))
    return np.sqrt(best)


def _check(n, noise, noise_kind, outliers) -> None:
    """InvalidParameters naming a generator's argument outside its range."""
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 1:
        raise InvalidParameters(f"n must be an integer >= 1 (points on the surface), got {n!r}")
    if not (isinstance(noise, (int, float, np.number)) and math.isfinite(noise) and noise >= 0):
        raise InvalidParameters(f"noise must be a finite number >= 0 (a fraction of the "
                                f"bounding box's diagonal), got {noise!r}")
    if noise_kind not in ("normal", "isotropic"):
        raise InvalidParameters(f"noise_kind must be 'normal' or 'isotropic', got "
                                f"{noise_kind!r}")
    if not (isinstance(outliers, (int, float, np.number)) and 0 <= outliers <= 1):
        raise InvalidParameters(f"outliers must be a fraction of n from 0 to 1, got "
                                f"{outliers!r}")


def _finish(clean, normals, surface, creases, noise, noise_kind, outliers, rng, name):
    n = len(clean)
    d_bb = float(np.linalg.norm(clean.max(axis=0) - clean.min(axis=0)))
    sigma = noise * d_bb
    if noise_kind == "normal":
        pts = clean + normals * (sigma * rng.standard_normal(n))[:, None]
    elif noise_kind == "isotropic":
        pts = clean + sigma * rng.standard_normal((n, 3))
    else:
        raise ValueError(f"noise_kind must be 'normal' or 'isotropic', got {noise_kind!r}")
    is_out = np.zeros(n, dtype=bool)
    if outliers > 0:
        m = int(round(outliers * n))
        lo, hi = clean.min(axis=0), clean.max(axis=0)
        pad = 0.05 * (hi - lo)
        extra = rng.uniform(lo - pad, hi + pad, size=(m, 3))
        pts = np.vstack([pts, extra])
        clean = np.vstack([clean, extra])
        normals = np.vstack([normals, np.full((m, 3), np.nan)])
        is_out = np.concatenate([is_out, np.ones(m, dtype=bool)])
        perm = rng.permutation(len(pts))
        pts, clean, normals, is_out = pts[perm], clean[perm], normals[perm], is_out[perm]
    return SyntheticCloud(points=pts, clean=clean, normals=normals, surface=surface,
                          creases=np.asarray(creases, dtype=np.float64).reshape(-1, 2, 3),
                          is_outlier=is_out, sigma=sigma, name=name)


def _quads_to_mesh(quads):
    v, f = [], []
    for q in quads:
        base = len(v)
        v.extend(q)
        f.extend([(base, base + 1, base + 2), (base, base + 2, base + 3)])
    return TriangleSurface(np.array(v, dtype=np.float64), np.array(f))


def from_mesh(surface: TriangleSurface, n: int, *, noise=0.01, noise_kind="normal",
              outliers=0.0, seed=0, crease_angle=30.0, name="mesh") -> SyntheticCloud:
    """Sample a triangle mesh uniformly by area and add noise (ground truth: the mesh)."""
    _check(n, noise, noise_kind, outliers)
    rng = np.random.default_rng(seed)
    clean, normals = surface.sample(n, rng)
    creases = sharp_edges(surface, crease_angle)
    return _finish(clean, normals, surface, creases, noise, noise_kind, outliers, rng, name)


def sharp_edges(surface: TriangleSurface, angle_deg: float = 30.0) -> np.ndarray:
    """Mesh edges whose two faces' normals differ by more than ``angle_deg``."""
    # faces meet where their vertices coincide, whether or not they share indices
    v, inverse = np.unique(surface.vertices, axis=0, return_inverse=True)
    f = inverse.reshape(-1)[surface.faces]
    fn = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    fn /= np.maximum(np.linalg.norm(fn, axis=1, keepdims=True), 1e-300)
    e = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
    face = np.tile(np.arange(len(f)), 3)
    e = np.sort(e, axis=1)
    order = np.lexsort((e[:, 1], e[:, 0]))
    e, face = e[order], face[order]
    same = (e[1:] == e[:-1]).all(axis=1)
    i = np.flatnonzero(same)
    cosang = (fn[face[i]] * fn[face[i + 1]]).sum(-1)
    sharp = i[cosang < math.cos(math.radians(angle_deg))]
    return v[e[sharp]]


def two_planes(n: int = 20000, angle: float = 150.0, *, noise=0.01, noise_kind="normal",
               outliers=0.0, seed=0) -> SyntheticCloud:
    """Two unit squares meeting along a crease at dihedral ``angle`` degrees (a roof)."""
    _check(n, noise, noise_kind, outliers)
    rng = np.random.default_rng(seed)
    beta = math.radians((180.0 - angle) / 2.0)
    d1 = np.array([-math.cos(beta), 0.0, -math.sin(beta)])
    d2 = np.array([math.cos(beta), 0.0, -math.sin(beta)])
    y = np.array([0.0, 1.0, 0.0])
    o = np.zeros(3)
    quads = [[o, o + d1, o + d1 + y, o + y], [o, o + d2, o + d2 + y, o + y]]
    surf = _quads_to_mesh(np.array(quads))
    side = rng.random(n) < 0.5
    s, t = rng.random(n), rng.random(n)
    clean = np.where(side[:, None], d1, d2) * s[:, None] + y * t[:, None]
    n1, n2 = np.cross(d1, y), np.cross(y, d2)
    n1 /= np.linalg.norm(n1)
    n2 /= np.linalg.norm(n2)
    normals = np.where(side[:, None], n1, n2)
    creases = [[o, o + y]]
    return _finish(clean, normals, surf, creases, noise, noise_kind, outliers, rng,
                   f"planes{angle:g}")


def cube(n: int = 20000, *, noise=0.01, noise_kind="normal", outliers=0.0,
         seed=0) -> SyntheticCloud:
    """The surface of the unit cube [0, 1]^3."""
    c = np.array([[x, y, z] for x in (0, 1) for y in (0, 1) for z in (0, 1)], dtype=float)
    faces = [[0, 1, 3, 2], [4, 6, 7, 5], [0, 4, 5, 1], [2, 3, 7, 6], [0, 2, 6, 4],
             [1, 5, 7, 3]]
    surf = _quads_to_mesh(np.array([[c[i] for i in q] for q in faces]))
    cl = cloud_from_surface(surf, n, noise, noise_kind, outliers, seed, "cube")
    return cl


def octahedron(n: int = 20000, *, noise=0.01, noise_kind="normal", outliers=0.0,
               seed=0) -> SyntheticCloud:
    """The regular octahedron with vertices at +-e_i."""
    v = np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]],
                 dtype=float)
    f = np.array([[0, 2, 4], [2, 1, 4], [1, 3, 4], [3, 0, 4], [2, 0, 5], [1, 2, 5],
                  [3, 1, 5], [0, 3, 5]])
    return cloud_from_surface(TriangleSurface(v, f), n, noise, noise_kind, outliers, seed,
                              "octahedron")


def cloud_from_surface(surf, n, noise, noise_kind, outliers, seed, name):
    return from_mesh(surf, n, noise=noise, noise_kind=noise_kind, outliers=outliers,
                     seed=seed, name=name)


def sphere(n: int = 20000, *, noise=0.01, noise_kind="normal", outliers=0.0,
           seed=0) -> SyntheticCloud:
    """The unit sphere (no creases)."""
    _check(n, noise, noise_kind, outliers)
    rng = np.random.default_rng(seed)
    x = rng.standard_normal((n, 3))
    x /= np.linalg.norm(x, axis=1, keepdims=True)
    return _finish(x, x.copy(), Sphere(np.zeros(3), 1.0), np.zeros((0, 2, 3)), noise,
                   noise_kind, outliers, rng, "sphere")
