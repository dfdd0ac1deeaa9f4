"""Text tables in blocks of rows, vectorised: the parsing under XYZ/CSV, ASCII PLY and OFF.

Rows are parsed by ``numpy.loadtxt`` a block at a time (never a Python loop over lines),
formatted back with numpy's shortest round-trip float text, and ragged rows (polygon
lists of OFF, OBJ and ASCII PLY) are split into a flat token array plus per-row counts.
"""

from __future__ import annotations

import io
from itertools import islice

import numpy as np

from ..errors import CorruptInput

__all__ = ["RowReader", "as_text", "counted_polygons", "fan_triangles", "first_bad_row",
           "format_rows", "plural", "ragged_rows", "text_io"]


def plural(n: int, word: str, many: str | None = None) -> str:
    """``"1 point"``, ``"2 points"`` (``many`` for irregular plurals)."""
    return f"{n} {word if n == 1 else many or word + 's'}"


def first_bad_row(tokens: np.ndarray) -> int:
    """Index of the first row of a token array that does not parse as numbers (bisection,
    no row loop; only on an error path)."""
    lo, hi = 0, len(tokens)
    while hi - lo > 1:
        mid = (lo + hi) // 2
        try:
            tokens[lo:mid].astype(np.float64)
        except ValueError:
            hi = mid
        else:
            lo = mid
    return lo


def _has_data(lines: list[str], comments: str | None) -> bool:
    """Whether a line is neither blank nor a comment (stops at the first that is not:
    the first line, but in a block of comments)."""
    return any((s := line.strip()) and not (comments and s.startswith(comments))
               for line in lines)


def _loadtxt(lines: list[str], dtype, delimiter, comments, ncols, text=None):
    # lines of no data make loadtxt warn "input contained no data"; not silenced by
    # catch_warnings, whose filters are the process's (found by review: it made
    # concurrent jobs lose their own warnings), but never asked
    rows = np.loadtxt(lines, dtype=dtype, delimiter=delimiter, comments=comments,
                      ndmin=2) if _has_data(lines, comments) else np.empty(0, dtype=dtype)
    if rows.size == 0:
        rows = np.empty((0, ncols or 0), dtype=rows.dtype)
    elif ncols is not None and rows.shape[1] != ncols:
        raise ValueError(f"{rows.shape[1]} columns instead of {ncols}")
    if text is None:
        return rows
    if not len(rows) or not text:
        return rows, np.empty((len(rows), len(text)), dtype=str)
    # the same lines again, for the exact tokens of the columns kept as text, in
    # blocks, each held as bytes (1 byte a character, not 4) where it is ASCII
    parts = []
    for i in range(0, len(lines), _TOKEN_ROWS):
        block = lines[i:i + _TOKEN_ROWS]
        if not _has_data(block, comments):  # a block of comments alone
            continue
        t = np.loadtxt(block, dtype=str, delimiter=delimiter, comments=comments, ndmin=2,
                       usecols=text)
        if delimiter:
            t = np.char.strip(t)
        try:
            t = t.astype("S")
        except UnicodeEncodeError:
            pass
        parts.append(t)
    # (bytes and str blocks concatenate to str)
    return rows, parts[0] if len(parts) == 1 else np.concatenate(parts)


#: lines per block of the token parse (its str array is 4 bytes a character)
_TOKEN_ROWS = 1 << 16


class RowReader:
    """Read rows of a delimited text table, ``m`` rows at a time.

    Parameters
    ----------
    fh : text file object
        positioned at the first row.
    name : str
        the file's name, for error messages.
    dtype : numpy dtype
        ``str`` keeps the exact tokens; ``float64`` parses numbers.
    delimiter : str or None
        ``None`` splits on whitespace.
    comments : str or None
        lines starting with it are skipped (blank lines always are).
    ncols : int, optional
        the number of columns every row must have.
    line : int
        the 1-based line number of the first row (for error messages).
    expected : str, optional
        what the header promises (``"1000 vertices"``), for the message when the file
        ends in the middle of a row.
    text : tuple of int, optional
        columns also kept as their exact tokens: :meth:`read` then returns the pair
        ``(rows, tokens)``, ``tokens`` the (m, len(text)) str array of those columns.
    """

    def __init__(self, fh, name: str, *, dtype=str, delimiter: str | None = None,
                 comments: str | None = None, ncols: int | None = None, line: int = 1,
                 expected: str | None = None, text: tuple[int, ...] | None = None):
        self.fh, self.name, self.dtype = fh, name, dtype
        self.delimiter, self.comments, self.ncols = delimiter, comments, ncols
        self.text = text
        self.line, self.expected = line, expected
        self.eof = False
        self.rows = 0

    def _lines(self, n: int) -> list[str]:
        try:
            lines = list(islice(self.fh, n))
        except UnicodeDecodeError as exc:
            raise CorruptInput(f"{self.name}: not a text file near line {self.line} "
                               f"({exc.reason})") from None
        if len(lines) < n:
            self.eof = True
        return lines

    def _parse(self, lines: list[str], first: int, text=None) -> np.ndarray:
        try:
            return _loadtxt(lines, self.dtype, self.delimiter, self.comments, self.ncols,
                            text)
        except ValueError as exc:
            if len(lines) == 1:
                if not lines[0].endswith("\n"):  # the last line, cut short
                    done = self.rows + first - self.line
                    what = f"the header says {self.expected} but the file ends after " \
                        f"{done}" if self.expected else \
                        f"the file ends in the middle of line {first}"
                    raise CorruptInput(f"{self.name}: truncated: {what}") from None
                text = lines[0].strip()[:80]
                reason = str(exc).split(" at row")[0]
                if "string ''" in reason:  # numpy's words for "1,2,,4"
                    reason = "a field is empty"
                raise CorruptInput(f"{self.name}: line {first}: cannot read {text!r}: "
                                   f"{reason}") from None
        # bisect to the first bad line: log2(block) parses, only on the error path
        half = len(lines) // 2
        self._parse(lines[:half], first, text)
        self._parse(lines[half:], first + half, text)
        raise AssertionError("unreachable")  # pragma: no cover

    def read(self, m: int, tokens: bool = True):
        """The next ``m`` rows as an (m, ncols) array (and their tokens, with ``text``,
        unless ``tokens`` is False: a reader of positions only needs no second parse);
        fewer only at the end of the file."""
        text = self.text if tokens else None
        blocks, have = [], 0
        while have < m and not self.eof:
            lines = self._lines(m - have)
            if not lines:
                break
            parsed = self._parse(lines, self.line, text)
            rows = parsed if text is None else parsed[0]
            self.line += len(lines)
            self.rows += len(rows)
            if len(rows):
                blocks.append(parsed)
                have += len(rows)
        if not blocks:
            rows = np.empty((0, self.ncols or 0), dtype=self.dtype)
            return rows if text is None else (rows, np.empty((0, len(text)), dtype=str))
        if len(blocks) == 1:
            return blocks[0]
        if text is None:
            return np.concatenate(blocks)
        return tuple(np.concatenate(part) for part in zip(*blocks, strict=True))


_ROWS_PER_JOIN = 1 << 16


def _tight(col: np.ndarray) -> np.ndarray:
    """A bytes column no wider than its longest value."""
    width = int(np.char.str_len(col).max()) if len(col) else 1
    return col.astype(f"S{max(width, 1)}")


def as_text(col: np.ndarray) -> np.ndarray:
    """Column values as bytes text: integers plainly, floats in the shortest form that
    reads back to the same value (float32 as float32), strings UTF-8."""
    col = np.asarray(col)
    if col.dtype.kind == "U":
        try:
            return _tight(col.astype("S"))
        except UnicodeEncodeError:
            return _tight(np.char.encode(col, "utf-8"))
    if col.dtype.kind == "S":
        return _tight(col)
    if col.dtype.kind == "b":
        col = col.astype(np.uint8)
    return _tight(col.astype("S"))


def format_rows(columns: list[np.ndarray], sep: str = " ") -> bytes:
    """Join equal-length text columns (from :func:`as_text`, or any values) into lines.

    Each column is a fixed-width bytes array padded with NULs; the columns and separators
    are laid side by side as one byte matrix and the padding is dropped, which builds
    every line at once (row blocks keep the matrix in cache).
    """
    if not columns or len(columns[0]) == 0:
        return b""
    cols = [c if c.dtype.kind == "S" else as_text(c) for c in columns]
    sep_byte, out = sep.encode()[0], []
    for a in range(0, len(cols[0]), _ROWS_PER_JOIN):
        block = [c[a:a + _ROWS_PER_JOIN] for c in cols]
        m = len(block[0])
        parts = []
        for j, c in enumerate(block):
            if j:
                parts.append(np.full((m, 1), sep_byte, np.uint8))
            parts.append(np.ascontiguousarray(c).view(np.uint8).reshape(m, c.dtype.itemsize))
        parts.append(np.full((m, 1), ord("\n"), np.uint8))
        flat = np.hstack(parts).ravel()
        out.append(flat[flat != 0].tobytes())
    return b"".join(out)


def ragged_rows(lines: list[str] | list[bytes]) -> tuple[np.ndarray, np.ndarray]:
    """Whitespace tokens of rows of different lengths.

    Returns
    -------
    tokens : (T,) str
        every row's tokens, row after row.
    counts : (R,) intp
        how many tokens each row has.
    """
    if not lines:
        return np.empty(0, dtype=str), np.zeros(0, dtype=np.intp)
    # a row marker token that cannot occur in these text formats
    if isinstance(lines[0], bytes):
        text = (b" \x00 ".join(lines) + b" \x00").decode("ascii", "replace")
    else:
        text = " \x00 ".join(lines) + " \x00"
    tok = np.array(text.split())
    marker = tok == "\x00"
    row = np.cumsum(marker) - marker
    counts = np.bincount(row[~marker], minlength=len(lines)).astype(np.intp)
    return tok[~marker], counts


def counted_polygons(tokens: np.ndarray, counts: np.ndarray, name: str):
    """Polygons written as ``n i1 ... in [extra values]`` rows (OFF, ASCII PLY).

    Returns the flat vertex indices and the polygon sizes.
    """
    try:
        values = tokens.astype(np.int64)
    except ValueError:
        values = tokens.astype(np.float64)  # colours after the indices may be floats
    starts = np.cumsum(counts) - counts
    if len(starts) and (counts == 0).any():
        raise CorruptInput(f"{name}: an empty line where a face was expected")
    n = values[starts].astype(np.int64) if len(starts) else np.zeros(0, np.int64)
    if (n < 0).any() or (n + 1 > counts).any():
        bad = int(np.flatnonzero((n < 0) | (n + 1 > counts))[0])
        raise CorruptInput(f"{name}: face {bad} says {int(n[bad])} vertices but lists "
                           f"{int(counts[bad]) - 1} values")
    offset = np.repeat(starts + 1 - (np.cumsum(n) - n), n)
    flat = values[offset + np.arange(int(n.sum()))]
    if flat.dtype.kind == "f":
        if not np.array_equal(flat, np.round(flat)):
            raise CorruptInput(f"{name}: face vertex indices must be integers")
        flat = flat.astype(np.int64)
    return flat, n


def fan_triangles(flat: np.ndarray, sizes: np.ndarray) -> np.ndarray:
    """Fan-triangulate polygons (v0, v1, ..., vn-1) -> (v0, vj, vj+1); drops those of < 3."""
    sizes = np.asarray(sizes, dtype=np.int64)
    first = np.cumsum(sizes) - sizes
    keep = sizes >= 3
    first, sizes = first[keep], sizes[keep]
    tcount = sizes - 2
    poly = np.repeat(np.arange(len(sizes)), tcount)
    j = np.arange(int(tcount.sum())) - np.repeat(np.cumsum(tcount) - tcount, tcount) + 1
    o = first[poly]
    return np.stack([flat[o], flat[o + j], flat[o + j + 1]], axis=1).astype(np.intp)


def text_io(raw, name: str) -> io.TextIOWrapper:
    """A text view of a binary file positioned after a header."""
    return io.TextIOWrapper(raw, encoding="utf-8", errors="strict", newline=None)
