"""3D cross-correlation PIV of two reconstructed volumes.

One module per step, as the multi-pass chain runs them: FFT correlation of
window pairs (:mod:`~tomorecon.piv.correlation`), the three-point Gaussian
sub-voxel peak (:mod:`~tomorecon.piv.peaks`), the normalised median test and
outlier replacement (:mod:`~tomorecon.piv.validation`), window deformation
(:mod:`~tomorecon.piv.deformation`) and the multi-pass driver :func:`piv3d`
(:mod:`~tomorecon.piv.multipass`), which returns a :class:`PIVField`; then the
fields derived from its velocity gradient - vorticity, Q-criterion, divergence
(:mod:`~tomorecon.piv.derived`).
"""

from tomorecon.piv.derived import (
    DerivedFields,
    derived_fields,
    divergence,
    q_criterion,
    velocity_gradient,
    vorticity,
)
from tomorecon.piv.field import PIVField
from tomorecon.piv.multipass import piv3d, piv_memory
from tomorecon.piv.validation import normalized_median_test, replace_outliers

__all__ = [
    "DerivedFields",
    "PIVField",
    "derived_fields",
    "divergence",
    "normalized_median_test",
    "piv3d",
    "piv_memory",
    "q_criterion",
    "replace_outliers",
    "velocity_gradient",
    "vorticity",
]
