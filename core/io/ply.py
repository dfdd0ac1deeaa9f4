"""PLY: ASCII, binary little-endian and binary big-endian.

The vertex element's properties (colours, normals, anything) are kept with their types;
the other elements (faces, edges ...) are copied verbatim, so PLY -> PLY keeps the
input's encoding. Positions are stored in the type the file declares for x, y, z
(integer types rounded to the nearest value; one outside the type's range is clipped
with a :class:`~mrpca.core.io.FormatWarning`). Files made from another format are binary
little-endian with double x, y, z; 16-bit colours (LAS) that are all 8-bit values times
257 become uchar again, others stay ushort; an OFF mesh's faces become a face element
(``list uchar int vertex_indices``). A property name the vertex element repeats is made
distinct for the attributes (``a``, ``a_2``; a PLY written back keeps the header's), and
a type PLY does not have (``int64`` ...) is :class:`~mrpca.core.errors.UnsupportedFormat`.
"""

from __future__ import annotations

import io
import shutil
import warnings
from collections import deque
from dataclasses import dataclass, field, replace
from itertools import islice
from pathlib import Path

import numpy as np

from ..errors import CorruptInput, MRPCAError, UnsupportedFormat
from .base import (
    COLOURS,
    CloudReader,
    Codec,
    FormatWarning,
    FormatWriter,
    WriteOptions,
    distinct_names,
    register,
    renamed_columns,
    repeated_names,
    source_chunks,
    to_integers,
)
from .tables import RowReader, format_rows, plural, text_io

__all__ = ["PlyCodec", "PlyElement", "PlyHeader", "read_header"]

_TYPES = {"char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1", "short": "i2",
          "int16": "i2", "ushort": "u2", "uint16": "u2", "int": "i4", "int32": "i4",
          "uint": "u4", "uint32": "u4", "float": "f4", "float32": "f4", "double": "f8",
          "float64": "f8"}
_NAMES = {"i1": "char", "u1": "uchar", "i2": "short", "u2": "ushort", "i4": "int",
          "u4": "uint", "f4": "float", "f8": "double"}
#: numeric types some writers put in a PLY header that the PLY format does not have
_FOREIGN_TYPES = {"int64", "uint64", "long", "ulong", "longlong", "ulonglong", "float16",
                  "half", "float128", "longdouble"}
_ENCODINGS = {"ascii": "=", "binary_little_endian": "<", "binary_big_endian": ">"}
_MAX_HEADER = 1 << 20


@dataclass
class PlyElement:
    """One element of a PLY header: its properties as (name, type, list count type)."""

    name: str
    count: int
    props: list[tuple[str, str, str | None]] = field(default_factory=list)

    def has_lists(self) -> bool:
        return any(p[2] is not None for p in self.props)

    def names(self) -> list[str]:
        """The properties' names, a repeated one made distinct (``a``, ``a_2``: numpy's
        fields, and the attributes, are by name; the header written keeps its own)."""
        return distinct_names([p[0] for p in self.props])[0]

    def dtype(self, encoding: str) -> np.dtype:
        order = _ENCODINGS[encoding]
        return np.dtype([(n, order + _TYPES[t])
                         for n, (_, t, _) in zip(self.names(), self.props, strict=True)])

    def lines(self) -> list[str]:
        out = [f"element {self.name} {self.count}"]
        for n, t, c in self.props:
            out.append(f"property list {c} {t} {n}" if c else f"property {t} {n}")
        return out


@dataclass
class PlyHeader:
    """A parsed PLY header and where its data lie."""

    encoding: str
    comments: list[str]
    elements: list[PlyElement]
    vertex: int          # index of the vertex element
    body: int            # byte offset of the first element's data
    lines: int = 0       # number of header lines

    @property
    def vertices(self) -> PlyElement:
        return self.elements[self.vertex]

    def text(self) -> bytes:
        lines = ["ply", f"format {self.encoding} 1.0", *self.comments]
        for e in self.elements:
            lines += e.lines()
        return ("\n".join(lines) + "\nend_header\n").encode("ascii")


def _check_type(name: str, t: str, prop: str) -> None:
    """UnsupportedFormat for a numeric type some writers use that PLY has not (int64 ...):
    a variant of the format, not damage (an unknown word is a malformed header)."""
    if t.lower() in _FOREIGN_TYPES:
        raise UnsupportedFormat(f"{name}: property {prop!r} has type {t!r}, which PLY does "
                                f"not have (PLY's: {', '.join(dict.fromkeys(_NAMES.values()))}"
                                "): write it as int or double")


def read_header(fh, name: str) -> PlyHeader:
    """Parse the header of an open binary PLY file, leaving ``fh`` at the data."""
    first = fh.readline()
    if not first:
        raise CorruptInput(f"{name}: the file is empty")
    if first.strip() != b"ply":
        raise CorruptInput(f"{name}: not a PLY file (it does not start with 'ply')")
    encoding, comments, elements = None, [], []
    nlines = 1
    while True:
        raw = fh.readline()
        nlines += 1
        if not raw or fh.tell() > _MAX_HEADER:
            raise CorruptInput(f"{name}: the PLY header has no end_header line")
        if not raw.endswith(b"\n") and raw.strip() != b"end_header":
            raise CorruptInput(f"{name}: truncated: the file ends in the middle of the PLY "
                               f"header (line {nlines}), before its end_header line")
        try:
            line = raw.decode("ascii").strip()
        except UnicodeDecodeError:
            raise CorruptInput(f"{name}: the PLY header is not ASCII text") from None
        words = line.split()
        if not words:
            continue
        key = words[0]
        try:
            if key == "end_header":
                break
            if key in ("comment", "obj_info"):
                comments.append(line)
            elif key == "format":
                encoding = words[1]
                if encoding not in _ENCODINGS:
                    raise UnsupportedFormat(f"{name}: unknown PLY format {encoding!r}")
            elif key == "element":
                if len(words) != 3 or int(words[2]) < 0:
                    raise ValueError(f"an element needs a name and a count >= 0: {line!r}")
                elements.append(PlyElement(words[1], int(words[2])))
            elif key == "property":
                if not elements:
                    raise ValueError("a property before any element")
                if words[1] == "list":
                    c, t, n = words[2], words[3], words[4]
                    _check_type(name, c, n)
                    _check_type(name, t, n)
                    if c not in _TYPES or t not in _TYPES:
                        raise ValueError(f"unknown type in {line!r}")
                    elements[-1].props.append((n, t, c))
                else:
                    _check_type(name, words[1], words[2])
                    if words[1] not in _TYPES:
                        raise ValueError(f"unknown property type {words[1]!r}")
                    elements[-1].props.append((words[2], words[1], None))
            else:
                raise ValueError(f"unexpected header line {line!r}")
        except MRPCAError:
            raise
        except IndexError:
            raise CorruptInput(f"{name}: malformed PLY header: line {line!r} is cut "
                               "short") from None
        except ValueError as exc:
            raise CorruptInput(f"{name}: malformed PLY header: {exc}") from None
    if encoding is None:
        raise CorruptInput(f"{name}: the PLY header has no format line")
    names = [e.name for e in elements]
    if "vertex" not in names:
        raise CorruptInput(f"{name}: the PLY file has no vertex element")
    v = names.index("vertex")
    vert = elements[v]
    if vert.has_lists():
        raise UnsupportedFormat(f"{name}: PLY vertex elements with list properties are "
                                "not supported")
    missing = {"x", "y", "z"} - {p[0] for p in vert.props}
    if missing:
        raise CorruptInput(f"{name}: the PLY vertex element has no "
                           f"{'/'.join(sorted(missing))} property")
    return PlyHeader(encoding, comments, elements, v, fh.tell(), nlines)


class _PlyReader(CloudReader):
    def __init__(self, codec, path: Path):
        self._fh = open(path, "rb")
        try:
            header = read_header(self._fh, path.name)
            super().__init__(codec, path, header, header.vertices.count, "ply")
            self.dtype = header.vertices.dtype(header.encoding)
            self._skip_prefix(path.stat().st_size)
        except BaseException:
            self._fh.close()
            raise

    def _skip_prefix(self, size: int) -> None:
        h = self.header
        before = h.elements[:h.vertex]
        if any(e.has_lists() for e in before):
            raise UnsupportedFormat(f"{self.name}: PLY files whose vertex element follows "
                                    "an element with list properties are not supported")
        if h.encoding == "ascii":
            self.text = text_io(self._fh, self.name)
            skip = sum(e.count for e in before)
            deque(islice(self.text, skip), maxlen=0)
            self.rows = RowReader(self.text, self.name, dtype=np.float64,
                                  ncols=len(h.vertices.props), line=h.lines + skip + 1,
                                  expected=plural(self.count, "vertex", "vertices"))
            return
        start = h.body + sum(e.count * e.dtype(h.encoding).itemsize for e in before)
        end = start + self.count * self.dtype.itemsize
        if end > size:
            have = max(0, (size - start) // self.dtype.itemsize)
            raise CorruptInput(f"{self.name}: truncated: the header says "
                               f"{plural(self.count, 'vertex', 'vertices')} but the file "
                               f"ends after {have}")
        self._fh.seek(start)

    def _read(self, m: int) -> np.ndarray:
        if self.header.encoding != "ascii":
            buf = self._fh.read(m * self.dtype.itemsize)
            if len(buf) < m * self.dtype.itemsize:
                raise CorruptInput(f"{self.name}: truncated: the header says "
                                   f"{plural(self.count, 'vertex', 'vertices')} but the file "
                                   "ends after "
                                   f"{self.position + len(buf) // self.dtype.itemsize}")
            return np.frombuffer(buf, dtype=self.dtype)
        rows = self.rows.read(m)
        if len(rows) < m:
            raise CorruptInput(f"{self.name}: truncated: the header says "
                               f"{plural(self.count, 'vertex', 'vertices')} but the file "
                               f"ends after {self.position + len(rows)}")
        arr = np.empty(m, dtype=self.dtype)
        for i, n in enumerate(self.dtype.names):
            col, kind = rows[:, i], self.dtype[n]
            if kind.kind in "iu":  # not wrapped or truncated by the cast (found by review)
                info = np.iinfo(kind)
                bad = ~((col == np.floor(col)) & (col >= info.min) & (col <= info.max))
                if bad.any():
                    j = int(np.argmax(bad))
                    raise CorruptInput(f"{self.name}: vertex {self.position + j + 1}: "
                                       f"property {n} is a {kind.name} ({info.min} to "
                                       f"{info.max}), but holds {col[j]:.10g}")
            arr[n] = col
        return arr

    def copy_rest(self, out) -> None:
        if self.header.encoding != "ascii":
            shutil.copyfileobj(self._fh, out)
            return
        while chunk := self.text.read(1 << 20):
            out.write(chunk.encode("utf-8"))

    def close(self) -> None:
        self._fh.close()


def _ply_type(dtype: np.dtype) -> str | None:
    """The PLY type storing ``dtype``: 64-bit integers (no PLY type) become double."""
    dtype = np.dtype(dtype)
    if dtype.kind == "b":
        return "uchar"
    code = dtype.newbyteorder("=").str[1:]
    return "double" if code in ("i8", "u8") else _NAMES.get(code)


class PlyCodec(Codec):
    name = "ply"
    extensions = (".ply",)
    name_forbidden = r"\s"   # a property line is whitespace-separated words

    def open(self, path: Path) -> CloudReader:
        return _PlyReader(self, path)

    def xyz(self, header, rec) -> np.ndarray:
        return np.stack([rec["x"], rec["y"], rec["z"]], axis=1).astype(np.float64)

    def columns(self, header, rec) -> dict[str, np.ndarray]:
        return {n: rec[n] for n in rec.dtype.names if n not in ("x", "y", "z")}

    def schema(self, header) -> dict[str, np.dtype]:
        dt = header.vertices.dtype(header.encoding)
        return {n: dt[n] for n in dt.names if n not in ("x", "y", "z")}

    def renamed(self, header) -> list[str]:
        vert = header.vertices
        names, twice = distinct_names([p[0] for p in vert.props])
        return repeated_names(twice, names, f"the {vert.name} element", "property",
                              "properties")

    def dropped(self, header) -> str | None:
        others = [plural(e.count, e.name) for i, e in enumerate(header.elements)
                  if i != header.vertex and e.count]
        return ", ".join(others) or None

    def writer(self, path: Path, source, opts: WriteOptions) -> FormatWriter:
        return _PlyWriter(self, path, source, opts)

    def check_from(self, source: Path) -> None:
        if source.suffix.lower() in self.extensions:
            with open(source, "rb") as fh:
                _vertex_first(read_header(fh, source.name), source.name)


def _vertex_first(header: PlyHeader, name: str) -> None:
    """The PLY writer keeps a PLY source's elements around its vertices only where the
    vertex element comes first."""
    if header.vertex:
        raise UnsupportedFormat(f"{name}: writing PLY files whose vertex element is not "
                                "the first is not supported")


def _inexact_as_double(source, schema, rename) -> list[str]:
    """The 64-bit integer attributes of another format (LAS extra bytes, text columns)
    with a value that a double, PLY's widest type, cannot hold exactly (beyond 2**53;
    one pass over the source where there are any)."""
    wide = [n for n, dt in schema.items()
            if np.dtype(dt).kind in "iu" and np.dtype(dt).itemsize == 8]
    if not wide:
        return []
    lost: set[str] = set()
    for _, rec in source_chunks(source):
        cols = renamed_columns(source, rec, rename)
        lost.update(n for n in wide if n not in lost and len(cols[n])
                    and (np.abs(cols[n].astype(np.float64)) > 2.0 ** 53).any())
    return [n for n in wide if n in lost]


def _eight_bit_colours(source, schema, rename) -> dict[str, np.dtype]:
    """uchar for 16-bit red/green/blue of another format (LAS) when every value is an
    8-bit one times 257, as LAS stores 8-bit colours: PLY -> LAS -> PLY gives uchar
    colours back (one pass over the source; no value changes)."""
    if not all(np.dtype(schema.get(n, np.float64)) == np.uint16 for n in COLOURS):
        return {}
    for _, rec in source_chunks(source):
        cols = renamed_columns(source, rec, rename)
        if any((cols[n] % 257).any() for n in COLOURS):
            return {}
    return {n: np.dtype(np.uint8) for n in COLOURS}


def _face_lists(n: np.ndarray, idx: np.ndarray, name: str) -> bytes:
    """Binary little-endian ``list uchar int`` rows: each face's vertex count ``n`` and
    then its indices (``idx``, every face's one after the other)."""
    if len(n) and n.max() > 255:
        raise UnsupportedFormat(f"{name}: a face of {n.max()} vertices; the PLY face "
                                "list written here holds at most 255")
    at = np.arange(len(n)) + 4 * (np.cumsum(n) - n)  # each count's byte
    out = np.empty(len(n) + 4 * len(idx), np.uint8)
    index = np.ones(len(out), bool)
    index[at] = False
    out[at] = n
    out[index] = idx.astype("<i4").view(np.uint8)
    return out.tobytes()


class _PlyWriter(FormatWriter):
    def __init__(self, codec: PlyCodec, path: Path, source, opts: WriteOptions):
        self.codec, self.source = codec, source
        self.same = source.codec is codec
        self.faces = 0
        if self.same:
            src = source.header
            _vertex_first(src, source.name)
            vert = replace(src.vertices, props=list(src.vertices.props))
            self.rename: dict[str, str] = {}
            existing = {p[0] for p in vert.props}
            elements = [e if i != src.vertex else vert for i, e in enumerate(src.elements)]
            header = PlyHeader(src.encoding, list(src.comments), elements, src.vertex, 0)
        else:
            schema, self.rename = codec.foreign(source)
            schema.update(_eight_bit_colours(source, schema, self.rename))
            props = [(n, "double", None) for n in ("x", "y", "z")]
            dropped = [n for n, dt in schema.items() if _ply_type(dt) is None]
            wide = _inexact_as_double(source, schema, self.rename)
            if wide:
                warnings.warn(f"{opts.dst.name}: PLY has no 64-bit integers: "
                              f"{', '.join(wide)} stored as double, which rounds their "
                              "values beyond 2**53", FormatWarning, stacklevel=3)
            props += [(n, _ply_type(dt), None) for n, dt in schema.items()
                      if _ply_type(dt) is not None]
            # OFF's faces become a face element (the vertices keep their order)
            self.faces = source.codec.face_count(source.header)
            lost = source.codec.dropped(source.header, faces=False) if self.faces \
                else source.codec.dropped(source.header)
            if dropped or lost:
                what = ", ".join(dropped + ([lost] if lost else []))
                warnings.warn(f"{opts.dst.name}: not representable in PLY, dropped: {what}",
                              FormatWarning, stacklevel=3)
            existing = {p[0] for p in props}
            vert = PlyElement("vertex", source.count, props)
            elements = [vert] + ([PlyElement("face", self.faces,
                                             [("vertex_indices", "int", "uchar")])]
                                 if self.faces else [])
            header = PlyHeader("binary_little_endian", [], elements, 0, 0)
        vert.props += [(n, "float", None) for n in codec.added(existing, opts)]
        self.header = header
        self.dtype = vert.dtype(header.encoding)
        self.name, self.clipped = opts.dst.name, False
        self._fh = open(path, "wb")
        self._fh.write(header.text())

    def write(self, rec, xyz, normals, score) -> None:
        arr = np.empty(len(xyz), dtype=self.dtype)
        cols = self.source.columns(rec)
        for k, v in cols.items():
            k = self.rename.get(k, k)
            if k in self.dtype.names:
                if self.dtype[k] == np.uint8 and v.dtype == np.uint16:
                    v = v // 257  # 8-bit colours that LAS stored times 257
                arr[k] = v
        for a, n in enumerate("xyz"):
            if self.dtype[n].kind == "f":
                arr[n] = xyz[:, a]
                continue
            # integer coordinates: the nearest value, never truncated or wrapped
            arr[n], clipped, _, _ = to_integers(xyz[:, a], self.dtype[n])
            if clipped and not self.clipped:
                self.clipped = True
                info = np.iinfo(self.dtype[n])
                warnings.warn(f"{self.name}: new positions outside the range of the file's "
                              f"{_NAMES[self.dtype[n].str[1:]]} coordinates "
                              f"({info.min}..{info.max}) were clipped to it", FormatWarning,
                              stacklevel=3)
        for n, v in self.codec.outputs(normals, score).items():
            arr[n] = v
        if self.header.encoding == "ascii":
            self._fh.write(format_rows([arr[n] for n in self.dtype.names]))
        else:
            self._fh.write(arr.tobytes())

    def finish(self, source) -> None:
        if self.same:
            source.copy_rest(self._fh)
        elif self.faces:
            rest = io.BytesIO()
            source.copy_rest(rest)
            self._fh.write(_face_lists(*source.codec.faces(source.header, rest.getvalue()),
                                       self.name))
        self._fh.close()

    def abort(self) -> None:
        self._fh.close()


register(PlyCodec())
