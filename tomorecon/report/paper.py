"""``tomorecon reproduce``: run one of the paper's experiments, keep its summary, draw it.

For a figure ``NAME`` (:data:`tomorecon.pipeline.paper.FIGURE_NAMES`) and an
output folder ``OUT``:

* the raw results go to ``OUT/stores/NAME/`` (SQLite phase stores, one per
  sweep, or one JSON file per bisection); a rerun of the same command skips
  what is stored there, so an interrupted run resumes;
* the summary goes to ``OUT/NAME/NAME.csv``: per sweep, d and k the trials,
  successes and 95 % Wilson intervals (for the transitions, one row per
  bisection and ``transitions_points.csv`` with every evaluated k);
* ``OUT/NAME/NAME.json`` records the command, the seed, the scale, the
  seconds each part took and the versions;
* the figure (``NAME.png``; the transitions draw ``transitions_cube.png`` and
  ``transitions_square.png``) and ``findings.md`` are drawn from the CSV
  alone, so :func:`redraw` redraws them without rerunning anything.

``OUT/NAME`` is written whole or not at all: into a hidden folder beside it,
swapped in when every file is there (as every output folder of tomorecon,
:class:`~tomorecon.io.output_set.AtomicFolder`). It is replaced whole, so a
folder holding files it did not write is refused before any work starts.
"""

from __future__ import annotations

import csv
import json
import math
import os
import platform
import time
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path

from tomorecon.core.errors import TomoreconError
from tomorecon.io.writers import atomic_path
from tomorecon.pipeline.paper import (
    FULL_SCALE,
    SEED,
    Sweep,
    check_figure,
    fig5_rows,
    figure_sweeps,
    run_transitions,
    transition_tasks,
)

#: Columns of a phase figure's summary CSV.
PHASE_COLUMNS = ("sweep", "geometry", "n_cameras", "matrix", "d", "rho", "k", "trials",
                 "unique", "p_unique", "p_unique_low", "p_unique_high",
                 "unique_box", "p_unique_box", "p_unique_box_low", "p_unique_box_high",
                 "full_rank", "p_full_rank", "p_full_rank_low", "p_full_rank_high",
                 "m_red", "n_red", "ratio", "seconds")
FIG5_COLUMNS = ("geometry", "n_cameras", "d", "k", "k_over_d", "trials", "m_red", "n_red",
                "ratio", "ratio_std", "ratio_of_means")
TRANSITION_COLUMNS = ("key", "geometry", "n_cameras", "d", "matrix", "k50", "k_low", "k_high",
                      "rho50", "n_instances", "seconds", "tilde_k_delta", "k_crit", "k_opt",
                      "k_inv_delta", "k_two_over_l")
POINT_COLUMNS = ("key", "geometry", "n_cameras", "d", "matrix", "k", "trials", "successes",
                 "p", "p_low", "p_high")


def summarize_sweep(sweep: Sweep, rows: Sequence[dict]) -> list[dict]:
    """One summary row per (d, rho) of a sweep's stored rows, with Wilson intervals."""
    from tomorecon.metrics.phase import wilson_interval

    spec = sweep.spec
    groups: dict[tuple[int, int], list[dict]] = {}
    for r in rows:
        groups.setdefault((r["d"], r["rho_index"]), []).append(r)
    out = []
    for (d, i), rs in sorted(groups.items()):
        row = {"sweep": sweep.label, "geometry": spec.name,
               "n_cameras": spec.n_cameras or {"cube4": 4}.get(spec.name, 3),
               "matrix": "perturbed" if spec.perturbed else "plain", "d": d,
               "rho": spec.rhos[i], "k": rs[0]["k"], "trials": len(rs)}
        for field, key in (("unique", "unique_orthant"), ("unique_box", "unique_box"),
                           ("full_rank", "full_rank")):
            vals = [int(r[key]) for r in rs if r.get(key) is not None]
            if vals:
                s = sum(vals)
                lo, hi = wilson_interval(s, len(vals))
                row.update({field: s, f"p_{field}": s / len(vals), f"p_{field}_low": lo,
                            f"p_{field}_high": hi})
            else:
                row.update({field: "", f"p_{field}": "", f"p_{field}_low": "",
                            f"p_{field}_high": ""})
        row["m_red"] = sum(r["m_red"] for r in rs) / len(rs)
        row["n_red"] = sum(r["n_red"] for r in rs) / len(rs)
        ratios = [r["m_red"] / r["n_red"] for r in rs if r["n_red"]]
        row["ratio"] = sum(ratios) / len(ratios) if ratios else ""
        row["seconds"] = sum(r["seconds"] for r in rs) / len(rs)
        out.append(row)
    return out


def _fmt(value: object) -> object:
    if isinstance(value, float):
        return "" if math.isnan(value) else f"{value:.6g}"
    return "" if value is None else value


def write_csv(path: Path, columns: Sequence[str], rows: Sequence[dict]) -> Path:
    """Rows as CSV with these columns, written whole or not at all."""
    with atomic_path(path) as tmp, open(tmp, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(columns)
        for r in rows:
            w.writerow([_fmt(r.get(c)) for c in columns])
    return path


def read_csv(path: str | Path) -> list[dict]:
    """A summary CSV back: numbers as int or float, empty cells as None."""
    path = Path(path)
    if not path.is_file():
        raise TomoreconError(f"no summary at {str(path)!r}: run the figure first")

    def value(text: str) -> object:
        if text == "":
            return None
        for kind in (int, float):
            try:
                return kind(text)
            except ValueError:
                pass
        return text

    with open(path, newline="") as fh:
        return [{k: value(v) for k, v in row.items()} for row in csv.DictReader(fh)]


def _write_json(path: Path, data: dict) -> None:
    with atomic_path(path) as tmp:
        tmp.write_text(json.dumps(data, indent=2, sort_keys=True) + "\n")


def _versions() -> dict:
    from importlib.metadata import PackageNotFoundError, version

    out = {"python": platform.python_version()}
    for pkg in ("tomorecon", "numpy", "scipy", "highspy"):
        try:
            out[pkg] = version(pkg)
        except PackageNotFoundError:  # pragma: no cover - a source tree without metadata
            out[pkg] = "unknown"
    return out


def reproduce(name: str, out: str | Path, *, quick: bool = False, scheduler: str | None = None,
              n_workers: int | None = None, command: str = "") -> dict:
    """Run (or resume) figure ``name`` into ``out``; write its summary, provenance and picture.

    Returns the provenance record (also written as ``NAME.json``).
    """
    from tomorecon.io.phase_store import PhaseStore
    from tomorecon.pipeline.phase import check_sweep, check_sweep_memory, run_phase

    check_figure(name)
    out = Path(out)
    folder, stores = out / name, out / "stores" / name
    check_figure_folder(name, folder)  # before any work: a folder we may not replace
    stores.mkdir(parents=True, exist_ok=True)
    tables: dict[str, tuple[Sequence[str], list[dict]]] = {}  # file -> (columns, rows)
    t0 = time.perf_counter()
    info: dict = {"figure": name, "scale": "quick" if quick else "full", "seed": SEED,
                  "command": command, "paper": FULL_SCALE[name][0],
                  "this run": FULL_SCALE[name][1] if not quick else "quick (CI) mode",
                  "machine": f"{platform.machine()}, {_cores()} cores",
                  "workers": n_workers, "scheduler": scheduler, "parts": {}}
    if name == "fig5":
        t = time.perf_counter()
        rows = fig5_rows(quick)
        tables["fig5.csv"] = (FIG5_COLUMNS, rows)
        info["parts"]["monte carlo"] = {"seconds": round(time.perf_counter() - t, 1),
                                        "points": len(rows)}
    elif name == "transitions":
        done = {p.stem for p in stores.glob("*.json")}
        tasks = transition_tasks(quick)

        def keep(row: dict) -> None:
            _write_json(stores / f"{row['key']}.json", row)

        with _cluster(scheduler, n_workers, local=len(tasks) > len(done)) as address:
            errors = run_transitions(tasks, done, keep, scheduler=address, n_workers=n_workers)
        if errors:
            raise TomoreconError(f"{len(errors)} bisection(s) failed (the others are kept in "
                                 f"{stores}; run again to retry): {errors[0]}")
        keys = {t.key for t in tasks}
        rows = [json.loads(p.read_text()) for p in sorted(stores.glob("*.json"))
                if p.stem in keys]
        tables.update(_transition_tables(rows))
        for r in rows:
            info["parts"][r["key"]] = {"seconds": r["seconds"], "instances": r["n_instances"]}
    else:
        summary = []
        sweeps = figure_sweeps(name, quick)
        for sweep in sweeps:  # every sweep checked before any starts
            check_sweep(sweep.spec)
            check_sweep_memory(sweep.spec, scheduler, n_workers, None)
        with _cluster(scheduler, n_workers) as address:  # one cluster for all the sweeps
            for sweep in sweeps:
                with PhaseStore(stores / f"{sweep.label}.sqlite", label="store") as store:
                    report = run_phase(sweep.spec, store, scheduler=address,
                                       n_workers=n_workers)
                    rows = store.rows()
                if report.interrupted:
                    raise KeyboardInterrupt
                if report.errors:
                    raise TomoreconError(f"sweep {sweep.label}: {len(report.errors)} "
                                         f"instance(s) failed ({report.errors[0]}); run the "
                                         f"same command again to retry them")
                summary += summarize_sweep(sweep, rows)
                info["parts"][sweep.label] = {
                    "seconds computed now": round(report.seconds, 1),
                    "instances computed now": report.computed,
                    "instance seconds (sum, as stored)": round(sum(r["seconds"] for r in rows),
                                                               1),
                    "instances": len(rows), "spec": json.loads(sweep.spec.to_json())}
        tables[f"{name}.csv"] = (PHASE_COLUMNS, summary)
    info["seconds"] = round(time.perf_counter() - t0, 1)
    info["versions"] = _versions()

    def fill(tmp: Path) -> None:
        for fname, (columns, rows) in tables.items():
            write_csv(tmp / fname, columns, rows)
        _write_json(tmp / f"{name}.json", info)

    _publish(name, folder, fill)
    return info


@contextmanager
def _cluster(scheduler: str | None, n_workers: int | None, local: bool = True
             ) -> Iterator[str | None]:
    """The scheduler address every part of a figure runs on: ``scheduler``, or that of
    one local cluster started here for all of them (not one per sweep)."""
    if scheduler is not None or not local:
        yield scheduler
        return
    from tomorecon.pipeline.cluster import dask_client

    with dask_client(None, n_workers or _cores()) as client:
        yield client.scheduler_info()["address"]


def _cores() -> int:
    import os

    return os.cpu_count() or 1


def _transition_tables(rows: Sequence[dict]) -> dict:
    from tomorecon.metrics.phase import wilson_interval

    rows = sorted(rows, key=lambda r: (r["geometry"], r["n_cameras"], r["matrix"], r["d"]))
    points = []
    for r in rows:
        for k, n, s in r["points"]:
            lo, hi = wilson_interval(s, n)
            points.append({c: r[c] for c in ("key", "geometry", "n_cameras", "d", "matrix")}
                          | {"k": k, "trials": n, "successes": s, "p": s / n, "p_low": lo,
                             "p_high": hi})
    return {"transitions.csv": (TRANSITION_COLUMNS, rows),
            "transitions_points.csv": (POINT_COLUMNS, points)}


def figure_files(name: str) -> tuple[str, ...]:
    """The picture files a figure draws, in its folder."""
    check_figure(name)
    if name == "transitions":
        return ("transitions_cube.png", "transitions_square.png")
    return (f"{name}.png",)


def data_files(name: str) -> tuple[str, ...]:
    """The files a figure's picture is drawn from: its summary CSV(s) and its JSON."""
    check_figure(name)
    if name == "transitions":
        return ("transitions.csv", "transitions_points.csv", "transitions.json")
    return (f"{name}.csv", f"{name}.json")


def check_figure_folder(name: str, folder: Path) -> None:
    """Refuse to replace ``OUT/NAME`` when it holds anything ``reproduce`` did not write.

    The folder is replaced whole (:func:`_publish`), so a file of the user's in
    it would be lost.
    """
    if not os.path.lexists(folder):
        return
    if not folder.is_dir() or folder.is_symlink():
        raise TomoreconError(f"{str(folder)!r} is not a folder tomorecon reproduce wrote")
    ours = {*data_files(name), *figure_files(name), "findings.md"}
    foreign = sorted(p.name for p in folder.iterdir() if p.name not in ours)
    if foreign:
        raise TomoreconError(
            f"{str(folder)!r} holds files tomorecon reproduce did not write "
            f"({', '.join(foreign[:3])}{', ...' if len(foreign) > 3 else ''}); the figure "
            f"replaces the folder whole: move them, or choose another -o")


def _publish(name: str, folder: Path, fill) -> None:
    """Write a figure's folder whole or not at all: ``fill(tmp)`` writes its data files into
    a hidden folder, the picture and findings are drawn there from them, and the folder is
    swapped in (:class:`~tomorecon.io.output_set.AtomicFolder`)."""
    from tomorecon.io.output_set import AtomicFolder

    target = folder.resolve()
    with AtomicFolder(target, lambda: check_figure_folder(name, target),
                      changed=f"{str(folder)!r} changed while the figure was written") as tmp:
        fill(tmp)
        _draw(name, tmp)


def redraw(name: str, out: str | Path) -> list[Path]:
    """Draw figure ``name`` again from the data files in ``out/NAME/`` (nothing is rerun).

    The folder is replaced whole, as by :func:`reproduce`.
    """
    import shutil

    check_figure(name)
    folder = Path(out) / name
    for f in data_files(name):
        if f.endswith(".csv") and not (folder / f).is_file():
            raise TomoreconError(f"no summary at {str(folder / f)!r}: run the figure first")
    check_figure_folder(name, folder)

    def fill(tmp: Path) -> None:
        for f in data_files(name):
            if (folder / f).is_file():
                shutil.copyfile(folder / f, tmp / f)

    _publish(name, folder, fill)
    return [folder / f for f in figure_files(name)]


def _draw(name: str, folder: Path) -> None:
    """The picture(s) and ``findings.md`` of a figure, from the data files in ``folder``."""
    from tomorecon.viz import paper_figures as pf

    info_path = folder / f"{name}.json"
    info = json.loads(info_path.read_text()) if info_path.is_file() else {}
    note = (f"{info.get('scale', '?')} run, seed {info.get('seed', SEED)}, "
            f"{info.get('seconds', '?')} s")
    write_findings(name, folder)
    if name == "transitions":
        rows = read_csv(folder / "transitions.csv")
        points = read_csv(folder / "transitions_points.csv")
        for fname, draw in zip(figure_files(name), (pf.plot_transitions_cube,
                                                    pf.plot_transitions_square), strict=True):
            draw(rows, points, folder / fname, note=note)
        return
    rows = read_csv(folder / f"{name}.csv")
    draw = {"fig4": pf.plot_fig4, "fig5": pf.plot_fig5, "fig8": pf.plot_fig8,
            "fig9": pf.plot_fig9, "fig10": pf.plot_fig10}[name]
    if name == "fig5":
        from tomorecon.pipeline.paper import fig5_wide_ds

        draw(rows, folder / "fig5.png", note=note,
             wide_ds=fig5_wide_ds(info.get("scale") == "quick"))
    else:
        draw(rows, folder / f"{name}.png", note=note)


# ---------------------------------------------------------------------------------------
# Findings: the numbers docs/paper.md quotes, computed from the summary CSV alone

THEORY_KEYS = ("k_delta", "tilde_k_delta", "k_crit", "k_opt", "k_inv_delta", "k_two_over_l")


def crossing(ks: Sequence[float], ps: Sequence[float], weights: Sequence[float],
             level: float = 0.5) -> float | None:
    """The k at which the decreasing (isotonic) fit of ``ps`` first falls below ``level``.

    Linear interpolation between the two points around the fall; None when the
    fit never starts at or above the level and falls below it.
    """
    import numpy as np

    from tomorecon.metrics.phase import monotone_fit

    order = np.argsort(ks)
    k = np.asarray(ks, dtype=float)[order]
    fit = monotone_fit(np.asarray(ps, dtype=float)[order],
                       np.asarray(weights, dtype=float)[order], increasing=False)
    for i in range(1, k.size):
        if fit[i - 1] >= level > fit[i]:
            return float(k[i - 1] + (fit[i - 1] - level) / (fit[i - 1] - fit[i])
                         * (k[i] - k[i - 1]))
    return None


def phase_crossings(rows: Sequence[dict]) -> list[dict]:
    """Per (geometry, cameras, matrix, d): where each probability falls through 1/2 (and the
    box's through 0.9 and 0.1), beside the theory's critical sparsities."""
    from tomorecon.viz.paper_figures import theory

    groups: dict[tuple, list[dict]] = {}
    for r in rows:
        groups.setdefault((r["geometry"], r["n_cameras"], r["matrix"], r["d"]), []).append(r)
    out = []
    for (name, cams, matrix, d), rs in sorted(groups.items()):
        merged: dict[int, list[int]] = {}  # coarse and fine sweeps of one matrix pooled per k
        for field in ("unique", "unique_box", "full_rank"):
            for r in rs:
                if r[field] is not None:
                    merged.setdefault((field, r["k"]), [0, 0])
                    merged[(field, r["k"])][0] += r[field]
                    merged[(field, r["k"])][1] += r["trials"]
        entry = {"geometry": name, "n_cameras": cams, "matrix": matrix, "d": d,
                 "trials": f"{min(r['trials'] for r in rs)}-{max(r['trials'] for r in rs)}"}
        for field in ("unique", "unique_box", "full_rank"):
            pts = sorted((k, s / n, n) for (f, k), (s, n) in merged.items() if f == field)
            if not pts:
                continue
            ks, ps, ws = zip(*pts, strict=True)
            entry[f"k50_{field}"] = crossing(ks, ps, ws, 0.5)
            if field in ("unique_box", "full_rank"):
                entry[f"k90_{field}"] = crossing(ks, ps, ws, 0.9)
                entry[f"k10_{field}"] = crossing(ks, ps, ws, 0.1)
        entry.update(theory(name, d, cams if name == "square" else None))
        out.append(entry)
    return out


def fig5_crossings(rows: Sequence[dict]) -> list[dict]:
    """Per d: the k at which the Monte-Carlo mean m_red/n_red crosses each criterion's level,
    beside the analytic value of that criterion."""
    from tomorecon.theory.critical import threshold_levels
    from tomorecon.viz.paper_figures import theory

    levels = threshold_levels(3)
    out = []
    for d in sorted({r["d"] for r in rows}):
        pts = sorted((r["k"], r["ratio"]) for r in rows if r["d"] == d)
        ks = [p[0] for p in pts]
        entry = {"d": d}
        t = theory("hexagon3", d)
        for key in ("k_delta", "k_crit", "k_inv_delta", "k_opt"):
            ps = [p[1] / (2 * levels[key]) for p in pts]  # the ratio falls; level -> 1/2
            entry[f"mc_{key}"] = crossing(ks, [min(1.0, p) for p in ps], [1] * len(ps), 0.5)
            entry[key] = t[key]
        out.append(entry)
    return out


def _cell(v: object, digits: int = 0) -> str:
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return "-"
    if isinstance(v, float):
        return f"{v:.{digits}f}"
    return str(v)


def findings_markdown(name: str, folder: str | Path) -> str:
    """The findings table of figure ``name`` as Markdown, from the CSV in ``folder``."""
    folder = Path(folder)
    if name == "fig5":
        rows = fig5_crossings(read_csv(folder / "fig5.csv"))
        head = ("| d | " + " | ".join(f"{k} (Monte Carlo / formula)" for k in
                                      ("k_delta", "k_crit", "k_1/delta", "k_opt")) + " |")
        lines = [head, "|" + "---|" * 5]
        for r in rows:
            cells = [f"{_cell(r['mc_' + k], 1)} / {_cell(r[k], 1)}"
                     for k in ("k_delta", "k_crit", "k_inv_delta", "k_opt")]
            lines.append(f"| {r['d']} | " + " | ".join(cells) + " |")
        return "\n".join(lines) + "\n"
    if name == "transitions":
        rows = read_csv(folder / "transitions.csv")
        lines = ["| geometry | cameras | matrix | d | k50 [interval] | k50/d^(D-1) | "
                 "k_crit | k_opt | k_1/delta | k_2/l | instances | seconds |",
                 "|" + "---|" * 12]
        for r in rows:
            s = r["d"] ** (2 if r["geometry"] == "cube4" else 1)
            lines.append(
                f"| {r['geometry']} | {r['n_cameras']} | {r['matrix']} | {r['d']} | "
                f"{_cell(r['k50'], 1)} [{_cell(r['k_low'])}, {_cell(r['k_high'])}] | "
                f"{_cell(None if r['k50'] is None else r['k50'] / s, 3)} | "
                f"{_cell(r['k_crit'], 1)} | {_cell(r['k_opt'], 1)} | "
                f"{_cell(r['k_inv_delta'], 1)} | {_cell(r['k_two_over_l'], 1)} | "
                f"{r['n_instances']} | {r['seconds']} |")
        return "\n".join(lines) + "\n"
    rows = phase_crossings(read_csv(folder / f"{name}.csv"))
    lines = ["| matrix | d | trials | k50 orthant | k50 box | box 90 % -> 10 % | k50 full rank | "
             "full rank 90 % -> 10 % | k_delta | tilde k_delta | k_crit | k_opt | k_1/delta | "
             "k_2/l |", "|" + "---|" * 14]
    for r in rows:
        lines.append(
            f"| {r['matrix']} | {r['d']} | {r['trials']} | {_cell(r.get('k50_unique'))} | "
            f"{_cell(r.get('k50_unique_box'))} | {_cell(r.get('k90_unique_box'))} -> "
            f"{_cell(r.get('k10_unique_box'))} | {_cell(r.get('k50_full_rank'))} | "
            f"{_cell(r.get('k90_full_rank'))} -> {_cell(r.get('k10_full_rank'))} | "
            + " | ".join(_cell(r[k]) for k in THEORY_KEYS) + " |")
    return "\n".join(lines) + "\n"


def write_findings(name: str, folder: str | Path) -> Path:
    """``findings.md`` of figure ``name`` in ``folder``, from the CSV there."""
    path = Path(folder) / "findings.md"
    text = (f"# {name}: measured crossings against the theory\n\nComputed from the summary CSV "
            f"by `tomorecon reproduce {name} --redraw` (k in particles; '-' where the "
            f"probability does not cross in the measured range or the criterion does not "
            f"exist).\n\n" + findings_markdown(name, folder))
    with atomic_path(path) as tmp:
        tmp.write_text(text)
    return path
