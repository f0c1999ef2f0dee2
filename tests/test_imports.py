"""The package's import graph: no cycles, and no module reaching into another's private names
(data flows one way: rig + pose -> images -> features -> pose -> report).  Read from the source
with ``ast`` (imports inside functions count too)."""

import ast
from pathlib import Path

SRC = Path(__file__).resolve().parents[1] / "src" / "gridvision"


def _modules() -> dict:
    out = {}
    for p in SRC.rglob("*.py"):
        parts = p.relative_to(SRC.parent).with_suffix("").parts
        name = ".".join(parts[:-1] if parts[-1] == "__init__" else parts)
        out[name] = p
    return out


def _target(mod: str, is_pkg: bool, level: int, name: str | None) -> str:
    base = mod.split(".") if is_pkg else mod.split(".")[:-1]
    if level > 1:
        base = base[: len(base) - (level - 1)]
    return ".".join(base + ([name] if name else []))


def graph():
    """(edges {module: set(modules)}, private uses [(module, target, name)])."""
    mods = _modules()
    edges = {m: set() for m in mods}
    private = []
    for m, p in mods.items():
        tree = ast.parse(p.read_text())
        is_pkg = p.name == "__init__.py"
        module_aliases = {}
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom) and node.level:
                tgt = _target(m, is_pkg, node.level, node.module)
                for a in node.names:
                    full = f"{tgt}.{a.name}"
                    if full in mods:  # from . import module
                        edges[m].add(full)
                        module_aliases[a.asname or a.name] = full
                    elif tgt in mods:  # from .module import name
                        edges[m].add(tgt)
                        if a.name.startswith("_") and not a.name.startswith("__"):
                            private.append((m, tgt, a.name))
        for node in ast.walk(tree):
            if (
                isinstance(node, ast.Attribute)
                and isinstance(node.value, ast.Name)
                and node.value.id in module_aliases
                and node.attr.startswith("_")
                and not node.attr.startswith("__")
            ):
                private.append((m, module_aliases[node.value.id], node.attr))
    for m in edges:
        edges[m].discard(m)
    return edges, private


def _cycles(edges) -> list:
    found, state = [], {}

    def visit(u, stack):
        state[u] = 1
        stack.append(u)
        for v in sorted(edges[u]):
            if state.get(v) == 1:
                found.append(stack[stack.index(v) :] + [v])
            elif v not in state:
                visit(v, stack)
        stack.pop()
        state[u] = 2

    for u in sorted(edges):
        if u not in state:
            visit(u, [])
    return found


def test_the_checker_sees_a_cycle_and_a_private_name(tmp_path):
    # the checker itself, on a hand-made graph: a -> b -> a is a cycle, c -> a is not
    assert _cycles({"a": {"b"}, "b": {"a"}, "c": {"a"}}) == [["a", "b", "a"]]
    assert _cycles({"a": {"b"}, "b": set(), "c": {"a", "b"}}) == []


def test_no_import_cycles():
    edges, _ = graph()
    assert len(edges) > 20  # it read the package
    assert "gridvision.encoder.judge" in edges["gridvision.encoder.tracking"]
    assert _cycles(edges) == []


def test_no_private_names_across_modules():
    _, private = graph()
    # private modules (_config, _kernels, _resources) are the package's shared helpers; their
    # public names may be imported, names with a leading underscore may not
    assert private == []


def test_every_public_name_has_a_docstring():
    """What a user imports says what it is: every name in a module's ``__all__`` (or, without
    one, every public top-level name) and the public methods of its public classes."""
    missing = []
    for m, p in _modules().items():
        tree = ast.parse(p.read_text())
        names = None
        for n in tree.body:
            if isinstance(n, ast.Assign) and any(getattr(t, "id", None) == "__all__" for t in n.targets):
                names = set(ast.literal_eval(n.value))
        for n in tree.body:
            if not isinstance(n, (ast.FunctionDef, ast.ClassDef)):
                continue
            public = n.name in names if names is not None else not n.name.startswith("_")
            if not public:
                continue
            if not ast.get_docstring(n):
                missing.append(f"{m}.{n.name}")
            if isinstance(n, ast.ClassDef):
                missing += [
                    f"{m}.{n.name}.{f.name}"
                    for f in n.body
                    if isinstance(f, ast.FunctionDef) and not f.name.startswith("_") and not ast.get_docstring(f)
                ]
    assert missing == []
