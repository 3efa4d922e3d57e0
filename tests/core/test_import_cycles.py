"""No import cycles among the add-on's modules — counting imports inside functions too, which
would otherwise hide a cycle until the day someone moves one to the top of its module."""
import ast
import pathlib

REPO = pathlib.Path(__file__).resolve().parents[2]
PRODUCT = ["__init__.py", "addon.py", "cli.py", "commands", "core", "blender", "operators",
           "panels"]


def modules(root: pathlib.Path, entries=PRODUCT):
    """{dotted module name relative to ``root`` ('' for root/__init__.py): path}."""
    out = {}
    for entry in entries:
        path = root / entry
        if not path.exists():
            continue
        for f in [path] if path.is_file() else sorted(path.rglob("*.py")):
            parts = f.relative_to(root).with_suffix("").parts
            if parts[-1] == "__init__":
                parts = parts[:-1]
            out[".".join(parts)] = f
    return out


def import_graph(root: pathlib.Path, entries=PRODUCT):
    """{module: {(imported module, line)}} for relative imports anywhere in a module's text."""
    mods = modules(root, entries)
    graph = {}
    for name, path in mods.items():
        package = name.split(".") if path.name == "__init__.py" else name.split(".")[:-1]
        package = [p for p in package if p]
        edges = set()
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if not (isinstance(node, ast.ImportFrom) and node.level):
                continue
            base = package[: len(package) - (node.level - 1)]
            target = ".".join(base + (node.module.split(".") if node.module else []))
            for alias in node.names:
                sub = f"{target}.{alias.name}" if target else alias.name
                edges.add((sub if sub in mods else target, node.lineno))
        graph[name] = {(t, line) for t, line in edges if t in mods and t != name}
    return graph


def cycles(graph):
    """The strongly connected components with more than one module (Tarjan), each sorted."""
    index, low, stack, on_stack, found = {}, {}, [], set(), []
    adjacency = {m: sorted({t for t, _ in edges}) for m, edges in graph.items()}

    def visit(v):
        work = [(v, iter(adjacency[v]))]
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        while work:
            node, children = work[-1]
            child = next(children, None)
            if child is None:
                work.pop()
                if work:
                    low[work[-1][0]] = min(low[work[-1][0]], low[node])
                if low[node] == index[node]:
                    component = []
                    while True:
                        w = stack.pop()
                        on_stack.discard(w)
                        component.append(w)
                        if w == node:
                            break
                    if len(component) > 1:
                        found.append(sorted(component))
            elif child not in index:
                index[child] = low[child] = len(index)
                stack.append(child)
                on_stack.add(child)
                work.append((child, iter(adjacency[child])))
            elif child in on_stack:
                low[node] = min(low[node], index[child])

    for m in sorted(adjacency):
        if m not in index:
            visit(m)
    return found


def describe(graph, component):
    members = set(component)
    return "; ".join(f"{m} → {t} (line {line})" for m in component for t, line in sorted(graph[m])
                     if t in members)


def test_the_add_on_has_no_import_cycle():
    graph = import_graph(REPO)
    assert "core.fitting.pipeline.fitter" in graph and "operators.fit_ops" in graph
    found = cycles(graph)
    assert not found, "import cycles:\n" + "\n".join(describe(graph, c) for c in found)


def test_a_planted_cycle_is_caught(tmp_path):
    """The check itself: a cycle through an import inside a function, and a longer one."""
    pkg = tmp_path / "core"
    (pkg / "sub").mkdir(parents=True)
    (pkg / "__init__.py").write_text("")
    (pkg / "sub" / "__init__.py").write_text("")
    (pkg / "a.py").write_text("from .b import f\n")
    (pkg / "b.py").write_text("def f():\n    from . import a\n    return a\n")
    (pkg / "c.py").write_text("from .sub import d\n")
    (pkg / "sub" / "d.py").write_text("from . import e\n")
    (pkg / "sub" / "e.py").write_text("from ..c import x\n")
    (pkg / "ok.py").write_text("from .sub import e\n")
    found = cycles(import_graph(tmp_path, ["core"]))
    assert sorted(found) == [["core.a", "core.b"], ["core.c", "core.sub.d", "core.sub.e"]]
