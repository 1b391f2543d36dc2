"""The README and docs/ as written: every Python block runs, every relative link resolves.

Each ```python block of README.md and docs/*.md runs in a fresh namespace and prints something
(the examples print their tables); a block that needs a long run is written as ```text or
```bash instead. Every relative link of README.md, docs/*.md and benchmarks/README.md points to
a file that exists, and a ``#fragment`` to a heading of the file it names.
"""

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
DOCS = sorted((ROOT / "docs").glob("*.md"))
PAGES = [README, *DOCS, ROOT / "benchmarks" / "README.md"]

FENCE = re.compile(r"^```.*?^```[ \t]*$", re.S | re.M)
LINK = re.compile(r"\[[^\]]*\]\(([^)\s]+)\)")


def _name(path: Path) -> str:
    return path.relative_to(ROOT).as_posix()


BLOCKS = [
    (_name(page), i, code)
    for page in (README, *DOCS)
    for i, code in enumerate(re.findall(r"```python\n(.*?)```", page.read_text("utf-8"), re.S))
]


def _slug(heading: str) -> str:
    """GitHub's anchor of a heading: lower case, punctuation dropped, spaces as hyphens."""
    text = heading.strip().lower().replace("`", "")
    return re.sub(r"[^\w\- ]", "", text).replace(" ", "-")


def _anchors(page: Path) -> set[str]:
    text = FENCE.sub("", page.read_text("utf-8"))
    return {_slug(m) for m in re.findall(r"^#{1,6} (.+)$", text, re.M)}


def test_readme_has_python_examples():
    assert any(name == "README.md" for name, _, _ in BLOCKS)


def test_readme_is_short():
    assert len(README.read_text("utf-8").splitlines()) <= 300


def test_docs_exist():
    assert DOCS
    for page in PAGES:
        assert page.is_file(), page


@pytest.mark.parametrize(("name", "index", "code"), BLOCKS, ids=[f"{n}-{i}" for n, i, _ in BLOCKS])
def test_python_block_runs(name, index, code, capsys):
    exec(compile(code, f"{name} block {index}", "exec"), {})
    assert capsys.readouterr().out  # the examples print their tables


@pytest.mark.parametrize("page", PAGES, ids=_name)
def test_relative_links_resolve(page):
    text = FENCE.sub("", page.read_text("utf-8"))
    targets = [t for t in LINK.findall(text) if not re.match(r"[a-z][a-z0-9+.-]*:", t)]
    assert targets, "no relative link: is the pattern still right?"
    broken = []
    for target in targets:
        path, _, fragment = target.partition("#")
        file = (page.parent / path).resolve() if path else page
        if not file.exists():
            broken.append(f"{target}: no file {_name(file) if ROOT in file.parents else file}")
        elif fragment and file.suffix == ".md" and fragment not in _anchors(file):
            broken.append(f"{target}: no heading #{fragment} in {_name(file)}")
    assert not broken, broken
