"""The offline kernel driver on the two streams (merged inside the kernel) equals the merged-event driver."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from deftrack_cli.contact import ContactConfig, detect_contacts, locate_environment
from deftrack_cli.observer import ObserverConfig, _active_mask, merge_events, run_observer
from deftrack_cli.observer import kernel as K
from deftrack_cli.synthetic import SyntheticSpec, generate


def _setup():  # type: ignore[no-untyped-def]
    run = generate(SyntheticSpec(duration_s=3.0, seed=2))
    p, w = run.pose, run.wrench
    cfg = ContactConfig()
    contacts = detect_contacts(w.t_ns, w.force_n, cfg)
    g = locate_environment(p.t_ns, p.position_m, w.t_ns, w.force_n, contacts[0], cfg)
    return run, g, [(c.start_ns, c.end_ns) for c in contacts]


def _merged_reference(p_t, position, w_t, force, g, cfg, windows):  # type: ignore[no-untyped-def]
    """run_observer's numba result computed the pre-streams way: merge_events + run_axis_into."""
    t_all, kind, index, pose_row = merge_events(p_t, w_t)
    active = _active_mask(t_all, windows)
    out = {}
    for axis in g.axes:
        deformation = (position[np.where(kind == 0, index, 0), axis] - g.rest_position_m[axis]) * g.axis_signs[axis]
        force_env = (force[np.where(kind == 1, index, 0), axis] - g.bias_n[axis]) * (g.force_sign * g.axis_signs[axis])
        z = np.where(kind == 0, deformation, force_env)
        cols = [np.full(len(p_t), np.nan) for _ in range(7)]
        nis, codes = np.empty(len(t_all)), np.empty(len(t_all), np.int8)
        K.run_axis_into(t_all, kind, z, active, pose_row, cfg.params(axis), *cols, nis, codes)
        out[axis] = (cols, nis[kind == 0][np.isfinite(nis[kind == 0])], nis[kind == 1][np.isfinite(nis[kind == 1])],
                     [(int(t_all[i]), int(codes[i])) for i in np.flatnonzero(codes)])
    return out


@pytest.mark.parametrize("case", ["contact", "whole", "none", "two", "three_axes", "unsorted", "gaps"])
def test_streams_driver_equals_merged_driver(case: str) -> None:
    run, g, windows = _setup()
    p, w = run.pose, run.wrench
    p_t, position, w_t, force = p.t_ns, p.position_m, w.t_ns, w.force_n
    cfg = ObserverConfig(start_from_fit=False)  # params(axis): the same parameters whatever the geometry
    win = {"contact": windows, "whole": None, "none": [],
           "two": [(int(p_t[100]), int(p_t[1200])), (int(p_t[1500]), None)]}.get(case, windows)
    if case == "three_axes":
        g = replace(g, axes=(0, 1, 2))
    if case == "unsorted":
        rng = np.random.default_rng(0)
        pp, wp = rng.permutation(len(p_t)), rng.permutation(len(w_t))
        p_t, position, w_t, force = p_t[pp], position[pp], w_t[wp], force[wp]
    if case == "gaps":
        position = position.copy()
        position[::13] = np.nan
        force = force.copy()
        force[5::17, 2] = np.inf
    got = run_observer(p_t, position, w_t, force, g, cfg, windows=win, skip_saturated=False, smooth=False)
    if case == "unsorted":  # the reference needs time order; rows map back through the permutation
        op, ow = np.argsort(p_t, kind="stable"), np.argsort(w_t, kind="stable")
        ref = _merged_reference(p_t[op], position[op], w_t[ow], force[ow], g, cfg, win)
        for axis in ref:
            cols = ref[axis][0]
            for c in cols:
                c[op] = c.copy()
    else:
        ref = _merged_reference(p_t, position, w_t, force, g, cfg, win)
    names = ("deformation_m", "stiffness_n_per_m", "damping_ns_per_m", "force_n", "rest_offset_m",
             "stiffness_std_n_per_m", "damping_std_ns_per_m")
    restarts = []
    for axis, (cols, nis_p, nis_f, codes) in ref.items():
        for j, name in enumerate(names):
            expected = np.sqrt(cols[j]) if j >= 5 else cols[j]
            np.testing.assert_array_equal(getattr(got, name)[:, axis], expected)
        np.testing.assert_array_equal(got.nis_position[axis], nis_p)
        np.testing.assert_array_equal(got.nis_force[axis], nis_f)
        restarts += [(t, axis, "contact" if c == 1 else "breakdown") for t, c in codes]
    assert [(r.t_ns, r.axis, r.reason) for r in got.restarts] == sorted(restarts, key=lambda r: (r[0], r[1]))
    if case != "none":
        assert np.isfinite(got.stiffness_n_per_m[:, g.axes[0]]).sum() > 100
    for axis in set(range(3)) - set(g.axes):
        assert np.isnan(got.stiffness_n_per_m[:, axis]).all()
