"""Make the pictures of docs/gallery.md.

Writes into OUT_DIR (default docs/gallery): the camera images and the 3D
scenes of the tiny case, the critical-sparsity curves of the cube and of the
square with 3 to 8 cameras, and the expected reduced sizes against Monte Carlo.
The phase diagrams are the paper's figures, made by ``tomorecon reproduce``
(docs/paper.md). Set TOMORECON_EXAMPLE_SMOKE=1 for a quicker run.

Run: python examples/gallery.py [OUT_DIR]
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

import numpy as np

from tomorecon.geometry import cube4, square
from tomorecon.io.cases import load_case
from tomorecon.pipeline.case import reconstruct_case
from tomorecon.theory import critical_sparsities, expected_dims, monte_carlo_dims
from tomorecon.viz import figures

ROOT = Path(__file__).resolve().parents[1]


def main(out: Path) -> None:
    out.mkdir(parents=True, exist_ok=True)
    smoke = os.environ.get("TOMORECON_EXAMPLE_SMOKE") == "1"
    case = load_case(ROOT / "data_synth" / "tiny.toml")
    rec = reconstruct_case(case, "smart", thresholds=False)
    exp = rec.experiment
    figures.plot_camera_images(exp.images[0], out / "camera_images.png")
    try:
        from tomorecon.viz import scene

        m = rec.match
        truth = exp.particles[0].positions
        scene.render_particles(truth, detected=rec.detected[m.detected_matched],
                               ghosts=rec.detected[~m.detected_matched],
                               missed=truth[~m.true_matched], path=out / "scene_particles.png",
                               region=exp.grid.region_mesh(), title="SMART vs truth")
        scene.render_particles(truth, path=out / "scene_rig.png", rig=exp.rig,
                               region=exp.grid.region_mesh(), title="the rig")
        g = exp.grid
        scene.render_volume(rec.volume, origin=g.origin, voxel_size=g.voxel_size,
                            path=out / "scene_volume.png", title="tiny case: SMART volume")
    except ImportError as exc:
        print(f"3D scenes skipped: {exc}")
    ds = range(10, 31, 10) if smoke else range(10, 61, 5)
    figures.plot_critical_curves([critical_sparsities(cube4(d)) for d in ds],
                                 out / "thresholds_cube4.png")
    sq = [critical_sparsities(square(d, 6)) for d in ((50, 100) if smoke else
                                                      (50, 100, 150, 200, 300, 400))]
    figures.plot_critical_curves(sq, out / "thresholds_square6.png")
    g = cube4(20)
    ks = np.geomspace(5, 20000, 200)
    mc = monte_carlo_dims(g, [20, 100, 400, 1000, 3000], 10 if smoke else 50, rng=0)
    figures.plot_reduced_sizes(expected_dims(g), ks, out / "reduced_sizes_cube4_d20.png", mc=mc,
                               title="cube4 d=20: closed form (lines), Monte Carlo (points)")
    for p in sorted(out.glob("*.png")):
        print(p)


if __name__ == "__main__":
    main(Path(sys.argv[1]) if len(sys.argv) > 1 else ROOT / "docs" / "gallery")
