"""A small script run in every browser tab: panel keys stay out of the 3D camera, typed
numbers apply on Enter/blur, labels get readable contrast (``static/panel-hooks.js``).

Why a script: viser 1.1's camera binds W A S D Q E and the arrow keys on ``document`` in its
client and has no Python switch for it (nor a theme option); its forms submit on Enter but
not on blur. viser runs client code through one message, ``RunJavascriptMessage`` (what its
own ``add_plotly`` uses to ship plotly.js); it is recorded with the scene, so every tab that
connects later runs it too. The message is private API: if a viser release renames it, the
dashboard still works, only without these three fixes, and says so in the log.
"""

from __future__ import annotations

import logging
from functools import lru_cache

import viser

from .theme import static_dir

log = logging.getLogger("kuka_lab.client_hooks")


@lru_cache(maxsize=1)
def hooks_source() -> str | None:
    """The hook script's text, or None if ``static/panel-hooks.js`` is missing."""
    folder = static_dir()
    path = folder / "panel-hooks.js" if folder else None
    return path.read_text(encoding="utf-8") if path is not None and path.is_file() else None


def install_client_hooks(server: viser.ViserServer) -> bool:
    """Queue the hook script for every current and future client; False if not possible."""
    source = hooks_source()
    if source is None:
        log.warning("static/panel-hooks.js not found: panel keys may move the camera")
        return False
    try:
        from viser._messages import RunJavascriptMessage

        server._websock_server.queue_message(RunJavascriptMessage(source=source))
    except (ImportError, AttributeError) as exc:  # a viser without this private message
        log.warning("cannot run client hooks on this viser (%s): panel keys may move the camera", exc)
        return False
    return True
