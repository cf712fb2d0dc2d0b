"""The dashboard in a real headless browser (Debian's chromium driven by Playwright): what it drew, and a picture."""

from __future__ import annotations

import shutil
import tempfile
from urllib.parse import quote
from pathlib import Path

from evac.core.errors import EvacError

CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                 "--disable-background-networking", "--disable-component-update", "--disable-sync"]


class BrowserError(EvacError):
    """No usable headless browser, or the dashboard did not render."""


def chromium_path() -> str:
    """The system chromium (installed by scripts/system-deps.sh)."""
    found = shutil.which("chromium") or shutil.which("chromium-browser")
    if found is None:
        raise BrowserError("chromium is not installed (run scripts/system-deps.sh)")
    return found


def dashboard_screenshot(url: str, out_png: str | Path, *, operator_key: str, min_clients: int = 1,
                         timeout_s: float = 30.0, size: tuple[int, int] = (1280, 900)) -> dict:
    """Open the dashboard, wait until it has drawn at least ``min_clients`` client markers, save a screenshot.

    Arguments:
        url: the server's base URL.
        operator_key: the server's operator key (handed to the dashboard in the address's fragment).
        out_png: where the screenshot goes.
        min_clients: markers to wait for.
        timeout_s: how long to wait for them.
        size: browser viewport.

    Returns:
        The dashboard's ``window.evacDashboard`` state (clientsDrawn, routesDrawn, exitsDrawn, ...) plus
        the canvas's ``data-client-markers`` as ``canvasMarkers``.
    """
    try:
        from playwright.sync_api import Error as PlaywrightError
        from playwright.sync_api import sync_playwright
    except ImportError:
        raise BrowserError("playwright is not installed (pip install -e '.[dev]')") from None
    out_png = Path(out_png)
    out_png.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix="evac-browser-") as profile, sync_playwright() as playwright:
        context = playwright.chromium.launch_persistent_context(
            profile, executable_path=chromium_path(), headless=True, args=CHROMIUM_ARGS,
            viewport={"width": size[0], "height": size[1]})
        try:
            page = context.new_page()
            page.goto(url.rstrip("/") + "/#operator=" + quote(operator_key, safe=""), timeout=timeout_s * 1000)
            page.wait_for_function(f"window.evacDashboard && window.evacDashboard.clientsDrawn >= {min_clients}"
                                   " && window.evacDashboard.densityVersion > 0", timeout=timeout_s * 1000)
            state = page.evaluate("({...window.evacDashboard})")
            state["canvasMarkers"] = int(page.get_attribute("#canvas", "data-client-markers"))
            state["exitTable"] = page.inner_text("#exits")
            page.screenshot(path=str(out_png))
        except PlaywrightError as err:
            raise BrowserError(f"the dashboard at {url} did not render: {str(err).splitlines()[0]}") from None
        finally:
            context.close()
    return state
