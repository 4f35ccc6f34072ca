"""Writing a synthetic experiment to a folder (``tomorecon synth``).

Layout of ``OUT/``::

    images/<camera>_frame0.png, images/<camera>_frame1.png   16-bit (or 8-bit) PNG
    rig.toml, rig.json          the camera rig, units stated (the rig the reconstruction
                                uses: with a case's calibration_error, the miscalibrated one)
    rig_true.toml               with a calibration_error only: the rig that rendered the images
    particles_frame0.csv, particles_frame1.csv    x_mm, y_mm, z_mm, intensity
    particles.npz               positions0, positions1 (N, 3) mm; intensities (N,)
    volume_frame0.npz, volume_frame1.npz   volume (nx, ny, nz), origin_mm, voxel_size_mm
    volume_frame0.vti, volume_frame1.vti   the same for ParaView (tomorecon.io.vtk)
    case.toml                   a copy of the case file
    manifest.json               tomorecon version, case, seed, sizes, ppp, sha256 of every file

Every file is deterministic: re-running a case with the same seed gives
byte-identical outputs (the manifest has no timestamp). ``origin_mm`` is the
grid corner with the smallest coordinates (voxel ``i`` centred at
``origin_mm + (i + 1/2) voxel_size_mm``), in the npz files, the manifest and,
shifted by half a voxel to the first voxel centre, the ``.vti`` files' ``Origin``.
The folder is written whole or not at all through
:class:`tomorecon.io.output_set.OutputSet`: every file goes into a hidden
folder beside ``OUT``, the manifest last, and that folder is renamed onto
``OUT``. ``OUT`` may be absent, empty or an earlier ``synth`` output; anything
else needs ``overwrite``. An earlier output is replaced whole, so a 3-camera
case written over a 4-camera one leaves no ``cam4_*`` image behind.
"""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np

from tomorecon.io.output_set import MANIFEST, OutputSet
from tomorecon.io.vtk import export_volume_vtk
from tomorecon.io.writers import save_npz, save_particles_csv, save_png


def write_experiment(exp, out_dir: str | Path, case_file: str | Path | None = None, *,
                     overwrite: bool = False) -> Path:
    """Write every output of a :class:`SyntheticExperiment` as one set.

    Parameters
    ----------
    exp : SyntheticExperiment
    out_dir : str or Path
        The folder: absent, empty or an earlier ``synth`` output, or anything
        (but a file, the current or the home folder) with ``overwrite``.
    case_file : str or Path, optional
        The case file, copied to ``case.toml``.
    overwrite : bool
        Replace a folder that is not an earlier ``synth`` output.

    Returns
    -------
    Path
        ``out_dir/manifest.json``.

    Raises
    ------
    TomoreconError
        ``out_dir`` refused (:func:`tomorecon.io.output_set.check_target`).
    """
    from tomorecon.io.rig_files import save_rig

    with OutputSet(out_dir, "synth", overwrite=overwrite) as out:
        d = out.dir
        (d / "images").mkdir()
        for frame, rendered in enumerate(exp.images):
            for r in rendered:
                save_png(d / "images" / f"{r.camera_name}_frame{frame}.png", r.image)
        save_rig(exp.rig, d / "rig.toml")
        save_rig(exp.rig, d / "rig.json")
        miscalibrated = exp.true_rig is not exp.rig
        if miscalibrated:  # the rig that rendered the images, kept apart as truth
            save_rig(exp.true_rig, d / "rig_true.toml")
        p0, p1 = exp.particles
        for frame, p in enumerate(exp.particles):
            save_particles_csv(d / f"particles_frame{frame}.csv", p.positions, p.intensities)
        save_npz(d / "particles.npz", positions0=p0.positions, positions1=p1.positions,
                 intensities=p0.intensities)
        g = exp.grid
        for frame, vol in enumerate(exp.volumes):
            save_npz(d / f"volume_frame{frame}.npz", volume=vol.astype(np.float32),
                     origin_mm=g.origin, voxel_size_mm=np.array(g.voxel_size))
            export_volume_vtk(vol, origin=g.origin, voxel_size=g.voxel_size,
                              path=d / f"volume_frame{frame}.vti")
        if case_file is not None:
            shutil.copyfile(case_file, d / "case.toml")
        out.manifest.update({
            "case": exp.case.name, "seed": exp.case.seed,
            "n_particles": int(p0.n), "n_cameras": len(exp.rig),
            "image_shapes": [list(c.shape) for c in exp.rig],
            "grid_shape": list(g.shape), "voxel_size_mm": g.voxel_size,
            "origin_mm": g.origin.tolist(),
            "particle_diameter_px": exp.case.imaging.diameter_px,
            "ppp": [round(x, 9) for x in exp.ppp],
            "source_density": [round(x, 9) for x in exp.source_density],
            "flow": exp.case.flow.kind, "dt_s": exp.case.flow.dt,
        })
        if miscalibrated:
            out.manifest["calibration_disparity_px"] = exp.calibration_disparity
            out.manifest["calibration_shift_mm"] = exp.calibration_shift_mm
    return out.final(MANIFEST)
