"""Measures of a reconstruction against the truth, and the rates of a sweep.

The quality factor Q, ghost counts on a lattice, particle peaks in a volume
matched to the true particles, and the probabilities of a phase-transition
sweep per (d, rho) with their 50 % crossing; and without truth, the depth
profile of a volume and its light-sheet signal-to-noise ratio.
"""

from tomorecon.metrics.depth import (
    SlabSNR,
    depth_profile,
    depth_summary,
    detect_slab,
    slab_snr,
)
from tomorecon.metrics.peaks import ParticleMatch, detect_peaks, match_particles
from tomorecon.metrics.phase import half_crossing, summarize
from tomorecon.metrics.quality import LatticeGhosts, lattice_ghosts, reconstruction_quality

__all__ = [
    "LatticeGhosts",
    "ParticleMatch",
    "SlabSNR",
    "depth_profile",
    "depth_summary",
    "detect_peaks",
    "detect_slab",
    "half_crossing",
    "lattice_ghosts",
    "match_particles",
    "reconstruction_quality",
    "slab_snr",
    "summarize",
]
