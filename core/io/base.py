"""The format-neutral layer: :class:`Cloud`, the streaming reader and writer, the registry.

Every format is a :class:`Codec`: it opens a sequential :class:`CloudReader` (``read(m)``
returns the next ``m`` points as format-specific *records*), knows how to get positions
and named columns out of records, and makes the format's writer. The in-memory API is a
thin layer over the same code: :func:`read_cloud` is one ``read(count)`` of a reader, and
:func:`write_cloud` is one ``write`` of the streaming writer fed by the cloud's records
instead of by re-reading the source file.
"""

from __future__ import annotations

import io
import operator
import os
import re
import warnings
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import InvalidInput, InvalidParameters, MRPCAError, MRPCAWarning, UnsupportedFormat
from .atomic import AtomicFile

__all__ = [
    "Cloud",
    "CloudReader",
    "CloudWriter",
    "Codec",
    "FormatWarning",
    "NonFinite",
    "OUTLIER_NAME",
    "WriteOptions",
    "check_output",
    "check_source",
    "codec_for",
    "has_normals",
    "require_normals",
    "require_file_normals",
    "COLOURS",
    "distinct_names",
    "renamed_columns",
    "repeated_names",
    "source_chunks",
    "to_integers",
    "open_reader",
    "open_writer",
    "read_cloud",
    "register",
    "write_cloud",
]

#: name of the outlier-score column/dimension in every format
OUTLIER_NAME = "mrpca_outlier"


class FormatWarning(MRPCAWarning):
    """Something about a file was changed or dropped to write it (an offset moved, COPC
    index dropped, an attribute the target format cannot hold)."""


@dataclass(frozen=True)
class WriteOptions:
    """What a format writer is asked to produce."""

    dst: Path
    normals: bool = False
    outlier_score: bool = False
    bounds: tuple[np.ndarray, np.ndarray] | None = None

    @property
    def suffix(self) -> str:
        return self.dst.suffix.lower()


class Codec:
    """One file format: reading, the records' contents and writing."""

    name = ""
    extensions: tuple[str, ...] = ()
    #: names the format gives the three normal components
    normal_names: tuple[str, str, str] = ("nx", "ny", "nz")
    #: a regular expression of the characters an attribute's name cannot hold in this
    #: format (a header of words); another format's names that have them are renamed
    name_forbidden = ""

    def open(self, path: Path) -> CloudReader:
        raise NotImplementedError

    def xyz(self, header: Any, rec: Any) -> np.ndarray:
        """(m, 3) float64 positions of a block of records."""
        raise NotImplementedError

    def columns(self, header: Any, rec: Any) -> dict[str, np.ndarray]:
        """Every non-position attribute of a block of records, as named 1-D arrays."""
        raise NotImplementedError

    def schema(self, header: Any) -> dict[str, np.dtype]:
        """Names and dtypes of :meth:`columns`."""
        raise NotImplementedError

    def take(self, rec: Any, start: int, stop: int) -> Any:
        return rec[start:stop]

    def dropped(self, header: Any) -> str | None:
        """What besides the points a conversion to another format loses (e.g. faces)."""
        return None

    def face_count(self, header: Any) -> int:
        """How many faces a source of this format can hand to a format that holds them
        (:meth:`faces`; OFF's, for PLY): none by default."""
        return 0

    def faces(self, header: Any, rest: bytes) -> tuple[np.ndarray, np.ndarray]:
        """The :meth:`face_count` faces in ``rest`` (what follows the points,
        :meth:`CloudReader.copy_rest`): each face's vertex count, and every face's
        vertex indices one after the other."""
        raise NotImplementedError

    def colour_scale(self, header: Any) -> float | None:
        """The factor taking this format's red/green/blue to 16 bits (LAS's colours):
        257 for 8-bit colours (PLY's uchar), None where they are 16-bit already or the
        format does not say."""
        # named as the LAS writer matches names: in any case
        dtype = next((t for n, t in self.schema(header).items() if n.lower() == "red"), None)
        return 257.0 if dtype is not None and np.dtype(dtype) == np.uint8 else None

    def renamed(self, header: Any) -> list[str]:
        """Attributes that go by another name than the file gives them, one line each
        (a text header's second ``a`` is ``a_2``): said where a conversion writes the
        new name."""
        return []

    def check(self, opts: WriteOptions) -> None:
        """Refuse, before anything is written, options the format cannot hold
        (InvalidParameters: the format itself is written, not with them)."""

    def check_from(self, source: Path) -> None:
        """Refuse, before any work, a ``source`` file this format's writer would refuse
        to write from (only its header is read)."""

    def writer(self, path: Path, source: Source, opts: WriteOptions) -> FormatWriter:
        raise NotImplementedError

    # -- shared by the writers ---------------------------------------------------------
    def foreign(self, source: Source, kept: bool = True
                ) -> tuple[dict[str, np.dtype], dict[str, str]]:
        """The schema of another format's source under this format's names (normals are
        renamed so that they are recognised as normals; a name with a character the
        format cannot hold, :attr:`name_forbidden`, gets ``_`` for it, with a
        FormatWarning, as does a name the source's own file does not give, ``kept``
        being that the writer keeps the attributes), and the renaming itself."""
        rename = dict(zip(source.codec.normal_names, self.normal_names, strict=True))
        theirs = source.schema()
        for line in source.codec.renamed(source.header) if kept else ():
            warnings.warn(f"{source.name}: {line} (rename them to choose the names)",
                          FormatWarning, stacklevel=4)
        if self.name_forbidden:
            taken = {rename.get(k, k) for k in theirs}
            changed = []
            for k in theirs:
                if k in rename or not re.search(self.name_forbidden, k):
                    continue
                new = base = re.sub(self.name_forbidden, "_", k)
                i = 2
                while new in taken:
                    new, i = f"{base}_{i}", i + 1
                taken.add(new)
                rename[k] = new
                changed.append(f"{k!r} -> {new!r}")
            if changed:
                warnings.warn(f"{source.name}: renamed for the {self.name.upper()} header, "
                              f"whose names are single words: {', '.join(changed)}",
                              FormatWarning, stacklevel=4)
        schema = {rename.get(k, k): v for k, v in theirs.items()}
        return schema, rename

    def added(self, existing, opts: WriteOptions) -> list[str]:
        """Columns to add to ``existing`` names for the requested outputs."""
        new = list(self.normal_names) if opts.normals else []
        if opts.outlier_score:
            new.append(OUTLIER_NAME)
        return [n for n in new if n not in existing]

    def outputs(self, normals, score) -> dict[str, np.ndarray]:
        """The requested output values of one chunk by their column names."""
        out = {}
        if normals is not None:
            out.update(zip(self.normal_names, normals.T, strict=True))
        if score is not None:
            out[OUTLIER_NAME] = score
        return out


class FormatWriter:
    """A format's writer: blocks of source records plus new values in, a file out."""

    def write(self, rec: Any, xyz: np.ndarray, normals: np.ndarray | None,
              score: np.ndarray | None) -> None:
        raise NotImplementedError

    def finish(self, source: Source) -> None:
        """Write what follows the points (faces, EVLRs) and close the file."""

    def abort(self) -> None:
        """Close the file after a failure (the caller removes it)."""


_REGISTRY: dict[str, Codec] = {}


def register(codec: Codec) -> Codec:
    for ext in codec.extensions:
        _REGISTRY[ext] = codec
    return codec


def codec_for(path: str | os.PathLike) -> Codec:
    """The codec of a path's extension (case-insensitive), or :class:`UnsupportedFormat`."""
    p = Path(path)
    ext = p.suffix.lower()
    if ext not in _REGISTRY:
        what = f"extension {p.suffix!r}" if p.suffix else "no extension"
        raise UnsupportedFormat(f"{p.name}: unsupported file format ({what}); supported: "
                                f"{', '.join(sorted(_REGISTRY))}")
    return _REGISTRY[ext]


# -- reading ------------------------------------------------------------------------------

class _Source:
    """What readers and in-memory clouds share: the records' contents through the codec."""

    codec: Codec
    header: Any

    def xyz(self, rec: Any) -> np.ndarray:
        """(m, 3) float64 positions of a block of records."""
        return self.codec.xyz(self.header, rec)

    def columns(self, rec: Any) -> dict[str, np.ndarray]:
        """Every other attribute of a block of records, by name."""
        return self.codec.columns(self.header, rec)

    def schema(self) -> dict[str, np.dtype]:
        """Names and dtypes of :meth:`columns`."""
        return self.codec.schema(self.header)


class NonFinite:
    """Counts a file's points with NaN or infinite coordinates over its chunks, and the
    first one's row, for one refusal after the pass (every pass that reads a whole
    file for a run)."""

    def __init__(self) -> None:
        self.count, self.first = 0, -1

    def any_in(self, start: int, xyz: np.ndarray) -> bool:
        """Count the chunk of rows ``start ..``; whether it has any."""
        bad = ~np.isfinite(xyz).all(axis=1)
        if not bad.any():
            return False
        if self.first < 0:
            self.first = start + int(np.flatnonzero(bad)[0])
        self.count += int(bad.sum())
        return True

    def check(self, name: str) -> None:
        """InvalidInput naming the file ``name`` where any was counted."""
        if self.count:
            raise InvalidInput(f"{name}: {self.count} point(s) have NaN or infinite "
                               f"coordinates (first at index {self.first})")


def point_count(m: Any, what: str, least: int) -> int:
    """``m`` as a count of points (a whole number, numpy's too) of at least ``least``;
    else InvalidParameters naming ``what``."""
    try:
        n = operator.index(m)
    except TypeError:
        raise InvalidParameters(f"{what}: a count of points is a whole number, got "
                                f"{m!r}") from None
    if n < least:
        raise InvalidParameters(f"{what}: a count of points of at least {least}, got {n}")
    return n


class CloudReader(_Source):
    """Sequential reader of a point-cloud file: the streaming API.

    Attributes
    ----------
    count : int
        the number of points in the file.
    format : str
        'las', 'laz', 'ply', 'xyz' or 'off'.
    """

    def __init__(self, codec: Codec, path: Path, header: Any, count: int, fmt: str):
        self.codec, self.path, self.header = codec, path, header
        self.count, self.format = int(count), fmt
        self.position = 0

    @property
    def name(self) -> str:
        return self.path.name

    def _read(self, m: int) -> Any:
        raise NotImplementedError

    def read(self, m: int) -> Any:
        """The next ``min(m, left)`` points as records of the format."""
        m = min(point_count(m, "read(m)", 0), self.count - self.position)
        rec = self._read(m)
        self.position += m
        return rec

    def iter_chunks(self, n: int) -> Iterator[tuple[int, np.ndarray]]:
        """Yield ``(start_index, xyz (m, 3) float64)`` in file order, ``m <= n``."""
        n = point_count(n, "iter_chunks(n)", 1)
        while self.position < self.count:
            start = self.position
            yield start, self.xyz(self.read(n))

    def copy_rest(self, out) -> None:
        """Copy what follows the points (other PLY elements, OFF faces) to ``out``."""

    def close(self) -> None:
        """Close the file."""

    def __enter__(self) -> CloudReader:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


@dataclass
class Cloud:
    """A whole point cloud in memory, with what it takes to write its attributes back.

    Attributes
    ----------
    points : (N, 3) float64
        positions.
    format : str
        the format read: 'las', 'laz', 'ply', 'xyz' or 'off'.
    path : Path or None
        the file it came from.
    """

    points: np.ndarray
    format: str
    path: Path | None
    header: Any = field(repr=False)
    records: Any = field(repr=False)
    codec: Codec = field(repr=False)
    trailer: bytes = field(default=b"", repr=False)

    def __len__(self) -> int:
        return len(self.points)

    @property
    def attributes(self) -> dict[str, np.ndarray]:
        """Every non-position attribute by name (LAS dimensions, PLY properties, columns)."""
        return self.codec.columns(self.header, self.records)


#: the colour attributes (LAS's names; others' are matched to them in any case)
COLOURS = ("red", "green", "blue")


def distinct_names(names: list[str]) -> tuple[list[str], list[tuple[str, list[int]]]]:
    """``names`` with every repeat of a name made distinct (``a, a`` -> ``a, a_2``: a
    file's attributes are kept by name, and a second ``a`` would replace the first), and
    each repeated name with its places (1-based), for :func:`repeated_names`."""
    taken, out, twice = {n.lower() for n in names}, list(names), []
    for n in dict.fromkeys(names):
        at = [i for i, m in enumerate(names) if m == n]
        for i in at[1:]:
            k = 2
            while f"{n}_{k}".lower() in taken:
                k += 1
            out[i] = f"{n}_{k}"
            taken.add(out[i].lower())
        if len(at) > 1:
            twice.append((n, [i + 1 for i in at]))
    return out, twice


def repeated_names(twice: list[tuple[str, list[int]]], names: list[str], where: str,
                   what: str, whats: str) -> list[str]:
    """One line for each repeated name of :func:`distinct_names`: where the file gives
    it (``what``, ``whats``: the word for one place and for several) and what the repeats
    are written as (:meth:`Codec.renamed`)."""
    return [f"{where} names {n!r} in {whats} {', '.join(map(str, at[:-1]))} and {at[-1]}: "
            + ", ".join(f"{what} {i} is written as {names[i - 1]!r}" for i in at[1:])
            for n, at in twice]


def renamed_columns(source, rec, rename: dict[str, str]) -> dict[str, np.ndarray]:
    """``source``'s columns of the records ``rec`` under the names ``rename`` gives them
    (a writer's names for a foreign source's attributes, :meth:`Codec.foreign`)."""
    return {rename.get(k, k): v for k, v in source.columns(rec).items()}


def source_chunks(source: Source, n: int = 1 << 20) -> Iterator[tuple[np.ndarray, Any]]:
    """Every ``(positions, records)`` block of a source, without moving it: an in-memory
    cloud's whole records at once, a file's by a second reader of it (for writers that
    must see all the points before their header: bounds, value ranges)."""
    cloud = getattr(source, "cloud", None)
    if cloud is not None:
        yield cloud.points, cloud.records
        return
    with open_reader(source.path) as r:
        while r.position < r.count:
            rec = r.read(n)
            yield r.xyz(rec), rec


class _MemorySource(_Source):
    """The records of a :class:`Cloud`, served like a reader re-reading its file."""

    def __init__(self, cloud: Cloud):
        self.cloud, self.codec, self.header = cloud, cloud.codec, cloud.header
        self.count, self.format = len(cloud.points), cloud.format
        self.path = cloud.path or Path("<memory>")
        self.name = self.path.name
        self.position = 0

    def read(self, m: int) -> Any:
        rec = self.codec.take(self.cloud.records, self.position, self.position + m)
        self.position = min(self.position + m, self.count)
        return rec

    def copy_rest(self, out) -> None:
        out.write(self.cloud.trailer)

    def close(self) -> None:
        pass


Source = CloudReader | _MemorySource


def _exists(path: Path) -> None:
    if not path.exists():
        raise InvalidInput(f"{path}: no such file")
    if path.is_dir():
        raise InvalidInput(f"{path}: is a folder, not a point-cloud file")


def check_source(path: str | os.PathLike) -> Codec:
    """The codec of an input file that exists and is not a folder; InvalidInput or
    :class:`UnsupportedFormat` otherwise (a folder is named as one, whatever its name)."""
    path = Path(path)
    if path.is_dir():
        _exists(path)
    codec = codec_for(path)
    _exists(path)
    return codec


def has_normals(source: Source) -> bool:
    """Whether a source carries normals of its own (its format's three names: nx/ny/nz,
    normal_x/y/z in LAS)."""
    return set(source.codec.normal_names) <= set(source.schema())


def require_normals(source: Source) -> None:
    """InvalidParameters unless the source :func:`has_normals` (orient 'input')."""
    if not has_normals(source):
        raise InvalidParameters(
            f"orient 'input' keeps the sides of the input's own normals, and "
            f"{source.name} has none ({'/'.join(source.codec.normal_names)}): use orient "
            "'up', 'viewpoint' or 'mst'")


def require_file_normals(path: str | os.PathLike) -> None:
    """:func:`require_normals` of the file at ``path`` (its header only is read)."""
    with open_reader(path) as reader:
        require_normals(reader)


def source_normals(source: Source, rec: Any) -> np.ndarray:
    """(m, 3) float64: a :func:`has_normals` source's own normals of a block of records."""
    cols = source.columns(rec)
    return np.column_stack([np.asarray(cols[n], dtype=np.float64)
                            for n in source.codec.normal_names])


def open_reader(path: str | os.PathLike) -> CloudReader:
    """Open a point-cloud file for sequential reading (format from the extension).

    Raises
    ------
    UnsupportedFormat
        unknown extension or format variant.
    CorruptInput
        empty, truncated or malformed file.
    """
    path = Path(path)
    codec = check_source(path)
    try:
        return codec.open(path)
    except OSError as exc:
        raise InvalidInput(f"cannot read {path}: {exc.strerror or exc}") from None


def read_cloud(path: str | os.PathLike) -> Cloud:
    """Read a whole point cloud: positions plus every other attribute.

    Examples
    --------
    >>> cloud = read_cloud("points.laz")  # doctest: +SKIP
    >>> cloud.points.shape  # doctest: +SKIP
    (110000, 3)
    """
    with open_reader(path) as reader:
        rec = reader.read(reader.count)
        rest = io.BytesIO()
        reader.copy_rest(rest)
        return Cloud(points=reader.xyz(rec), format=reader.format, path=reader.path,
                     header=reader.header, records=rec, codec=reader.codec,
                     trailer=rest.getvalue())


# -- writing ------------------------------------------------------------------------------

def to_integers(values, dtype, lo: float | None = None,
                hi: float | None = None
                ) -> tuple[np.ndarray, int, int, dict[str, tuple[int, int]]]:
    """``values`` stored in the integer ``dtype``: rounded to the nearest integer and
    clipped to ``lo..hi`` (the dtype's range by default), never truncated or wrapped; NaN
    is stored as 0 (or the bound of ``lo..hi`` nearest it), +inf as ``hi`` and -inf as
    ``lo``. Returns the array, how many finite values were clipped, how many were not
    integers, and the values that were no numbers at all, ``{"NaN": (count, stored)}``
    and the like for "+inf" and "-inf" (for the caller's warning: an integer field has
    no NaN, and what takes its place must be said, not left a silent 0)."""
    dtype = np.dtype(dtype)
    info = np.iinfo(dtype)
    lo = info.min if lo is None else lo
    hi = info.max if hi is None else hi
    v = np.asarray(values)
    if v.dtype.kind == "b":
        v = v.astype(np.uint8)
    rounded, masks = 0, {}
    if v.dtype.kind == "f":
        bad = ~np.isfinite(v)
        if bad.any():
            masks = {"NaN": np.isnan(v), "+inf": np.isposinf(v), "-inf": np.isneginf(v)}
            v = np.where(masks["NaN"], min(max(0, lo), hi), v)  # infinities: clipped below
        r = np.rint(v)
        rounded = int(np.count_nonzero(r != v))
        v = r
        # the float nearest a 64-bit bound may lie past it (2**63): clip to one inside
        if float(hi) > hi:
            hi = np.nextafter(float(hi), -np.inf)
        if float(lo) < lo:
            lo = np.nextafter(float(lo), np.inf)
        if bad.any():
            v = np.where(bad, np.clip(v, lo, hi), v)
    out_of_range = (v < lo) | (v > hi)
    clipped = int(np.count_nonzero(out_of_range))
    if clipped:
        v = np.clip(v, lo, hi)
    out = v.astype(dtype)
    nonfinite = {what: (int(np.count_nonzero(m)), int(out[m][0]))
                 for what, m in masks.items() if m.any()}
    return out, clipped, rounded, nonfinite


def _column(values, m: int | None, what: str, width: int | None) -> np.ndarray:
    """``values`` as float64 of shape (m,) or (m, width) (``m`` None: any count)."""
    try:
        a = np.asarray(values, dtype=np.float64)
    except (TypeError, ValueError):
        raise InvalidInput(f"{what} must be an array of numbers, got "
                           f"{type(values).__name__}") from None
    m = (len(a) if a.ndim else 0) if m is None else m
    shape = (m,) if width is None else (m, width)
    if a.shape != shape:
        raise InvalidInput(f"{what} must have shape {shape}, got {a.shape}")
    return a


class CloudWriter:
    """Writes a new file point chunk by point chunk, copying every other attribute of a
    source (re-read in step), renamed into place on :meth:`close`.

    Use as a context manager: an exception inside the block removes the temporary file
    and leaves no output.
    """

    def __init__(self, dst: str | os.PathLike, source: Source, *, normals: bool = False,
                 outlier_score: bool = False, bounds=None, own_source: bool = False,
                 orient_input: bool = False):
        self.dst = Path(dst)
        self.source, self._own = source, own_source
        self.written = 0
        #: how far the written positions lie from the source's: sum and largest distance
        self.moved_sum, self.moved_max = 0.0, 0.0
        self._done = False
        self._orient_input = orient_input and normals
        try:
            if self._orient_input:
                require_normals(source)
            codec = codec_for(self.dst)
            if bounds is not None:
                lo, hi = (np.asarray(b, dtype=np.float64).reshape(3) for b in bounds)
                if not (np.isfinite(lo).all() and np.isfinite(hi).all()):
                    raise InvalidInput(f"bounds must be finite, got {bounds}")
                bounds = (lo, hi)
            self.opts = WriteOptions(self.dst, normals=normals,
                                     outlier_score=outlier_score, bounds=bounds)
            codec.check(self.opts)
            self._file = AtomicFile(self.dst)
        except BaseException:
            self._close_source()
            raise
        try:
            self._impl = codec.writer(self._file.path, source, self.opts)
        except BaseException:
            self._file.discard()
            self._close_source()
            raise

    def _close_source(self) -> None:
        if self._own:
            self.source.close()

    @contextmanager
    def _aborting(self) -> Iterator[None]:
        """Any failure inside removes the temporary file; OS errors become one line."""
        try:
            yield
        except OSError as exc:
            self.abort()
            raise MRPCAError(f"cannot write {self.dst}: {exc.strerror or exc}") from None
        except BaseException:
            self.abort()
            raise

    def write(self, xyz, normals=None, outlier_score=None) -> None:
        """Write the next chunk of positions (and normals / outlier scores if opened so)."""
        if self._done:
            raise MRPCAError(f"{self.dst}: writer already closed")
        with self._aborting():
            xyz = _column(xyz, None, "positions", 3)
            m = len(xyz)
            if not np.isfinite(xyz).all():
                raise InvalidInput(f"{self.dst}: positions contain NaN or infinite values")
            for flag, value, what in ((self.opts.normals, normals, "normals"),
                                      (self.opts.outlier_score, outlier_score,
                                       "outlier_score")):
                if flag and value is None:
                    raise InvalidInput(f"{what} were requested when opening the writer "
                                       "but not given")
            normals = None if not self.opts.normals else _column(normals, m, "normals", 3)
            if normals is not None and not np.isfinite(normals).all():
                raise InvalidInput(f"{self.dst}: normals contain NaN or infinite values")
            outlier_score = None if not self.opts.outlier_score else \
                _column(outlier_score, m, "outlier_score", None)
            if outlier_score is not None and not ((outlier_score >= 0)
                                                  & (outlier_score <= 1)).all():
                raise InvalidInput(f"{self.dst}: outlier scores must lie in 0..1 (NaN "
                                   "neither)")
            if self.written + m > self.source.count:
                raise InvalidInput(f"{self.dst}: more points written ({self.written + m}) "
                                   f"than the source has ({self.source.count})")
            if not m:
                return  # nothing to write (a LAS chunk of none could not be reshaped)
            rec = self.source.read(m)
            moved = np.sqrt(((xyz - self.source.xyz(rec)) ** 2).sum(axis=1))
            self.moved_sum += float(moved.sum())
            self.moved_max = max(self.moved_max, float(moved.max()))
            if self._orient_input:
                from ..orient import orient_normals

                normals = orient_normals(xyz, normals, "input",
                                         reference=source_normals(self.source, rec))
            self._impl.write(rec, xyz, normals, outlier_score)
            self.written += m

    def close(self) -> None:
        """Finish the file and rename it into place."""
        if self._done:
            return
        with self._aborting():
            if self.written != self.source.count:
                raise InvalidInput(f"{self.dst}: only {self.written} of the source's "
                                   f"{self.source.count} points were written")
            self._impl.finish(self.source)
            self._file.commit()
        self._done = True
        self._close_source()

    def abort(self) -> None:
        """Give up: close and remove the temporary file; no output is left."""
        if self._done:
            return
        self._done = True
        try:
            self._impl.abort()
        finally:
            self._file.discard()
            self._close_source()

    def __enter__(self) -> CloudWriter:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.close()
        else:
            self.abort()


def check_output(dst: str | os.PathLike, *, normals: bool = False,
                 outlier_score: bool = False,
                 source: str | os.PathLike | None = None) -> None:
    """Raise now what writing ``dst`` with these outputs would raise (an unsupported
    extension, a format that cannot hold the outlier score, a folder that is not
    there, a folder where no file can be made: tried by making and removing a temporary
    file in it), before any work is done; with ``source``, also a ``dst`` that is that
    file (under another name or through a link), which writing would destroy, and a
    source the format cannot be written from (:meth:`Codec.check_from`)."""
    dst = Path(dst)
    if source is not None and dst.exists() and dst.resolve() == Path(source).resolve():
        raise InvalidParameters(f"the output {dst} is the input: choose another path")
    codec = codec_for(dst)
    codec.check(WriteOptions(dst, normals=normals, outlier_score=outlier_score))
    if source is not None and Path(source).is_file():
        codec.check_from(Path(source))
    if dst.is_dir():
        raise MRPCAError(f"cannot write {dst}: it is a folder")
    folder = dst.parent
    if not folder.is_dir():
        why = "not a folder" if folder.exists() else "no such folder"
        raise MRPCAError(f"cannot write {dst}: {folder}: {why}")
    # os.access would not do: root passes it everywhere, read-only file systems included
    try:
        AtomicFile.probe(dst)
    except OSError as exc:
        raise MRPCAError(f"cannot write {dst}: {folder} is not writable "
                         f"({exc.strerror or exc})") from None


def make_folder(path: str | os.PathLike, what: str) -> Path:
    """Create the folder ``path`` (and its parents) if it is not there; a file in its
    place, or a place where no folder can be made, is an InvalidParameters naming
    ``what`` (the option that gave the path), not an OSError."""
    folder = Path(path)
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except FileExistsError:
        raise InvalidParameters(f"{what} {folder}: not a folder") from None
    except OSError as exc:
        raise InvalidParameters(f"{what} {folder}: cannot make the folder "
                                f"({exc.strerror or exc})") from None
    return folder


def open_writer(dst: str | os.PathLike, src: str | os.PathLike | Cloud, *,
                normals: bool = False, outlier_score: bool = False,
                bounds=None, orient_input: bool = False) -> CloudWriter:
    """Open a streaming writer of ``dst`` whose other attributes come from ``src``.

    Parameters
    ----------
    dst : path
        output file; the format comes from its extension.
    src : path or Cloud
        the source file (re-read chunk by chunk, in step with :meth:`CloudWriter.write`)
        or an in-memory cloud.
    normals, outlier_score : bool
        add (or overwrite) the normal and outlier-score attributes.
    bounds : ((3,), (3,)) array_like, optional
        lower and upper corners of all the new positions: lets the LAS writer move the
        offset before the first chunk if the new coordinates would not fit in 32 bits.
    orient_input : bool
        negate each written normal that points away from the source's own normal of
        the point (:func:`mrpca.core.orient_normals`, 'input'); the source must have
        normals (:func:`has_normals`), else InvalidParameters.
    """
    if isinstance(src, Cloud):
        return CloudWriter(dst, _MemorySource(src), normals=normals,
                           outlier_score=outlier_score, bounds=bounds,
                           orient_input=orient_input)
    return CloudWriter(dst, open_reader(src), normals=normals, outlier_score=outlier_score,
                       bounds=bounds, own_source=True, orient_input=orient_input)


def write_cloud(path: str | os.PathLike, cloud: Cloud, positions, normals=None,
                outlier_score=None) -> None:
    """Write ``positions`` with every other attribute of ``cloud`` (atomic).

    Parameters
    ----------
    path : path
        output file; the format comes from its extension.
    cloud : Cloud
        as returned by :func:`read_cloud`.
    positions : (N, 3) float64
    normals : (N, 3) float64, optional
        written as extra attributes (normal_x/y/z in LAS, nx/ny/nz elsewhere).
    outlier_score : (N,) float64, optional
        written as the ``mrpca_outlier`` attribute.
    """
    pos = np.asarray(positions, dtype=np.float64)
    if pos.ndim != 2 or pos.shape != (len(cloud), 3):
        raise InvalidInput(f"positions must have shape ({len(cloud)}, 3), got {pos.shape}")
    finite = len(pos) and np.isfinite(pos).all()
    bounds = (pos.min(axis=0), pos.max(axis=0)) if finite else None
    with open_writer(path, cloud, normals=normals is not None,
                     outlier_score=outlier_score is not None, bounds=bounds) as w:
        w.write(pos, normals, outlier_score)
