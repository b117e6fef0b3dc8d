#!/usr/bin/env python3
"""Set up the project's virtualenv (``.venv``) if needed, then run the main job or the test suite.

    python3 dev.py demo     # set up, then run the main job (see README)
    python3 dev.py test     # set up, then run the whole test suite (what CI runs)
    python3 dev.py companion ARGS...   # set up, then run any `companion` command

Needs only Python 3.11+.  The virtualenv is (re)installed whenever ``pyproject.toml`` changes.
"""

from __future__ import annotations

import hashlib
import os
import subprocess
import sys
import venv
from pathlib import Path

ROOT = Path(__file__).resolve().parent
VENV = Path(os.environ.get("COMPANION_VENV", ROOT / ".venv"))
BIN = VENV / ("Scripts" if os.name == "nt" else "bin")
PY = BIN / ("python.exe" if os.name == "nt" else "python")
STAMP = VENV / ".companion-installed"


def setup() -> None:
    if sys.version_info < (3, 11):
        sys.exit(f"Python 3.11 or newer is needed, this is {sys.version.split()[0]}")
    want = hashlib.sha256((ROOT / "pyproject.toml").read_bytes()).hexdigest()
    if PY.exists() and STAMP.exists() and STAMP.read_text().strip() == want:
        return
    if not PY.exists():
        print(f"dev.py: creating virtualenv {VENV}", flush=True)
        venv.EnvBuilder(with_pip=True, clear=True).create(VENV)
    print("dev.py: installing the project and its test tools (pip install -e .[test])", flush=True)
    pip = [str(PY), "-m", "pip", "--disable-pip-version-check", "-q"]
    subprocess.run(pip + ["install", "--upgrade", "pip"], check=True)
    subprocess.run(pip + ["install", "-e", f"{ROOT}[test]"], check=True)
    STAMP.write_text(want)


def run(cmd: list[str]) -> int:
    # single-threaded BLAS for everything started from here (tests import numpy before companion can set it)
    env = dict(os.environ)
    for var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
        env.setdefault(var, "1")
    return subprocess.call(cmd, cwd=ROOT, env=env)


def main(argv: list[str]) -> int:
    if not argv or argv[0] in {"-h", "--help"}:
        print(__doc__)
        return 0 if argv else 2
    what, rest = argv[0], argv[1:]
    if what not in {"demo", "test", "companion", "companion-sitl"}:
        print(f"dev.py: unknown job {what!r} (demo, test, companion, companion-sitl)", file=sys.stderr)
        return 2
    setup()
    if what == "test":
        workers = rest.pop(0) if rest[:1] and rest[0].isdigit() else str(min(2, os.cpu_count() or 1))
        return run([str(PY), "-m", "pytest", "-n", workers, *rest])
    if what == "demo":
        return run([str(BIN / "companion"), "demo", *rest])
    return run([str(BIN / what), *rest])


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
