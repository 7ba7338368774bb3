"""The stack's parameter table: every module's declarations, collected into one store.

Each module declares its parameters beside it (its ``PARAMS``: flightstack.params.ParamDef);
:func:`declarations` lists them by module in the store's order (the index of the MAVLink parameter
protocol), :func:`build_param_store` seeds the store with them, and :func:`markdown` writes them as
docs/parameters.md. This module sits above every module that declares parameters, so
flightstack.params stays below them all.

    python -m flightstack.paramtable            # writes docs/parameters.md
    python -m flightstack.paramtable --check    # exit 1 when docs/parameters.md differs
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from flightstack import commander as _commander
from flightstack.control import gains as _gains
from flightstack.control import integral as _integral
from flightstack.mavlink import signing as _signing
from flightstack.mission import plan as _plan
from flightstack.mission import store as _store
from flightstack.navigator import manager as _manager
from flightstack.navigator import shaper as _shaper
from flightstack.params import REAL32, ParamDef, ParamStore

__all__ = ["declarations", "build_param_store", "gains_from_store", "markdown", "DOC_PATH", "main"]

DOC_PATH = Path(__file__).resolve().parent.parent / "docs" / "parameters.md"

#: the modules whose declarations fill a field of flightstack.control.gains.Gains
_GAIN_MODULES = (_gains.__name__, _integral.__name__)


def declarations(commander: Any = None) -> list[tuple[str, list[ParamDef]]]:
    """(module, its declarations) for every module that declares parameters, in the store's order.

    ``commander``: a flightstack.commander.CommanderParams whose values are the commander's
    defaults (default: its own defaults).
    """
    return [
        (_gains.__name__, list(_gains.PARAMS)),
        (_integral.__name__, list(_integral.PARAMS)),
        (_commander.__name__, _commander.declarations(commander)),
        (_shaper.__name__, list(_shaper.PARAMS)),
        (_store.__name__, list(_store.PARAMS)),
        (_plan.__name__, list(_plan.PARAMS)),
        (_manager.__name__, list(_manager.PARAMS)),
        (_signing.__name__, list(_signing.PARAMS)),
    ]


def _gains_validator(candidate: dict[str, float]) -> str | None:
    """The gains' own cross-checks (a vectoring rate a whole multiple of the pose rate, filter and
    shaper limits) on a proposed change."""
    try:
        _gains.gains_from_values(candidate)
    except _gains.GainsError as exc:
        return str(exc)
    return None


def build_param_store(gains: Any = None, commander: Any = None) -> ParamStore:
    """The store seeded with every module's declarations.

    ``gains``: a flightstack.control.gains.Gains whose values become the TRI_ gains' defaults
    (default: the declared defaults); ``commander``: a flightstack.commander.CommanderParams (default:
    its defaults). A validator runs the gains' cross-checks on every change.
    """
    G = _gains.Gains() if gains is None else gains
    store = ParamStore()
    for module, defs in declarations(commander):
        for d in defs:
            store.define(_gains.seeded(d, G) if module in _GAIN_MODULES else d)
    store.add_validator(_gains_validator)
    return store


def gains_from_store(store: ParamStore) -> Any:
    """A validated flightstack.control.gains.Gains from the store's present values."""
    return _gains.gains_from_values(store.as_dict())


# ------------------------------------------------------------------------------------ the document
def _num(d: ParamDef, v: float) -> str:
    """The shortest text that reads back as exactly ``v``."""
    if d.ptype != REAL32:
        return str(int(v))
    text = repr(float(v))
    return text[:-2] if text.endswith(".0") else text


def _cell(text: str) -> str:
    return text.replace("|", "\\|")


def markdown() -> str:
    """docs/parameters.md: every declaration, grouped by the module that declares it."""
    lines = [
        "# Parameters",
        "",
        "Generated from the declarations (`python -m flightstack.paramtable`; a test checks that this",
        "file matches them). Each parameter is declared once, beside the module that reads it. The stack",
        "serves them over MAVLink's parameter protocol and records them in every flight log. Set one at",
        "start-up with `tricopter sitl --param NAME=VALUE` (or `tricopter stack`), or in flight with",
        "PARAM_SET. Types are MAVLink's: REAL32, or INT32 (switches are INT32 0/1).",
        "\"Reboot\" marks a parameter applied only at the next start.",
        "",
    ]
    for module, defs in declarations():
        lines += [f"## `{module}`", "", "| Name | Type | Default | Range | Unit | Description |",
                  "|---|---|---|---|---|---|"]
        for d in defs:
            desc = _cell(d.description) + (" (reboot)" if d.reboot else "")
            lines.append(f"| `{d.name}` | {d.ptype} | {_num(d, d.default)} | "
                         f"{_num(d, d.min)} .. {_num(d, d.max)} | {_cell(d.unit)} | {desc} |")
        lines.append("")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m flightstack.paramtable", description=markdown.__doc__)
    ap.add_argument("--out", type=Path, default=DOC_PATH, help="where to write (default docs/parameters.md)")
    ap.add_argument("--check", action="store_true", help="only compare: exit 1 when the file differs")
    args = ap.parse_args(argv)
    text = markdown()
    if args.check:
        same = args.out.is_file() and args.out.read_text() == text
        if not same:
            print(f"{args.out} does not match the declarations: run python -m flightstack.paramtable",
                  file=sys.stderr)
        return 0 if same else 1
    args.out.write_text(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
