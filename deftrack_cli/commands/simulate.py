"""``deftrack simulate`` as a library call: run the closed loop (:func:`deftrack_cli.sim.loop.simulate`),
write the run with the project's writers, show it with its offline analysis, and summarise it."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from deftrack_cli.model import Role, Run
from deftrack_cli.sim.loop import SimParams, simulate, without_cyclic_gc

if TYPE_CHECKING:
    from deftrack_cli.viz.sinks import ResultSinks


def simulate_to_file(params: SimParams, out: str | Path, fmt: str | None = None, *, force: bool = False,
                     config_path: str | Path | None = None, sinks: ResultSinks | None = None,
                     warn: Callable[[str], None] | None = None) -> str:
    """Run :func:`~deftrack_cli.sim.loop.simulate`, write the run with the project's writers, return a summary text.

    ``sinks`` (:class:`deftrack_cli.viz.sinks.ResultSinks`): the simulated run with its offline
    analysis (``estimate_run``) goes to the Rerun recording / viewer and the Fig. 8 plot.

    Raises
    ------
    OutputError
        ``out`` exists and ``force`` is false, or the format cannot be told.
    """
    from deftrack_cli.config import load_config
    from deftrack_cli.io import format_for_output, write_run

    out = Path(out)
    if out.exists() and not force:  # refuse before minutes of simulation, not after
        from deftrack_cli.errors import OutputError

        raise OutputError(f"{out} already exists; pass --force to overwrite it")
    format_for_output(out, fmt)
    if params.config is None:
        from dataclasses import replace

        params = replace(params, config=load_config(config_path))
    from deftrack_cli.viz.sinks import sink_session

    # Without the cyclic collector for the whole command: the imports, numba's cache and the run make
    # millions of objects and no garbage cycles to speak of (~0.1-0.2 s of collections otherwise)
    with without_cyclic_gc(), sink_session(sinks, force=force, warn=warn) as session:
        run = simulate(params)  # (an unreachable viewer has failed in sink_session, before the run)
        write_run(run, out, fmt, force=force)
        text = summarize(run, out)
        if session is not None:
            from deftrack_cli.analysis import estimate_run
            from deftrack_cli.errors import DataError

            try:
                estimate = estimate_run(run, dict(params.config or load_config(config_path)))
            except DataError as err:
                estimate = None
                if warn is not None:
                    warn(f"{err}; showing the simulated run without an analysis")
            session.send(run, estimate)
            text += "\n" + "\n".join(session.lines)
    return text


def summarize(run: Run, out: Path | None = None) -> str:
    """A few lines about a simulated run: where it went, phases reached, final estimate vs truth."""
    phase = run.require(Role.TRUTH_PHASE)
    reached = sorted({phase.labels[int(code)] for code in np.unique(phase.values[:, 0])})
    truth = run.require(Role.TRUTH_STIFFNESS)
    lines = []
    if out is not None:
        lines.append(f"wrote {out} ({run.metadata.get('deftrack.scenario')}, {run.pose.duration_s:.1f} s, "
                     f"seed {run.metadata.get('deftrack.seed')})")
    lines.append(f"phases reached: {' '.join(reached)}")
    online = next((s for s in run.streams if s.topic == "/deftrack/sim/online_stiffness"), None)
    if online is not None and len(online):
        k_true = truth.values[np.searchsorted(truth.t_ns, online.t_ns[-1]).clip(0, len(truth) - 1)]
        est = online.values[-1]
        parts = [f"{a} {est[j]:.0f} N/m (truth {k_true[j]:.0f})" if np.isfinite(k_true[j])
                 else f"{a} {est[j]:.0f} N/m (truth n/a: not a spring contact now)"
                 for j, a in enumerate("xyz") if est[j] > 0]
        lines.append("final online stiffness estimate: " + ", ".join(parts))
    for note in run.notes[:1]:
        lines.append(note)
    return "\n".join(lines)
