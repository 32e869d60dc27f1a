"""The documents the code cites are in the repository, and say what the code says they do.

Every ``ERRATA <id>`` cited in a module is a heading of docs/errata.md; every ``docs/<name>.md``
cited anywhere exists; every section number cited as ``docs/ground-stations.md §N.N`` is a
heading there. So a clone is complete and a comment never points at nothing.
"""

from __future__ import annotations

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("quadcore", "sitl", "autopilot", "quadsim", "tests", "bench")
SOURCES = [p for pkg in PACKAGES for p in (ROOT / pkg).rglob("*.py")]
TEXTS = SOURCES + [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]


def _headings(doc: Path) -> set[str]:
    return {m.group(1) for m in re.finditer(r"^#+\s+(\S+)", doc.read_text(), re.M)}


def test_every_cited_erratum_has_its_entry():
    headings = _headings(ROOT / "docs" / "errata.md")
    cited = {(m.group(1), p.name) for p in SOURCES for m in re.finditer(r"ERRATA ([A-Z][0-9]+)", p.read_text())}
    assert len({c for c, _ in cited}) >= 10  # the check sees the citations
    missing = sorted(f"{c} ({where})" for c, where in cited if c not in headings)
    assert not missing, missing


def test_every_cited_document_exists():
    cited = {(m.group(1), p.name) for p in TEXTS for m in re.finditer(r"docs/([a-z-]+\.md)", p.read_text())}
    assert cited
    missing = sorted(f"docs/{d} ({where})" for d, where in cited if not (ROOT / "docs" / d).is_file())
    assert not missing, missing
    assert (ROOT / "LICENSE").read_text().startswith("MIT License")


def test_every_cited_ground_station_section_exists():
    doc = ROOT / "docs" / "ground-stations.md"
    numbers = {h.rstrip(".") for h in _headings(doc)}
    points = {f"0.{m.group(1)}" for m in re.finditer(r"^(\d+)\. ", doc.read_text().split("## 1.")[0], re.M)}
    cited = set()
    for p in TEXTS:
        # "docs/ground-stations.md §2.5, §5.2" or "docs/ground-stations.md 1.3, 3.1, 4.5"
        for m in re.finditer(r"docs/ground-stations\.md((?:,?\s*§?\d+(?:\.\d+)?\b)+)", p.read_text()):
            cited |= {(n, p.name) for n in re.findall(r"\d+(?:\.\d+)?", m.group(1))}
    assert len(cited) >= 5  # the check sees the citations
    missing = sorted(f"§{n} ({where})" for n, where in cited if n not in numbers | points)
    assert not missing, missing
