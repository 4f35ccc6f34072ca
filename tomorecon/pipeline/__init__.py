"""What strings the stages together.

Lattice instances seeded, reconstructed and scored (:func:`reconstruct_instance`),
synthetic camera cases reconstructed (:func:`reconstruct_case`), PIV of a case
(:func:`run_piv_case`), phase-transition sweeps on Dask (:func:`run_phase`),
methods compared on identical instances (:func:`compare_methods`), the demo
(:func:`run_demo`), one frame of camera images reconstructed
(:func:`reconstruct_images`), a time series of frames into a volume store on Dask
(:func:`reconstruct_series`) and vectors between stored frame pairs (:func:`piv_pairs`). Results are
returned, never written: :mod:`tomorecon.io` and :mod:`tomorecon.report` write them.
"""

from tomorecon.pipeline.case import CaseReconstruction, reconstruct_case
from tomorecon.pipeline.compare import ComparisonRow, compare_methods
from tomorecon.pipeline.demo import DemoResult, run_demo
from tomorecon.pipeline.frame import FrameReconstruction, reconstruct_images
from tomorecon.pipeline.lattice import (
    InstanceReport,
    LatticeInstance,
    make_lattice_instance,
    reconstruct_instance,
)
from tomorecon.pipeline.phase import PhaseSpec, SweepReport, run_phase, run_phase_serial
from tomorecon.pipeline.piv_case import PIVCaseResult, run_piv_case, seeding_sweep
from tomorecon.pipeline.piv_series import PairField, parse_pairs, piv_pairs
from tomorecon.pipeline.series import SeriesReport, reconstruct_series, series_frames

__all__ = [
    "CaseReconstruction",
    "ComparisonRow",
    "DemoResult",
    "FrameReconstruction",
    "InstanceReport",
    "LatticeInstance",
    "PIVCaseResult",
    "PairField",
    "PhaseSpec",
    "SeriesReport",
    "SweepReport",
    "compare_methods",
    "make_lattice_instance",
    "parse_pairs",
    "piv_pairs",
    "reconstruct_case",
    "reconstruct_images",
    "reconstruct_instance",
    "reconstruct_series",
    "run_demo",
    "run_phase",
    "run_phase_serial",
    "run_piv_case",
    "seeding_sweep",
    "series_frames",
]
