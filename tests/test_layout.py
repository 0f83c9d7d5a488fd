"""The house rules, read off the source: no import cycle, small modules, public seams, the design document
the code cites, no project history in code or docs."""

from __future__ import annotations

import ast
import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "darc_cli"
#: the longest a module may grow before it holds more than one job
MAX_LINES = 900
#: compiled modules of the package (CMakeLists.txt builds them, where a compiler is): leaves, importing no darc module
EXTENSIONS = {"darc_cli._native"}


def _modules() -> dict[str, Path]:
    out = {}
    for path in sorted(PACKAGE.rglob("*.py")):
        name = ".".join(path.relative_to(ROOT).with_suffix("").parts)
        out[name.removesuffix(".__init__")] = path
    return out


def _imports(tree: ast.AST) -> list[ast.Import | ast.ImportFrom]:
    """Every import statement, at any depth (a function-local import is an edge too), but those under
    ``if TYPE_CHECKING:`` (they never run)."""
    found: list[ast.Import | ast.ImportFrom] = []

    def visit(node: ast.AST) -> None:
        for child in ast.iter_child_nodes(node):
            if isinstance(child, ast.If) and isinstance(child.test, ast.Name) and child.test.id == "TYPE_CHECKING":
                continue
            if isinstance(child, ast.Import | ast.ImportFrom):
                found.append(child)
            visit(child)

    visit(tree)
    return found


def _edges(modules: dict[str, Path]) -> dict[str, set[str]]:
    edges: dict[str, set[str]] = {name: set() for name in modules}
    for name, path in modules.items():
        for node in _imports(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, ast.ImportFrom):
                if node.level or not node.module or not node.module.startswith("darc_cli"):
                    continue
                named = [f"{node.module}.{a.name}" for a in node.names]
                if all(n in EXTENSIONS for n in named):
                    continue
                submodules = [n for n in named if n in modules]
                targets = submodules or [node.module]
            else:
                targets = [a.name for a in node.names if a.name.startswith("darc_cli")]
            edges[name] |= {t for t in targets if t in modules and t != name}
    return edges


def _cycles(edges: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan, iteratively)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    out: list[list[str]] = []
    for start in edges:
        if start in index:
            continue
        work = [(start, iter(sorted(edges[start])))]
        index[start] = low[start] = len(index)
        stack.append(start)
        on_stack.add(start)
        while work:
            node, children = work[-1]
            child = next(children, None)
            if child is not None:
                if child not in index:
                    index[child] = low[child] = len(index)
                    stack.append(child)
                    on_stack.add(child)
                    work.append((child, iter(sorted(edges[child]))))
                elif child in on_stack:
                    low[node] = min(low[node], index[child])
                continue
            work.pop()
            if work:
                low[work[-1][0]] = min(low[work[-1][0]], low[node])
            if low[node] == index[node]:
                component = []
                while True:
                    member = stack.pop()
                    on_stack.discard(member)
                    component.append(member)
                    if member == node:
                        break
                if len(component) > 1:
                    out.append(sorted(component))
    return out


def test_the_import_graph_has_no_cycle() -> None:
    """No module imports, at any depth, a module that imports it back (TYPE_CHECKING imports aside)."""
    edges = _edges(_modules())
    cycles = _cycles(edges)
    described = [" ↔ ".join(c) + ": " + ", ".join(f"{a} → {b}" for a in c for b in sorted(edges[a] & set(c)))
                 for c in cycles]
    assert not cycles, "import cycles:\n" + "\n".join(described)


def test_the_cycle_finder_finds_a_cycle() -> None:
    """The check above can fail: a three-module loop and a two-module loop are found, a chain is not."""
    edges = {"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"e"}, "e": {"d"}, "f": {"a"}}
    assert sorted(_cycles(edges)) == [["a", "b", "c"], ["d", "e"]]
    assert _cycles({"a": {"b"}, "b": {"c"}, "c": set()}) == []


def test_no_module_is_over_the_line_limit() -> None:
    """Every module of darc_cli holds one job: at most MAX_LINES lines."""
    long = {str(p.relative_to(ROOT)): n for p in PACKAGE.rglob("*.py")
            if (n := len(p.read_text(encoding="utf-8").splitlines())) > MAX_LINES}
    assert not long, f"modules over {MAX_LINES} lines: {long}"


def test_no_private_name_crosses_a_module_boundary() -> None:
    """No module, test or benchmark imports another module's `_private` name from darc_cli."""
    crossings = []
    for folder in ("darc_cli", "tests", "benchmarks"):
        for path in sorted((ROOT / folder).rglob("*.py")):
            for node in _imports(ast.parse(path.read_text(encoding="utf-8"))):
                if isinstance(node, ast.ImportFrom) and node.module and node.module.startswith("darc_cli"):
                    private = [a.name for a in node.names if a.name.startswith("_") and not a.name.startswith("__")
                               and a.name != "_native"]
                    if private:
                        crossings.append(f"{path.relative_to(ROOT)}:{node.lineno} {node.module}: {private}")
    assert not crossings, "private names imported:\n" + "\n".join(crossings)


def _texts() -> dict[Path, str]:
    paths = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md")), *sorted(PACKAGE.rglob("*.py")),
             *sorted((ROOT / "benchmarks").glob("*.py"))]
    return {p: p.read_text(encoding="utf-8") for p in paths}


def test_every_design_citation_names_a_section_of_docs_design() -> None:
    """Every "design.md §n" in the code, the docs and the README is a section of docs/design.md, which exists."""
    design = (ROOT / "docs" / "design.md").read_text(encoding="utf-8")
    sections = {m.group(1) for m in re.finditer(r"^## (\d+)\. ", design, re.M)}
    assert {str(n) for n in range(1, 11)} <= sections
    cited = {(str(p.relative_to(ROOT)), m.group(1)) for p, text in _texts().items()
             for m in re.finditer(r"design\.md §(\d+)", text)}
    assert cited, "nothing cites the design document"
    assert not {c for c in cited if c[1] not in sections}
    outside = [str(p.relative_to(ROOT)) for p, text in _texts().items() if "DESIGN.md" in text or "shared/" in text]
    assert not outside, f"citations of files outside the repository: {outside}"


def test_no_issue_numbers_in_code_or_docs() -> None:
    """History lives in git: no "issue N" in darc_cli, the docs, the README or the benchmarks."""
    found = [f"{p.relative_to(ROOT)}: {m.group(0)}" for p, text in _texts().items()
             for m in re.finditer(r"\b[Ii]ssues? ?-?\d+", text)]
    assert not found, "\n".join(found)


def test_the_readme_fits_and_keeps_the_commands_ci_reads() -> None:
    """The README is at most 200 lines and holds both Quick-start commands, the second the one .ci/run reads."""
    lines = (ROOT / "README.md").read_text(encoding="utf-8").splitlines()
    assert len(lines) <= 200
    assert any(line.startswith("pip install -e . && darc simulate") for line in lines)
    assert any(re.match(r'^pip install -e "\.\[test\]"', line) for line in lines)
