"""What the training commands (`bge.train`, `bge.distill`, `bge.finetune`, `bge.rllib_train`,
`bge.convert`) and the research probes share: the error a user must fix, progress lines,
command-line helpers, level resolution and JSON/CSV output. Nothing here imports torch."""
from __future__ import annotations

import ast
import csv
import json
import math
import os
import sys
import time
from pathlib import Path


class TrainError(Exception):
    """A problem the user must fix; reported without a traceback."""


def logger(tool: str):
    """The tools' progress lines: `[TOOL HH:MM:SS] message`, flushed at once."""

    def log(msg: str) -> None:
        print(f"[{tool} {time.strftime('%H:%M:%S')}] {msg}", flush=True)

    return log


def require_at_least_one(a, names, error) -> None:
    """Raises `error` naming the first of the arguments `names` (attribute names of `a`)
    that is below 1."""
    for name in names:
        if getattr(a, name) < 1:
            raise error(f"--{name.replace('_', '-')} must be at least 1")


class CsvLog:
    """Rows appended to a CSV file, flushed one by one; the header (the first row's keys)
    is written when the file is new, so a resumed run appends to its own log."""

    def __init__(self, path: Path):
        self._f = Path(path).open("a", newline="")
        self._w = None

    def write(self, row: dict) -> None:
        if self._w is None:
            self._w = csv.DictWriter(self._f, fieldnames=list(row))
            if self._f.tell() == 0:
                self._w.writeheader()
        self._w.writerow(row)
        self._f.flush()

    def close(self) -> None:
        self._f.close()


def run_tool(name: str, main, errors) -> int:
    """Runs a command's `main()` and returns its exit status; an error of the kinds `errors`
    (a problem the user must fix) prints as one line, `NAME: error: ...`, and returns 2."""
    try:
        return main()
    except errors as e:
        print(f"{name}: error: {e}", file=sys.stderr)
        return 2


def add_level_and_out(ap, out_help: str = "the run directory") -> None:
    """The two arguments every training tool takes first."""
    ap.add_argument("--level", required=True, help="level file or name of a shipped level")
    ap.add_argument("--out", type=Path, required=True, help=out_help)


def parse_kv(items, what: str) -> dict:
    """`key=value` arguments as a dict; each value is parsed with `ast.literal_eval` and
    falls back to the string (e.g. reward_func=sparse, device=cuda)."""
    out = {}
    for item in items or []:
        if "=" not in item:
            raise TrainError(f"{what} {item!r}: expected key=value")
        k, v = item.split("=", 1)
        k = k.strip()
        if not k.isidentifier():
            raise TrainError(f"{what} {item!r}: {k!r} is not a valid key")
        try:
            out[k] = ast.literal_eval(v.strip())
        except (ValueError, SyntaxError):
            out[k] = v.strip()
    return out


def jsonable(x):
    """`x` with everything JSON cannot hold turned into something it can (non-finite floats
    and unknown objects as strings, types by their qualified name, numpy scalars as Python's)."""
    if isinstance(x, dict):
        return {str(k): jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [jsonable(v) for v in x]
    if isinstance(x, (bool, int, float, str)) or x is None:
        if isinstance(x, float) and not math.isfinite(x):
            return str(x)
        return x
    if isinstance(x, type):
        return f"{x.__module__}.{x.__qualname__}"
    if hasattr(x, "item"):
        try:
            return x.item()
        except (ValueError, TypeError):
            pass
    return repr(x)


def write_json(path: Path, data) -> None:
    """Writes `data` as indented JSON, whole: a temporary file moved into place."""
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(jsonable(data), indent=2) + "\n")
    os.replace(tmp, path)


def load_bge():
    """The `bge` module with its SB3 adapter (`bge.sb3`)."""
    try:
        import bge  # noqa: PLC0415
        import bge.sb3  # noqa: F401, PLC0415
    except ImportError as e:
        raise TrainError(f"cannot import bge.sb3 ({e}); install the training extra: pip install 'bge-gripper[train]'") from e
    return bge


def resolve_level(s: str) -> Path:
    """A level file, or the shipped level of that name (the binding's own lookup)."""
    import bge  # noqa: PLC0415

    try:
        return Path(bge.resolve_level(str(s)))
    except FileNotFoundError as e:
        raise TrainError(f"level {s!r}: {e}") from e


def display_path(p) -> str:
    """A path as a command line would name it: relative to the working directory when it
    lies inside it, else as given."""
    p = Path(p)
    if not p.is_absolute():
        return str(p)
    try:
        return str(p.resolve().relative_to(Path.cwd().resolve()))
    except ValueError:
        return str(p)


def command_line(prog: str) -> str:
    """The command this process runs as, for a run's config (`bge-train --level ...`)."""
    return " ".join([prog, *sys.argv[1:]])


def shaped(rewards, scale: float, step_cost: float = 0.0, failure_cost: float = 0.0, failed=None):
    """The training reward: `(r - step_cost - failure_cost * failed) * scale`, for an array
    of the level's rewards (and of which steps ended in failure)."""
    r = rewards - step_cost
    if failure_cost and failed is not None:
        r = r - failure_cost * failed
    return r * scale


def env_config(env) -> tuple[dict, dict, str]:
    """(obs settings for export, the env's full config, where they came from): read from the
    native environment's own config (`BgeVecEnv.config`), the one table of SPEC §7."""
    full = dict(env.config)
    meta = {"history_len": int(full["agent_history_len"]), "grayscale": bool(full["grayscale"]),
            "transpose": bool(full["transpose"]), "act_repeat": int(full["agent_act_repeat"])}
    return meta, full, "env.config"
