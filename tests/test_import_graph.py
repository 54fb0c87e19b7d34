"""The modules of `landing_jax` import each other without a cycle, counting imports inside
functions too (a function-local import hides a cycle from Python's import order, not from the
design). Pure `ast`: nothing of the package (and so no JAX) is imported."""

import ast
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1] / "landing_jax"


def _modules(root: Path = PACKAGE) -> dict[str, Path]:
    """Return {dotted module name: file}; a package is named by its `__init__.py`."""
    modules = {}
    for path in root.rglob("*.py"):
        parts = path.relative_to(root.parent).with_suffix("").parts
        if parts[-1] == "__init__":
            parts = parts[:-1]
        modules[".".join(parts)] = path
    return modules


def import_graph(root: Path = PACKAGE) -> dict[str, set[str]]:
    """Return {module: modules of the package it imports}, with every import statement (at
    module level or inside functions, classes, `if` blocks) and relative imports resolved. An
    import of a package is an edge to its `__init__`; `from p import x` is an edge to the module
    `p.x` where that is a module or subpackage, else to `p`."""
    modules = _modules(root)
    graph = {name: set() for name in modules}
    for name, path in modules.items():
        is_package = path.name == "__init__.py"
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            targets = []
            if isinstance(node, ast.Import):
                targets = [alias.name for alias in node.names]
            elif isinstance(node, ast.ImportFrom):
                if node.level:
                    base = name.split(".") if is_package else name.split(".")[:-1]
                    base = base[: len(base) - (node.level - 1)]
                    source = ".".join(base + ([node.module] if node.module else []))
                else:
                    source = node.module or ""
                for alias in node.names:
                    sub = f"{source}.{alias.name}"
                    targets.append(sub if sub in modules else source)
            graph[name].update(t for t in targets if t in modules and t != name)
    return graph


def strongly_connected(graph: dict[str, set[str]]) -> list[set[str]]:
    """Return the strongly connected components of `graph` with more than one module (each
    holds every module on some cycle through the others)."""
    index, low, stack, on_stack, components = {}, {}, [], set(), []

    def visit(node):
        index[node] = low[node] = len(index)
        stack.append(node)
        on_stack.add(node)
        for nxt in sorted(graph[node]):
            if nxt not in index:
                visit(nxt)
                low[node] = min(low[node], low[nxt])
            elif nxt in on_stack:
                low[node] = min(low[node], index[nxt])
        if low[node] == index[node]:
            component = set()
            while (member := stack.pop()) != node:
                on_stack.discard(member)
                component.add(member)
            on_stack.discard(node)
            component.add(node)
            if len(component) > 1:
                components.append(component)

    for node in sorted(graph):
        if node not in index:
            visit(node)
    return components


def find_cycle(graph: dict[str, set[str]], within: set[str]) -> list[str]:
    """Return a shortest cycle [m0, m1, ..., m0] through the first module of `within` (a strongly
    connected component of `graph`)."""
    start = min(within)
    paths, queue = {start: [start]}, [start]
    for node in queue:  # breadth first
        for nxt in sorted(graph[node] & within):
            if nxt == start:
                return paths[node] + [start]
            if nxt not in paths:
                paths[nxt] = paths[node] + [nxt]
                queue.append(nxt)
    raise AssertionError("not a strongly connected component")


def test_the_graph_sees_relative_and_function_local_imports():
    graph = import_graph()
    assert "landing_jax.pipeline._solve" in graph["landing_jax.pipeline"]
    assert "landing_jax.pipeline" in graph["landing_jax.cli"]  # inside a function


def test_landing_jax_has_no_import_cycle():
    graph = import_graph()
    found = [f"{' -> '.join(find_cycle(graph, c))}  (component: {', '.join(sorted(c))})"
             for c in strongly_connected(graph)]
    assert not found, "import cycles in landing_jax:\n" + "\n".join(found)
