"""The repository stands on its own: it cites only files it contains, its Markdown links resolve, and every
"docs/authors_code.md §N" or "docs/mazes.md §N" citation names a section that exists."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
SCANNED = [ROOT / "src", ROOT / "tests", ROOT / "docs", ROOT / "benchmarks", ROOT / "README.md"]
TEXT_SUFFIXES = {".py", ".md", ".txt", ".json", ".csv", ".toml", ".cfg", ".yaml", ".yml", ".sh"}

# Files outside the repository that it must not cite (built from pieces so this file does not match).
FOREIGN = re.compile(
    "|".join(
        [
            "notes" + " §",
            "authors_code" + "_notes",
            "DESIGN" + r"\.md",
            "shared" + "/",
            "env_" + "feasibility",
            "reference" + "/mazes",
        ]
    )
)
LINK = re.compile(r"!?\[[^\]]*\]\(([^)\s]+)\)")
CITATION = re.compile(
    r"docs/(authors_code|mazes)\.md((?:\s*(?:,|-|–|and)?\s*§\s*\d+(?:\.\d+)*(?:[–-]\d+(?:\.\d+)*)?)+)"
)


def _text_files() -> list[Path]:
    files: list[Path] = []
    for base in SCANNED:
        candidates = [base] if base.is_file() else sorted(base.rglob("*"))
        files += [
            path
            for path in candidates
            if path.is_file()
            and path.suffix in TEXT_SUFFIXES
            and "__pycache__" not in path.parts
            and ".egg-info" not in str(path)
        ]
    return files


def _markdown_files() -> list[Path]:
    return [path for path in _text_files() if path.suffix == ".md"]


def _sections(document: Path) -> set[str]:
    """Section numbers of a document's headings: ``## 5. The learner`` -> 5, ``### §2.3 Social`` -> 2.3."""
    numbers = set()
    for line in document.read_text().splitlines():
        match = re.match(r"#{2,6}\s+§?(\d+(?:\.\d+)*)\.?\s", line)
        if match:
            numbers.add(match.group(1))
    return numbers


def test_the_scan_sees_the_repository() -> None:
    names = {path.relative_to(ROOT).as_posix() for path in _text_files()}
    assert {"README.md", "docs/design.md", "docs/authors_code.md", "src/hme/api.py"} <= names


def test_no_file_cites_a_file_outside_the_repository() -> None:
    hits = []
    for path in _text_files():
        for number, line in enumerate(path.read_text(errors="replace").splitlines(), start=1):
            if FOREIGN.search(line):
                hits.append(f"{path.relative_to(ROOT)}:{number}: {line.strip()[:100]}")
    assert not hits, "citations of files the repository does not contain:\n" + "\n".join(hits)


@pytest.mark.parametrize("document", _markdown_files(), ids=lambda p: p.relative_to(ROOT).as_posix())
def test_relative_markdown_links_resolve(document: Path) -> None:
    broken = []
    for target in LINK.findall(document.read_text()):
        if re.match(r"[a-z][a-z0-9+.-]*:", target) or target.startswith("#"):
            continue  # a URL or an anchor on the same page
        path = (document.parent / target.split("#", 1)[0]).resolve()
        if not path.exists():
            broken.append(target)
    assert not broken, f"{document.relative_to(ROOT)} links to missing files: {broken}"


def _heading_anchor(heading: str) -> str:
    """The anchor GitHub gives a Markdown heading: lower case, punctuation dropped, spaces as hyphens."""
    return re.sub(r"[^\w\- ]", "", heading.strip().lower()).replace(" ", "-")


def _anchors(document: Path) -> set[str]:
    """The anchors of a document's headings (outside code blocks; a repeated heading gets -1, -2, ...)."""
    found: set[str] = set()
    seen: dict[str, int] = {}
    in_code = False
    for line in document.read_text().splitlines():
        if line.startswith("```"):
            in_code = not in_code
        elif not in_code and (match := re.match(r"#{1,6}\s+(.*)", line)):
            anchor = _heading_anchor(match.group(1))
            found.add(f"{anchor}-{seen[anchor]}" if anchor in seen else anchor)
            seen[anchor] = seen.get(anchor, 0) + 1
    return found


def test_heading_anchor_follows_github() -> None:
    assert _heading_anchor("What the batches contain: stacks are 1–3 % of the goals") == (
        "what-the-batches-contain-stacks-are-13--of-the-goals"
    )
    assert _heading_anchor("Perceived `on_table` at 0.445 m") == "perceived-on_table-at-0445-m"


@pytest.mark.parametrize("document", _markdown_files(), ids=lambda p: p.relative_to(ROOT).as_posix())
def test_markdown_anchors_name_headings(document: Path) -> None:
    """A link to ``file.md#anchor`` or ``#anchor`` lands on a heading of that file."""
    broken = []
    for target in LINK.findall(document.read_text()):
        if re.match(r"[a-z][a-z0-9+.-]*:", target) or "#" not in target:
            continue
        path, anchor = target.split("#", 1)
        linked = document if not path else (document.parent / path).resolve()
        if linked.suffix == ".md" and linked.exists() and anchor not in _anchors(linked):
            broken.append(target)
    assert not broken, f"{document.relative_to(ROOT)} links to headings that do not exist: {broken}"


def test_section_citations_name_existing_sections() -> None:
    sections = {name: _sections(ROOT / "docs" / f"{name}.md") for name in ("authors_code", "mazes")}
    assert {"0.3", "1.3", "5.4", "10.10", "11.2"} <= sections["authors_code"]
    assert {"0", "1.2", "2.2", "3.2", "4", "5.3"} <= sections["mazes"]
    missing = []
    for path in _text_files():
        for name, cited in CITATION.findall(path.read_text(errors="replace")):
            for number in re.findall(r"\d+(?:\.\d+)*", cited):
                if number not in sections[name]:
                    missing.append(f"{path.relative_to(ROOT)}: docs/{name}.md §{number}")
    assert not missing, "citations of sections that do not exist:\n" + "\n".join(sorted(set(missing)))
