"""Progress bars on stderr for long CLI work (a run, a compare, a long targets file), via tqdm.

Shown only when stderr is a terminal — and then only once the work has taken
`AUTO_DELAY_S`, so quick commands stay quiet — or when the user passes `--progress` (then
at once, also into a file or pipe). Never on stdout, so `--json` output stays one JSON
document.
"""

from __future__ import annotations

import sys
from typing import Any

from tqdm import tqdm

AUTO_DELAY_S = 2.0  # a bar appears on a terminal after this much wall time [s]


def wanted(forced: bool) -> bool:
    """Whether to show progress: `--progress` given, or stderr is a terminal."""
    if forced:
        return True
    try:
        return sys.stderr.isatty()
    except (AttributeError, ValueError):  # a replaced or closed stderr
        return False


def bar(total: float, desc: str, unit: str, forced: bool = False, **kwargs: Any) -> tqdm:
    """A tqdm bar on stderr, disabled (every call a no-op) unless `wanted(forced)`."""
    return tqdm(total=total, desc=desc, unit=unit, file=sys.stderr, disable=not wanted(forced),
                delay=0.0 if forced else AUTO_DELAY_S, leave=forced, dynamic_ncols=True, **kwargs)


__all__ = ["AUTO_DELAY_S", "bar", "wanted"]
