"""Camera models, rigs, calibration and self-calibration.

Two models behind one interface (:class:`~tomorecon.camera.model.CameraModel`):
the pinhole camera with lens distortion and Scheimpflug tilt (OpenCV
conventions) and the polynomial mapping of Soloff et al. (1997). Calibration
from dot-target images (:func:`find_target_points`, :func:`calibrate_camera`,
:func:`calibrate_rig`) and volume self-calibration on particle images
(:func:`self_calibrate`, Wieneke 2008) produce rigs of either model. The
particle image model (:class:`GaussianPSF`, estimated from recorded images by
:func:`estimate_psf`) and Iterative Particle Reconstruction (:func:`ipr`,
Wieneke 2013) work in the images.
"""

from tomorecon.camera.calibration import (
    CameraCalibration,
    RigCalibration,
    calibrate_camera,
    calibrate_rig,
)
from tomorecon.camera.ipr import IPRIteration, IPRResult, ipr, ipr_memory, shake_particles
from tomorecon.camera.model import CameraModel
from tomorecon.camera.pinhole import PinholeCamera, project_points, tilt_matrix
from tomorecon.camera.polynomial import PolynomialCamera, polynomial_terms
from tomorecon.camera.psf import GaussianPSF, estimate_psf, render_spots
from tomorecon.camera.rig import CameraRig, camera_from_dict, circular_rig, cross_rig, inline_rig
from tomorecon.camera.selfcal import SelfCalibration, self_calibrate
from tomorecon.camera.target_detection import detect_dots, find_target_points, match_target
from tomorecon.camera.targets import CalibrationTarget, TargetMatch

__all__ = [
    "CalibrationTarget",
    "CameraCalibration",
    "CameraModel",
    "CameraRig",
    "GaussianPSF",
    "IPRIteration",
    "IPRResult",
    "PinholeCamera",
    "PolynomialCamera",
    "RigCalibration",
    "SelfCalibration",
    "TargetMatch",
    "calibrate_camera",
    "calibrate_rig",
    "camera_from_dict",
    "circular_rig",
    "cross_rig",
    "detect_dots",
    "estimate_psf",
    "find_target_points",
    "inline_rig",
    "ipr",
    "ipr_memory",
    "match_target",
    "polynomial_terms",
    "project_points",
    "render_spots",
    "self_calibrate",
    "shake_particles",
    "tilt_matrix",
]
