"""Denoising some classes of a cloud: the points whose classification (LAS's, or any
format's ``classification`` column) is one of the given classes, read as a cloud of
their own.

An aerial LiDAR tile holds ground, buildings, vegetation, wires and noise; MRPCA takes
every point for a sample of a surface, so trees become sheets and the ground near them
is pulled up. With ``classes`` only the chosen ones are denoised: the run sees them
alone (their count, bounds, noise and neighbours), and the writer puts the others back
where they were. :class:`SelectedReader` is the reader of the chosen points (indices
among them, in file order) and :func:`selection_chunks` walks the whole file, chunk by
chunk, with the mask of the chosen points, for the writer.
"""

from __future__ import annotations

import operator
import os
from collections.abc import Iterable, Iterator
from pathlib import Path

import numpy as np

from ..errors import InvalidInput, InvalidParameters
from .base import CloudReader, NonFinite, check_source, open_reader

__all__ = ["CLASS_COLUMN", "SelectedReader", "check_classes", "open_points",
           "require_classification", "selection_chunks"]

#: the column the classes are read from, in every format
CLASS_COLUMN = "classification"
#: points read at a time by the selection's own passes
_CHUNK = 1 << 20


def check_classes(classes) -> tuple[int, ...] | None:
    """``classes`` as sorted distinct integers 0-255 (None where none are given);
    InvalidParameters naming a bad one."""
    if classes is None:
        return None
    if isinstance(classes, (str, bytes)) or not isinstance(classes, Iterable):
        raise InvalidParameters(f"classes must be a list of classification codes "
                                f"0-255, got {classes!r}")
    out = set()
    for c in classes:
        try:
            if isinstance(c, (bool, np.bool_)):
                raise TypeError
            v = operator.index(c)
        except TypeError:
            raise InvalidParameters(f"classes: a classification code is a whole number "
                                    f"0-255, got {c!r}") from None
        if not 0 <= v <= 255:
            raise InvalidParameters(f"classes: a classification code is 0-255, got {v}")
        out.add(v)
    if not out:
        raise InvalidParameters("classes is empty: give at least one classification code, "
                                "or none to denoise every point")
    return tuple(sorted(out))


def _no_field(name: str) -> InvalidParameters:
    return InvalidParameters(f"classes: {name} has no {CLASS_COLUMN!r} field to choose "
                             f"points by (LAS/LAZ has one; a PLY property or a text "
                             f"column of that name, in any case, is one too)")


def require_classification(path: str | os.PathLike, shown: str | None = None) -> None:
    """InvalidParameters (naming the file as ``shown``) unless its points have a
    classification to choose them by; from the header alone."""
    with open_reader(path) as r:
        if CLASS_COLUMN not in (k.lower() for k in r.schema()):
            raise _no_field(shown or r.name)


def _codes(reader: CloudReader, rec) -> np.ndarray:
    """The classification codes of a block of records (InvalidParameters where the
    format has none)."""
    cols = reader.columns(rec)
    col = next((v for k, v in cols.items() if k.lower() == CLASS_COLUMN), None)
    if col is None:
        raise _no_field(reader.name)
    col = np.asarray(col)
    with np.errstate(invalid="ignore"):
        codes = col.astype(np.int64)
    if not ((codes == col) & (codes >= 0) & (codes <= 255)).all():
        raise InvalidInput(f"{reader.name}: its {CLASS_COLUMN!r} values are not all "
                           f"whole numbers 0-255, which classes chooses by")
    return codes


def _said(classes: tuple[int, ...]) -> str:
    return ", ".join(map(str, classes))


def _keep(classes: tuple[int, ...]) -> np.ndarray:
    """A lookup of the codes 0-255: True for ``classes``."""
    keep = np.zeros(256, dtype=bool)
    keep[list(classes)] = True
    return keep


#: what the scan of a file found, by (path, size, mtime, classes): a run opens the file
#: for its classes three times (check, two passes) and the merge once more
_SCANS: dict[tuple, tuple] = {}


def _scan(path: Path, classes: tuple[int, ...]) -> tuple:
    """(count of points, format, points per code, (lo, hi) of the points not of
    ``classes``) of the file, read once per version of it."""
    check_source(path)  # a missing file or an unknown format, as open_reader says it
    st = path.stat()
    # ctime too: a file rewritten in place keeps its size, and its mtime where that is put
    # back (touch -r, cp -p), but not its ctime (found by review)
    key = (str(path.absolute()), st.st_ino, st.st_size, st.st_mtime_ns, st.st_ctime_ns,
           classes)
    found = _SCANS.get(key)
    if found is None:
        keep = _keep(classes)
        held = np.zeros(256, dtype=np.int64)
        lo, hi = np.full(3, np.inf), np.full(3, -np.inf)
        bad = NonFinite()
        with open_reader(path) as r:
            while r.position < r.count:
                start = r.position
                rec = r.read(_CHUNK)
                codes = _codes(r, rec)
                held += np.bincount(codes, minlength=256)[:256]
                xyz = r.xyz(rec)
                # every point's, as the run without classes refuses them (found by review:
                # one left out failed the merge's bounds, after all the work)
                if bad.any_in(start, xyz):
                    continue
                rest = ~keep[codes]
                if rest.any():
                    lo = np.minimum(lo, xyz[rest].min(axis=0))
                    hi = np.maximum(hi, xyz[rest].max(axis=0))
            bad.check(r.name)
            found = (r.count, r.format, held, (lo, hi))
        if len(_SCANS) >= 16:
            _SCANS.clear()
        _SCANS[key] = found
    return found


class SelectedReader:
    """The points of a file whose classification is one of ``classes``, read as a cloud
    of their own: ``count`` of them, ``iter_chunks`` yields ``(index among them, xyz)``
    in file order. Opening it reads the file once (the count, the classes it holds and
    the bounds of the points left out; kept for the next opening of the same version of
    the file)."""

    def __init__(self, path: str | os.PathLike, classes: tuple[int, ...]):
        self.path, self.classes = Path(path), classes
        self._keep = keep = _keep(classes)
        self.total, self.format, held, (lo, hi) = _scan(self.path, classes)
        self.count = int(held[keep].sum())
        #: the classes the file holds, each with its count
        self.held = {int(c): int(held[c]) for c in np.flatnonzero(held)}
        #: (lo, hi) of the points left out, None where there are none
        self.rest_bounds = (lo, hi) if self.count < self.total else None
        if not self.count:
            found = ", ".join(f"{c}: {m}" for c, m in self.held.items())
            raise InvalidInput(f"{self.name}: no point has classification {_said(classes)} "
                               f"(its classes, with their points: {found})")
        self._reader: CloudReader | None = open_reader(self.path)
        self.position = 0

    @property
    def name(self) -> str:
        return self.path.name

    def iter_chunks(self, n: int) -> Iterator[tuple[int, np.ndarray]]:
        """Yield ``(start_index, xyz (m, 3) float64)`` of the chosen points in file order,
        ``m <= n`` (indices among the chosen)."""
        r = self._reader
        while r.position < r.count:
            rec = r.read(n)
            xyz = r.xyz(rec)[self._keep[_codes(r, rec)]]
            if len(xyz):
                start = self.position
                self.position += len(xyz)
                yield start, xyz

    def close(self) -> None:
        if self._reader is not None:
            self._reader.close()
            self._reader = None

    def __enter__(self) -> SelectedReader:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def open_points(path: str | os.PathLike, classes: tuple[int, ...] | None
                ) -> CloudReader | SelectedReader:
    """The reader of the points a run denoises: every point of ``path``, or those of
    ``classes`` (:class:`SelectedReader`)."""
    return open_reader(path) if classes is None else SelectedReader(path, classes)


def selection_chunks(path: str | os.PathLike, classes: tuple[int, ...], n: int
                     ) -> Iterator[tuple[np.ndarray, np.ndarray]]:
    """Walk the whole file ``n`` points at a time: yield ``(xyz, chosen)`` of each
    chunk, ``chosen`` the mask of its points of ``classes``."""
    keep = _keep(classes)
    with open_reader(path) as r:
        while r.position < r.count:
            rec = r.read(n)
            yield r.xyz(rec), keep[_codes(r, rec)]
