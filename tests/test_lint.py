"""ruff over the package and the tests, with the rules of pyproject.toml ([tool.ruff.lint]): pycodestyle and
pyflakes everywhere, docstrings and return annotations on the package's public API."""

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_ruff_passes():
    res = subprocess.run([sys.executable, "-m", "ruff", "check", "marl_viv", "tests", "benchmarks"], cwd=ROOT,
                         capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stdout[-4000:] + res.stderr[-2000:]


def test_ruff_would_catch_a_missing_docstring(tmp_path):
    bad = tmp_path / "marl_viv_bad.py"
    bad.write_text('"""A module."""\n\n\ndef public(x: int) -> int:\n    return x\n')
    res = subprocess.run([sys.executable, "-m", "ruff", "check", "--config", str(ROOT / "pyproject.toml"), str(bad)],
                         capture_output=True, text=True, timeout=300)
    assert res.returncode == 1 and "D103" in res.stdout
