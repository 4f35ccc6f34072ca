"""The package's import rules, kept by CI rather than by memory.

Stage packages are listed in pipeline order; a package imports only packages
before it in :data:`ORDER`, with the exceptions of :data:`FORBIDDEN` (``io`` and
``viz`` never import ``pipeline``, ``report`` or each other). No name starting
with ``_`` (function, class or module) is imported from another package, and
each heavy dependency is imported in one module only, inside the function that
uses it.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

import tomorecon

ROOT = Path(tomorecon.__file__).parent

#: The stage packages in pipeline order: what everything uses first.
ORDER = ("core", "camera", "geometry", "projection", "preprocess", "theory", "solvers",
         "synthesis", "metrics", "piv", "pipeline", "io", "viz", "report", "cli")

#: Edges that the order alone would allow but the design forbids.
FORBIDDEN = {
    ("io", "pipeline"), ("io", "viz"),
    ("viz", "pipeline"), ("viz", "io"),
}

#: Where each heavy dependency may be imported (module paths under tomorecon/).
HEAVY = {
    "matplotlib": {"viz/figures.py", "viz/paper_figures.py", "viz/calibration_figures.py",
                   "viz/selfcal_figures.py", "viz/piv_figures.py", "viz/advice_figures.py"},
    "pyvista": {"viz/scene.py", "io/vtk.py"},
    "vtkmodules": {"io/vtk.py"},
    "vtk": {"io/vtk.py"},
    "highspy": {"solvers/_highs.py"},
    "dask": {"pipeline/cluster.py"},
    "distributed": {"pipeline/cluster.py"},
    "zarr": {"io/volume_store.py"},
    "numcodecs": {"io/volume_store.py"},
    "xarray": set(),
    "cv2": {"camera/pinhole.py", "io/writers.py"},
    "trimesh": {"geometry/volume.py"},
    "tomli_w": {"io/rig_files.py"},
    "numba": {"core/threads.py", "core/sparse_kernels.py", "projection/kernels.py"},
    "llvmlite": set(),
    "rich": {"cli/progress.py"},
    "tifffile": {"io/target_files.py", "io/frame_files.py", "io/recording_files.py"},
}

#: Compiled-kernel modules: they import numba at import time (its decorators
#: need it), so every other module imports them inside the function that uses them.
KERNELS = {"core/sparse_kernels.py", "projection/kernels.py"}


def allowed(src: str, dst: str) -> bool:
    """Whether package ``src`` may import package ``dst``."""
    if src == dst:
        return True
    if src not in ORDER or dst not in ORDER:
        return False
    return ORDER.index(dst) < ORDER.index(src) and (src, dst) not in FORBIDDEN


def _package(module: str) -> str | None:
    parts = module.split(".")
    return parts[1] if len(parts) > 1 and parts[0] == "tomorecon" else None


def import_edges(path: Path) -> list[tuple[str, str, str, int]]:
    """``(imported module, imported name or '', kind, line)`` of every tomorecon import."""
    tree = ast.parse(path.read_text(), filename=str(path))
    edges = []
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom):
            if node.level:
                raise AssertionError(f"{path}:{node.lineno}: relative import; "
                                     f"write the absolute tomorecon path")
            if node.module and node.module.split(".")[0] == "tomorecon":
                edges += [(node.module, a.name, "from", node.lineno) for a in node.names]
            elif node.module:
                edges.append((node.module, "", "external", node.lineno))
        elif isinstance(node, ast.Import):
            edges += [(a.name, "", "import" if a.name.startswith("tomorecon") else "external",
                       node.lineno) for a in node.names]
    return edges


def violations(src_pkg: str, where: str, edges) -> list[str]:
    """What breaks the rules among ``edges`` of one module of package ``src_pkg``."""
    out = []
    for module, name, kind, line in edges:
        if kind == "external":
            continue
        dst_pkg = _package(module)
        if dst_pkg is None:  # the top-level package itself: __version__ only
            if name != "__version__":
                out.append(f"{where}:{line}: imports {name!r} from the top-level package")
            continue
        if not allowed(src_pkg, dst_pkg):
            out.append(f"{where}:{line}: {src_pkg} imports {module} ({dst_pkg})")
        if dst_pkg != src_pkg:
            private = [p for p in [*module.split(".")[2:], name] if p.startswith("_")
                       and not p.startswith("__")]
            if private:
                out.append(f"{where}:{line}: private {'.'.join(private)} of {dst_pkg} "
                           f"imported from {src_pkg}")
    return out


def _modules():
    for path in sorted(ROOT.rglob("*.py")):
        rel = path.relative_to(ROOT)
        if len(rel.parts) == 1:
            continue  # tomorecon/__init__.py and __main__.py re-export and launch
        yield rel.parts[0], str(rel), path


def test_every_stage_package_is_in_the_order():
    packages = {p.name for p in ROOT.iterdir() if p.is_dir() and (p / "__init__.py").exists()}
    assert packages == set(ORDER)


def test_imports_point_one_way():
    problems = []
    for pkg, rel, path in _modules():
        problems += violations(pkg, rel, import_edges(path))
    assert not problems, "\n".join(problems)


def test_the_top_level_package_loads_only_light_stages():
    edges = import_edges(ROOT / "__init__.py")
    pkgs = {_package(m) for m, _, kind, _ in edges if kind != "external"}
    assert pkgs <= {"core", "geometry", "projection"}, pkgs


def test_heavy_dependencies_live_in_one_module_each():
    problems = []
    for _, rel, path in _modules():
        tree = ast.parse(path.read_text())
        top_level = {id(n) for n in tree.body}
        for node in ast.walk(tree):
            names = ([a.name for a in node.names] if isinstance(node, ast.Import) else
                     [node.module or ""] if isinstance(node, ast.ImportFrom) else [])
            for name in names:
                root = name.split(".")[0]
                if root in HEAVY:
                    if rel not in HEAVY[root]:
                        problems.append(f"{rel}:{node.lineno}: imports {name}")
                    elif id(node) in top_level and rel not in KERNELS:
                        problems.append(f"{rel}:{node.lineno}: imports {name} at import time")
    assert not problems, "\n".join(problems)


def test_kernel_modules_are_imported_only_when_used():
    kernel_modules = {"tomorecon." + k[:-3].replace("/", ".") for k in KERNELS}
    problems = []
    for _, rel, path in _modules():
        tree = ast.parse(path.read_text())
        for node in tree.body:
            names = ([a.name for a in node.names] if isinstance(node, ast.Import) else
                     [node.module or ""] if isinstance(node, ast.ImportFrom) else [])
            problems += [f"{rel}:{node.lineno}: imports {n} at import time"
                         for n in names if n in kernel_modules]
    assert not problems, "\n".join(problems)


# The rule would have failed on the layout before the stage packages: the
# cycles and crossings found then, written as edges of today's checker.
OLD_EDGES = [
    ("pipeline", "analysis/compare.py", [("tomorecon.viz.figures", "plot_comparison")]),
    ("viz", "viz/figures.py", [("tomorecon.pipeline.phase", "summarize")]),
    ("io", "io/piv_files.py", [("tomorecon.viz.scene", "render_vectors")]),
    ("solvers", "analysis/uniqueness.py", [("tomorecon.metrics.x", "_rank")]),
    ("metrics", "analysis/phase.py", [("tomorecon.solvers.certificate", "_rank")]),
    ("pipeline", "x.py", [("tomorecon.solvers._highs", "solve_lp_split")]),
    ("geometry", "geometry/weights.py", [("tomorecon.projection.reduce", "reduce_system")]),
]


@pytest.mark.parametrize("src,where,edges", OLD_EDGES, ids=[e[1] + ":" + e[2][0][1]
                                                            for e in OLD_EDGES])
def test_the_checker_refuses_the_old_crossings(src, where, edges):
    found = violations(src, where, [(m, n, "from", 1) for m, n in edges])
    assert found, f"{where} importing {edges} should break the rules"


def test_the_checker_accepts_downward_edges():
    edges = [("tomorecon.core.checks", "check_int", "from", 1),
             ("tomorecon.projection", "reduce_system", "from", 2),
             ("tomorecon.solvers.certificate", "certify_unique", "from", 3),
             ("tomorecon.pipeline.phase", "_full_column_rank", "from", 4)]
    # the last one is private but inside the package: allowed
    assert violations("pipeline", "pipeline/x.py", edges) == []
