"""Every design citation in the code and the README resolves to a file and a section in the repository.

The code and the README cite the design in docs/ in these forms, and nothing else counts as a citation:

- a file: ``ARCHITECTURE.md``, ``ERRATA.md``, ``docs/ERRATA.md`` or any other ``NAME.md`` in capitals
  (FACTS.md too): it must exist in docs/ or at the top of the repository;
- a section of ARCHITECTURE.md: ``ARCHITECTURE.md, Logs`` or ``ARCHITECTURE.md (lockstep)``: a ``##``
  heading of docs/ARCHITECTURE.md with that name (case and a trailing parenthesis ignored);
- a tag of docs/ERRATA.md, alone (``E14``, ``M3``, ``R2``) or as a range (``E1-E26``, ``E1–E26``,
  ``E1 … E26``): every tag named, each end and everything between, heads a section ``## E14 — ...``;
- a section of the README: ``README, 'The paper, as implemented'``: a heading of README.md or the
  bold label that opens one of its bullets;
- nothing points outside the repository (``../shared/...``, "the design notes").

A tag is an upper-case E, M or R and one or two digits standing alone: ``1e5``, ``2E5``, ``0xE5``,
``E5_GAIN`` and ``ME5`` are not tags. Inside docs/, every backticked path names a file or folder that
exists, and each ERRATA section says on a ``Code:`` line where the code follows it.
"""

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"
CODE_FOLDERS = ("autopilot", "simulator", "helisitl", "gcs", "bench", "examples")

TAG = re.compile(r"(?<![\w.])([EMR])(\d{1,2})(?!\w)")
TAG_RANGE = re.compile(r"(?<![\w.])`?([EMR])(\d{1,2})`?\s*(?:-|–|—|…|\.\.\.?|to)\s*`?([EMR])(\d{1,2})(?!\w)")
DOC_FILE = re.compile(r"(?<![\w./-])((?:[\w.-]+/)*[A-Z][A-Z_]+\.md)\b")
ARCH_SECTION = re.compile(
    r"ARCHITECTURE\.md(?:, ([A-Z][A-Za-z -]*[A-Za-z])(?=[).;:,]|\s*$)| \(([A-Za-z][A-Za-z -]*)\))", re.M
)
README_SECTION = re.compile(r"README[,:]? ['\"]([^'\"\n]+)['\"]")
OUTSIDE = re.compile(r"\.\./shared|shared/design|\.\./paper|design notes")
ERRATA_HEADING = re.compile(r"^## ([EMR]\d{1,2}) — \S", re.M)
# a file (``autopilot/spa.py``) or a folder of two levels or more (``helisitl/core/``); ``mav/`` is not a path
BACKTICKED_PATH = re.compile(r"`((?:[\w.-]+/)+[\w.-]+\.(?:py|toml|md|xml|json|txt)|[\w.-]+/(?:[\w.-]+/)+)`")


def cited_files(root: Path = ROOT) -> list[Path]:
    """The files whose citations must resolve: the code, the scenarios, the README and the docs."""
    files = [root / "README.md", *sorted((root / "docs").glob("*.md"))]
    for folder in CODE_FOLDERS:
        files += sorted(p for p in (root / folder).rglob("*") if p.suffix in (".py", ".toml"))
    return [p for p in files if p.is_file() and not {"__pycache__", "generated"} & set(p.parts)]


def headings(text: str) -> list[str]:
    """The text of every markdown heading."""
    return [m.group(1).strip() for m in re.finditer(r"^#{1,6} (.+)$", text, re.M)]


def bold_labels(text: str) -> list[str]:
    """The bold label opening each bullet (``- **Gains (per axis).** ...`` gives ``Gains (per axis).``)."""
    return [m.group(1).strip() for m in re.finditer(r"^\s*- \*\*(.+?)\*\*", text, re.M)]


def section_key(name: str) -> str:
    """'Lockstep (contract)' and 'lockstep' both give 'lockstep'."""
    return re.sub(r"\s*\(.*\)\s*$", "", name).strip().lower()


def errata_tags(docs: Path = DOCS) -> list[str]:
    path = docs / "ERRATA.md"
    return ERRATA_HEADING.findall(path.read_text()) if path.exists() else []


def architecture_sections(docs: Path = DOCS) -> set[str]:
    path = docs / "ARCHITECTURE.md"
    if not path.exists():
        return set()
    return {section_key(m) for m in re.findall(r"^## (.+)$", path.read_text(), re.M)}


def expand(letter: str, first: int, last: int) -> list[str]:
    return [f"{letter}{n}" for n in range(first, last + 1)]


def line_problems(line: str, tags: set[str], sections: set[str], readme_labels: list[str], root: Path) -> list[str]:
    """Why the citations on one line do not resolve (empty when they all do)."""
    problems = []
    for m in OUTSIDE.finditer(line):
        problems.append(f"points outside the repository ({m.group(0)!r})")
    for m in DOC_FILE.finditer(line):
        cited = m.group(1)
        name = Path(cited).name
        if OUTSIDE.search(cited):
            continue
        if not ((root / cited).is_file() or (root / "docs" / name).is_file() or (root / name).is_file()):
            problems.append(f"cites {cited}, which is neither in docs/ nor at the top of the repository")
    for m in ARCH_SECTION.finditer(line):
        name = m.group(1) or m.group(2)
        if section_key(name) not in sections:
            problems.append(f"cites ARCHITECTURE.md section {name!r}, not a heading of docs/ARCHITECTURE.md")
    for m in TAG_RANGE.finditer(line):
        first, last = (m.group(1), int(m.group(2))), (m.group(3), int(m.group(4)))
        cited = m.group(0).replace("`", "")
        if first[0] != last[0] or first[1] >= last[1]:
            problems.append(f"range {cited!r} is not a range of one kind of tag")
            continue
        missing = [t for t in expand(first[0], first[1], last[1]) if t not in tags]
        if missing:
            problems.append(f"range {cited!r} includes {', '.join(missing)}, which head no section")
    for m in TAG.finditer(line):
        if m.group(0) not in tags:
            problems.append(f"cites {m.group(0)}, which heads no section of docs/ERRATA.md")
    for m in README_SECTION.finditer(line):
        name = m.group(1).strip().lower()
        if not any(label == name or label.startswith(name) for label in readme_labels):
            problems.append(f"cites README section {m.group(1)!r}, neither a heading nor a bullet's label there")
    return problems


def problems(root: Path = ROOT, files: list[Path] | None = None) -> list[str]:
    """Every citation in ``files`` (default: :func:`cited_files`) that does not resolve, as file:line: why."""
    docs = root / "docs"
    tags, sections = set(errata_tags(docs)), architecture_sections(docs)
    readme = (root / "README.md").read_text() if (root / "README.md").exists() else ""
    labels = [section_key(h) for h in headings(readme)] + [label.lower() for label in bold_labels(readme)]
    found = []
    for path in files if files is not None else cited_files(root):
        for number, line in enumerate(path.read_text().splitlines(), 1):
            for why in dict.fromkeys(line_problems(line, tags, sections, labels, root)):
                found.append(f"{path.relative_to(root)}:{number}: {why}")
    return found


def test_every_citation_in_the_code_and_the_readme_resolves():
    found = problems()
    assert not found, "citations that do not resolve:\n" + "\n".join(found)


def test_each_errata_tag_heads_one_section():
    tags = errata_tags()
    assert tags, "docs/ERRATA.md has no '## E1 — ...' sections"
    assert len(tags) == len(set(tags)), f"a tag heads two sections: {sorted(t for t in tags if tags.count(t) > 1)}"


def test_each_errata_section_says_where_the_code_follows_it():
    text = (DOCS / "ERRATA.md").read_text()
    bodies = re.split(r"^## ", text, flags=re.M)[1:]
    for body in bodies:
        tag = body.split(" ", 1)[0]
        if not TAG.fullmatch(tag):
            continue
        code = [line for line in body.splitlines() if line.startswith("Code:")]
        assert code, f"{tag}: no 'Code:' line"
        assert BACKTICKED_PATH.search(code[0]), f"{tag}: the 'Code:' line names no module path"


@pytest.mark.parametrize("name", ["ARCHITECTURE.md", "ERRATA.md"])
def test_every_path_the_docs_name_exists(name):
    text = (DOCS / name).read_text()
    missing = sorted({p for p in BACKTICKED_PATH.findall(text) if not (ROOT / p).exists()})
    assert not missing, f"docs/{name} names paths that do not exist: {missing}"


def test_the_sections_the_code_names_are_there():
    assert {"logs", "lockstep"} <= architecture_sections()


# --- the checker itself, on invented text ---------------------------------------------------------

SELF_DOCS = {
    "ERRATA.md": "# Errata\n\n## E1 — one\n\nCode: `a.py`\n\n## E2 — two\n\n## E3 — three\n\n## M1 — frames\n",
    "ARCHITECTURE.md": "# Arch\n\n## Logs (contract)\n\n## Lockstep\n",
}
SELF_README = "# x\n\n## The paper, as implemented\n\n- **Gains (per axis).** text\n"


@pytest.fixture()
def invented(tmp_path):
    (tmp_path / "docs").mkdir()
    for name, text in SELF_DOCS.items():
        (tmp_path / "docs" / name).write_text(text)
    (tmp_path / "README.md").write_text(SELF_README)

    def check(text: str) -> list[str]:
        source = tmp_path / "source.py"
        source.write_text(text)
        return problems(tmp_path, [source])

    return check


@pytest.mark.parametrize("text", [
    "corrected by E1, E2 (E3 amended); frames per M1",
    "the ERRATA readings (ERRATA E1–E3, E1-E3, E1 … E3, `E1` … `E3`) of ERRATA.md and docs/ERRATA.md",
    "log_time is simulated (ARCHITECTURE.md, Logs): see ARCHITECTURE.md (lockstep) and ARCHITECTURE.md.",
    "Metrics of ARCHITECTURE.md (`heli-log metrics`), the contract, ARCHITECTURE.md)",
    "x = 1e5 + 2E5 + 0xE5 + 1.E5; E5_GAIN = ME5 = R2D2 = 3  # not tags",
    "departures (README, \"The paper, as implemented\"); gains (README, 'Gains')",
])  # fmt: skip
def test_the_checker_accepts_citations_that_resolve(invented, text):
    assert invented(text) == []


@pytest.mark.parametrize("text,why", [
    ("follows E99 for the gains", "cites E99, which heads no section"),
    ("as M4 says", "cites M4, which heads no section"),
    ("ERRATA E1–E5 of the notes", "range 'E1–E5' includes E4, E5, which head no section"),
    ("M1 … M8", "range 'M1 … M8' includes M2, M3, M4, M5, M6, M7, M8"),
    ("by tag (`E1` … `E5`)", "range 'E1 … E5' includes E4, E5"),
    ("see ARCHITECTURE.md, Nowhere", "cites ARCHITECTURE.md section 'Nowhere'"),
    ("see ARCHITECTURE.md (the bus)", "cites ARCHITECTURE.md section 'the bus'"),
    ("measured in FACTS.md", "cites FACTS.md, which is neither in docs/"),
    ("read as ../shared/design/ERRATA.md says", "points outside the repository ('../shared')"),
    ("ERRATA E1–E3 of the design notes", "points outside the repository ('design notes')"),
    ("(README, 'Missing section')", "cites README section 'Missing section'"),
])  # fmt: skip
def test_the_checker_catches_a_citation_that_does_not_resolve(invented, text, why):
    found = invented(text)
    assert any(why in p for p in found), found
    assert all(p.startswith("source.py:1: ") for p in found)


def test_the_checker_counts_lines_and_ignores_non_tags(invented):
    found = invented("ok = 1e5\n# E2 is fine\nE7 = 0x1E7  # E7 is a tag here, 0x1E7 is not\n")
    assert found == ["source.py:3: cites E7, which heads no section of docs/ERRATA.md"]
