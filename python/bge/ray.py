"""Batch evaluation on a Ray cluster: ``bge eval`` split into Ray tasks.

    python -m bge.ray eval LEVEL --policy M.onnx [--policy P ...] --episodes N --seed S
        [--task-size K] [--address ADDR] [--json F] [--csv F] [--record DIR] [--no-baseline]
        [--any-level] [--sample | --epsilon E] [--curriculum-start] [--batch B] [--set KEY=VALUE ...]

    python -m bge.ray suite --policy M.onnx [--policy P ...] [--quick] [--only NAME ...]
        [--levels DIR] [--task-size K] [--address ADDR] [--json F] [--report DIR]

or, from Python, ``bge.ray.evaluate(level, policies, episodes=N, seed=S, ...)`` and
``bge.ray.suite(policies, quick=..., only=...)``.

The driver reads the level and every model once and checks them as ``bge eval`` does
(a bad level or model fails here, with the engine's message, before the cluster is even
contacted). It then splits each agent's episode indices into tasks of ``--task-size``;
each task runs the engine's own evaluator in Rust (``bge._bge.eval_episodes``) on its
slice, episode ``i`` seeded as ``bge eval --seed S`` seeds it, and returns the results.
The level text and the model bytes travel with the job through Ray's object store, so no
shared file system is assumed. The driver merges the results and prints, with the
engine's report code (``bge._bge.eval_report``), the very table ``bge eval`` prints, and
writes the same ``--json`` and ``--csv``: the same arguments give the same table whatever
the cluster's size, the task size or the retries.

``suite`` is ``bge suite`` on the cluster: the suite's own code plans it
(``bge._bge.suite_plan``: the protocol of ``levels/suite.json``, every level read and every
policy checked against it, "does not fit" cells included), every cell that fits is split into
tasks as above, and the engine's suite report (``bge._bge.suite_report``) prints the very table
``bge suite`` prints and writes the same ``--json`` and ``--report DIR``.

Only the table goes to standard output: ``main`` points file descriptor 1 at standard error
for the rest of the process (Ray's own lines after a fault, ``(raylet) ...``, and anything its
C++ core or a child process writes go there) and prints the table on a copy of the original.

Faults: a task whose worker process dies is retried by Ray (``max_retries``), and the
merged table is still identical, since a slice's episodes depend only on their indices.
Ctrl-C cancels the tasks still pending and keeps (and reports) what finished (exit 130).
``--record DIR`` writes one MCAP file per task into DIR (recorded on the worker, sent back
with its results): ``bge verify`` and ``bge replay`` open each.

Models run on ONNX Runtime in the workers: ``ORT_DYLIB_PATH`` if the worker has it, else
the ``onnxruntime`` wheel's own library found next to the ``bge`` package.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

EXIT_INTERRUPTED = 130


class RayEvalError(Exception):
    """A problem the user must fix (a bad level, model or argument); no traceback."""


def _ensure_ort() -> None:
    """Points the engine at the onnxruntime wheel's library unless ORT_DYLIB_PATH is set
    (the backend is chosen at the process's first model, so before any)."""
    if os.environ.get("ORT_DYLIB_PATH"):
        return
    import importlib.util

    spec = importlib.util.find_spec("onnxruntime")
    if spec is None or not spec.submodule_search_locations:
        return
    capi = Path(list(spec.submodule_search_locations)[0]) / "capi"
    libs = sorted(capi.glob("libonnxruntime.so.*"))
    if libs:
        os.environ["ORT_DYLIB_PATH"] = str(libs[-1])


def _run_slice(level_text, level_file, policy, model, first, episodes, seed, sets, batch, curriculum_final,
               sample, epsilon, any_level, record):
    """One task: episodes first..first+episodes of one agent. Returns (first, results
    JSON, recording bytes or None)."""
    import tempfile

    from bge import _bge

    _ensure_ort()
    rec_bytes = None
    with tempfile.TemporaryDirectory() as td:
        rec_path = str(Path(td) / "slice.mcap") if record else None
        js = _bge.eval_episodes(level_text, level_file, policy, first, episodes, seed, model=model, sets=sets,
                                jobs=1, batch=batch, curriculum_final=curriculum_final, sample=sample,
                                epsilon=epsilon, any_level=any_level, record=rec_path)
        if rec_path:
            rec_bytes = Path(rec_path).read_bytes()
    return first, js, rec_bytes


def _slices(episodes: int, task_size: int):
    return [(s, min(task_size, episodes - s)) for s in range(0, episodes, task_size)]


def _write_atomic(path: Path, data: bytes) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_bytes(data)
    os.replace(tmp, path)


def _init_ray(address):
    import ray

    if not ray.is_initialized():
        ray.init(address=address or os.environ.get("RAY_ADDRESS") or None, log_to_driver=False,
                 include_dashboard=False, configure_logging=False)
    return ray


def _collect(futures: dict, total: int, progress: bool):
    """Waits for the tasks `futures` ({future: key}, key = (..., episodes)): returns
    ({key: (results JSON, recording bytes or None)} of the tasks that finished, interrupted).
    Ctrl-C cancels the tasks still pending."""
    import ray

    done_by_key = {}
    pending = list(futures)
    interrupted = False
    bar = None
    if progress:
        try:
            from tqdm import tqdm

            bar = tqdm(total=total, unit="episode", file=sys.stderr, dynamic_ncols=True)
        except ImportError:
            bar = None
    try:
        while pending:
            done, pending = ray.wait(pending, num_returns=1, timeout=1.0)
            for f in done:
                key = futures[f]
                _first, js, rec = ray.get(f)
                done_by_key[key] = (js, rec)
                if bar is not None:
                    bar.update(key[-1])
    except KeyboardInterrupt:
        interrupted = True
        for f in pending:
            ray.cancel(f, force=True)
    finally:
        if bar is not None:
            bar.close()
    return done_by_key, interrupted


def evaluate(level, policies, episodes: int = 100, seed: int = 0, *, task_size: int = 25, address: str | None = None,
             no_baseline: bool = False, any_level: bool = False, sample: bool = False, epsilon: float | None = None,
             curriculum_start: bool = False, batch: int | None = None, sets=(), record: str | os.PathLike | None = None,
             max_retries: int = 3, progress: bool = True) -> dict:
    """Evaluates `policies` (paths to models, "random", "expert") on `level` over `episodes`
    seeded episodes per agent on a Ray cluster (`address`; None: RAY_ADDRESS, else a local
    Ray). Returns {"text": the printed header and table, "json": the `--json` report text,
    "csv": the `--csv` text, "report": the parsed report, "interrupted": bool}."""
    from bge import _bge

    level_path = Path(level)
    if not level_path.is_file():
        raise RayEvalError(f"{level}: no such level file")
    if episodes < 1:
        raise RayEvalError(f"--episodes must be at least 1, found {episodes}")
    if task_size < 1:
        raise RayEvalError(f"--task-size must be at least 1, found {task_size}")
    level_text = level_path.read_text()
    level_file = str(level)
    sets = list(sets)
    curriculum_final = not curriculum_start
    agents = []
    # Everything checked on the driver, before any task: the engine's messages.
    _ensure_ort()
    for text, _label in _bge.eval_agents(list(policies), no_baseline):
        # The engine reads and checks the file itself (its messages), then the bytes it read
        # travel: the file is read once.
        try:
            label, identity, sha, warnings, model = _bge.eval_check(level_text, level_file, text, sets=sets,
                                                                    sample=sample, epsilon=epsilon, any_level=any_level)
        except ValueError as e:
            raise RayEvalError(str(e)) from None
        for w in warnings:
            print(f"warning: {w}", file=sys.stderr)
        agents.append(dict(text=text, model=model, label=label, identity=identity, sha=sha))

    ray = _init_ray(address)
    level_ref = ray.put(level_text)
    remote = ray.remote(num_cpus=1, max_retries=max_retries)(_run_slice)
    futures = {}
    for k, ag in enumerate(agents):
        model_ref = ray.put(ag["model"]) if ag["model"] is not None else None
        for first, n in _slices(episodes, task_size):
            f = remote.remote(level_ref, level_file, ag["text"], model_ref, first, n, seed, sets, batch,
                              curriculum_final, sample, epsilon, any_level, record is not None)
            futures[f] = (k, first, n)
    done, interrupted = _collect(futures, episodes * len(agents), progress)
    results = [[] for _ in agents]
    recordings = []
    for (k, first, _n), (js, rec) in sorted(done.items()):
        results[k].extend(json.loads(js))
        if rec is not None:
            recordings.append((k, first, rec))
    cols = [(ag["label"], ag["identity"], ag["sha"], json.dumps(results[k])) for k, ag in enumerate(agents)]
    text, report_json, csv_text = _bge.eval_report(level_text, level_file, seed, episodes, cols, sets=sets,
                                                   curriculum_final=curriculum_final)
    if record is not None:
        out = Path(record)
        out.mkdir(parents=True, exist_ok=True)
        stem = level_path.stem
        for k, first, data in sorted(recordings, key=lambda r: (r[0], r[1])):
            _write_atomic(out / f"{stem}-{agents[k]['label']}-{first:07d}.mcap", data)
    return {"text": text, "json": report_json, "csv": csv_text, "report": json.loads(report_json),
            "interrupted": interrupted, "tasks": len(futures)}


def suite(policies, *, quick: bool = False, only=(), levels: str | os.PathLike = "levels", task_size: int = 25,
          address: str | None = None, max_retries: int = 3, report: str | os.PathLike | None = None,
          progress: bool = True) -> dict:
    """`bge suite --policy P... [--quick] [--only NAME...]` on a Ray cluster (`address`;
    None: RAY_ADDRESS, else a local Ray). Returns {"text": the printed table (header, table,
    notes), "json": the `--json` report text, "report": the parsed report, "tasks": the
    number of tasks}; `report` writes `--report DIR` (Markdown, JSON and the charts). The
    tables and files are made by the engine's suite code from the cells' merged episodes."""
    from bge import _bge

    if task_size < 1:
        raise RayEvalError(f"--task-size must be at least 1, found {task_size}")
    if not policies:
        raise RayEvalError("give at least one --policy")
    _ensure_ort()
    try:
        plan_json, level_texts, models = _bge.suite_plan(list(policies), quick, list(only), str(levels))
    except ValueError as e:
        raise RayEvalError(str(e)) from None
    plan = json.loads(plan_json)
    ray = _init_ray(address)
    remote = ray.remote(num_cpus=1, max_retries=max_retries)(_run_slice)
    model_refs = [ray.put(m) if m is not None else None for _policy, m in models]
    episodes = plan["episodes"]
    futures = {}
    played = 0
    for r, (row, text) in enumerate(zip(plan["rows"], level_texts)):
        level_ref = ray.put(text)
        for k, cell in enumerate(row["cells"]):
            if cell["status"] != "play":
                continue
            played += 1
            for first, n in _slices(episodes, task_size):
                # As bge suite plays a cell: greedy, the curriculum's final stage, the contract
                # checked against this level's config only (any level), the default batch.
                f = remote.remote(level_ref, row["level_file"], cell["policy"], model_refs[k], first, n, plan["seed"],
                                  row["set"], None, True, False, None, True, False)
                futures[f] = (r, k, first, n)
    done, interrupted = _collect(futures, episodes * played, progress)
    if interrupted:
        raise KeyboardInterrupt
    results = [[None] * len(row["cells"]) for row in plan["rows"]]
    for (r, k, first, _n), (js, _rec) in sorted(done.items()):
        results[r][k] = (results[r][k] or []) + json.loads(js)
    cells = [[json.dumps(c) if c is not None else None for c in row] for row in results]
    text, report_json = _bge.suite_report(plan_json, cells, str(report) if report is not None else None)
    return {"text": text, "json": report_json, "report": json.loads(report_json), "tasks": len(futures)}


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="python -m bge.ray", description=__doc__.split("\n\n")[0])
    sub = ap.add_subparsers(dest="command", required=True)
    e = sub.add_parser("eval", help="bge eval on a Ray cluster")
    e.add_argument("level", help="the level file")
    e.add_argument("--policy", action="append", default=[], help="a model, random or expert (repeatable)")
    e.add_argument("--episodes", type=int, default=100)
    e.add_argument("--seed", type=int, default=0)
    e.add_argument("--task-size", type=int, default=25, help="episodes per Ray task (default 25)")
    e.add_argument("--address", default=None, help="the cluster (default: RAY_ADDRESS, else a local Ray)")
    e.add_argument("--batch", type=int, default=None, help="environments stepped together in a task")
    e.add_argument("--no-baseline", action="store_true")
    e.add_argument("--any-level", action="store_true")
    e.add_argument("--sample", action="store_true")
    e.add_argument("--epsilon", type=float, default=None)
    e.add_argument("--curriculum-start", action="store_true")
    e.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    e.add_argument("--json", type=Path, default=None)
    e.add_argument("--csv", type=Path, default=None)
    e.add_argument("--record", type=Path, default=None, metavar="DIR", help="one MCAP per task into DIR")
    e.add_argument("--max-retries", type=int, default=3, help="Ray's retries of a task whose worker died")
    s = sub.add_parser("suite", help="bge suite on a Ray cluster")
    s.add_argument("--policy", action="append", default=[], help="a model, random or expert (repeatable)")
    s.add_argument("--quick", action="store_true", help="the protocol's quick episode count (not the protocol)")
    s.add_argument("--only", action="append", default=[], metavar="NAME", help="only this experiment (repeatable)")
    s.add_argument("--levels", type=Path, default=Path("levels"), help="the folder of the suite's level files")
    s.add_argument("--task-size", type=int, default=25, help="episodes per Ray task (default 25)")
    s.add_argument("--address", default=None, help="the cluster (default: RAY_ADDRESS, else a local Ray)")
    s.add_argument("--json", type=Path, default=None)
    s.add_argument("--report", type=Path, default=None, metavar="DIR", help="report.md, report.json and the charts")
    s.add_argument("--max-retries", type=int, default=3, help="Ray's retries of a task whose worker died")
    return ap


def _table_stream():
    """Points file descriptor 1 at standard error for the rest of the process and returns a
    text stream on the original standard output: the table alone goes there, whatever Ray,
    its C++ core or a child process writes to fd 1."""
    sys.stdout.flush()
    table = os.fdopen(os.dup(1), "w", encoding="utf-8", closefd=True)
    os.dup2(2, 1)
    return table


def main(argv=None) -> int:
    a = build_parser().parse_args(argv)
    table = _table_stream()
    try:
        return _main(a, table)
    finally:
        table.flush()


def _main(a, table) -> int:
    t0 = time.time()
    if a.command == "suite":
        try:
            r = suite(a.policy, quick=a.quick, only=a.only, levels=a.levels, task_size=a.task_size,
                      address=a.address, max_retries=a.max_retries, report=a.report)
        except (RayEvalError, RuntimeError, ValueError) as e:
            print(f"bge.ray: error: {e}", file=sys.stderr)
            return 1
        except KeyboardInterrupt:
            print("bge.ray: interrupted: no table (a suite's cells are reported complete or not at all)", file=sys.stderr)
            return EXIT_INTERRUPTED
        print(r["text"], end="", file=table)
        if a.json is not None:
            _write_atomic(a.json, r["json"].encode())
        print(f"{r['tasks']} tasks in {time.time() - t0:.1f} s", file=sys.stderr)
        return 0
    try:
        r = evaluate(a.level, a.policy, a.episodes, a.seed, task_size=a.task_size, address=a.address,
                     no_baseline=a.no_baseline, any_level=a.any_level, sample=a.sample, epsilon=a.epsilon,
                     curriculum_start=a.curriculum_start, batch=a.batch, sets=a.set, record=a.record,
                     max_retries=a.max_retries)
    except RayEvalError as e:
        print(f"bge.ray: error: {e}", file=sys.stderr)
        return 1
    except RuntimeError as e:  # a task that failed for good, with the engine's message
        print(f"bge.ray: error: {e}", file=sys.stderr)
        return 1
    print(r["text"], end="", file=table)
    if a.json is not None:
        _write_atomic(a.json, r["json"].encode())
    if a.csv is not None:
        _write_atomic(a.csv, r["csv"].encode())
    print(f"{r['tasks']} tasks in {time.time() - t0:.1f} s", file=sys.stderr)
    return EXIT_INTERRUPTED if r["interrupted"] else 0


if __name__ == "__main__":
    sys.exit(main())
