"""The package's layers point one way: no import circle, and the library never imports the daemons.

Every module's imports are read from its source (``ast``, so imports inside functions count
too; only ``if TYPE_CHECKING:`` blocks are left out, since they never run). Importing
``a.b.c`` also runs ``a/__init__`` and ``a/b/__init__``, so those count as imported too.
The daemons' folders ``learner/`` and ``workers/`` install as ``coma_dist.learner`` and
``coma_dist.workers`` (pyproject.toml's ``package-dir``).
"""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
FOLDERS = {
    "coma_dist": ROOT / "coma_dist",
    "coma_dist.learner": ROOT / "learner",
    "coma_dist.workers": ROOT / "workers",
}
DAEMONS = ("coma_dist.learner", "coma_dist.workers")


def modules() -> dict[str, Path]:
    found = {}
    for prefix, folder in FOLDERS.items():
        for path in folder.rglob("*.py"):
            parts = list(path.relative_to(folder).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts = parts[:-1]
            found[".".join([prefix, *parts])] = path
    return found


MODULES = modules()


def _known(name: str) -> str | None:
    """The module (or package) of ours that ``name`` names, walking up from an attribute to its module."""
    while name and name not in MODULES:
        name = name.rpartition(".")[0]
    return name or None


def _ancestors(name: str) -> list[str]:
    parts = name.split(".")
    return [".".join(parts[:i]) for i in range(1, len(parts))]


def _type_checking_only(node: ast.AST, parents: dict) -> bool:
    while node in parents:
        node = parents[node]
        if isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(node.test):
            return True
    return False


def imports_of(name: str, path: Path) -> set[str]:
    tree = ast.parse(path.read_text(), str(path))
    parents = {child: node for node in ast.walk(tree) for child in ast.iter_child_nodes(node)}
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    targets: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import) and not _type_checking_only(node, parents):
            targets.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom) and not _type_checking_only(node, parents):
            base = node.module or ""
            if node.level:
                up = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join([*up, base] if base else up)
            targets.update(f"{base}.{a.name}" for a in node.names)
            targets.add(base)
    out = set()
    for target in targets:
        known = _known(target)
        if known is None:
            continue
        # importing a.b.c runs the __init__ of a and a.b too (those above the importer run already)
        out.update(m for m in [known, *_ancestors(known)] if m in MODULES and m not in _ancestors(name))
    out.discard(name)
    return out


GRAPH = {name: imports_of(name, path) for name, path in MODULES.items()}


def circles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components with more than one module (Tarjan, iterative)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found = []
    for root in sorted(graph):
        if root in index:
            continue
        work = [(root, iter(sorted(graph[root])))]
        index[root] = low[root] = len(index)
        stack.append(root)
        on_stack.add(root)
        while work:
            node, children = work[-1]
            child = next(children, None)
            if child is not None:
                if child not in index:
                    index[child] = low[child] = len(index)
                    stack.append(child)
                    on_stack.add(child)
                    work.append((child, iter(sorted(graph.get(child, ())))))
                elif child in on_stack:
                    low[node] = min(low[node], index[child])
                continue
            work.pop()
            if work:
                low[work[-1][0]] = min(low[work[-1][0]], low[node])
            if low[node] == index[node]:
                component = []
                while True:
                    member = stack.pop()
                    on_stack.discard(member)
                    component.append(member)
                    if member == node:
                        break
                if len(component) > 1:
                    found.append(sorted(component))
    return found


def test_the_scan_sees_the_package():
    assert {
        "coma_dist.config",
        "coma_dist.wire.codec",
        "coma_dist.learner.service",
        "coma_dist.workers.worker",
        "coma_dist.envs",
        "coma_dist.sim.engine",
    } <= MODULES.keys()
    assert "coma_dist.config" in GRAPH["coma_dist.loader"]
    assert "coma_dist.learner.control" in GRAPH["coma_dist.learner.service"]
    # a function-level import counts
    assert "coma_dist.wire.auth" in GRAPH["coma_dist.learner.endpoint"]


def test_circles_are_found():
    assert circles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
    assert circles({"a": {"b"}, "b": set()}) == []


def test_no_import_circle_in_the_package():
    assert circles(GRAPH) == []


def test_the_library_never_imports_the_daemons():
    wrong = {
        name: sorted(t for t in targets if t.startswith(DAEMONS))
        for name, targets in GRAPH.items()
        if not name.startswith(DAEMONS)
    }
    assert {k: v for k, v in wrong.items() if v} == {}


def test_the_leaves_import_nothing_of_ours():
    """config and the env protocol sit at the bottom; the wire's base module under the schemas and the codec."""
    for leaf in ("coma_dist.config", "coma_dist.envs.protocol", "coma_dist.wire.base", "coma_dist.registry"):
        assert GRAPH[leaf] <= {"coma_dist"}, (leaf, GRAPH[leaf])
    assert "coma_dist.wire.codec" not in GRAPH["coma_dist.wire.messages"]


def test_importing_the_env_protocol_loads_no_config():
    """The simulator imports the protocol for its types; that must not pull in the config, yaml or a registry."""
    probe = (
        "import sys, coma_dist.envs.protocol, coma_dist.wire.messages; "
        "print(sorted(m for m in sys.modules if m.startswith('coma_dist') or m == 'yaml'))"
    )
    out = subprocess.run([sys.executable, "-c", probe], cwd=ROOT, check=True, capture_output=True, text=True).stdout
    assert eval(out) == [
        "coma_dist",
        "coma_dist.envs",
        "coma_dist.envs.protocol",
        "coma_dist.wire",
        "coma_dist.wire.base",
        "coma_dist.wire.messages",
    ]
