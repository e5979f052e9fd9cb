"""The package stays readable: short functions and no import cycles between its modules.

Both checks walk every ``.py`` file of :mod:`kstereo` with :mod:`ast`, so they see code that no
test runs:

- a function (or method) may have at most :data:`MAX_LINES` lines, from its ``def`` to its last
  line, not counting its docstring (documentation is welcome);
- no module may import, directly or through others, a module that imports it back. Every import
  counts, also those inside functions: a lazy import hides a cycle, it does not untie it. A
  package's ``__init__`` counts as the module of its name; importing ``a.b`` does not count as
  importing ``a``.
"""

from __future__ import annotations

import ast
from pathlib import Path

import kstereo

PACKAGE = "kstereo"
ROOT = Path(kstereo.__file__).resolve().parent
MAX_LINES = 60

#: ``module:function`` allowed to be longer, with the reason; each entry is a debt to pay.
LONG_FUNCTIONS_ALLOWED: dict[str, str] = {}


def _docstring_lines(node: ast.FunctionDef | ast.AsyncFunctionDef) -> int:
    first = node.body[0]
    if isinstance(first, ast.Expr) and isinstance(first.value, ast.Constant) and isinstance(first.value.value, str):
        return first.end_lineno - first.lineno + 1
    return 0


def long_functions(source: str, module: str, limit: int = MAX_LINES) -> list[str]:
    """``module:name (N lines)`` for each function of ``source`` longer than ``limit`` lines
    (docstring excluded); nested functions and methods are named ``outer.inner``."""
    found: list[str] = []

    def visit(node: ast.AST, prefix: str) -> None:
        for child in ast.iter_child_nodes(node):
            if isinstance(child, ast.FunctionDef | ast.AsyncFunctionDef):
                name = prefix + child.name
                lines = child.end_lineno - child.lineno + 1 - _docstring_lines(child)
                if lines > limit:
                    found.append(f"{module}:{name} ({lines} lines)")
                visit(child, name + ".")
            elif isinstance(child, ast.ClassDef):
                visit(child, prefix + child.name + ".")
            else:
                visit(child, prefix)

    visit(ast.parse(source), "")
    return found


def _modules(root: Path = ROOT, package: str = PACKAGE) -> dict[str, tuple[Path, bool]]:
    """Dotted name -> (file, whether it is a package ``__init__``) of every module under ``root``."""
    modules = {}
    for path in sorted(root.rglob("*.py")):
        parts = [package, *path.relative_to(root).with_suffix("").parts]
        is_init = parts[-1] == "__init__"
        modules[".".join(parts[:-1] if is_init else parts)] = (path, is_init)
    return modules


def imported_modules(source: str, module: str, is_init: bool, known: set[str]) -> set[str]:
    """The modules of ``known`` that ``source`` (the module ``module``) imports, anywhere in it.

    ``from a import b`` imports the module ``a.b`` where it is one, else the module ``a``.
    """
    found: set[str] = set()
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            found.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = module.split(".") if is_init else module.split(".")[:-1]
                base = base[: len(base) - (node.level - 1)]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            for alias in node.names:
                found.add(f"{target}.{alias.name}" if f"{target}.{alias.name}" in known else target)
    return {name for name in found if name in known and name != module}


def import_cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module in ``graph`` (module -> the
    modules it imports), each sorted, found with Tarjan's algorithm (iteratively).

    Example:
        >>> import_cycles({"a": {"b"}, "b": {"a", "c"}, "c": set(), "d": {"d"}})
        [['a', 'b']]
    """
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    cycles: list[list[str]] = []
    for start in graph:
        if start in index:
            continue
        work = [(start, iter(sorted(graph[start])))]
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
                    work.append((child, iter(sorted(graph.get(child, ())))))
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
                    cycles.append(sorted(component))
    return sorted(cycles)


def package_graph() -> dict[str, set[str]]:
    modules = _modules()
    known = set(modules)
    return {
        name: imported_modules(path.read_text(encoding="utf-8"), name, is_init, known)
        for name, (path, is_init) in modules.items()
    }


def test_long_function_finder():
    def body(indent: int, count: int) -> str:
        return "".join(" " * indent + f"x{i} = {i}\n" for i in range(count))

    source = (
        "def short():\n    \"\"\"A docstring\n\n    of three lines.\"\"\"\n" + body(4, 59)  # 60 without it
        + "class A:\n    def long(self):\n" + body(8, 60)  # 61
        + "def outer():\n    def inner():\n" + body(8, 59) + "    return inner\n"  # 62, inner 60
    )  # fmt: skip
    assert long_functions(source, "m") == ["m:A.long (61 lines)", "m:outer (62 lines)"]
    assert long_functions(source, "m", limit=59) == [
        "m:short (60 lines)", "m:A.long (61 lines)", "m:outer (62 lines)", "m:outer.inner (60 lines)"
    ]  # fmt: skip


def test_import_graph_reads_every_form():
    known = {"kstereo.a", "kstereo.a.b", "kstereo.a.c", "kstereo.d"}
    source = (
        "import kstereo.d\n"
        "from . import c\n"  # a sibling module
        "from kstereo.a import helper\n"  # a name: the package's __init__
        "def f():\n    from ..d import thing\n"  # lazy and relative
    )
    assert imported_modules(source, "kstereo.a.b", False, known) == {"kstereo.d", "kstereo.a.c", "kstereo.a"}
    assert imported_modules("from .b import x\n", "kstereo.a", True, known) == {"kstereo.a.b"}


def test_cycle_finder():
    graph = {"a": {"b"}, "b": {"c"}, "c": {"a", "d"}, "d": {"e"}, "e": {"d"}, "f": {"a"}}
    assert import_cycles(graph) == [["a", "b", "c"], ["d", "e"]]
    assert import_cycles({"a": {"b"}, "b": set()}) == []


def test_no_function_is_longer_than_60_lines():
    assert (ROOT / "evaluation" / "domains.py").is_file()  # the walk reads the package
    found = []
    for name, (path, _) in _modules().items():
        found += long_functions(path.read_text(encoding="utf-8"), name)
    allowed = [entry for entry in found if entry.split(" ")[0] in LONG_FUNCTIONS_ALLOWED]
    assert len(allowed) == len(LONG_FUNCTIONS_ALLOWED), "an allowed function is short now: drop it from the list"
    found = [entry for entry in found if entry not in allowed]
    assert not found, f"functions over {MAX_LINES} lines (docstring excluded):\n" + "\n".join(found)


def test_no_import_cycles():
    graph = package_graph()
    assert "kstereo.evaluation.report" in graph["kstereo.evaluation.domains"]  # the graph has edges
    cycles = import_cycles(graph)
    assert not cycles, "modules that import each other (directly or around a circle):\n" + "\n".join(
        " <-> ".join(cycle) for cycle in cycles
    )
