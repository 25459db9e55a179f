"""``jaxlagrange list``: the catalog systems, one line each, with coordinates, constraints and parameters."""

from __future__ import annotations

import inspect

from ._load import catalog, signature
from ._output import say, shown


def register(sub, common) -> None:
    p = sub.add_parser("list", help="list the catalog systems with their coordinates and parameters")
    p.set_defaults(func=main)


def main(args) -> int:
    cat = catalog()
    width = max((len(name) for name in cat), default=0)
    for name, factory in cat.items():
        params, _ = signature(factory)
        used = {}
        try:
            system = factory()
            used = dict(system.params)
            coords = ", ".join(system.coords) or f"{system.n} coordinates"
            extra = f", {system.m} constraint{'s' if system.m != 1 else ''}" if system.constraints is not None else ""
        except (ValueError, TypeError) as e:
            coords, extra = f"(cannot build with defaults: {e})", ""
        items = []
        for k, default in params.items():
            if default is inspect.Parameter.empty:
                items.append(f"{k}=<required>")
            elif default is None:
                # None means "the factory picks": show what it picked when it says (System.params), else "auto".
                items.append(f"{k}={shown(used[k])}" if k in used else f"{k}=auto")
            else:
                items.append(f"{k}={shown(default)}")
        say(f"{name:<{width}}  q = ({coords}){extra}  {' '.join(items)}".rstrip())
    return 0
