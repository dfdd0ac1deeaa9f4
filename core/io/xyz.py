"""XYZ / TXT / CSV text clouds: one point a line, whitespace, comma or semicolon separated.

An optional first line of column names is recognised (it does not parse as numbers;
quotes around the names are ignored); ``x``, ``y``, ``z`` (any case) are found by name,
or where a header has none of one, the names surveys and GIS exports use
(:data:`AXIS_NAMES`: easting, northing, elevation, lon, lat, height, ...), and a header
that names no column of an axis is refused, naming the columns it has. Without a
header the coordinates are the first three columns. Numbers in quotes (``"1.5"``, as
spreadsheets write CSV) are read as numbers where the first data row quotes them (a file
that quotes only later rows is refused at the first such row; a quoted field holding the
separator, ``"a,b"``, is not read). Lines starting with ``#`` are comments: those above
the first row (the header line, or the first data row) are kept in a text output, those
among the rows are not (the rows are read in blocks, which keep no place for them), with
a :class:`~mrpca.core.io.FormatWarning` saying how many; a ``#`` after a row's values
opens a comment too, which the output does not keep. A repeated name of the header
(``a,a``) is made distinct for the attributes (``a``, ``a_2``): a text output has the
header as written, another format the new names, with a warning. Every other column is
written back exactly as its input text (the header line, the comment lines kept and the
separator too: a tab-separated file stays tab-separated; quotes around the values of
the other columns stay, the new x, y and z are written without), so IDs keep their
leading zeros and big integers every digit; their values as numbers are what other
formats get, and a text column, which they cannot hold, is dropped there with a warning.
Positions are written to full double precision. Lines end in ``\n`` (LF) in the output
whatever the input's (``\r\n`` is read as well).
"""

from __future__ import annotations

import codecs
import io
import re
import warnings
from dataclasses import dataclass, field
from itertools import islice
from pathlib import Path

import numpy as np

from ..errors import CorruptInput, InvalidInput
from .base import (
    CloudReader,
    Codec,
    FormatWarning,
    FormatWriter,
    WriteOptions,
    distinct_names,
    point_count,
    register,
    renamed_columns,
    repeated_names,
)
from .tables import RowReader, as_text, first_bad_row, format_rows, plural

__all__ = ["Rows", "TextCodec", "TextHeader", "TextReader", "TableWriter", "column_kinds"]

# a line starts after \n or a lone \r (classic Mac files), as the reader's universal
# newlines read them (found by review: CR-only files were counted as one line)
_DATA_LINE = re.compile(rb"(?:^|(?<=\r))[ \t]*[^\s#]", re.M)
_COMMENT_LINE = re.compile(rb"(?:^|(?<=\r))[ \t]*#", re.M)
_INTEGER = re.compile(r"^[+-]?\d+$")
#: a number written with a decimal comma (500000,856), as European spreadsheets export
_DECIMAL_COMMA = re.compile(r"^[+-]?\d+,\d+$")


def _quoted(token: str) -> bool:
    """Whether a token is in quotes (``"1.5"`` of a spreadsheet's CSV)."""
    return len(token) >= 2 and token[0] == token[-1] and token[0] in "\"'"


def _unquote(token: str) -> str:
    """A token without the quotes around it."""
    return token[1:-1].strip() if _quoted(token) else token


def is_plain_number(token: str) -> bool:
    """Whether float() reads ``token`` as it stands."""
    try:
        float(token)
    except ValueError:
        return False
    return True


def is_number(token: str) -> bool:
    """Whether ``token`` is a number, in quotes or not."""
    return is_plain_number(_unquote(token))


@dataclass
class TextHeader:
    """The layout of a text table of points."""

    name: str
    ncols: int
    xyz: tuple[int, int, int] = (0, 1, 2)
    names: list[str] | None = None      # the header line's names, if it has one
    delimiter: str | None = None        # None: whitespace
    numeric: tuple[bool, ...] = ()      # which columns hold numbers (from the first row)
    preamble: list[str] = field(default_factory=list)  # comment lines before the data
    intlike: tuple[bool, ...] = ()      # which columns hold integers (from the first row)
    blank: str = " "                    # the whitespace between columns ("\t" if tabs)
    labels: list[str] | None = None     # the header line's names as written (quotes...)
    quoted: bool = False                # the first data row has quoted tokens
    later_comments: int = 0             # comment lines after the preamble (not kept)
    #: names the header gives more than one column, each with those columns (1-based;
    #: :attr:`names` has ``a_2`` ... for the second and later)
    twice: list[tuple[str, list[int]]] = field(default_factory=list)

    def column_names(self) -> list[str]:
        return self.names or [f"col{i}" for i in range(self.ncols)]

    @property
    def others(self) -> tuple[int, ...]:
        """The columns other than x, y, z, in file order: those kept as tokens."""
        return tuple(i for i in range(self.ncols) if i not in self.xyz)

    @property
    def fast(self) -> bool:
        """Every column is numeric: rows are parsed as numbers (the others also kept as
        their tokens), not as text (a quoted number is read as text and unquoted)."""
        return all(self.numeric) and not self.quoted

    @property
    def sep(self) -> str:
        return self.delimiter or self.blank


@dataclass
class Rows:
    """A block of text rows: the exact tokens of every column but x, y, z (in
    ``header.others`` order), the positions, and the other columns as numbers when the
    table was parsed as numbers."""

    text: np.ndarray                    # (m, len(others)) str
    xyz: np.ndarray                     # (m, 3) float64
    numbers: np.ndarray | None = None   # (m, len(others)) float64, in a numeric table

    def __len__(self) -> int:
        return len(self.xyz)

    def __getitem__(self, s: slice) -> Rows:
        return Rows(self.text[s], self.xyz[s],
                    None if self.numbers is None else self.numbers[s])


def count_rows(path: Path) -> tuple[int, int]:
    """Non-blank, non-comment lines of a text file, and its comment lines, counted in 4
    MiB blocks."""
    n = comments = 0
    with open(path, "rb") as fh:
        if fh.read(3) != codecs.BOM_UTF8:  # a byte-order mark is no data (read as utf-8-sig)
            fh.seek(0)
        while block := fh.read(1 << 22):
            # to the block's last line end (\n or \r), the rest read again with the next;
            # a line longer than the block is read on in pieces, each searched once
            end = max(block.rfind(b"\n"), block.rfind(b"\r"))
            if end < 0:
                parts = [block]
                while (more := fh.read(1 << 20)) and \
                        (end := max(more.rfind(b"\n"), more.rfind(b"\r"))) < 0:
                    parts.append(more)
                parts.append(more)
                end += sum(len(p) for p in parts[:-1]) if more else -1
                block = b"".join(parts)
                if not more:
                    end = len(block) - 1
            if end + 1 < len(block):
                fh.seek(end + 1 - len(block), io.SEEK_CUR)
                block = block[:end + 1]
            n += len(_DATA_LINE.findall(block))
            comments += len(_COMMENT_LINE.findall(block))
    return n, comments


def _split(line: str, delimiter: str | None) -> list[str]:
    return [t.strip() for t in line.split(delimiter)] if delimiter else line.split()


class TextReader(CloudReader):
    """Rows of a text table after ``skip`` lines of header."""

    def __init__(self, codec, path: Path, header: TextHeader, count: int, skip: int,
                 fmt: str):
        super().__init__(codec, path, header, count, fmt)
        self._fh = open(path, encoding="utf-8-sig", newline=None)
        try:
            list(islice(self._fh, skip))
        except BaseException:
            self._fh.close()
            raise
        self.rows = RowReader(self._fh, path.name,
                              dtype=np.float64 if header.fast else str,
                              delimiter=header.delimiter,
                              comments="#", ncols=header.ncols, line=skip + 1,
                              expected=plural(count, "point") if fmt == "off" else None,
                              text=header.others if header.fast else None)

    def iter_chunks(self, n: int):
        """Positions only: a numeric table's other columns are not kept as text here
        (the second parse that keeps them costs as much as the first)."""
        n = point_count(n, "iter_chunks(n)", 1)
        while self.position < self.count:
            start = self.position
            m = min(n, self.count - start)
            xyz = self._read(m, tokens=False).xyz
            self.position += m
            yield start, xyz

    def _read(self, m: int, tokens: bool = True) -> Rows:
        rows = self.rows.read(m, tokens=tokens)
        if self.header.fast and not tokens:
            rows = (rows, None)
        got = len(rows[0] if self.header.fast else rows)
        if got < m:
            raise CorruptInput(f"{self.name}: truncated: expected "
                               f"{plural(self.count, 'point')} but the file ends after "
                               f"{self.position + got}")
        if self.position + m == self.count and self.format != "off":
            # every row counted is read: one more would be a row the count missed (an
            # OFF's faces follow its vertices)
            more = self.rows.read(1, tokens=False)
            if len(more):
                raise CorruptInput(f"{self.name}: more rows than the {self.count} counted "
                                   f"(its line ends read otherwise?): cannot tell its points")
        xyz, others = list(self.header.xyz), list(self.header.others)
        if self.header.fast:
            numbers, text = rows
            return Rows(text, numbers[:, xyz], numbers[:, others])
        if self.header.delimiter:
            rows = np.char.strip(rows)
        coords = rows[:, xyz]
        if self.header.quoted:
            coords = np.char.strip(coords, "\"'")
        try:
            pos = coords.astype(np.float64)
        except ValueError:
            i = first_bad_row(coords)
            comma = all(_DECIMAL_COMMA.match(str(t)) for t in coords[i])
            raise CorruptInput(f"{self.name}: point {self.position + i + 1}: coordinates "
                               f"{' '.join(coords[i])!r} are not numbers"
                               + (": they have a decimal comma; export the file with '.' "
                                  "as the decimal mark" if comma else "")) from None
        return Rows(rows[:, others], pos)

    def copy_rest(self, out) -> None:
        while chunk := self._fh.read(1 << 20):
            out.write(chunk.encode("utf-8"))

    def close(self) -> None:
        self._fh.close()


def _fields(line: str) -> tuple[str | None, list[str]]:
    """A line's separator (';' or ',' where it has one, else whitespace) and fields."""
    delimiter = next((d for d in (";", ",") if d in line), None)
    return delimiter, _split(line.strip(), delimiter)


def _uncommented(line: str) -> str:
    """A data line without the comment a '#' after its values opens."""
    return line.split("#", 1)[0]


def _first_lines(path: Path) -> tuple[list[str], list[tuple[int, str]]]:
    """Comment lines at the top and the first two other lines with their numbers."""
    preamble: list[str] = []
    found: list[tuple[int, str]] = []
    with open(path, encoding="utf-8-sig", newline=None) as fh:
        try:
            for i, line in enumerate(fh):
                s = line.strip()
                if s and not s.startswith("#"):
                    found.append((i, line))
                    if len(found) == 2:
                        break
                elif not found:
                    preamble.append(line.rstrip("\n"))
        except UnicodeDecodeError:
            raise CorruptInput(f"{path.name}: not a text file") from None
    return preamble, found


def column_kinds(tokens: list[str]) -> tuple[tuple[bool, ...], tuple[bool, ...]]:
    """Which tokens are numbers, and which integers (quoted or not)."""
    return (tuple(is_number(t) for t in tokens),
            tuple(bool(_INTEGER.match(_unquote(t))) for t in tokens))


def _header_name(token: str) -> str:
    """A header token without comment marks (``//X`` of CloudCompare) or quotes."""
    return _unquote(token.strip().lstrip("/#").strip())


#: header names read as a coordinate where no column is named x, y or z (surveys' and
#: GIS exports' names), in this order of preference
AXIS_NAMES = {"x": ("x", "easting", "east", "e", "longitude", "lon"),
              "y": ("y", "northing", "north", "n", "latitude", "lat"),
              "z": ("z", "elevation", "elev", "height", "h", "altitude", "alt")}


def _axis_column(low: list[str], axis: str) -> int | None:
    """The column (of the lower-cased header names) that holds ``axis``."""
    for name in AXIS_NAMES[axis]:
        if name in low:
            return low.index(name)
    return None


class TextCodec(Codec):
    name = "xyz"
    extensions = (".xyz", ".txt", ".csv")
    #: a header's words are split at whitespace or commas; quotes and '#' open comments
    name_forbidden = r"[\s,;#\"']"

    def open(self, path: Path) -> CloudReader:
        if path.stat().st_size == 0:
            raise CorruptInput(f"{path.name}: the file is empty")
        preamble, found = _first_lines(path)
        if not found:  # comments only: a cloud of no points, as a PLY or LAS of 0
            raise InvalidInput(f"{path.name}: the cloud is empty (the file has no rows)")
        at, first = found[0]
        # a '#' after a row's values opens a comment (the rows' parser drops it too):
        # not columns, nor a separator
        delimiter, tokens = _fields(_uncommented(first))
        if not all(column_kinds(tokens)[0][:3]):  # a header: its names as they are
            delimiter, tokens = _fields(first)
        if len(tokens) < 3:
            raise CorruptInput(f"{path.name}: line {at + 1} has {len(tokens)} column(s); "
                               "a point needs x, y and z")
        (rows, comments), names, labels, skip, data = count_rows(path), None, None, at, tokens
        twice: list[tuple[str, list[int]]] = []
        xyz = (0, 1, 2)
        if not all(column_kinds(tokens)[0][:3]):
            labels = tokens
            names, twice = distinct_names([_header_name(t) for t in tokens])
            low = [n.lower() for n in names]
            at_axis = {a: _axis_column(low, a) for a in "xyz"}
            missing = [a for a, i in at_axis.items() if i is None]
            if missing and all(map(_DECIMAL_COMMA.match, tokens[:3])):
                raise CorruptInput(
                    f"{path.name}: line {at + 1} holds numbers with a decimal comma "
                    f"({'; '.join(tokens[:3])}), which are not read: export the file with "
                    f"'.' as the decimal mark")
            if missing:
                raise CorruptInput(
                    f"{path.name}: line {at + 1} is a header without "
                    f"{', '.join(missing)} column{'s' if len(missing) > 1 else ''} (found: "
                    f"{', '.join(names)}); name the coordinate columns x, y and z (or "
                    f"easting, northing, elevation)")
            xyz = (at_axis["x"], at_axis["y"], at_axis["z"])
            skip, rows = at + 1, rows - 1
            if len(found) < 2:
                raise InvalidInput(f"{path.name}: the cloud is empty (the file has a header "
                                   f"line and no rows)")
            data = _split(_uncommented(found[1][1]).strip(), delimiter)
        # the types of the columns come from the first data row
        numeric, intlike = column_kinds(data)
        blank = "\t" if delimiter is None and "\t" in first.strip() else " "
        header = TextHeader(path.name, len(tokens), xyz, names, delimiter, numeric,
                            preamble, intlike, blank, labels, any(map(_quoted, data)),
                            twice=twice,
                            later_comments=comments - sum(line.lstrip().startswith("#")
                                                          for line in preamble))
        return TextReader(self, path, header, rows, skip, "xyz")

    def xyz(self, header, rec: Rows) -> np.ndarray:
        return rec.xyz

    def columns(self, header, rec) -> dict[str, np.ndarray]:
        out = {}
        names = header.column_names()
        for j, i in enumerate(header.others):
            if not header.numeric[i]:
                continue
            if rec.numbers is not None:
                out[names[i]] = rec.numbers[:, j]
                continue
            text = rec.text[:, j]
            try:
                out[names[i]] = (np.char.strip(text, "\"'") if header.quoted
                                 else text).astype(np.float64)
            except ValueError:
                raise CorruptInput(f"{header.name}: column {names[i]!r} is not numeric in "
                                   "every row") from None
        return out

    def schema(self, header) -> dict[str, np.dtype]:
        names = header.column_names()
        return {names[i]: np.dtype(np.float64) for i in header.others if header.numeric[i]}

    def renamed(self, header) -> list[str]:
        """The repeated names of the header (numeric columns: a text one is dropped by
        another format, as :meth:`dropped` says)."""
        names = header.column_names()
        return repeated_names([(n, at) for n, at in header.twice
                               if any(header.numeric[i - 1] for i in at[1:])],
                              names, "the header", "column", "columns")

    def dropped(self, header) -> str | None:
        names = header.column_names()
        text = [names[i] for i in header.others if not header.numeric[i]]
        if not text:
            return None
        return f"text column{'s' if len(text) > 1 else ''} {', '.join(text)}"

    def writer(self, path: Path, source, opts: WriteOptions) -> FormatWriter:
        if source.codec is self:
            h = source.header
            names = h.column_names()
            layout: list[tuple[str, object]] = [("tok", i) for i in range(h.ncols)]
            for a, i in enumerate(h.xyz):
                layout[i] = ("xyz", a)
            for i, n in enumerate(names):
                if n in self.outputs_names(opts):
                    layout[i] = ("new", n)
            added = self.added(set(names) if h.names else set(), opts)
            layout += [("new", n) for n in added]
            # A .csv made from a whitespace-separated file is comma-separated, unless a
            # text column could hold a comma of its own.
            sep = h.sep
            if opts.suffix == ".csv" and h.delimiter is None and h.fast:
                sep = ","
            head = h.preamble + ([sep.join((h.labels or names) + added)] if h.names else [])
            if h.later_comments:
                # where among the rows each was is not kept by a reader of blocks of rows
                above = "its header line" if h.names else "its first row"
                warnings.warn(f"{opts.dst.name}: {plural(h.later_comments, 'comment line')} "
                              f"of {source.name} below {above} not kept (only those above "
                              f"it are: move them there to keep them)",
                              FormatWarning, stacklevel=4)
            return TableWriter(self, path, source, layout, head, sep)
        schema, rename = self.foreign(source)
        wanted = self.outputs_names(opts)
        layout = [("xyz", a) for a in range(3)]
        layout += [("new" if n in wanted else "col", n) for n in schema]
        added = self.added(set(schema), opts)
        layout += [("new", n) for n in added]
        names = ["x", "y", "z", *schema, *added]
        sep = "," if opts.suffix == ".csv" else " "
        head = [sep.join(names)] if len(names) > 3 else []
        _warn_dropped(source, opts)
        return TableWriter(self, path, source, layout, head, sep, rename)

    def outputs_names(self, opts: WriteOptions) -> set[str]:
        """Names of the requested output columns (to overwrite columns of that name)."""
        return set(self.added(set(), opts))


def _warn_dropped(source, opts: WriteOptions) -> None:
    lost = source.codec.dropped(source.header)
    if lost:
        warnings.warn(f"{opts.dst.name}: not representable in {opts.suffix[1:].upper()}, "
                      f"dropped: {lost}", FormatWarning, stacklevel=4)


class TableWriter(FormatWriter):
    """Text rows from a layout of columns: ('tok', i) the source's i-th token column,
    ('xyz', a) a new coordinate, ('new', name) a requested output, ('col', name) a named
    attribute of a source in another format."""

    def __init__(self, codec: Codec, path: Path, source, layout, head: list[str], sep: str,
                 rename: dict[str, str] | None = None):
        self.codec, self.source, self.layout, self.sep = codec, source, layout, sep
        self.rename = rename or {}
        self.foreign = source.codec is not codec
        if not self.foreign:  # the source's column i is its tokens' column slot[i]
            self.slot = {i: j for j, i in enumerate(source.header.others)}
        self._fh = open(path, "wb")
        if head:
            self._fh.write(("\n".join(head) + "\n").encode("utf-8"))

    def write(self, rec, xyz, normals, score) -> None:
        new = self.codec.outputs(normals, score)
        cols = {}
        if self.foreign:
            cols = renamed_columns(self.source, rec, self.rename)
        out = []
        for kind, key in self.layout:
            if kind == "tok":
                out.append(as_text(rec.text[:, self.slot[key]]))
            elif kind == "xyz":
                out.append(xyz[:, key])
            elif kind == "new":
                out.append(np.asarray(new[key], dtype=np.float32))
            else:
                out.append(cols[key])
        self._fh.write(format_rows(out, self.sep))

    def finish(self, source) -> None:
        self._fh.close()

    def abort(self) -> None:
        self._fh.close()


register(TextCodec())
