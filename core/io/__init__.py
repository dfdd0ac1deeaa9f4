"""Point-cloud files: PLY, XYZ/TXT/CSV, OFF and LAS/LAZ (format from the extension).

Public names::

    read_cloud, write_cloud          a whole cloud in memory
    open_reader, open_writer         the streaming API (chunks in file order)
    read_truth                       a ground-truth mesh or cloud for evaluation
    Cloud, CloudReader, CloudWriter  what they return
    FormatWarning                    something was changed or dropped to write a file
    has_normals                      whether a source carries normals of its own
"""

from . import las as _las  # noqa: F401  (each module registers its codec)
from . import off as _off  # noqa: F401
from . import ply as _ply  # noqa: F401
from . import xyz as _xyz  # noqa: F401
from .base import (
    OUTLIER_NAME,
    Cloud,
    CloudReader,
    CloudWriter,
    FormatWarning,
    check_output,
    check_source,
    codec_for,
    has_normals,
    make_folder,
    open_reader,
    open_writer,
    read_cloud,
    require_file_normals,
    require_normals,
    write_cloud,
)
from .mesh import read_truth

__all__ = [
    "OUTLIER_NAME",
    "Cloud",
    "CloudReader",
    "CloudWriter",
    "FormatWarning",
    "check_output",
    "check_source",
    "make_folder",
    "codec_for",
    "has_normals",
    "open_reader",
    "open_writer",
    "read_cloud",
    "read_truth",
    "require_file_normals",
    "require_normals",
    "write_cloud",
]
