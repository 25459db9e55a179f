"""The lazy package ``__init__`` (PEP 562): its name map, ``__all__`` and the ``TYPE_CHECKING`` imports that static
tools read name the same objects, and importing the package or its command line loads neither jax nor numpy (the
command sets its signal handlers first: issue 20, bug 10)."""

import ast
import importlib
import subprocess
import sys
import types
from pathlib import Path

import pytest

import jaxlagrange as jl

INIT = Path(jl.__file__)


def _type_checking_imports() -> tuple[dict[str, str], dict[str, str]]:
    """The ``if TYPE_CHECKING:`` block of __init__.py as (namespace name -> module, name -> defining module)."""
    tree = ast.parse(INIT.read_text())
    blocks = [n for n in tree.body if isinstance(n, ast.If) and getattr(n.test, "id", None) == "TYPE_CHECKING"]
    assert len(blocks) == 1
    submodules, names = {}, {}
    for node in blocks[0].body:
        assert isinstance(node, ast.ImportFrom) and node.level == 1, ast.dump(node)
        for alias in node.names:
            if node.module is None:  # from . import _neural as neural
                submodules[alias.asname] = "." + alias.name
            else:  # from ._simulate import simulate as simulate: the public name is the module's own
                assert alias.asname == alias.name, alias.name
                names[alias.name] = "." + node.module
    return submodules, names


def test_the_map_all_and_the_static_imports_agree():
    submodules, names = _type_checking_imports()
    assert jl._SUBMODULES == submodules
    assert jl._NAMES == names
    assert sorted(jl.__all__) == sorted([*submodules, *names]) and len(jl.__all__) == len(set(jl.__all__))
    assert {"simulate", "System", "neural", "multibody"} <= set(jl.__all__)


def test_every_name_is_the_object_its_module_defines():
    for name, module in jl._NAMES.items():
        assert getattr(jl, name) is getattr(importlib.import_module(module, "jaxlagrange"), name), name
    assert jl.neural is importlib.import_module("jaxlagrange._neural") and callable(jl.neural.mlp)
    assert jl.multibody is importlib.import_module("jaxlagrange.multibody")
    assert isinstance(jl.__version__, str) and jl.__version__
    assert set(jl.__all__) | {"__version__"} <= set(dir(jl))
    # the catalog stays a subpackage: an attribute once imported, as before
    from jaxlagrange import systems

    assert jl.systems is systems and "double_pendulum" in systems.catalog()


def test_star_import_and_unknown_names():
    namespace: dict = {}
    exec("from jaxlagrange import *", namespace)
    assert set(jl.__all__) <= set(namespace) and isinstance(namespace["neural"], types.ModuleType)
    with pytest.raises(AttributeError, match="has no attribute 'simulat'"):
        jl.simulat  # noqa: B018
    assert not hasattr(jl, "simulat")


@pytest.mark.slow
def test_importing_the_package_or_the_command_line_loads_no_jax():
    code = (
        "import sys, jaxlagrange, jaxlagrange.cli\n"
        "heavy = sorted(m for m in sys.modules if m.split('.')[0] in ('jax', 'jaxlib', 'numpy'))\n"
        "assert not heavy, heavy\n"
        "import jaxlagrange as jl; jl.simulate\n"
        "assert 'jax' in sys.modules\n"
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
