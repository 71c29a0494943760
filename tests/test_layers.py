"""The layers of src/pocore import only downward, in the order of the README's module table."""
import ast
import importlib
import pathlib

import pocore

ROOT = pathlib.Path(pocore.__file__).resolve().parent
#: Packages installed from folders of their own (``boards/``, ``examples/``).
MAPPED = ("boards", "examples")

#: Each layer may import from itself and the layers before it.
LAYERS = [
    {"_validate", "_hdl", "_toolchain"},
    {"config"},
    {"interfaces"},
    {"divider", "tmethod", "pwm", "current_loop", "supply", "damping", "po_pc", "regs", "top"},
    {"models"},
    {"plant"},
    {"host"},
    {"sim"},
    {"boards"},
    {"tools"},
    {"examples"},
]
RANK = {name: rank for rank, layer in enumerate(LAYERS) for name in layer}


def layer_of(module):
    """The top-level module or package of ``pocore.x.y`` (``x``)."""
    parts = module.split(".")
    assert parts[0] == "pocore", module
    return parts[1] if len(parts) > 1 else None


def imports(path, package):
    """The pocore modules that the file at ``path`` (in ``package``) imports."""
    found = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[:len(package.split(".")) - node.level + 1]
                module = ".".join(base + ([node.module] if node.module else []))
            else:
                module = node.module or ""
            names = [module] if node.module or not node.level else \
                [f"{module}.{alias.name}" for alias in node.names]
            found.update(name for name in names if name.startswith("pocore."))
        elif isinstance(node, ast.Import):
            found.update(alias.name for alias in node.names if alias.name.startswith("pocore."))
    return found


def sources():
    """Every source file of the package, with its path relative to the package."""
    for path in sorted(ROOT.rglob("*.py")):
        yield path, path.relative_to(ROOT)
    for name in MAPPED:
        folder = pathlib.Path(importlib.import_module(f"pocore.{name}").__file__).parent
        for path in sorted(folder.glob("*.py")):
            yield path, pathlib.Path(name) / path.relative_to(folder)


def test_every_layer_imports_only_downward():
    wrong = []
    for path, relative in sources():
        relative = relative.with_suffix("")
        parts = ["pocore", *relative.parts]
        if parts[-1] == "__init__":
            parts = parts[:-1]
        package = ".".join(parts if path.name == "__init__.py" else parts[:-1])
        own = layer_of(".".join(parts))
        if own is None or own == "__main__":
            continue
        for module in imports(path, package):
            other = layer_of(module)
            if other is not None and RANK[other] > RANK[own]:
                wrong.append(f"{'.'.join(parts)} imports {module}")
    assert wrong == []


def test_every_top_level_module_has_a_layer():
    names = {path.stem for path in ROOT.glob("*.py")} | \
        {path.name for path in ROOT.iterdir() if (path / "__init__.py").exists()}
    assert names - {"__init__", "__main__"} <= set(RANK)
