"""Sweeps: many runs of the existing Runner, one `Scenario` each, over grids or random samples
of gains, controllers, robots, control periods and switches — on every core or a Ray cluster.

    import kuka_core
    table = kuka_core.sweep(controller="pd", robot="iiwa14-course", dt=1e-3,
                            grid={"P": "50:200:4", "D": [0.5, 1, 2]}, out="sweeps/pd")
    table.to_pandas()        # where pandas is installed

The pieces: `grid` (an axis and its values), `study` (the runs a study has, `jobs`), `spec`
(a study file), `ids` (content-addressed run ids), `worker` (one run), `backends` (this
process, a process pool, Ray), `folder` (journal, sessions, resumption), `table` (Parquet,
CSV), `report` (report.html), `driver` (all of it in order). The CLI is `kuka-lab sweep`.
pyarrow and plotly are imported when a sweep runs, not with kuka_core.

`kuka_core.sweep` is the function below (the public API); its modules import by name,
`from kuka_core.sweep.study import jobs` (not `import kuka_core.sweep.study as s`, which
would look the module up as an attribute of the function).
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any

from .errors import SweepError
from .grid import Axis, make_axis
from .study import Study

if TYPE_CHECKING:
    import pyarrow as pa


def sweep(study: Study | str | Path | None = None, *, out: str | Path | None = None, backend: str = "local",
          workers: int | None = None, address: str | None = None, yes: bool = False, **spec: Any) -> pa.Table:
    """Run a study and return its results as a pyarrow Table (one row per run; see `table`).

    `study`: a `Study`, or the path of a study file (TOML, see `spec`); or leave it out and
    give the same keys here: fixed Scenario fields (`controller="pd"`, `dt=1e-3`,
    `gains={"D": 2}`; a list for controller, robot, dt or a switch makes it an axis),
    `grid={"P": "50:200:4", "D[6]": [0.5, 1]}`, `log_grid={...}`, `samples=200`, `seed=1`.
    `out`: the results folder (journal, sessions, results.parquet/.csv, report.html; resumed
    if it holds this study); None keeps nothing on disk. `workers`: processes (default: every
    core; 0 runs in this process). `backend="ray"` runs on Ray (`address` of a cluster, or a
    local Ray). SweepError (one sentence) for a study that cannot run; `yes=True` is needed
    above 100 000 runs.
    """
    from .driver import run_sweep
    from .spec import read_study_file, study_from_mapping

    if study is None:
        study = study_from_mapping(spec, "sweep()")
    elif spec:
        raise SweepError(f"give either a study or its keys, not both (got {', '.join(spec)})")
    elif not isinstance(study, Study):
        study = study_from_mapping(read_study_file(study), str(study), Path(study).parent)
    return run_sweep(study, out, backend=backend, workers=workers, address=address, yes=yes).table


__all__ = ["Axis", "Study", "SweepError", "make_axis", "sweep"]
