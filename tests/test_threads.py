"""The packages default BLAS/OpenMP to one thread (small matrices only: threads cost more than they save)."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

VARS = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")


def _env_after_import(package: str, preset: dict[str, str]) -> dict[str, str | None]:
    env = {k: v for k, v in os.environ.items() if k not in VARS}
    env.update(preset)
    code = f"import {package}, os, json; print(json.dumps({{v: os.environ.get(v) for v in {VARS!r}}}))"
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True)
    return json.loads(out.stdout)


@pytest.mark.parametrize("package", ["companion", "sitl"])
def test_import_defaults_blas_threads_to_one_and_keeps_an_explicit_setting(package):
    assert _env_after_import(package, {}) == {v: "1" for v in VARS}
    got = _env_after_import(package, {"OPENBLAS_NUM_THREADS": "3"})
    assert got["OPENBLAS_NUM_THREADS"] == "3" and got["OMP_NUM_THREADS"] == "1"
