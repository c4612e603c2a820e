"""An uploaded run: its size cap, refused when the transfer starts, and its bytes opened.

viser (1.1) has no upload size limit: it buffers every part of a file in memory and calls
the upload button's callback with the whole content. `refuse_oversize` adds a handler for
the transfer's first message (which declares the file's size) after viser's own: a file
over the cap is dropped there (its buffered state removed, so the parts that follow are
ignored) and the tab is told in one sentence — the bytes never accumulate. viser's client keeps
the button busy (disabled, an "Uploading…" notification spinning) until the server's
acknowledgements count up to the file's size, and is never told of a dropped transfer, so that
tab is also sent the last acknowledgement (the whole size: the button is usable again) and the
removal of the client's own upload notification (`_release_button`). The callback
checks the size again (a client that lied about it). The bytes are then written to a
private temporary folder (removed after) and read by `kuka_core.runs.open_run` (the same caps
and checks as a file on disk; nothing is extracted: a zip's members are read in memory); a
refusal names the upload by the name the browser gave, not by its temporary copy.
"""

from __future__ import annotations

import contextlib
import logging
import shutil
import tempfile
from collections.abc import Callable
from pathlib import Path, PurePosixPath
from typing import TYPE_CHECKING

import viser

from kuka_core.runs import OpenedRun, RunFileError, open_run

if TYPE_CHECKING:
    from viser._messages import FileTransferStartUpload

UPLOAD_CAP_BYTES = 200_000_000  # an uploaded run's largest size [bytes] (a 10-minute 1 kHz export is ~90 MB)
log = logging.getLogger("kuka_lab.replay")


def too_big(name: str, size: int, cap: int) -> str:
    """The refusal of an upload over the cap, in one sentence."""
    return (f"{name} is {size / 1e6:.1f} MB, over the {cap / 1e6:.0f} MB cap for an uploaded run: open it with "
            f"kuka-lab serve --open PATH instead")


def refuse_oversize(server: viser.ViserServer, button: viser.GuiUploadButtonHandle, cap: Callable[[], int],
                    refuse: Callable[[int, str], None]) -> bool:
    """Drop uploads to `button` over `cap()` bytes as their transfer starts, calling
    `refuse(client_id, sentence)`. False when this viser's internals differ (the callback's
    check still refuses the file, after it arrived)."""
    try:
        from viser import _messages

        gui = server.gui
        states = gui._current_file_upload_states  # the transfers viser is buffering
        ws = gui._websock_interface  # (the server's own: ViserServer._websock_interface is deprecated)
        uuid = button._impl.uuid
    except AttributeError:
        log.warning("this viser has no upload internals: an oversize upload is refused once it arrived")
        return False

    def on_start(client_id: int, message: _messages.FileTransferStartUpload) -> None:
        limit = cap()
        if message.source_component_uuid == uuid and message.size_bytes > limit:
            states.pop(message.transfer_uuid, None)  # viser's handler ran first: its parts are now ignored
            _release_button(server, client_id, message)
            refuse(client_id, too_big(message.filename, message.size_bytes, limit))

    ws.register_handler(_messages.FileTransferStartUpload, on_start)
    return True


def _release_button(server: viser.ViserServer, client_id: int, message: FileTransferStartUpload) -> None:
    """End the dropped transfer `message` in the tab that sent it
    (viser's event loop): a FileTransferPartAck of the whole size clears the button's busy
    state (UploadButton.tsx: busy while acknowledged < total bytes), and the notification the
    client made for the transfer (id "upload-<transfer uuid>") is removed — before or after
    the client turns it into "File uploaded successfully", it goes; the refusal is the one
    notification left. Private viser API: without it the button stays busy (logged)."""
    try:
        from viser import _messages

        client = server.get_clients().get(client_id)
        if client is None:  # (the tab went meanwhile)
            return
        conn = client._websock_connection
        conn.queue_message(_messages.FileTransferPartAck(
            source_component_uuid=message.source_component_uuid, transfer_uuid=message.transfer_uuid,
            transferred_bytes=message.size_bytes, total_bytes=message.size_bytes))
        conn.queue_message(_messages.RemoveNotificationMessage(uuid=f"upload-{message.transfer_uuid}"))
    except AttributeError:
        log.warning("this viser has no upload acknowledgement: a refused upload leaves its button busy")


def open_uploaded(name: str, content: bytes, cap: int = UPLOAD_CAP_BYTES) -> OpenedRun:
    """An uploaded file (a zip of a run, or a session file with its log embedded in a zip)
    opened as a run; RunFileError with one sentence when it is not one or is over `cap`."""
    if len(content) > cap:
        raise RunFileError(too_big(name, len(content), cap))
    if not content:
        raise RunFileError(f"{name} is empty: not a kuka-lab run")
    safe = PurePosixPath(name.replace("\\", "/")).name
    safe = safe if safe not in ("", ".", "..") else "upload"  # (the browser's name: never a path out of the folder)
    folder = Path(tempfile.mkdtemp(prefix="kuka-lab-upload-"))
    path = folder / safe
    try:
        path.write_bytes(content)
        run = open_run(path, max_bytes=cap * 4)  # (a zip's content may unpack to more than its size)
    except OSError as exc:
        raise RunFileError(f"cannot keep {name} in a temporary folder to open it ({exc.strerror or exc}): free some "
                           f"space in {tempfile.gettempdir()}, or open it with kuka-lab serve --open PATH") from None
    except RunFileError as exc:  # its sentence names the upload as the user knows it, not the temporary copy
        raise RunFileError(str(exc).replace(str(path), name).replace(str(folder), name)) from None
    finally:
        with contextlib.suppress(OSError):
            shutil.rmtree(folder)
    return run


__all__ = ["UPLOAD_CAP_BYTES", "open_uploaded", "refuse_oversize", "too_big"]
