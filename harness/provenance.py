"""What a run was made with: package versions, git commit, machine and thread settings."""

from __future__ import annotations

import os
import platform
import subprocess
import sys
from functools import cache
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path

PACKAGES = ("rrlbench", "torch", "gymnasium", "gymnasium-robotics", "mujoco", "numpy", "pandas", "stable-baselines3")


def _git(*args: str) -> str | None:
    here = Path(__file__).resolve().parent
    try:
        out = subprocess.run(["git", "-C", str(here), *args], capture_output=True, text=True, timeout=10)
    except (OSError, subprocess.SubprocessError):
        return None
    return out.stdout.strip() if out.returncode == 0 else None


GIT_COMMIT, GIT_DIRTY = "RRLBENCH_GIT_COMMIT", "RRLBENCH_GIT_DIRTY"  # set for tasks of a copy shipped without .git (Ray)


def git_environment() -> dict[str, str]:
    """This checkout's commit and dirty flag as environment variables, for a copy of it that has no .git."""
    status = _git("status", "--porcelain", "--untracked-files=no")
    return {GIT_COMMIT: _git("rev-parse", "HEAD") or "", GIT_DIRTY: "" if status is None else str(bool(status)).lower()}


@cache
def provenance() -> dict:
    versions: dict[str, str | None] = {}
    for name in PACKAGES:
        try:
            versions[name] = version(name)
        except PackageNotFoundError:
            versions[name] = None
    status = _git("status", "--porcelain", "--untracked-files=no")
    commit = _git("rev-parse", "HEAD")
    dirty: bool | None = bool(status) if status is not None else None
    if commit is None and os.environ.get(GIT_COMMIT):  # a shipped copy: the driver's checkout said
        commit, dirty = os.environ[GIT_COMMIT], {"true": True, "false": False}.get(os.environ.get(GIT_DIRTY, ""))
    return {
        "python": sys.version.split()[0],
        "packages": versions,
        "git_commit": commit,
        "git_dirty": dirty,
        "platform": platform.platform(),
        "machine": platform.machine(),
        "cpu_count": os.cpu_count(),
        "cpu": cpu(),
    }


def cpu() -> str:
    """The CPU model and the vector instructions torch's kernels use on it: what bit-identity
    across two runs also depends on."""
    model = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    try:
        import torch

        capability = torch.backends.cpu.get_cpu_capability()
    except (ImportError, AttributeError):
        capability = "unknown"
    return f"{model} ({capability})"
