"""The rooms of docs/architecture.md, held to: arrows only downward, no cycles, small modules,
a face on every folder.

The imports are read with ``ast`` (function-level imports included: a lazy import is still an
arrow), so an upward import anywhere fails here, naming the file and line.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("tunnels", "vehicle", "bee_sitl")
MAX_LINES = 400

# room -> rank: a module may import its own room and rooms of a strictly lower rank only.
ROOMS: dict[str, int] = {
    "tunnels": 0,
    "vehicle.airframe": 0,
    "vehicle.autopilot": 1,
    "bee_sitl.config": 2, "bee_sitl.jsonfile": 2, "bee_sitl.task": 2, "bee_sitl.frames": 2,
    "bee_sitl.progress": 2,
    "bee_sitl.camera": 3, "bee_sitl.viz": 3,
    "bee_sitl.scene": 4, "bee_sitl.laws": 4, "bee_sitl.sensing": 4,
    "bee_sitl.env": 5,
    "bee_sitl.learning": 6, "bee_sitl.recording": 6,
    "bee_sitl.flight": 7, "bee_sitl.attention": 7,
    "bee_sitl.cli": 8,
}
FACES = {"vehicle": "vehicle.airframe", "bee_sitl": "bee_sitl.task"}  # package roots re-export


def _module(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _room(module: str) -> str:
    best = max((r for r in ROOMS if module == r or module.startswith(r + ".")), key=len,
               default=None)
    if best is None:
        best = FACES.get(module)
    assert best is not None, f"{module} is in no room of docs/architecture.md; add it there"
    return best


def _sources() -> list[Path]:
    return sorted(p for pkg in PACKAGES for p in (ROOT / pkg).rglob("*.py"))


def _imports(path: Path) -> list[tuple[int, str]]:
    """(line, first-party module) for every import in the file, relative ones resolved."""
    module = _module(path)
    package = module if path.name == "__init__.py" else module.rpartition(".")[0]
    out = []
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                up = package.split(".")
                up = up[:len(up) - node.level + 1]
                base = ".".join([*up, base] if base else up)
            names = [base] + [f"{base}.{a.name}" for a in node.names]
        else:
            continue
        for name in names:
            if name.split(".")[0] in PACKAGES:
                out.append((node.lineno, name))
    return out


def _known(name: str, modules: set[str]) -> str | None:
    """The module ``name`` refers to (``pkg.mod`` or ``pkg.mod.attr``), if it is one of ours."""
    while name and name not in modules:
        name = name.rpartition(".")[0]
    return name or None


def test_every_import_points_down_to_a_lower_room() -> None:
    modules = {_module(p) for p in _sources()}
    wrong = []
    for path in _sources():
        mine = _room(_module(path))
        for line, name in _imports(path):
            target = _known(name, modules)
            if target is None:
                continue
            theirs = _room(target)
            if theirs != mine and ROOMS[theirs] >= ROOMS[mine]:
                wrong.append(f"{path.relative_to(ROOT)}:{line}: {mine} imports {theirs}")
    assert not wrong, "imports that point up or sideways:\n" + "\n".join(wrong)


def test_no_import_cycles() -> None:
    modules = {_module(p) for p in _sources()}
    graph: dict[str, set[str]] = {m: set() for m in modules}
    for path in _sources():
        me = _module(path)
        for _, name in _imports(path):
            target = _known(name, modules)
            # a package's own __init__ is imported with any of its modules: not an arrow
            if target is not None and target != me and not me.startswith(target + "."):
                graph[me].add(target)
    state: dict[str, int] = {}
    cycle: list[str] = []

    def visit(m: str, path: list[str]) -> bool:
        state[m] = 1
        for n in sorted(graph[m]):
            if state.get(n) == 1:
                cycle.extend([*path[path.index(n):], n] if n in path else [m, n])
                return True
            if n not in state and visit(n, [*path, n]):
                return True
        state[m] = 2
        return False

    for m in sorted(graph):
        if m not in state and visit(m, [m]):
            break
    assert not cycle, "import cycle: " + " -> ".join(cycle)


def test_the_airframe_flies_without_the_autopilot() -> None:
    for path in (ROOT / "vehicle" / "airframe").rglob("*.py"):
        for line, name in _imports(path):
            assert not name.startswith("vehicle.autopilot"), f"{path}:{line} imports {name}"


@pytest.mark.parametrize("path", _sources(), ids=lambda p: str(p.relative_to(ROOT)))
def test_modules_stay_small(path: Path) -> None:
    n = len(path.read_text().splitlines())
    assert n <= MAX_LINES, f"{path.relative_to(ROOT)} has {n} lines; split it by job"


def test_every_folder_has_a_face() -> None:
    for init in (ROOT / pkg for pkg in PACKAGES):
        for folder in [init, *[p for p in init.rglob("*") if p.is_dir()]]:
            if folder.name == "__pycache__" or not any(folder.glob("*.py")):
                continue
            face = folder / "__init__.py"
            assert face.is_file(), f"{folder.relative_to(ROOT)} has no __init__.py"
            doc = ast.get_docstring(ast.parse(face.read_text()))
            assert doc, f"{face.relative_to(ROOT)} does not say what the folder is for"


def test_the_architecture_map_names_every_room() -> None:
    text = (ROOT / "docs" / "architecture.md").read_text()
    for room in ROOMS:
        assert f"`{room.replace('.', '/')}" in text, f"docs/architecture.md misses {room}"
