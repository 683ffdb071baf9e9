"""The other estimators' series (estimate --compare) in the figure and the Rerun recording."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pandas as pd
from test_viz_data import make_phases, make_run, make_table
from test_viz_rerun import read_back

from deftrack_cli.viz import rerun_view as rv
from deftrack_cli.viz.plot import plot_fig8
from deftrack_cli.viz.series import fig8_series, stream_series, table_series


def _table_with_methods() -> tuple[object, pd.DataFrame]:
    run = make_run(4.0, 1000.0)
    table = make_table(run).copy()
    k = table["stiffness_z_n_per_m"].to_numpy()
    # columns for the estimated axis only, as deftrack_cli.methods writes them
    for prefix, scale in (("rls", 1.01), ("window_ls", 0.99), ("hc", 1.1)):
        table[f"{prefix}_stiffness_z_n_per_m"] = k * scale
        table[f"{prefix}_stiffness_std_z_n_per_m"] = 5.0
        table[f"{prefix}_damping_z_ns_per_m"] = 4.0
    return run, table


def test_method_series_are_drawn_beside_the_estimate(tmp_path: Path) -> None:
    run, table = _table_with_methods()
    series = [s for s in table_series(table) if s.kind == "method"]
    assert [(s.panel, s.name) for s in series] == [
        ("stiffness", "rls"), ("damping", "rls"), ("stiffness", "window-ls"), ("damping", "window-ls"),
        ("stiffness", "hunt-crossley"), ("damping", "hunt-crossley")]
    rls = series[0]
    assert np.isnan(rls.values[:, :2]).all()
    np.testing.assert_allclose(rls.values[:, 2], table["rls_stiffness_z_n_per_m"], equal_nan=True)
    # drawn after the truth, before the EKF's estimate (on top)
    order = [s.name for s in fig8_series(run, table) if s.panel == "stiffness"]  # type: ignore[arg-type]
    assert order == ["plus_2sigma", "minus_2sigma", "truth", "rls", "window-ls", "hunt-crossley", "estimate"]
    png = plot_fig8(run, table, make_phases(run), tmp_path / "f.png")  # type: ignore[arg-type]
    assert png.stat().st_size > 10_000
    path = tmp_path / "m.rrd"
    recording = rv.open_recording("deftrack-test", path)
    rv.log_run(recording, run, table, make_phases(run))  # type: ignore[arg-type]
    rv.close_recording(recording)
    _temporal, static, _reader = read_back(path)
    names = static["/plots/stiffness/analysis"][0].column("SeriesLines:names").flatten().to_pylist()
    # after the EKF's estimate, before the ±2σ band; only the axis they estimate (z) in the legend
    assert names[3:6] == [f"z {m}" for m in ("rls", "window-ls", "hunt-crossley")]
    assert names[:3] == [f"{a} estimate" for a in "xyz"] and all("σ" in n for n in names[6:])


def test_hunt_crossley_truth_is_not_drawn_as_a_stiffness() -> None:
    run = make_run(2.0, 500.0)
    assert ("stiffness", "truth") in {(s.panel, s.name) for s in stream_series(run)}
    hc = replace(run, metadata={**run.metadata, "deftrack.contact_model": "hunt-crossley"})
    assert not {s.panel for s in stream_series(hc) if s.kind == "truth"}
