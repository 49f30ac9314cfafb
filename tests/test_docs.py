"""The documentation cannot drift: the CLI reference pages equal what the typer apps generate now, the
README's and the docs' links resolve, the published result sections equal their committed runs, and the site
builds strictly where mkdocs is installed."""
import re
import shutil
import subprocess
import sys

import pytest

from conftest import ROOT

APPS = [("scenegen.cli", "scenegen"), ("benchmark.cli", "darnn-bench")]


@pytest.mark.parametrize("module,name", APPS)
def test_the_cli_reference_is_generated_from_the_code(tmp_path, module, name):
    out = tmp_path / f"{name}.md"
    typer = shutil.which("typer", path=str(ROOT / ".venv" / "bin")) or shutil.which("typer")
    assert typer, "the typer command (installed with typer) is missing"
    proc = subprocess.run([typer, module, "utils", "docs", "--name", name, "--output", str(out)], cwd=ROOT,
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    committed = ROOT / "docs" / "cli" / f"{name}.md"
    assert committed.read_text() == out.read_text(), f"{committed} is stale: run make docs-cli"


def test_links_between_the_readme_and_the_docs_resolve():
    pages = [ROOT / "README.md", *sorted((ROOT / "docs").rglob("*.md"))]
    broken = []
    for page in pages:
        for target in re.findall(r"\]\(([^)#\s]+\.md)(?:#[^)]*)?\)", page.read_text()):
            if not target.startswith("http") and not (page.parent / target).is_file():
                broken.append(f"{page.relative_to(ROOT)} -> {target}")
    assert not broken, broken


def test_the_site_builds_strictly(tmp_path):
    pytest.importorskip("mkdocs", reason="mkdocs (the docs extra, make docs) is not installed")
    proc = subprocess.run([sys.executable, "-m", "mkdocs", "build", "--strict", "--site-dir", str(tmp_path / "site")],
                          cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert (tmp_path / "site" / "cli" / "darnn-bench" / "index.html").is_file()


def test_every_published_section_is_what_its_committed_run_gives_today():
    """README's and docs/'s marked result sections (<!-- results: FOLDER NAME -->) equal what FOLDER's committed
    results.json gives: regenerate them with `darnn-bench tables FOLDER --docs` when the run or the code that
    formats it changes."""
    from benchmark.published import doc_files, find_sections, stale_sections

    stale = stale_sections()
    assert not stale, [f"{s.file.name}: {s.folder} {s.name}" for s in stale]
    for s in find_sections(doc_files()):  # each named run is committed, not only on this machine
        assert not subprocess.run(["git", "ls-files", "--error-unmatch", f"{s.folder}/results.json"], cwd=ROOT,
                                  capture_output=True).returncode, s.folder
