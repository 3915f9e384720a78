"""What the code and docs cite is in the repo: docs/authors_settings.md and its sections, no file outside."""

from __future__ import annotations

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SETTINGS = ROOT / "docs" / "authors_settings.md"
OUTSIDE = ("REFERENCE" + ".md", "../" + "shared/")  # notes of the development machines, not part of the project


def cited_files() -> list[Path]:
    """Every source, doc, example and test file of the repo."""
    tops = [ROOT / p for p in ("rllib_moore", "tests", "benchmarks", "docs", "tuned_examples", "docker")]
    return sorted([ROOT / "README.md"] + [f for top in tops for f in top.rglob("*")
                                          if f.is_file() and f.suffix in {".py", ".md", ".yaml", ".yml", ".txt", ""}])


def test_nothing_cites_a_file_outside_the_repo():
    found = [f"{f.relative_to(ROOT)}:{n}" for f in cited_files()
             for n, line in enumerate(f.read_text(errors="replace").splitlines(), 1) if any(o in line for o in OUTSIDE)]
    assert not found, f"cite docs/authors_settings.md (and its section) instead: {found}"


def test_every_cited_section_of_the_authors_settings_exists():
    sections = [line[3:].strip() for line in SETTINGS.read_text().splitlines() if line.startswith("## ")]
    citations = [(f.relative_to(ROOT), m.group(1)) for f in cited_files() if f != SETTINGS
                 for m in re.finditer(r"authors_settings\.md, ([^)\n]+)", f.read_text(errors="replace"))]
    assert len(citations) >= 5  # the code does cite it
    unknown = [(str(f), rest) for f, rest in citations if not any(rest.startswith(s) for s in sections)]
    assert not unknown, f"no such section in docs/authors_settings.md (sections: {sections}): {unknown}"
