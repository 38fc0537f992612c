"""Opening the viewer's page in the user's browser, only where that can show a page.

Python's :mod:`webbrowser` falls back to text browsers (``www-browser``,
``lynx``, ``w3m``) when no display is found; those would take over the
terminal the run is printing to and cannot show a WebGL scene anyway. So a
browser is opened only where a graphical one can run: on macOS and Windows,
on Linux and the BSDs with ``DISPLAY`` or ``WAYLAND_DISPLAY`` set, or
wherever the user named one in ``BROWSER`` (their explicit choice).
"""

from __future__ import annotations

import os
import sys

__all__ = ["can_open_browser", "open_browser"]


def can_open_browser(environ: dict[str, str] | None = None, platform: str | None = None) -> bool:
    """Whether a graphical browser can plausibly show a page here."""
    environ = os.environ if environ is None else environ
    platform = sys.platform if platform is None else platform
    if environ.get("BROWSER"):
        return True
    if platform == "darwin" or platform.startswith("win"):
        return True
    return bool(environ.get("DISPLAY") or environ.get("WAYLAND_DISPLAY"))


def open_browser(url: str) -> bool:
    """Open ``url`` in a new tab of the user's browser; ``False`` where none can show it or it failed."""
    if not can_open_browser():
        return False
    import webbrowser

    try:
        controller = webbrowser.get()
        # Text browsers are plain GenericBrowsers (they run in the foreground, in this terminal);
        # graphical ones are BackgroundBrowsers or UnixBrowsers. BROWSER is the user's own choice.
        console = type(controller) is webbrowser.GenericBrowser
        if console and not os.environ.get("BROWSER"):
            return False
        return bool(controller.open_new_tab(url))
    except (webbrowser.Error, OSError):
        return False
