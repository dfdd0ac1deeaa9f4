"""Consistent normal orientation: RPCA normals have no sign; these methods give them one.

``"up"`` flips normals to n_z >= 0 (aerial scans), ``"viewpoint"`` flips them toward a
point (the scanner position), ``"input"`` flips each to the side of the input's own
normal of the point (a file that carries oriented normals: photogrammetry, meshes),
``"mst"`` is Hoppe et al. (1992): propagate a sign along
the minimum spanning tree of the kNN graph weighted by 1 - |n_i . n_j|, so that the
sign changes first across the flattest, most reliable edges. Each connected component is
seeded at its highest point, oriented to n_z >= 0. The propagation is vectorised by
pointer jumping on the tree's parent array (O(N log depth)), never a loop over points.
"""

from __future__ import annotations

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import breadth_first_order, connected_components, minimum_spanning_tree

from .errors import InvalidInput, InvalidParameters
from .knn import KnnIndex

__all__ = ["METHODS", "orient_normals", "written_normals"]

METHODS = ("none", "up", "viewpoint", "mst", "input")


def written_normals(orient: str, normals: bool | None, orient_said: str,
                    false_said: str) -> bool:
    """Whether an output gets its normals: as asked, and by default when they are
    oriented (``orient`` other than 'none'); asked not to with an orientation is an
    InvalidParameters, in the caller's words for the two (``--orient up`` and
    ``--no-normals`` on the command line, ``orient 'up'`` and ``normals=False`` in
    Python)."""
    if normals is None:
        return orient != "none"
    if not isinstance(normals, (bool, np.bool_)):  # "no" would be a yes
        raise InvalidParameters(f"normals must be True, False or None (as the orientation "
                                f"says), got {normals!r}")
    if orient != "none" and not normals:
        raise InvalidParameters(f"{orient_said} orients the written normals; it cannot go "
                                f"with {false_said}")
    return bool(normals)


def _check(points, normals) -> tuple[np.ndarray, np.ndarray]:
    p = np.asarray(points, dtype=np.float64)
    n = np.asarray(normals, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3 or n.shape != p.shape:
        raise InvalidInput(f"points and normals must both be (N, 3) arrays, got {p.shape} "
                           f"and {n.shape}")
    return p, n


def orient_normals(points, normals, method: str = "mst", *, viewpoint=None,
                   k: int = 10, reference=None) -> np.ndarray:
    """Orient unsigned normals consistently.

    Parameters
    ----------
    points : (N, 3) float64
    normals : (N, 3) float64
        unit normals of unknown sign.
    method : {'none', 'up', 'viewpoint', 'mst', 'input'}
    viewpoint : (3,) float, optional
        the point normals should face (required by 'viewpoint').
    reference : (N, 3) float, optional
        the normals whose sides 'input' keeps (required by it): each normal is negated
        where it points away from its row's (a row of zeros or NaN keeps it as it is).
    k : int
        neighbours per point in the 'mst' graph.

    Returns
    -------
    (N, 3) float64
        ``normals`` with some rows negated.

    Examples
    --------
    >>> import numpy as np
    >>> orient_normals(np.zeros((2, 3)), [[0, 0, -1.0], [0, 0, 1.0]], "up")[:, 2]
    array([1., 1.])
    """
    method = method.lower() if isinstance(method, str) else method  # words in any case
    if method not in METHODS:
        raise InvalidParameters(f"orientation method must be one of {', '.join(METHODS)}, "
                                f"got {method!r}")
    p, n = _check(points, normals)
    if method == "none":
        return n.copy()
    if method == "up":
        flip = n[:, 2] < 0
    elif method == "viewpoint":
        if viewpoint is None:
            raise InvalidParameters("orientation 'viewpoint' needs a viewpoint (x, y, z)")
        v = np.asarray(viewpoint, dtype=np.float64).reshape(-1)
        if v.shape != (3,) or not np.isfinite(v).all():
            raise InvalidParameters(f"viewpoint must be three finite numbers, got {viewpoint!r}")
        flip = np.einsum("ij,ij->i", n, v - p) < 0
    elif method == "input":
        if reference is None:
            raise InvalidParameters("orientation 'input' needs the input's own normals")
        ref = np.asarray(reference, dtype=np.float64)
        if ref.shape != n.shape:
            raise InvalidInput(f"the input's normals must be {n.shape}, got {ref.shape}")
        with np.errstate(invalid="ignore"):
            flip = np.einsum("ij,ij->i", n, ref) < 0  # NaN compares False: kept
    else:
        if isinstance(k, bool) or not isinstance(k, (int, np.integer)) or k < 1:
            raise InvalidParameters(f"k must be an integer >= 1, got {k!r}")
        flip = _mst_flips(p, n, int(k))
    return np.where(flip[:, None], -n, n)


def _mst_flips(p: np.ndarray, n: np.ndarray, k: int) -> np.ndarray:
    """Which normals to negate so that every MST edge joins agreeing normals."""
    m = len(p)
    if m == 0:
        return np.zeros(0, dtype=bool)
    kk = min(k + 1, m)
    nbh = KnnIndex(p).query(kk).idx[:, 1:]          # drop the point itself
    i = np.repeat(np.arange(m), kk - 1)
    j = nbh.ravel()
    # 1 - |cos| is 0 for parallel normals, and csgraph drops zero weights: shift all
    # weights by a constant, which leaves the minimum spanning tree unchanged
    w = 1.0 - np.abs(np.einsum("ij,ij->i", n[i], n[j])) + 1e-6
    graph = coo_matrix((w, (i, j)), shape=(m, m)).tocsr()
    tree = minimum_spanning_tree(graph)
    _, comp = connected_components(tree, directed=False)
    # one virtual root joined to each component's highest point: one traversal for all
    seed = _highest(p[:, 2], comp)
    root = m
    edges = tree.tocoo()
    rows = np.concatenate([edges.row, np.full(len(seed), root)])
    cols = np.concatenate([edges.col, seed])
    forest = coo_matrix((np.ones(len(rows)), (rows, cols)), shape=(m + 1, m + 1)).tocsr()
    order, parent = breadth_first_order(forest, root, directed=False,
                                        return_predecessors=True)
    if len(order) != m + 1:  # pragma: no cover - every point is in some component
        raise RuntimeError("internal error: orientation tree does not span the cloud")
    parent[root] = root
    # flip[c]: does c disagree with its parent? (the seeds' parent is +z)
    nn = np.vstack([n, [0.0, 0.0, 1.0]])
    flip = np.einsum("ij,ij->i", nn, nn[parent]) < 0
    flip[root] = False
    # pointer jumping: after it, flip[c] is the parity of flips on the path c -> root
    par = parent.copy()
    while (par != root).any():
        flip ^= flip[par]
        par = par[par]
    return flip[:m]


def _highest(z: np.ndarray, comp: np.ndarray) -> np.ndarray:
    """Index of the point of largest z in each component (ties: the lowest index)."""
    order = np.lexsort((np.arange(len(z)), -z, comp))
    first = np.ones(len(order), dtype=bool)
    first[1:] = comp[order][1:] != comp[order][:-1]
    return order[first]
