"""The fenced blocks of README.md and docs/*.md: a small parser of ``` fences.

A fence opens with three backticks at any indentation (blocks inside list items are indented) and
an optional language tag, and closes with three backticks at the same indentation or less. The
block's text is dedented by the opening fence's indentation.
"""

from __future__ import annotations

import hashlib
import re
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).parents[2]
FENCE = re.compile(r"^(?P<indent>[ \t]*)```(?P<tag>[^`\s]*)[ \t]*$")


@dataclass(frozen=True)
class Block:
    path: str  # relative to the repository root: "README.md", "docs/aws.md"
    line: int  # 1-based line of the opening fence
    tag: str  # "" when untagged
    text: str

    @property
    def where(self) -> str:
        return f"{self.path}:{self.line}"

    @property
    def digest(self) -> str:
        """12 hex digits of the text's SHA-256: names an exact version of the block."""
        return hashlib.sha256(self.text.encode()).hexdigest()[:12]

    @property
    def first_line(self) -> str:
        return next((ln.strip() for ln in self.text.splitlines() if ln.strip()), "")


def parse(text: str, path: str = "<text>") -> list[Block]:
    """Every fenced block of a Markdown text, in order. An unclosed fence is an error."""
    blocks: list[Block] = []
    lines = text.splitlines()
    i = 0
    while i < len(lines):
        opening = FENCE.match(lines[i])
        if not opening:
            i += 1
            continue
        indent = len(opening["indent"])
        body: list[str] = []
        j = i + 1
        while j < len(lines):
            closing = FENCE.match(lines[j])
            if closing and not closing["tag"] and len(closing["indent"]) <= indent:
                break
            body.append(lines[j][indent:] if lines[j][:indent].strip() == "" else lines[j].lstrip())
            j += 1
        else:
            raise ValueError(f"{path}:{i + 1}: fence never closed")
        blocks.append(Block(path=path, line=i + 1, tag=opening["tag"], text="\n".join(body) + "\n"))
        i = j + 1
    return blocks


def doc_files(root: Path = ROOT) -> list[Path]:
    return [root / "README.md", *sorted((root / "docs").glob("*.md"))]


def all_blocks(root: Path = ROOT) -> list[Block]:
    return [b for f in doc_files(root) for b in parse(f.read_text(encoding="utf-8"), str(f.relative_to(root)))]
