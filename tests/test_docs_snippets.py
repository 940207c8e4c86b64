"""Every ```python block of README.md and docs/*.md runs, so a snippet that drifts from the code
turns the suite red. ```bash blocks (and blocks of any other language) are not run.

Each block runs on its own, in a fresh namespace, with a temporary folder as the working
directory (so relative paths such as "runs/..." land there), and must be self-contained: it imports
what it uses and builds its own houses and models, at small sizes and a few steps. The one name the
test defines beforehand:

    DATA    the path of the tiny preset dataset (the session fixture `tiny` of tests/conftest.py);
            a block that reads a dataset reads it from DATA, and only such blocks wait for it.

The code is compiled under the Markdown file's own path with the block's line numbers, so a
failure's traceback shows the block and points at the line of README.md (or docs/NAME.md) that
failed; the test id names the file and the block's index in it (0-based, Python blocks only).
"""

import os
import re
import types

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
FENCE = re.compile(r"^```(\S*)\s*$")
USES_DATA = re.compile(r"\bDATA\b")


def doc_files() -> list[str]:
    docs = os.path.join(ROOT, "docs")
    names = sorted(f for f in os.listdir(docs) if f.endswith(".md")) if os.path.isdir(docs) else []
    return ["README.md"] + [os.path.join("docs", f) for f in names]


def python_blocks(text: str) -> list[tuple[int, str]]:
    """(first line number of the code, 1-based; the code) of every ```python block of `text`."""
    blocks, lang, start, body = [], None, 0, []
    for n, line in enumerate(text.splitlines(), 1):
        m = FENCE.match(line)
        if lang is None:
            if m:
                lang, start, body = m.group(1).lower(), n + 1, []
        elif line.strip() == "```":
            if lang in ("python", "py"):
                blocks.append((start, "\n".join(body) + "\n"))
            lang = None
        else:
            body.append(line)
    if lang is not None:
        raise ValueError(f"a ``` block opened at line {start - 1} is never closed")
    return blocks


def _collect():
    data, plain = [], []
    for rel in doc_files():
        with open(os.path.join(ROOT, rel)) as f:
            blocks = python_blocks(f.read())
        for i, (line, code) in enumerate(blocks):
            case = pytest.param(rel, line, code, id=f"{rel}-{i}")
            (data if USES_DATA.search(code) else plain).append(case)
    return data, plain


DATA_BLOCKS, PLAIN_BLOCKS = _collect()


def _at_line(code: types.CodeType, shift: int) -> types.CodeType:
    """`code` (and the functions it defines) moved `shift` lines down: line numbers count from a
    code object's first line, so a traceback then names the Markdown file's lines, and shows the
    block alone rather than the file from its top."""
    consts = tuple(_at_line(c, shift) if isinstance(c, types.CodeType) else c for c in code.co_consts)
    return code.replace(co_firstlineno=code.co_firstlineno + shift, co_consts=consts)


def _run(rel: str, line: int, code: str, names: dict) -> None:
    compiled = _at_line(compile(code, os.path.join(ROOT, rel), "exec"), line - 1)
    exec(compiled, {"__name__": "__docs_snippet__", **names})


@pytest.mark.parametrize("rel, line, code", PLAIN_BLOCKS)
def test_a_python_block_runs(rel, line, code, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    _run(rel, line, code, {})


@pytest.mark.parametrize("rel, line, code", DATA_BLOCKS)
def test_a_python_block_reading_the_dataset_runs(rel, line, code, tiny, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    _run(rel, line, code, {"DATA": tiny})


def test_the_readme_has_python_blocks_and_every_fence_closes():
    """The collection is not vacuous: the README's blocks are found (a parser that found none would
    pass every test above), and every doc's fences pair up."""
    with open(os.path.join(ROOT, "README.md")) as f:
        assert len(python_blocks(f.read())) >= 5
    for rel in doc_files():
        with open(os.path.join(ROOT, rel)) as f:
            python_blocks(f.read())  # raises on an unclosed block


def test_the_block_parser():
    text = "x\n```python\na = 1\n```\n```bash\nls\n```\n```\nplain\n```\n```py\nb = 2\nc = 3\n```\n"
    assert python_blocks(text) == [(3, "a = 1\n"), (12, "b = 2\nc = 3\n")]
    with pytest.raises(ValueError, match="never closed"):
        python_blocks("```python\na = 1\n")
