"""A sweep's rows as a pyarrow Table, and DIR/results.parquet and DIR/results.csv.

One row per run, in the study's order: `index` (the run's place in the study), `run_id`,
every varied field and gain as its own column (named as on the command line: `P`, `D[6]`,
`dt`, `rotor_inertia`, …), then the run's context (`label`, `controller`, `robot`, `dt`,
`engine`, `rotor_inertia`, `controller_model` where not varied), the metrics of `run --json`
(`error_at_goal_k_m` per goal, `max_goal_error_m`, `final_error_m`, `rms_error_m`, …,
`max_stability_margin`), how it ended (`diverged`, `diverged_at_s`, `diverged_reason`,
`stopped_by`, `error` for a run the Runner refused), and its times (`setup_s`, `sim_wall_s`,
`wall_s` [s], `worker_pid`). A value a run does not have (a gain its controller lacks, a
settling time never reached) is null. A goals value is written as JSON text.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import TYPE_CHECKING, Any

from .folder import write_atomic
from .grid import Axis

if TYPE_CHECKING:  # pyarrow is imported where a table is made (importing kuka_core stays light)
    import pyarrow as pa

# Columns whose type is known whatever the first rows hold (a column of nulls must still be float).
_STRINGS = ("run_id", "label", "controller", "robot", "engine", "controller_model", "diverged_reason", "stopped_by",
            "warnings", "error")
_BOOLS = ("diverged", "rotor_inertia")
_INTS = ("index", "worker_pid")
_FIRST = ("index", "run_id")
_LAST = ("diverged", "diverged_at_s", "diverged_reason", "stopped_by", "warnings", "error", "setup_s", "sim_wall_s",
         "wall_s", "worker_pid")


def to_table(rows: list[dict[str, Any]], axes: list[Axis]) -> pa.Table:
    """The rows as a Table with one typed column per field (see the module docstring)."""
    import pyarrow as pa

    varied = [a.name for a in axes]
    seen: dict[str, None] = {}
    for row in rows:
        seen.update(dict.fromkeys(row))
    middle = [c for c in seen if c not in _FIRST and c not in _LAST and c not in varied]
    columns = [*_FIRST, *varied, *middle, *(c for c in _LAST if c in seen or c in ("error", "wall_s"))]
    kinds = {a.name: a.kind for a in axes}
    fields = [pa.field(c, _type(c, kinds.get(c), rows)) for c in columns]
    data = {c: [_cell(r.get(c)) for r in rows] for c in columns}
    return pa.Table.from_pydict(data, schema=pa.schema(fields))


def _cell(value: Any) -> Any:
    return json.dumps(value) if isinstance(value, list) else value


def _type(column: str, kind: str | None, rows: list[dict[str, Any]]) -> pa.DataType:
    import pyarrow as pa

    if column in _STRINGS or kind in ("str", "goals"):
        return pa.string()
    if column in _BOOLS or kind == "bool":
        return pa.bool_()
    if column in _INTS or kind == "int":
        return pa.int64()
    values = [r.get(column) for r in rows if r.get(column) is not None]
    if kind == "gain" and values and all(isinstance(v, bool) for v in values):
        return pa.bool_()  # (impedance's joint_damping gain)
    if values and all(isinstance(v, str) for v in values):
        return pa.string()
    return pa.float64()


def write_results(table: pa.Table, folder: Path) -> list[Path]:
    """results.parquet and results.csv in `folder`, each replaced atomically."""
    import pyarrow as pa
    import pyarrow.csv as pacsv
    import pyarrow.parquet as pq

    out = []
    sink = pa.BufferOutputStream()
    pq.write_table(table, sink)
    write_atomic(folder / "results.parquet", sink.getvalue().to_pybytes())
    out.append(folder / "results.parquet")
    sink = pa.BufferOutputStream()
    pacsv.write_csv(table, sink)
    write_atomic(folder / "results.csv", sink.getvalue().to_pybytes())
    out.append(folder / "results.csv")
    return out


__all__ = ["to_table", "write_results"]
