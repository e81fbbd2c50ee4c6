"""The test tree mirrors the package: ``tests/<pkg>/test_<mod>.py`` tests ``playful/<pkg>/<mod>.py``."""

from __future__ import annotations

from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "playful"
TESTS = ROOT / "tests"

# Test files named for a concern of their package rather than for one module.
CONCERNS = {
    "test_imports.py": "the import graph of the whole package",
    "test_layout.py": "this mirroring",
    "test_format_doc.py": "FORMAT.md against the writers of every format",
    "train/test_ddp.py": "two-rank training, across train.loop and train.data",
    "ingest/vo/test_real_gopro.py": "VO on the real GoPro files in tests/fixtures/gopro",
}


def _packages(root: Path) -> set[str]:
    return {p.parent.relative_to(root).as_posix() for p in root.rglob("__init__.py")} - {"."}


def test_every_package_has_a_test_folder_and_every_test_folder_a_package():
    assert _packages(TESTS) == _packages(PACKAGE)


def _misplaced(rel: Path) -> str | None:
    """Why ``tests/<rel>`` does not mirror the package, or None where it does."""
    module = PACKAGE / rel.parent / f"{rel.stem.removeprefix('test_')}.py"
    if module.is_file() or rel.as_posix() in CONCERNS:
        return None
    if module.with_suffix("").is_dir():  # a subpackage's tests live in its own folder
        return f"tests/{rel.as_posix()}: move it into tests/{module.with_suffix('').relative_to(PACKAGE).as_posix()}/"
    return f"tests/{rel.as_posix()}: no {module.relative_to(ROOT).as_posix()}; rename it or add its concern to CONCERNS"


def test_every_test_file_is_named_for_its_module_or_a_listed_concern():
    found = [_misplaced(p.relative_to(TESTS)) for p in sorted(TESTS.rglob("test_*.py"))]
    misplaced = [m for m in found if m]
    assert not misplaced, "test files that do not mirror the package:\n" + "\n".join(misplaced)
