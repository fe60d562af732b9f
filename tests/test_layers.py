"""The packages form layers that import one way only, read from every module's imports (the
syntax tree: imports at the top of a file and inside functions alike, and
`importlib.import_module("...")` with a literal name):

    scenes (inputs) -> fitting (rest-time work) -> sim (per-frame physics)
    exports (writers and readers of files) -> scenes only
    sim.app (the application layer) -> everything; imported by nothing but itself and tests
"""

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("scenes", "fitting", "sim", "exports")

#: Layer -> the layers its modules may import.
ALLOWED = {
    "scenes": {"scenes"},
    "fitting": {"scenes", "fitting"},
    "sim": {"scenes", "fitting", "sim"},
    "exports": {"scenes", "exports"},
    "app": {"scenes", "fitting", "sim", "exports", "app"},
}


def module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def all_modules() -> dict[str, Path]:
    """Module name -> file, for every module of the four packages."""
    return {
        module_name(p): p for package in PACKAGES for p in sorted((ROOT / package).rglob("*.py"))
    }


MODULES = all_modules()


def layer(module: str) -> str | None:
    """The layer of a project module, None for a module from outside the project."""
    top = module.split(".")[0]
    if top not in PACKAGES:
        return None
    if module == "sim.app" or module.startswith("sim.app."):
        return "app"
    return top


def imported_modules(path: Path, name: str) -> set[str]:
    """Every module `path` (module `name`) imports; `from P import x` counts as P.x when that is
    a module of the project, else as P."""
    tree = ast.parse(path.read_text(), filename=str(path))
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    found: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join([*anchor, base] if base else anchor)
            for alias in node.names:
                full = f"{base}.{alias.name}"
                found.add(full if full in MODULES else base)
        elif (
            isinstance(node, ast.Call)
            and getattr(node.func, "attr", getattr(node.func, "id", None)) == "import_module"
            and node.args
            and isinstance(node.args[0], ast.Constant)
            and isinstance(node.args[0].value, str)
        ):
            found.add(node.args[0].value)
    return found


def violations() -> set[tuple[str, str]]:
    """(importer, imported) for every import against `ALLOWED`."""
    bad = set()
    for name, path in MODULES.items():
        for target in imported_modules(path, name):
            target_layer = layer(target)
            if target_layer is not None and target_layer not in ALLOWED[layer(name)]:
                bad.add((name, target))
    return bad


def test_the_parser_sees_imports_inside_functions_and_from_imports():
    """The import reader on modules whose imports are known: one inside a function, one
    `from sim import metrics` that names a module, one relative to nothing."""
    frame = imported_modules(MODULES["sim.deform_frame"], "sim.deform_frame")
    assert {"sim.press_kernels", "sim.deform_kernels", "sim.deform_model"} <= frame
    cli = imported_modules(MODULES["sim.app.cli"], "sim.app.cli")
    assert "sim.app.commands.runtime" in cli
    assert layer("sim.app.cli") == "app" and layer("sim.articulated") == "sim"
    assert layer("numpy") is None and layer("exports.render") == "exports"


def test_every_module_belongs_to_a_layer():
    assert {layer(m) for m in MODULES} == set(ALLOWED)


def test_no_import_runs_against_the_layers():
    new = sorted(violations())
    assert not new, "imports against the layers (importer -> imported):\n" + "\n".join(
        f"  {a} -> {b} ({layer(a)} may import only {', '.join(sorted(ALLOWED[layer(a)]))})"
        for a, b in new
    )


def test_nothing_below_the_application_layer_imports_it():
    for name, path in MODULES.items():
        if layer(name) != "app":
            app = sorted(t for t in imported_modules(path, name) if layer(t) == "app")
            assert not app, f"{name} imports the application layer: {', '.join(app)}"
