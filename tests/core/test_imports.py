"""The import graph, parsed (ast) rather than imported: no cycles in remos_blender or model_core,
model_core never reaches Blender, and the add-on reaches model_core only through the pipeline,
checkpoints and the rig wing, plus the few small modules that carries with it."""
from __future__ import annotations

import ast
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
# remos_blender -> model_core: the generation path, checkpoints, the rig wing (rig.*), and
# settings and config (the one settings object the CLI shares, and the defaults the panel shows), skeleton (the joint-set type the mapping
# speaks), normalization (the Y-up/Z-up axis convention), devices (the one device resolver),
# threads (the one CPU-thread default), rotations (the quaternion and Euler math the bake writes).
ALLOWED_CORE = {"pipeline", "settings", "config", "checkpoint", "skeleton", "normalization", "rotations", "devices", "threads"}
# Checkpoint import of the authors' released weights (Add model... in the preferences).
ALLOWED_MODULES = {"model_core.official.importer", "model_core.official.release"}
# The demo script (python -m remos_blender.demo) keys its actor with model_core's choreography and
# colours and writes its pictures with model_core's preview, as the CLI's previews do.
ALLOWED_FOR = {"remos_blender.demo": {"choreography", "preview"}}


def _module_name(path: Path, package: str) -> str:
    rel = path.relative_to(REPO / package).with_suffix("")
    parts = [p for p in rel.parts if p != "__init__"]
    return ".".join([package, *parts])


def _imports(package: str) -> dict[str, set[str]]:
    """{module: modules it imports anywhere in its body (lazy ones too)}, as dotted names."""
    graph = {}
    for path in sorted((REPO / package).rglob("*.py")):
        name = _module_name(path, package)
        is_pkg = path.name == "__init__.py"
        base = name.split(".") if is_pkg else name.split(".")[:-1]
        found = set()
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Import):
                found |= {a.name for a in node.names}
            elif isinstance(node, ast.ImportFrom):
                root = ".".join(base[:len(base) - node.level + 1]) if node.level else ""
                mod = ".".join(p for p in (root, node.module or "") if p)
                if not (name + ".").startswith(mod + "."):   # `from . import x` does not import the package back
                    found.add(mod)
                found |= {f"{mod}.{a.name}" for a in node.names}   # `from . import x` imports module x
        graph[name] = found
    for name, found in graph.items():  # keep edges to modules of the package, drop attribute names
        graph[name] = {m for m in found if m in graph and m != name} | {m for m in found if not m.startswith(package)}
    return graph


def _cycle(graph: dict[str, set[str]]) -> list[str] | None:
    state: dict[str, int] = {}

    def visit(node: str, path: list[str]) -> list[str] | None:
        state[node] = 1
        for nxt in sorted(graph.get(node, ())):
            if nxt not in graph:
                continue
            if state.get(nxt) == 1:
                return path[path.index(nxt):] + [nxt] if nxt in path else [node, nxt]
            if nxt not in state:
                found = visit(nxt, path + [nxt])
                if found:
                    return found
        state[node] = 2
        return None

    for start in sorted(graph):
        if start not in state:
            found = visit(start, [start])
            if found:
                return found
    return None


def test_no_import_cycles():
    for package in ("remos_blender", "model_core"):
        graph = {m: {d for d in deps if d.startswith(package)} for m, deps in _imports(package).items()}
        cycle = _cycle(graph)
        assert cycle is None, f"{package} import cycle: {' -> '.join(cycle)}"


def test_model_core_never_imports_blender_or_the_addon():
    for module, deps in _imports("model_core").items():
        bad = {d for d in deps if d.split(".")[0] in ("bpy", "mathutils", "bpy_extras", "remos_blender")}
        assert not bad, f"{module} imports {sorted(bad)}"


def _allowed_module(dep: str) -> bool:
    """An allowed module, a name inside one, or a package on the way to one (model_core.official)."""
    return any(dep == m or dep.startswith(m + ".") or m.startswith(dep + ".") for m in ALLOWED_MODULES)


def test_the_addon_reaches_model_core_only_through_the_pipeline_checkpoints_and_the_rig_wing():
    used = set()
    for module, deps in _imports("remos_blender").items():
        for dep in deps:
            if dep.startswith("model_core."):
                top = dep.split(".")[1]   # model_core.<top>[.name]
                used.add(top)
                assert (top == "rig" or top in ALLOWED_CORE | ALLOWED_FOR.get(module, set())
                        or _allowed_module(dep)), f"{module} reaches {dep}"
    assert {"pipeline", "checkpoint", "rig"} <= used


def _folder(module: str) -> str:
    """model_core.rig.fit -> 'rig'; model_core.sampler -> '' (the package's top floor)."""
    parts = module.split(".")
    return parts[1] if len(parts) > 2 else ""


def test_the_denoising_loop_imports_no_repair():
    """sampler.py is the loop only: the repairs are attached by the pipeline."""
    deps = _imports("model_core")["model_core.sampler"]
    repairs = {d for d in deps if d.startswith("model_core.repairs") and d != "model_core.repairs.base"}
    assert not repairs, f"the sampler imports repairs {sorted(repairs)}"
    assert not {d for d in deps if d.startswith("model_core.rig.") and d != "model_core.rig.solve"}


def test_model_core_folders_import_one_way():
    """Folder to folder the imports form no loop (rig <-> motion, rig <-> repairs, ...)."""
    edges: dict[str, set[str]] = {}
    for module, deps in _imports("model_core").items():
        here = _folder(module)
        for dep in deps:
            if dep.startswith("model_core.") and here and _folder(dep) and _folder(dep) != here:
                edges.setdefault(here, set()).add(_folder(dep))
    cycle = _cycle(edges)
    assert cycle is None, f"model_core folders import in a loop: {' -> '.join(cycle)}"
    assert "repairs" not in edges.get("rig", set())


def test_the_parser_sees_lazy_and_relative_imports():
    """The checks above would pass on a parser that finds nothing: it must see these edges."""
    graph = _imports("remos_blender")
    assert "model_core.devices" in graph["remos_blender.model_bridge"]         # a lazy `from model_core.x import`
    assert "model_core.pipeline" in graph["remos_blender.model_bridge"]        # a lazy `from model_core import x`
    assert "model_core.official.importer" in graph["remos_blender.preferences"]   # lazy, inside an operator
    assert "model_core.rig.mapping" in graph["remos_blender.scene_io"]         # a module-level import
    assert "remos_blender.mapping_list" in graph["remos_blender.properties"]
    assert "remos_blender.scene_io" in graph["remos_blender.model_bridge"]     # a lazy `from . import`
    assert _cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
