"""The package's shape: no import circles, lazy imports inside functions included, and each folder imports only
the folders below it (README, "Layout"). Read with ast, so nothing is imported."""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
PACKAGES = {"warpadv": ROOT / "warpadv", "warpadv.kernels": ROOT / "kernels", "warpadv.tasks": ROOT / "tasks"}
"""Each installed package and the folder it is installed from (pyproject's package-dir)."""
BASE = {"errors", "files"}
"""The modules below every folder: errors and whole-file writes."""
MAY_IMPORT = {
    "errors": set(),
    "files": set(),
    "kernels": set(),
    "simulation": BASE | {"kernels"},
    "policies": BASE | {"kernels", "simulation"},
    "attacks": BASE | {"kernels", "simulation", "policies", "learning"},
    "learning": BASE | {"policies"},
    "tasks": BASE | {"kernels", "simulation", "policies", "attacks", "learning"},
    "evaluation": BASE | {"kernels", "simulation", "policies", "attacks", "learning", "tasks"},
    "campaign": BASE | {"simulation", "policies", "learning", "tasks", "evaluation"},
}
"""The one-way order of the folders of warpadv (and of kernels/ and tasks/): what each may import besides itself."""


def modules(packages: dict[str, Path]) -> dict[str, Path]:
    """Every module's dotted name and its file."""
    found = {}
    for package, folder in packages.items():
        for path in folder.rglob("*.py"):
            parts = path.relative_to(folder).with_suffix("").parts
            found[".".join((package, *parts[:-1], *([] if parts[-1] == "__init__" else parts[-1:])))] = path
    return found


def imports(packages: dict[str, Path]) -> dict[str, set[str]]:
    """module -> the modules of `packages` that it imports anywhere in its file (at the top, in a function, under
    TYPE_CHECKING), relative or absolute, with the packages each import runs on its way (their __init__) except
    the module's own, which Python has imported before it runs."""
    known = modules(packages)
    graph = {}
    for name, path in known.items():
        package = name if path.name == "__init__.py" else name.rpartition(".")[0]
        targets = set()
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Import):
                targets |= {a.name for a in node.names}
            elif isinstance(node, ast.ImportFrom):
                base = node.module or ""
                if node.level:
                    up = package.split(".")[: len(package.split(".")) - node.level + 1]
                    base = ".".join(up + ([node.module] if node.module else []))
                targets |= {f"{base}.{a.name}" if f"{base}.{a.name}" in known else base for a in node.names}
        own = {name[:i] for i in range(len(name) + 1) if name[i:i + 1] in ("", ".")}
        graph[name] = {t[:i] for t in targets for i in range(len(t) + 1)  # a.b.c runs a and a.b first
                       if t[i:i + 1] in ("", ".") and t[:i] in known and t[:i] not in own}
    return graph


def circles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected groups of more than one module (Tarjan's algorithm)."""
    index, low, stack, on_stack, groups = {}, {}, [], set(), []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph.get(v, ())):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            group = []
            while not group or group[-1] != v:
                group.append(stack.pop())
                on_stack.discard(group[-1])
            if len(group) > 1:
                groups.append(sorted(group))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return groups


def folder(module: str) -> str | None:
    """The folder of MAY_IMPORT a module lives in (None: the package warpadv itself)."""
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else None


def test_no_module_imports_itself_back() -> None:
    found = circles(imports(PACKAGES))
    assert not found, "import circles (lazy imports count): " + "; ".join(" <-> ".join(g) for g in found)


def test_each_folder_imports_only_the_folders_below_it() -> None:
    graph = imports(PACKAGES)
    assert {folder(m) for m in graph} - {None} == set(MAY_IMPORT), "a folder is missing from MAY_IMPORT"
    upward = sorted(f"{m} -> {t}" for m, ts in graph.items() for t in ts
                    if folder(t) not in (None, folder(m)) and folder(t) not in MAY_IMPORT[folder(m)])
    assert not upward, "imports against the folders' order: " + ", ".join(upward)


def circles_of(tmp_path: Path, files: dict[str, str]) -> list[list[str]]:
    for path, text in files.items():
        (tmp_path / path).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / path).write_text(text)
    return circles(imports({"pkg": tmp_path / "pkg"}))


def test_the_check_sees_lazy_relative_imports(tmp_path: Path) -> None:
    files = {"pkg/__init__.py": "", "pkg/a.py": "from . import b\n", "pkg/b.py": "def f():\n    from .a import x\n"}
    assert circles_of(tmp_path, files) == [["pkg.a", "pkg.b"]]


def test_the_check_sees_a_circle_through_a_package_init(tmp_path: Path) -> None:
    """Importing pkg.sub.d runs pkg/sub/__init__.py, which imports c, which imports a back; a package whose
    __init__ imports its own modules, as tasks/ does, is no circle."""
    files = {"pkg/__init__.py": "", "pkg/a.py": "import pkg.sub.d\n", "pkg/sub/__init__.py": "from .c import y\n",
             "pkg/sub/c.py": "from .d import z\nfrom .. import a\n", "pkg/sub/d.py": "from . import c\n"}
    assert circles_of(tmp_path, files) == [["pkg.a", "pkg.sub", "pkg.sub.c", "pkg.sub.d"]]
    files["pkg/sub/c.py"] = "from .d import z\n"
    files["pkg/sub/d.py"] = ""
    assert circles_of(tmp_path, files) == []
