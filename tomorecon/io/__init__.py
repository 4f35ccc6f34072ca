"""Every file format: saved geometries, rigs, TOML case files, calibration targets and their
images, recorded image series and recordings, run files, VTK, volumes, Zarr volume and vector
stores, the phase and ladder stores, writers."""

from tomorecon.io.cases import load_case, parse_case
from tomorecon.io.frame_files import ImageSeries
from tomorecon.io.geometry_files import load_geometry, metadata_path, save_geometry
from tomorecon.io.ladder_store import LadderStore
from tomorecon.io.phase_store import PhaseStore
from tomorecon.io.recording_files import read_recording, write_recording
from tomorecon.io.rig_files import load_rig, save_rig
from tomorecon.io.series_files import load_series_file
from tomorecon.io.target_files import load_target, read_target_images, save_target
from tomorecon.io.volume_files import read_volume_npz, write_volume
from tomorecon.io.volume_store import VolumeStore, read_vector_store, write_vector_store

__all__ = [
    "ImageSeries",
    "LadderStore",
    "PhaseStore",
    "VolumeStore",
    "load_case",
    "load_geometry",
    "load_rig",
    "load_series_file",
    "load_target",
    "metadata_path",
    "parse_case",
    "read_recording",
    "read_target_images",
    "read_vector_store",
    "read_volume_npz",
    "save_geometry",
    "save_rig",
    "save_target",
    "write_recording",
    "write_vector_store",
    "write_volume",
]
