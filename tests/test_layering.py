"""The layering of the subpackages: data flows one way (rig + pose -> images -> features ->
pose -> report or stream), and each subpackage's docstring says what it may import
("May import: core, rig."); this test holds every import in the source to that line, and the
declared lines to a one-way order (no two subpackages allowed to import each other, even through
others).  Imports inside functions count too (the graph of :mod:`test_imports`)."""

import ast
import re

from test_imports import SRC, _cycles, graph

ALL = "every gridvision subpackage"


def declared() -> dict:
    """subpackage -> set of subpackages its docstring allows (None: every one)."""
    out = {}
    for init in sorted(SRC.glob("*/__init__.py")):
        doc = ast.get_docstring(ast.parse(init.read_text())) or ""
        m = re.search(r"May import:\s*(.*?)(?:\.\s*$|\.\n|\n\n|$)", doc, re.S)
        assert m, f"{init}: the docstring has no 'May import:' line"
        text = " ".join(m.group(1).split())
        if text.startswith(ALL):
            out[init.parent.name] = None
        elif text.startswith("nothing of gridvision"):
            out[init.parent.name] = set()
        else:
            out[init.parent.name] = {x.strip() for x in text.split(",")}
    return out


def package_of(module: str) -> str | None:
    parts = module.split(".")
    return parts[1] if len(parts) > 1 and (SRC / parts[1]).is_dir() else None


def violations(edges: dict, allowed: dict) -> list:
    bad = []
    for m, targets in edges.items():
        a = package_of(m)
        if a is None:
            continue  # the top-level package: re-exports only
        for t in targets:
            b = package_of(t)
            if t == "gridvision":
                bad.append((m, t, "a subpackage imports the top-level package"))
            elif b is not None and b != a and allowed[a] is not None and b not in allowed[a]:
                bad.append((m, t, f"{a} may not import {b}"))
    return sorted(bad)


def test_the_checker_sees_a_layering_violation():
    allowed = {"core": set(), "rig": {"core"}}
    edges = {"gridvision.rig.spec": {"gridvision.core.config"}, "gridvision.core.config": {"gridvision.rig.spec"}}
    assert violations(edges, allowed) == [("gridvision.core.config", "gridvision.rig.spec", "core may not import rig")]
    assert violations({"gridvision.rig.spec": {"gridvision"}}, allowed)[0][2].startswith("a subpackage")


def test_every_subpackage_declares_what_it_may_import():
    allowed = declared()
    assert {"core", "rig", "io", "motion", "render", "encoder", "tools", "cli"} <= set(allowed)
    for pkg, deps in allowed.items():
        if deps is not None:
            assert deps <= set(allowed), f"{pkg} names an unknown subpackage: {deps - set(allowed)}"
            assert pkg not in deps


def test_the_declared_layers_are_one_way():
    allowed = declared()
    edges = {p: (set(allowed) - {p} if d is None else d) for p, d in allowed.items()}
    assert _cycles(edges) == []
    # the data flow, stage by stage
    order = ["core", "rig", "io", "motion", "render"]
    for i, p in enumerate(order):
        assert allowed[p] <= set(order[:i]), p
    assert "render" in allowed["encoder"]  # for the photometric refinement's forward model only:
    # test_the_encoder_uses_only_the_renderers_forward_model
    assert all("tools" not in (d or set()) for p, d in allowed.items() if p not in ("cli", "tools"))


def test_every_import_keeps_to_the_declared_layers():
    edges, _ = graph()
    assert "gridvision.encoder.judge" in edges["gridvision.encoder.tracking"]  # it read the graph
    assert violations(edges, declared()) == []


def test_the_encoder_uses_only_the_renderers_forward_model():
    """The encoder turns frames into poses; the renderer makes frames.  The one thing of the
    renderer the encoder may use is the expected image (gridvision.render.expected), the forward
    model its photometric refinement fits, and only from gridvision.encoder.refine."""
    edges, _ = graph()
    uses = sorted(
        (m, t)
        for m, targets in edges.items()
        if package_of(m) == "encoder"
        for t in targets
        if package_of(t) == "render"
    )
    assert uses == [("gridvision.encoder.refine", "gridvision.render.expected")]


def test_no_walls():
    """At most 5 functions over 120 lines; a compiled kernel may stay long where numba needs it,
    and says so in its docstring."""
    long_ones = []
    for p in SRC.rglob("*.py"):
        for n in ast.walk(ast.parse(p.read_text())):
            if isinstance(n, (ast.FunctionDef, ast.AsyncFunctionDef)) and n.end_lineno - n.lineno + 1 > 120:
                long_ones.append((p.relative_to(SRC).as_posix(), n))
    assert len(long_ones) <= 5, [f"{f}:{n.name}" for f, n in long_ones]
    for f, n in long_ones:
        compiled = any("njit" in ast.unparse(d) or "jit" in ast.unparse(d) for d in n.decorator_list)
        if compiled:
            assert "Long on purpose" in (ast.get_docstring(n) or ""), f"{f}:{n.name}"
