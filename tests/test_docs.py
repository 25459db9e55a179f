"""The reference site covers the whole public surface (like optax's coverage check), without building it.

- Every public name of ``jaxlagrange``, of its public subpackages (``jl.neural``, ``jaxlagrange.systems``) and of
  ``jaxlagrange.multibody`` once it imports has a ``::: name`` directive on a page under ``docs/``, and every
  directive names something that exists (or is pending, see ``docs/_hooks/hooks.py``).
- Every command of the command line has its generated help on the CLI page; every page and notebook is in the nav.
- Code blocks marked ``<!-- docs:run -->`` on the pages and the ``>>>`` examples of the docstrings run as written.

``mkdocs build --strict`` (in ``.ci/run``) checks the rest: rendering, links and anchors.
"""

import doctest
import importlib
import pkgutil
import re
import sys
import types
from pathlib import Path

import pytest

import jaxlagrange as jl

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"
PAGES = sorted(DOCS.rglob("*.md"))
DIRECTIVE = re.compile(r"^::: ([\w.]+)\s*$", re.M)
RUN_BLOCK = re.compile(r"<!-- docs:run -->\n```python\n(.*?)```", re.S)
# subpackages whose public names are part of the API (``jaxlagrange.cli`` is documented by its help texts)
SUBPACKAGES = ("neural", "systems", "multibody")

sys.path.insert(0, str(DOCS / "_hooks"))
hooks = importlib.import_module("hooks")
sys.path.pop(0)


def _optional(name: str) -> types.ModuleType | None:
    """``name`` imported, or ``None`` when it does not exist yet (any other import error is raised)."""
    try:
        return importlib.import_module(name)
    except ModuleNotFoundError as e:
        if e.name == name:
            return None
        raise


def _public(module: types.ModuleType) -> list[str]:
    """The public names a module defines: its ``__all__``, else its non-underscore attributes that are defined in
    jaxlagrange (not imports such as ``Callable``, nor submodules)."""
    if hasattr(module, "__all__"):
        # jaxlagrange's __all__ names its namespaces (jl.neural, jl.multibody) too: their names count one by one
        return [name for name in module.__all__ if not isinstance(getattr(module, name), types.ModuleType)]
    names = []
    for name, obj in vars(module).items():
        if name.startswith("_") or isinstance(obj, types.ModuleType):
            continue
        if (getattr(obj, "__module__", None) or "").startswith("jaxlagrange"):
            names.append(name)
    return names


def public_names() -> set[str]:
    importlib.import_module("jaxlagrange.systems")  # installed as a subpackage: an attribute once imported
    out = set()
    for name in _public(jl):
        out.add(f"jaxlagrange.{name}")
    for sub in SUBPACKAGES:
        module = getattr(jl, sub, None) or _optional(f"jaxlagrange.{sub}")
        if module is not None:
            out.update(f"jaxlagrange.{sub}.{name}" for name in _public(module))
    return out


def documented() -> set[str]:
    return {name for page in PAGES for name in DIRECTIVE.findall(page.read_text(encoding="utf-8"))}


def test_every_public_name_is_in_the_reference():
    names = public_names()
    assert "jaxlagrange.simulate" in names and "jaxlagrange.neural.mlp" in names and len(names) > 60
    missing = sorted(names - documented())
    assert not missing, (
        f"public names without a '::: name' line in docs/api/*.md (add each to the page of its area): {missing}"
    )


def test_the_coverage_check_sees_a_missing_name(tmp_path):
    # the check can fail: drop one directive and the name is reported missing
    page = (DOCS / "api" / "simulation.md").read_text(encoding="utf-8")
    assert "::: jaxlagrange.simulate\n" in page
    others = {n for p in PAGES if p.name != "simulation.md" for n in DIRECTIVE.findall(p.read_text(encoding="utf-8"))}
    without = others | set(DIRECTIVE.findall(page.replace("::: jaxlagrange.simulate\n", "")))
    assert "jaxlagrange.simulate" in public_names() - without


def _exists(name: str) -> bool:
    """Whether ``name`` resolves: the longest prefix that imports, then attributes (``jl.neural`` is one)."""
    parts = name.split(".")
    for i in range(len(parts), 0, -1):
        try:
            obj = importlib.import_module(".".join(parts[:i]))
        except ModuleNotFoundError:
            continue
        for attr in parts[i:]:
            if not hasattr(obj, attr):
                return False
            obj = getattr(obj, attr)
        return True
    return False


def test_every_directive_names_something_that_exists():
    stale = sorted(n for n in documented() if not _exists(n) and not n.startswith(hooks.PENDING))
    assert not stale, f"'::: name' lines for names that do not exist: {stale}"


def test_multibody_page_has_the_contract_names():
    # the contract's multibody names (api-contract.md) exist and are on the multibody page
    import jaxlagrange.multibody as mb

    text = (DOCS / "api" / "multibody.md").read_text(encoding="utf-8")
    for name in ("from_urdf", "Robot", "inertial_vector", "regressor", "from_mjcf"):
        assert hasattr(mb, name), name
        assert f"::: jaxlagrange.multibody.{name}\n" in text


def test_every_cli_command_has_its_help_on_the_cli_page():
    text = (DOCS / "api" / "cli.md").read_text(encoding="utf-8")
    commands = hooks.cli_parsers()
    assert {"list", "run", "sweep", "fit"} <= set(commands)
    missing = [c for c in commands if (f"<!-- cli-help: {c} -->" if c else "<!-- cli-help -->") not in text]
    assert not missing, f"CLI commands without '<!-- cli-help: COMMAND -->' in docs/api/cli.md: {missing}"
    assert "--steps" in hooks._help("run")  # the help text is the parser's


def test_every_page_and_notebook_is_in_the_nav():
    nav = (ROOT / "mkdocs.yml").read_text(encoding="utf-8")
    pages = [p.relative_to(DOCS).as_posix() for p in PAGES if "_hooks" not in p.parts]
    notebooks = [f"notebooks/{p.name}" for p in sorted((ROOT / "notebooks").glob("*.ipynb"))]
    missing = [p for p in pages + notebooks if f": {p}" not in nav]
    assert not missing, f"add these to the nav of mkdocs.yml: {missing}"


BLOCKS = [(p, i, code) for p in PAGES for i, code in enumerate(RUN_BLOCK.findall(p.read_text(encoding="utf-8")))]


@pytest.mark.parametrize("page, index, code", BLOCKS, ids=[f"{p.stem}-{i}" for p, i, _ in BLOCKS])
@pytest.mark.slow
def test_docs_block_runs(page, index, code):
    exec(compile(code, f"{page.relative_to(ROOT)} block {index}", "exec"), {"__name__": "__docs__"})


def _modules():
    yield jl
    for info in pkgutil.walk_packages(jl.__path__, "jaxlagrange."):
        if info.name != "jaxlagrange.__main__":
            yield importlib.import_module(info.name)
    yield importlib.import_module("jaxlagrange.systems")


def test_docstring_examples_run():
    finder, runner = doctest.DocTestFinder(), doctest.DocTestRunner(optionflags=doctest.NORMALIZE_WHITESPACE)
    tests = [t for m in _modules() for t in finder.find(m) if t.examples]
    assert tests, "no '>>>' examples found: the docstring examples are part of the documentation"
    for t in tests:
        runner.run(t)
    assert runner.failures == 0, f"{runner.failures} docstring example(s) failed (output above)"


def _griffe_package():
    """The package as mkdocstrings sees it: griffe's static load, with the site's extension and docstring style."""
    griffe = pytest.importorskip("griffe")
    extensions = griffe.load_extensions(f"{DOCS / '_hooks' / 'griffe_systems.py'}:SystemsSubpackage")
    return griffe.load(
        "jaxlagrange", docstring_parser="google", extensions=extensions, resolve_aliases=True, resolve_external=False
    )


def _returned_values(function) -> int:
    """How many values ``function`` returns by its annotation: the items of a fixed ``tuple[...]``, else one."""
    ann = function.returns
    elements = ann.slice.elements if getattr(ann, "is_tuple", False) else None
    return len(elements) if elements and "..." not in map(str, elements) else 1


def _returns_rows(package, names: set[str]) -> dict[str, tuple[int, int]]:
    """``path -> (rows of the rendered Returns table, values returned)`` where the two differ, for every public
    function, class and public method of a public class."""
    wrong = {}
    for full in sorted(names):
        obj = package[full.removeprefix("jaxlagrange.")]
        members = [m for k, m in obj.members.items() if not k.startswith("_")] if obj.is_class else []
        for o in [obj, *members]:
            if not (o.is_function and o.docstring):
                continue
            sections = o.docstring.parse("google", warn_unknown_params=False, warn_missing_types=False)
            for section in sections:
                if section.kind.value == "returns" and len(section.value) != _returned_values(o):
                    wrong[o.path] = (len(section.value), _returned_values(o))
    return wrong


def test_every_returns_section_renders_one_row_per_returned_value():
    # griffe (mkdocstrings' parser) makes a table row of every line of a Returns section at the item indentation, so a
    # description that goes on at that indentation renders as several rows with spurious types: it must continue on
    # lines indented one more level. A tuple annotation documents one row per element, anything else one row.
    wrong = _returns_rows(_griffe_package(), public_names())
    assert not wrong, (
        f"Returns sections that render as (rows, values returned) {wrong}: indent a description's continuation lines "
        "one more level, and name each element of a returned tuple ('A: ...')"
    )


def test_the_returns_check_sees_a_description_split_into_rows():
    # the check can fail: a continuation line at the item indentation is a second row of simulate's table
    package = _griffe_package()
    simulate = package["simulate"]
    simulate.docstring.value = "Run.\n\nReturns:\n  ``Trajectory``, its shapes\n  and its flags.\n"
    assert _returns_rows(package, {"jaxlagrange.simulate"}) == {"jaxlagrange.simulate": (2, 1)}
