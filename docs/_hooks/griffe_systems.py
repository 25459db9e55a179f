"""A griffe extension: the catalog lives in the top-level ``systems/`` folder and installs as ``jaxlagrange.systems``
(setuptools' ``package-dir``), which griffe's static loader cannot see inside ``jaxlagrange/``. Load that folder as
the subpackage ``jaxlagrange.systems`` (so that its relative imports resolve under the right name) and attach it,
so that ``::: jaxlagrange.systems.catalog`` works."""

from __future__ import annotations

from pathlib import Path

import griffe

SYSTEMS = Path(__file__).resolve().parents[2] / "systems" / "__init__.py"


class SystemsSubpackage(griffe.Extension):
    def on_package(self, *, pkg: griffe.Module, loader: griffe.GriffeLoader, **kwargs) -> None:
        if pkg.name == "jaxlagrange" and "systems" not in pkg.members:
            # griffe has no public call that loads a folder under another module's name
            pkg.set_member("systems", loader._load_module("systems", SYSTEMS, parent=pkg))
