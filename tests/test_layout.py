"""The import layering of docs/architecture.md, read from the source with ``ast``: imports only point down."""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
PACKAGES = ("can_db", "controller", "hil", "monitor", "plant_emulator", "qcar_model", "qcar_rt", "synth", "telemetry")
#: What each package may import of the project (besides itself).
ALLOWED: dict[str, set[str]] = {
    "qcar_rt": set(),  # stdlib only
    "can_db": set(),
    "qcar_model": {"qcar_rt"},  # qcar_rt.files
    "telemetry": {"can_db", "qcar_rt"},
    "synth": {"qcar_model", "qcar_rt"},
    "controller": {"can_db", "qcar_model", "qcar_rt", "synth", "telemetry"},  # synth.verify: numpy only
    "plant_emulator": {"can_db", "qcar_model", "qcar_rt", "telemetry"},
    "hil": {"can_db", "controller", "plant_emulator", "qcar_model", "qcar_rt", "synth", "telemetry"},
    "monitor": {"can_db", "qcar_model", "qcar_rt"},  # a read-only bus peer: qcar_model for the gains hash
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
            bad = _imports(path) - ALLOWED[pkg] - {pkg}
            if bad:
                wrong.append(f"{path.relative_to(ROOT)} imports {sorted(bad)}")
    assert not wrong, "\n".join(wrong)


def test_controller_and_plant_never_import_each_other() -> None:
    for a, b in (("controller", "plant_emulator"), ("plant_emulator", "controller")):
        for path in (ROOT / a).rglob("*.py"):
            assert b not in _imports(path), f"{path.relative_to(ROOT)} imports {b}"
