"""The documentation site (mkdocs.yml, docs/): it stands alone, and it builds with no warning."""

from __future__ import annotations

import subprocess
from pathlib import Path

import pytest
from conftest import mkdocs_build

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"

#: What a page must not cite: files that are not part of the published site or repository.
OUTSIDE = ("SPEC.md", "../shared", "paper.txt")


def _site_sources() -> list[Path]:
    files = [ROOT / "mkdocs.yml", *sorted(DOCS.rglob("*.md")), *sorted(DOCS.rglob("*.yml"))]
    return [f for f in files if f.is_file()]


def test_docs_cite_nothing_outside_the_repository():
    assert (DOCS / "index.md").is_file()
    found = []
    for path in _site_sources():
        for lineno, line in enumerate(path.read_text(encoding="utf-8").splitlines(), start=1):
            found += [f"{path.relative_to(ROOT)}:{lineno}: {word}" for word in OUTSIDE if word in line]
    assert not found, "docs name files outside the repository:\n" + "\n".join(found)


def _build(config: Path, site: Path) -> subprocess.CompletedProcess:
    return mkdocs_build(config, site, timeout=600)


@pytest.mark.slow
def test_site_builds_strict_with_api_reference(request):
    pytest.importorskip("mkdocs")
    pytest.importorskip("mkdocstrings_handlers.python")
    pytest.importorskip("material")
    pytest.importorskip("markdown_exec")
    # The session's one build of the site (conftest.site_build; tests/test_site_browser.py opens it too).
    code, stdout, stderr, site = request.getfixturevalue("site_build")
    assert code == 0, f"mkdocs build --strict failed:\n{stdout}\n{stderr}"

    index = (site / "index.html").read_text(encoding="utf-8")
    assert "hierarchical Gaussian process latent variable" in index
    assert 'href="api/"' in index  # the landing page links into the API reference

    data = (site / "api" / "data" / "index.html").read_text(encoding="utf-8")
    assert 'id="hgp_ppl.data.load_trial"' in data and 'id="hgp_ppl.kinematics.markers"' in data
    assert 'id="hgp_ppl.data._' not in data  # public members only
    assert ":class:`" not in data and ":func:`" not in data  # reST roles became links
    samplers = (site / "api" / "samplers" / "index.html").read_text(encoding="utf-8")
    assert 'id="samplers.base"' in samplers and 'id="samplers.apf"' in samplers
    estimation = (site / "api" / "estimation" / "index.html").read_text(encoding="utf-8")
    # A cross-reference in a docstring (``:class:`~hgp_ppl.errors.DataError```) links to its API page.
    assert 'href="../data/#hgp_ppl.errors.DataError"' in estimation


def test_only_exec_blocks_run(tmp_path):
    """The site's Markdown setup runs ```python exec="on"``` blocks at build time and no other block."""
    pytest.importorskip("mkdocs")
    pytest.importorskip("markdown_exec")
    import yaml

    config = yaml.safe_load((ROOT / "mkdocs.yml").read_text(encoding="utf-8"))
    assert "markdown-exec" in config["plugins"]
    ran = tmp_path / "plain-block-ran"
    (tmp_path / "docs").mkdir()
    (tmp_path / "docs" / "index.md").write_text(
        "# Blocks\n\n"
        f'```python\nopen({str(ran)!r}, "w").close()\n```\n\n'
        '```python exec="on"\nprint("built" + "-at-" + "build-time")\n```\n',
        encoding="utf-8")
    small = {"site_name": "blocks", "docs_dir": "docs", "markdown_extensions": config["markdown_extensions"],
             "plugins": ["markdown-exec"]}
    (tmp_path / "mkdocs.yml").write_text(yaml.safe_dump(small), encoding="utf-8")
    done = _build(tmp_path / "mkdocs.yml", tmp_path / "site")
    assert done.returncode == 0, f"{done.stdout}\n{done.stderr}"
    assert "built-at-build-time" in (tmp_path / "site" / "index.html").read_text(encoding="utf-8")
    assert not ran.exists()



def _markdown_compat():
    import importlib.util

    spec = importlib.util.spec_from_file_location("markdown_compat", DOCS / "hooks" / "markdown_compat.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_docstring_rest_becomes_markdown():
    """docs/hooks/markdown_compat.py on docstrings: roles, reST list indents and literal blocks."""
    griffe = pytest.importorskip("griffe")
    ext = _markdown_compat()
    module = griffe.Module("demo")
    module.set_member("thing", griffe.Function("thing", parent=module))
    linked = ext._roles(module, "See :func:`thing` and :class:`~pkg.mod.Other`.")
    assert '<autoref identifier="demo.thing" optional><code>thing</code></autoref>' in linked
    assert '<autoref identifier="pkg.mod.Other" optional><code>Other</code></autoref>' in linked
    text = "Intro:\n\n- item::\n\n      x = 1\n\n  * nested\n    more\n- next"
    once = ext._literal_blocks(ext._list_indents(text))
    assert once.split("\n") == ["Intro:", "", "- item:", "", "    ```", "    x = 1", "    ```", "",
                                "    * nested", "        more", "- next"]


def test_pages_lists_render_as_on_github():
    """The MkDocs hook: Python-Markdown renders a page's GitHub-style lists as GitHub does."""
    markdown = pytest.importorskip("markdown")
    pytest.importorskip("pymdownx")
    page = ("Three things:\n- one\n  - one a\n  - one b\n\n  more about one\n- two:\n\n  ```python\n"
            "  x = 1\n  ```\n- three\n\n```\n- not a list\n```\n")
    html = markdown.markdown(_markdown_compat().on_page_markdown(page),
                             extensions=["pymdownx.superfences", "pymdownx.highlight"])
    flat = " ".join(html.split())
    assert "<p>Three things:</p> <ul> <li> <p>one</p> <ul> <li>one a</li> <li>one b</li> </ul>" in flat
    assert "<p>more about one</p> </li>" in flat  # the item's second paragraph stays in it
    assert flat.count("<li>") == 5
    assert '<p>two:</p> <div class="highlight">' in flat  # the item's code block stays in it
    assert "</code></pre></div> </li> <li> <p>three</p>" in flat
    assert "- not a list" in flat  # fenced code is not touched
