"""The files of a method comparison: CSV, Markdown, a figure and the manifest."""

from __future__ import annotations

import csv
from collections.abc import Sequence
from pathlib import Path

from tomorecon.io.output_set import OutputSet
from tomorecon.pipeline.compare import COLUMNS, ComparisonRow
from tomorecon.theory.evidence import Q_DEFINITION


def write_comparison(rows: Sequence[ComparisonRow], out_dir: str | Path, title: str, *,
                     overwrite: bool = False) -> dict:
    """``compare.md``, ``compare.csv``, ``compare.png`` and ``manifest.json`` as one set.

    ``out_dir`` is written whole or not at all
    (:class:`tomorecon.io.output_set.OutputSet`): it may be absent, empty or an
    earlier comparison, which is replaced whole; anything else needs
    ``overwrite``. Returns the final paths (``markdown``, ``csv``, ``figure``,
    ``manifest``) and ``table``, the Markdown rows.
    """
    with OutputSet(out_dir, "compare", overwrite=overwrite) as out:
        files = _write_files(rows, out.dir, title)
        out.manifest["title"] = title
    done = {k: out.final(v) if isinstance(v, Path) else v for k, v in files.items()}
    done["manifest"] = out.final()
    return done


def _write_files(rows: Sequence[ComparisonRow], out: Path, title: str) -> dict:
    with open(out / "compare.csv", "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(COLUMNS)
        for r in rows:
            w.writerow([r.method, r.particles, r.trials, f"{r.exact_rate:.4f}",
                        f"{r.quality:.6f}", f"{r.ghosts:.3f}", f"{r.missed:.3f}",
                        f"{r.seconds:.5f}"])
    md = [f"# {title}", "",
          "| method | particles | trials | exact recovery | Q | ghost cells | missed | seconds |",
          "|---|---|---|---|---|---|---|---|"]
    md += [f"| {r.method} | {r.particles} | {r.trials} | {r.exact_rate:.2f} | {r.quality:.4f} | "
           f"{r.ghosts:.1f} | {r.missed:.1f} | {r.seconds:.4f} |" for r in rows]
    md += ["", f"{Q_DEFINITION}. Evidence: ground truth (each instance against its particles)."]
    (out / "compare.md").write_text("\n".join(md) + "\n")
    from tomorecon.viz.figures import plot_comparison

    plot_comparison(rows, out / "compare.png", title=title)
    return {"markdown": out / "compare.md", "csv": out / "compare.csv",
            "figure": out / "compare.png", "table": "\n".join(md[2:])}
