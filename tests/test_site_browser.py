"""The built documentation site in a real browser: headless Chromium opens the
index, a tutorial and an API page, and finds their figures loaded and no raw
Markdown or traceback on them.

Needs the ``docs`` extra (mkdocs, selenium) and Debian's ``chromium`` and
``chromium-driver``; skipped where any is missing.  Run it before a release:

    pip install -e '.[docs]' && apt-get install chromium chromium-driver
    python -m pytest -q tests/test_site_browser.py
"""

from __future__ import annotations

import functools
import http.server
import shutil
import threading
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
DRIVER = shutil.which("chromedriver")

pytestmark = [pytest.mark.slow,
              pytest.mark.skipif(not (CHROMIUM and DRIVER), reason="needs chromium and chromedriver")]

#: Pages to open, and a phrase each must show.
PAGES = {"index.html": "hgp-ppl", "tutorial-keypoints-to-bvh/index.html": "BVH",
         "api/model/index.html": "HGPLVM"}


@pytest.fixture(scope="module")
def site(site_build):
    """The session's build of the site (conftest.site_build, which tests/test_docs_site.py checks), served."""
    code, _, stderr, out = site_build
    assert code == 0, stderr[-3000:]
    handler = functools.partial(http.server.SimpleHTTPRequestHandler, directory=str(out))
    server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), handler)
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    yield f"http://127.0.0.1:{server.server_address[1]}/", out  # the URL, the built folder
    server.shutdown()


@pytest.fixture(scope="module")
def browser():
    webdriver = pytest.importorskip("selenium.webdriver")
    options = webdriver.ChromeOptions()
    options.binary_location = CHROMIUM
    for flag in ("--headless=new", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                 "--disable-background-networking", "--disable-component-update", "--disable-sync",
                 "--window-size=1280,2000"):
        options.add_argument(flag)
    driver = webdriver.Chrome(service=webdriver.ChromeService(executable_path=DRIVER), options=options)
    yield driver
    driver.quit()


@pytest.mark.parametrize("page", sorted(PAGES))
def test_page_renders_with_its_figures(site, browser, page, tmp_path):
    base, _ = site
    browser.get(base + page)
    text = browser.find_element("tag name", "body").text
    assert PAGES[page] in text
    assert "Traceback (most recent call last)" not in text
    # Markdown left raw: a fence, a heading marker or a table rule shown as text.
    for raw in ("```", "\n# ", "|---|"):
        assert raw not in text, (page, raw)
    images = browser.execute_script(
        "return Array.from(document.images).map(i => [i.currentSrc.slice(0, 80), i.complete, i.naturalWidth]);")
    broken = [src for src, complete, width in images if not (complete and width > 0)]
    assert not broken, (page, broken)
    if page.startswith("tutorial"):
        figures = browser.execute_script(
            "return document.images.length + document.querySelectorAll('article svg:not(.md-icon svg)').length;")
        assert figures >= 1, page
    browser.save_screenshot(str(tmp_path / (page.replace("/", "_") + ".png")))
