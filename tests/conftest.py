"""Shared fixtures: the test-only plugin distribution and a way to run the real CLI."""

from __future__ import annotations

import hashlib
import os
import subprocess
import sys
from pathlib import Path

import pytest

PLUGINS = Path(__file__).parent / "plugins"


@pytest.fixture
def test_plugins(monkeypatch: pytest.MonkeyPatch) -> Path:
    """Make the test-only plugin distribution visible to importlib.metadata in this process."""
    monkeypatch.syspath_prepend(str(PLUGINS))
    return PLUGINS


def cli(*args: str, plugins: bool = False, cwd: Path | None = None) -> subprocess.CompletedProcess:
    """Run `rrlbench ARGS` in a fresh process, as a user would."""
    env = dict(os.environ)
    if plugins:
        env["PYTHONPATH"] = os.pathsep.join(filter(None, [str(PLUGINS), env.get("PYTHONPATH")]))
    return subprocess.run([sys.executable, "-m", "harness.cli", *args], capture_output=True, text=True, env=env, cwd=cwd, timeout=600)


def tree_digest(root: Path) -> dict[str, str]:
    """Every file under root with its content hash: to show a command changed nothing."""
    if not root.exists():
        return {}
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(root.rglob("*")) if p.is_file()}
