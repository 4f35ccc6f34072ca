"""tomorecon.piv.piv3d against OpenPIV's single-pass 3D PIV, and alone at lab scale.

Run by hand: ``python benchmarks/bench_piv_openpiv.py`` (needs ``pip install openpiv``,
see requirements.txt; ``--skip-lab`` leaves the lab-scale run out, ``--workdir DIR``
keeps the rendered volumes there for the next run).

1. Against OpenPIV: a synthetic pair of 80 x 200 x 200 voxels (float32 Gaussian particle
   images, sigma 1 voxel, 0.005 particles per voxel: about 160 per window, rendered
   exactly at the displaced particle positions), windows of 32^3 at 75 % overlap
   (a step of 8 voxels: 7 x 22 x 22 = 3388 windows; both grids start at voxel 0, centres
   15.5 + 8 k), once for a uniform shift and once for a vortex. OpenPIV:
   ``openpiv.pyprocess3D.extended_search_area_piv3D`` with ``search_area_size = window``
   (its plain single pass, zero-padded 64^3 FFTs in float64, one window at a time);
   tomorecon: ``piv3d(..., window=32, overlap=0.75, passes=3)`` (float32 real FFTs in
   batches, two deformation passes), timed per pass.
2. Lab scale, tomorecon alone: 160 x 1000 x 1000 voxels (0.64 GB per float32 volume,
   800,000 particles), the same windows (17 x 122 x 122 = 253,028 per pass), a vortex
   plus a uniform shift; three passes.

Every configuration runs in its own subprocess, which loads the float32 volume pair
from .npy files, runs one PIV and reports its wall time per pass and its peak resident
memory (VmHWM of /proc/self/status: the whole process, Python, the volumes and the
PIV; read after every pass). A child that only loads the volumes gives the baseline,
so that the PIV's own memory is the peak minus it. Nothing in one configuration
inherits another's memory.

OpenPIV conventions and the conversion used here: ``extended_search_area_piv3D``
returns ``(u, v, w)`` on arrays indexed like ours (``[i0, i1, i2]``): a pattern
moving by ``+d`` along array axis 0 comes back as ``v = +d``, along axis 1 as
``u = -d``, along axis 2 as ``w = +d`` (observed rather than documented; checked at
the start of every run, which stops if it fails). Our displacement is therefore
``(v, -u, w)``.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

SIGMA = 1.0  # particle image standard deviation, voxels
DENSITY = 0.005  # particles per voxel: about 160 per 32^3 window
WINDOW = 32
OVERLAP = 0.75
PASSES = 3
SMALL = (80, 200, 200)
LAB = (160, 1000, 1000)
SEED = 2024


# --------------------------------------------------------------------------- volumes


def render(positions: np.ndarray, shape: tuple[int, int, int], sigma: float = SIGMA,
           slab: int = 8) -> np.ndarray:
    """Float32 sum of unit Gaussian blobs at ``positions`` (n, 3), voxel index coordinates.

    Each blob is evaluated exactly on the voxels within 3 sigma of its centre, slab by
    slab along axis 0 (``slab`` planes at a time), so that the work arrays stay small
    even for 10^8 voxels and 10^6 particles.
    """
    out = np.zeros(shape, np.float32)
    reach = int(np.ceil(3 * sigma))
    offs = np.arange(-reach, reach + 1)
    order = np.argsort(positions[:, 0])
    pos = positions[order]
    first = np.floor(pos[:, 0]).astype(int)
    n1, n2 = shape[1], shape[2]
    for s0 in range(0, shape[0], slab):
        s1 = min(shape[0], s0 + slab)
        lo, hi = np.searchsorted(first, [s0 - reach, s1 + reach])
        p = pos[lo:hi]
        if not len(p):
            continue
        idx = np.floor(p).astype(int)[:, None, :] + offs[None, :, None]  # (n, m, 3)
        g = np.exp(-((idx - p[:, None, :]) ** 2) / (2 * sigma**2))
        g[:, :, 0] *= (idx[:, :, 0] >= s0) & (idx[:, :, 0] < s1)
        g[:, :, 1] *= (idx[:, :, 1] >= 0) & (idx[:, :, 1] < n1)
        g[:, :, 2] *= (idx[:, :, 2] >= 0) & (idx[:, :, 2] < n2)
        i0 = np.clip(idx[:, :, 0], s0, s1 - 1) - s0
        i1 = np.clip(idx[:, :, 1], 0, n1 - 1)
        i2 = np.clip(idx[:, :, 2], 0, n2 - 1)
        weight = g[:, :, None, None, 0] * g[:, None, :, None, 1] * g[:, None, None, :, 2]
        flat = ((i0[:, :, None, None] * n1 + i1[:, None, :, None]) * n2
                + i2[:, None, None, :])
        vol = np.bincount(flat.ravel(), weight.ravel(), minlength=(s1 - s0) * n1 * n2)
        out[s0:s1] = vol.reshape(s1 - s0, n1, n2)
    return out


def vortex(shape: tuple[int, int, int], peak: float, uniform=(0.0, 0.0, 0.0)):
    """A Lamb-Oseen vortex about axis 0 through the volume centre, core radius a fifth of
    the smaller cross-section edge, at most ``peak`` voxels, plus a uniform shift and a
    slight axial wave: a smooth field with gradients of a few hundredths."""
    c = (np.array(shape) - 1) / 2
    rc = min(shape[1], shape[2]) / 5
    g = peak / 0.638 * 1.12 * rc  # u_max = 0.638 g / (1.12 rc) at r = 1.12 rc
    uniform = np.asarray(uniform, float)

    def field(p: np.ndarray) -> np.ndarray:
        d = p - c
        r2 = d[..., 1] ** 2 + d[..., 2] ** 2
        f = np.where(r2 > 1e-12, g * -np.expm1(-r2 / rc**2) / np.maximum(r2, 1e-12),
                     g / rc**2)
        axial = 0.2 * np.sin(2 * np.pi * p[..., 0] / shape[0])
        return uniform + np.stack([axial, -d[..., 2] * f, d[..., 1] * f], axis=-1)

    return field


def uniform_field(shift):
    shift = np.asarray(shift, float)
    return lambda p: np.broadcast_to(shift, p.shape).copy()


def displaced(positions: np.ndarray, field) -> np.ndarray:
    """End points x_b with x_b - x_a = field((x_a + x_b) / 2) (midpoint convention)."""
    end = positions + field(positions)
    for _ in range(30):  # a contraction for gradients well below 1 voxel/voxel
        end = positions + field(0.5 * (positions + end))
    return end


def particles(shape, seed: int = SEED) -> np.ndarray:
    rng = np.random.default_rng(seed)
    margin = 4
    n = round(DENSITY * np.prod(np.array(shape) + 2 * margin))
    return rng.uniform(-margin, np.array(shape) + margin, size=(n, 3))


CASES = {
    "uniform": (SMALL, lambda: uniform_field((2.0, -1.3, 0.6)), "uniform shift (2.0, -1.3, 0.6)"),
    "vortex": (SMALL, lambda: vortex(SMALL, 2.5), "vortex, at most 2.5 voxels"),
    "lab": (LAB, lambda: vortex(LAB, 3.0, (0.8, 0.0, 0.0)),
            "vortex of at most 3 voxels + 0.8 along axis 0"),
}


def make_pair(name: str, workdir: Path) -> tuple[Path, Path]:
    shape, field, _ = CASES[name]
    pa, pb = workdir / f"{name}_a.npy", workdir / f"{name}_b.npy"
    if not (pa.exists() and pb.exists()):
        t0 = time.perf_counter()
        x = particles(shape)
        np.save(pa, render(x, shape))
        np.save(pb, render(displaced(x, field()), shape))
        print(f"  rendered {name} pair {' x '.join(map(str, shape))} ({len(x):,} particles) "
              f"in {time.perf_counter() - t0:.0f} s", flush=True)
    return pa, pb


# --------------------------------------------------------------------------- children


def vm_hwm() -> int:
    """Peak resident memory of this process, bytes (VmHWM, else ru_maxrss)."""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) * 1024
    except OSError:
        pass
    import resource

    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024


def run_openpiv(vol_a: np.ndarray, vol_b: np.ndarray) -> np.ndarray:
    os.environ.setdefault("TQDM_DISABLE", "1")  # OpenPIV draws a tqdm bar per call
    from openpiv.pyprocess3D import extended_search_area_piv3D

    ov = round(WINDOW * OVERLAP)
    u, v, w = extended_search_area_piv3D(
        vol_a, vol_b, (WINDOW,) * 3, overlap=(ov,) * 3, search_area_size=(WINDOW,) * 3,
        subpixel_method="gaussian")
    return np.stack([v, -u, w], axis=-1)  # to our axis and sign convention


def child(config: dict) -> dict:
    """One configuration, in this (fresh) process."""
    vol_a = np.load(config["a"])
    vol_b = np.load(config["b"])
    out = {"baseline_rss": vm_hwm()}
    if config["code"] == "load":
        return out
    t0 = time.perf_counter()
    if config["code"] == "openpiv":
        field = run_openpiv(vol_a, vol_b)
        out["passes"] = [{"seconds": time.perf_counter() - t0, "rss": vm_hwm()}]
    else:
        from tomorecon.core import progress
        from tomorecon.piv import piv3d

        passes = []

        class Listener:
            def start(self, task):
                pass

            def update(self, task):
                pass

            def finish(self, task):
                if task.name.startswith("PIV pass") and ":" not in task.name:
                    passes.append({"seconds": task.elapsed, "rss": vm_hwm()})

        with progress.listening(Listener()):
            res = piv3d(vol_a, vol_b, window=WINDOW, overlap=OVERLAP, passes=PASSES)
        field = res.displacement
        out["passes"] = passes
        out["centers"] = res.centers.tolist() if res.centers.size < 10**5 else None
        out["replaced"] = int(res.replaced.sum())
    out["seconds"] = time.perf_counter() - t0
    out["rss"] = vm_hwm()
    np.save(config["field"], field)
    return out


def spawn(code: str, pair: tuple[Path, Path], workdir: Path, tag: str) -> dict:
    config = {"code": code, "a": str(pair[0]), "b": str(pair[1]),
              "field": str(workdir / f"field_{tag}_{code}.npy")}
    proc = subprocess.run([sys.executable, __file__, "--child", json.dumps(config)],
                          capture_output=True, text=True, check=False)
    if proc.returncode != 0:
        raise SystemExit(f"{code} on {tag} failed:\n{proc.stderr}")
    info = json.loads(proc.stdout.strip().splitlines()[-1])
    if code != "load":
        info["field"] = np.load(config["field"])
    return info


# --------------------------------------------------------------------------- report


def grid_centres(shape) -> np.ndarray:
    step = round(WINDOW * (1 - OVERLAP))
    axes = []
    for n in shape:
        count = (n - WINDOW) // step + 1
        start = (n - (WINDOW + (count - 1) * step)) // 2
        axes.append(start + step * np.arange(count) + (WINDOW - 1) / 2)
    return np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1)


def rms(field: np.ndarray, true: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.sum((field - true) ** 2, axis=-1))))


def gb(n: float) -> str:
    return f"{n / 1e9:.2f} GB"


def convention_check(workdir: Path) -> None:
    """OpenPIV's components on single-axis shifts of a small pair (in this process)."""
    shape = (48, 64, 64)
    x = particles(shape, seed=1)
    vol_a = render(x, shape)
    for axis in range(3):
        s = np.zeros(3)
        s[axis] = 2.0
        got = run_openpiv(vol_a, render(x + s, shape)).reshape(-1, 3).mean(axis=0)
        if not (np.argmax(np.abs(got)) == axis and got[axis] > 1.0):
            raise SystemExit(f"OpenPIV convention check failed on axis {axis}: {got}")


def compare_small(workdir: Path) -> None:
    centres = grid_centres(SMALL)
    print(f"\n80 x 200 x 200 voxels, windows {WINDOW}^3, overlap {OVERLAP} "
          f"({centres[..., 0].size} windows), each run in its own process")
    for name in ("uniform", "vortex"):
        _, field, label = CASES[name]
        pair = make_pair(name, workdir)
        base = spawn("load", pair, workdir, name)["baseline_rss"]
        peer = spawn("openpiv", pair, workdir, name)
        ours = spawn("tomorecon", pair, workdir, name)
        if peer["field"].shape != ours["field"].shape or not np.allclose(
                np.array(ours["centers"]), centres):
            raise SystemExit(f"grid mismatch: OpenPIV {peer['field'].shape}, piv3d "
                             f"{ours['field'].shape}")
        true = field()(centres)
        t_peer = peer["seconds"]
        print(f"\n{label} (process with the volumes loaded: {gb(base)})")
        print(f"  {'':26s} {'wall':>8s} {'peak RSS':>9s} {'RMS error':>10s}")
        print(f"  {'openpiv single pass':26s} {t_peer:7.1f}s {gb(peer['rss']):>9s} "
              f"{rms(peer['field'], true):8.4f} vx")
        for k, p in enumerate(ours["passes"], start=1):
            print(f"  {f'piv3d pass {k}/{PASSES}':26s} {p['seconds']:7.1f}s "
                  f"{gb(p['rss']):>9s}")
        print(f"  {'piv3d total':26s} {ours['seconds']:7.1f}s {gb(ours['rss']):>9s} "
              f"{rms(ours['field'], true):8.4f} vx")
        p1 = ours["passes"][0]["seconds"]
        print(f"  ratios piv3d/openpiv: pass 1 time {p1 / t_peer:.2f}, "
              f"{PASSES} passes time {ours['seconds'] / t_peer:.2f}, "
              f"peak RSS {ours['rss'] / peer['rss']:.2f} "
              f"(above the loaded volumes: {(ours['rss'] - base) / 1e9:.2f} GB against "
              f"{(peer['rss'] - base) / 1e9:.2f} GB), RMS error "
              f"{rms(ours['field'], true) / rms(peer['field'], true):.3f}")


def lab(workdir: Path) -> None:
    shape, field, label = CASES["lab"]
    print(f"\nlab scale: {' x '.join(map(str, shape))} voxels (float32, "
          f"{np.prod(shape) * 4 / 1e9:.2f} GB per volume), windows {WINDOW}^3, overlap "
          f"{OVERLAP}, {label}")
    pair = make_pair("lab", workdir)
    base = spawn("load", pair, workdir, "lab")["baseline_rss"]
    ours = spawn("tomorecon", pair, workdir, "lab")
    true = field()(grid_centres(shape))
    print(f"  process with the volumes loaded: {gb(base)}")
    for k, p in enumerate(ours["passes"], start=1):
        print(f"  piv3d pass {k}/{PASSES}: {p['seconds']:7.1f} s, peak RSS so far "
              f"{gb(p['rss'])}")
    print(f"  piv3d total: {ours['seconds']:.1f} s ({ours['seconds'] / 60:.1f} min), peak "
          f"RSS {gb(ours['rss'])} ({(ours['rss'] - base) / 1e9:.2f} GB above the loaded "
          f"volumes), RMS error {rms(ours['field'], true):.4f} voxel, "
          f"{ours['replaced']} vectors replaced")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--child", help=argparse.SUPPRESS)
    ap.add_argument("--skip-lab", action="store_true", help="leave the lab-scale run out")
    ap.add_argument("--skip-small", action="store_true", help="only the lab-scale run")
    ap.add_argument("--workdir", default=None, help="keep the rendered volumes here")
    args = ap.parse_args()
    if args.child:
        print(json.dumps(child(json.loads(args.child))))
        return
    from tomorecon.core.threads import get_threads

    print(f"tomorecon threads: {get_threads()}; load average before: "
          f"{', '.join(f'{x:.1f}' for x in os.getloadavg())}")
    with tempfile.TemporaryDirectory() as tmp:
        workdir = Path(args.workdir or tmp)
        workdir.mkdir(parents=True, exist_ok=True)
        if not args.skip_small:
            convention_check(workdir)
            compare_small(workdir)
        if not args.skip_lab:
            lab(workdir)
    print(f"\nload average after: {', '.join(f'{x:.1f}' for x in os.getloadavg())}")


if __name__ == "__main__":
    main()
