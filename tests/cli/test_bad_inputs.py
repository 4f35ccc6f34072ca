"""Every command over a list of bad inputs: exit 2, one line on stderr, no traceback.

Each case names what the message must contain, so a message that blames the
wrong option (``--d`` for a bad ``--particles``) or a raw library text fails.
The inputs are refused before any real work starts, so the whole list runs in
seconds.
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from tomorecon.cli import main

DATA = Path(__file__).resolve().parents[2] / "data_synth"
TINY = str(DATA / "tiny.toml")
IMAGES = "{dir}/run/{camera}/B{frame:05d}.tif"
BOX = "-1 1 -1 1 -0.5 0.5 mm"
#: A complete recorded-form command line (its rig does not exist)
RECORDED = ["reconstruct", "--rig", "r.toml", "--images", IMAGES, "--volume", BOX, "--voxel",
            "0.1mm", "-o", "v.zarr"]


def _binary_case(tmp: Path) -> str:
    path = tmp / "binary.toml"
    path.write_bytes(bytes(range(256)) * 4)
    return str(path)


def _text_store(tmp: Path) -> str:
    path = tmp / "notes.sqlite"
    path.write_text("not a database\n")
    return str(path)


# (argv, text the one line must contain); {tmp} is a fresh folder, {dir} an existing folder
CASES = [
    # geometry
    (["geometry", "cube4", "--d", "1"], "argument --d: d must be"),
    (["geometry", "cube4", "--d", "ten"], "--d"),
    (["geometry", "hexagon3", "--d", "10"], "odd"),
    (["geometry", "square", "--d", "10", "--cameras", "9"], "argument --cameras"),
    (["geometry", "hexagon3-layers", "--d", "5", "--layers", "0"], "argument --layers"),
    (["geometry", "cube4", "--d", "6", "--seed", "3"], "--seed"),
    (["geometry", "cube4", "--d", "6", "--perturb", "--seed", "-3"], "--seed"),
    (["geometry", "cube4", "--d", "6", "--perturb", "--low", "1.2", "--high", "1.1"], "low"),
    (["geometry", "cube4", "--d", "6", "--save", "out.txt"], "--save"),
    (["geometry", "cube4", "--d", "6", "--save", "{dir}/x.npz/"], "--save"),
    (["geometry", "nonsense", "--d", "6"], "invalid choice"),
    # thresholds / advise
    (["thresholds", "cube4", "--d", "10,,20"], "--d"),
    (["thresholds", "cube4", "--d", "20:10:5"], "--d"),
    (["thresholds", "cube4", "--d", "10:20:0"], "--d"),
    (["thresholds", "cube4", "--d", "10", "--method", "mc", "--trials", "0"], "--trials"),
    (["thresholds", "cube4", "--d", "10", "--seed", "-1"], "--seed"),
    (["thresholds", "cube4", "--d", "10", "--plot", "curves.txt"], "--plot"),
    (["advise", "cube4", "--d", "10,20"], "--d"),
    (["advise", "cube4", "--d", "1"], "argument --d"),
    (["advise", "cube4", "--d", "10", "--trials", "-5", "--method", "mc"], "--trials"),
    # calibration: synth-target, calibrate, selfcal, and a rig for reconstruct / piv
    (["synth-target", "{dir}/missing.toml", "-o", "{dir}/t"], "missing.toml"),
    (["synth-target", TINY, "-o", "{dir}/t", "--target", "{dir}/nope.toml"], "nope.toml"),
    (["calibrate", "--target", "{dir}/nope.toml", "--images", "x/{camera}/{view}.tif",
      "--model", "pinhole", "-o", "{dir}/r.toml"], "argument --target"),
    (["calibrate", "--target", "{dir}/nope.toml", "--images", "x/{camera}/{view}.tif",
      "--model", "fisheye", "-o", "{dir}/r.toml"], "argument --model"),
    (["selfcal", "--case", TINY, "-o", "{dir}/r.toml", "--frames", "0"], "argument --frames"),
    (["selfcal", "--case", TINY, "-o", "{dir}/r.toml", "--bins", "5x5"], "argument --bins"),
    (["selfcal", "--case", TINY, "--rig", "{dir}/nope.toml", "-o", "{dir}/r.toml"],
     "argument --rig"),
    (["reconstruct", "--geometry", "cube4", "--d", "6", "--particles", "3", "--rig", "r.toml"],
     "argument --rig: only with --case"),
    (["reconstruct", "--case", TINY, "--rig", "{dir}/nope.toml"], "argument --rig"),
    (["piv", "--case", TINY, "-o", "{dir}/p", "--rig", "{dir}/nope.toml"], "argument --rig"),
    # reconstruct, lattice
    (["reconstruct", "--geometry", "cube4", "--d", "6"], "--particles"),
    (["reconstruct", "--geometry", "cube4", "--d", "6", "--particles", "x"], "--particles"),
    (["reconstruct", "--geometry", "cube4", "--d", "6", "--particles", "-2"],
     "argument --particles"),
    (["reconstruct", "--geometry", "cube4", "--d", "6", "--particles", "10000"],
     "argument --particles"),
    (["reconstruct", "--geometry", "cube4", "--d", "6", "--particles", "5", "--seed", "-1"],
     "--seed"),
    (["reconstruct", "--geometry", "cube4", "--d", "6", "--particles", "5", "--sweeps", "3"],
     "--sweeps"),
    (["reconstruct", "--geometry", "cube4", "--d", "6", "--particles", "5", "--method", "mart",
      "--sweeps", "0"], "--sweeps"),
    (["reconstruct", "--geometry", "cube4", "--d", "6", "--particles", "5",
      "--exact-tol", "-1"], "exact"),
    # reconstruct, camera case
    (["reconstruct", "--case", "missing.toml"], "missing.toml"),
    (["reconstruct", "--case", "{dir}"], "directory"),
    (["reconstruct", "--case", "{binary}"], "binary.toml"),
    (["reconstruct", "--case", TINY, "--perturbed"], "--perturbed"),
    (["reconstruct", "--case", TINY, "--intensity", "uniform"], "--intensity"),
    (["reconstruct", "--case", TINY, "--d", "6"], "--d"),
    (["reconstruct", "--case", TINY, "--seed", "4"], "--seed"),
    # synth
    (["synth", "missing.toml", "-o", "out"], "missing.toml"),
    (["synth", "{dir}", "-o", "out"], "directory"),
    (["synth", "{binary}", "-o", "out"], "binary.toml"),
    (["synth", TINY, "-o", "out", "--seed", "-4"], "--seed"),
    (["synth", TINY, "-o", ""], "--out"),
    # phase, phase-plot
    (["phase", "cube4", "--d", "0", "--rho", "1:2:1", "--trials", "1", "--store", "s.sqlite"],
     "--d"),
    (["phase", "cube4", "--d", "6", "--rho", "1:2:0", "--trials", "1", "--store", "s.sqlite"],
     "--rho"),
    (["phase", "cube4", "--d", "6", "--rho", "a:b:c", "--trials", "1", "--store", "s.sqlite"],
     "--rho"),
    (["phase", "cube4", "--d", "6", "--rho", "1:2:1", "--trials", "0", "--store", "s.sqlite"],
     "trials"),
    (["phase", "cube4", "--d", "6", "--rho", "1:2:1", "--trials", "1", "--methods", "art",
      "--store", "s.sqlite"], "art"),
    (["phase", "cube4", "--d", "6", "--rho", "1:2:1", "--trials", "1", "--workers", "0",
      "--store", "s.sqlite"], "--workers"),
    (["phase", "cube4", "--d", "6", "--rho", "1:2:1", "--trials", "1", "--store", "{dir}"],
     "directory"),
    (["phase", "cube4", "--d", "6", "--rho", "1:2:1", "--trials", "1", "--store",
      "nofolder/s.sqlite"], "nofolder"),
    (["phase", "cube4", "--d", "6", "--rho", "1:2:1", "--trials", "1", "--store", "{text}"],
     "notes.sqlite"),
    (["phase-plot", "missing.sqlite", "-o", "x.png"], "missing.sqlite"),
    (["phase-plot", "{text}", "-o", "x.png"], "notes.sqlite"),
    (["phase-plot", "{dir}", "-o", "x.png"], "directory"),
    # reproduce
    (["reproduce", "fig7"], "fig7"),
    (["reproduce", "fig4", "--workers", "0"], "--workers"),
    (["reproduce", "fig4", "--redraw", "-o", "{dir}"], "no summary"),
    (["reproduce", "fig4", "--redraw", "--quick", "-o", "{dir}"], "--redraw"),
    (["reproduce", "fig4", "-o", "{text}"], "not a folder"),
    # compare
    (["compare", "cube4", "--d", "6", "--particles", "5,,6", "--trials", "1"], "--particles"),
    (["compare", "cube4", "--d", "6", "--particles", "5", "--trials", "0"], "trials"),
    (["compare", "cube4", "--d", "6", "--particles", "5", "--trials", "1", "--methods", "x"],
     "x"),
    # render
    (["render", "missing.npz", "-o", "x.png"], "missing.npz"),
    (["render", "{dir}", "-o", "x.png"], "directory"),
    (["render", "{binary}", "-o", "x.png"], "binary.toml"),
    (["render", TINY, "-o", "x.jpg"], "--out"),
    (["render", TINY, "-o", "x.png", "--size", "0x10"], "--size"),
    # piv
    (["piv", "--case", "missing.toml", "-o", "p"], "missing.toml"),
    (["piv", "--case", TINY, "-o", "p", "--window", "0"], "--window"),
    (["piv", "--case", TINY, "-o", "p", "--window", "-16"], "--window"),
    (["piv", "--case", TINY, "-o", "p", "--overlap", "1.5"], "--overlap"),
    (["piv", "--case", TINY, "-o", "p", "--passes", "0"], "--passes"),
    (["piv", "--case", TINY, "-o", "p", "--sweep-ppp", "0.1,,0.2"], "--sweep-ppp"),
    # recorded images: reconstruct --images, piv --volumes, synth-recording
    (["reconstruct", "--images", IMAGES, "--volume", BOX, "--voxel", "0.1mm", "-o", "v.zarr"],
     "argument --rig: required"),
    (["reconstruct", "--rig", "r.toml", "--images", IMAGES, "--voxel", "0.1mm", "-o", "v.zarr"],
     "argument --volume: required"),
    (["reconstruct", "--rig", "r.toml", "--images", IMAGES, "--volume", BOX, "-o", "v.zarr"],
     "argument --voxel: required"),
    (["reconstruct", "--rig", "r.toml", "--images", IMAGES, "--volume", BOX, "--voxel", "0.1mm"],
     "argument -o/--out: required"),
    ([*RECORDED[:5], "--volume", "1 0 0 1 0 1 mm", *RECORDED[7:]], "argument --volume"),
    ([*RECORDED[:5], "--volume", "0 1 0 1 mm", *RECORDED[7:]], "argument --volume"),
    ([*RECORDED, "--voxel", "0.1"], "argument --voxel"),
    ([*RECORDED, "--voxel", "-1mm"], "argument --voxel"),
    ([*RECORDED, "--voxel", "1 deg"], "argument --voxel"),
    ([*RECORDED, "--dt", "0ms"], "argument --dt"),
    ([*RECORDED, "--dt", "5 mm"], "argument --dt"),
    ([*RECORDED, "--subtract-minimum", "sliding:1"], "--subtract-minimum"),
    ([*RECORDED, "--subtract-minimum", "median"], "--subtract-minimum"),
    ([*RECORDED, "--smooth", "abc"], "argument --smooth"),
    ([*RECORDED, "--threshold", "-3"], "argument --threshold"),
    ([*RECORDED, "--local-background", "1"], "argument --local-background"),
    ([*RECORDED, "--workers", "-1"], "argument --workers"),
    ([*RECORDED, "--workers", "2", "--scheduler", "tcp://127.0.0.1:1"], "argument --workers"),
    ([*RECORDED, "--projector", "full"], "argument --projector"),
    ([*RECORDED, "--method", "smart", "--sweeps", "0"], "--sweeps"),
    ([*RECORDED, "--case", TINY], "argument --case: not with --images"),
    ([*RECORDED, "--write-truth"], "argument --write-truth"),
    ([*RECORDED], "argument --rig"),  # r.toml does not exist
    (["reconstruct", "--case", TINY, "--volume", BOX], "argument --volume: only with --images"),
    (["reconstruct", "--case", TINY, "--workers", "2"], "argument --workers: only with"),
    (["reconstruct", "--config", "{dir}/nope.toml"], "argument --config"),
    (["reconstruct", "--config", "{binary}"], "argument --config"),
    (["piv", "--volumes", "{dir}/nope.zarr", "-o", "v.zarr"], "argument --volumes"),
    (["piv", "--volumes", "{dir}", "-o", "v.zarr"], "argument --volumes"),
    (["piv", "--volumes", "v.zarr", "--case", TINY, "-o", "x"], "argument --case: not with"),
    (["piv", "-o", "x"], "argument --case: required"),
    (["piv", "--case", TINY, "-o", "p", "--pairs", "0,1"], "argument --pairs: only with"),
    (["piv", "--case", TINY, "-o", "p", "--figures", "f"], "argument --figures: only with"),
    (["piv", "--volumes", "v.zarr", "-o", "x", "--rig", "r.toml"], "argument --rig: only with"),
    (["synth-recording", TINY, "--frames", "1", "-o", "{dir}/run", "--truth", "{dir}/t"],
     "--frames"),
    (["synth-recording", TINY, "--frames", "2", "-o", "{dir}/run", "--truth", "{dir}/run"],
     "--truth"),
    (["synth-recording", "{dir}/missing.toml", "--frames", "2", "-o", "{dir}/r", "--truth",
      "{dir}/t"], "missing.toml"),
    (["piv", "--case", TINY, "-o", ""], "--out"),
    # demo and the top level
    (["demo", "-o", ""], "--out"),
    (["nonsense"], "invalid choice"),
    ([], "required"),
    # issue 16 part G: advise --measure
    (["advise", "cube4", "--d", "10", "--measure", "--trials", "1"], "--trials"),
    (["advise", "cube4", "--d", "10", "--measure", "--trials", "0"], "--trials"),
    (["advise", "cube4", "--d", "1", "--measure"], "argument --d"),
    (["advise", "cube4", "--d", "10", "--measure", "--seed", "-1"], "--seed"),
    (["advise", "cube4", "--d", "10", "--measure", "--workers", "0"], "--workers"),
    (["advise", "cube4", "--d", "10", "--plot", "m.png"], "argument --plot"),
    (["advise", "cube4", "--d", "10", "--measure", "--plot", "m.txt"], "--plot"),
    (["advise", "--case", TINY, "--plot", "m.png"], "argument --plot"),
    # issue 17: psf
    (["psf", "--rig", "none.toml", "--images", IMAGES, "-o", "r.toml"], "--rig"),
    (["psf", "--rig", "r.toml", "--images", IMAGES, "--regions", "3", "-o", "r.toml"],
     "--regions"),
    (["psf", "--rig", "r.toml", "--images", IMAGES, "-o", "r.txt"], "-o/--out"),
    (["psf", "--rig", "r.toml", "--images", IMAGES, "--isolation", "0", "-o", "r.toml"],
     "--isolation"),
    # issue 16: advise --case
    (["advise", "--case", TINY, "--require", "Q<=0.5"], "argument --require"),
    (["advise", "--case", TINY, "--require", "foo>=1"], "argument --require"),
    (["advise", "--case", TINY, "--ppp", "0.1"], "argument --ppp"),
    (["advise", "--case", TINY, "--ppp", "0.2:0.1:0.01"], "argument --ppp"),
    (["advise", "--case", TINY, "--trials", "1"], "argument --trials"),
    (["advise", "--case", TINY, "--refine", "-1"], "argument --refine"),
    (["advise", "--case", TINY, "--method", "mc"], "argument --method"),
    (["advise", "--case", TINY, "--d", "10"], "argument --d"),
    (["advise", "--case", TINY, "--measure"], "argument --measure"),
    (["advise", "cube4", "--d", "10", "--ppp", "0.1,0.2"], "argument --ppp"),
    (["advise"], "argument NAME"),
    (["advise", "--case", TINY, "--store", "{dir}"], "argument --store"),
    (["advise", "--case", TINY, "--store", "{dir}"], "is a directory, not a store file"),
    (["advise", "--case", TINY, "--require", "piv<=0.5"], "argument --require"),
    (["advise", "--case", TINY, "--overwrite"], "argument --overwrite"),
    (["advise", "--case", TINY, "--workers", "2", "--scheduler", "tcp://127.0.0.1:1"],
     "argument --workers"),
]


def _fill(argv: list[str], tmp: Path) -> list[str]:
    folder = tmp / "a-folder"
    folder.mkdir(exist_ok=True)
    subs = {"{dir}": str(folder), "{binary}": _binary_case(tmp), "{text}": _text_store(tmp)}
    out = []
    for a in argv:
        for key, value in subs.items():
            a = a.replace(key, value)
        out.append(a)
    return out


@pytest.mark.parametrize("argv,needle", CASES, ids=[" ".join(a) or "(none)" for a, _ in CASES])
def test_bad_input(argv, needle, tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    before = set(os.listdir(tmp_path))
    code = main(_fill(argv, tmp_path))
    captured = capsys.readouterr()
    assert code == 2, captured.err
    assert captured.out == ""
    lines = captured.err.splitlines()
    assert len(lines) == 1, captured.err
    assert lines[0].startswith("tomorecon: error: ")
    assert needle in lines[0], lines[0]
    assert "Traceback" not in captured.err
    # nothing was written by a refused command (beyond the fixtures made here)
    made = set(os.listdir(tmp_path)) - before - {"a-folder", "binary.toml", "notes.sqlite"}
    assert not made, made


def test_the_list_covers_every_command():
    from tomorecon.cli import build_parser

    parser = build_parser()
    sub = next(a for a in parser._actions if a.dest == "command")
    commands = set(sub.choices)
    tried = {argv[0] for argv, _ in CASES if argv}
    assert commands <= tried, commands - tried
