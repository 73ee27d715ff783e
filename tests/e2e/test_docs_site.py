"""The documentation site: built strictly, served locally and opened in a real headless browser.

Needs the ``docs`` extra (mkdocs-material, mkdocstrings, playwright) and Debian's chromium; ``bash
scripts/setup_docs.sh`` installs them (``apt-get install chromium``).  ``$HIERFLAT_DOCS_SITE`` names a site
already built by ``mkdocs build --strict`` (``.ci/run`` builds it once), else the test builds one.
"""

from __future__ import annotations

import functools
import http.server
import os
import re
import shutil
import subprocess
import sys
import threading
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")

pytest.importorskip("mkdocs", reason="the docs extra is not installed (pip install -e '.[docs]')")
playwright = pytest.importorskip("playwright.sync_api", reason="the docs extra is not installed")
pytestmark = pytest.mark.skipif(CHROMIUM is None, reason="chromium is not installed (bash scripts/setup_docs.sh)")

GALLERY = (
    "paper_quadrotor",
    "bicycle",
    "car_trailer",
    "planar_arm",
    "maglev",
    "hovercraft",
    "pvtol",
    "unicycle",
    "flexible_joint",
)
#: Outside the site, pages may link only to the libraries and papers they cite.
ALLOWED_HOSTS = ("squidfunk.github.io",)


@pytest.fixture(scope="module")
def site(tmp_path_factory) -> Path:
    given = os.environ.get("HIERFLAT_DOCS_SITE")
    if given and (Path(given) / "index.html").exists():
        return Path(given)
    out = tmp_path_factory.mktemp("site")
    proc = subprocess.run([sys.executable, "-m", "mkdocs", "build", "--strict", "-d", str(out)], cwd=ROOT,
                          capture_output=True, text=True, env=dict(os.environ, NO_MKDOCS_2_WARNING="1"))  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-4000:]
    return out


@pytest.fixture(scope="module")
def server(site):
    handler = functools.partial(http.server.SimpleHTTPRequestHandler, directory=str(site))
    handler.log_message = lambda *a, **k: None
    httpd = http.server.ThreadingHTTPServer(("127.0.0.1", 0), handler)
    thread = threading.Thread(target=httpd.serve_forever, daemon=True)
    thread.start()
    yield f"http://127.0.0.1:{httpd.server_address[1]}"
    httpd.shutdown()


@pytest.fixture(scope="module")
def browser():
    with playwright.sync_playwright() as p:
        b = p.chromium.launch(executable_path=CHROMIUM, headless=True, args=["--no-sandbox"])
        yield b
        b.close()


def test_gallery_pages_show_the_figures_of_their_runs(server, browser, tmp_path_factory):
    page = browser.new_page()
    for name in GALLERY:
        page.goto(f"{server}/gallery/{name}/")
        page.wait_for_load_state("load")
        imgs = page.eval_on_selector_all(
            "article img", "els => els.map(e => [e.getAttribute('src'), e.complete && e.naturalWidth])"
        )
        assert len(imgs) >= 2, f"{name}: {imgs}"
        assert all(w and w > 100 for _, w in imgs), f"{name}: a figure did not load: {imgs}"
        text = page.inner_text("article")
        assert "bound (7)" in text and "two_level" in text
    shot = tmp_path_factory.mktemp("screenshots") / "gallery_bicycle.png"
    page.goto(f"{server}/gallery/bicycle/")
    page.screenshot(path=str(shot), full_page=True)
    assert shot.stat().st_size > 20_000
    print(f"screenshot: {shot}")


def test_search_finds_the_api(server, browser, tmp_path_factory):
    page = browser.new_page(viewport={"width": 1280, "height": 900})
    page.goto(f"{server}/")
    page.wait_for_load_state("load")
    page.keyboard.press("/")  # (Material's shortcut: opens and focuses the search box)
    page.fill("input.md-search__input", "export_c")
    page.wait_for_selector(".md-search-result__item", timeout=20_000)
    hits = page.inner_text(".md-search-result")
    assert "export_c" in hits
    page.screenshot(path=str(tmp_path_factory.mktemp("screenshots") / "search.png"))


def test_the_interface_page_has_its_generated_figure_and_links_stay_inside(site, server, browser):
    page = browser.new_page()
    page.goto(f"{server}/concepts/interface/")
    ok = page.eval_on_selector("article img", "e => e.complete && e.naturalWidth")
    assert ok and ok > 100
    outside = set()
    for html in site.rglob("*.html"):
        for host in re.findall(r'href="https?://([^/"]+)', html.read_text(encoding="utf-8")):
            outside.add(host)
    assert outside <= set(ALLOWED_HOSTS), outside - set(ALLOWED_HOSTS)
