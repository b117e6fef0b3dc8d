"""`companion/pipeline/` stays pure and `sitl/` stays independent of it (checked on the AST, not by grep)."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
PIPELINE = sorted((ROOT / "companion" / "pipeline").rglob("*.py"))
SITL = sorted((ROOT / "sitl").rglob("*.py"))

FORBIDDEN_MODULES = {
    "asyncio", "socket", "socketserver", "selectors", "threading", "_thread", "multiprocessing",
    "concurrent", "subprocess", "signal", "mavsdk", "pymavlink", "time", "datetime", "companion.adapters",
    "companion.orchestrator", "sched",
}
CLOCK_CALLS = {"time", "monotonic", "perf_counter", "process_time", "sleep", "now", "utcnow", "today",
               "monotonic_ns", "time_ns", "perf_counter_ns", "getTickCount"}


def _imports(tree: ast.AST) -> list[tuple[int, str]]:
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found += [(node.lineno, a.name) for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            found.append((node.lineno, node.module))
    return found


def _violations(path: Path) -> list[str]:
    tree = ast.parse(path.read_text(encoding="utf-8"), str(path))
    out = []
    for line, name in _imports(tree):
        if any(name == m or name.startswith(m + ".") for m in FORBIDDEN_MODULES):
            out.append(f"{path.relative_to(ROOT)}:{line}: imports {name}")
    for node in ast.walk(tree):
        if isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute) and node.func.attr in CLOCK_CALLS:
            out.append(f"{path.relative_to(ROOT)}:{node.lineno}: calls .{node.func.attr}() (clock read or sleep)")
        if isinstance(node, ast.Call) and isinstance(node.func, ast.Name) and node.func.id in {"__import__", "open"}:
            out.append(f"{path.relative_to(ROOT)}:{node.lineno}: calls {node.func.id}() (dynamic import or file I/O)")
    return out


def test_pipeline_has_modules():
    assert PIPELINE, "companion/pipeline/ has no modules: the purity check would check nothing"


@pytest.mark.parametrize("path", PIPELINE, ids=lambda p: p.name)
def test_pipeline_module_is_pure(path: Path):
    assert _violations(path) == []


def test_checker_catches_violations(tmp_path: Path):
    bad = tmp_path / "bad.py"
    bad.write_text("import asyncio\nfrom threading import Thread\nimport time\nx = time.monotonic()\n")
    # Pretend it lives under ROOT for the relative path in the message.
    target = ROOT / "companion" / "pipeline" / "_purity_probe_tmp.py"
    try:
        target.write_text(bad.read_text())
        found = _violations(target)
    finally:
        target.unlink()
    assert len(found) == 4, found


@pytest.mark.parametrize("path", SITL, ids=lambda p: str(p.relative_to(ROOT)))
def test_sitl_never_imports_the_pipeline(path: Path):
    tree = ast.parse(path.read_text(encoding="utf-8"), str(path))
    leaks = [f"{line}: {name}" for line, name in _imports(tree) if name.startswith("companion.pipeline")]
    assert leaks == []
