"""No import cycles in ``playful``, and every module imports on its own in a fresh interpreter.

The graph is read from the source with ``ast``. An edge ``a -> b`` means that importing or
running ``a`` imports ``b``: module-level imports (class bodies included, ``if TYPE_CHECKING:``
blocks not) and imports inside functions both count, since a cycle dodged by moving an import
into a function is still a cycle. Importing ``x.y.z`` also runs the packages ``x`` and ``x.y``,
except the importer's own enclosing packages, which are already being imported.
"""

from __future__ import annotations

import ast
import functools
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "playful"


def module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


MODULES = {module_name(p): p for p in sorted(PACKAGE.rglob("*.py"))}


def _is_type_checking(test: ast.expr) -> bool:
    return getattr(test, "id", getattr(test, "attr", None)) == "TYPE_CHECKING"


def _imports(nodes, in_function: bool = False):
    """``(Import | ImportFrom, in_function)`` for every import in ``nodes`` and below."""
    for node in nodes:
        if isinstance(node, ast.If) and _is_type_checking(node.test):
            yield from _imports(node.orelse, in_function)  # the body runs for type checkers only
            continue
        if isinstance(node, (ast.Import, ast.ImportFrom)):
            yield node, in_function
        inside = in_function or isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef))
        yield from _imports(ast.iter_child_nodes(node), inside)


def _targets(module: str, node: ast.Import | ast.ImportFrom) -> list[str]:
    if isinstance(node, ast.Import):
        return [alias.name for alias in node.names]
    base = node.module or ""
    if node.level:  # relative: resolve against the importing module's package
        package = module if MODULES[module].name == "__init__.py" else module.rpartition(".")[0]
        package = package.rsplit(".", node.level - 1)[0] if node.level > 1 else package
        base = f"{package}.{base}" if base else package
    return [f"{base}.{a.name}" if f"{base}.{a.name}" in MODULES else base for a in node.names]


@functools.cache
def import_edges() -> dict[tuple[str, str], bool]:
    """``{(importer, imported): only_inside_functions}`` among playful's modules."""
    edges: dict[tuple[str, str], bool] = {}
    for module, path in MODULES.items():
        enclosing = {module.rsplit(".", i)[0] for i in range(1, module.count(".") + 1)}
        for node, in_function in _imports([ast.parse(path.read_text(), str(path))]):
            for target in _targets(module, node):
                parts = target.split(".")
                for i in range(1, len(parts) + 1):
                    dep = ".".join(parts[:i])
                    if dep in MODULES and dep != module and (i == len(parts) or dep not in enclosing):
                        edges[(module, dep)] = edges.get((module, dep), True) and in_function
    return edges


def package_of(module: str) -> str:
    """The unit of the package-level graph: a subpackage, or a top-level module of playful."""
    if MODULES[module].name == "__init__.py" or module.count(".") == 1:
        return module
    return module.rpartition(".")[0]


def cycles(edges: dict[tuple[str, str], object]) -> list[list[str]]:
    """The strongly connected components with more than one node (Tarjan), sorted."""
    graph: dict[str, list[str]] = {}
    for a, b in edges:
        graph.setdefault(a, []).append(b)
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    found: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        for w in graph.get(v, ()):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while not component or component[-1] != v:
                component.append(stack.pop())
            if len(component) > 1:
                found.append(sorted(component))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return sorted(found)


def _describe(component: list[str], edges: dict[tuple[str, str], list[str]]) -> str:
    lines = [" <-> ".join(component)]
    for (a, b), why in sorted(edges.items()):
        if a in component and b in component:
            lines += [f"    {a} -> {b}", *(f"        {w}" for w in why)]
    return "\n".join(lines)


def test_no_module_import_cycles():
    edges = {k: ["in a function" if f else "at module level"] for k, f in import_edges().items()}
    found = cycles(edges)
    assert not found, "import cycles among modules:\n" + "\n".join(_describe(c, edges) for c in found)


def test_no_package_import_cycles():
    # A package and its subpackage count as two units: ingest.config -> ingest.vo while
    # ingest.vo.feeder -> ingest.config is a cycle even though no single module repeats.
    edges: dict[tuple[str, str], list[str]] = {}
    for (a, b), in_function in sorted(import_edges().items()):
        if package_of(a) != package_of(b):
            edges.setdefault((package_of(a), package_of(b)), []).append(
                f"{a} -> {b}" + (" (in a function)" if in_function else ""))
    found = cycles(edges)
    assert not found, "import cycles among packages:\n" + "\n".join(_describe(c, edges) for c in found)


# One interpreter imports each module in turn, first forgetting every playful module, so each
# import starts from nothing as it would in a fresh process; third-party modules stay cached.
_IMPORT_EACH = """
import importlib, sys, traceback
failed = []
for name in sys.argv[1:]:
    for loaded in [m for m in sys.modules if m == "playful" or m.startswith("playful.")]:
        del sys.modules[loaded]
    try:
        importlib.import_module(name)
    except BaseException:
        failed.append(name + ":\\n" + traceback.format_exc(limit=-3))
print("\\n".join(failed))
sys.exit(1 if failed else 0)
"""


def test_every_module_imports_on_its_own():
    proc = subprocess.run([sys.executable, "-c", _IMPORT_EACH, *MODULES], cwd=ROOT, capture_output=True,
                          text=True, timeout=600)
    assert proc.returncode == 0, f"modules that fail to import on their own:\n{proc.stdout}{proc.stderr}"


def test_the_graph_sees_imports():
    # Guards the checks above against passing because the parser found nothing.
    source = ("import a\nif TYPE_CHECKING:\n    import b\nelse:\n    import c\n"
              "def f():\n    import d\nclass K:\n    import e\n")
    found = [(node.names[0].name, in_function) for node, in_function in _imports([ast.parse(source)])]
    assert found == [("a", False), ("c", False), ("d", True), ("e", False)]
    edges = import_edges()
    assert edges[("playful.ingest", "playful.ingest.config")] is False
    assert ("playful.ingest.config", "playful.ingest") not in edges  # its own package: already importing
    assert cycles({("a", "b"): 0, ("b", "c"): 0, ("c", "a"): 0, ("c", "d"): 0}) == [["a", "b", "c"]]
