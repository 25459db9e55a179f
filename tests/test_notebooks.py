"""Every notebook in ``notebooks/`` runs top to bottom with errors not allowed (a notebook allowed to fail rots).

The notebooks assert their own physics (closed forms, the seed's equations, conserved quantities), so a change
that breaks what they show fails here too.
"""

import os
from pathlib import Path

import nbformat
import pytest
from jupyter_client.kernelspec import KernelSpecManager
from jupyter_client.manager import AsyncKernelManager
from nbclient import NotebookClient

ROOT = Path(__file__).resolve().parents[1]
NOTEBOOKS = sorted((ROOT / "notebooks").glob("*.ipynb"))


def _kernel_manager() -> AsyncKernelManager:
    # No kernelspec directories: only the native "python3" kernel of the running interpreter remains, so a
    # user-level "python3" kernelspec pointing at another Python cannot be picked up.
    ksm = KernelSpecManager(kernel_dirs=[])
    return AsyncKernelManager(kernel_name="python3", kernel_spec_manager=ksm)


def test_notebooks_exist():
    # the five walkthroughs: quick start, the seed's examples, constraints, chaos map, system identification
    assert len(NOTEBOOKS) >= 5, [p.name for p in NOTEBOOKS]


# the robots and impacts notebooks compile many programs (233 s and 103 s beside another worker, load 3): room for a
# slower CI machine, while a hang still fails
@pytest.mark.timeout(600)
@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.name)
@pytest.mark.slow
def test_notebook_executes(path, tmp_path):
    nb = nbformat.read(path, as_version=4)
    # the checkout's own packages first, whatever is installed
    pythonpath = os.pathsep.join(p for p in (str(ROOT), os.environ.get("PYTHONPATH", "")) if p)
    env = dict(os.environ, PYTHONPATH=pythonpath)
    client = NotebookClient(
        nb,
        km=_kernel_manager(),
        timeout=300,
        allow_errors=False,
        resources={"metadata": {"path": str(tmp_path)}},
    )
    client.execute(env=env)
    errors = [o for c in nb.cells for o in c.get("outputs", []) if o.get("output_type") == "error"]
    assert not errors
