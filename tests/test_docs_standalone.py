"""The repository stands alone: every citation and relative Markdown link resolves inside it.

Citations of facts use ``[ref §N.M]``, a section of ``docs/reference.md``. A tracked file fails
this test when it names a file outside the repository (the developers' shared notes), uses the
old numbered citations of those notes, cites a ``§`` that ``docs/reference.md`` does not have,
mentions an issue by number instead of saying what was decided, or when a relative link in a
Markdown file points at nothing.
"""

from __future__ import annotations

import os
import re
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
REFERENCE = ROOT / "docs" / "reference.md"
THIS_FILE = Path(__file__).resolve()

# Paths outside the repository: a relative path climbing out of the file's folder ("../x",
# resolved against the file: outside when it leaves the repository's root), and an absolute path
# into a machine's work or home directories.
CLIMB = re.compile(r"(?:\.\./)+[\w.-]+")
ABSOLUTE = re.compile(r"(?<![\w.:/~-])/(?:work|home|root|Users)/[\w./-]+")
# The old citation forms: "ref 6.2", "reference Sec. 5", "ref Sec. 7", "reference 3.1" (their
# sections were 1-10). "yaw reference 179 deg" or "velocity ref 0.255" are not citations.
OLD_CITATION = re.compile(
    r"\b(?:ref|reference)\.?\s+(?:Sec\.?\s*)?(?:10|[1-9])(?:\.[1-9])?\b(?![.\d])", re.IGNORECASE
)
SECTION = re.compile(r"§\s*(\d+(?:\.\d+)*)")
ISSUE = re.compile(r"\bissues?\s+#?\d+", re.IGNORECASE)
MD_LINK = re.compile(r"(?<!!)\[[^\]\n]*\]\(([^)\s]+)(?:\s+\"[^\"]*\")?\)")
# A repository path quoted whole in backticks: `imavctl/agent/agent.py`, `tests/oracles/`.
REPO_PATH = re.compile(
    r"`((?:imavctl|tests|docs|benchmarks|arenas|examples|missions|\.ci)/[A-Za-z0-9_./-]*)`"
)
SKIP_SUFFIXES = {".png", ".jpg", ".jpeg", ".gif", ".mcap", ".pdf", ".ico", ".gz", ".zip"}
SKIP_DIRS = {".git", ".venv", "runs", "__pycache__", ".mypy_cache", ".ruff_cache", "build"}


def tracked_files() -> list[Path]:
    """The repository's files: ``git ls-files`` in a checkout, else a walk of the tree."""
    try:
        out = subprocess.run(
            ["git", "ls-files", "-z"], cwd=ROOT, capture_output=True, check=True, timeout=60
        ).stdout.decode()
        names = [n for n in out.split("\0") if n]
    except (OSError, subprocess.CalledProcessError, subprocess.TimeoutExpired):
        names = []
        for dirpath, dirnames, filenames in os.walk(ROOT):
            dirnames[:] = [
                d for d in dirnames if d not in SKIP_DIRS and not d.endswith(".egg-info")
            ]
            names += [os.path.relpath(os.path.join(dirpath, f), ROOT) for f in filenames]
    paths = [ROOT / n for n in names]
    return [p for p in paths if p.is_file() and p.suffix.lower() not in SKIP_SUFFIXES]


def read_text(path: Path) -> str | None:
    try:
        return path.read_text(encoding="utf-8")
    except (UnicodeDecodeError, OSError):
        return None


def reference_sections(text: str) -> set[str]:
    """Section numbers of docs/reference.md headings ("## 5. ..." -> "5", "### 5.1 ..." -> "5.1")."""
    return {m.group(1) for m in re.finditer(r"^#{2,4}\s+(\d+(?:\.\d+)*)\.?\s", text, re.MULTILINE)}


def outside_paths(line: str, folder: Path) -> list[str]:
    """The paths in ``line`` (of a file in ``folder``) that lead out of the repository."""
    found = [m.group(0) for m in ABSOLUTE.finditer(line)]
    for m in CLIMB.finditer(line):
        if not (folder / m.group(0)).resolve().is_relative_to(ROOT):
            found.append(m.group(0))
    return found


def citation_problems(text: str, sections: set[str], folder: Path = ROOT) -> list[str]:
    """Every outside path, old-form citation, unknown section and issue number in ``text`` (a
    file in ``folder``)."""
    found: list[str] = []
    for lineno, line in enumerate(text.splitlines(), start=1):
        for outside in outside_paths(line, folder):
            found.append(f"line {lineno}: names a file outside the repository: {outside!r}")
        for m in OLD_CITATION.finditer(line):
            found.append(f"line {lineno}: old citation {m.group(0)!r}: cite [ref §N.M]")
        for m in SECTION.finditer(line):
            if m.group(1) not in sections:
                found.append(f"line {lineno}: §{m.group(1)} is not a section of docs/reference.md")
        for m in ISSUE.finditer(line):
            found.append(f"line {lineno}: {m.group(0)!r}: say what was decided, not the issue")
    return found


def broken_links(path: Path, text: str) -> list[str]:
    """Relative Markdown links of ``path`` whose target does not exist."""
    found: list[str] = []
    in_code = False
    for lineno, line in enumerate(text.splitlines(), start=1):
        if line.lstrip().startswith("```"):
            in_code = not in_code
            continue
        if in_code:
            continue
        for m in MD_LINK.finditer(re.sub(r"`[^`]*`", "", line)):
            target = m.group(1).split("#", 1)[0]
            if not target or re.match(r"^[a-z][a-z0-9+.-]*:", target, re.IGNORECASE):
                continue  # an anchor in the same file, or a URL (http:, mailto:, ...)
            resolved = (path.parent / target).resolve()
            if not resolved.exists() or not resolved.is_relative_to(ROOT):
                found.append(f"line {lineno}: link target {m.group(1)!r} does not exist")
    return found


def missing_paths(text: str) -> list[str]:
    """Repository paths a Markdown page quotes in backticks that do not exist."""
    found: list[str] = []
    for lineno, line in enumerate(text.splitlines(), start=1):
        for m in REPO_PATH.finditer(line):
            if not (ROOT / m.group(1).rstrip("/")).exists():
                found.append(f"line {lineno}: {m.group(1)!r} does not exist in the repository")
    return found


SECTIONS = reference_sections(REFERENCE.read_text(encoding="utf-8"))


def test_reference_page_has_numbered_sections_and_states_the_citation_form():
    text = REFERENCE.read_text(encoding="utf-8")
    assert {"1.1", "2.5", "3.3", "4.3", "5.1", "6.1", "7.1", "8.1"} <= SECTIONS
    assert "[ref §N.M]" in text


def test_the_checker_tells_citations_from_prose():
    text = "\n".join(
        [
            "pole (ref 6.2: tau)",  # old form
            "as reference Sec. 5 says",  # old form
            "[ref §5.1] and [ref §99.9]",  # one good, one unknown section
            "see ../notes/plan.md or /work/notes/plan.md",  # two outside paths
            "decided in issue 7",  # issue number
            "yaw reference 179 deg, velocity ref 0.255 m/s, reference 90: fine",  # prose
        ]
    )
    problems = citation_problems(text, SECTIONS)
    lines = [p.split(":")[0] for p in problems]
    assert lines == ["line 1", "line 2", "line 3", "line 4", "line 4", "line 5"], problems
    assert "§99.9" in problems[2]
    # a link climbing out of docs/ to the repository's root stays inside it
    assert outside_paths("[readme](../README.md)", ROOT / "docs") == []
    assert outside_paths("[readme](../README.md)", ROOT) == ["../README.md"]


def test_the_link_checker_finds_a_missing_target():
    page = ROOT / "docs" / "example.md"  # resolved relative to docs/, never written
    text = "[ok](reference.md) [anchor](#x) [web](https://example.org) [bad](nowhere.md)\n"
    text += "```\n[in code](missing.md)\n```\n"
    assert broken_links(page, text) == ["line 1: link target 'nowhere.md' does not exist"]
    quoted = "`imavctl/agent/agent.py` `tests/oracles/` `imavctl/no_such.py` `runs/<dir>/x`"
    assert missing_paths(quoted) == [
        "line 1: 'imavctl/no_such.py' does not exist in the repository"
    ]


FILES = [p for p in tracked_files() if p.resolve() != THIS_FILE]


@pytest.mark.parametrize("path", FILES, ids=lambda p: str(p.relative_to(ROOT)))
def test_every_citation_resolves_inside_the_repository(path: Path):
    text = read_text(path)
    if text is None:
        pytest.skip("not a text file")
    problems = citation_problems(text, SECTIONS, path.parent)
    assert not problems, f"{path.relative_to(ROOT)}:\n  " + "\n  ".join(problems)


@pytest.mark.parametrize(
    "path", [p for p in FILES if p.suffix == ".md"], ids=lambda p: str(p.relative_to(ROOT))
)
def test_every_relative_markdown_link_and_quoted_path_resolves(path: Path):
    text = read_text(path)
    assert text is not None
    problems = broken_links(path, text) + missing_paths(text)
    assert not problems, f"{path.relative_to(ROOT)}:\n  " + "\n  ".join(problems)
