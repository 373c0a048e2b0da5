"""The house rules, checked: imports run one way with no cycle (imports inside functions counted),
plugins reach the harness through the plugin contract only, files stay short, every shipped
experiment has golden runs, and every document the code points at exists."""

from __future__ import annotations

import ast
import re
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent
PACKAGES = ("harness", "algorithms", "baselines")
MAX_LINES = 450
PLUGIN_MAY_IMPORT = ("harness.plugin", "harness.envs")  # of the harness; other plugin modules too


def modules() -> dict[str, Path]:
    out = {}
    for package in PACKAGES:
        for path in sorted((REPO / package).rglob("*.py")):
            parts = list(path.relative_to(REPO).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts = parts[:-1]
            out[".".join(parts)] = path
    return out


def imports(path: Path, name: str, known: set[str]) -> set[str]:
    """Every module of ours that `path` imports, at module level, inside functions or under TYPE_CHECKING."""
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    found = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                base = ".".join(package.split(".")[: len(package.split(".")) - node.level + 1] + ([base] if base else []))
            targets = [f"{base}.{a.name}" if f"{base}.{a.name}" in known else base for a in node.names]
        else:
            continue
        for target in targets:
            while target and target not in known:
                target = target.rpartition(".")[0]
            if target and target != name:
                found.add(target)
    return found


def graph() -> dict[str, set[str]]:
    mods = modules()
    return {name: imports(path, name, set(mods)) for name, path in mods.items()}


def cycles(g: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components of more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    out: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in g[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in sorted(g):
        if v not in index:
            visit(v)
    return out


def test_cycle_finder_finds_a_cycle():
    assert cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
    assert cycles({"a": {"b"}, "b": set()}) == []


def test_no_import_cycle_counting_imports_inside_functions():
    assert cycles(graph()) == []


def test_plugins_import_of_the_harness_only_the_plugin_contract_and_env_adapters():
    bad = {
        name: sorted(t for t in targets if t.startswith("harness") and not t.startswith(PLUGIN_MAY_IMPORT))
        for name, targets in graph().items()
        if name.startswith(("algorithms", "baselines"))
    }
    assert {k: v for k, v in bad.items() if v} == {}


def test_the_harness_imports_no_plugin():
    # The registry finds plugins by entry point; nothing in harness/ names one.
    bad = {name: sorted(t for t in targets if t.startswith(("algorithms", "baselines"))) for name, targets in graph().items()}
    assert {k: v for k, v in bad.items() if v and k.startswith("harness")} == {}


@pytest.mark.parametrize("package", ["harness", "algorithms"])
def test_no_file_longer_than_the_limit(package):
    long = {str(p.relative_to(REPO)): n for p in (REPO / package).rglob("*.py") if (n := len(p.read_text().splitlines())) > MAX_LINES}
    assert long == {}


def test_every_shipped_experiment_has_golden_runs_and_a_smoke_profile():
    import tomllib

    for path in sorted((REPO / "harness" / "experiments").glob("*.toml")):
        data = tomllib.loads(path.read_text())
        assert "smoke" in data["profiles"], path.name
        assert (REPO / "results" / "golden" / "tables" / data["name"] / "runs.csv").is_file(), f"{data['name']} has no golden runs"


DOC = re.compile(r"\b(docs/[\w-]+\.md|[A-Z][A-Z_]+\.md)\b")  # docs/<name>.md, or a document like README.md


def test_every_document_the_code_and_docs_name_exists():
    """A document (docs/<name>.md, or an upper-case one such as README.md) named in the code, the tests or the
    docs is a file of the repository."""
    sources = [p for pkg in (*PACKAGES, "tests", "docs") for p in (REPO / pkg).rglob("*") if p.suffix in (".py", ".md", ".toml")]
    sources += [REPO / "README.md", REPO / "noxfile.py"]
    missing = set()
    for path in sources:
        for ref in DOC.findall(path.read_text(encoding="utf-8")):
            where = [REPO / ref, path.parent / ref, REPO / "docs" / ref, REPO / "results" / ref]
            if not any(p.is_file() for p in where):
                missing.add(f"{path.relative_to(REPO)}: {ref}")
    assert sorted(missing) == []
