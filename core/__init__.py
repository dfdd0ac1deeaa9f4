"""mrpca.core: Moving Robust PCA point-cloud denoising on in-memory arrays.

Public names::

    denoise, denoise_steps, iterate, Params, DenoiseResult,
    CloudFrame                                               the algorithm
    orient_normals                                           normal orientation
    io                                                       point-cloud files
    MRPCAError, InvalidParameters, InvalidInput,
    UnsupportedFormat, CorruptInput                          the exception tree
    synthetic, metrics                                       test clouds and accuracy figures
"""

from . import io, metrics, synthetic
from .errors import (
    CorruptInput,
    InvalidInput,
    InvalidParameters,
    MRPCAError,
    MRPCAWarning,
    UnsupportedFormat,
)
from .mrpca import CloudFrame, DenoiseResult, IterationStats, denoise, denoise_steps, iterate
from .orient import orient_normals
from .params import PARAMETERS, Params

__all__ = [
    "CloudFrame",
    "CorruptInput",
    "DenoiseResult",
    "InvalidInput",
    "InvalidParameters",
    "IterationStats",
    "MRPCAError",
    "MRPCAWarning",
    "PARAMETERS",
    "Params",
    "UnsupportedFormat",
    "denoise",
    "denoise_steps",
    "io",
    "iterate",
    "metrics",
    "orient_normals",
    "synthetic",
]
