"""The documentation: its code runs, its generated pages are current, its links resolve.

`make docs` (run by `make test`) builds the site with `mkdocs build --strict`, which checks
the links and anchors between the site's pages; the tests here cover what that build does
not: that the pages' code runs as a reader would run it, and the README's links. Links to
other sites are not checked: the build machines have no network.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest
from markdown.extensions.toc import slugify

ROOT = Path(__file__).resolve().parent.parent
DOCS = ROOT / "docs"
FENCE = re.compile(r"^```python\n(.*?)^```", flags=re.S | re.M)


def code_pages() -> list[Path]:
    """The pages whose ```python blocks are a program to run: getting started, tutorials.

    Only blocks fenced exactly ```python run (in page order, as one program); show output or
    code that is not meant to run as ```text or ```pycon.
    """
    pages = [DOCS / "getting-started.md", *sorted((DOCS / "tutorials").glob("*.md"))]
    return [page for page in pages if FENCE.search(page.read_text())]


def test_getting_started_has_code() -> None:
    assert DOCS / "getting-started.md" in code_pages()


@pytest.mark.parametrize("page", code_pages(), ids=lambda p: str(p.relative_to(DOCS)))
def test_the_pages_code_runs_as_written(page: Path, tmp_path: Path) -> None:
    """The page's python blocks, in order, as one program in a folder with no checkout."""
    code = "\n".join(FENCE.findall(page.read_text()))
    # Rerun writes its settings under XDG folders: a fresh pair per page, and CI=1.
    env = {**os.environ, "CI": "1"}
    env |= {k: str(tmp_path / k.lower()) for k in ("XDG_CONFIG_HOME", "XDG_DATA_HOME")}
    proc = subprocess.run(
        [sys.executable, "-c", code],
        cwd=tmp_path,
        env=env,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert proc.returncode == 0, f"{page.name} failed:\n{proc.stderr[-3000:]}"


def test_generated_reference_pages_are_current() -> None:
    """A fresh interpreter, so that nothing a test registered leaks into the tables."""
    proc = subprocess.run(
        [sys.executable, str(ROOT / "scripts" / "update_docs.py"), "--check"],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 0, proc.stdout + proc.stderr[-2000:] + "\nrun: scripts/update_docs.py"


def test_changelog_page_includes_the_changelog() -> None:
    assert (DOCS / "changelog.md").read_text().strip() == '--8<-- "CHANGELOG.md"'
    assert "## [Unreleased]" in (ROOT / "CHANGELOG.md").read_text()


# Links: [text](target "title") and ![alt](target), outside code.
LINK = re.compile(r"!?\[[^\]]*\]\(\s*<?([^)\s>]+)>?(?:\s+\"[^\"]*\")?\s*\)")
FENCED = re.compile(r"^(```|~~~).*?^\1", flags=re.S | re.M)
CODE = re.compile(FENCED.pattern + r"|`[^`\n]*`", flags=re.S | re.M)
HEADING = re.compile(r"^#{1,6}\s+(.*?)\s*#*\s*$", flags=re.M)
EXPLICIT_ID = re.compile(r"\{#([\w-]+)\}|<a\s+(?:id|name)=\"([^\"]+)\"")


def github_slug(title: str) -> str:
    """GitHub's heading anchor: lower case, punctuation dropped, spaces to hyphens."""
    return re.sub(r"[^\w\- ]", "", title.strip().lower()).replace(" ", "-")


def anchors(page: Path) -> set[str]:
    """The anchors a page defines, as MkDocs and as GitHub spell its headings."""
    text = FENCED.sub("", page.read_text())
    titles = [re.sub(r"\{#[\w-]+\}|[`*]", "", t).strip() for t in HEADING.findall(text)]
    ids = {a or b for a, b in EXPLICIT_ID.findall(text)}
    return ids | {slugify(t, "-") for t in titles} | {github_slug(t) for t in titles}


def markdown_files() -> list[Path]:
    return [ROOT / "README.md", *sorted(DOCS.rglob("*.md"))]


def broken_links(page: Path) -> list[str]:
    """The relative links of ``page`` whose file, or anchor in a Markdown file, is missing."""
    broken = []
    for target in LINK.findall(CODE.sub("", page.read_text())):
        if re.match(r"^[a-z][a-z0-9+.-]*:", target, flags=re.I):  # http:, mailto:, ...
            continue
        path, _, anchor = target.partition("#")
        file = (page.parent / path).resolve() if path else page
        if not file.exists():
            broken.append(f"{target}: no file {os.path.relpath(file, ROOT)}")
        elif anchor and file.suffix == ".md" and anchor not in anchors(file):
            broken.append(f"{target}: no heading #{anchor} in {os.path.relpath(file, ROOT)}")
    return broken


@pytest.mark.parametrize("page", markdown_files(), ids=lambda p: str(p.relative_to(ROOT)))
def test_relative_links_resolve(page: Path) -> None:
    assert broken_links(page) == []


def test_the_link_check_sees_a_broken_link(tmp_path: Path) -> None:
    (tmp_path / "a.md").write_text("# Title\n\n[ok](a.md#title) [bad](b.md) [gone](#nowhere)\n")
    assert [b.split(":")[0] for b in broken_links(tmp_path / "a.md")] == ["b.md", "#nowhere"]


def test_citation_file_is_valid_cff() -> None:
    """CITATION.cff parses as YAML with the keys CFF 1.2.0 requires, the paper among its
    references by its title, and the package's version."""
    import tomllib

    import yaml

    cff = yaml.safe_load((ROOT / "CITATION.cff").read_text())
    assert cff["cff-version"] == "1.2.0"
    assert {"message", "title", "authors"} <= set(cff)
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    assert cff["version"] == project["version"], "bump CITATION.cff's version with pyproject's"
    readme = (ROOT / "README.md").read_text()
    assert cff["title"] in " ".join(readme.split()), "the README cites the software by its title"
    (paper,) = cff["references"]
    assert paper["title"].startswith("An adaptive H∞ control for robotic manipulator")
    assert {"type", "authors"} <= set(paper)


DOCS_BUDGET = 3_000_000  # bytes: the pages and the few figures they show, no generated dumps


def test_docs_stays_small() -> None:
    """Generated outputs live in results/site/ (scripts/results.py), not in docs/."""
    sizes = {p: p.stat().st_size for p in DOCS.rglob("*") if p.is_file()}
    total = sum(sizes.values())
    largest = sorted(sizes, key=sizes.__getitem__, reverse=True)[:3]
    assert total < DOCS_BUDGET, (
        f"docs/ holds {total:,} bytes (budget {DOCS_BUDGET:,}); largest: "
        + ", ".join(f"{p.relative_to(DOCS)} {sizes[p]:,}" for p in largest)
    )
