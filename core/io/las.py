"""LAS and LAZ through laspy (lazrs backend).

Only X/Y/Z change: every other dimension (standard and extra bytes) is copied byte for
byte, in the file's point order, with its VLRs, EVLRs and CRS; the new coordinates are
re-quantised to the file's scale. When they would not fit the 32-bit integers with the
file's offset, the offset is moved (on the file's own quantisation grid) and a
:class:`~mrpca.core.io.FormatWarning` says so; header bounds are recomputed.

A file made from another format is LAS 1.2 (point format 0-3, by whether it has colours
and GPS time), or LAS 1.4 (6-8) when it has a dimension only LAS 1.4 has or values a LAS
1.2 field cannot hold (classes above 31 ...: the source is read once more to know);
attributes named like a standard dimension, in any case, are stored in it (``r``, ``g``,
``b`` as the colours); 8-bit colours (PLY uchar, OFF's integers, text colours whose every
value is a whole number 0..255) are scaled to LAS's 16 bits. What is still clipped or
rounded to fit an integer field, NaN and infinities stored in one (as 0 or a bound: the
field has no NaN), and what is dropped, is said by a warning.

Header bounds are not trusted to hold the points (a tool may leave them stale; an
output's are its points'): only LAZ points decoded far outside them, further than stale
bounds explain, are refused, as damaged compressed data (:func:`_far_outside`).

COPC input is written as plain LAS/LAZ: its hierarchy EVLR indexes compressed chunks by
octree node, which new positions invalidate, so the COPC info VLR and hierarchy EVLR
are dropped (with a warning).
"""

from __future__ import annotations

import copy
import math
import struct
import warnings
from pathlib import Path

import laspy
import numpy as np
from laspy.point.format import ExtraBytesParams
from laspy.point.record import ScaleAwarePointRecord
from laspy.vlrs.known import ExtraBytesVlr, LasZipVlr
from laspy.vlrs.vlrlist import VLRList

from ..errors import CorruptInput, InvalidInput, MRPCAError
from .base import (
    COLOURS,
    CloudReader,
    Codec,
    FormatWarning,
    FormatWriter,
    WriteOptions,
    register,
    renamed_columns,
    source_chunks,
    to_integers,
)
from .tables import plural

__all__ = ["LasCodec"]

_I32 = (np.iinfo(np.int32).min, np.iinfo(np.int32).max)
_XYZ = ("X", "Y", "Z")
_EXTRA_TYPES = {np.dtype(t) for t in ("u1", "i1", "u2", "i2", "u4", "i4", "u8", "i8", "f4",
                                      "f8")}
#: every standard dimension name of the point formats written from other formats
_STANDARD = {n for pf in (3, 8) for n in laspy.PointFormat(pf).dimension_names} - set(_XYZ)
#: standard dimensions that only the LAS 1.4 point formats (6+) have
_ONLY_14 = set(laspy.PointFormat(8).dimension_names) - set(laspy.PointFormat(3).dimension_names)


def _is_copc(vlr) -> bool:
    return getattr(vlr, "user_id", "") == "copc"


class _LasReader(CloudReader):
    def __init__(self, codec, path, fh, las: laspy.LasReader, fmt: str):
        super().__init__(codec, path, las.header, las.header.point_count, fmt)
        self._fh, self._las = fh, las

    def _read(self, m: int):
        try:
            rec = self._las.read_points(m)
        except MRPCAError:
            raise
        except Exception as exc:
            raise CorruptInput(f"{self.name}: corrupt or truncated point data after point "
                               f"{self.position} (the header says {plural(self.count, 'point')}): "
                               f"{exc}") from None
        if len(rec) < m:
            raise CorruptInput(f"{self.name}: truncated: the header says "
                               f"{plural(self.count, 'point')} but the file ends after "
                               f"{self.position + len(rec)}")
        if self.format == "laz" and (far := _far_outside(self.header, rec)) is not None:
            raise CorruptInput(f"{self.name}: corrupt compressed point data after point "
                               f"{self.position}: {far} (LAZ has no checksums; a decoder "
                               f"fed damaged bytes returns such values)")
        return rec

    def close(self) -> None:
        self._fh.close()


#: how far outside the header's bounds (in quanta of the scale) a LAZ point may lie: a
#: sixteenth of what the 32-bit integers span. lazrs decodes some damaged stretches
#: without an error, to integers anywhere in that span (2e9 quanta off), which only the
#: bounds can tell; a header a tool left stale is off by the data's own size, far less
#: (1342 km at a scale of 1 cm): a margin of the header's own extent refused those.
_GARBAGE_QUANTA = 2.0 ** 28


def _far_outside(header: laspy.LasHeader, rec) -> str | None:
    """What of ``rec`` lies further outside the header's bounds than stale bounds explain
    (:data:`_GARBAGE_QUANTA`, or the bounds' own largest side where that is more), if
    anything. None where the header has no usable bounds (all zero, or max < min)."""
    lo, hi = np.asarray(header.mins, float), np.asarray(header.maxs, float)
    if not len(rec) or (hi < lo).any() or not (lo.any() or hi.any()):
        return None
    scales, offsets = np.asarray(rec.scales), np.asarray(rec.offsets)
    margin = np.maximum((hi - lo).max(), _GARBAGE_QUANTA * scales)
    for d, dim in enumerate(_XYZ):
        raw = rec.array[dim]
        v0, v1 = (float(raw.min()) * scales[d] + offsets[d],
                  float(raw.max()) * scales[d] + offsets[d])
        for v in (v0, v1):
            if not lo[d] - margin[d] <= v <= hi[d] + margin[d]:
                return (f"{dim.lower()} = {v:.6g} decoded, far outside the header's "
                        f"{lo[d]:.6g} .. {hi[d]:.6g}")
    return None


#: where the public header holds the file creation day of year and year (two u16)
_CREATION_DATE = 90
#: bytes of a VLR's header and of an EVLR's
_VLR_HEADER, _EVLR_HEADER = 54, 60


def _check_records(name: str, fh, size: int) -> None:
    """Before laspy reads the header: the counts of (E)VLRs and where the point data
    starts must fit in the file (laspy would otherwise read a count of billions one
    record at a time, its memory growing for minutes, on a damaged header)."""
    head = fh.read(247)
    fh.seek(0)
    if len(head) < 104 or head[:4] != b"LASF":
        return  # laspy's own error names what is wrong
    header_size, start, n_vlrs = struct.unpack_from("<HII", head, 94)
    bad = f"{name}: not a valid LAS/LAZ file"
    if start > size:
        raise CorruptInput(f"{bad}: the header puts the point data at byte {start}, past "
                           f"the end of the file ({size} bytes)")
    if n_vlrs * _VLR_HEADER > max(0, start - header_size):
        raise CorruptInput(f"{bad}: the header counts {n_vlrs} VLRs, more than the "
                           f"{max(0, start - header_size)} bytes before the point data hold")
    if head[24:26] >= bytes((1, 4)) and header_size >= 247 and len(head) >= 247:
        evlr_start, n_evlrs = struct.unpack_from("<QI", head, 235)
        if n_evlrs and evlr_start + n_evlrs * _EVLR_HEADER > size:
            raise CorruptInput(f"{bad}: the header counts {n_evlrs} EVLRs from byte "
                               f"{evlr_start}, more than the file's {size} bytes hold")


def _check_size(name: str, fh, header: laspy.LasHeader, size: int) -> None:
    n, start = header.point_count, header.offset_to_point_data
    if not header.are_points_compressed:
        rec = header.point_format.size
        if start + n * rec > size:
            have = max(0, (size - start) // rec)
            raise CorruptInput(f"{name}: truncated: the header says {plural(n, 'point')} but "
                               f"the file ends after {have}")
        return
    if n == 0:
        return
    # LAZ: the first 8 bytes of the point data give the chunk table's position
    fh.seek(start)
    raw = fh.read(8)
    table = int.from_bytes(raw, "little", signed=True) if len(raw) == 8 else size + 1
    if table > size or table == 0:
        raise CorruptInput(f"{name}: truncated: the header says {plural(n, 'point')} but "
                           f"the file ends at byte {size}, before its compressed data is complete "
                           f"(chunk table expected at byte {table})")


class LasCodec(Codec):
    name = "las"
    extensions = (".las", ".laz")
    normal_names = ("normal_x", "normal_y", "normal_z")

    def open(self, path: Path) -> CloudReader:
        size = path.stat().st_size
        if size == 0:
            raise CorruptInput(f"{path.name}: the file is empty")
        fh = open(path, "rb")
        try:
            _check_records(path.name, fh, size)
            try:
                las = laspy.LasReader(fh, closefd=False)
            except Exception as exc:
                raise CorruptInput(f"{path.name}: not a valid LAS/LAZ file: {exc}") from None
            _check_size(path.name, fh, las.header, size)
            fh.seek(las.header.offset_to_point_data)
        except BaseException:
            fh.close()
            raise
        fmt = "laz" if las.header.are_points_compressed else "las"
        return _LasReader(self, path, fh, las, fmt)

    def xyz(self, header, rec) -> np.ndarray:
        raw = np.stack([rec.array[d] for d in _XYZ], axis=1)
        return raw * np.asarray(rec.scales) + np.asarray(rec.offsets)

    def columns(self, header, rec) -> dict[str, np.ndarray]:
        out = {}
        for dim in rec.point_format.dimensions:
            if dim.name in _XYZ:
                continue
            v = np.asarray(rec[dim.name])
            if v.ndim == 2:
                out.update((f"{dim.name}_{i}", v[:, i]) for i in range(v.shape[1]))
            else:
                out[dim.name] = v
        return out

    def schema(self, header) -> dict[str, np.dtype]:
        empty = ScaleAwarePointRecord.zeros(1, header=header)
        return {k: v.dtype for k, v in self.columns(header, empty).items()}

    def take(self, rec, start, stop):
        return rec[start:stop]

    def dropped(self, header) -> str | None:
        # the extra-bytes VLR becomes columns and the laszip VLR is about compression
        records = [v for v in [*header.vlrs, *(header.evlrs or [])]
                   if not isinstance(v, (ExtraBytesVlr, LasZipVlr))]
        crs = [v for v in records if v.user_id == "LASF_Projection"]
        lost = ["the CRS"] if crs else []
        for kind, group in (("VLR", header.vlrs), ("EVLR", header.evlrs or [])):
            other = [v for v in group if v in records and v not in crs]
            if other:
                ids = sorted({str(v.user_id) for v in other})
                lost.append(f"{plural(len(other), kind)} ({', '.join(ids)})")
        return ", ".join(lost) or None

    def writer(self, path: Path, source, opts: WriteOptions) -> FormatWriter:
        return _LasWriter(self, path, source, opts)


def _survey(source, names: list[str], rename: dict[str, str]):
    """One pass over a source (a second reader of its file): the bounds of its positions,
    padded by 5% of the extent (the scale for a file made from another format without
    given bounds), the (min, max) of the finite values of the columns ``names`` (by
    their new names), and whether those values are all whole numbers."""
    lo, hi = np.full(3, np.inf), np.full(3, -np.inf)
    ranges = {n: (np.inf, -np.inf) for n in names}
    whole = dict.fromkeys(names, True)
    for xyz, rec in source_chunks(source):
        if len(xyz):
            lo, hi = np.minimum(lo, xyz.min(axis=0)), np.maximum(hi, xyz.max(axis=0))
        if not names or not len(xyz):
            continue
        cols = renamed_columns(source, rec, rename)
        for n in names:
            # NaN and infinities are stored as 0 or a bound of any field: no reason for
            # a LAS 1.4 point format
            v = np.asarray(cols[n], dtype=np.float64)
            v = v[np.isfinite(v)]
            if not len(v):
                continue
            a, b = ranges[n]
            ranges[n] = (min(a, float(v.min())), max(b, float(v.max())))
            whole[n] = whole[n] and bool((v == np.round(v)).all())
    pad = 0.05 * (hi - lo).max()
    return (lo - pad, hi + pad), ranges, whole


def _colour_values(source, names: list[str], schema: dict, rename: dict[str, str]
                   ) -> tuple[bool, dict[str, tuple[float, float]], dict[str, bool]]:
    """Whether the columns ``names`` (by their new names) hold colours: integers, or
    floating-point values that are all whole numbers 0..65535 (one pass over a source
    whose columns are floats, as a text file's are); and what that pass read of them
    (:func:`_survey`'s ranges and whole-number flags, empty without a pass), which the
    8-bit test then reuses."""
    floats = [n for n in names if schema[n].kind == "f"]
    if not floats:
        return all(schema[n].kind in "iub" for n in names), {}, {}
    _, ranges, whole = _survey(source, floats, rename)
    ok = all(whole[n] and ranges[n][0] >= 0 and ranges[n][1] <= 65535 for n in floats)
    return ok, ranges, whole


def _fit_offsets(header: laspy.LasHeader, bounds, name: str) -> None:
    """Move the offsets (on the scale's grid) when ``bounds`` would overflow 32 bits."""
    lo, hi = bounds
    scales, old = np.asarray(header.scales), np.asarray(header.offsets, dtype=np.float64)
    new = old.copy()
    for a in range(3):
        qlo = np.round((lo[a] - old[a]) / scales[a])
        qhi = np.round((hi[a] - old[a]) / scales[a])
        if _I32[0] <= qlo and qhi <= _I32[1]:
            continue
        if (hi[a] - lo[a]) / scales[a] > _I32[1] - _I32[0] - 2:
            raise InvalidInput(f"{name}: the new coordinates span {hi[a] - lo[a]:g} on "
                               f"{'xyz'[a]}, more than 32-bit integers at the file's scale "
                               f"{scales[a]:g} can store")
        new[a] = old[a] + scales[a] * np.round((0.5 * (lo[a] + hi[a]) - old[a]) / scales[a])
    if (new != old).any():
        warnings.warn(f"{name}: the new coordinates do not fit the file's 32-bit integers "
                      f"with offsets {tuple(old.tolist())}; offsets moved to "
                      f"{tuple(new.tolist())} (scale unchanged)", FormatWarning,
                      stacklevel=2)
        header.offsets = new


def _foreign_scale(bounds) -> tuple[np.ndarray, np.ndarray]:
    """Scale and offset for a file made from another format: >= 1e7 steps over the extent."""
    lo, hi = bounds
    extent = float((hi - lo).max()) or 1.0
    scale = 10.0 ** math.floor(math.log10(extent / 1e7))
    return np.full(3, scale), np.round(0.5 * (lo + hi) / scale) * scale


def _field_range(field) -> tuple[int, int]:
    """What a point record's integer field holds (a bit field less than its byte)."""
    info = np.iinfo(np.asarray(field).dtype)
    top = getattr(field, "max_value_allowed", None)
    return int(info.min), int(info.max if top is None else top)


def _limits(header: laspy.LasHeader, schema) -> dict[str, tuple[int, int]]:
    """The ranges of the integer standard fields of ``header``'s format in ``schema``."""
    rec = ScaleAwarePointRecord.zeros(1, header=header)
    names = set(header.point_format.dimension_names) & set(schema)
    return {n: _field_range(rec[n]) for n in names
            if np.asarray(rec[n]).dtype.kind in "ui"}


def _may_exceed(dtype, lo: int, hi: int) -> bool:
    """Whether values of ``dtype`` can fall outside ``lo..hi``."""
    dtype = np.dtype(dtype)
    if dtype.kind not in "ui":
        return dtype.kind != "b"
    info = np.iinfo(dtype)
    return info.min < lo or info.max > hi


class _LasWriter(FormatWriter):
    def __init__(self, codec: LasCodec, path: Path, source, opts: WriteOptions):
        self.codec, self.name, self.source = codec, opts.dst.name, source
        self.same = source.codec is codec
        self.evlrs: list = []
        self.fit: dict[str, dict] = {}
        if self.same:
            header = self._same_header(source, opts)
        else:
            header = self._foreign_header(source, opts)
        self._fh = open(path, "wb")
        try:
            self._w = laspy.LasWriter(self._fh, header, do_compress=opts.suffix == ".laz",
                                      closefd=False)
        except BaseException:
            self._fh.close()
            raise
        self.header = self._w.header
        self.pf = self.header.point_format
        self.scales = np.asarray(self.header.scales)
        self.offsets = np.asarray(self.header.offsets)
        self.stats = _ExtraStats(self.header)

    # -- headers -----------------------------------------------------------------------
    def _same_header(self, source, opts: WriteOptions) -> laspy.LasHeader:
        h = copy.deepcopy(source.header)
        evlrs = list(source.header.evlrs or [])
        if any(_is_copc(v) for v in h.vlrs) or any(_is_copc(v) for v in evlrs):
            kind = "LAZ" if opts.suffix == ".laz" else "LAS"
            warnings.warn(f"{source.name} is a COPC file: {self.name} is written as plain "
                          f"{kind} (new positions invalidate the COPC octree index); the "
                          "COPC info VLR and hierarchy EVLR are dropped", FormatWarning,
                          stacklevel=2)
            h.vlrs = [v for v in h.vlrs if not _is_copc(v)]
            evlrs = [v for v in evlrs if not _is_copc(v)]
        self.evlrs = evlrs
        new = self.codec.added(set(h.point_format.dimension_names), opts)
        if new:
            h.add_extra_dims([ExtraBytesParams(n, "f4") for n in new])
        self.src_size = source.header.point_format.size
        if opts.bounds is not None:
            _fit_offsets(h, opts.bounds, self.name)
        return h

    def _foreign_header(self, source, opts: WriteOptions) -> laspy.LasHeader:
        schema, rename = self.codec.foreign(source)
        # a foreign attribute named like a standard dimension (any case) is stored in it
        lower = {n.lower(): n for n in _STANDARD}
        case = {n: lower[n.lower()] for n in schema
                if n.lower() in lower and n not in _STANDARD and lower[n.lower()] not in schema}
        # colours as R G B (CloudCompare's '//X Y Z R G B'), all three and no red/green/blue,
        # where they hold colours: whole numbers 0..65535 (floats 0..1, say, stay extra
        # dimensions, which a 16-bit colour field would round to 0 and 1)
        short = {n.lower(): n for n in schema if n.lower() in ("r", "g", "b")}
        read_ranges: dict[str, tuple[float, float]] = {}  # colours read already, by
        read_whole: dict[str, bool] = {}                  # their LAS names
        if len(short) == 3 and not {n.lower() for n in schema} & set(COLOURS):
            ok, r_ranges, r_whole = _colour_values(source, [short[c[0]] for c in COLOURS],
                                                   schema, rename)
            if ok:
                case.update({short[c[0]]: c for c in COLOURS})
                read_ranges = {c: r_ranges[short[c[0]]] for c in COLOURS if short[c[0]] in r_ranges}
                read_whole = {c: r_whole[short[c[0]]] for c in COLOURS if short[c[0]] in r_whole}
        self.rename = {k: case.get(rename.get(k, k), rename.get(k, k))
                       for k in source.schema()}
        schema = {case.get(n, n): dt for n, dt in schema.items()}
        rgb = set(COLOURS) <= set(schema)
        gps = "gps_time" in schema
        pf = (3 if gps else 2) if rgb else (1 if gps else 0)
        h = laspy.LasHeader(version="1.2", point_format=pf)
        h14 = laspy.LasHeader(version="1.4", point_format=(7 if rgb else 6))
        limits, wider = _limits(h, schema), _limits(h14, schema)
        # values a LAS 1.2 field cannot hold but LAS 1.4's can (classes above 31, return
        # numbers above 7), or dimensions only LAS 1.4 has: a LAS 1.4 point format
        scan = [n for n, (lo, hi) in limits.items()
                if wider.get(n) != (lo, hi) and _may_exceed(schema[n], lo, hi)]
        # colours in floating point (text columns) that are all whole numbers 0..255 are
        # 8-bit ones, as PLY's uchar: scaled to LAS's 16 bits too (a value read)
        scale = source.codec.colour_scale(source.header) if rgb else None
        guess = [n for n in COLOURS if rgb and scale is None and schema[n].kind == "f"]
        unread = [n for n in guess if n not in read_ranges]
        bounds = opts.bounds
        ranges: dict[str, tuple[float, float]] = {}
        whole: dict[str, bool] = {}
        if scan or unread or bounds is None:
            found, ranges, whole = _survey(source, scan + unread, self.rename)
            bounds = found if bounds is None else bounds
        ranges, whole = {**read_ranges, **ranges}, {**read_whole, **whole}
        if guess and all(whole[n] and ranges[n][0] >= 0 and ranges[n][1] <= 255
                         for n in guess):
            scale = 257.0
            # said (found by review: a LAS of 0..255 in its 16-bit fields, written as
            # text and back, came back x257 without a word)
            warnings.warn(f"{opts.dst.name}: red, green and blue are whole numbers 0..255 "
                          f"in {source.name}: read as 8-bit colours and scaled x257 to "
                          f"LAS's 16 bits", FormatWarning, stacklevel=4)
        if _ONLY_14 & set(schema) or any(ranges[n][0] < limits[n][0] or
                                         ranges[n][1] > limits[n][1] for n in scan):
            pf = (8 if "nir" in schema else 7) if rgb else 6
            h = laspy.LasHeader(version="1.4", point_format=pf)
            h.global_encoding.wkt = True  # required with point formats 6-10 (no CRS here)
        standard = set(h.point_format.dimension_names) - set(_XYZ)
        self.standard = {n for n in schema if n in standard}
        extras, dropped = [], []
        for n, dt in schema.items():
            if n in self.standard:
                continue
            dt = np.dtype(np.uint8) if dt.kind == "b" else np.dtype(dt)
            if dt.newbyteorder("=") not in _EXTRA_TYPES or len(n.encode()) > 32:
                dropped.append(n)
                continue
            extras.append(ExtraBytesParams(n, dt.newbyteorder("=")))
        extras += [ExtraBytesParams(n, "f4") for n in self.codec.added(set(schema), opts)]
        lost = source.codec.dropped(source.header)
        if dropped or lost:
            what = ", ".join(dropped + ([lost] if lost else []))
            warnings.warn(f"{self.name}: not representable in LAS, dropped: {what}",
                          FormatWarning, stacklevel=3)
        if extras:
            h.add_extra_dims(extras)
        self.kept = self.standard | {e.name for e in extras}
        h.scales, h.offsets = _foreign_scale(bounds)
        self.colour_scale = {n: scale for n in COLOURS if scale and n in self.standard}
        return h

    # -- points ------------------------------------------------------------------------
    def _quantise(self, xyz: np.ndarray) -> np.ndarray:
        q = np.round((xyz - self.offsets) / self.scales)
        bad = (q < _I32[0]) | (q > _I32[1])
        if bad.any():
            i, a = np.argwhere(bad)[0]
            raise InvalidInput(
                f"{self.name}: coordinate {xyz[i, a]!r} on {'xyz'[a]} does not fit LAS "
                f"32-bit integers with scale {self.scales[a]:g} and offset "
                f"{self.offsets[a]:g}; give the writer the bounds of the new positions so "
                "that it can move the offset first")
        return q.astype(np.int32)

    def write(self, rec, xyz, normals, score) -> None:
        m = len(xyz)
        arr = np.zeros(m, dtype=self.pf.dtype())
        out = ScaleAwarePointRecord(arr, self.pf, self.scales, self.offsets)
        if self.same:
            src = np.ascontiguousarray(rec.array)
            # every source dimension, bit for bit: the new format only appends extra bytes
            arr.view(np.uint8).reshape(m, -1)[:, :self.src_size] = \
                src.view(np.uint8).reshape(m, -1)
        else:
            cols = renamed_columns(self.source, rec, self.rename)
            for n in sorted(self.kept & set(cols)):
                v = cols[n]
                if n in self.colour_scale:
                    v = np.rint(v * self.colour_scale[n])
                field = out[n]
                kind = np.asarray(field).dtype
                if kind.kind not in "ui":
                    field[:] = v
                    continue
                # bit fields hold less than their byte: clip to what they hold
                lo, hi = _field_range(field)
                field[:], clipped, rounded, nonfinite = to_integers(v, kind, lo, hi)
                self._count_fit(n, clipped, rounded, nonfinite, lo, hi)
        q = self._quantise(xyz)
        for a, d in enumerate(_XYZ):
            arr[d] = q[:, a]
        for n, v in self.codec.outputs(normals, score).items():
            out[n][:] = v
        self.stats.grow(arr)
        self._w.write_points(out)

    def _count_fit(self, n: str, clipped: int, rounded: int,
                   nonfinite: dict[str, tuple[int, int]], lo, hi) -> None:
        """Add one chunk's values of dimension ``n`` that its LAS field cannot hold as
        they are to the counts :meth:`_warn_fit` reports (at the end: a chunk's counts
        would not be the file's)."""
        fit = self.fit.setdefault(n, {"clipped": 0, "rounded": 0, "range": (lo, hi)})
        fit["clipped"] += clipped
        fit["rounded"] += rounded
        for what, (k, stored) in nonfinite.items():
            fit[what] = (fit.get(what, (0, stored))[0] + k, stored)

    def _warn_fit(self) -> None:
        """One warning per dimension whose values its LAS field could not hold as they
        were: how many were clipped, rounded, and NaN or infinite (an integer field has
        no value for "none": what was stored in their place is said, not left a silent
        0)."""
        for n, fit in sorted(self.fit.items()):
            lo, hi = fit["range"]
            what = []
            if fit["clipped"]:
                what.append(f"{plural(fit['clipped'], 'value')} outside {lo}..{hi} clipped")
            if fit["rounded"]:
                what.append(f"{plural(fit['rounded'], 'non-integer value')} rounded")
            lost = [f"{plural(fit[w][0], f'{w} value')} stored as {fit[w][1]}"
                    for w in ("NaN", "+inf", "-inf") if w in fit]
            if lost:  # an attribute of another name is a float extra dimension
                lost[-1] += " (under another name they would stay, in a float extra dimension)"
            what += lost
            if what:
                warnings.warn(f"{self.name}: {n} is an integer field of LAS point format "
                              f"{self.pf.id}: {', '.join(what)}", FormatWarning,
                              stacklevel=4)

    def finish(self, source) -> None:
        self._warn_fit()
        self.stats.store()
        if self.evlrs:
            self._w.write_evlrs(VLRList(self.evlrs))
        self._w.close()
        if self.same and source.header.creation_date is None:
            # the source's creation day and year are unset (0): laspy writes today's in
            # their place, and the copy's header is the source's but for X/Y/Z
            self._fh.seek(_CREATION_DATE)
            self._fh.write(bytes(4))
        self._fh.close()

    def abort(self) -> None:
        self._fh.close()


class _ExtraStats:
    """The min/max statistics of the extra-bytes VLR, tracked over every chunk.

    laspy 2.7 takes element 0 of each chunk instead of its minimum for scalar extra
    dimensions, which makes the header depend on the chunk size; we keep our own figures
    and store them before the header is written.
    """

    def __init__(self, header: laspy.LasHeader):
        vlrs = header.vlrs.get("ExtraBytesVlr")
        structs = vlrs[0].extra_bytes_structs if vlrs else []
        self.items = []
        for s in structs:
            if s.data_type == 0 or not hasattr(s, "_raw_min") or \
                    not (s.min_is_relevant() or s.max_is_relevant()):
                continue
            k = s.num_elements()
            self.items.append((s, s.format_name(), k,
                               np.full(k, np.inf), np.full(k, -np.inf)))

    def grow(self, arr: np.ndarray) -> None:
        for s, name, k, lo, hi in self.items:
            raw = arr[name].reshape(len(arr), k).astype(np.float64)
            if s.no_data is not None:
                raw = np.where(raw == np.asarray(s.no_data[:k], dtype=np.float64), np.nan,
                               raw)
            # the columns with a number only: nanmin warns of an all-NaN one, and
            # catch_warnings would change the process's filters (found by review: it
            # made concurrent jobs lose their own warnings)
            some = ~np.isnan(raw).all(axis=0) if len(raw) else np.zeros(k, dtype=bool)
            if some.any():
                lo[some] = np.fmin(lo[some], np.nanmin(raw[:, some], axis=0))
                hi[some] = np.fmax(hi[some], np.nanmax(raw[:, some], axis=0))

    def store(self) -> None:
        for s, _, _k, lo, hi in self.items:
            for relevant, raw, v in ((s.min_is_relevant(), s._raw_min, lo),
                                     (s.max_is_relevant(), s._raw_max, hi)):
                if relevant and np.isfinite(v).all():
                    dest = raw()
                    dest[:] = v.astype(dest.dtype)


register(LasCodec())
