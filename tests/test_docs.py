"""The docs stay for users and point at what exists: README length, links, paths, evidence files."""

from __future__ import annotations

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DOCS = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md")), ROOT / "benchmarks" / "README.md"]
NAMED_PATH = r"`((?:capture2mesh|stages|pipelines|benchmarks|tests|docs)/[\w/.-]+\.(?:py|c|md))"


def test_the_readme_is_short():
    words = len((ROOT / "README.md").read_text().split())
    assert words <= 1500, f"README.md has {words} words"


def test_every_relative_link_and_named_path_exists():
    missing = []
    for doc in DOCS:
        text = doc.read_text()
        for target in re.findall(r"\]\(([^)#:]+)(?:#[^)]*)?\)", text):
            if not (doc.parent / target).exists():
                missing.append(f"{doc.name}: link {target}")
        for path in re.findall(NAMED_PATH, text):
            if not (ROOT / path).exists():
                missing.append(f"{doc.name}: {path}")
    assert not missing, missing


def test_each_decision_names_evidence_that_exists():
    results = ROOT / "benchmarks" / "results"
    named = re.findall(r"`(20\d\d-\d\d-\d\d-[\w.*-]+\.md)`", (ROOT / "docs" / "decisions.md").read_text())
    assert len(named) > 20
    assert not [name for name in named if not list(results.glob(name))]
