"""Every file format: saved geometries, rigs, TOML case files, calibration targets and their
images, VTK, volumes, the phase store, writers."""

from tomorecon.io.cases import load_case, parse_case
from tomorecon.io.geometry_files import load_geometry, metadata_path, save_geometry
from tomorecon.io.phase_store import PhaseStore
from tomorecon.io.rig_files import load_rig, save_rig
from tomorecon.io.target_files import load_target, read_target_images, save_target
from tomorecon.io.volume_files import read_volume_npz, write_volume

__all__ = [
    "PhaseStore",
    "load_case",
    "load_geometry",
    "load_rig",
    "load_target",
    "metadata_path",
    "parse_case",
    "read_target_images",
    "read_volume_npz",
    "save_geometry",
    "save_rig",
    "save_target",
    "write_volume",
]
