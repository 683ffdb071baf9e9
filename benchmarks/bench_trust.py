"""Can the stiffness be trusted?  The sweep of issue 14's "Done when", against the simulator's truth.

Cases (each run simulated once with the project's simulator and writers, cached, then estimated in
this process with ``deftrack_cli.commands.estimate.estimate_log``, as ``deftrack estimate`` does):

* ``step``: ``deftrack simulate --scenario press --duration 10 --seed S`` with
  ``--stiffness-profile step:1500,3000@5`` and ``step:600,2500@5``, seeds 0-15;
* ``sine``: the same press with ``sine:2000,500,0.5``, seeds 0-15;
* ``csv``: a 1 kHz press (``const:2000``) whose 500 Hz wrench (0.15 N noise per axis, stamped
  0.37 ms after the pose clock) is linearly interpolated to the pose stamps and written as CSV
  (``tests/sim_helpers.interpolated_wrench_press_csv``), seeds 0-19.

Per run it prints the error against the truth (worst steady-state error over the constant
segments, the mean error over the contact from 0.5 s after the estimated onset, both as
``deftrack estimate`` reports them), the least-squares floor, the rest-position error and what it
explains:

* floor: a least-squares fit of f = K δ + D δ̇ per constant-truth segment (over the same last 60 %
  that the steady-state error uses) with the TRUE rest position (δ from the measured pose, δ̇ its
  Savitzky-Golay derivative, f the measured normal force): the error of an estimator that knows
  where the surface is, i.e. the statistical floor.  For the sine profile the fit is
  f = (k0 + k1 sin ωt + k2 cos ωt) δ + D δ̇ with the true frequency over the contact from 0.5 s
  after the true onset, and the floor is that fit's mean error.
* rest err: n·(x̂_e − x_e) in µm, n the normal into the environment (here −z): positive = the
  estimated surface lies inside the environment, so δ̂ is too small and K̂ too high by about
  ε/δ̄ (printed, δ̄ the mean true deformation over the contact from 0.5 s after onset).
* onset Δs: the estimated contact onset minus the true touch (the first non-A sample of the true phase).
* id: "n/i" when ``estimate`` flags z not identifiable; warn: how many warnings it printed.
* csv: "free" = a contact that starts more than 20 ms before the tool really touches (in free
  space), "cts" the number of contacts found (the press makes one).

Then the targets (exit 1 with ``--check`` when one is missed): step profiles, worst steady-state
error ≤ 1.5 % and median ≤ 0.4 % over both profiles' runs; sine, mean error ≤ 2 % on every seed;
csv, no contact in free space and every seed's steady-state error < 1 %.

    python benchmarks/bench_trust.py [--only step|sine|csv] [--seeds 0-15] [--jobs 2]
                                     [--cache DIR] [--fresh] [--check]

Simulated logs are kept in ``--cache`` (default ``$TMPDIR/deftrack-bench-trust``), named by case,
seed and a hash of the simulator's configuration, so a rerun only re-estimates; ``--fresh``
simulates again (after a change to the simulator itself).
"""

from __future__ import annotations

import argparse
import hashlib
import json
import math
import os
import sys
import tempfile
import time
from collections.abc import Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any

TESTS = Path(__file__).resolve().parents[1] / "tests"

STEP_PROFILES = ("step:1500,3000@5", "step:600,2500@5")
SINE_PROFILE = "sine:2000,500,0.5"
CSV_PROFILE = "const:2000"
DURATION_S = 10.0
CSV_WRENCH_RATE_HZ = 500.0
CSV_WRENCH_DELAY_S = 0.37e-3  # the F/T clock's offset from the pose clock's (not a whole pose period)
FREE_SPACE_TOLERANCE_S = 0.02  # a threshold crossing this much before the true touch is in free space
ALLOWANCE_S = 0.5  # the error over the contact starts this long after onset (the paper's estimation delay)

# targets of issue 14 ("Done when")
STEP_WORST_MAX = 0.015
STEP_MEDIAN_MAX = 0.004
SINE_MEAN_MAX = 0.02
CSV_ERROR_MAX = 0.01


@dataclass(frozen=True)
class Case:
    kind: str  # "step", "sine" or "csv"
    profile: str
    seed: int

    @property
    def label(self) -> str:
        return f"{self.profile} seed {self.seed}"


def cases(only: str | None, seeds: Sequence[int] | None) -> list[Case]:
    out: list[Case] = []
    press_seeds = list(seeds) if seeds is not None else list(range(16))
    csv_seeds = list(seeds) if seeds is not None else list(range(20))
    if only in (None, "step"):
        out += [Case("step", p, s) for p in STEP_PROFILES for s in press_seeds]
    if only in (None, "sine"):
        out += [Case("sine", SINE_PROFILE, s) for s in press_seeds]
    if only in (None, "csv"):
        out += [Case("csv", CSV_PROFILE, s) for s in csv_seeds]
    return out


def _sim_config(case: Case) -> dict[str, Any]:
    from deftrack_cli.config import load_config

    config = load_config()
    if case.kind == "csv":
        config["sim"] = {**config["sim"], "wrench_rate_hz": CSV_WRENCH_RATE_HZ}
    return config


def cached_log(case: Case, cache: Path, fresh: bool) -> Path:
    """The case's simulated log in ``cache`` (simulated and written atomically when missing)."""
    config = _sim_config(case)
    digest = hashlib.sha1(json.dumps(config["sim"], sort_keys=True, default=str).encode()).hexdigest()[:8]
    slug = case.profile.replace(":", "-").replace(",", "_").replace("@", "at")
    suffix = ".csv" if case.kind == "csv" else ".mcap"
    kind = f"press_interp{CSV_WRENCH_DELAY_S * 1e6:g}us" if case.kind == "csv" else "press"
    path = cache / f"{kind}_{slug}_{DURATION_S:g}s_seed{case.seed}_{digest}{suffix}"
    if path.exists() and not fresh:
        return path
    tmp = path.with_name(f".{path.stem}.{os.getpid()}.tmp{suffix}")
    if case.kind == "csv":
        sys.path.insert(0, str(TESTS))
        from sim_helpers import interpolated_wrench_press_csv

        interpolated_wrench_press_csv(tmp, case.seed, duration_s=DURATION_S, stiffness_profile=case.profile,
                                      wrench_rate_hz=CSV_WRENCH_RATE_HZ, wrench_delay_s=CSV_WRENCH_DELAY_S)
    else:
        from deftrack_cli.io import write_run
        from deftrack_cli.sim.loop import SimParams, simulate

        run = simulate(SimParams(scenario="press", duration_s=DURATION_S, seed=case.seed,
                                 stiffness_profile=case.profile, config=config, progress=False))
        write_run(run, tmp, force=True)
    os.replace(tmp, path)
    return path


def _velocity(t_s: Any, x: Any) -> Any:
    """dx/dt [m/s] by a Savitzky-Golay derivative over ~25 ms (the raw difference of 10 µm noise at 1 kHz
    would be ±14 mm/s, and an error in the regressor biases the fit)."""
    import numpy as np
    from scipy.signal import savgol_filter

    dt = float(np.median(np.diff(t_s)))
    window = max(5, round(0.025 / dt) | 1)
    return savgol_filter(x, window, 2, deriv=1, delta=dt)


def least_squares_floor(case: Case, run: Any, onset_s: float) -> float:
    """The statistical floor of the case (see the module docstring), a relative error; NaN when undefined."""
    import numpy as np

    from deftrack_cli.metrics import constant_segments, truth_at
    from deftrack_cli.model import Role

    pose, wrench = run.pose, run.wrench
    t0 = run.start_ns
    t_s = (pose.t_ns - t0) * 1e-9
    rest_z = float(run.metadata["deftrack.truth.rest_position_z_m"])
    depth = rest_z - pose.position_m[:, 2]  # into the environment along -z
    depth_rate = _velocity(t_s, depth)
    # the force of the environment on the tool along +z, at the pose stamps (the normal force)
    force = np.interp(pose.t_ns.astype(float), wrench.t_ns.astype(float), wrench.force_n[:, 2])
    truth = run.require(Role.TRUTH_STIFFNESS)
    k_true = truth_at(pose.t_ns, truth.t_ns, truth.values)[:, 2]
    in_contact = depth > 0
    if case.kind == "sine":
        _, _, freq = (float(v) for v in case.profile.split(":", 1)[1].split(","))
        sel = in_contact & (t_s >= onset_s + ALLOWANCE_S) & np.isfinite(k_true)
        w = 2 * math.pi * freq * t_s[sel]
        d = depth[sel]
        basis = np.column_stack([d, d * np.sin(w), d * np.cos(w), depth_rate[sel]])
        coef, *_ = np.linalg.lstsq(basis, force[sel], rcond=None)
        k_fit = coef[0] + coef[1] * np.sin(w) + coef[2] * np.cos(w)
        return float(np.mean(np.abs(k_fit / k_true[sel] - 1.0)))
    worst = float("nan")
    for i0, i1 in constant_segments(t_s, k_true):
        k = float(k_true[i0])
        ts = t_s[i0:i1]
        tail = np.arange(i0, i1)[ts >= ts[0] + 0.4 * (ts[-1] - ts[0])]
        tail = tail[in_contact[tail]]
        if k <= 0 or len(tail) < 50:
            continue
        basis = np.column_stack([depth[tail], depth_rate[tail]])
        coef, *_ = np.linalg.lstsq(basis, force[tail], rcond=None)
        error = abs(float(coef[0]) / k - 1.0)
        worst = error if not worst >= error else worst
    return worst


def measure(case: Case, cache: Path, fresh: bool) -> dict[str, Any]:
    """Simulate (or reuse) and estimate one case; the numbers of one row of the report."""
    import numpy as np

    from deftrack_cli.commands.estimate import estimate_log
    from deftrack_cli.errors import DeftrackError
    from deftrack_cli.io import read_run
    from deftrack_cli.model import Role

    path = cached_log(case, cache, fresh)
    run = read_run(path)
    origin = run.start_ns
    phase = run.require(Role.TRUTH_PHASE)
    touching = np.flatnonzero(np.array([phase.labels[int(c)] != "A" for c in phase.values[:, 0]]))
    touch_s = float((phase.t_ns[touching[0]] - origin) * 1e-9) if len(touching) else float("nan")
    row: dict[str, Any] = {"kind": case.kind, "profile": case.profile, "seed": case.seed, "log": str(path),
                           "touch_s": touch_s}
    started = time.perf_counter()
    try:
        result, _ = estimate_log(path, progress=False)
    except DeftrackError as err:
        row.update(error=str(err), floor=least_squares_floor(case, run, touch_s))
        return row
    summary = result.summary
    row["estimate_s"] = time.perf_counter() - started
    contacts = summary["contacts"]
    row["onset_s"] = contacts[0]["start_s"]
    row["contacts"] = len(contacts)
    row["free_space_contact"] = any(c["start_s"] < touch_s - FREE_SPACE_TOLERANCE_S for c in contacts)
    metrics = (summary.get("truth_metrics") or {}).get("z", {})
    row["worst_steady"] = metrics.get("max_steady_state_error")
    row["mean_error"] = metrics.get("mean_relative_error")
    row["segments"] = [(s["truth"], s["steady_state_error"]) for s in metrics.get("segments", [])]
    row["warnings"] = len(result.warnings)
    row["identifiable"] = bool(summary["axes"].get("z", {}).get("identifiable", False))
    # the rest position of the contact the tool really made (not one found in free space)
    geometries = summary["contact_geometries"]
    real = [g for g in geometries if g["onset_s"] >= touch_s - FREE_SPACE_TOLERANCE_S] or geometries
    rest_z = float(real[0]["surface_position_m"][2])
    true_z = float(run.metadata["deftrack.truth.rest_position_z_m"])
    row["rest_error_m"] = true_z - rest_z  # n·(x̂_e − x_e) with n = −z
    pose = run.pose
    t_s = (pose.t_ns - origin) * 1e-9
    depth = true_z - pose.position_m[:, 2]
    held = (t_s >= row["onset_s"] + ALLOWANCE_S) & (depth > 0)
    row["mean_depth_m"] = float(np.mean(depth[held])) if held.any() else float("nan")
    row["floor"] = least_squares_floor(case, run, touch_s)
    return row


def _pct(value: Any, width: int = 7) -> str:
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return f"{'-':>{width}}"
    return f"{100 * value:{width}.2f}"


def print_row(row: dict[str, Any]) -> None:
    head = f"{row['profile']:<20}{row['seed']:>4}"
    if "error" in row:
        print(f"{head}  FAILED: {row['error']}  (floor {_pct(row['floor']).strip()} %)", flush=True)
        return
    eps = row["rest_error_m"]
    bias = eps / row["mean_depth_m"] if row["mean_depth_m"] > 0 else float("nan")
    extra = ""
    if row["kind"] == "csv":
        extra = f"  {'yes' if row['free_space_contact'] else 'no':>5}  {row['contacts']:>3}"
    print(f"{head}{_pct(row['worst_steady'], 9)}{_pct(row['mean_error'], 9)}{_pct(row['floor'], 9)}"
          f"{eps * 1e6:12.1f}{_pct(bias, 10)}{row['onset_s'] - row['touch_s']:9.3f}"
          f"{'' if row['identifiable'] else '  n/i':>5}{row['warnings']:>5}{extra}", flush=True)


def header(kind: str) -> None:
    extra = "  free  cts" if kind == "csv" else ""
    print(f"{'profile':<20}{'seed':>4}{'steady%':>9}{'mean%':>9}{'floor%':>9}{'rest µm':>12}{'ε/δ̄ %':>10}"
          f"{'onset Δs':>9}{'id':>5}{'warn':>5}{extra}")


def _median(values: list[float]) -> float:
    s = sorted(values)
    n = len(s)
    return float("nan") if not n else (s[n // 2] if n % 2 else 0.5 * (s[n // 2 - 1] + s[n // 2]))


def verdicts(rows: list[dict[str, Any]]) -> list[tuple[str, bool | None]]:
    """(summary line, target met; None for a line that only informs) per case kind present in ``rows``."""
    out: list[tuple[str, bool | None]] = []

    def worst(values: list[float]) -> float:
        return max(values) if values else float("nan")

    def ok_value(row: dict[str, Any], key: str) -> float:
        value = row.get(key)
        return float("inf") if "error" in row or value is None or not math.isfinite(value) else float(value)

    step = [r for r in rows if r["kind"] == "step"]
    if step:
        for profile in sorted({r["profile"] for r in step}):
            errs = [ok_value(r, "worst_steady") for r in step if r["profile"] == profile]
            floors = [r["floor"] for r in step if r["profile"] == profile and math.isfinite(r["floor"])]
            rests = [abs(r["rest_error_m"]) * 1e6 for r in step if r["profile"] == profile and "error" not in r]
            out.append((f"{profile}: worst steady {_pct(worst(errs)).strip()} %, median "
                        f"{_pct(_median(errs)).strip()} % over {len(errs)} seeds (floor worst "
                        f"{_pct(worst(floors)).strip()} %, median {_pct(_median(floors)).strip()} %); |rest error| "
                        f"median {_median(rests):.1f} µm, worst {worst(rests):.1f} µm", None))
        errs = [ok_value(r, "worst_steady") for r in step]
        met = worst(errs) <= STEP_WORST_MAX and _median(errs) <= STEP_MEDIAN_MAX
        out.append((f"step profiles: worst steady-state error {_pct(worst(errs)).strip()} % (target ≤ "
                    f"{100 * STEP_WORST_MAX:g} %), median {_pct(_median(errs)).strip()} % (target ≤ "
                    f"{100 * STEP_MEDIAN_MAX:g} %) over {len(errs)} runs", met))
    sine = [r for r in rows if r["kind"] == "sine"]
    if sine:
        errs = [ok_value(r, "mean_error") for r in sine]
        floors = [r["floor"] for r in sine if math.isfinite(r["floor"])]
        missed = sum(e > SINE_MEAN_MAX for e in errs)
        out.append((f"sine: mean error over the contact {_pct(min(errs)).strip()}-{_pct(worst(errs)).strip()} %, "
                    f"median {_pct(_median(errs)).strip()} % (target ≤ {100 * SINE_MEAN_MAX:g} % on every seed: "
                    f"{missed} of {len(errs)} miss; floor median {_pct(_median(floors)).strip()} %)", missed == 0))
    csv = [r for r in rows if r["kind"] == "csv"]
    if csv:
        errs = [ok_value(r, "worst_steady") for r in csv]
        free = sum(bool(r.get("free_space_contact", False)) for r in csv)
        failed = sum("error" in r for r in csv)
        missed = sum(e >= CSV_ERROR_MAX for e in errs)
        out.append((f"csv (wrench interpolated to the pose): contact in free space in {free} of {len(csv)} seeds "
                    f"(target 0), {failed} failed, stiffness error worst {_pct(worst(errs)).strip()} %, median "
                    f"{_pct(_median(errs)).strip()} % ({missed} seeds ≥ {100 * CSV_ERROR_MAX:g} %, target none)",
                    free == 0 and missed == 0))
    return out


def _seeds(text: str) -> list[int]:
    out: list[int] = []
    for part in text.split(","):
        first, _, last = part.partition("-")
        out += list(range(int(first), int(last or first) + 1))
    return out


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    parser.add_argument("--only", choices=("step", "sine", "csv"), help="one kind of case")
    parser.add_argument("--seeds", type=_seeds, help="seeds, e.g. 0-15 or 3,15 (default 0-15, csv 0-19)")
    parser.add_argument("--jobs", type=int, default=1, help="processes (the machine is shared: at most 2)")
    parser.add_argument("--cache", type=Path, default=Path(tempfile.gettempdir()) / "deftrack-bench-trust",
                        help="folder of the simulated logs")
    parser.add_argument("--fresh", action="store_true", help="simulate again even when cached")
    parser.add_argument("--json", type=Path, help="also write every row as JSON here")
    parser.add_argument("--check", action="store_true", help="exit 1 when a target is missed")
    args = parser.parse_args(argv)
    args.cache.mkdir(parents=True, exist_ok=True)
    todo = cases(args.only, args.seeds)
    print(f"{len(todo)} runs, logs in {args.cache}", flush=True)
    started = time.perf_counter()
    rows: list[dict[str, Any]] = []
    shown_kind = ""

    def show(row: dict[str, Any]) -> None:
        nonlocal shown_kind
        if row["kind"] != shown_kind:
            shown_kind = row["kind"]
            print()
            header(shown_kind)
        print_row(row)
        rows.append(row)

    if args.jobs <= 1:
        for case in todo:
            show(measure(case, args.cache, args.fresh))
    else:
        with ProcessPoolExecutor(max_workers=args.jobs) as pool:
            for row in pool.map(measure, todo, [args.cache] * len(todo), [args.fresh] * len(todo)):
                show(row)
    print(f"\nsummary ({time.perf_counter() - started:.0f} s):")
    results = verdicts(rows)
    for line, met in results:
        print({None: "     ", True: "ok   ", False: "MISS "}[met] + line)
    if args.json is not None:
        args.json.write_text(json.dumps(rows, indent=1, default=str), encoding="utf-8")
    return 1 if args.check and any(met is False for _, met in results) else 0


if __name__ == "__main__":
    sys.exit(main())
