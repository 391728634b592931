"""Open a results page in Debian's headless chromium (Selenium) and read what a reader sees.

Used by tests/test_browser.py; also runnable on a whole ``make reproduce`` folder:
``python -m tests.browser results/index.html shot.png``.
"""

from __future__ import annotations

import shutil
import sys
import tempfile
from dataclasses import dataclass
from pathlib import Path

CHROMIUM = "/usr/bin/chromium"
CHROMEDRIVER = "/usr/bin/chromedriver"
FLAGS = (
    "--headless=new",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--allow-file-access-from-files",
    "--window-size=1280,2000",
)
"""Flags for chromium here: without the background-networking ones it tries Google's hosts."""


@dataclass
class PageView:
    """What the browser showed: console messages, images, claim rows, summary counts, links."""

    console: list[dict]
    images: list[dict]
    claim_rows: list[dict]
    counts: dict[str, int]
    section_ids: list[str]
    links: list[str]
    title: str


_READ = """
const rows = [...document.querySelectorAll('tr.claim')].map(r => ({
  id: r.id, cls: r.className, text: r.innerText}));
const images = [...document.images].map(i => ({
  src: i.getAttribute('src'), width: i.naturalWidth, complete: i.complete, cls: i.className}));
const count = id => parseInt(document.getElementById(id).textContent, 10);
return {rows: rows, images: images,
  counts: {claims: count('count-claims'), hold: count('count-hold'), fail: count('count-fail')},
  sections: [...document.querySelectorAll('body > section')].map(s => s.id),
  links: [...document.querySelectorAll('a[href], img[src]')].map(
    a => a.getAttribute('href') || a.getAttribute('src')),
  title: document.title};
"""

_LOADED = """
const done = arguments[arguments.length - 1];
const images = [...document.images];
Promise.all(images.map(i => i.complete ? Promise.resolve() :
  new Promise(r => { i.onload = r; i.onerror = r; }))).then(() => done(true));
"""


def driver(user_dir: str):
    """A headless chromium WebDriver (Selenium) on the system's browser and driver."""
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    options = webdriver.ChromeOptions()
    options.binary_location = CHROMIUM
    for flag in FLAGS:
        options.add_argument(flag)
    options.add_argument(f"--user-data-dir={user_dir}")
    options.set_capability("goog:loggingPrefs", {"browser": "ALL"})
    return webdriver.Chrome(service=Service(CHROMEDRIVER), options=options)


def view(page: Path, screenshot: Path | None = None) -> PageView:
    """Load ``page`` (a local file), wait for its images, read it, optionally save a screenshot."""
    user_dir = tempfile.mkdtemp(prefix="fk-chromium-")
    browser = driver(user_dir)
    try:
        browser.set_script_timeout(120)
        browser.get(Path(page).resolve().as_uri())
        browser.execute_async_script(_LOADED)
        data = browser.execute_script(_READ)
        if screenshot is not None:
            browser.save_screenshot(str(screenshot))
        console = browser.get_log("browser")
    finally:
        browser.quit()
        shutil.rmtree(user_dir, ignore_errors=True)
    return PageView(
        console=console,
        images=data["images"],
        claim_rows=data["rows"],
        counts=data["counts"],
        section_ids=data["sections"],
        links=data["links"],
        title=data["title"],
    )


if __name__ == "__main__":  # pragma: no cover
    seen = view(Path(sys.argv[1]), Path(sys.argv[2]) if len(sys.argv) > 2 else None)
    bad = [i for i in seen.images if not i["width"]]
    print(
        f"{len(seen.claim_rows)} claim rows; counts {seen.counts}; {len(seen.images)} images, "
        f"{len(bad)} not loaded; {len(seen.console)} console messages; "
        f"{len(seen.section_ids)} sections"
    )
    for message in seen.console:
        print(message)
