"""Run the ``python`` blocks of one doc, in order, in one namespace (a notebook's cells).

Usage: ``python run_python.py BLOCKS.json``, the file a list of ``{"where", "text"}``. A failing
block is named by its file and line; the names the blocks left are written to ``BLOCKS.json.out``
(those that are JSON-serialisable scalars, strings and lists of them), for the test's checks.
"""

from __future__ import annotations

import json
import sys
import traceback
from pathlib import Path


def main(path: str) -> int:
    import types

    blocks = json.loads(Path(path).read_text())
    module = types.ModuleType("__doc_blocks__")  # a module of its own, as a notebook's cells share one
    sys.modules[module.__name__] = module
    ns = module.__dict__
    for block in blocks:
        try:
            exec(compile(block["text"], block["where"], "exec"), ns)  # noqa: S102 - the docs are ours
        except BaseException:
            traceback.print_exc()
            print(f"python block {block['where']} failed", file=sys.stderr)
            return 1
    left = {}
    for name, value in ns.items():
        if name.startswith("_"):
            continue
        try:
            left[name] = json.loads(json.dumps(value))
        except (TypeError, ValueError):
            continue
    Path(path + ".out").write_text(json.dumps(left))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1]))
