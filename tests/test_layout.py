"""The import layering of docs/architecture.md, read from the source with ``ast``: imports only point down."""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
PACKAGES = ("can_db", "controller", "hil", "monitor", "plant_emulator", "qcar_model", "qcar_rt", "synth", "telemetry")
#: What each package may import of the project (besides itself).
ALLOWED: dict[str, set[str]] = {
    "qcar_rt": set(),  # stdlib only
    "can_db": {"qcar_rt"},  # qcar_rt.lean: python-can's MF4 backend, imported when a log needs it
    "qcar_model": {"qcar_rt"},  # qcar_rt.files
    "telemetry": {"can_db", "qcar_rt"},
    "synth": {"qcar_model", "qcar_rt"},
    "controller": {"can_db", "qcar_model", "qcar_rt", "synth", "telemetry"},  # synth.verify: numpy only
    "plant_emulator": {"can_db", "qcar_model", "qcar_rt", "telemetry"},
    "hil": {"can_db", "controller", "plant_emulator", "qcar_model", "qcar_rt", "synth", "telemetry"},
    "monitor": {"can_db", "qcar_model", "qcar_rt"},  # a read-only bus peer: qcar_model for the gains hash
}
#: Single files allowed more than their package, each import inside the function that uses it.
FILE_ALLOWED: dict[str, set[str]] = {
    "synth/bank_tuning.py": {"plant_emulator"},  # the bank's members tuned in the emulator's offline loop
}


def _imports(path: Path) -> set[str]:
    found: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            found |= {a.name.split(".")[0] for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            found.add(node.module.split(".")[0])
    return found & set(PACKAGES)


def test_each_package_imports_only_the_layers_below_it() -> None:
    wrong = []
    for pkg in PACKAGES:
        for path in sorted((ROOT / pkg).rglob("*.py")):
            bad = _imports(path) - ALLOWED[pkg] - {pkg} - FILE_ALLOWED.get(str(path.relative_to(ROOT)), set())
            if bad:
                wrong.append(f"{path.relative_to(ROOT)} imports {sorted(bad)}")
    assert not wrong, "\n".join(wrong)


def test_controller_and_plant_never_import_each_other() -> None:
    for a, b in (("controller", "plant_emulator"), ("plant_emulator", "controller")):
        for path in (ROOT / a).rglob("*.py"):
            assert b not in _imports(path), f"{path.relative_to(ROOT)} imports {b}"


def _top_level_imports(path: Path) -> set[str]:
    tree = ast.parse(path.read_text(), str(path))
    found: set[str] = set()
    for node in tree.body:
        if isinstance(node, ast.Import):
            found |= {a.name.split(".")[0] for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            found.add(node.module.split(".")[0])
    return found


def test_the_file_exceptions_import_only_inside_functions() -> None:
    """An exception never loads its extra package at import: the controller, which imports synth's numpy half,
    never loads the emulator."""
    for name, extra in FILE_ALLOWED.items():
        assert not _top_level_imports(ROOT / name) & extra, name


def test_the_controller_service_never_loads_the_emulator() -> None:
    import subprocess
    import sys

    code = ("import sys, controller.cli, controller.service, controller.trust, synth.verify, synth.bank; "
            "print(sorted(m for m in sys.modules if m.split('.')[0] == 'plant_emulator'))")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert r.returncode == 0, r.stderr[-2000:]
    assert r.stdout.strip() == "[]", r.stdout
