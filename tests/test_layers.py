"""The import rules of docs/design.md §3, checked on the source: no import points up the layer
table and no two modules import each other, directly or through others.

The layer table is read from docs/design.md itself, so the document and the rule cannot drift
apart. Every ``import`` counts: at module level, inside functions and under ``TYPE_CHECKING``.
The checker is tried on a copy of the tree with a planted upward import and a planted circle, so
it is shown to fail when it should.
"""

from __future__ import annotations

import ast
import os
import re
import shutil
from dataclasses import dataclass
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent
DESIGN = REPO / "docs" / "design.md"
ROOT_MODULE = "hubotd"  # only __version__: any hubotd.* package may import it
#: The folders installed as hubotd.<name> through the symlinks hubotd/<name> -> ../<name>.
LINKED = ("protocol", "drivers", "knowledge", "sim_backend")


@dataclass(frozen=True)
class Import:
    importer: str  # module name
    imported: str  # module name (a submodule where one exists, else the package)
    path: Path
    line: int


def layer_table(design: Path = DESIGN) -> dict[str, int]:
    """``{package: layer}`` from the rows between the layers markers of docs/design.md."""
    text = design.read_text(encoding="utf-8")
    match = re.search(r"<!-- layers:begin -->(.*?)<!-- layers:end -->", text, re.S)
    if match is None:
        raise AssertionError(f"{design}: no <!-- layers:begin --> ... <!-- layers:end --> block")
    table: dict[str, int] = {}
    for row in match.group(1).splitlines():
        cells = [c.strip() for c in row.strip().strip("|").split("|")]
        if len(cells) >= 2 and cells[0].isdigit():
            table[cells[1].strip("`")] = int(cells[0])
    if not table:
        raise AssertionError(f"{design}: the layers block has no rows")
    return table


def module_files(root: Path, packages: dict[str, int]) -> dict[str, Path]:
    """Every module of the table's top-level packages under ``root``: ``{module name: file}``.

    Symlinked folders are followed: ``hubotd/protocol`` is ``protocol/`` (docs/design.md §13).
    """
    modules: dict[str, Path] = {}
    for top in sorted({p.split(".")[0] for p in packages}):
        for folder, dirs, files in os.walk(root / top, followlinks=True):
            dirs[:] = sorted(d for d in dirs if d != "__pycache__")
            if Path(folder).relative_to(root).parts[:3] == ("hubotd", "resources", "config"):
                # Package data: the synthetic persons' plug-ins are loaded by file path, as a
                # user's own would be, and may import any layer; they are not package modules.
                dirs[:] = []
                continue
            for file in sorted(f for f in files if f.endswith(".py")):
                path = Path(folder) / file
                parts = list(path.relative_to(root).with_suffix("").parts)
                if parts[-1] == "__init__":
                    parts.pop()
                modules[".".join(parts)] = path
    return modules


def imports_of(root: Path, modules: dict[str, Path]) -> list[Import]:
    """Every import between the modules (third-party and stdlib imports are not edges)."""
    out: list[Import] = []
    for name, path in modules.items():
        is_package = path.name == "__init__.py"
        tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
        for node in ast.walk(tree):
            targets: list[str] = []
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                base = node.module or ""
                if node.level:  # relative: resolved against the importer's package
                    package = name.split(".") if is_package else name.split(".")[:-1]
                    package = package[: len(package) - (node.level - 1)]
                    base = ".".join([*package, *([base] if base else [])])
                # ``from a import b`` imports the submodule a.b where one exists
                targets = [
                    f"{base}.{a.name}" if f"{base}.{a.name}" in modules else base
                    for a in node.names
                ]
            for target in targets:
                # the longest module name that the target starts with
                while target and target not in modules:
                    target = target.rpartition(".")[0]
                if target and target != name:
                    out.append(Import(name, target, path, node.lineno))
    return out


def package_of(module: str, table: dict[str, int]) -> str | None:
    candidates = [p for p in table if module == p or module.startswith(p + ".")]
    return max(candidates, key=len) if candidates else None


def upward_imports(root: Path, table: dict[str, int]) -> list[str]:
    """One line per import that is not allowed by the layer table."""
    modules = module_files(root, table)
    problems: list[str] = []
    for imp in imports_of(root, modules):
        if imp.imported == ROOT_MODULE and imp.importer.startswith(ROOT_MODULE + "."):
            continue
        src, dst = package_of(imp.importer, table), package_of(imp.imported, table)
        where = f"{imp.path.relative_to(root)}:{imp.line}"
        if src is None or dst is None:
            problems.append(f"{where}: {imp.importer} → {imp.imported}: a module outside the table")
        elif src != dst and table[dst] >= table[src]:
            side = "its own layer" if table[dst] == table[src] else "a higher layer"
            problems.append(
                f"{where}: {imp.importer} (layer {table[src]}, {src}) imports {imp.imported} "
                f"({dst}, layer {table[dst]}): {side}"
            )
    return problems


def circles(root: Path, table: dict[str, int]) -> list[list[str]]:
    """The import circles between modules: each as the list of modules around it."""
    modules = module_files(root, table)
    edges: dict[str, set[str]] = {m: set() for m in modules}
    for imp in imports_of(root, modules):
        # a package's __init__ importing its own submodules (re-exports) is not a circle of
        # design: the package is the sum of its modules
        if imp.imported.startswith(imp.importer + "."):
            continue
        edges[imp.importer].add(imp.imported)
    # Tarjan's strongly connected components; a component of two or more modules is a circle
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(edges[v]):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                found.append(sorted(component))

    for v in sorted(edges):
        if v not in index:
            visit(v)
    return found


# ---------------------------------------------------------------------- the project itself


def test_the_table_covers_every_package_of_the_distribution() -> None:
    table = layer_table()
    modules = module_files(REPO, table)
    outside = [m for m in modules if package_of(m, table) is None and m != ROOT_MODULE]
    assert outside == [], f"modules in no package of docs/design.md §3: {outside}"
    # every hubotd subpackage on disk has its own row: a new wing is a design decision
    wings = {p.name for p in (REPO / "hubotd").iterdir() if (p / "__init__.py").exists()}
    assert {f"hubotd.{w}" for w in wings} <= set(table), sorted(wings)


def test_no_import_points_up_the_layer_table() -> None:
    problems = upward_imports(REPO, layer_table())
    assert problems == [], "\n".join(problems)


def test_no_two_modules_import_each_other() -> None:
    found = circles(REPO, layer_table())
    assert found == [], "import circles:\n" + "\n".join(" ↔ ".join(c) for c in found)


def test_the_peer_folders_are_linked_into_the_one_import_name() -> None:
    for name in LINKED:
        link = REPO / "hubotd" / name
        assert link.is_symlink() and os.readlink(link) == f"../{name}", link
        assert (link / "__init__.py").resolve() == (REPO / name / "__init__.py").resolve()


def test_nothing_imports_a_peer_folder_by_its_top_level_name() -> None:
    """``import protocol`` would load a second copy of ``hubotd.protocol`` beside it (and, in a
    user's environment, another distribution's package of that name)."""
    found = []
    for folder in ("hubotd", *LINKED, "tests", "benchmarks"):
        for path in sorted((REPO / folder).rglob("*.py")):
            for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
                names = []
                if isinstance(node, ast.Import):
                    names = [a.name for a in node.names]
                elif isinstance(node, ast.ImportFrom) and not node.level and node.module:
                    names = [node.module]
                for name in names:
                    if name.split(".")[0] in LINKED:
                        found.append(f"{path.relative_to(REPO)}:{node.lineno}: import {name}")
    assert found == [], "\n".join(found)


# ---------------------------------------------------------------------- the checker can fail


@pytest.fixture
def tree(tmp_path: Path) -> Path:
    """A copy of the project's packages, to plant bad imports in."""
    skip = shutil.ignore_patterns("__pycache__")
    for top in ("hubotd", *LINKED):  # the links stay links, pointing into the copy
        shutil.copytree(REPO / top, tmp_path / top, symlinks=True, ignore=skip)
    return tmp_path


def _plant(path: Path, line: str, *, in_function: bool = False) -> None:
    text = path.read_text(encoding="utf-8")
    if in_function:  # a lazy import counts too
        text += f"\n\ndef _planted() -> None:\n    {line}\n"
    else:
        text += f"\n{line}\n"
    path.write_text(text, encoding="utf-8")


def test_a_planted_upward_import_is_caught(tree: Path) -> None:
    table = layer_table()
    assert upward_imports(tree, table) == []  # the copy is as clean as the project
    _plant(tree / "hubotd" / "service" / "control_loop.py", "from hubotd.api import server")
    # planted in protocol/, seen through the link as hubotd.protocol
    _plant(tree / "protocol" / "errors.py", "import hubotd.drivers.errors", in_function=True)
    problems = upward_imports(tree, table)
    assert len(problems) == 2, problems
    assert "hubotd.service.control_loop (layer 3, hubotd.service) imports hubotd.api.server" in (
        problems[0] + problems[1]
    )
    assert any(
        p.startswith("hubotd/protocol/errors.py:") and "imports hubotd.drivers.errors" in p
        for p in problems
    ), problems


def test_an_import_between_peers_of_one_layer_is_caught(tree: Path) -> None:
    _plant(tree / "drivers" / "base.py", "from hubotd.sim_backend import physics")
    problems = upward_imports(tree, layer_table())
    assert len(problems) == 1 and "its own layer" in problems[0], problems


def test_a_planted_circle_is_caught(tree: Path) -> None:
    # daemon imports control_loop; control_loop importing daemon closes a circle in one package
    _plant(
        tree / "hubotd" / "service" / "control_loop.py",
        "from hubotd.service.daemon import Daemon",
        in_function=True,
    )
    found = circles(tree, layer_table())
    assert ["hubotd.service.control_loop", "hubotd.service.daemon"] in found, found


def test_relative_imports_are_resolved(tree: Path) -> None:
    _plant(tree / "hubotd" / "planning" / "iga.py", "from ..cli import hubot")
    _plant(tree / "hubotd" / "perception" / "__init__.py", "from ..behaviours import modes")
    problems = upward_imports(tree, layer_table())
    assert len(problems) == 2, problems
    assert any(
        "hubotd.planning.iga (layer 2" in p and "imports hubotd.cli.hubot" in p for p in problems
    )
    assert any(
        "hubotd.perception (layer 2" in p and "imports hubotd.behaviours.modes" in p
        for p in problems
    ), problems


def test_the_table_is_read_from_the_design(tmp_path: Path) -> None:
    design = tmp_path / "design.md"
    design.write_text("no table here\n", encoding="utf-8")
    with pytest.raises(AssertionError, match="layers:begin"):
        layer_table(design)
    design.write_text(
        "<!-- layers:begin -->\n| layer | package | owns |\n|---|---|---|\n"
        "| 1 | `a` | x |\n| 0 | `b` | y |\n<!-- layers:end -->\n",
        encoding="utf-8",
    )
    assert layer_table(design) == {"a": 1, "b": 0}
