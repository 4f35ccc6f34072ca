"""Projectors and the reduction of Proposition 2.2.

A projector maps a volume ``x`` (one value per cell) to measurements
``b = A x`` (one value per ray) and back. The lattice geometries and the camera
weight matrices are projectors; :func:`reduce_system` shrinks ``A x = b`` to the
rays that measured something and the cells they alone see;
:func:`find_active_set` finds those rays and cells straight from camera images,
and :func:`reduced_projector` builds the reduced system's projector, stored or
matrix-free, without the full matrix.
"""

from tomorecon.projection.active import ActiveSet, find_active_set
from tomorecon.projection.footprints import (
    FootprintProjector,
    ProjectorChoice,
    StoredReducedProjector,
    reduced_projector,
)
from tomorecon.projection.matrix import MatrixProjector, OperatorProjector, as_projector
from tomorecon.projection.reduce import ReducedSystem, reduce_system, system_components
from tomorecon.projection.weights import ImagingSystem, weight_matrix

__all__ = [
    "ActiveSet",
    "FootprintProjector",
    "ImagingSystem",
    "MatrixProjector",
    "OperatorProjector",
    "ProjectorChoice",
    "ReducedSystem",
    "StoredReducedProjector",
    "as_projector",
    "find_active_set",
    "reduce_system",
    "reduced_projector",
    "system_components",
    "weight_matrix",
]
