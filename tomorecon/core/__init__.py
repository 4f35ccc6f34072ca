"""What every stage uses: argument checks, error types, numerical rank, the protocols."""

from tomorecon.core.checks import (
    RNGLike,
    as_generator,
    as_measurements,
    as_nonneg_sparse,
    check_float,
    check_int,
)
from tomorecon.core.display import CompactRepr
from tomorecon.core.errors import TomoreconError
from tomorecon.core.linalg import numerical_rank
from tomorecon.core.memory import (
    available_memory,
    check_count,
    check_memory,
    format_bytes,
    parse_memory,
)
from tomorecon.core.projector import StoredProjector
from tomorecon.core.protocols import FrameSource, FrameStore, Projector, ResultStore

__all__ = [
    "CompactRepr",
    "FrameSource",
    "FrameStore",
    "Projector",
    "RNGLike",
    "ResultStore",
    "StoredProjector",
    "TomoreconError",
    "as_generator",
    "as_measurements",
    "as_nonneg_sparse",
    "available_memory",
    "check_count",
    "check_float",
    "check_int",
    "check_memory",
    "format_bytes",
    "numerical_rank",
    "parse_memory",
]
