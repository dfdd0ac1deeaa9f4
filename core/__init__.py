"""mrpca.core: Moving Robust PCA point-cloud denoising on in-memory arrays.

Public names::

    denoise, iterate, Params, DenoiseResult, CloudFrame      the algorithm
    MRPCAError, InvalidParameters, InvalidInput,
    UnsupportedFormat, CorruptInput                          the exception tree
    synthetic, metrics                                       test clouds and accuracy figures
"""

from . import metrics, synthetic
from .errors import CorruptInput, InvalidInput, InvalidParameters, MRPCAError, UnsupportedFormat
from .mrpca import CloudFrame, DenoiseResult, IterationStats, denoise, iterate
from .params import PARAMETERS, Params

__all__ = [
    "CloudFrame",
    "CorruptInput",
    "DenoiseResult",
    "InvalidInput",
    "InvalidParameters",
    "IterationStats",
    "MRPCAError",
    "PARAMETERS",
    "Params",
    "UnsupportedFormat",
    "denoise",
    "iterate",
    "metrics",
    "synthetic",
]
