import re
from pathlib import Path

import yaml

ROOT = Path(__file__).resolve().parents[1]
README_MAX_LINES = 250
"""The README is the newcomer's page; the detail lives in docs/."""
HISTORY_PHRASES = ("carried over", "previously", "before the change", "what it did before", "first rule")
"""Narration of how the project got here, which belongs in git log, not in the README or the docs."""


def _readme_commands():
    text = (ROOT / "README.md").read_text().splitlines()
    start = text.index("```bash")
    end = text.index("```", start + 1)
    return [line for line in text[start + 1 : end] if line.strip()]


def test_readme_starts_with_two_commands_and_ci_runs_the_second_verbatim():
    text = (ROOT / "README.md").read_text().splitlines()
    assert text[2] == "```bash", "the README starts with its two commands"
    cmds = _readme_commands()
    assert len(cmds) == 2
    assert "pip install -e ." in cmds[0] and "pytest" in cmds[1]
    assert "mkdocs build --strict" in cmds[1] and ".[test,docs]" in cmds[1]
    ci = (ROOT / ".ci" / "run").read_text().splitlines()
    assert cmds[1] in ci


def test_readme_is_short_and_its_links_and_figures_exist():
    text = (ROOT / "README.md").read_text()
    assert len(text.splitlines()) <= README_MAX_LINES
    targets = re.findall(r"\]\(([^)#\s]+)(?:#[^)]*)?\)", text)
    assert any(t.endswith((".png", ".gif")) for t in targets), "the README shows a figure"
    missing = [t for t in targets if not t.startswith("http") and not (ROOT / t).exists()]
    assert not missing, f"README links to missing files: {missing}"


def test_docs_site_lists_every_page_and_site_output_is_ignored():
    cfg = yaml.safe_load((ROOT / "mkdocs.yml").read_text())
    pages = [next(iter(entry.values())) for entry in cfg["nav"]]
    assert all((ROOT / "docs" / p).is_file() for p in pages)
    on_disk = {p.name for p in (ROOT / "docs").glob("*.md")}
    assert on_disk == set(pages), f"pages outside the nav or missing: {on_disk ^ set(pages)}"
    assert "/site/" in (ROOT / ".gitignore").read_text().splitlines()


def test_readme_and_docs_describe_what_is_not_its_history():
    files = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
    found = [
        (f.name, phrase) for f in files for phrase in HISTORY_PHRASES if phrase in f.read_text().lower()
    ]
    assert not found, f"history narration (it belongs in git log): {found}"
