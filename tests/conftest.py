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


def cli(*args: str, plugins: bool = False, cwd: Path | None = None, private_net: bool = False) -> subprocess.CompletedProcess:
    """Run `rrlbench ARGS` in a fresh process, as a user would.

    `private_net`: in a network namespace of its own with only loopback up (`unshare -n`), so that a
    local Ray instance, which binds the host's interface address otherwise, talks over 127.0.0.1 only.
    """
    env = dict(os.environ)
    if plugins:
        env["PYTHONPATH"] = os.pathsep.join(filter(None, [str(PLUGINS), env.get("PYTHONPATH")]))
    command = [sys.executable, "-m", "harness.cli", *args]
    if private_net:
        command = ["unshare", "-n", "sh", "-c", 'ip link set lo up && exec "$@"', "sh", *command]
    return subprocess.run(command, capture_output=True, text=True, env=env, cwd=cwd, timeout=600)


def children(pid: int) -> list[int]:
    """The pids whose parent is `pid` (from /proc)."""
    out = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[1]) == pid:
            out.append(int(stat.parent.name))
    return out


def running(pid: int) -> bool:
    """Whether process `pid` exists and is not a zombie."""
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


def pool_workers(pid: int) -> list[int]:
    """The local pool's workers of the sweep `pid`: the children of its fork server."""
    servers = [c for c in children(pid) if b"forkserver" in Path(f"/proc/{c}/cmdline").read_bytes()]
    return [w for server in servers for w in children(server)]


def private_net_available() -> bool:
    try:
        return subprocess.run(["unshare", "-n", "ip", "link", "set", "lo", "up"], capture_output=True, timeout=30).returncode == 0
    except (OSError, subprocess.SubprocessError):
        return False


def tree_digest(root: Path) -> dict[str, str]:
    """Every file under root with its content hash: to show a command changed nothing (the store's
    lock file aside: it says which process last held the store, not what the store holds)."""
    if not root.exists():
        return {}
    files = [p for p in sorted(root.rglob("*")) if p.is_file() and p.name != ".rrlbench.lock"]
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest() for p in files}


CLOCK = ("wall_s", "busy_s", "metrics_sha256", "summary_sha256", "recording_files")  # run times, and checksums of files holding them


def without_clock(summary: dict) -> dict:
    return {k: v for k, v in summary.items() if k not in CLOCK}
