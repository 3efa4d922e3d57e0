"""The layers of the add-on import only downwards — panels → operators → blender helpers → core
(cli.py and commands/ beside the operators) — and no module uses another module's private names."""
import ast
import pathlib

import pytest

REPO = pathlib.Path(__file__).resolve().parents[2]
PRODUCT = ["__init__.py", "addon.py", "cli.py", "commands", "core", "blender", "operators", "panels"]
# layer → the layers it may import from (besides itself)
ALLOWED = {
    "core": set(),
    "blender": {"core"},
    "operators": {"blender", "core"},
    "commands": {"blender", "core"},
    "panels": {"operators", "blender", "core"},
    "addon": {"operators", "panels", "blender", "core"},
    "__init__": {"addon"},
    "cli": set(),
}
BLENDER_MODULES = {"bpy", "mathutils", "bmesh", "bpy_extras", "addon_utils", "gpu"}


def _files():
    for entry in PRODUCT:
        path = REPO / entry
        yield from ([path] if path.is_file() else sorted(path.rglob("*.py")))


def _layer(rel_parts):
    return rel_parts[0].removesuffix(".py")


def _target(module_parts, node):
    """The package-relative module path a relative import names, e.g. ('core', 'model_io')."""
    base = list(module_parts[:-1])[: len(module_parts) - node.level]
    return tuple(base + (node.module.split(".") if node.module else []))


def _imports(path, rel):
    tree = ast.parse(path.read_text(encoding="utf-8"))
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.level and node.module is None:
            for a in node.names:          # from . import faces: each name is a module
                yield node, _target(rel, node) + (a.name,), []
        elif isinstance(node, ast.ImportFrom) and node.level:
            yield node, _target(rel, node), [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            yield node, ("<abs>", *node.module.split(".")), [a.name for a in node.names]
        elif isinstance(node, ast.Import):
            for a in node.names:
                yield node, ("<abs>", *a.name.split(".")), []


@pytest.mark.parametrize("path", list(_files()), ids=lambda p: str(p.relative_to(REPO)))
def test_imports_point_down_and_use_no_private_names(path):
    problems = _problems(path, path.relative_to(REPO).with_suffix("").parts)
    assert not problems, "\n".join(problems)


def _problems(path, rel):
    layer = _layer(rel)
    problems = []
    internal_names = set()
    for node, target, names in _imports(path, rel):
        if target and target[0] == "<abs>":
            if layer == "core" and target[1] in BLENDER_MODULES:
                problems.append(f"line {node.lineno}: core imports {target[1]}")
            continue
        to = _layer(target) if target else "__init__"
        if to != layer and to not in ALLOWED[layer]:
            problems.append(f"line {node.lineno}: {layer} imports {'.'.join(target)}")
        for n in names:
            if n.startswith("_") and not n.startswith("__"):
                problems.append(f"line {node.lineno}: imports the private name {n} from {'.'.join(target)}")
            internal_names.add(n)
    # module._private on an imported module of the package
    tree = ast.parse(path.read_text(encoding="utf-8"))
    for node in ast.walk(tree):
        if (isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name) and node.value.id in internal_names
                and node.attr.startswith("_") and not node.attr.startswith("__")):
            problems.append(f"line {node.lineno}: uses {node.value.id}.{node.attr}")
    return problems


def test_the_check_sees_a_violation(tmp_path):
    """The check can fail: a core module importing bpy and blender/, a private name, an
    operator importing a panel (which addon.py may)."""
    bad = tmp_path / "probe.py"
    bad.write_text("import bpy\nfrom ..blender import faces\nfrom .mesh import _corner_components\nfaces._private()\n")
    text = "\n".join(_problems(bad, ("core", "probe")))
    assert "core imports bpy" in text and "core imports blender" in text
    assert "_corner_components" in text and "faces._private" in text
    bad.write_text("from ..panels import fit_panel\n")
    assert _problems(bad, ("operators", "probe")) == ["line 1: operators imports panels"]
    assert _problems(bad, ("addon",)) == []


# Inside core/: packages (and top-level modules) by rank, lowest first; a module imports only its
# own package and packages of a lower rank (packages of one rank are siblings: none imports another).
CORE_RANKS = [{"errors", "steps", "pacing", "forked"}, {"model"}, {"render"}, {"files"},
              {"worker", "detection", "convert", "texture", "uncertainty", "synthetic"}, {"prt"}, {"fitting"},
              {"experiments"}, {"task_registry"}]
# inside core/fitting/: the MCMC chain and the mode finder (neither knows what is fitted), the
# problem's definition, the pipeline of stages, running and outputs
FITTING_RANKS = [{"mcmc", "mode"}, {"problem"}, {"pipeline"}, {"running"}]


def _group(parts):
    """('core', 'fitting', 'mode', 'x') → ('fitting', 'mode'); ('core', 'render', 'sh') → ('render',)."""
    parts = [p.removesuffix(".py") for p in parts[1:]]
    if parts and parts[0] == "fitting" and len(parts) > 2:
        return ("fitting", parts[1])
    return tuple(parts[:1])


def _rank(group):
    if group[0] == "fitting" and len(group) == 2:
        return (next(k for k, r in enumerate(CORE_RANKS) if "fitting" in r),
                next(k for k, r in enumerate(FITTING_RANKS) if group[1] in r))
    return (next(k for k, r in enumerate(CORE_RANKS) if group[0] in r), -1)


def _core_problems(path, rel):
    problems = []
    here = _group(rel)
    if not here or rel[-1] == "__init__":
        return problems
    for node, target, names in _imports(path, rel):
        if not target or target[0] != "core" or len(target) < 2:
            continue
        there = _group(target + (("x",) if len(target) == 3 and target[1] == "fitting" else ()))
        if there == here or there == ("fitting",) or here == ("fitting",):
            continue
        a, b = _rank(here), _rank(there)
        if not (b[0] < a[0] or (a[0] == b[0] and a[1] > b[1] >= 0)):
            problems.append(f"line {node.lineno}: core/{'/'.join(here)} imports core/{'/'.join(there)} "
                            f"({'.'.join(target)}), not below it")
    return problems


@pytest.mark.parametrize("path", sorted((REPO / "core").rglob("*.py")), ids=lambda p: str(p.relative_to(REPO)))
def test_core_packages_import_only_what_is_below_them(path):
    problems = _core_problems(path, path.relative_to(REPO).with_suffix("").parts)
    assert not problems, "\n".join(problems)


def test_the_core_order_check_sees_a_violation(tmp_path):
    """Upward and sideways imports are named; downward ones are not; every package of core/ has a rank."""
    bad = tmp_path / "probe.py"
    bad.write_text("from ..uncertainty import posterior\nfrom ..fitting.running import run\nfrom .sh import rotate\n")
    assert [p.split(":")[0] for p in _core_problems(bad, ("core", "render", "probe"))] == ["line 1", "line 2"]
    bad.write_text("from ..problem import options\nfrom ..mcmc import chain\nfrom ...render import params\n")
    assert [p.split(":")[0] for p in _core_problems(bad, ("core", "fitting", "mode", "probe"))] == ["line 1", "line 2"]
    assert _core_problems(bad, ("core", "fitting", "running", "probe")) == []
    assert all(k in {g for r in CORE_RANKS for g in r} for k in
               {p.name.removesuffix(".py") for p in (REPO / "core").iterdir()
                if p.name != "__init__.py" and (p.suffix == ".py" or (p / "__init__.py").exists())})
