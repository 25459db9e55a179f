"""The package's structure: imports run one way (no cycles, function-level imports included), and the command line
holds no numerics (no CLI module over ~400 lines, none that imports jax's numerics directly), and functions read as
stages (none over 80 lines of code, ``simulate``'s body at most 60)."""

import ast
import functools
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
PKG = ROOT / "jaxlagrange"


def _modules() -> dict[str, Path]:
    mods = {}
    for path in PKG.rglob("*.py"):
        parts = list(path.relative_to(ROOT).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        mods[".".join(parts)] = path
    for path in (ROOT / "systems").rglob("*.py"):
        parts = ["jaxlagrange", "systems", *path.relative_to(ROOT / "systems").with_suffix("").parts]
        if parts[-1] == "__init__":
            parts = parts[:-1]
        mods[".".join(parts)] = path
    return mods


def _imports(name: str, path: Path, mods: dict) -> set[str]:
    """Every module of the package that ``name`` imports, at any depth of its code."""
    package = name if path.name == "__init__.py" else name.rsplit(".", 1)[0]
    out = set()
    tree = ast.parse(path.read_text())
    # an ``if TYPE_CHECKING:`` block never runs (it names the lazily imported subpackages for static tools), so its
    # imports cannot form a cycle; every other import counts, at any depth
    for node in ast.walk(tree):
        if isinstance(node, ast.If) and isinstance(node.test, ast.Name) and node.test.id == "TYPE_CHECKING":
            node.body = []
    for node in ast.walk(tree):
        targets = []
        if isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = package.split(".")
                anchor = anchor[: len(anchor) - (node.level - 1)]
                base = ".".join(anchor + ([base] if base else []))
            # ``from pkg import mod`` imports ``pkg.mod``; ``from mod import name`` imports ``mod``
            targets = [f"{base}.{a.name}" if f"{base}.{a.name}" in mods else base for a in node.names]
        for t in targets:
            if t in mods and t != name:
                out.add(t)
    return out


def test_no_import_cycles():
    mods = _modules()
    graph = {m: _imports(m, p, mods) for m, p in mods.items()}
    state, stack = {}, []

    def visit(m):
        state[m] = "open"
        stack.append(m)
        for t in sorted(graph[m]):
            if state.get(t) == "open":
                cycle = stack[stack.index(t) :] + [t]
                raise AssertionError("import cycle: " + " -> ".join(cycle))
            if t not in state:
                visit(t)
        stack.pop()
        state[m] = "done"

    for m in sorted(graph):
        if m not in state:
            visit(m)


def test_cli_is_thin():
    cli = PKG / "cli"
    modules = sorted(cli.glob("*.py"))
    assert len(modules) >= 5, "the command line is a package with one module per command"
    for path in modules:
        text = path.read_text()
        assert len(text.splitlines()) <= 400, f"{path.name} has {len(text.splitlines())} lines"
        tree = ast.parse(text)
        for node in ast.walk(tree):
            if isinstance(node, (ast.Import, ast.ImportFrom)):
                names = [a.name for a in node.names] + [getattr(node, "module", None) or ""]
                assert not any(n.startswith(("jax.lax", "jax.numpy", "scipy")) for n in names), (
                    f"{path.name} imports numerics ({names}): integration, fitting and figures belong to the library"
                )


# What only the route table and the backends may do: name a representation and branch on it, or look up the
# terms a Lagrangian carries itself (``jaxlagrange/_backends``, chosen by ``_route``)
_REPRESENTATION_HOMES = ("jaxlagrange/_route.py", "jaxlagrange/_backends/")
_OWN_TERMS = ("euler_lagrange_terms", "forward_dynamics")


def _branches_on_representation(tree) -> list[tuple[int, str]]:
    """``(line, what)`` for every ``route ==``/``route !=`` comparison, ``structured_terms(…)`` or
    ``structured_dynamics(…)`` call and ``getattr``/``hasattr`` of a Lagrangian's own terms in ``tree``."""
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Compare) and any(isinstance(op, (ast.Eq, ast.NotEq)) for op in node.ops):
            for side in (node.left, *node.comparators):
                name = side.attr if isinstance(side, ast.Attribute) else getattr(side, "id", None)
                if name == "route":
                    out.append((node.lineno, "route ==/!="))
        elif isinstance(node, ast.Call):
            f = node.func
            name = f.attr if isinstance(f, ast.Attribute) else getattr(f, "id", None)
            if name in ("structured_terms", "structured_dynamics"):
                out.append((node.lineno, f"{name}(...)"))
            if name in ("getattr", "hasattr") and any(
                isinstance(a, ast.Constant) and a.value in _OWN_TERMS for a in node.args
            ):
                out.append((node.lineno, f"{name}(..., {node.args[1].value!r})"))
    return out


def test_only_the_route_table_and_the_backends_branch_on_the_representation():
    # one backend per representation (entries, arrays, a Lagrangian's own terms), chosen once by ``_route``: a line
    # of shared code must not need to know which one it runs on
    offenders = []
    for path in sorted(PKG.rglob("*.py")):
        rel = path.relative_to(ROOT).as_posix()
        if rel.startswith(_REPRESENTATION_HOMES):
            continue
        found = _branches_on_representation(ast.parse(path.read_text()))
        offenders += [f"{rel}:{line}: {what}" for line, what in found]
    assert not offenders, "branching on the representation outside _route.py and _backends/:\n" + "\n".join(offenders)


def _code_lines(node, lines: list[str]) -> int:
    """The lines of code in a function's body: after its docstring, without blank lines and comment lines (the
    lines of the functions defined inside it count towards it too)."""
    body = node.body
    if (
        isinstance(body[0], ast.Expr)
        and isinstance(body[0].value, ast.Constant)
        and isinstance(body[0].value.value, str)
    ):
        body = body[1:]
    if not body:
        return 0
    return sum(
        1 for line in lines[body[0].lineno - 1 : node.end_lineno] if line.strip() and not line.strip().startswith("#")
    )


@functools.cache  # parsed once for the two tests below
def _function_lengths() -> dict[str, int]:
    """``{"path:line name": lines of code}`` for every function of the package."""
    out = {}
    for path in sorted(PKG.rglob("*.py")):
        text = path.read_text()
        lines = text.splitlines()
        for node in ast.walk(ast.parse(text)):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                out[f"{path.relative_to(ROOT)}:{node.lineno} {node.name}"] = _code_lines(node, lines)
    return out


def test_no_function_over_80_lines():
    # a function reads as stages of a screen each (issue 31): none longer than 80 lines of code, docstring aside
    long = sorted((n, where) for where, n in _function_lengths().items() if n > 80)
    assert not long, "functions over 80 lines of code: " + ", ".join(f"{where} ({n})" for n, where in long)


def test_simulate_reads_as_stages():
    # simulate's body is the list of its stages (check, route, step, loop, Trajectory): at most 60 lines
    (n,) = [
        n
        for where, n in _function_lengths().items()
        if where.startswith("jaxlagrange/_simulate.py:") and where.endswith(" simulate")
    ]
    assert n <= 60, f"simulate's body has {n} lines of code, docstring aside"


def test_every_package_is_installed():
    # pyproject lists its packages by name: one left out imports from a checkout (and an editable install) but is
    # missing from a wheel, so every folder of the package with an __init__.py must be in the list
    import tomllib

    config = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]
    listed = set(config["packages"])
    found = {".".join(p.parent.relative_to(ROOT).parts) for p in PKG.rglob("__init__.py")}
    found |= {"jaxlagrange.systems"}  # systems/ is mapped in by package-dir
    assert config["package-dir"]["jaxlagrange.systems"] == "systems"
    assert found == listed, (found - listed, listed - found)
