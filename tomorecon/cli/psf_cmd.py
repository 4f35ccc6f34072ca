"""``tomorecon psf``: each camera's particle image model, measured on recorded images."""

from __future__ import annotations

import argparse

from tomorecon.cli._common import UsageError, dump_json, format_grid, load_rig_option


def add_psf_command(sub: argparse._SubParsersAction, **common) -> None:
    p = sub.add_parser(
        "psf",
        **common,
        help="measure each camera's particle image width (PSF) and store it with the rig",
        description=(
            "Fit a pixel-integrated Gaussian to the isolated particle images of recorded "
            "frames, camera by camera and region by region (the optical transfer function of "
            "Schanz et al. 2013, reduced to a Gaussian), and write the rig with a [cameras.psf] "
            "table per camera: what reconstruct --method ipr draws particles with."
        ),
    )
    p.add_argument("--rig", required=True, metavar="RIG.toml", help="the calibrated rig")
    p.add_argument("--images", required=True, metavar="PATTERN",
                   help="recorded images, e.g. 'run/{camera}/B{frame:05d}.tif'")
    p.add_argument("--frames", default=None, metavar="A:B",
                   help="frames to pool (default: up to the first 10)")
    p.add_argument("--regions", default="1x1", metavar="NYxNX",
                   help="regions per image, rows x columns (default 1x1: one width)")
    p.add_argument("--isolation", type=float, default=2.0, metavar="X",
                   help="a particle image is fitted only when its nearest neighbour is "
                        "farther than X particle diameters (default 2)")
    p.add_argument("-o", "--out", required=True, metavar="RIG_PSF.toml",
                   help="the rig with its PSFs (.toml or .json), written whole")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=run_psf)


def _regions(text: str) -> tuple[int, int]:
    parts = text.lower().split("x")
    try:
        ny, nx = (int(v) for v in parts)
    except ValueError:
        raise UsageError(f"argument --regions: write NYxNX, e.g. 3x3, got {text!r}") from None
    if ny < 1 or nx < 1 or ny * nx > 400:
        raise UsageError(f"argument --regions: 1 to 400 regions, got {text!r}")
    return ny, nx


def _frames(text: str | None, available: tuple[int, ...]) -> list[int]:
    if text is None:
        return list(available[:10])
    a, sep, b = text.partition(":")
    try:
        lo, hi = int(a), int(b) if sep else int(a) + 1
    except ValueError:
        raise UsageError(f"argument --frames: write A:B (B excluded), got {text!r}") from None
    chosen = [f for f in available if lo <= f < hi]
    if not chosen:
        raise UsageError(f"argument --frames: no recorded frame in {text!r} (frames "
                         f"{available[0]} to {available[-1]})")
    return chosen


def run_psf(args: argparse.Namespace) -> int:
    from pathlib import Path

    from tomorecon.camera.psf import estimate_psf
    from tomorecon.core.errors import TomoreconError
    from tomorecon.io.frame_files import ImageSeries
    from tomorecon.io.rig_files import save_rig

    regions = _regions(args.regions)
    if not (args.isolation > 0):
        raise UsageError(f"argument --isolation: must be > 0, got {args.isolation}")
    out = Path(args.out)
    if out.suffix.lower() not in (".toml", ".json"):
        raise UsageError(f"argument -o/--out: a .toml or .json rig file, got {args.out!r}")
    if not out.parent.is_dir():
        raise UsageError(f"argument -o/--out: no such folder {str(out.parent)!r}")
    rig = load_rig_option(args.rig)
    try:
        series = ImageSeries(args.images).match_rig(rig)
    except TomoreconError as exc:
        raise UsageError(f"argument --images: {exc}") from None
    frames = _frames(args.frames, series.frames)
    stacks: list[list] = [[] for _ in range(len(rig))]
    for f in frames:
        for c, img in enumerate(series.read(f)):
            stacks[c].append(img)
    psfs, rows = [], []
    for name, imgs in zip(series.camera_names, stacks, strict=True):
        try:
            psf = estimate_psf(imgs, regions=regions, isolation=args.isolation)
        except TomoreconError as exc:
            raise TomoreconError(f"camera {name!r}: {exc}") from None
        psfs.append(psf)
        d = psf.to_dict()
        n = d.get("n_particles")
        rows.append([name, f"{4 * float(psf.sigma_px.min()):.3g} to "
                           f"{4 * float(psf.sigma_px.max()):.3g}" if not psf.uniform
                     else f"{4 * float(psf.sigma_px.ravel()[0]):.3g}",
                     "x".join(map(str, psf.sigma_px.shape)),
                     str(int(sum(map(int, list(_flat(n)))))) if n is not None else "—",
                     "; ".join(psf.notes) or ""])
    from tomorecon.io.writers import atomic_path

    with atomic_path(out) as tmp:  # never a half-written rig
        save_rig(rig.with_psfs(psfs), tmp)
    if args.json:
        print(dump_json({"rig": str(out), "frames": frames,
                         "cameras": {n: p.to_dict() for n, p in
                                     zip(series.camera_names, psfs, strict=True)}}))
        return 0
    print(f"{len(frames)} frame(s) of {args.images}; particle image diameter d_tau = 4 sigma")
    print()
    print(format_grid(["camera", "d_tau (px)", "regions", "particles fitted", "notes"], rows))
    print(f"\nwrote {out}")
    return 0


def _flat(value) -> list:
    if isinstance(value, list | tuple):
        return [v for item in value for v in _flat(item)]
    return [value]
