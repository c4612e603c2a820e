"""The dashboard's look: brand palette, the titlebar logo and `apply_theme(server)`.

Colours are RGB tuples of ints 0–255 (what viser takes). The same palette, as CSS
variables, is in ``static/kuka-lab.css`` for HTML widgets and the offline report.
Everything here is local: the logo is sent to the browser inline as a data URL, so the
dashboard needs no network and no static-file route.
"""

from __future__ import annotations

import base64
from functools import lru_cache
from pathlib import Path

import viser
from viser.theme import TitlebarButton, TitlebarConfig, TitlebarImage

Rgb = tuple[int, int, int]

KUKA_ORANGE: Rgb = (255, 108, 10)
INK: Rgb = (43, 45, 49)
GOAL_COLORS: tuple[Rgb, ...] = ((255, 92, 170), (255, 200, 30))  # goal 1 pink, goal 2 yellow
UNREACHABLE_RED: Rgb = (220, 40, 40)
CLOSEST_GREY: Rgb = (150, 152, 158)
DESIRED_GREEN: Rgb = (40, 190, 90)
TRAIL_COLOR: Rgb = (255, 108, 10)
FORCE_COLOR: Rgb = (30, 120, 230)
FLOOR_CELL: Rgb = (205, 207, 212)
FLOOR_SECTION: Rgb = (150, 153, 160)


def static_dir() -> Path | None:
    """The folder holding logo.svg and kuka-lab.css: repo-level ``static/`` in a source
    checkout, ``app/static/`` in an installed wheel; None if neither is there."""
    here = Path(__file__).resolve().parent
    for candidate in (here / "static", here.parent / "static"):
        if (candidate / "logo.svg").is_file():
            return candidate
    return None


@lru_cache(maxsize=1)
def logo_svg() -> str | None:
    """The kuka-lab logo (stylised arm + wordmark) as SVG text, or None if not found."""
    folder = static_dir()
    return (folder / "logo.svg").read_text(encoding="utf-8") if folder else None


def logo_data_url() -> str | None:
    """The logo as a ``data:image/svg+xml;base64,…`` URL usable in an <img src>."""
    svg = logo_svg()
    if svg is None:
        return None
    return "data:image/svg+xml;base64," + base64.b64encode(svg.encode("utf-8")).decode("ascii")


CONTROL_WIDTH_PX = 24 * 16  # the control panel [px]: viser's "large" (24 em of 16 px)


def apply_theme(server: viser.ViserServer) -> None:
    """Brand the viser front end: kuka-lab logo in the titlebar, KUKA orange, light mode,
    a wide control panel, and no share button (sharing needs a network tunnel)."""
    url = logo_data_url()
    if url is not None:
        titlebar = TitlebarConfig(buttons=None, image=TitlebarImage(
            image_url_light=url, image_url_dark=None, image_alt="kuka-lab", href=None))
    else:  # logo file missing (e.g. a wheel built without static/): keep the name visible
        titlebar = TitlebarConfig(buttons=(TitlebarButton(text="kuka-lab", icon=None, href=None),), image=None)
    server.gui.configure_theme(
        titlebar_content=titlebar,
        control_width="large",
        dark_mode=False,
        show_logo=False,
        show_share_button=False,
        brand_color=KUKA_ORANGE,
    )
    # Docked, not floating: the 3D view is never hidden under the panel. Its width said too:
    # a docked panel took viser's "medium" 320 px or the theme's "large" 384 px (24 em) by a
    # race between the two messages (a reload or a replay opened at start got 320), and the
    # panel's tabs fit on one row at 384.
    main = server.gui.main_panel
    main.dock_right()
    main.set_width(CONTROL_WIDTH_PX)
