"""A study written down: a study file (TOML) or the same keys from Python, into a `Study`.

    # study.toml
    controller = ["pd", "rrc", "my_pd.py"]     # a list: one more axis (robot, dt, switches too)
    robot = "iiwa14-course"
    dt = 0.001
    segment_time = 5.0                         # any Scenario field, fixed for every run
    gains = { D = 2.0 }                        # fixed gains (under the varied ones)

    [switches]                                 # gravity_comp, joint_damping, saturate, rotor_inertia
    rotor_inertia = [true, false]

    [grid]                                     # as --grid: a list, "a,b,c" or "a:b:n"
    P = "50:200:4"
    "D[6]" = [0.5, 1, 2]
    goals = [[[0.7, 0.2, 0.7]], [[0.3, 0.5, 0.9]]]   # goal sets

    [log_grid]                                 # as --log-grid (geometric)
    K = "100:100000:7"

    [sample]                                   # random sampling instead of the grid
    n = 200
    seed = 1

A controller file's relative path is read from the study file's folder (and recorded as
written). A top-level list is an axis for the fields that take one value (controller, robot,
dt, hold_time, the switches, …); `segment_time` and `goals` take lists themselves, so they vary
only under [grid]. The TOML is read with the standard library's tomllib (the tomli backport
on Python 3.10).
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Any

from ..scenario import Scenario
from ..user_controller import UserCode, UserCodeError
from .errors import SweepError
from .grid import Axis, make_axis
from .study import Study

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover (the backport, same API)
    import tomli as tomllib

SWITCHES = ("gravity_comp", "joint_damping", "saturate", "rotor_inertia")
_LIST_VALUED = {"segment_time", "goals", "q0", "armature"}  # a top-level list is the field's own value
_KEYS = set(Scenario.__struct_fields__) - {"events", "user_code"}
_TABLES = ("grid", "log_grid", "switches", "sample")


def read_study_file(path: str | Path) -> dict[str, Any]:
    """The study file's keys; SweepError naming the file if it cannot be read or parsed."""
    p = Path(path)
    try:
        with open(p, "rb") as f:
            return tomllib.load(f)
    except FileNotFoundError:
        raise SweepError(f"study file not found: {p}") from None
    except OSError as exc:
        raise SweepError(f"cannot read study file {p}: {exc.strerror or exc}") from None
    except tomllib.TOMLDecodeError as exc:
        raise SweepError(f"study file {p} is not valid TOML: {exc}") from None
    except UnicodeDecodeError:
        raise SweepError(f"study file {p} is not UTF-8 text") from None


def study_parts(spec: dict[str, Any], where: str = "study") -> tuple[dict[str, Any], list[Axis], int | None, int]:
    """(fixed fields, axes, samples, seed) of a study file's keys (or the same from Python:
    `grid={"P": [50, 100]}`, `samples=200`). SweepError names the key that does not fit."""
    fixed: dict[str, Any] = {}
    axes: list[Axis] = []
    samples, seed = None, 0
    for key, value in spec.items():
        at = f"{where}: {key}"
        if key in ("grid", "log_grid"):
            if not isinstance(value, dict):
                raise SweepError(f"{at} must be a table of NAME = values, e.g. [{key}] P = [50, 100, 200]")
            axes += [make_axis(str(n), v, key == "log_grid", f"{where}: {key}.{n}") for n, v in value.items()]
        elif key == "switches":
            if not isinstance(value, dict):
                raise SweepError(f"{at} must be a table of {', '.join(SWITCHES)} = true/false or a list of both")
            for name, v in value.items():
                if name not in SWITCHES:
                    raise SweepError(f"{at}.{name}: unknown switch; the switches are {', '.join(SWITCHES)}")
                _fixed_or_axis(fixed, axes, name, v, f"{at}.{name}")
        elif key in ("sample", "samples"):
            if key == "sample":
                if not isinstance(value, dict) or set(value) - {"n", "seed"}:
                    raise SweepError(f"{at} must be a table with n (how many runs) and seed, e.g. [sample] n = 200")
                samples, seed = value.get("n"), value.get("seed", seed)
            else:
                samples = value
            if not (isinstance(samples, int) and not isinstance(samples, bool) and samples >= 1):
                raise SweepError(f"{where}: the number of samples must be a whole number ≥ 1, got {samples!r}")
        elif key == "seed":
            seed = value
        elif key in _KEYS:
            _fixed_or_axis(fixed, axes, key, value, at)
        else:
            raise SweepError(f"{at}: unknown key; a study has the Scenario fields ({', '.join(sorted(_KEYS))}) "
                             f"and the tables {', '.join(_TABLES)}")
    if not (isinstance(seed, int) and not isinstance(seed, bool)):
        raise SweepError(f"{where}: seed must be a whole number, got {seed!r}")
    return fixed, axes, samples, seed


def _fixed_or_axis(fixed: dict[str, Any], axes: list[Axis], key: str, value: Any, where: str) -> None:
    if isinstance(value, list) and key not in _LIST_VALUED and key != "gains":
        axes.append(make_axis(key, value, False, where))
    elif key == "gains" and not isinstance(value, dict):
        raise SweepError(f"{where} must be a table of fixed gains, e.g. gains = {{ P = 100, D = 2 }}")
    else:
        fixed[key] = value


def controller_files(fixed: dict[str, Any], axes: list[Axis]) -> list[str]:
    """The user files a study names as its controller, fixed or varied (`x.py`, `x.py:fn`)."""
    names = [fixed["controller"]] if "controller" in fixed else []
    names += [v for a in axes if a.name == "controller" for v in a.values]
    return list(dict.fromkeys(n for n in names if isinstance(n, str) and (n.endswith(".py") or ".py:" in n)))


def make_study(fixed: dict[str, Any], axes: list[Axis], samples: int | None = None, seed: int = 0,
               folders: dict[str, Path] | None = None) -> Study:
    """A Study, with every user file named (as `controller`, fixed or varied) read now; a
    controller value `x.py` or `x.py:fn` names a file, read relative to `folders[name]` when
    given (a study file's folder, for the names it holds), else to the working directory."""
    if not (isinstance(seed, int) and not isinstance(seed, bool) and seed >= 0):  # (numpy's generators take ≥ 0)
        raise SweepError(f"the seed must be a whole number ≥ 0, got {seed!r}")
    files: dict[str, UserCode] = {}
    for name in controller_files(fixed, axes):
        try:
            files[name] = UserCode.from_file(name, (folders or {}).get(name))
        except UserCodeError as exc:
            raise SweepError(str(exc)) from None
    for key in fixed:
        if key not in _KEYS:
            raise SweepError(f"unknown field {key!r}; a study fixes Scenario fields ({', '.join(sorted(_KEYS))})")
    return Study(fixed=dict(fixed), axes=list(axes), samples=samples, seed=seed, files=files)


def study_from_mapping(spec: dict[str, Any], where: str = "study", folder: Path | None = None) -> Study:
    """`make_study` of a study file's keys; `folder`: the study file's, which its relative
    controller paths are read from."""
    fixed, axes, samples, seed = study_parts(spec, where)
    folders = {} if folder is None else {name: folder for name in controller_files(fixed, axes)}
    return make_study(fixed, axes, samples, seed, folders)


__all__ = ["SWITCHES", "controller_files", "make_study", "read_study_file", "study_from_mapping", "study_parts"]
