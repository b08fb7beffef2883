"""The parameter tables of docs/interfaces.md, made from the nodes'
configurations (the one definition of each parameter).

    python tools/interfaces_tables.py          # rewrite the tables in the file
    python tools/interfaces_tables.py --check  # exit 1 if the file differs

Each table sits between ``<!-- parameters: NODE -->`` and
``<!-- /parameters -->``; tests/test_msgs_py.py checks that the file is
what this writes."""

from __future__ import annotations

import re
import sys
from pathlib import Path

DOC = Path(__file__).resolve().parents[1] / "docs" / "interfaces.md"


def node_specs() -> dict:
    from mml_field_controller.config import CONTROLLER_SPECS, GENERATOR_SPECS
    from mml_sim.recording.recorder import SPECS as RECORDER_SPECS
    from mml_sim.rig.config import SPECS as SWIMMER_SPECS
    return {"swimmer": SWIMMER_SPECS, "field_generator": GENERATOR_SPECS,
            "controller": CONTROLLER_SPECS, "recorder": RECORDER_SPECS}


def render(text: str) -> str:
    """``text`` with every generated table replaced by the code's."""
    from mml_msgs_py.config import docs_table
    specs = node_specs()

    def table(m):
        return f"{m.group(1)}\n{docs_table(specs[m.group(2)])}\n{m.group(3)}"
    return re.sub(r"(<!-- parameters: (\w+) -->)\n.*?\n(<!-- /parameters -->)", table, text,
                  flags=re.S)


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    text = DOC.read_text()
    new = render(text)
    if "--check" in argv:
        return 0 if new == text else 1
    DOC.write_text(new)
    return 0


if __name__ == "__main__":
    sys.exit(main())
