"""The house's rules: who may import whom, no import circles, no module over 600 lines.

The import graph is read from the source (``ast``: module-level and function-level imports,
``TYPE_CHECKING`` blocks included), one node per module of the project's packages. The allowed
arrows between packages (:data:`ALLOWED`, drawn in docs/architecture.md):

- ``common`` imports nothing of the project;
- ``services`` import ``common`` only: no simulator, nothing that runs or examines the system
  (``recordings`` imports the MCAP writer of ``services``, never the other way round);
- the bridge imports no simulator and no orchestration;
- ``clarke`` (the Python client) uses the settings of ``common`` and the sessions of ``services``;
- simulators may speak the bridge's protocols; orchestration and benchmarks wire everything;
  ``cli`` may import anything;
- nothing imports the examples.
"""

from __future__ import annotations

import ast
import tomllib
from pathlib import Path


ROOT = Path(__file__).resolve().parents[2]
MAX_LINES = 600

#: Package -> the project's packages it may import (besides itself).
ALLOWED: dict[str, set[str]] = {
    "common": set(),
    "services": {"common"},
    "robot_bridge": {"common", "services"},
    "simulators": {"common", "services", "robot_bridge"},
    "recordings": {"common", "services"},
    "certificates": {"common"},
    "testbed": {"common"},
    "clarke": {"common", "services"},
    "orchestration": {"common", "services", "robot_bridge", "simulators", "recordings", "certificates", "testbed",
                      "clarke"},
    "benchmarks": {"common", "services", "robot_bridge", "simulators", "recordings", "certificates", "testbed",
                   "orchestration", "clarke"},
    "cli": {"common", "services", "robot_bridge", "simulators", "recordings", "certificates", "testbed",
            "orchestration", "benchmarks", "clarke"},
}
#: Packages that run or examine the system: services never import them.
ABOVE_SERVICES = {"orchestration", "recordings", "benchmarks", "testbed", "certificates"}


def packages(root: Path = ROOT) -> list[str]:
    """The project's top-level packages (folders with ``__init__.py``, tests aside)."""
    return sorted(p.parent.name for p in root.glob("*/__init__.py") if p.parent.name != "tests")


def modules(root: Path = ROOT) -> dict[str, Path]:
    """Every module of the project's packages, by dotted name (a package by its ``__init__``)."""
    out = {}
    for pkg in packages(root):
        for path in sorted((root / pkg).rglob("*.py")):
            parts = list(path.relative_to(root).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts.pop()
            out[".".join(parts)] = path
    return out


def _imported_names(name: str, path: Path) -> set[str]:
    """The dotted names ``path`` imports, relative imports resolved (``from a import b`` gives ``a.b``)."""
    is_package = path.name == "__init__.py"
    names = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                here = name.split(".") if is_package else name.split(".")[:-1]
                here = here[:len(here) - node.level + 1]
                base = ".".join(here + ([node.module] if node.module else []))
            names.add(base)
            names.update(f"{base}.{alias.name}" for alias in node.names)
    return names


def import_graph(root: Path = ROOT) -> dict[str, set[str]]:
    """Module -> the project's modules it imports (a name resolved to its longest module prefix)."""
    mods = modules(root)

    def resolve(dotted: str) -> str | None:
        while dotted and dotted not in mods:
            dotted = dotted.rpartition(".")[0]
        return dotted or None

    graph = {}
    for name, path in mods.items():
        targets = {resolve(n) for n in _imported_names(name, path)} - {None, name}
        graph[name] = targets
    return graph


def circles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The import circles: strongly connected groups of more than one module (Tarjan, iterative)."""
    index, low, on_stack, stack, found = {}, {}, set(), [], []
    counter = 0
    for start in sorted(graph):
        if start in index:
            continue
        work = [(start, iter(sorted(graph[start])))]
        index[start] = low[start] = counter
        counter += 1
        stack.append(start)
        on_stack.add(start)
        while work:
            node, children = work[-1]
            child = next(children, None)
            if child is not None:
                if child not in index:
                    index[child] = low[child] = counter
                    counter += 1
                    stack.append(child)
                    on_stack.add(child)
                    work.append((child, iter(sorted(graph.get(child, ())))))
                elif child in on_stack:
                    low[node] = min(low[node], index[child])
                continue
            work.pop()
            if work:
                low[work[-1][0]] = min(low[work[-1][0]], low[node])
            if low[node] == index[node]:
                group = []
                while True:
                    member = stack.pop()
                    on_stack.discard(member)
                    group.append(member)
                    if member == node:
                        break
                if len(group) > 1:
                    found.append(sorted(group))
    return found


def forbidden_arrows(graph: dict[str, set[str]]) -> list[str]:
    """Every import between packages that :data:`ALLOWED` does not allow, as ``module -> module``."""
    bad = []
    for name, targets in sorted(graph.items()):
        here = name.split(".")[0]
        for target in sorted(targets):
            there = target.split(".")[0]
            if there != here and there not in ALLOWED.get(here, set()):
                bad.append(f"{name} -> {target}")
    return bad


def test_every_package_has_its_allowed_arrows():
    assert set(packages()) == set(ALLOWED), "a new package needs its row in ALLOWED (and in docs/architecture.md)"


def test_a_package_imports_only_the_packages_it_may():
    assert forbidden_arrows(import_graph()) == []


def test_no_import_circles():
    assert circles(import_graph()) == []


def test_the_circle_finder_finds_a_circle_and_the_arrow_check_a_forbidden_arrow():
    graph = {"common.a": {"common.b"}, "common.b": {"common.c"}, "common.c": {"common.a"}, "common.d": set(),
             "robot_bridge.x": {"simulators.y"}, "simulators.y": {"robot_bridge.z"}, "robot_bridge.z": set()}
    assert circles(graph) == [["common.a", "common.b", "common.c"]]
    assert forbidden_arrows(graph) == ["robot_bridge.x -> simulators.y"]


def test_nothing_imports_the_examples():
    sources = [p for p in ROOT.rglob("*.py") if not p.is_relative_to(ROOT / "examples")
               and not any(part.startswith(".") or part in ("build", "out") for part in p.relative_to(ROOT).parts)]
    offenders = {str(p.relative_to(ROOT)): sorted(n for n in _imported_names("x", p) if n.split(".")[0] == "examples")
                 for p in sources}
    assert {k: v for k, v in offenders.items() if v} == {}


def test_no_module_is_over_600_lines():
    sources = [p for p in ROOT.rglob("*.py")
               if not any(part.startswith(".") or part in ("build", "out") for part in p.relative_to(ROOT).parts)]
    long = {str(p.relative_to(ROOT)): n for p in sources if (n := len(p.read_text().splitlines())) > MAX_LINES}
    assert long == {}


def test_every_package_is_installed():
    """pyproject.toml lists every package and subpackage (the image installs only those)."""
    listed = set(tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]["packages"])
    present = {".".join(p.parent.relative_to(ROOT).parts) for pkg in packages() for p in (ROOT / pkg).rglob("__init__.py")}
    assert listed == present


def test_the_bus_protocols_are_the_settings_choices_and_each_has_a_bridge_and_a_simulator():
    from common.config import CHOICES
    from orchestration.embedded import SIMULATORS
    from robot_bridge.protocols import PROTOCOLS, protocol_module

    assert set(PROTOCOLS) == set(CHOICES["bus_protocol"]) == set(SIMULATORS)
    for name in PROTOCOLS:
        assert callable(protocol_module(name).main)


def test_no_module_of_services_imports_what_runs_or_examines_the_system():
    offenders = [arrow for arrow in forbidden_arrows(import_graph()) if arrow.startswith("services.")
                 and arrow.split(" -> ")[1].split(".")[0] in ABOVE_SERVICES | {"simulators"}]
    assert offenders == []


def test_recordings_re_exports_the_writer_of_services():
    from recordings import recording
    from services import recording_writer

    for name in recording_writer.__all__:
        assert getattr(recording, name) is getattr(recording_writer, name)
