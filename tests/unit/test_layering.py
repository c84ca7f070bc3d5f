"""Import layering: services/ never imports the packages that run or examine the system; the MCAP writer is shared."""

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def _imported_modules(path: Path) -> set[str]:
    names = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names.add(node.module)
    return names


ABOVE_SERVICES = {"orchestration", "recordings", "benchmarks", "testbed", "certificates"}


def test_no_module_of_services_imports_offline():
    offenders = {str(p.relative_to(ROOT)): sorted(m for m in _imported_modules(p) if m.split(".")[0] in ABOVE_SERVICES)
                 for p in sorted((ROOT / "services").glob("*.py"))}
    assert {k: v for k, v in offenders.items() if v} == {}


def test_offline_recording_re_exports_the_writer_of_services():
    from recordings import recording
    from services import recording_writer

    for name in recording_writer.__all__:
        assert getattr(recording, name) is getattr(recording_writer, name)
