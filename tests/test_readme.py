"""The README's Python code runs, and its documentation links lead somewhere.

Every fenced ```python block of README.md is executed on its own, in a fresh namespace, with a
temporary directory as the working directory; a block that raises fails its test with the
README line it starts on (the traceback's line numbers are README lines too).
"""

from __future__ import annotations

import re
import traceback
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
DOCS = ROOT / "docs"
#: "About 150-200 lines" (issue 23), with a little slack before this test objects.
README_MAX_LINES = 220

_FENCE = re.compile(r"^(`{3,}|~{3,})\s*([\w+-]*)")
_LINK = re.compile(r"\]\(([^)\s]+)\)|<img [^>]*src=\"([^\"]+)\"")


def code_blocks(text: str, language: str = "python") -> list[tuple[int, str]]:
    """(line of the first code line, code) of every fenced block in ``language``."""
    blocks, lines = [], text.splitlines()
    i = 0
    while i < len(lines):
        m = _FENCE.match(lines[i])
        if not m:
            i += 1
            continue
        fence, lang, start = m.group(1), m.group(2).lower(), i + 1
        i += 1
        while i < len(lines) and not lines[i].startswith(fence):
            i += 1
        if lang == language:
            blocks.append((start + 1, "\n".join(lines[start:i]) + "\n"))
        i += 1  # the closing fence
    return blocks


BLOCKS = code_blocks(README.read_text(encoding="utf-8"))


def test_blocks_are_found_with_their_line_and_a_failure_names_it():
    text = "# t\n\n```python\nx = 1\n\nraise ValueError(x)\n```\n```bash\nls\n```\n"
    assert code_blocks(text) == [(4, "x = 1\n\nraise ValueError(x)\n")]
    line, code = code_blocks(text)[0]
    with pytest.raises(ValueError) as info:
        exec(compile("\n" * (line - 1) + code, "README.md", "exec"), {})
    assert info.traceback[-1].lineno + 1 == 6  # pytest counts from 0


def test_the_readme_has_python_code():
    assert BLOCKS, "README.md: no ```python block found (the API example is gone?)"


@pytest.mark.parametrize(("line", "code"), BLOCKS, ids=[f"README.md:{n}" for n, _ in BLOCKS])
def test_a_readme_python_block_runs(line, code, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    # Padding puts the block's lines at their README line numbers in a traceback.
    compiled = compile("\n" * (line - 1) + code, str(README), "exec")
    try:
        exec(compiled, {"__name__": "__readme__"})
    except Exception:  # noqa: BLE001 (any error of the block is the failure)
        pytest.fail(
            f"README.md: the python block starting at line {line} raised:\n"
            + traceback.format_exc(),
            pytrace=False,
        )


def test_the_readme_is_one_page():
    n = len(README.read_text(encoding="utf-8").splitlines())
    assert n <= README_MAX_LINES, f"README.md: {n} lines (about 200 at most; move detail to docs/)"


def test_every_docs_page_is_linked_from_the_readme():
    text = README.read_text(encoding="utf-8")
    linked = {(README.parent / t).resolve() for t, _, _ in _links(text) if t}
    missing = [p.name for p in sorted(DOCS.glob("*.md")) if p.resolve() not in linked]
    assert not missing, f"README.md links no docs page named {missing}"


def _links(text: str) -> list[tuple[str, str, int]]:
    """(relative target, #anchor or "", line) of every local link and image."""
    found = []
    for n, row in enumerate(text.splitlines(), 1):
        for m in _LINK.finditer(row):
            target, _, anchor = (m.group(1) or m.group(2)).partition("#")
            if not re.match(r"^[a-z][a-z0-9+.-]*:", target):  # no http:, mailto: ...
                found.append((target, anchor, n))
    return found


def _anchors(text: str) -> set[str]:
    """The anchors GitHub makes of a page's headings (outside code blocks)."""
    anchors, fence = set(), None
    for row in text.splitlines():
        m = _FENCE.match(row)
        if m and (fence is None or row.startswith(fence)):
            fence = m.group(1) if fence is None else None
            continue
        if fence is None and (h := re.match(r"^#{1,6}\s+(.*?)\s*#*$", row)):
            words = "".join(c for c in h.group(1).lower() if c.isalnum() or c in " -_")
            anchors.add(words.replace(" ", "-"))
    return anchors


@pytest.mark.parametrize("page", [README, *sorted(DOCS.glob("*.md"))], ids=lambda p: p.name)
def test_local_links_lead_to_files_and_headings(page):
    broken = []
    for target, anchor, n in _links(page.read_text(encoding="utf-8")):
        path = (page.parent / target) if target else page
        if not path.exists():
            broken.append(f"{page.relative_to(ROOT)}:{n}: {target} does not exist")
        elif anchor and path.suffix == ".md":
            if anchor not in _anchors(path.read_text(encoding="utf-8")):
                broken.append(f"{page.relative_to(ROOT)}:{n}: no heading #{anchor} in {target}")
    assert not broken, "broken links:\n" + "\n".join(broken)
