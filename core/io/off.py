"""OFF (Geomview Object File Format) clouds and meshes: OFF, NOFF, COFF, CNOFF, STOFF ...

The vertices are the points; per-vertex normals (``N``), colours (``C``) and texture
coordinates (``ST``) are kept as named columns (``nx ny nz``, ``red green blue [alpha]``,
``s t``), and the faces are copied verbatim (to PLY, as its face element). Normals, when
asked for, are written as the ``N`` columns (the file becomes NOFF). OFF has no place
for an outlier score.
"""

from __future__ import annotations

import re
import warnings
from pathlib import Path

import numpy as np

from ..errors import CorruptInput, InvalidParameters, UnsupportedFormat
from .base import CloudReader, FormatWarning, FormatWriter, WriteOptions, register
from .tables import plural
from .xyz import (
    TableWriter,
    TextCodec,
    TextHeader,
    TextReader,
    column_kinds,
    is_plain_number,
)

__all__ = ["OffCodec", "OffHeader", "read_off_header"]

_KEYWORD = re.compile(r"^(ST)?(C)?(N)?(4)?(n)?OFF$")
_COMMENT = re.compile(r"#[^\n]*")
_BLANKS = re.compile(r"[ \t\r\f\v]+")


class OffHeader(TextHeader):
    """A text table of vertices plus the OFF keyword and element counts."""

    def __init__(self, name, ncols, names, first, *, st, c, n, nv, nf, ne, lines):
        numeric, intlike = column_kinds(first)
        super().__init__(name, ncols, (0, 1, 2), names, None, numeric, [], intlike)
        self.st, self.c, self.n = st, c, n
        self.nv, self.nf, self.ne, self.lines = nv, nf, ne, lines

    def keyword(self, normals: bool) -> str:
        return ("ST" if self.st else "") + ("C" if self.c else "") + \
            ("N" if self.n or normals else "") + "OFF"


def _tokens(path: Path):
    """(line number, tokens) of the non-comment lines at the top of an OFF file."""
    with open(path, encoding="utf-8-sig", newline=None) as fh:
        try:
            for i, line in enumerate(fh):
                words = line.split("#", 1)[0].split()
                if words:
                    yield i, words
        except UnicodeDecodeError:
            raise CorruptInput(f"{path.name}: not a text file") from None


def read_off_header(path: Path) -> OffHeader:
    """Parse an OFF header: keyword, counts and the first vertex's width."""
    if path.stat().st_size == 0:
        raise CorruptInput(f"{path.name}: the file is empty")
    it = _tokens(path)
    incomplete = CorruptInput(f"{path.name}: the OFF header is incomplete")
    line, words = next(it, (0, None))
    if words is None:
        raise incomplete
    m = _KEYWORD.match(words[0])
    if not m:
        raise CorruptInput(f"{path.name}: not an OFF file (it starts with {words[0]!r})")
    if m.group(4) or m.group(5):
        raise UnsupportedFormat(f"{path.name}: {words[0]} (4-D or n-D OFF) is not "
                                "supported")
    counts = words[1:]
    if not counts:
        line, counts = next(it, (line, None))
        if counts is None:
            raise incomplete
    try:
        nv, nf, ne = (int(c) for c in (counts + ["0", "0"])[:3])
    except ValueError:
        raise CorruptInput(f"{path.name}: malformed OFF counts line "
                           f"{' '.join(counts)!r}") from None
    if nv < 0 or nf < 0 or ne < 0:
        raise CorruptInput(f"{path.name}: negative element counts {nv} {nf} {ne}")
    first_line, first = next(it, (line, None)) if nv else (line, ["0"] * 3)
    if first is None:
        raise CorruptInput(f"{path.name}: truncated: the header says "
                           f"{plural(nv, 'vertex', 'vertices')} but the file has none")
    st, c, n = bool(m.group(1)), bool(m.group(2)), bool(m.group(3))
    width = len(first)
    names = ["x", "y", "z"] + (["nx", "ny", "nz"] if n else [])
    if c:
        ncol = max(3, min(4, width - len(names) - (2 if st else 0)))
        names += ["red", "green", "blue", "alpha"][:ncol]
    if st:
        names += ["s", "t"]
    names += [f"col{i}" for i in range(len(names), width)]
    if width < len(names) or width < 3:
        raise CorruptInput(f"{path.name}: line {first_line + 1}: a {words[0]} vertex needs "
                           f"{len(names)} values, found {width}")
    return OffHeader(path.name, width, names, first, st=st,
                     c=c, n=n, nv=nv, nf=nf, ne=ne, lines=line + 1)


class OffCodec(TextCodec):
    name = "off"
    extensions = (".off",)

    def open(self, path: Path) -> CloudReader:
        h = read_off_header(path)
        return TextReader(self, path, h, h.nv, h.lines, "off")

    def dropped(self, header, faces: bool = True) -> str | None:
        """What a conversion loses: the faces (unless ``faces`` is False: the target
        takes them, :meth:`faces`) and the text columns."""
        lost = [plural(header.nf, "face")] if header.nf and faces else []
        text = super().dropped(header)
        return ", ".join(lost + ([text] if text else [])) or None

    def face_count(self, header) -> int:
        return header.nf

    def faces(self, header, rest: bytes) -> tuple[np.ndarray, np.ndarray]:
        """The faces of the lines after the vertices: each line's first number is the
        face's vertex count n, the next n its vertex indices (0-based); what follows on
        the line (a face colour) is not read."""
        name, nf, nv = header.name, header.nf, header.nv
        text = _COMMENT.sub("", rest.decode("utf-8"))
        lines = np.char.strip(np.array(_BLANKS.sub(" ", text).split("\n")))
        lines = lines[lines != ""][:nf]
        if len(lines) < nf:
            raise CorruptInput(f"{name}: truncated: the header says "
                               f"{plural(nf, 'face')} but the file has {len(lines)}")
        width = np.char.count(lines, " ") + 1
        try:
            flat = np.array(" ".join(lines).split(), dtype=np.float64)
        except ValueError:  # the error path only: the first line that is not numbers
            # (a face line's numbers are not quoted: "2" is no index)
            bad = next(i for i, line in enumerate(lines)
                       if not all(map(is_plain_number, line.split())))
            raise CorruptInput(f"{name}: face {bad + 1}: {lines[bad][:80]!r} is not "
                               "numbers") from None
        start = np.cumsum(width) - width
        n = flat[start]
        short = np.flatnonzero((n < 1) | (n != np.round(n)) | (n > width - 1))
        if len(short):
            f = short[0]
            raise CorruptInput(f"{name}: face {f + 1}: {lines[f][:80]!r} does not list "
                               "as many vertices as its count says")
        n = n.astype(np.int64)
        first = np.cumsum(n) - n
        at = np.repeat(start + 1 - first, n) + np.arange(n.sum())
        idx = flat[at]
        bad = np.flatnonzero((idx < 0) | (idx >= nv) | (idx != np.round(idx)))
        if len(bad):
            f = int(np.searchsorted(first, bad[0], side="right") - 1)
            raise CorruptInput(f"{name}: face {f + 1}: {lines[f][:80]!r} names a vertex "
                               f"that is not one of the {plural(nv, 'vertex', 'vertices')}")
        return n, idx.astype(np.int64)

    def colour_scale(self, header) -> float | None:
        if not header.c:
            return None
        # OFF colours are integers 0..255 or floats 0..1
        at = header.column_names().index("red")
        return 257.0 if all(header.intlike[at:at + 3]) else 65535.0

    def check(self, opts: WriteOptions) -> None:
        if opts.outlier_score:
            raise InvalidParameters(f"{opts.dst.name}: OFF has no place for the outlier "
                                    "score; write .ply, .las/.laz or .xyz instead")

    def writer(self, path: Path, source, opts: WriteOptions) -> FormatWriter:
        if source.codec is self:
            h = source.header
            layout: list[tuple[str, object]] = [("xyz", a) for a in range(3)]
            if opts.normals:
                layout += [("new", n) for n in self.normal_names]
            elif h.n:
                layout += [("tok", i) for i in (3, 4, 5)]
            layout += [("tok", i) for i in range(6 if h.n else 3, h.ncols)]
            head = [h.keyword(opts.normals), f"{h.nv} {h.nf} {h.ne}"]
            return _OffWriter(self, path, source, layout, head, " ")
        schema, _ = self.foreign(source, kept=False)
        kept = [n for n in schema if n not in self.normal_names or not opts.normals]
        lost = source.codec.dropped(source.header)
        if kept or lost:
            warnings.warn(f"{opts.dst.name}: not representable in OFF, dropped: "
                          f"{', '.join(kept + ([lost] if lost else []))}", FormatWarning,
                          stacklevel=3)
        layout = [("xyz", a) for a in range(3)]
        layout += [("new", n) for n in self.normal_names] if opts.normals else []
        head = ["NOFF" if opts.normals else "OFF", f"{source.count} 0 0"]
        return TableWriter(self, path, source, layout, head, " ")


class _OffWriter(TableWriter):
    def finish(self, source) -> None:
        source.copy_rest(self._fh)
        self._fh.close()


register(OffCodec())
