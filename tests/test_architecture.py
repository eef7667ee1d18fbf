"""The floors of docs/ARCHITECTURE.md, checked on the source: every import points down, and each
contract (class table, crop rule, shard layout, size parser, device resolver, errors, RunConfig,
checkpoint header) is defined in one module only.

The scan reads each module's AST (imports inside functions count too), so it needs no imports of
the code under test and fails with the offending file, line and import.
"""

from __future__ import annotations

import ast
import functools
from collections import defaultdict
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

# Package floors, bottom to top: a package imports only packages on a lower floor (and itself).
FLOORS = {"labels": 0, "stereonet": 1, "pipeline": 2, "train": 3}

# Third-party imports a compute floor must not make (labels: pure numpy/cv2; stereonet: torch on arrays).
FORBIDDEN_THIRD_PARTY = {
    "labels": {"torch", "h5py", "click", "pandas", "tqdm"},
    "stereonet": {"h5py", "click", "pandas"},
}

# Inside `pipeline`, each folder is one sub-floor: base < formats < stages < commands.  A folder says
# which in its __init__.py (`FLOOR = "formats"`); the test reads that, so the tree is the architecture.
# The two files directly in pipeline/ are `__init__` (the version: base) and `cli` (the entry point).
PIPELINE_SUBFLOORS = ("base", "formats", "stages", "commands")
PIPELINE_TOP_FILES = {"pipeline": "base", "pipeline.cli": "commands"}


def folder_floors() -> dict[str, str]:
    """pipeline sub-package (e.g. "pipeline.depth") -> the FLOOR its __init__.py declares."""
    floors = {}
    for init in sorted((ROOT / "pipeline").glob("*/__init__.py")):
        declared = [node.value.value for node in ast.parse(init.read_text()).body
                    if isinstance(node, ast.Assign) and [getattr(t, "id", None) for t in node.targets] == ["FLOOR"]
                    and isinstance(node.value, ast.Constant)]
        floors[f"pipeline.{init.parent.name}"] = declared[0] if len(declared) == 1 else None
    return floors


FOLDER_FLOORS = folder_floors()


def pipeline_subfloor(module: str) -> int:
    """0 base, 1 formats, 2 stages, 3 commands: the floor of the folder the module is in."""
    if module in PIPELINE_TOP_FILES:
        return PIPELINE_SUBFLOORS.index(PIPELINE_TOP_FILES[module])
    return PIPELINE_SUBFLOORS.index(FOLDER_FLOORS[".".join(module.split(".")[:2])])


def test_every_pipeline_folder_declares_its_floor():
    """Each sub-package of pipeline/ names one of the four floors, and no module sits loose in
    pipeline/ beside __init__ and cli (a new module goes into the folder of its concern)."""
    assert {pkg: floor for pkg, floor in FOLDER_FLOORS.items() if floor not in PIPELINE_SUBFLOORS} == {}
    loose = sorted(p.name for p in (ROOT / "pipeline").glob("*.py"))
    assert loose == ["__init__.py", "cli.py"]
    assert set(FOLDER_FLOORS.values()) == set(PIPELINE_SUBFLOORS)


def module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def package_modules() -> dict[str, Path]:
    """Every module of the four packages, by dotted name."""
    return {module_name(p): p for pkg in FLOORS for p in sorted((ROOT / pkg).rglob("*.py"))}


@functools.cache
def _module_names() -> frozenset[str]:
    """The names of package_modules(), listed once per test session (the tree does not change)."""
    return frozenset(package_modules())


def imports_of(path: Path) -> list[tuple[int, str]]:
    """(line, imported module) for every absolute import in the file, `from a.b import c` as
    `a.b.c` when `a.b.c` is a module (it is then the module that is imported), else `a.b`."""
    modules = _module_names()
    found = []
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            found += [(node.lineno, alias.name) for alias in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            for alias in node.names:
                sub = f"{node.module}.{alias.name}"
                found.append((node.lineno, sub if sub in modules else node.module))
    return found


def _shown(path: Path) -> str:
    return str(path.relative_to(ROOT)) if path.is_relative_to(ROOT) else path.name


def upward_imports(modules: dict[str, Path]) -> list[str]:
    """Each import that points to a higher package floor or, inside pipeline, a higher sub-floor."""
    bad = []
    for name, path in modules.items():
        pkg = name.split(".")[0]
        for line, target in imports_of(path):
            top = target.split(".")[0]
            where = f"{_shown(path)}:{line} imports {target}"
            if top in FLOORS and FLOORS[top] > FLOORS[pkg]:
                bad.append(f"{where} (package {top} is above {pkg})")
            elif top in FORBIDDEN_THIRD_PARTY.get(pkg, ()):
                bad.append(f"{where} ({pkg} is a compute floor: no {top})")
            elif pkg == top == "pipeline" and pipeline_subfloor(target) > pipeline_subfloor(name):
                have, want = PIPELINE_SUBFLOORS[pipeline_subfloor(name)], PIPELINE_SUBFLOORS[pipeline_subfloor(target)]
                bad.append(f"{where} (pipeline {want} module from a {have} module)")
    return bad


def test_every_import_points_down():
    assert upward_imports(package_modules()) == []


def test_the_scan_sees_an_upward_import(tmp_path):
    """The check itself can fail: a labels module importing pipeline, and a pipeline format
    importing a stage, are both reported."""
    modules = package_modules()
    fake_labels = tmp_path / "labels_fake.py"
    fake_labels.write_text("def f():\n    from pipeline.base.frames import StereoFrame\n")
    fake_format = tmp_path / "format_fake.py"
    fake_format.write_text("import pipeline.labelling.run\n")
    found = upward_imports({**modules, "labels.fake": fake_labels, "pipeline.shards.codec": fake_format})
    assert sorted(found) == ["format_fake.py:1 imports pipeline.labelling.run (pipeline stages module from a formats module)",
                             "labels_fake.py:2 imports pipeline.base.frames (package pipeline is above labels)"]


def test_the_floors_come_from_the_folders(monkeypatch):
    """Declaring a folder one floor lower is enough for the scan to report its imports of the
    floors above: the FLOOR lines are what is checked, not a list kept in this file."""
    monkeypatch.setitem(FOLDER_FLOORS, "pipeline.labelling", "base")
    found = upward_imports(package_modules())
    assert found and all(line.startswith("pipeline/labelling/") and "from a base module" in line for line in found)


def import_cycles(modules: dict[str, Path]) -> list[list[str]]:
    """Each chain of modules that leads back to its start (imports inside functions count: a lazy
    import is how a cycle hides), as [a, b, ..., a]; one chain per first module reached."""
    graph = {name: sorted({t for _, t in imports_of(path) if t in modules and t != name})
             for name, path in modules.items()}
    cycles, done = [], set()

    def visit(name: str, chain: list[str]) -> None:
        for target in graph[name]:
            if target in chain:
                cycles.append(chain[chain.index(target):] + [target])
            elif target not in done:
                visit(target, chain + [target])
        done.add(name)

    for name in graph:
        if name not in done:
            visit(name, [name])
    return cycles


def test_no_import_cycle():
    assert import_cycles(package_modules()) == []


def test_the_scan_sees_an_import_cycle(tmp_path):
    modules = package_modules()
    fake = tmp_path / "resnet_fake.py"
    fake.write_text("def f():\n    from train.model import build_model\n")
    cycles = import_cycles({**modules, "train.resnet": fake})
    assert ["train.resnet", "train.model", "train.resnet"] in cycles and all("train.resnet" in c for c in cycles)


def _definitions() -> dict[str, list[str]]:
    """Top-level class, function and constant names -> the modules (and benchmark scripts) that
    define them."""
    files = {**package_modules(), **{f"benchmarks.{p.stem}": p for p in sorted((ROOT / "benchmarks").glob("*.py"))}}
    out: dict[str, list[str]] = defaultdict(list)
    for name, path in files.items():
        for node in ast.parse(path.read_text()).body:
            if isinstance(node, (ast.ClassDef, ast.FunctionDef)):
                out[node.name].append(name)
            elif isinstance(node, ast.Assign):
                for target in node.targets:
                    if isinstance(target, ast.Name):
                        out[target.id].append(name)
            elif isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name):
                out[node.target.id].append(name)
    return out


def test_every_error_class_is_defined_once_and_derives_from_its_package_base():
    """One base per package (labels.errors.LabelsError, ...); every exception class defined in a
    package derives from that package's base (directly or through another of its errors)."""
    bases = {"labels": "LabelsError", "stereonet": "StereonetError", "pipeline": "PipelineError", "train": "TrainError"}
    classes: dict[str, tuple[str, list[str]]] = {}  # name -> (module, base names)
    defined: dict[str, list[str]] = defaultdict(list)
    for name, path in package_modules().items():
        for node in ast.parse(path.read_text()).body:
            if isinstance(node, ast.ClassDef):
                classes[node.name] = (name, [b.id if isinstance(b, ast.Name) else b.attr for b in node.bases])
                defined[node.name].append(name)

    def ancestors(cls: str) -> set[str]:
        seen, todo = set(), [cls]
        while todo:
            for b in classes.get(todo.pop(), ("", []))[1]:
                if b not in seen:
                    seen.add(b)
                    todo.append(b)
        return seen

    builtin_errors = {"Exception", "ValueError", "RuntimeError", "OSError", "KeyError", "TypeError"}
    errors = {c for c in classes if ancestors(c) & builtin_errors}
    assert {bases[p] for p in bases} <= errors
    assert {c: defined[c] for c in errors if len(defined[c]) > 1} == {}
    wrong = [f"{c} ({classes[c][0]})" for c in sorted(errors)
             if c not in bases.values() and bases[classes[c][0].split(".")[0]] not in ancestors(c)]
    assert wrong == []


# Each contract: the name and the one module that defines it.
CONTRACTS = {
    "CLASSES": "labels.classes",              # the class table: id, name, colour
    "CLASS_NAMES": "labels.classes",
    "plan_geometry": "labels.geometry",       # the crop rule
    "crop_to": "labels.geometry",
    "floor_to_cell": "labels.geometry",
    "quadtree_cell": "labels.quadtree",
    "FRAME_DATASETS": "pipeline.shards.layout",  # the shard layout table (writer, verify, inspect)
    "ROW_DATASETS": "pipeline.shards.layout",
    "LEVEL_DATASETS": "pipeline.shards.layout",
    "SCHEMA_VERSION": "pipeline.shards.layout",
    "JSON_ATTRS": "pipeline.shards.layout",
    "REQUIRED_ATTRS": "pipeline.shards.layout",
    "SPLITS": "pipeline.inputs.splits",
    "checkpoint_header": "pipeline.base.checkpoint_header",  # the header both trainers' checkpoints start with
    "read_header": "pipeline.base.checkpoint_header",
    "HEADER_KEYS": "pipeline.base.checkpoint_header",
    "parse_size": "pipeline.base.sizes",           # WIDTHxHEIGHT
    "resolve_device": "pipeline.base.devices",     # --device / run.device
    "RunConfig": "train.fit_config",
    "LabelRunConfig": "pipeline.labelling.run",
    "IMAGENET_MEAN": "train.resnet",          # the encoders' input normalisation (quadtree and dense-lite)
    "IMAGENET_STD": "train.resnet",
}


@pytest.mark.parametrize("name, module", CONTRACTS.items(), ids=list(CONTRACTS))
def test_each_contract_is_defined_in_one_module(name, module):
    assert _definitions()[name] == [module]


def test_the_class_table_is_written_once():
    """The class names in order, and each class colour, appear as literals in labels.classes only
    (everything else reads them from there: a second copy is how colours came to disagree)."""
    from labels.classes import CLASS_NAMES, CLASSES

    colours = {c.rgb for c in CLASSES}
    files = {**package_modules(), **{f"benchmarks.{p.stem}": p for p in sorted((ROOT / "benchmarks").glob("*.py"))}}
    found = defaultdict(set)
    for name, path in files.items():
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, (ast.Tuple, ast.List)) and all(isinstance(e, ast.Constant) for e in node.elts):
                values = [e.value for e in node.elts]
                if values == list(CLASS_NAMES):
                    found["names"].add(name)
                elif len(values) == 3 and tuple(values) in colours:
                    found[tuple(values)].add(name)
    assert {rgb: found[rgb] for rgb in colours} == {rgb: {"labels.classes"} for rgb in colours}
    assert found["names"] <= {"labels.classes"}  # the names there are in the LabelClass records
