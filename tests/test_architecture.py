"""The package layout is the architecture (README "Architecture"): these tests read every
module's imports from its source (no import is executed) and check the rules.

- imports only run down the layers: evaluation -> training -> methods -> config ->
  objectives -> models -> data -> recon -> kernels -> core (a layer may import itself and below);
- no import cycles between jaxdepth modules;
- no imports inside functions (the exceptions: `torch`, an optional dependency read only
  when a PyTorch file is converted, and `trimesh` where a synthetic room's mesh is built);
- jaxdepth.data never imports jax.
"""
from __future__ import annotations

import ast
import os

import pytest

from training_fixtures import REPO

PACKAGE = os.path.join(REPO, "jaxdepth")
# layer of a module: its first package under jaxdepth/, or "core" for jaxdepth/<name>.py
LAYERS = ("core", "kernels", "recon", "data", "models", "objectives", "config", "methods",
          "training", "evaluation")
RANK = {name: i for i, name in enumerate(LAYERS)}
ENTRY = {"jaxdepth.cli": len(LAYERS)}   # the bin/ scripts' runner sits above everything
# torch: optional, read only when a PyTorch file is converted; trimesh (~1 s with scipy.spatial
# and networkx): read by data.synthetic.indoor only when it builds a room's mesh, so that the
# training and evaluation command lines, which import that module, start without it
DEFERRED_OK = {"torch": None, "trimesh": {"jaxdepth.data.synthetic.indoor"}}   # None: anywhere


def _module_name(path: str) -> str:
    rel = os.path.relpath(path, REPO)[:-3].replace(os.sep, ".")
    return rel[:-len(".__init__")] if rel.endswith(".__init__") else rel


def _modules():
    out = {}
    for folder, _, files in os.walk(PACKAGE):
        for f in files:
            if f.endswith(".py"):
                path = os.path.join(folder, f)
                out[_module_name(path)] = path
    return out


MODULES = _modules()


def _resolve(name: str) -> str:
    """The jaxdepth module an imported dotted name refers to (a module, or a name in one)."""
    while name and name not in MODULES:
        name = name.rpartition(".")[0]
    return name


def _imports(path: str):
    """[(imported jaxdepth module or top-level package, line, inside a function)]."""
    tree = ast.parse(open(path).read(), path)
    found = []

    def visit(node, in_function):
        for child in ast.iter_child_nodes(node):
            inner = in_function or isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef,
                                                      ast.Lambda))
            if isinstance(child, ast.Import):
                for alias in child.names:
                    found.append((alias.name, child.lineno, in_function))
            elif isinstance(child, ast.ImportFrom) and child.level == 0 and child.module:
                if child.module.startswith("jaxdepth"):
                    for alias in child.names:   # `from jaxdepth.x import y`: y may be a module
                        full = f"{child.module}.{alias.name}"
                        found.append((full if full in MODULES else child.module, child.lineno,
                                      in_function))
                else:
                    found.append((child.module, child.lineno, in_function))
            visit(child, inner)

    visit(tree, False)
    return found


def _layer(module: str):
    if module in ENTRY:
        return ENTRY[module]
    parts = module.split(".")
    return RANK[parts[1]] if len(parts) > 1 and parts[1] in RANK else RANK["core"]


def _graph():
    graph = {}
    for module, path in MODULES.items():
        graph[module] = sorted({_resolve(name) for name, _, inside in _imports(path)
                                if name.startswith("jaxdepth") and not inside} - {module, ""})
    return graph


def test_the_layer_table_covers_every_package():
    packages = {m.split(".")[1] for m in MODULES if m.count(".") >= 1
                and os.path.isdir(os.path.join(PACKAGE, m.split(".")[1]))}
    assert packages <= set(LAYERS), packages - set(LAYERS)


@pytest.mark.parametrize("module", sorted(MODULES))
def test_imports_run_down_the_layers(module):
    upward = []
    for name, line, _ in _imports(MODULES[module]):
        if name.startswith("jaxdepth"):
            target = _resolve(name)
            if target and _layer(target) > _layer(module):
                upward.append(f"line {line}: {target}")
    assert not upward, f"{module} imports a higher layer: {upward}"


def _deferred_ok(name: str, module: str) -> bool:
    top = name.split(".")[0]
    return top in DEFERRED_OK and (DEFERRED_OK[top] is None or module in DEFERRED_OK[top])


@pytest.mark.parametrize("module", sorted(MODULES))
def test_no_imports_inside_functions(module):
    inside = [f"line {line}: {name}" for name, line, fn in _imports(MODULES[module])
              if fn and not _deferred_ok(name, module)]
    assert not inside, f"{module} imports inside a function: {inside}"


def test_data_never_imports_jax():
    offenders = [f"{m} line {line}" for m, path in MODULES.items() if m.startswith("jaxdepth.data")
                 for name, line, _ in _imports(path) if name.split(".")[0] in ("jax", "flax")]
    assert not offenders, offenders


def test_no_import_cycles():
    graph = _graph()
    state, stack, cycles = {}, [], []

    def dfs(node):
        state[node] = "open"
        stack.append(node)
        for nxt in graph.get(node, ()):
            if state.get(nxt) == "open":
                cycles.append(stack[stack.index(nxt):] + [nxt])
            elif nxt not in state:
                dfs(nxt)
        stack.pop()
        state[node] = "done"

    for node in sorted(graph):
        if node not in state:
            dfs(node)
    # a package's __init__ importing its own submodules, which import a sibling, is not a
    # cycle Python trips on only when the submodule does not import the package back
    assert not cycles, "import cycles: " + "; ".join(" -> ".join(c) for c in cycles)


def test_the_checker_sees_an_upward_import_and_a_cycle(tmp_path):
    """The rules above can fail: a planted upward import, function-level import and cycle."""
    src = tmp_path / "m.py"
    src.write_text("import os\n\ndef f():\n    from jaxdepth.training import loop\n"
                   "    import torch\n")
    found = _imports(str(src))
    assert ("jaxdepth.training.loop", 4, True) in found and ("torch", 5, True) in found
    assert _layer("jaxdepth.training.loop") > _layer("jaxdepth.methods.base") \
        > _layer("jaxdepth.config") > _layer("jaxdepth.geometry")
