"""The package's layers import one way, and no module imports another's private names.

docs/architecture.md: ``model`` (one robot) < ``results`` (metrics, writers) < ``engine``
(dispatch, run, files) < ``analyses`` < ``cli`` and ``plot``. Read from the source with
``ast`` (nothing imported or compiled), imports inside functions included.
"""

import ast
import pathlib

import pytest

PACKAGE = pathlib.Path(__file__).resolve().parents[2] / "slipjax"
ORDER = ("model", "results", "engine", "analyses", "plot", "cli")
# what each layer may import from slipjax (plot reads the analyses' dataset names; the
# command line drives everything)
ALLOWED = {layer: set(ORDER[: i + 1]) for i, layer in enumerate(ORDER)}
ALLOWED["plot"] = {"model", "results", "engine", "analyses", "plot"}


def _modules():
    for path in sorted(PACKAGE.rglob("*.py")):
        rel = path.relative_to(PACKAGE.parent).with_suffix("")
        parts = list(rel.parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        yield ".".join(parts), path


def _imports(name, path):
    """(imported module, [names]) for every import statement of one module."""
    package = name if path.name == "__init__.py" else name.rsplit(".", 1)[0]
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[: len(package.split(".")) - node.level + 1]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            yield target, [a.name for a in node.names]
        elif isinstance(node, ast.Import):
            for a in node.names:
                yield a.name, []


MODULES = dict(_modules())


def _layer(module):
    parts = module.split(".")
    return parts[1] if len(parts) > 1 and parts[0] == "slipjax" else None


def test_every_module_is_in_a_layer():
    loose = [m for m in MODULES if m.count(".") == 1 and _layer(m) not in ORDER]
    assert not loose, f"modules outside the layers {ORDER}: {loose}"


@pytest.mark.parametrize("module", sorted(m for m in MODULES if _layer(m) in ORDER))
def test_imports_go_one_way(module):
    layer = _layer(module)
    bad = []
    for target, names in _imports(module, MODULES[module]):
        if not target.startswith("slipjax"):
            continue
        to = [_layer(target)] if target != "slipjax" else [
            _layer(f"slipjax.{n}") if f"slipjax.{n}" in MODULES else None for n in names]
        bad += [f"{target} {names}" for t in to if t is not None and t not in ALLOWED[layer]]
    assert not bad, f"{module} ({layer}) imports above its layer: {bad}"


def test_no_private_name_is_imported_from_another_module():
    found = []
    for module, path in MODULES.items():
        for target, names in _imports(module, path):
            if not target.startswith("slipjax"):
                continue
            private = [n for n in names if n.startswith("_") and not n.startswith("__")]
            private += [p for p in target.split(".") if p.startswith("_") and p != "__init__"]
            if private:
                found.append(f"{module} <- {target}: {private}")
    assert not found, "private names imported across modules: " + "; ".join(found)
