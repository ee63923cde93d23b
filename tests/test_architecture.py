"""The package layout's rules (docs/architecture.md): arrows point down, no import cycles,
and the package and CLI start without OpenCV or onnxruntime."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "uwrange"

#: Folder (or top-level module) -> layer. A module may import its own folder or a lower layer.
LAYERS = {
    "errors": 0,
    "timing": 1, "order_stats": 1,
    "io": 2, "models": 2,
    "optics": 3, "viz": 3,
    "calib": 4,
    "stereo": 5, "segment": 5, "sync": 5,
    "pipeline": 6, "points": 6,
    "synth": 7, "view": 7,
    "bench": 8, "training": 8,
    "cli": 9,
    "__main__": 10,  # ``python -m uwrange``: the command line, above everything
}


def _module_name(path: Path) -> str:
    parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _folder(module: str) -> str | None:
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else None


def _is_type_checking(node: ast.If) -> bool:
    test = node.test
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or (
        isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING")


def _imports(path: Path) -> list[tuple[str, int, list[str]]]:
    """(imported uwrange module, line, names) for every import that runs (TYPE_CHECKING aside)."""
    tree = ast.parse(path.read_text(encoding="utf-8"))
    skip: set[int] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.If) and _is_type_checking(node):
            skip.update(id(n) for stmt in node.body for n in ast.walk(stmt))
    found = []
    for node in ast.walk(tree):
        if id(node) in skip:
            continue
        if isinstance(node, ast.ImportFrom) and node.level == 0 and node.module and \
                node.module.split(".")[0] == "uwrange":
            found.append((node.module, node.lineno, [a.name for a in node.names]))
        elif isinstance(node, ast.Import):
            found += [(a.name, node.lineno, []) for a in node.names if a.name.split(".")[0] == "uwrange"]
    return found


MODULES = sorted(PACKAGE.rglob("*.py"))


def test_every_folder_has_a_layer():
    folders = {_folder(_module_name(p)) for p in MODULES} - {None}
    assert folders <= set(LAYERS), f"add {sorted(folders - set(LAYERS))} to LAYERS and docs/architecture.md"


@pytest.mark.parametrize("path", MODULES, ids=lambda p: str(p.relative_to(PACKAGE)))
def test_imports_point_down(path):
    here = _module_name(path)
    folder = _folder(here)
    if folder is None:  # uwrange/__init__.py re-exports lazily from anywhere
        return
    bad = []
    for module, line, names in _imports(path):
        target = _folder(module)
        if target is None:  # the root package: only its version
            if set(names) - {"__version__"}:
                bad.append(f"line {line}: from uwrange import {names}")
            continue
        if target != folder and LAYERS[target] >= LAYERS[folder]:
            bad.append(f"line {line}: {module} (layer {LAYERS[target]} >= {folder}'s {LAYERS[folder]})")
    assert not bad, f"{here} imports upward or sideways: " + "; ".join(bad)


def test_no_import_cycles():
    graph: dict[str, set[str]] = {}
    known = {_module_name(p) for p in MODULES}
    for path in MODULES:
        deps = set()
        for module, _, names in _imports(path):
            # "from uwrange.cli import x" may name a submodule
            subs = {f"{module}.{n}" for n in names} & known
            deps |= subs or ({module} & known)
        graph[_module_name(path)] = deps - {_module_name(path), "uwrange"}
    state: dict[str, int] = {}
    cycle: list[str] = []

    def visit(node: str, stack: list[str]) -> bool:
        state[node] = 1
        for nxt in sorted(graph.get(node, ())):
            if state.get(nxt) == 1:
                cycle.extend(stack[stack.index(nxt):] + [node, nxt] if nxt in stack else [node, nxt])
                return True
            if state.get(nxt) is None and visit(nxt, stack + [node]):
                return True
        state[node] = 2
        return False

    for node in sorted(graph):
        if state.get(node) is None and visit(node, []):
            break
    assert not cycle, "import cycle: " + " -> ".join(cycle)


@pytest.mark.parametrize("code", ["import uwrange", "import uwrange.errors",
                                  "import uwrange.cli",
                                  "from uwrange.cli import main; main(['--version'])"])
def test_start_up_imports_neither_cv2_nor_onnxruntime(code):
    probe = (f"import sys\ntry:\n    {code}\nexcept SystemExit:\n    pass\n"
             "print(sorted(m for m in ('cv2', 'onnxruntime', 'numpy') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, check=True)
    assert out.stdout.strip().splitlines()[-1] == "[]", out.stdout + out.stderr


def test_mask_runs_do_not_import_onnxruntime():
    probe = ("import sys, uwrange.pipeline.run, uwrange.pipeline.report, uwrange.cli.measure\n"
             "print('onnxruntime' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False", out.stdout + out.stderr


def test_lazy_api_names_resolve():
    import uwrange

    for name in uwrange.__all__:
        assert getattr(uwrange, name) is not None
    with pytest.raises(AttributeError, match="no attribute"):
        uwrange.not_a_name  # noqa: B018


def test_docs_architecture_names_every_module():
    """docs/architecture.md is the map as built: every module has its line there."""
    doc = (PACKAGE.parent / "docs" / "architecture.md").read_text(encoding="utf-8")
    missing = [p.relative_to(PACKAGE).as_posix() for p in MODULES
               if p.name != "__init__.py" and f"`{p.relative_to(PACKAGE).as_posix()}`" not in doc]
    assert not missing, f"name these modules in docs/architecture.md: {missing}"
