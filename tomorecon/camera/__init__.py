"""Camera models and rigs.

Two models behind one interface (:class:`~tomorecon.camera.model.CameraModel`):
the pinhole camera with lens distortion and Scheimpflug tilt (OpenCV
conventions) and the polynomial mapping of Soloff et al. (1997).
"""

from tomorecon.camera.model import CameraModel
from tomorecon.camera.pinhole import PinholeCamera, project_points, tilt_matrix
from tomorecon.camera.polynomial import PolynomialCamera, polynomial_terms
from tomorecon.camera.rig import CameraRig, camera_from_dict, circular_rig, cross_rig, inline_rig

__all__ = [
    "CameraModel",
    "CameraRig",
    "PinholeCamera",
    "PolynomialCamera",
    "camera_from_dict",
    "circular_rig",
    "cross_rig",
    "inline_rig",
    "polynomial_terms",
    "project_points",
    "tilt_matrix",
]
