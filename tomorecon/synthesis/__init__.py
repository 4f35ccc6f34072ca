"""Synthetic TomoPIV data: particles, flows that move them, and camera images.

Seed particles in a box or region (:func:`seed_particles`), move them along an
analytic flow with RK4 (:func:`advect`, :func:`make_flow`), and render what a
camera rig records (:func:`render_images`), and the images of a calibration
target (:func:`render_target_images`); a case frame by frame as a frame source
(:class:`CaseFrames`). World units are mm and seconds.
"""

from tomorecon.synthesis.case import CaseConfig, SyntheticExperiment, run_case
from tomorecon.synthesis.flows import (
    FLOW_KINDS,
    Flow,
    LambOseen,
    Shear,
    SolidBodyRotation,
    TaylorGreen,
    UniformFlow,
    advect,
    make_flow,
)
from tomorecon.synthesis.frames import CaseFrames
from tomorecon.synthesis.particles import INTENSITY_MODELS, Particles, seed_particles
from tomorecon.synthesis.render import BIT_DEPTHS, RenderedImage, render_images
from tomorecon.synthesis.targets import TargetImage, render_target_images

__all__ = [
    "BIT_DEPTHS",
    "FLOW_KINDS",
    "INTENSITY_MODELS",
    "CaseConfig",
    "CaseFrames",
    "Flow",
    "LambOseen",
    "Particles",
    "RenderedImage",
    "Shear",
    "SolidBodyRotation",
    "SyntheticExperiment",
    "TargetImage",
    "TaylorGreen",
    "UniformFlow",
    "advect",
    "make_flow",
    "render_images",
    "render_target_images",
    "run_case",
    "seed_particles",
]
