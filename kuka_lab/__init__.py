"""kuka-lab's user-facing layer for Python and Jupyter, above `kuka_core` and the dashboard.

    import kuka_lab.course as robot_visualizer   # the course's helper module, drop-in
    from kuka_lab.lab import Lab                 # the dashboard started from Python

`kuka_core` never imports viser; this package may (it is the layer that shows things).
"""

from __future__ import annotations

__all__: list[str] = []
