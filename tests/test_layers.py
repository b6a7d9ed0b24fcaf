"""The import contract: every layer imports only the layers below it, and no module imports itself in a loop.

Read from the source (every import statement, at module level or inside a function), so a lazy import
cannot hide an arrow going up.
"""

import ast
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1] / "src" / "motsfusion_jax"

#: what each part of the package may import (besides itself and `motsfusion_jax.version`, a leaf)
ALLOWED = {
    "core": set(),
    "host": set(),
    "scenes": {"core", "host"},
    "tracking": {"core", "host"},
    "evaluation": {"core", "host"},
    "prior": {"core", "host", "scenes", "tracking"},
    "front": {"core", "host", "scenes", "tracking", "evaluation", "prior"},
}


def _modules() -> dict[str, tuple[Path, bool]]:
    out = {}
    for path in PACKAGE.rglob("*.py"):
        parts = ["motsfusion_jax", *path.relative_to(PACKAGE).with_suffix("").parts]
        init = parts[-1] == "__init__"
        out[".".join(parts[:-1] if init else parts)] = (path, init)
    return out


def _imports(modules) -> dict[str, set[str]]:
    """Module -> the package's modules it imports (``from X import name`` counts as X.name where that is a module)."""
    edges = {}
    for name, (path, init) in modules.items():
        base = name.split(".") if init else name.split(".")[:-1]
        found = set()
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom):
                parent = (base[:len(base) - node.level + 1] if node.level else []) + (node.module.split(".") if node.module else [])
                target = ".".join(parent)
                found |= {f"{target}.{a.name}" if f"{target}.{a.name}" in modules else target for a in node.names}
            elif isinstance(node, ast.Import):
                found |= {a.name for a in node.names}
        edges[name] = {t for t in found if t in modules and t != name}
    return edges


def _part(module: str) -> str | None:
    parts = module.split(".")
    return parts[1] if len(parts) > 1 and parts[1] in ALLOWED else None


def test_every_layer_imports_only_downwards():
    modules = _modules()
    assert {_part(m) for m in modules} - {None} == set(ALLOWED)
    upward = []
    for source, targets in _imports(modules).items():
        part = _part(source)
        for target in targets:
            other = _part(target)
            if part and target != "motsfusion_jax.version" and other != part and other not in ALLOWED[part]:
                upward.append(f"{source} -> {target}")
    assert not upward, "imports against the layers:\n" + "\n".join(sorted(upward))


def test_no_import_loops():
    edges = _imports(_modules())
    loops = []

    def visit(node, path, seen):
        for nxt in edges[node]:
            if nxt == path[0]:
                loops.append(" -> ".join(path + [nxt]))
            elif nxt not in seen and nxt > path[0]:  # each loop found once, from its smallest module
                seen.add(nxt)
                visit(nxt, path + [nxt], seen)

    for start in edges:
        visit(start, [start], {start})
    assert not loops, "import loops:\n" + "\n".join(loops[:10])


def test_importing_the_core_configures_nothing():
    import subprocess
    import sys

    code = ("import jax; before = jax.config.jax_compilation_cache_dir; import motsfusion_jax.core; "
            "assert jax.config.jax_compilation_cache_dir == before, jax.config.jax_compilation_cache_dir")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr


#: the tracker's stages (docs/tracking.md, "The layout"): sibling modules of `motsfusion_jax.tracking`
STAGES = ("tracklets", "fusion", "merging", "recovery", "output", "confirmation", "oracle")
ORCHESTRATOR = "motsfusion_jax.tracking.pipeline"


def _stage(module: str) -> str | None:
    parts = module.split(".")
    return parts[2] if len(parts) == 3 and parts[1] == "tracking" and parts[2] in STAGES else None


def test_the_stages_are_siblings_that_one_orchestrator_drives():
    edges = _imports(_modules())
    chained = [f"{source} -> {target}" for source, targets in edges.items() if _stage(source)
               for target in targets if _stage(target) and target != source]
    assert not chained, "a stage imports another stage:\n" + "\n".join(sorted(chained))
    drivers = {source for source, targets in edges.items() if len({_stage(t) for t in targets} - {None}) > 1}
    assert drivers == {ORCHESTRATOR}
    # the evidences (what a stage measures with) and what travels between the stages import no stage either
    support = [m for m in edges if m.startswith(("motsfusion_jax.tracking.evidence", "motsfusion_jax.tracking.records",
                                                 "motsfusion_jax.tracking.geometry", "motsfusion_jax.tracking.segmenters"))]
    assert support and not [f"{m} -> {t}" for m in support for t in edges[m] if _stage(t)]


def test_no_module_imports_a_private_name_of_another():
    found = []
    for name, (path, init) in _modules().items():
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom) and (node.level or (node.module or "").startswith("motsfusion_jax")):
                found += [f"{name}: {node.module}.{a.name}" for a in node.names if a.name.startswith("_") and not a.name.startswith("__")]
    assert not found, "private names imported across modules:\n" + "\n".join(found)


def test_no_configuration_is_a_dict_of_sections():
    import re

    pattern = re.compile(r"\bconfigs?\[\s*[\"']")
    found = [f"{path.relative_to(PACKAGE)}:{k + 1}" for path, _ in _modules().values()
             for k, line in enumerate(path.read_text().splitlines()) if pattern.search(line)]
    assert not found, "configuration sections read as dict keys:\n" + "\n".join(found)
