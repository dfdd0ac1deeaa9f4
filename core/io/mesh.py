"""Ground truth for evaluation: triangle meshes (OBJ, OFF, PLY with faces) or clouds.

Polygons are fan-triangulated; OBJ ``v/vt/vn`` and negative (relative) indices are
understood. Binary PLY faces of mixed sizes are located by pointer doubling over the
byte offsets (O(bytes log faces), no loop over faces).
"""

from __future__ import annotations

import os
import re
from itertools import islice
from pathlib import Path

import numpy as np

from ..errors import CorruptInput, UnsupportedFormat
from .base import _REGISTRY, _exists, open_reader
from .ply import _TYPES, PlyElement
from .tables import counted_polygons, fan_triangles, first_bad_row, plural, ragged_rows

__all__ = ["read_truth"]

_OBJ_V = re.compile(rb"^[ \t]*v[ \t]+(\S+)[ \t]+(\S+)[ \t]+(\S+)", re.M)
_OBJ_F = re.compile(rb"^[ \t]*f[ \t]+([^\n#]*)", re.M)
_OBJ_VF = re.compile(rb"^[ \t]*([vf])[ \t]", re.M)


def read_truth(path: str | os.PathLike) -> tuple[np.ndarray, np.ndarray | None]:
    """Read a ground-truth surface.

    Returns
    -------
    vertices : (V, 3) float64
    faces : (F, 3) intp or None
        triangles (polygons fan-triangulated); None for a point cloud.
    """
    p = Path(path)
    _exists(p)  # a folder is named a folder, whatever its name
    ext = p.suffix.lower()
    if ext != ".obj" and ext not in _REGISTRY:
        what = f"extension {p.suffix!r}" if p.suffix else "no extension"
        raise UnsupportedFormat(f"{p.name}: unsupported truth format ({what}); supported: "
                                f"{', '.join(sorted([*_REGISTRY, '.obj']))}")
    if ext == ".obj":
        verts, faces = _read_obj(p)
    else:
        with open_reader(p) as r:
            verts = r.xyz(r.read(r.count))
            faces = _FACES.get(ext, lambda r: None)(r)
    if faces is not None:
        if not len(faces):
            faces = None
        elif faces.min() < 0 or faces.max() >= len(verts):
            bad = faces[(faces < 0) | (faces >= len(verts))][0]
            bad += 1 if ext == ".obj" else 0  # as the file numbers them: OBJ from 1
            raise CorruptInput(f"{p.name}: a face refers to vertex {int(bad)} but there are "
                               f"{len(verts)} vertices")
    return verts, faces


def _is_float(token: bytes) -> bool:
    try:
        float(token)
    except ValueError:
        return False
    return True


def _read_obj(p: Path) -> tuple[np.ndarray, np.ndarray | None]:
    data = p.read_bytes()
    v = _OBJ_V.findall(data)
    if not v:
        raise CorruptInput(f"{p.name}: " + ("the file is empty" if not data.strip() else
                                            "no 'v' vertex lines (not an OBJ mesh?)"))
    tokens = np.array(v)
    try:
        verts = tokens.astype(np.float64)
    except ValueError:
        i = first_bad_row(tokens)
        bad = next(t for t in tokens[i] if not _is_float(t))
        raise CorruptInput(f"{p.name}: vertex {i + 1}: coordinate "
                           f"{bad.decode('utf-8', 'replace')!r} is not a number") from None
    lines = _OBJ_F.findall(data)
    if not lines:
        return verts, None
    tokens, counts = ragged_rows(lines)
    try:
        idx = np.char.partition(tokens, "/")[:, 0].astype(np.int64)  # v/vt/vn -> v
    except ValueError:
        raise CorruptInput(f"{p.name}: a face index is not an integer") from None
    if (idx == 0).any():
        raise CorruptInput(f"{p.name}: OBJ face indices start at 1; found 0")
    if (idx < 0).any():
        # relative indices count back from the vertices defined so far
        kind = np.array(_OBJ_VF.findall(data))
        before = np.cumsum(kind == b"v")[kind == b"f"]
        idx = np.where(idx < 0, np.repeat(before, counts) + idx + 1, idx)
    return verts, fan_triangles(idx - 1, counts)


# -- faces after the vertices ----------------------------------------------------------

def _off_faces(reader) -> np.ndarray | None:
    h = reader.header
    if not h.nf:
        return None
    lines: list[str] = []
    while len(lines) < h.nf:
        block = list(islice(reader._fh, h.nf - len(lines)))
        if not block:
            raise CorruptInput(f"{reader.name}: truncated: the header says "
                               f"{plural(h.nf, 'face')} but the file ends after {len(lines)}")
        arr = np.char.strip(np.char.partition(np.array(block), "#")[:, 0])
        lines += arr[arr != ""].tolist()
    tokens, counts = ragged_rows(lines)
    return fan_triangles(*counted_polygons(tokens, counts, reader.name))


def _face_prop(e: PlyElement) -> str | None:
    lists = [n for n, _, c in e.props if c is not None]
    for name in ("vertex_indices", "vertex_index"):
        if name in lists:
            return name
    return lists[0] if lists else None


def _ply_faces(reader) -> np.ndarray | None:
    h = reader.header
    after = h.elements[h.vertex + 1:]
    if not any(e.name == "face" for e in after):
        return None
    if h.encoding == "ascii":
        return _ply_ascii_faces(reader, after)
    data = reader._fh.read()
    pos, faces = 0, None
    order = "<" if h.encoding == "binary_little_endian" else ">"
    for e in after:
        pos, lists = _binary_element(data, pos, e, order, reader.name)
        if e.name == "face":
            prop = _face_prop(e)
            if prop is None:
                raise CorruptInput(f"{reader.name}: the face element has no list property")
            faces = fan_triangles(*lists[prop])
            break
    return faces


def _ply_ascii_faces(reader, after: list[PlyElement]) -> np.ndarray:
    for e in after:
        lines = list(islice(reader.text, e.count))
        if len(lines) < e.count:
            raise CorruptInput(f"{reader.name}: truncated: the header says "
                               f"{plural(e.count, e.name)} but the file ends after {len(lines)}")
        if e.name != "face":
            continue
        if not e.props or e.props[0][2] is None:
            raise UnsupportedFormat(f"{reader.name}: ASCII PLY faces whose first property is "
                                    "not the vertex list are not supported")
        tokens, counts = ragged_rows(lines)
        return fan_triangles(*counted_polygons(tokens, counts, reader.name))
    raise AssertionError("unreachable")  # pragma: no cover


def _gather(buf: np.ndarray, at: np.ndarray, dtype: np.dtype) -> np.ndarray:
    """Values of ``dtype`` stored at byte offsets ``at`` of ``buf`` (any alignment)."""
    size = dtype.itemsize
    raw = buf[at[:, None] + np.arange(size)]
    return np.ascontiguousarray(raw).view(dtype).ravel()


def _binary_element(data: bytes, pos: int, e: PlyElement, order: str, name: str):
    """Parse one binary element from ``pos``: (end position, {list property: (flat
    values, counts)}). Fixed-size or with one list property."""
    lists = [i for i, p in enumerate(e.props) if p[2] is not None]
    if not lists:
        end = pos + e.count * e.dtype("binary_little_endian").itemsize
        if end > len(data):
            raise CorruptInput(f"{name}: truncated {e.name} data")
        return end, {}
    if len(lists) > 1:
        raise UnsupportedFormat(f"{name}: PLY {e.name} elements with several list "
                                "properties are not supported")
    li = lists[0]
    pre = sum(np.dtype(_TYPES[t]).itemsize for _, t, _c in e.props[:li])
    post = sum(np.dtype(_TYPES[t]).itemsize for _, t, _c in e.props[li + 1:])
    pname, itype, ctype = e.props[li]
    cdt, idt = np.dtype(order + _TYPES[ctype]), np.dtype(order + _TYPES[itype])
    buf = np.frombuffer(data, dtype=np.uint8)
    nbytes = len(buf) - pos
    f = e.count
    if f == 0:
        return pos, {pname: (np.zeros(0, np.int64), np.zeros(0, np.int64))}
    if nbytes < pre + cdt.itemsize:
        raise CorruptInput(f"{name}: truncated: the header says {plural(f, e.name)} but the data "
                           "ends before the first")
    n0 = int(_gather(buf, np.array([pos + pre]), cdt)[0])
    stride = pre + cdt.itemsize + n0 * idt.itemsize + post
    starts = pos + stride * np.arange(f)
    if starts[-1] + stride <= len(buf) and \
            (_gather(buf, starts + pre, cdt) == n0).all():
        counts = np.full(f, n0, dtype=np.int64)
    else:
        starts = _record_starts(buf, pos, f, pre, post, cdt, idt, name, e.name)
        counts = _gather(buf, starts + pre, cdt).astype(np.int64)
    first = np.repeat(starts + pre + cdt.itemsize, counts)
    k = np.arange(int(counts.sum())) - np.repeat(np.cumsum(counts) - counts, counts)
    at = first + k * idt.itemsize
    if len(at) and at.max() + idt.itemsize > len(buf):
        raise CorruptInput(f"{name}: truncated: the {e.name} data ends early")
    flat = _gather(buf, at, idt).astype(np.int64) if len(at) else np.zeros(0, np.int64)
    end = int(starts[-1] + pre + cdt.itemsize + counts[-1] * idt.itemsize + post)
    return end, {pname: (flat, counts)}


def _record_starts(buf, pos, f, pre, post, cdt, idt, name, what) -> np.ndarray:
    """Start offsets of ``f`` variable-size records from ``pos``: every byte offset's
    successor is computed at once, then the chain from ``pos`` is listed by doubling."""
    b = len(buf)
    cand = np.arange(pos, b)
    ok = cand + pre + cdt.itemsize <= b
    nxt = np.full(b - pos + 1, b - pos, dtype=np.int64)  # index b - pos: past the end
    cnt = _gather(buf, cand[ok] + pre, cdt).astype(np.int64)
    step = pre + cdt.itemsize + np.maximum(cnt, 0) * idt.itemsize + post
    nxt[:len(cand)][ok] = np.minimum(cand[ok] - pos + step, b - pos)
    chain = np.zeros(1, dtype=np.int64)
    jump = nxt
    while len(chain) < f:
        chain = np.concatenate([chain, jump[chain]])
        jump = jump[jump]
    chain = chain[:f]
    if (chain >= b - pos).any():
        have = int(np.argmax(chain >= b - pos))
        raise CorruptInput(f"{name}: truncated: the header says {plural(f, what)} but the "
                           f"file ends after {have}")
    return chain + pos


_FACES = {".off": _off_faces, ".ply": _ply_faces}
