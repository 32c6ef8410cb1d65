"""The README and docs/ stay true to the repository: links resolve, the make targets and the test
command they name exist, and the README's results table copies paper_figures/table1.md."""
from __future__ import annotations

import re
import shlex
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
README = ROOT / "README.md"
PAGES = [README, *sorted((ROOT / "docs").glob("*.md"))]

FENCE = re.compile(r"^(```|~~~).*?^\1[ \t]*$", re.S | re.M)
LINK = re.compile(r"!?\[(?:[^\]\[]|\[[^\]]*\])*\]\(\s*<?([^)\s>]+)>?(?:\s+\"[^\"]*\")?\s*\)")
INLINE_CODE = re.compile(r"`[^`\n]+`")


def _prose(text: str) -> str:
    """The text without fenced code blocks and inline code (links there are not links)."""
    return INLINE_CODE.sub("", FENCE.sub("", text))


def _code(text: str) -> list[str]:
    """Fenced code blocks and inline code spans, in order."""
    return [m.group(0) for m in FENCE.finditer(text)] + INLINE_CODE.findall(FENCE.sub("", text))


def _slug(heading: str) -> str:
    """GitHub's anchor for a heading: lower case, punctuation dropped, spaces to hyphens."""
    text = re.sub(r"[`*_]{1,2}(?=\S)|(?<=\S)[`*_]{1,2}", "", heading.strip())
    text = re.sub(r"\[([^\]]*)\]\([^)]*\)", r"\1", text)  # a link's text only
    text = re.sub(r"[^\w\- ]", "", text.lower())
    return text.replace(" ", "-")


def _anchors(path: Path) -> set[str]:
    seen: dict[str, int] = {}
    out = set()
    for line in FENCE.sub("", path.read_text(encoding="utf-8")).splitlines():
        m = re.match(r"^#{1,6}\s+(.*?)\s*#*\s*$", line)
        if not m:
            continue
        slug = _slug(m.group(1))
        n = seen.get(slug, 0)
        seen[slug] = n + 1
        out.add(slug if n == 0 else f"{slug}-{n}")
    return out


def _links(path: Path) -> list[str]:
    return LINK.findall(_prose(path.read_text(encoding="utf-8")))


def test_pages_exist_and_link_each_other():
    names = {p.name for p in PAGES}
    assert {"README.md", "setup.md", "reproducing.md", "training.md", "cli.md", "speed.md",
            "methods.md", "simulator.md", "layout.md"} <= names
    readme_targets = {t.split("#")[0] for t in _links(README)}
    for page in PAGES[1:]:
        assert f"docs/{page.name}" in readme_targets, f"README does not link docs/{page.name}"


def test_slug_matches_github():
    assert _slug("Which humans-after-goal setting made the paper's numbers") == \
        "which-humans-after-goal-setting-made-the-papers-numbers"
    assert _slug("Training campaigns (`make campaign`)") == "training-campaigns-make-campaign"
    assert _slug("Profiles: `authors` vs `paper`") == "profiles-authors-vs-paper"


@pytest.mark.parametrize("page", PAGES, ids=lambda p: str(p.relative_to(ROOT)))
def test_relative_links_resolve(page):
    broken = []
    for target in _links(page):
        if re.match(r"^[a-z][a-z0-9+.-]*:", target):  # http:, https:, mailto:
            continue
        file_part, _, anchor = target.partition("#")
        dest = (page.parent / file_part).resolve() if file_part else page
        if not dest.exists():
            broken.append(f"{target}: no such file")
            continue
        if anchor and dest.suffix == ".md" and anchor not in _anchors(dest):
            broken.append(f"{target}: no heading with anchor #{anchor} in {dest.name}")
    assert not broken, f"{page.name}: " + "; ".join(broken)


def _make_targets() -> set[str]:
    targets = set()
    for line in (ROOT / "Makefile").read_text(encoding="utf-8").splitlines():
        m = re.match(r"^([A-Za-z0-9_.-]+(?:\s+[A-Za-z0-9_.-]+)*)\s*:(?![=:])", line)
        if m and not line.startswith(("\t", "#")):
            targets.update(m.group(1).split())
    return targets


def _make_calls(text: str) -> list[str]:
    """The target of every `make ...` call in a piece of code (variable assignments skipped)."""
    calls = []
    for m in re.finditer(r"(?<![\w./-])make((?:[ \t]+[^\s#`|;&,()]+)+)", text):
        words = [w for w in m.group(1).split() if "=" not in w and not w.startswith("-")]
        if words:
            calls.append(words[0].strip("[]"))
    return calls


def test_readme_make_targets_exist():
    targets = _make_targets()
    assert {"setup", "tables", "test"} <= targets  # the parser finds real targets
    named = [t for chunk in _code(README.read_text(encoding="utf-8")) for t in _make_calls(chunk)]
    assert {"setup", "tables", "test"} <= set(named)
    missing = sorted(set(named) - targets)
    assert not missing, f"README names make targets the Makefile lacks: {missing}"


@pytest.mark.parametrize("page", PAGES[1:], ids=lambda p: p.name)
def test_docs_make_targets_exist(page):
    named = [t for chunk in _code(page.read_text(encoding="utf-8")) for t in _make_calls(chunk)]
    missing = sorted(set(named) - _make_targets())
    assert not missing, f"{page.name} names make targets the Makefile lacks: {missing}"


def _commands(block: str) -> list[str]:
    lines = block.strip("`~").split("\n")[1:]  # drop the fence line with its language
    cmds = []
    for line in lines:
        line = line.split("#", 1)[0].strip().rstrip("`~").strip()
        if line:
            cmds.append(" ".join(shlex.split(line)))
    return cmds


def test_readme_test_command_is_what_ci_runs():
    ci = (ROOT / ".ci" / "run").read_text(encoding="utf-8")
    ci_cmds = [" ".join(shlex.split(line.split("#", 1)[0])) for line in ci.splitlines()
               if line.strip().startswith("make ")]
    assert ci_cmds, ".ci/run runs no make command"
    ci_test = [c for c in ci_cmds if _make_calls(c) == ["test"]]
    assert len(ci_test) == 1, f".ci/run should run make test once: {ci_cmds}"

    text = README.read_text(encoding="utf-8")
    quick = text[text.index("## Quick start"):]
    quick = quick[:quick.find("\n## ", 1)]
    readme_cmds = [c for block in FENCE.finditer(quick) for c in _commands(block.group(0))]
    readme_test = [c for c in readme_cmds if "test" in _make_calls(c)]
    assert readme_test == ci_test, (readme_test, ci_test)
    # everything CI runs is a command the README's quick start shows, in the same order
    assert [c for c in readme_cmds if c in ci_cmds] == ci_cmds


def _table_rows(text: str) -> list[list[str]]:
    rows = []
    for line in text.splitlines():
        if line.startswith("|") and not re.match(r"^\|[-:| ]+\|$", line):
            rows.append([c.strip().replace("**", "") for c in line.strip().strip("|").split("|")])
    return rows


def _table1_cells() -> dict[tuple[str, str, str], list[str]]:
    """(scenario, method, source) -> SR, CR, time, danger, min dist of paper_figures/table1.md."""
    text = (ROOT / "paper_figures" / "table1.md").read_text(encoding="utf-8")
    out: dict[tuple[str, str, str], list[str]] = {}
    sections = re.split(r"^#### ", text, flags=re.M)[1:]
    for section in sections:
        scenario = re.search(r"\((\w+)\)", section.splitlines()[0]).group(1)
        method = ""
        header, *rows = _table_rows(section)
        assert header[:3] == ["Method", "Source", "Cases"], header
        for row in rows:
            method = row[0] or method
            out[(scenario, method, re.sub(r"\s*\[\d+\]", "", row[1]))] = row[3:8]
    return out


def test_readme_results_copy_table1():
    cells = _table1_cells()
    assert ("5H2O", "HeR-DRL", "paper") in cells  # the parser reads the real table
    text = README.read_text(encoding="utf-8")
    section = text[text.index("## Results"):]
    section = section[:section.find("\n## ", 1)]
    header, *rows = _table_rows(section)
    assert header[:3] == ["Scenario", "Method", "Source"], header
    assert len(rows) >= 3
    sources = set()
    for scenario, method, source, *values in rows:
        key = (scenario, method, source)
        assert key in cells, f"README row {key} is not in paper_figures/table1.md"
        assert values == cells[key], f"README row {key}: {values} != table1.md {cells[key]}"
        sources.add(source.split(",")[0].split(" seed")[0])
    assert {"paper", "authors' release", "ours"} <= sources
