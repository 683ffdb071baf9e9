"""``deftrack batch``: estimate (and segment) many logs, over a parameter grid, into one table.

The pieces, each usable on its own:

* :func:`expand_paths` turns files, folders (searched recursively) and glob patterns into logs;
* :func:`parse_sets` / :func:`parameter_grid` turn ``--set key=v1,v2`` options into the cartesian
  grid of configuration overrides;
* :func:`run_task` runs one (log, parameter combination) and returns one flat row; it never raises
  for a user-facing problem (the row carries ``status="error"`` and the one-sentence message);
* :func:`run_batch` runs every task in-process, on local processes or on an existing Dask
  distributed cluster, and writes the table atomically.

Every row is computed by :func:`deftrack_cli.analysis.estimate_run` (and
:func:`deftrack_cli.segment.segment_run`), the same functions as ``deftrack estimate`` and
``deftrack segment``, so batch rows equal their summaries exactly.
"""

from __future__ import annotations

import contextlib
import itertools
import json
import math
import os
import time
import tomllib
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from deftrack_cli.config import Config, load_config
from deftrack_cli.errors import ConfigError, DeftrackError, LogError, OutputError
from deftrack_cli.io.base import ReadOptions
from deftrack_cli.model import PHASE_LABELS

if TYPE_CHECKING:
    import pandas as pd

LOG_SUFFIXES = (".mcap", ".bag", ".csv")
OUT_SUFFIXES = (".parquet", ".csv")
BASE_COLUMNS = ("path", "status", "error", "format", "duration_s", "preset")
GLOB_CHARS = frozenset("*?[")
SHOWN_ROWS = 30  # rows of the stdout table; the file has them all


# --------------------------------------------------------------------------- paths


def expand_paths(items: Iterable[str | Path], exclude: Iterable[str | Path] = ()) -> list[Path]:
    """Logs named by files, folders and glob patterns, in a stable order, without duplicates.

    A folder is searched recursively for ``*.mcap``, ``*.bag`` and ``*.csv`` files and for ROS 2
    bag folders (folders holding ``metadata.yaml``, taken whole and not descended into).  Hidden
    files and folders (``.name``, e.g. unfinished atomic outputs) are skipped.  A file named
    directly or matched by a pattern is taken whatever its extension.  ``exclude`` removes paths
    such as the batch's own output file.

    Raises
    ------
    LogError : a path that does not exist, a pattern that matches nothing, or no log at all.
    """
    skip = {Path(p).resolve() for p in exclude}
    found: list[Path] = []
    for item in items:
        text = str(item)
        path = Path(text)
        if path.exists():
            found.extend(_logs_in(path, explicit=True))
        elif GLOB_CHARS & set(text):
            import glob

            matches = sorted(glob.glob(text, recursive=True))
            if not matches:
                raise LogError(f"{text}: no file or folder matches this pattern")
            for match in matches:
                if not Path(match).name.startswith("."):
                    found.extend(_logs_in(Path(match), explicit=True))
        else:
            raise LogError(f"{text}: no such file or folder")
    out: list[Path] = []
    seen: set[Path] = set()
    for path in found:
        key = path.resolve()
        if key not in seen and key not in skip:
            seen.add(key)
            out.append(path)
    if not out:
        names = ", ".join(str(i) for i in items) or "(none)"
        raise LogError(f"{names}: no logs found (*.mcap, *.bag, *.csv files or ROS 2 bag folders); "
                       "pass log files, folders or glob patterns")
    return out


def _logs_in(path: Path, *, explicit: bool) -> list[Path]:
    if not path.is_dir():
        return [path] if explicit or path.suffix.lower() in LOG_SUFFIXES else []
    if (path / "metadata.yaml").is_file():
        return [path]
    logs: list[Path] = []
    for root, dirnames, filenames in os.walk(path):
        here = Path(root)
        dirnames.sort()
        keep: list[str] = []
        for name in dirnames:
            if name.startswith("."):
                continue
            if (here / name / "metadata.yaml").is_file():
                logs.append(here / name)  # a ROS 2 bag: the folder is the log, its files are storage
            else:
                keep.append(name)
        dirnames[:] = keep
        logs.extend(here / f for f in sorted(filenames)
                    if not f.startswith(".") and Path(f).suffix.lower() in LOG_SUFFIXES)
    # os.walk lists a folder's files after its sub-bags were appended; sort for a stable order
    return sorted(logs)


# --------------------------------------------------------------------------- parameter grid


def split_top_level(text: str) -> list[str]:
    """Split on commas outside brackets, braces and quotes: ``'[1,2],3'`` -> ``['[1,2]', '3']``.

    Raises
    ------
    ConfigError : unbalanced brackets or quotes.
    """
    parts: list[str] = []
    depth, quote, start = 0, "", 0
    for i, char in enumerate(text):
        if quote:
            if char == quote:
                quote = ""
        elif char in "\"'":
            quote = char
        elif char in "[{":
            depth += 1
        elif char in "]}":
            depth -= 1
            if depth < 0:
                raise ConfigError(f"--set value {text!r}: a closing {char!r} without its opening bracket")
        elif char == "," and depth == 0:
            parts.append(text[start:i])
            start = i + 1
    if depth or quote:
        raise ConfigError(f"--set value {text!r}: unbalanced brackets or quotes")
    parts.append(text[start:])
    return parts


def parse_value(text: str) -> Any:
    """One ``--set`` value in TOML syntax (``1e6``, ``true``, ``[0.1, 4e6, 1, 10]``, ``"z"``); other
    text is taken as a bare string (``xyz``)."""
    text = text.strip()
    try:
        return tomllib.loads(f"value = {text}")["value"]
    except tomllib.TOMLDecodeError:
        if text[:1] in "[{\"'":
            raise ConfigError(f"--set value {text!r} is not valid TOML; write lists like [0.1, 4e6, 1, 10] "
                              "and strings like \"z\"") from None
        return text


def parse_sets(items: Sequence[str]) -> dict[str, list[Any]]:
    """``["observer.force_variance_n2=0.01,0.04", ...]`` -> ``{"observer.force_variance_n2": [0.01, 0.04]}``.

    Raises
    ------
    ConfigError : an item without ``=``, an empty value, or a key given twice.
    """
    sweep: dict[str, list[Any]] = {}
    for item in items:
        key, sep, text = item.partition("=")
        key = key.strip()
        if not sep or not key or not text.strip():
            raise ConfigError(f"--set {item!r}: expected key=value[,value...], e.g. "
                              "observer.force_variance_n2=0.01,0.04")
        if key in sweep:
            raise ConfigError(f"--set {key} is given twice; list all its values in one --set {key}=v1,v2")
        pieces = split_top_level(text)
        if any(not p.strip() for p in pieces):
            raise ConfigError(f"--set {item!r}: an empty value between commas")
        sweep[key] = [parse_value(p) for p in pieces]
    return sweep


def parameter_grid(sweep: Mapping[str, Sequence[Any]]) -> list[dict[str, Any]]:
    """Cartesian product of the sweep, first key slowest; ``[{}]`` for no sweep."""
    keys = list(sweep)
    return [dict(zip(keys, combo, strict=True)) for combo in itertools.product(*(sweep[k] for k in keys))]


def _lookup(config: Mapping[str, Any], dotted: str) -> Any:
    value: Any = config
    for part in dotted.split("."):
        value = value[part]
    return value


# --------------------------------------------------------------------------- one task


@dataclass(frozen=True)
class Task:
    """One (log, parameter combination): everything a worker needs, picklable, no file but the log.

    ``config`` is the effective configuration (resolved once by the caller, so that remote workers
    need no access to the configuration file); ``params`` the swept values as the configuration
    holds them.
    """

    index: int
    path: str
    params: tuple[tuple[str, Any], ...]
    config: Config
    options: ReadOptions
    segment: bool = True


def _cell(value: Any) -> Any:
    """A table cell: scalars as they are, lists as JSON text (NaN -> null; one hashable cell)."""
    if isinstance(value, list | tuple):
        return json.dumps(_json_ready(value))
    return value


def _json_ready(value: Any) -> Any:
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, Mapping):
        return {str(k): _json_ready(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_json_ready(v) for v in value]
    return value


def flatten(mapping: Mapping[str, Any], prefix: str) -> dict[str, Any]:
    """Nested mapping -> ``{"prefix.a.b": value}``; lists become JSON text, ``None`` leaves are left out
    (a missing cell reads as NaN / null in the table)."""
    out: dict[str, Any] = {}
    for key, value in mapping.items():
        name = f"{prefix}.{key}"
        if isinstance(value, Mapping):
            out.update(flatten(value, name))
        elif value is not None:
            out[name] = _cell(value)
    return out


def segment_columns(result: Any) -> dict[str, Any]:
    """Columns of a :class:`~deftrack_cli.segment.SegmentResult`: phases found, count, per-phase time."""
    rows = result.rows
    out: dict[str, Any] = {
        "segment.phases_found": result.segmentation.phases_found(),
        "segment.n_intervals": len(rows),
    }
    for label in PHASE_LABELS:
        mine = [r for r in rows if r["phase"] == label]
        out[f"segment.{label}.duration_s"] = float(sum(r["duration_s"] for r in mine))
        out[f"segment.{label}.start_s"] = float(mine[0]["start_s"]) if mine else None
    out["segment.intervals"] = _cell([[r["phase"], r["start_s"], r["end_s"]] for r in rows])
    out["segment.notes"] = json.dumps(list(result.notes))
    if result.truth_agreement is not None:
        out.update(flatten(result.truth_agreement, "segment.truth_agreement"))
    return out


def _base_row(task: Task) -> dict[str, Any]:
    row: dict[str, Any] = {"path": task.path, "status": "ok", "error": None, "format": None, "duration_s": None,
                           "preset": task.config.get("preset")}
    row.update({f"param.{k}": _cell(v) for k, v in task.params})
    return row


def failed_row(task: Task, message: str, fmt: str | None = None, duration_s: float | None = None) -> dict[str, Any]:
    """The row of a task that failed: its parameters, the sentence, and the format when it can be told."""
    row = _base_row(task)
    row.update(status="error", error=message, format=fmt, duration_s=duration_s)
    if fmt is None:
        from deftrack_cli.io.sniff import sniff_format

        with contextlib.suppress(DeftrackError):  # unreadable: the error says why
            row["format"] = sniff_format(Path(task.path))
    return row


def run_task(task: Task) -> dict[str, Any]:
    """Read, estimate and (unless ``task.segment`` is false) segment one log: one flat row.

    Never raises for a problem with the log: a :class:`DeftrackError` becomes ``status="error"``
    with its sentence, any other exception (a bug) an ``error`` naming it, so that one bad log
    does not stop a batch.
    """
    from deftrack_cli.analysis import estimate_run
    from deftrack_cli.io import read_run
    from deftrack_cli.io.reading_notes import notes_that_matter

    row = _base_row(task)
    try:
        run = read_run(task.path, task.options)
        row["format"] = run.format
        row["reading_warnings"] = json.dumps(notes_that_matter(run.notes))  # listed by the report
        row["duration_s"] = (run.end_ns - run.start_ns) * 1e-9
        result = estimate_run(run, task.config)
        row.update(flatten(result.summary, "summary"))
        if task.segment:
            from deftrack_cli.segment import segment_run

            row.update(segment_columns(segment_run(run, task.config, estimate=result)))
    except DeftrackError as err:
        return failed_row(task, str(err), row["format"], row["duration_s"])
    except Exception as err:  # a bug: record it, keep the batch going, say how to get the traceback
        return failed_row(task, f"{task.path}: internal error {type(err).__name__}: {err} (a bug; "
                                f"`deftrack estimate {task.path}` shows the traceback)", row["format"],
                          row["duration_s"])
    return row


# --------------------------------------------------------------------------- many tasks


@dataclass(frozen=True, eq=False)
class BatchResult:
    """What :func:`run_batch` produced: the table (one row per task, in task order) and where it went."""

    table: pd.DataFrame
    out: Path | None
    n_ok: int
    n_failed: int
    n_logs: int
    n_combinations: int
    engine: str
    wall_s: float

    def report(self) -> str:
        """Short text for stdout: one line per row (the first :data:`SHOWN_ROWS`), then the totals."""
        return format_report(self)


def default_jobs() -> int:
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not on Linux
        return max(1, os.cpu_count() or 1)


def build_tasks(paths: Sequence[Path], grid: Sequence[Mapping[str, Any]], *, config_path: str | Path | None,
                preset: str | None, options: ReadOptions, segment: bool) -> list[Task]:
    """One task per (log, combination), log-major.  Every combination's configuration is resolved here,
    so a bad key or value fails before any work with load_config's sentence."""
    configs = [load_config(config_path, preset, overrides=combo) for combo in grid]
    params = [tuple((k, _lookup(cfg, k)) for k in combo) for combo, cfg in zip(grid, configs, strict=True)]
    tasks: list[Task] = []
    for path in paths:
        for cfg, par in zip(configs, params, strict=True):
            tasks.append(Task(len(tasks), str(path.absolute()), par, cfg, options, segment))
    return tasks


Done = Callable[[Task, dict[str, Any]], None]


def _run_local(tasks: Sequence[Task], jobs: int, done: Done) -> None:
    if jobs <= 1:
        for task in tasks:
            done(task, run_task(task))
        return
    import multiprocessing
    from concurrent.futures import Future, ProcessPoolExecutor, as_completed

    # forkserver: workers fork from a clean single-threaded server, not from this process (which may
    # run threads: a Dask client, numba); deftrack's modules are imported there once
    method = "forkserver" if "forkserver" in multiprocessing.get_all_start_methods() else "spawn"
    context = multiprocessing.get_context(method)
    if method == "forkserver":
        context.set_forkserver_preload(["deftrack_cli.commands.batch", "deftrack_cli.analysis", "deftrack_cli.segment",
                                        "deftrack_cli.io"])
    pool = ProcessPoolExecutor(max_workers=jobs, mp_context=context)
    try:
        futures: dict[Future[dict[str, Any]], Task] = {pool.submit(run_task, t): t for t in tasks}
        for future in as_completed(futures):
            task = futures[future]
            try:
                row = future.result()
            except Exception as err:  # the worker process died (killed, out of memory)
                row = failed_row(task, f"{task.path}: the worker process running it failed "
                                       f"({type(err).__name__}: {err})")
            done(task, row)
    except BaseException:
        pool.shutdown(wait=False, cancel_futures=True)
        raise
    pool.shutdown(wait=True)


def _connect(dist: Any, address: str, timeout_s: float) -> Any:
    """A ``distributed.Client`` for ``address``, or one sentence within about ``timeout_s``.

    The Client is built in a helper thread: its own ``timeout`` does not cover a port that accepts
    the connection and then stays silent (not a Dask scheduler), which would hang forever.
    """
    import gc
    import threading

    box: dict[str, Any] = {}

    def connect() -> None:
        try:
            box["client"] = dist.Client(address, timeout=timeout_s, set_as_default=False)
        except Exception as err:  # reported below as one sentence
            box["error"] = f"{str(err).rstrip('.') or type(err).__name__}"

    thread = threading.Thread(target=connect, name="deftrack-dask-connect", daemon=True)
    thread.start()
    thread.join(timeout_s + 2.0)
    if thread.is_alive():
        raise ConfigError(f"the Dask scheduler at {address} did not answer within {timeout_s:g} s; check that "
                          "the address is a scheduler's (default port 8786, not the dashboard's)")
    if "error" in box:
        # a Client that failed to connect sits in a reference cycle; collect it now, while its event
        # loop still runs, rather than at exit where closing it times out with a traceback
        gc.collect()
        raise ConfigError(f"cannot reach the Dask scheduler at {address} within {timeout_s:g} s "
                          f"({box['error']}); check the address or start one with `dask scheduler`")
    return box["client"]


def _run_dask(tasks: Sequence[Task], address: str, timeout_s: float, done: Done) -> None:
    try:
        import distributed
    except ImportError:
        raise ConfigError("--scheduler needs dask.distributed; install it with `pip install "
                          "'dask[distributed]'`") from None
    dist: Any = distributed  # partly untyped
    client = _connect(dist, address, timeout_s)
    with client:
        try:
            client.wait_for_workers(1, timeout=timeout_s)
        except TimeoutError:
            raise ConfigError(f"the Dask scheduler at {address} has no workers after {timeout_s:g} s; start "
                              f"some with `dask worker {address}`") from None
        futures = client.map(run_task, list(tasks), pure=False)
        by_key = {f.key: t for f, t in zip(futures, tasks, strict=True)}
        try:
            for future in dist.as_completed(futures, loop=client.loop):
                task = by_key[future.key]
                try:
                    row = future.result()
                except Exception as err:  # the worker died or could not import deftrack
                    row = failed_row(task, f"{task.path}: the Dask worker running it failed "
                                           f"({type(err).__name__}: {err})")
                done(task, row)
        except BaseException:
            client.cancel(futures)
            raise


def rows_to_frame(rows: Sequence[Mapping[str, Any]]) -> pd.DataFrame:
    """The table: base columns, then parameters, then summary and segment columns in first-seen order."""
    import pandas as pd

    order: dict[str, None] = dict.fromkeys(BASE_COLUMNS)
    for prefix in ("param.", "summary.", "segment."):
        for row in rows:
            order.update(dict.fromkeys(k for k in row if k.startswith(prefix)))
    for row in rows:
        order.update(dict.fromkeys(row))
    table = pd.DataFrame.from_records(list(rows), columns=list(order))
    for name in table.columns:
        values = [row[name] for row in rows if row.get(name) is not None]
        kinds = {type(v) for v in values}
        if kinds == {int} and table[name].dtype != object:  # integers stay integers next to failed runs' gaps
            table[name] = table[name].astype("Int64")
        elif len(kinds - {int, float}) and len(kinds) > 1:  # mixed kinds: Parquet needs one type per column
            table[name] = [None if v is None else str(v) for v in (row.get(name) for row in rows)]
    return table


def write_table(table: pd.DataFrame, path: Path, *, force: bool = False) -> None:
    """Parquet or CSV by extension, atomically (never a half-written file)."""
    from deftrack_cli.io.atomic import atomic_output

    with atomic_output(path, force=force) as tmp:
        if path.suffix.lower() == ".parquet":
            table.to_parquet(tmp, index=False)
        else:
            table.to_csv(tmp, index=False)


def check_output(out: Path, force: bool) -> None:
    if out.suffix.lower() not in OUT_SUFFIXES:
        raise OutputError(f"{out}: unsupported output extension {out.suffix!r}; use .parquet or .csv")
    if out.exists() and not force:
        raise OutputError(f"{out}: already exists; pass --force to overwrite it")
    if not out.parent.is_dir():
        raise OutputError(f"{out}: the folder {out.parent} does not exist")


def run_batch(paths: Sequence[str | Path], out: str | Path | None = None, *, sets: Sequence[str] = (),
              config_path: str | Path | None = None, preset: str | None = None, options: ReadOptions | None = None,
              segment: bool = True, jobs: int | None = None, scheduler: str | None = None,
              scheduler_timeout_s: float = 5.0, force: bool = False, progress: bool | None = None) -> BatchResult:
    """Estimate (and segment) every log for every parameter combination; write ``out`` if given.

    Parameters
    ----------
    paths : files, folders (recursive) and glob patterns, see :func:`expand_paths`
    out : ``.parquet`` or ``.csv`` table, written atomically; checked before any work
    sets : ``--set key=v1,v2`` items; several make a cartesian grid
    config_path, preset : as for ``deftrack estimate``
    options : read options shared by every log
    segment : also segment each run into phases A-D
    jobs : local worker processes (default: the usable CPUs; 1 = in this process)
    scheduler : address of an existing Dask distributed scheduler (``tcp://host:port``); the logs must
        be readable at the same paths on its workers
    scheduler_timeout_s : how long to wait for the scheduler and for its first worker [s]
    progress : progress bar on stderr (default: when stderr is a terminal)

    Local worker processes start from a fork server, which imports the calling script's main module:
    a script calling this with ``jobs > 1`` needs the usual ``if __name__ == "__main__":`` guard.

    Raises
    ------
    LogError : no logs found.  ConfigError : a bad ``--set``, configuration, ``--jobs`` or scheduler.
    OutputError : ``out`` exists without ``force`` or has a bad extension.
    """
    from deftrack_cli.progress import Progress

    start = time.perf_counter()
    out_path = Path(out) if out is not None else None
    if out_path is not None:
        check_output(out_path, force)
    if jobs is not None and jobs < 1:
        raise ConfigError(f"--jobs must be at least 1, got {jobs}")
    if jobs is not None and scheduler is not None:
        raise ConfigError("--jobs and --scheduler cannot be combined; the Dask cluster's workers set the "
                          "parallelism")
    grid = parameter_grid(parse_sets(sets))
    logs = expand_paths(paths, exclude=[out_path] if out_path is not None else [])
    tasks = build_tasks(logs, grid, config_path=config_path, preset=preset, options=options or ReadOptions(),
                        segment=segment)
    rows: list[dict[str, Any] | None] = [None] * len(tasks)
    bar = Progress("batch", len(tasks), enabled=progress)
    n_failed = finished = 0

    def done(task: Task, row: dict[str, Any]) -> None:
        nonlocal n_failed, finished
        rows[task.index] = row
        n_failed += row["status"] != "ok"
        finished += 1
        bar.update(finished, f"{finished}/{len(tasks)} runs, {n_failed} failed")

    bar.update(0, f"0/{len(tasks)} runs")
    try:
        if scheduler is not None:
            engine = f"Dask scheduler {scheduler}"
            _run_dask(tasks, scheduler, scheduler_timeout_s, done)
        else:
            n_jobs = min(jobs or default_jobs(), len(tasks))
            engine = f"{n_jobs} local processes" if n_jobs > 1 else "this process"
            _run_local(tasks, n_jobs, done)
    finally:
        bar.close()
    complete = [r for r in rows if r is not None]
    if len(complete) != len(tasks):
        raise ValueError(f"batch: {len(tasks) - len(complete)} tasks returned no row")
    table = rows_to_frame(complete)
    if out_path is not None:
        write_table(table, out_path, force=force)
    return BatchResult(table, out_path, len(tasks) - n_failed, n_failed, len(logs), len(grid), engine,
                       time.perf_counter() - start)


# --------------------------------------------------------------------------- report


def _short_path(path: str) -> str:
    try:
        rel = os.path.relpath(path)
    except ValueError:  # another drive (Windows)
        return path
    return path if rel.startswith("..") else rel


def _stiffness(row: Mapping[str, Any]) -> str:
    """The headline stiffness of each estimated axis (median over the steady part), n/a where not identifiable."""
    parts = []
    for axis in "xyz":
        flag = row.get(f"summary.axes.{axis}.identifiable")
        if flag is None or (isinstance(flag, float) and math.isnan(flag)):
            continue  # not estimated in this run (a column other runs have)
        value = row.get(f"summary.axes.{axis}.stiffness_n_per_m")
        shown = f"{value:.1f}" if isinstance(value, float) and math.isfinite(value) else "n/a"
        parts.append(f"{axis}={shown}")
    return " ".join(parts) or "none"


def _count(n: int, noun: str) -> str:
    return f"{n} {noun}" if n == 1 else f"{n} {noun}s"


SHOWN_NOTES = 4  # reading notes per run in the report


def format_report(result: BatchResult) -> str:
    """Aligned table (log, parameters, status, phases, stiffness or the error), then totals."""
    table = result.table
    params = [c for c in table.columns if str(c).startswith("param.")]
    head = ["log", *(str(p).removeprefix("param.") for p in params), "status", "phases", "K [N/m] / error"]
    lines = [head]
    records: list[dict[str, Any]] = [{str(k): v for k, v in r.items()} for r in table.to_dict("records")]
    for row in records[:SHOWN_ROWS]:
        ok = row["status"] == "ok"
        phases = row.get("segment.phases_found")
        lines.append([_short_path(str(row["path"])), *(str(row[p]) for p in params), str(row["status"]),
                      str(phases) if ok and isinstance(phases, str) else "none",
                      _stiffness(row) if ok else str(row["error"])])
    widths = [max(len(r[i]) for r in lines) for i in range(len(head) - 1)]
    text = ["  ".join([*(c.ljust(w) for c, w in zip(r[:-1], widths, strict=True)), r[-1]]).rstrip()
            for r in lines]
    if len(records) > SHOWN_ROWS:
        text.append(f"... {len(records) - SHOWN_ROWS} more rows" + (f" in {result.out}" if result.out else ""))
    text.append("")
    combos = f" × {result.n_combinations} parameter combinations" if result.n_combinations > 1 else ""
    text.append(f"{_count(len(records), 'run')} ({_count(result.n_logs, 'log')}{combos}): {result.n_ok} ok, "
                f"{result.n_failed} failed, {result.wall_s:.1f} s on {result.engine}")
    text.append(f"written: {result.out}" if result.out is not None else "not written (no --out)")
    warned = [(str(r["path"]), json.loads(r["reading_warnings"])) for r in records
              if isinstance(r.get("reading_warnings"), str) and r["reading_warnings"] != "[]"]
    if warned:  # what the reader guessed that changes a result (the column reading_warnings has them all)
        text.append("")
        text.append(f"reading notes that change a result ({_count(len(warned), 'run')}; column reading_warnings):")
        for path, notes in warned[:SHOWN_ROWS]:
            text.append(f"  {_short_path(path)}:")
            text += [f"    - {note}" for note in notes[:SHOWN_NOTES]]
            if len(notes) > SHOWN_NOTES:
                text.append(f"    ... and {len(notes) - SHOWN_NOTES} more")
    return "\n".join(text)
