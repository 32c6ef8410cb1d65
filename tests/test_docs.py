"""docs/reference_behaviour.md against the code that cites it.

Every section sign in the project's code and notebooks is a citation of that document and must
name a section it has; no citation of the old out-of-tree spec file is left; and the document's
machine-readable numbers (table rows whose last cell names a `herdrl.` attribute, and the
parameter-count table) agree with what the code holds.
"""
from __future__ import annotations

import importlib
import inspect
import numbers
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOC = ROOT / "docs" / "reference_behaviour.md"
CITING_DIRS = ("herdrl", "tests", "benchmarks", "scripts", "notebooks", "docs")
CITING_SUFFIXES = (".py", ".ipynb", ".md")
HEADING = re.compile(r"^#{2,3} (\d+(?:\.\d+)?) \S", re.MULTILINE)
SECTION_SIGN = re.compile(r"§(\d+(?:\.\d+)*)")
OLD_CITATION = re.compile(r"\bspec\s+(?:§|appendix)", re.IGNORECASE)
HOLDER_ROW = re.compile(r"^\|(?P<cells>.*)\|\s*`(?P<path>herdrl\.[\w.]+)`\s*\|\s*$", re.MULTILINE)
NUMBER = re.compile(r"-?\d[\d,]*(?:\.\d+)?")
# Numbers the tests below insist the document keeps (a row deleted from the doc fails too).
REQUIRED_HOLDERS = (
    "herdrl.sim.config.EnvConfig.dt",
    "herdrl.sim.config.EnvConfig.time_limit",
    "herdrl.sim.config.EnvConfig.max_steps",
    "herdrl.sim.config.EnvConfig.orca_neighbor_dist",
    "herdrl.sim.config.EnvConfig.orca_time_horizon",
    "herdrl.sim.config.EnvConfig.reward.collision",
    "herdrl.sim.config.EnvConfig.reward.success",
    "herdrl.sim.config.EnvConfig.reward.discomfort_dist",
    "herdrl.sim.config.TEST_SEED_BASE",
    "herdrl.sim.actions.authors_action_set",
)


def doc_text() -> str:
    return DOC.read_text(encoding="utf-8")


def doc_sections(text: str) -> set[str]:
    """Numbers of the '## N Title' and '### N.M Title' headings."""
    return set(HEADING.findall(text))


def citing_files() -> list[Path]:
    here = Path(__file__).resolve()
    files = []
    for folder in CITING_DIRS:
        for path in sorted((ROOT / folder).rglob("*")):
            if (path.suffix in CITING_SUFFIXES and path.is_file() and path.resolve() != here
                    and ".ipynb_checkpoints" not in path.parts):
                files.append(path)
    return files


def citations() -> list[tuple[str, int, str]]:
    """(file, line, section) for every section sign in the citing files."""
    found = []
    for path in citing_files():
        for number, line in enumerate(path.read_text(encoding="utf-8").splitlines(), 1):
            for section in SECTION_SIGN.findall(line):
                found.append((str(path.relative_to(ROOT)), number, section))
    return found


def resolve(dotted: str):
    """The value a `herdrl.` path names: import the longest module prefix, then follow the
    attributes; a class is instantiated with its defaults before its attribute is read, and a
    function that ends the path is called without arguments."""
    parts = dotted.split(".")
    for cut in range(len(parts), 0, -1):
        try:
            obj = importlib.import_module(".".join(parts[:cut]))
        except ModuleNotFoundError:
            continue
        break
    else:
        raise AssertionError(f"no module in {dotted}")
    for name in parts[cut:]:
        if inspect.isclass(obj):
            obj = obj()
        obj = getattr(obj, name)
    if inspect.isfunction(obj):
        obj = obj()
    return obj


def as_number(value) -> float:
    """A code value as the number the doc states: numbers as they are, collections by size."""
    if isinstance(value, numbers.Real):
        return float(value)
    return float(len(value))


def holder_rows(text: str) -> list[tuple[str, float]]:
    """(herdrl path, first number of the row's value cell) for every machine-readable row."""
    rows = []
    for match in HOLDER_ROW.finditer(text):
        cells = [c.strip() for c in match["cells"].split("|")]
        value = NUMBER.search(cells[-1])
        assert value is not None, f"row for {match['path']} states no number: {cells[-1]!r}"
        rows.append((match["path"], float(value.group().replace(",", ""))))
    return rows


def parameter_rows(text: str) -> list[tuple[str, str, int]]:
    """(method, variant, parameters) of the parameter-count table."""
    row = re.compile(r"^\| ([a-z0-9-]+) \| (single|multi) \| ([\d,]+) \|\s*$", re.MULTILINE)
    return [(m, v, int(n.replace(",", ""))) for m, v, n in row.findall(text)]


def test_sections_are_numbered_in_order():
    text = doc_text()
    top = [int(n) for n in re.findall(r"^## (\d+) \S", text, re.MULTILINE)]
    assert top == list(range(1, len(top) + 1)), top
    for sub in re.findall(r"^### (\d+)\.(\d+) \S", text, re.MULTILINE):
        assert int(sub[0]) in top, f"subsection {'.'.join(sub)} has no section {sub[0]}"


def test_every_citation_names_an_existing_section():
    sections = doc_sections(doc_text())
    cited = citations()
    assert len(cited) >= 40, "the code's citations of the reference were not found"
    missing = [f"{f}:{n} §{s}" for f, n, s in cited if s not in sections]
    assert not missing, "citations of sections docs/reference_behaviour.md lacks:\n" + \
        "\n".join(missing)


def test_the_doc_cites_only_its_own_sections():
    text = doc_text()
    missing = sorted(set(SECTION_SIGN.findall(text)) - doc_sections(text))
    assert not missing, f"docs/reference_behaviour.md refers to sections it lacks: {missing}"


def test_the_package_says_what_a_citation_means():
    import herdrl

    assert "reference §N" in herdrl.__doc__
    assert "docs/reference_behaviour.md" in herdrl.__doc__


def test_no_citation_of_the_out_of_tree_spec_is_left():
    left = []
    for path in citing_files():
        for number, line in enumerate(path.read_text(encoding="utf-8").splitlines(), 1):
            if OLD_CITATION.search(line):
                left.append(f"{path.relative_to(ROOT)}:{number}: {line.strip()}")
    assert not left, "cite docs/reference_behaviour.md ('reference §N') instead:\n" + \
        "\n".join(left)


def test_the_checks_find_what_they_look_for(tmp_path):
    """The patterns above match the forms they are meant to catch (and not others)."""
    assert OLD_CITATION.search("the reward (spec §1.4)") and OLD_CITATION.search(
        "state dicts (Spec Appendix A)")
    assert not OLD_CITATION.search("the kernel spec of the run")
    assert SECTION_SIGN.findall("(reference §9.1-§9.3), see §2.") == ["9.1", "9.3", "2"]
    assert doc_sections("## 1 One\n### 1.2 Sub\n#### 1.2.3 no\n## x\n") == {"1", "1.2"}
    assert holder_rows("| time | 0.25 s | `herdrl.a.B.c` |\n| n | 100,000 | `herdrl.d` |\n") == [
        ("herdrl.a.B.c", 0.25), ("herdrl.d", 100000.0)]


def test_required_numbers_are_in_the_doc():
    paths = {p for p, _ in holder_rows(doc_text())}
    missing = [p for p in REQUIRED_HOLDERS if p not in paths]
    assert not missing, f"docs/reference_behaviour.md no longer states {missing}"


@pytest.mark.parametrize("path,stated", holder_rows(DOC.read_text(encoding="utf-8")),
                         ids=lambda x: x if isinstance(x, str) else None)
def test_doc_numbers_match_the_code(path, stated):
    actual = as_number(resolve(path))
    assert actual == pytest.approx(stated, rel=1e-4, abs=1e-4), \
        f"docs/reference_behaviour.md says {stated} for {path}, the code holds {actual}"


def test_parameter_counts_match_the_models():
    pytest.importorskip("torch")
    from herdrl.models import METHODS, MULTI_ONLY, build_model, num_parameters

    rows = parameter_rows(doc_text())
    expected = {(m, v) for m in METHODS for v in ("single", "multi")
                if not (v == "single" and m in MULTI_ONLY)}
    assert {(m, v) for m, v, _ in rows} == expected
    for method, variant, stated in rows:
        model = build_model(method, variant, 5, 2 if variant == "multi" else 0)
        assert num_parameters(model) == stated, (method, variant)
