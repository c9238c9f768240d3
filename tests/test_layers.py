"""The package's layers (docs/architecture.md): no module imports from a layer above its own."""

from __future__ import annotations

import ast
import importlib
import re
from pathlib import Path

import pytest
from entrypoint import ROOT

PACKAGE = ROOT / "tasrp"
ARCHITECTURE = ROOT / "docs" / "architecture.md"
# Alembic's migration scripts run inside `alembic upgrade`, not as importable modules.
NOT_IMPORTABLE = ("tasrp.store.migrations",)


def narrower_rules(text: str) -> dict[str, tuple[str, ...]]:
    """{package: the only modules outside it it may import} from `| `pkg` | `a`, `b` |` rows."""
    rules = {}
    for row in re.finditer(r"^\|\s*`([\w.]+)`\s*\|([^|]*)\|\s*$", text, re.MULTILINE):
        rules[row.group(1)] = tuple(re.findall(r"`([\w.]+)`", row.group(2)))
    return rules


def within(module: str, names: tuple[str, ...]) -> bool:
    return any(module == name or module.startswith(name + ".") for name in names)


def layer_table(text: str) -> dict[str, int]:
    """{module or package: layer} from the rows `| N | `a`, `b` | ... |` of the table."""
    layers: dict[str, int] = {}
    for row in re.finditer(r"^\|\s*(\d+)\s*\|([^|]*)\|", text, re.MULTILINE):
        for name in re.findall(r"`([\w.]+)`", row.group(2)):
            layers[name] = int(row.group(1))
    return layers


def layer_of(module: str, layers: dict[str, int]) -> int:
    """The layer of the longest table entry that is `module` or a package holding it (the
    root entry `tasrp` stands for the package's own `__init__` only)."""
    owners = [
        name for name in layers
        if module == name or (name != "tasrp" and module.startswith(name + "."))
    ]
    if not owners:
        raise KeyError(f"{module} is in no layer of docs/architecture.md")
    return layers[max(owners, key=len)]


def module_name(path: Path) -> str:
    parts = path.relative_to(ROOT).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def package_modules() -> dict[str, Path]:
    modules = {module_name(p): p for p in sorted(PACKAGE.rglob("*.py"))}
    return {m: p for m, p in modules.items() if not m.startswith(NOT_IMPORTABLE)}


def imported_modules(tree: ast.AST, module: str, is_package: bool) -> set[str]:
    """Every tasrp module `tree` imports anywhere (top level, in functions, TYPE_CHECKING);
    `from tasrp.x import y` counts as `tasrp.x.y` where y is a module, else as `tasrp.x`."""
    found: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = module.split(".")[: len(module.split(".")) - node.level + is_package]
                target = ".".join([*base, node.module] if node.module else base)
            else:
                target = node.module or ""
            found.add(target)
            found.update(f"{target}.{alias.name}" for alias in node.names)
    known = {*package_modules(), "tasrp"}
    return {name for name in found if name in known}


def upward_imports(layers: dict[str, int]) -> list[str]:
    problems = []
    for module, path in package_modules().items():
        tree = ast.parse(path.read_text(), str(path))
        own = layer_of(module, layers)
        for target in sorted(imported_modules(tree, module, path.name == "__init__.py")):
            if layer_of(target, layers) > own:
                problems.append(
                    f"{module} (layer {own}) imports {target} (layer {layer_of(target, layers)})"
                )
    return problems


def test_every_module_has_a_layer_and_imports():
    layers = layer_table(ARCHITECTURE.read_text())
    assert layers, "docs/architecture.md has no layer table"
    for module in package_modules():
        layer_of(module, layers)
        if not module.endswith(".__main__"):  # running it is what `python -m` does
            importlib.import_module(module)


def test_no_module_imports_from_a_layer_above_its_own():
    assert upward_imports(layer_table(ARCHITECTURE.read_text())) == []


def narrower_violations(rules: dict[str, tuple[str, ...]]) -> list[str]:
    problems = []
    for module, path in package_modules().items():
        for package, allowed in rules.items():
            if not within(module, (package,)):
                continue
            tree = ast.parse(path.read_text(), str(path))
            for target in sorted(imported_modules(tree, module, path.name == "__init__.py")):
                if not within(target, (package, *allowed)):
                    problems.append(f"{module} imports {target} (outside {package}: {allowed})")
    return problems


def test_the_report_imports_only_the_store_the_trajectories_and_the_config():
    rules = narrower_rules(ARCHITECTURE.read_text())
    assert "tasrp.report" in rules
    assert narrower_violations(rules) == []


def test_a_narrower_rule_is_enforced():
    # Without the store among the report's allowed imports, report.data's reads are flagged.
    rules = {"tasrp.report": ("tasrp.trajectory", "tasrp.config", "tasrp.env.params")}
    assert any(p.startswith("tasrp.report.data imports tasrp.store") for p in
               narrower_violations(rules))


def test_an_upward_import_is_reported():
    # The same table with the training driver above the platform: the worker's call into
    # training.job now reaches up and must be flagged.
    layers = layer_table(ARCHITECTURE.read_text())
    swapped = {**layers, "tasrp.training": layers["tasrp.platform"] + 1}
    problems = upward_imports(swapped)
    assert any(p.startswith("tasrp.platform.worker ") and "tasrp.training.job" in p
               for p in problems)


def test_a_module_outside_the_table_is_refused():
    with pytest.raises(KeyError, match="tasrp.somewhere is in no layer"):
        layer_of("tasrp.somewhere", {"tasrp.env": 1})
