"""The package and these tests type-check under mypy --strict."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

PACKAGE_DIR = Path(__file__).resolve().parents[1]


def test_mypy_strict() -> None:
    pytest.importorskip("mypy", reason="mypy is in the `test` extra: pip install 'lore-client[test]'")
    done = subprocess.run(
        [sys.executable, "-m", "mypy", "--strict", "src/lore_client", "tests"],
        cwd=PACKAGE_DIR,
        capture_output=True,
        text=True,
    )
    assert done.returncode == 0, done.stdout + done.stderr
