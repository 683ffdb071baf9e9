"""``deftrack estimate`` as a library call: read a log, run :func:`deftrack_cli.analysis.estimate_run`,
write the table and summary atomically, and render the short summary table."""

from __future__ import annotations

import json
import math
from collections.abc import Callable, Iterable, Mapping, Sequence
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

from deftrack_cli.analysis import ANALYSIS_STAGES, EstimateResult, estimate_run
from deftrack_cli.control import ControlOverrides
from deftrack_cli.errors import OutputError
from deftrack_cli.io.base import LogPath, ReadOptions
from deftrack_cli.viz.sinks import ResultSinks, sink_session

TABLE_SUFFIXES = (".csv", ".parquet")


STDOUT = "-"  # --summary - writes the summary to stdout (the text table then goes to stderr)


def is_stdout(path: str | Path | None) -> bool:
    """Whether an output path asks for stdout (``-``)."""
    return path is not None and str(path) == STDOUT


def check_output_paths(paths: Iterable[tuple[str | Path | None, Sequence[str]]], *, force: bool = False) -> None:
    """Refuse bad output paths before any work: unknown extension, or an existing file without ``force``."""
    for path, allowed in paths:
        if path is None or is_stdout(path):
            continue
        path = Path(path)
        if path.suffix.lower() not in allowed:
            raise OutputError(f"{path}: unsupported output extension {path.suffix!r}; use {' or '.join(allowed)}")
        if path.exists() and not force:
            raise OutputError(f"{path}: already exists; pass --force to overwrite it")


def estimate_log(log: LogPath, options: ReadOptions | None = None, *, config_path: str | Path | None = None,
                 preset: str | None = None, normal: str | None = None, control: ControlOverrides | None = None,
                 out: str | Path | None = None, summary_path: str | Path | None = None, force: bool = False,
                 progress: bool | None = None, warn: Callable[[str], None] | None = None,
                 sinks: ResultSinks | None = None, overrides: Mapping[str, Any] | None = None,
                 method: str = "ekf", compare: bool = False) -> tuple[EstimateResult, str]:
    """Run ``estimate`` on a file; returns the result and the text table for stdout.

    Outputs are checked before any work (bad extension, existing file without ``force``, unreachable
    viewer) and written atomically; ``summary_path`` ``-`` writes nothing (the caller prints
    :func:`summary_json` of the result).  Warnings go to ``warn`` (stderr in the CLI), the reader's
    notes that change the result among them.  ``control``: the control law's values from the
    command line.  ``sinks``: Rerun recording / viewer and Fig. 8 plot of the result.  ``overrides``:
    dotted configuration keys (``{"contact.force_bias_n": [0, 0, 0]}``) applied over the file and preset.
    ``method``: the estimator reported (``ekf``, ``rls``, ``window-ls``, ``hunt-crossley``); ``compare``:
    all of them side by side.
    """
    from deftrack_cli.commands.reading import read_warmed
    from deftrack_cli.config import load_config
    from deftrack_cli.contact import parse_normal
    from deftrack_cli.io.reading_notes import notes_that_matter
    from deftrack_cli.progress import StageBar

    check_output_paths(((out, TABLE_SUFFIXES), (summary_path, (".json",))), force=force)
    config = load_config(config_path, preset, overrides)
    from deftrack_cli.methods import parse_methods

    parse_methods(method, compare)  # a bad name fails before the log is read
    normal_vec = parse_normal(normal) if normal is not None else None
    with StageBar("estimate", {**ANALYSIS_STAGES, "write": 1.0}, enabled=progress) as bar, \
            sink_session(sinks, force=force, warn=warn) as session:
        with bar.reading():
            run = read_warmed(log, options or ReadOptions())
        told = notes_that_matter(run.notes)  # now: they may explain an error of the analysis
        for message in told:
            if warn is not None:
                warn(message)
        result = estimate_run(run, config, normal=normal_vec, control=control, stage=bar.stage, method=method,
                              compare=compare)
        bar.stage("write", "writing")
        if out is not None:
            write_table(result, Path(out), force=force)
        if summary_path is not None and not is_stdout(summary_path):
            write_summary(result.summary, Path(summary_path), force=force)
        if session is not None:
            session.send(run, result)
    for message in result.warnings:
        if warn is not None and message not in told:  # the reader's warnings lead result.warnings too
            warn(message)
    text = format_summary(result.summary)
    if session is not None and session.lines:
        text += "\n\n" + "\n".join(session.lines)
    return result, text


TABLE_ROWS_PER_GROUP = 1 << 18


def write_table(result: EstimateResult, path: Path, *, force: bool = False) -> None:
    """The per-pose-sample table as CSV or Parquet, atomically (Arrow writers: fast, exact floats).

    Made from the result's columns (:attr:`EstimateResult.columns`) straight into Arrow (no DataFrame),
    in blocks of :data:`TABLE_ROWS_PER_GROUP` rows (one Parquet row group each), so an hour at 1 kHz
    never has a second, Arrow copy of the whole table in memory.  The phase column is a dictionary of
    the phase labels (a categorical column when read back with pandas); only it is dictionary-encoded
    in Parquet: the float columns hardly repeat, and trying a dictionary on them first doubled the
    Parquet writing time.
    """
    import pyarrow as pa

    from deftrack_cli.io import trim_heap
    from deftrack_cli.io.arrow_columns import labelled, numbers
    from deftrack_cli.io.atomic import atomic_output
    from deftrack_cli.model import PHASE_LABELS

    trim_heap()  # the analysis' freed temporaries (~0.3 GB on an hour at 1 kHz) go back before the blocks come
    columns = result.columns
    names = list(columns)
    rows = len(columns[names[0]])
    labels = [*PHASE_LABELS, ""]

    def block(start: int) -> Any:
        arrays = []
        for name in names:
            values = columns[name][start:start + TABLE_ROWS_PER_GROUP]
            arrays.append(labelled(values, labels) if name == "phase"
                          else numbers(values, nan_as_null=True))  # NaN: a null (an empty CSV field)
        return pa.Table.from_arrays(arrays, names=names)

    starts = range(0, max(rows, 1), TABLE_ROWS_PER_GROUP)
    with atomic_output(path, force=force) as tmp:
        if path.suffix.lower() == ".parquet":
            import pyarrow.parquet as pq

            first = block(0)
            with pq.ParquetWriter(tmp, first.schema, use_dictionary=["phase"]) as writer, \
                    ThreadPoolExecutor(max_workers=1) as pool:
                # Arrow encodes, compresses and writes a block without the GIL: meanwhile this thread makes the next
                writing = pool.submit(writer.write_table, first)
                for start in starts[1:]:
                    following = block(start)
                    writing.result()
                    writing = pool.submit(writer.write_table, following)
                writing.result()
        else:
            import pyarrow.csv as pacsv

            def text(start: int) -> Any:
                """One block as CSV text (the header with the first)."""
                sink = pa.BufferOutputStream()
                pacsv.write_csv(block(start), sink, pacsv.WriteOptions(include_header=start == 0))
                return sink.getvalue()

            # formatting the numbers is most of the time, and Arrow does it without the GIL: two blocks at
            # once, written in order (at most two ahead, so an hour's text is never all in memory)
            with tmp.open("wb") as out, ThreadPoolExecutor(max_workers=2) as pool:
                pending: list[Any] = []
                for start in starts:
                    pending.append(pool.submit(text, start))
                    if len(pending) > 2:
                        out.write(pending.pop(0).result())
                for job in pending:
                    out.write(job.result())


def _clean(value: Any) -> Any:
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, Mapping):
        return {k: _clean(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_clean(v) for v in value]
    return value


def summary_json(summary: Mapping[str, Any]) -> str:
    """The summary as JSON text (NaN and infinities written as null)."""
    return json.dumps(_clean(summary), indent=2)


def write_summary(summary: Mapping[str, Any], path: Path, *, force: bool = False) -> None:
    """The summary as JSON (:func:`summary_json`), atomically."""
    from deftrack_cli.io.atomic import atomic_output

    with atomic_output(path, force=force) as tmp:
        tmp.write_text(summary_json(summary), encoding="utf-8")


def _pct(value: Any) -> Any:
    return None if value is None else 100 * value


def _num(value: Any, fmt: str) -> str:
    return "-" if value is None or (isinstance(value, float) and not math.isfinite(value)) else format(value, fmt)


def _or_word(value: Any, fmt: str, word: str, unit: str = "") -> str:
    """``value`` formatted with its unit, or a word saying why there is none (never "nan" or "-")."""
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return word
    return f"{format(value, fmt)}{unit}"


def _truth_headline(m: Mapping[str, Any]) -> str:
    worst = m["max_steady_state_error"]
    parts = [f"worst steady-state error {_or_word(_pct(worst), '.2f', 'unknown', ' %')}"
             if m["segments"] else "no stretch of constant truth to judge the steady state by"]
    if m["max_settling_time_s"] is not None:
        never = m["steps_never_settled"]
        parts.append(f"worst settling {m['max_settling_time_s']:.3f} s"
                     + (f" ({never} steps never within ±5 %)" if never else ""))
    elif m["steps_never_settled"]:
        parts.append(f"{m['steps_never_settled']} steps never within ±5 %")
    parts.append(f"lag {_or_word(m['lag_s'], '.3f', 'unknown', ' s')}")
    mean = m.get("mean_relative_error")
    if mean is not None:
        parts.append(f"mean error {100 * mean:.2f} % over the contact")
    return ", ".join(parts)


def _settling_text(seg: Mapping[str, Any], *, first: bool) -> str:
    if seg["settling_time_s"] is not None:
        return f"settled in {seg['settling_time_s']:.3f} s"
    if first or seg.get("overshoot") is None:
        return "no step before it"
    return "never within ±5 %"


def _per_axis(values: Any, scale: float, fmt: str, unit: str) -> str:
    """One number when the three axes agree, else x/y/z: ``1000 N/m`` or ``800/800/1200 N/m``."""
    shown = [format(v * scale, fmt) for v in values]
    return f"{shown[0]} {unit}" if len(set(shown)) == 1 else f"{'/'.join(shown)} {unit} (x/y/z)"


def _source(text: str) -> str:
    return "configuration [control]" if text == "config" else text.replace("log metadata deftrack.", "log metadata ")


def control_lines(ctrl: Mapping[str, Any]) -> list[str]:
    """The control law's gains with their sources and the replay against the logged command."""
    sources = ctrl["sources"]
    period = _source(sources.get("period_s", "config"))
    lines = [f"control law (eqs. 1-2) every {ctrl['period_s'] * 1e3:g} ms ({period}):",
             f"  K   = {_per_axis(ctrl['robot_stiffness_n_per_m'], 1.0, 'g', 'N/m')}  "
             f"({_source(sources['robot_stiffness_n_per_m'])})",
             f"  K_p = {_per_axis(ctrl['kp'], 1.0, 'g', '')}".rstrip()
             + f"  ({_source(sources['kp'])})",
             f"  x_d = {_per_axis(ctrl['desired_deformation_m'], 1e3, 'g', 'mm')}  "
             f"({_source(sources['desired_deformation_m'])})"]
    versus = ctrl.get("replay_vs_command")
    if versus is None:
        lines.append("replay vs logged command: the log has no commanded pose to compare with")
        return lines
    lines.append(f"replay vs logged command, tick by tick ({versus['ticks']} ticks, {'/'.join(versus['axes'])}): "
                 f"the replayed update Δx⁰ differs from the command's change over the tick by "
                 f"{_length(versus['rms_difference_m'])} RMS (the command changed by "
                 f"{_length(versus['rms_logged_change_m'])} RMS per tick)")
    stretches = versus["disagreeing_s"]
    if not stretches:
        lines.append("  they agree over the whole contact: the logged controller ran this law with these gains")
    else:
        shown = ", ".join(f"{a:.2f}-{b:.2f} s" for a, b in stretches[:4])
        more = f" and {len(stretches) - 4} more" if len(stretches) > 4 else ""
        elsewhere = versus["rms_difference_elsewhere_m"]
        lines.append(f"  they disagree {shown}{more} (the logged controller ran another law, other gains or another "
                     "estimate there)"
                     + (f"; elsewhere they differ by {_length(elsewhere)} RMS" if elsewhere is not None else ""))
    return lines


def _length(value_m: float) -> str:
    """A small length with a unit that keeps 3 significant digits readable: µm or mm."""
    return f"{value_m * 1e6:.3g} µm" if abs(value_m) < 1e-3 else f"{value_m * 1e3:.3g} mm"


def format_summary(summary: Mapping[str, Any]) -> str:
    """Short human-readable summary table."""
    lines = [f"log: {summary['source']} ({summary['format']})"]
    contacts = summary["contacts"]
    for c in contacts[:5]:
        end = "end of log" if c["end_s"] is None else f"{c['end_s']:.3f} s"
        lines.append(f"contact: {c['start_s']:.3f} s -> {end}")
    if len(contacts) > 5:
        lines.append(f"... and {len(contacts) - 5} more contacts (all in --summary)")
    surface = ", ".join(f"{v:.6f}" for v in summary["surface_position_m"])
    normal = ", ".join(f"{v:+.3f}" for v in summary["normal"])
    spread = ", ".join(f"{axis} {v * 1e6:.1f} µm" for axis, v in
                       zip("xyz", summary.get("rest_position_std_m") or [None] * 3, strict=True) if v is not None)
    lines.append(f"surface position: ({surface}) m" + (f" ± {spread}" if spread else "")
                 + f"   normal: ({normal})   {summary['force_sign_convention']}")
    bias = summary.get("force_bias_removed_n") or [0.0, 0.0, 0.0]
    if any(bias):
        removed = ", ".join(f"{axis} {v:+.3f}" for axis, v in zip("xyz", bias, strict=True))
        lines.append(f"sensor offset removed: {removed} N ({summary.get('force_bias_source') or 'free space'})")
    lines.append("")
    lines.append("stiffness: the median of K̂_e over each contact's steady part, ± its uncertainty (rest position "
                 "included)")
    lines.append(f"{'axis':<5}{'stiffness N/m':>15}{'± std':>10}{'damping N·s/m':>15}{'per contact N/m':>28}")
    for name, axis in summary["axes"].items():
        contacts = axis["per_contact"]
        estimated = [p for p in contacts if "not-estimated" not in p["checks"]]
        reported = [p for p in estimated if p["identifiable"]]
        damping = [p["damping_ns_per_m"] for p in reported if p.get("damping_ns_per_m") is not None]
        shown = [("n/a" if p["stiffness_n_per_m"] is None else f"{p['stiffness_n_per_m']:.0f}") for p in estimated[:4]]
        per = " / ".join(shown) + (f" (+{len(estimated) - len(shown)})" if len(estimated) > len(shown) else "")
        if len(reported) < len(estimated):
            codes = sorted({c for p in estimated if not p["identifiable"] for c in p["checks"]})
            per += (f"  not identifiable in {len(estimated) - len(reported)} of {len(estimated)}"
                    + (f" ({', '.join(codes)})" if codes else ""))
        value = axis.get("stiffness_n_per_m")
        lines.append(f"{name:<5}{_num(value, '.1f') if value is not None else 'n/a':>15}"
                     f"{_num(axis.get('stiffness_std_n_per_m'), '.1f') if value is not None else '':>10}"
                     f"{_num(float(sum(damping) / len(damping)), '.2f') if damping else '':>15}  {per:>26}")
        if len(estimated) == 1 and len(estimated[0].get("stretches", [])) > 1:
            parts = [f"{st['filter_median_n_per_m']:.0f} ({st['start_s']:.2f}-{st['end_s']:.2f} s)"
                     for st in estimated[0]["stretches"][:6]]
            lines.append(f"{'':<5}steady stretches: {', '.join(parts)} N/m")
    truth = summary.get("truth_metrics")
    if truth:
        lines.append("")
        lines.append("against ground truth:")
        for name, m in truth.items():
            lines.append(f"  {name}: {_truth_headline(m)}")
            for index, seg in enumerate(m["segments"]):
                lines.append(f"     {seg['start_s']:7.3f}-{seg['end_s']:7.3f} s  truth {seg['truth']:8.1f}  "
                             f"mean {_or_word(seg['mean_estimate'], '8.1f', 'no estimate')}  error "
                             f"{_or_word(_pct(seg['steady_state_error']), '.2f', 'unknown', ' %')}  "
                             f"{_settling_text(seg, first=index == 0)}")
    phases = summary.get("phases")
    if phases and phases["intervals"]:
        lines.append("")
        lines.append(f"phases ({' '.join(phases['found'])}; evidence in `deftrack segment` and --summary):")
        for iv in phases["intervals"][:12]:
            deformation = None if iv["mean_deformation_m"] is None else iv["mean_deformation_m"] * 1e3
            lines.append(f"  {iv['phase']}  {iv['start_s']:8.3f}-{iv['end_s']:8.3f} s  mean force "
                         f"{_or_word(iv['mean_normal_force_n'], '6.2f', 'unknown', ' N')}  deformation "
                         f"{_or_word(deformation, '6.3f', 'none (no contact)', ' mm')}  median stiffness "
                         f"{_or_word(iv.get('median_stiffness_n_per_m'), '7.0f', 'not estimated', ' N/m')}")
        if len(phases["intervals"]) > 12:
            lines.append(f"  ... and {len(phases['intervals']) - 12} more intervals")
    from deftrack_cli.methods import format_methods

    lines.extend(format_methods(summary))
    lines.append("")
    lines += control_lines(summary["control"])
    return "\n".join(lines)
