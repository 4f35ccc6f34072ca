"""A recorded experiment, processed as a lab would: the walk-through of docs/recorded.md.

benchmark4 (4 cameras, 160 px, a Lamb-Oseen vortex in a 14 x 14 x 3.5 mm
volume) is written out as if it came from a lab: a folder of 16-bit TIFF per
camera and frame, the calibration target's images and a recording.toml, with
the ground truth kept in another folder (``tomorecon synth-recording``). The
recording is then processed only through the commands a lab user runs:

    tomorecon calibrate     the rig from the target images
    tomorecon reconstruct   --images: every frame into a Zarr volume store, on Dask
    tomorecon piv           --volumes: vectors, vorticity and Q between frame pairs

and the result is checked against the synthetic path (``tomorecon piv --case``,
which reconstructs the same case in memory with the true rig): the quality Q of
each volume and the PIV error must agree within 0.01 (Q, and voxels). The
comparison is written to OUT_DIR/comparison.json; the script exits 1 if it fails.

Set TOMORECON_EXAMPLE_SMOKE=1 for a quick run (2 frames; the pictures are not
copied). The full run (6 frames, 5 pairs) copies the pictures docs/recorded.md
shows into OUT_DIR (default docs/gallery/recorded).

Run: python examples/recorded_experiment.py [OUT_DIR]
"""

from __future__ import annotations

import json
import os
import shutil
import sys
import tempfile
import tomllib
from pathlib import Path

import numpy as np

from tomorecon.cli import main as tomorecon

ROOT = Path(__file__).resolve().parents[1]
CASE = ROOT / "data_synth" / "benchmark4.toml"
#: Q and the PIV error (voxels) of the recorded road must match the synthetic one this well.
TOLERANCE = 0.01
#: Zero threshold of the reconstruction: benchmark4's, 10 counts above the dark level
#: (a little above 3 x the read noise of 3 counts that the recording states).
THRESHOLD = "10"


def run(*argv: str) -> None:
    print("$ tomorecon " + " ".join(_quote(a) for a in argv), flush=True)
    code = tomorecon(list(argv))
    if code != 0:
        raise SystemExit(f"tomorecon {argv[0]} exited with {code}")
    print(flush=True)


def _quote(arg: str) -> str:
    return f"'{arg}'" if any(c in arg for c in " {}") else arg


def recorded_road(work: Path, n_frames: int) -> dict:
    """Write the recording, then process it with the lab commands only; the paths."""
    rec_dir, truth = work / "RUN", work / "TRUTH"
    run("synth-recording", str(CASE), "--frames", str(n_frames), "-o", str(rec_dir),
        "--truth", str(truth))
    rec = tomllib.loads((rec_dir / "recording.toml").read_text())
    cal = rec["calibration"]
    run("calibrate", "--target", str(rec_dir / cal["target"]),
        "--images", str(rec_dir / cal["images"]), "--model", "pinhole",
        "-o", str(work / "rig.toml"))
    run("reconstruct", "--rig", str(work / "rig.toml"), "--images", str(rec_dir / rec["images"]),
        "--volume", rec["volume"], "--voxel", rec["voxel"],
        "--offset", f"{rec['camera']['dark_level']:g}", "--threshold", THRESHOLD,
        "--dt", rec["dt"], "-o", str(work / "volumes.zarr"))
    run("piv", "--volumes", str(work / "volumes.zarr"), "-o", str(work / "vectors.zarr"),
        "--figures", str(work / "figures"))
    return {"run": rec_dir, "truth": truth, "volumes": work / "volumes.zarr",
            "vectors": work / "vectors.zarr", "figures": work / "figures"}


def compare(paths: dict, n_frames: int) -> dict:
    """Q and PIV error of the recorded road against the truth, beside the synthetic path's."""
    from tomorecon.io.cases import load_case
    from tomorecon.io.volume_files import read_volume_npz
    from tomorecon.io.volume_store import VolumeStore, read_vector_store
    from tomorecon.metrics.quality import reconstruction_quality
    from tomorecon.pipeline.piv_case import run_piv_case, true_displacement

    case = load_case(paths["truth"] / "case.toml")
    store = VolumeStore.open(paths["volumes"])
    q_rec = []
    for f in range(n_frames):
        truth, _ = read_volume_npz(paths["truth"] / f"volume_{f:05d}.npz")
        q_rec.append(reconstruction_quality(store.read_frame(f), truth))
    vec = read_vector_store(paths["vectors"])
    xx, yy, zz = np.meshgrid(vec["x"], vec["y"], vec["z"], indexing="ij")
    centres = np.stack([xx, yy, zz], axis=-1).reshape(-1, 3)
    voxel = store.voxel_mm
    rms_rec = []
    for p, (a, b) in enumerate(vec["pairs"]):
        # frame a's particles are frame 0's advected a times: the flow is steady, so the
        # displacement over one step from any frame is the same function of position
        span = (b - a) * case.flow.dt
        measured = vec["velocity"][p].reshape(-1, 3) * span / voxel
        true = true_displacement(case, centres) * (b - a) / voxel
        rms_rec.append(float(np.sqrt(np.mean(np.sum((measured - true) ** 2, axis=1)))))
    syn = run_piv_case(case)
    q_syn = [float(r.quality) for r in syn.reconstructions]
    rms_syn = float(syn.errors()["rms_voxels"])
    dq = max(abs(q_rec[f] - q_syn[f]) for f in range(2))
    drms = abs(rms_rec[0] - rms_syn)
    return {"case": case.name, "frames": n_frames, "q_recorded": q_rec, "q_synthetic": q_syn,
            "piv_rms_voxels_recorded": rms_rec, "piv_rms_voxels_synthetic": rms_syn,
            "max_q_difference": dq, "piv_rms_difference_voxels": drms, "tolerance": TOLERANCE,
            "agree": bool(dq <= TOLERANCE and drms <= TOLERANCE)}


def main(out: Path) -> int:
    smoke = os.environ.get("TOMORECON_EXAMPLE_SMOKE") == "1"
    n_frames = 2 if smoke else 6
    out.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory() as tmp:
        paths = recorded_road(Path(tmp), n_frames)
        result = compare(paths, n_frames)
        if not smoke:
            for png in sorted(paths["figures"].glob("*_00000_00001.png")):
                shutil.copyfile(png, out / png.name)
    (out / "comparison.json").write_text(json.dumps(result, indent=2) + "\n")
    print(f"recorded road against the synthetic path ({result['case']}, frames 0 and 1):")
    print(f"  Q          recorded {result['q_recorded'][0]:.4f} / {result['q_recorded'][1]:.4f}, "
          f"synthetic {result['q_synthetic'][0]:.4f} / {result['q_synthetic'][1]:.4f}  "
          f"(largest difference {result['max_q_difference']:.2g})")
    print(f"  PIV error  recorded {result['piv_rms_voxels_recorded'][0]:.4f} voxels, synthetic "
          f"{result['piv_rms_voxels_synthetic']:.4f} voxels  (difference "
          f"{result['piv_rms_difference_voxels']:.2g})")
    print(f"  {'agree' if result['agree'] else 'DISAGREE'} within {TOLERANCE}")
    return 0 if result["agree"] else 1


if __name__ == "__main__":
    sys.exit(main(Path(sys.argv[1]) if len(sys.argv) > 1 else ROOT / "docs" / "gallery"
                  / "recorded"))
