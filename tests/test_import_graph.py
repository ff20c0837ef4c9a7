"""The import graph of nsmass (issue 45): no cycles between modules, function-level imports
included, and the layers point one way (``model`` never imports ``inference``, ``observation``
never imports ``survey``).  Read from the source by ``ast``, not by importing it."""

import ast
from pathlib import Path

SRC = Path(__file__).resolve().parents[1] / "src" / "nsmass"
LOWER = {"model": ("inference", "observation", "survey", "studies", "forecast", "cli", "plots"),
         "observation": ("inference", "survey", "studies", "forecast", "cli"),
         "inference": ("studies", "forecast", "cli")}


def _modules():
    out = {}
    for p in SRC.rglob("*.py"):
        parts = ("nsmass",) + p.relative_to(SRC).with_suffix("").parts
        name = ".".join(parts[:-1] if parts[-1] == "__init__" else parts)
        out[name] = p
    return out


def _imports(name, path, modules):
    """The nsmass modules that ``name`` imports anywhere in its file (a package's ``__init__``
    counts only where a name imported from it is a submodule)."""
    pkg = name if path.name == "__init__.py" else name.rsplit(".", 1)[0]
    found = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            found.update(a.name for a in node.names if a.name in modules)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = pkg.split(".")
                base = base[:len(base) - node.level + 1]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            subs = [f"{target}.{a.name}" for a in node.names if f"{target}.{a.name}" in modules]
            if subs:
                found.update(subs)
            elif target in modules and not modules[target].name == "__init__.py":
                found.add(target)
    found.discard(name)
    return found


def _graph():
    modules = _modules()
    return {m: _imports(m, p, modules) for m, p in modules.items()}


def _cycles(graph):
    """Strongly connected components of more than one module (Tarjan)."""
    index, low, stack, on, out, counter = {}, {}, [], set(), [], [0]

    def visit(v):
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in graph.get(v, ()):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in graph:
        if v not in index:
            visit(v)
    return out


def test_the_graph_is_read():
    g = _graph()
    assert "nsmass.inference.source" in g["nsmass.inference.fit"]  # (a function-level import, found)
    assert "nsmass.model.instrument" in g["nsmass.inference.source"]


def test_no_import_cycles():
    assert _cycles(_graph()) == []


def test_layers_point_one_way():
    bad = [(m, d) for m, deps in _graph().items() for d in deps
           for layer, above in LOWER.items() if m.startswith(f"nsmass.{layer}")
           for up in above if d.startswith(f"nsmass.{up}")]
    assert bad == []


def test_a_cycle_would_be_found():
    assert _cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
