"""The rules of docs/architecture.md, checked on the source (no import, a fraction of a second).

- which package may import which (``mixers`` none of the others, ``ftc_link`` neither
  ``sitl`` nor ``ftc_service``, ``sitl`` never ``ftc_service``, ``ftc_service`` never
  ``sitl`` outside its harness), counting imports inside functions too;
- the math modules import no asyncio, socket or pymavlink;
- inside ``ftc_service``, the packages by concern are floors: ``errors`` < ``control`` <
  ``gcs`` < ``runtime`` < ``offline`` < ``harness`` < the ``ftc`` command (``cli``,
  ``bench_cli``); a module imports only its own floor or one below (imports under ``if
  TYPE_CHECKING`` count: a cycle hidden there is still a cycle), no module imports itself
  back through others, and no folder holds more than 20 modules;
- what ``ftc run`` imports at start-up (its module and everything imported at module
  level from there) holds no JIT, plotting, cluster, solver set-up, SITL or harness;
- every module declares its public names in ``__all__``, and each package lists its
  public modules;
- every file and module the docs and the README name exists;
- a class over 300 lines or 15 fields has a sentence beside it saying why;
- the repository's files cite nothing outside it (the steering team's design note).
"""

from __future__ import annotations

import ast
import subprocess
from functools import cache
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("mixers", "sitl", "ftc_service", "ftc_link")

#: package -> the project packages it must never import
FORBIDDEN = {
    "mixers": {"sitl", "ftc_service", "ftc_link"},
    "ftc_link": {"sitl", "ftc_service", "mixers"},
    "sitl": {"ftc_service"},
    "ftc_service": {"sitl"},
}
#: the one part of ftc_service that wires in the SITL (tests, demo, simulate, benchmarks)
HARNESS = "ftc_service.harness"
#: pure math: time and state are arguments; no event loop, socket or wire format
MATH_PREFIXES = ("mixers", "ftc_service.control.model", "ftc_service.control.observer", "ftc_service.control.isolation",
                 "ftc_service.control.controller", "ftc_service.control.guidance", "ftc_service.control.supervisor",
                 "ftc_service.control.core", "ftc_service.control.detectors.base", "ftc_service.control.allocation")
IO_MODULES = {"asyncio", "socket", "pymavlink"}
#: what the daemon never needs at start-up (a restart in flight waits for it)
HEAVY_AT_START = ("numba", "llvmlite", "matplotlib", "dask", "distributed", "scipy", "clarabel",
                  "qpsolvers", "quadprog", "sitl", HARNESS)
DAEMON_ROOT = "ftc_service.runtime.daemon_cli"


def _module_files() -> dict[str, Path]:
    out = subprocess.run(["git", "ls-files", "--cached", "--others", "--exclude-standard", "*.py"],
                         cwd=ROOT, capture_output=True, text=True, check=True).stdout.split()
    modules = {}
    for rel in out:
        path = ROOT / rel
        if rel.split("/")[0] not in PACKAGES or not path.exists():
            continue
        name = rel[:-3].replace("/", ".")
        modules[name.removesuffix(".__init__")] = path
    return modules


MODULES = _module_files()


@cache
def _tree(module: str) -> ast.Module:
    return ast.parse(MODULES[module].read_text(encoding="utf-8"), filename=str(MODULES[module]))


def _is_type_checking(node: ast.If) -> bool:
    return "TYPE_CHECKING" in ast.unparse(node.test)


def _imports(module: str, *, top_level_only: bool, type_checking: bool = False) -> set[str]:
    """Absolute names of the modules ``module`` imports (``from a.b import c`` gives ``a.b``
    and, where ``a.b.c`` is a module of the project, that too); imports under ``if
    TYPE_CHECKING`` never run and are left out unless ``type_checking``."""
    found: set[str] = set()
    package = module if MODULES[module].name == "__init__.py" else module.rpartition(".")[0]

    def visit(nodes: list[ast.stmt]) -> None:
        for node in nodes:
            if isinstance(node, ast.If) and _is_type_checking(node):
                visit([*node.body, *node.orelse] if type_checking else node.orelse)
                continue
            if isinstance(node, ast.Import):
                found.update(a.name for a in node.names)
            elif isinstance(node, ast.ImportFrom):
                base = node.module or ""
                if node.level:
                    parts = package.split(".")[: len(package.split(".")) - node.level + 1]
                    base = ".".join([*parts, base] if base else parts)
                found.add(base)
                found.update(f"{base}.{a.name}" for a in node.names if f"{base}.{a.name}" in MODULES)
            if top_level_only:
                if isinstance(node, (ast.If, ast.Try, ast.With)):
                    for field in ("body", "orelse", "finalbody", "handlers"):
                        for child in getattr(node, field, []):
                            visit(child.body if isinstance(child, ast.ExceptHandler) else [child])
            else:
                for child in ast.iter_child_nodes(node):
                    if isinstance(child, ast.stmt):
                        visit([child])
                    elif isinstance(child, ast.ExceptHandler):
                        visit(child.body)

    visit(_tree(module).body)
    return found


def _top(name: str) -> str:
    return name.split(".")[0]


def _under(name: str, prefix: str) -> bool:
    return name == prefix or name.startswith(prefix + ".")


# ----- who imports whom ---------------------------------------------------------------
@pytest.mark.parametrize("package", PACKAGES)
def test_a_package_imports_only_what_its_layer_allows(package: str) -> None:
    bad = []
    for module in MODULES:
        if _top(module) != package or (package == "ftc_service" and _under(module, HARNESS)):
            continue
        for name in sorted(_imports(module, top_level_only=False)):
            if _top(name) in FORBIDDEN[package]:
                bad.append(f"{module} imports {name}")
    assert bad == [], "import rules of docs/architecture.md broken:\n" + "\n".join(bad)


#: the floors of ftc_service, lowest first; a module imports only its floor or below
FLOORS = ("ftc_service.errors", "ftc_service.control", "ftc_service.gcs", "ftc_service.runtime",
          "ftc_service.offline", "ftc_service.harness", "ftc_service.cli")
MAX_MODULES_PER_FOLDER = 20


def _floor(module: str) -> int | None:
    if module == "ftc_service":  # the package's __init__: a docstring and its module map
        return 0
    if module == "ftc_service.bench_cli":
        return len(FLOORS) - 1
    return next((i for i, f in enumerate(FLOORS) if _under(module, f)), None)


def test_every_module_of_ftc_service_lives_on_a_floor() -> None:
    assert [m for m in MODULES if _top(m) == "ftc_service" and _floor(m) is None] == []


def test_no_import_goes_up_a_floor() -> None:
    bad = []
    for module in sorted(MODULES):
        if _top(module) != "ftc_service":
            continue
        here = _floor(module)
        assert here is not None
        for name in sorted(_imports(module, top_level_only=False, type_checking=True)):
            there = _floor(name) if _top(name) == "ftc_service" else None
            if there is not None and there > here:
                bad.append(f"{module} (floor {FLOORS[here]}) imports {name} (floor {FLOORS[there]})")
    assert bad == [], "imports that go up a floor:\n" + "\n".join(bad)


def test_no_module_imports_itself_back() -> None:
    graph = {m: {n for n in _imports(m, top_level_only=False, type_checking=True)
                 if n in MODULES and n != m and MODULES[n].name != "__init__.py"}
             for m in MODULES if MODULES[m].name != "__init__.py"}
    cycles = []
    done: set[str] = set()

    def walk(module: str, path: list[str]) -> None:
        for name in sorted(graph[module]):
            if name in path:
                cycles.append(" -> ".join([*path[path.index(name):], name]))
            elif name not in done:
                walk(name, [*path, name])
        done.add(module)

    for module in sorted(graph):
        if module not in done:
            walk(module, [module])
    assert cycles == [], "import cycles:\n" + "\n".join(sorted(set(cycles)))


def test_no_folder_holds_more_than_twenty_modules() -> None:
    per_folder: dict[str, int] = {}
    for path in MODULES.values():
        if path.name != "__init__.py":
            folder = str(path.parent.relative_to(ROOT))
            per_folder[folder] = per_folder.get(folder, 0) + 1
    assert {f: n for f, n in per_folder.items() if n > MAX_MODULES_PER_FOLDER} == {}


def test_the_math_modules_do_no_io() -> None:
    bad = [f"{m} imports {name}" for m in MODULES if m.startswith(MATH_PREFIXES)
           for name in sorted(_imports(m, top_level_only=False)) if _top(name) in IO_MODULES]
    assert bad == [], "\n".join(bad)


def _start_up_closure(root: str) -> dict[str, str]:
    """Every module ``ftc run`` imports before it flies: all of the root's imports, then
    the module-level imports of each project module reached; name -> who imported it."""
    seen: dict[str, str] = {root: "(root)"}
    todo = [(root, False)]
    while todo:
        module, top_only = todo.pop()
        for name in _imports(module, top_level_only=top_only):
            # importing a.b.c runs a/__init__ and a/b/__init__ too
            parts = name.split(".")
            for i in range(1, len(parts) + 1):
                prefix = ".".join(parts[:i])
                if prefix not in seen:
                    seen[prefix] = module
                    if prefix in MODULES:
                        todo.append((prefix, True))
    return seen


def test_the_daemon_s_start_up_imports_nothing_heavy() -> None:
    closure = _start_up_closure(DAEMON_ROOT)
    assert "ftc_service.runtime.daemon" in closure and "ftc_service.control.core" in closure
    bad = sorted(f"{name} (imported by {by})" for name, by in closure.items()
                 if any(_under(name, h) for h in HEAVY_AT_START))
    assert bad == [], "ftc run would import at start-up:\n" + "\n".join(bad)


def test_the_checks_see_a_forbidden_import(tmp_path: Path) -> None:
    """The walker finds imports inside functions, relative ones and package __init__s."""
    MODULES["sitl._probe"] = probe = tmp_path / "probe.py"
    probe.write_text("from __future__ import annotations\nfrom typing import TYPE_CHECKING\n"
                     "if TYPE_CHECKING:\n    import matplotlib\n"
                     "def f():\n    try:\n        from ftc_service.runtime.daemon import Daemon\n"
                     "    except ImportError:\n        pass\n"
                     "from .physics import derivative\n")
    try:
        assert _imports("sitl._probe", top_level_only=False) >= {"ftc_service.runtime.daemon", "sitl.physics"}
        assert "ftc_service.runtime.daemon" not in _imports("sitl._probe", top_level_only=True)
        assert "matplotlib" not in _imports("sitl._probe", top_level_only=False)
    finally:
        del MODULES["sitl._probe"]
        _tree.cache_clear()


# ----- sizes -------------------------------------------------------------------------------
MAX_CLASS_LINES, MAX_CLASS_FIELDS = 300, 15


def _fields(node: ast.ClassDef) -> set[str]:
    """The attributes a class assigns on ``self`` and the fields it annotates."""
    assigned = {t.attr for m in ast.walk(node) if isinstance(m, (ast.Assign, ast.AnnAssign, ast.AugAssign))
                for target in (m.targets if isinstance(m, ast.Assign) else [m.target])
                for t in ast.walk(target)
                if isinstance(t, ast.Attribute) and isinstance(t.value, ast.Name) and t.value.id == "self"}
    annotated = {s.target.id for s in node.body if isinstance(s, ast.AnnAssign) and isinstance(s.target, ast.Name)}
    return assigned | annotated


def _says_why(lines: list[str], node: ast.ClassDef) -> bool:
    """A comment right above the class (or its decorators), or a docstring that says why it
    holds what it does (it names its fields)."""
    first = min([node.lineno, *(d.lineno for d in node.decorator_list)])
    above = lines[first - 2].strip() if first >= 2 else ""
    doc = ast.get_docstring(node) or ""
    return above.startswith("#") or "fields" in doc


def test_a_big_class_says_why_beside_it() -> None:
    quiet = []
    for module, path in sorted(MODULES.items()):
        lines = path.read_text(encoding="utf-8").splitlines()
        for node in ast.walk(_tree(module)):
            if not isinstance(node, ast.ClassDef):
                continue
            size, fields = node.end_lineno - node.lineno + 1, len(_fields(node))  # type: ignore[operator]
            if (size > MAX_CLASS_LINES or fields > MAX_CLASS_FIELDS) and not _says_why(lines, node):
                quiet.append(f"{module}.{node.name}: {size} lines, {fields} fields")
    assert quiet == [], ("classes over 300 lines or 15 fields with no sentence beside them saying why "
                         "(a comment right above the class, or its docstring on its fields):\n" + "\n".join(quiet))


# ----- __all__ --------------------------------------------------------------------------
def _defined(tree: ast.Module) -> tuple[set[str], set[str]]:
    """(every top-level name, the public functions and classes defined here)."""
    names: set[str] = set()
    public: set[str] = set()

    def visit(nodes: list[ast.stmt]) -> None:
        for node in nodes:
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
                names.add(node.name)
                if not node.name.startswith("_"):
                    public.add(node.name)
            elif isinstance(node, (ast.Assign, ast.AnnAssign, ast.AugAssign)):
                targets = node.targets if isinstance(node, ast.Assign) else [node.target]
                names.update(n.id for t in targets for n in ast.walk(t) if isinstance(n, ast.Name))
            elif isinstance(node, (ast.Import, ast.ImportFrom)):
                names.update((a.asname or a.name).split(".")[0] for a in node.names)
            elif isinstance(node, (ast.If, ast.Try)):
                visit(node.body)
                visit(node.orelse)
                for h in getattr(node, "handlers", []):
                    visit(h.body)

    visit(tree.body)
    return names, public


def _all_of(tree: ast.Module) -> list[str] | None:
    for node in tree.body:
        targets = (node.targets if isinstance(node, ast.Assign)
                   else [node.target] if isinstance(node, ast.AnnAssign) else [])
        if any(isinstance(t, ast.Name) and t.id == "__all__" for t in targets):
            assert node.value is not None
            return [ast.literal_eval(e) for e in node.value.elts]  # type: ignore[attr-defined]
    return None


def _public_submodules(package: str) -> set[str]:
    return {m.rpartition(".")[2] for m in MODULES
            if m.rpartition(".")[0] == package and not m.rpartition(".")[2].startswith("_")}


def test_every_module_lists_its_public_names_in_all() -> None:
    problems = []
    for module in sorted(MODULES):
        tree = _tree(module)
        declared = _all_of(tree)
        if declared is None:
            problems.append(f"{module}: no __all__")
            continue
        names, public = _defined(tree)
        if MODULES[module].name == "__init__.py":
            # a package's __all__ is its module map: only modules it has, most of them
            # (a module another branch adds today joins the map when it is merged)
            have = _public_submodules(module)
            if stale := sorted(set(declared) - have):
                problems.append(f"{module}: __all__ names modules it does not have: {stale}")
            if len(set(declared) & have) < 0.8 * len(have):
                problems.append(f"{module}: __all__ lists {sorted(declared)}, the package has "
                                f"{sorted(have)}")
            continue
        if missing := sorted(public - set(declared)):
            problems.append(f"{module}: public but not in __all__: {missing} (add them, or "
                            "rename them with a leading underscore)")
        if unknown := sorted(set(declared) - names):
            problems.append(f"{module}: __all__ names what it does not define: {unknown}")
        if len(set(declared)) != len(declared):
            problems.append(f"{module}: __all__ repeats a name")
    assert problems == [], "\n".join(problems)


# ----- the docs name what exists ---------------------------------------------------------
DOCS = sorted((ROOT / "docs").glob("*.md")) + [ROOT / "README.md"]


def _named_in(doc: Path) -> tuple[set[str], set[str]]:
    """(repository paths, dotted project names) ``doc`` mentions."""
    import re

    text = doc.read_text(encoding="utf-8")
    top = r"(?:mixers|sitl|ftc_link|ftc_service|tests|docs|deploy|docker)"
    paths = set(re.findall(rf"(?<![\w./-])({top}/[\w/]+\.(?:py|md|toml|sh|json))", text))
    dotted = set(re.findall(r"(?<![\w./-])((?:mixers|sitl|ftc_link|ftc_service)(?:\.\w+)+)", text))
    return paths, dotted


def _resolves(dotted: str) -> bool:
    """A module of the project, or a name defined at the top of one (a class, function or
    constant), or an attribute of such a class (``Encoder.actuator_controls``)."""
    parts = dotted.split(".")
    for i in range(len(parts), 0, -1):
        module = ".".join(parts[:i])
        if module in MODULES:
            rest = parts[i:]
            if not rest:
                return True
            names, _ = _defined(_tree(module))
            return rest[0] in names
    return False


def test_the_architecture_doc_names_its_modules() -> None:
    paths, dotted = _named_in(ROOT / "docs" / "architecture.md")
    assert len(paths) > 20 and len(dotted) > 20


@pytest.mark.parametrize("doc", DOCS, ids=lambda p: p.name)
def test_a_doc_names_only_files_and_modules_that_exist(doc: Path) -> None:
    paths, dotted = _named_in(doc)
    missing = sorted(p for p in paths if "NAME" not in p and not (ROOT / p).exists())  # NAME: a placeholder
    unknown = sorted(d for d in dotted if not _resolves(d))
    assert missing == [] and unknown == [], f"{doc.name} names files {missing} and names {unknown}"


# ----- the repository stands alone ---------------------------------------------------
def test_no_file_cites_the_design_note_or_paths_outside_the_repository() -> None:
    # built from parts, so that this file does not match itself
    patterns = ["DESIGN" + ".md", "DESIGN" + " section", "/work/" + "shared", "../" + "shared/"]
    args = ["git", "grep", "-n", "-I", "--untracked"]
    for p in patterns:
        args += ["-e", p]
    out = subprocess.run(args, cwd=ROOT, capture_output=True, text=True)
    assert out.returncode in (0, 1), out.stderr
    assert out.stdout == "", "cite a file of this repository (docs/*.md) instead:\n" + out.stdout
