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


SQL_BUILDERS = {"select", "insert", "update", "delete"}


def sql_modules(text: str) -> tuple[str, ...]:
    """The modules named in the second column of the "Where the SQL lives" table."""
    section = text.split("## Where the SQL lives", 1)[1].split("\n## ", 1)[0]
    rows = re.finditer(r"^\|[^|`]*\|([^|]*)\|", section, re.MULTILINE)
    return tuple(name for row in rows for name in re.findall(r"`([\w.]+)`", row.group(1)))


def sql_builders(tree: ast.AST) -> set[str]:
    """The SQLAlchemy statement builders `tree` uses: imported by name from sqlalchemy (or
    one of its modules), or reached as an attribute of an imported sqlalchemy module."""
    found: set[str] = set()
    aliases: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and (node.module or "").split(".")[0] == "sqlalchemy":
            found.update(alias.name for alias in node.names if alias.name in SQL_BUILDERS)
        elif isinstance(node, ast.Import):
            aliases.update(
                alias.asname or alias.name.split(".")[0]
                for alias in node.names if alias.name.split(".")[0] == "sqlalchemy"
            )
    for node in ast.walk(tree):
        if (isinstance(node, ast.Attribute) and node.attr in SQL_BUILDERS
                and isinstance(node.value, ast.Name) and node.value.id in aliases):
            found.add(node.attr)
    return found


def sql_outside(allowed: tuple[str, ...]) -> list[str]:
    problems = []
    for module, path in package_modules().items():
        used = sql_builders(ast.parse(path.read_text(), str(path)))
        if used and not within(module, allowed):
            problems.append(f"{module} builds SQL ({', '.join(sorted(used))})")
    return problems


def test_sql_is_built_only_in_the_query_modules():
    allowed = sql_modules(ARCHITECTURE.read_text())
    assert {"tasrp.platform.queue", "tasrp.store.merge_queries"} <= set(allowed)
    assert sql_outside(allowed) == []


def test_sql_outside_the_query_modules_is_reported():
    # Without the queue in the table its claims and requeues are flagged, and so is a
    # statement reached through the module (`sa.update`) rather than imported by name.
    allowed = tuple(m for m in sql_modules(ARCHITECTURE.read_text()) if m != "tasrp.platform.queue")
    assert any(p.startswith("tasrp.platform.queue builds SQL") for p in sql_outside(allowed))
    tree = ast.parse("import sqlalchemy as sa\n\ndef f(t):\n    return sa.update(t)\n")
    assert sql_builders(tree) == {"update"}
