"""Accuracy sweep of the observer and contact settings on synthetic runs with known K_e(t) (a tool, not a test).

For every candidate configuration (the cartesian product of the ``--vary`` lists, on top of the
default preset) it runs ``deftrack_cli.analysis.estimate_run`` on each synthetic case and reads
``summary["truth_metrics"]``: the worst steady-state error (|mean - truth| / truth over the last
60 % of each constant-truth segment) and the worst settling time after a step (until the estimate
stays within ±5 %; "never" when it does not settle inside its segment).  The targets are issue 3's:
< 1 % and < 0.5 s.

Cases: the default spec of ``deftrack_cli.synthetic`` (steps 1000 -> 3000 -> 600, ramp -> 4500 N/m,
D_e 20 N·s/m) for each of ``--seeds``, and variants (each for ``--variant-seeds``): ``wide`` (steps
500 -> 5000 -> 500 -> 2500), ``ramps`` (800 -> ramp 4000 -> ramp 500), ``d5`` / ``d50`` (D_e
constant 5 / 50 N·s/m) and ``d5to50`` (D_e 5 -> 50 ramp, force logged on the environment).

    python benchmarks/tune_observer.py                       # the default preset, one row per case
    python benchmarks/tune_observer.py --vary 'observer.force_variance_n2=0.0225|0.05' \\
        --vary 'contact.refine_passes=1|2'                    # 4 candidates, one summary line each
    python benchmarks/tune_observer.py --vary ... --detail   # per-case rows for every candidate
    python benchmarks/tune_observer.py --true-rest           # the observer with the true rest position

Values in ``--vary`` are JSON (lists for ``process_psd``); keys are dotted like ``load_config``'s
overrides.  Runs are generated once and reused for every candidate (about 0.1 s an estimate).
"""

from __future__ import annotations

import argparse
import itertools
import json
import math
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from deftrack_cli.synthetic import SyntheticSpec

SSE_TARGET = 0.01
SETTLING_TARGET_S = 0.5

VARIANTS: dict[str, dict[str, Any]] = {
    "wide": {"stiffness_knots": ((0.0, 1000.0), (2.0, 1000.0), (2.0, 5000.0), (4.0, 5000.0), (4.0, 500.0),
                                 (6.5, 500.0), (6.5, 2500.0), (9.0, 2500.0))},
    "ramps": {"stiffness_knots": ((0.0, 800.0), (2.0, 800.0), (4.0, 4000.0), (5.5, 4000.0), (7.5, 500.0),
                                  (9.0, 500.0))},
    "d5": {"damping_knots": ((0.0, 5.0),)},
    "d50": {"damping_knots": ((0.0, 50.0),)},
    "d5to50": {"damping_knots": ((0.0, 5.0), (5.0, 5.0), (6.0, 50.0)), "force_on_environment": True},
}


@dataclass(frozen=True)
class Outcome:
    """Worst figures of one case under one candidate (relative error, seconds; inf = never settled)."""

    sse: float
    sse_truth: float
    settling_s: float
    settling_truth: float
    rest_error_m: float  # located minus true rest position along the normal's largest axis
    signed: str  # every segment's signed steady-state error, "truth:error%"
    floor: float  # the largest force-noise floor of a segment's mean (see _noise_floor)
    worst_sigma: float  # the largest |error| / floor of a segment


def _ranges(text: str) -> list[int]:
    out: list[int] = []
    for part in filter(None, text.split(",")):
        lo, _, hi = part.partition("-")
        out.extend(range(int(lo), int(hi or lo) + 1))
    return out


def _cases(seeds: list[int], variants: list[str], variant_seeds: list[int]) -> dict[str, SyntheticSpec]:
    cases = {f"default s{seed}": SyntheticSpec(seed=seed) for seed in seeds}
    for name in variants:
        for seed in variant_seeds:
            cases[f"{name} s{seed}"] = SyntheticSpec(seed=seed, **VARIANTS[name])
    return cases


def _candidates(vary: list[str]) -> list[dict[str, Any]]:
    axes: list[list[tuple[str, Any]]] = []
    for item in vary:
        key, _, values = item.partition("=")
        if not values:
            raise SystemExit(f"--vary {item!r}: expected KEY=V1|V2|...")
        axes.append([(key.strip(), json.loads(v)) for v in values.split("|")])
    return [dict(combo) for combo in itertools.product(*axes)]


def _true_rest_segments(run: Any, result: Any, overrides: dict[str, Any]) -> list[dict[str, Any]]:
    """Segment metrics of the observer run again with the TRUE rest position (first contact only).

    Separates the observer's own error from the rest-position fit's: what the filter would do if
    x_e,eq were known exactly.
    """
    from dataclasses import asdict, replace

    from deftrack_cli.config import load_config, section
    from deftrack_cli.metrics import segment_metrics, truth_at
    from deftrack_cli.model import Role
    from deftrack_cli.observer import ObserverConfig, run_observer

    rest = np.array([float(v) for v in run.metadata["deftrack.truth.rest_position_m"].split(",")])
    geometry = replace(result.geometry, rest_position_m=rest)
    contact = result.contacts[0]
    config = ObserverConfig.from_config(section(load_config(overrides=overrides), "observer"))
    pose, wrench, truth = run.pose, run.wrench, run.require(Role.TRUTH_STIFFNESS)
    observed = run_observer(pose.t_ns, pose.position_m, wrench.t_ns, wrench.force_n, geometry, config,
                            windows=[(contact.start_ns, contact.end_ns)])
    axis = geometry.axes[0]
    t_s = (pose.t_ns - run.start_ns).astype(np.float64) * 1e-9
    truth_k = truth_at(pose.t_ns, truth.t_ns, truth.values)[:, axis]
    segs = segment_metrics(t_s, observed.stiffness_n_per_m[:, axis], truth_k)
    return [asdict(seg) for seg in segs]


def _noise_floor(run: Any, axis: int, start_s: float, end_s: float) -> float:
    """Relative std of the best estimate of a constant K_e from the force samples of the last 60 %
    of [start_s, end_s], with the deformation and the rest position known exactly (least squares of
    f = K Δx: σ_K / K = σ_f / (K sqrt(Σ Δx²)) = σ_f / sqrt(Σ f²)).  No filter does better on that
    stretch; the steady-state error of a segment is its mean estimate there, so errors of 1-2 times
    this floor are noise, not bias.
    """
    from deftrack_cli.metrics import truth_at
    from deftrack_cli.model import Role

    wrench = run.wrench
    t_s = (wrench.t_ns - run.start_ns) * 1e-9
    tail = (t_s >= start_s + 0.4 * (end_s - start_s)) & (t_s < end_s)
    sigma_f = float(run.metadata["deftrack.force_noise_n"])
    rest = float(run.metadata["deftrack.truth.rest_position_m"].split(",")[axis])
    pose_t_s = (run.pose.t_ns - run.start_ns) * 1e-9
    depth = np.abs(np.interp(t_s[tail], pose_t_s, run.pose.position_m[:, axis]) - rest)
    truth = run.require(Role.TRUTH_STIFFNESS)
    stiffness = truth_at(wrench.t_ns[tail], truth.t_ns, truth.values)[:, axis]
    energy = float(np.sum((stiffness * depth) ** 2))
    return sigma_f / math.sqrt(energy) if energy > 0 else math.inf


def _evaluate(run: Any, overrides: dict[str, Any], true_rest: bool = False) -> Outcome:
    from deftrack_cli.analysis import estimate_run
    from deftrack_cli.config import load_config

    result = estimate_run(run, load_config(overrides=overrides))
    summary = result.summary
    axis = int(np.argmax(np.abs(result.geometry.normal)))
    truth = float(run.metadata["deftrack.truth.rest_position_m"].split(",")[axis])
    rest_error = 0.0 if true_rest else float(result.geometry.rest_position_m[axis]) - truth
    if true_rest:
        segs = _true_rest_segments(run, result, overrides)
    else:
        segs = (summary["truth_metrics"] or {}).get("z", {}).get("segments", [])
    sse, sse_truth, settle, settle_truth = 0.0, math.nan, 0.0, math.nan
    for i, seg in enumerate(segs):
        if seg["steady_state_error"] >= sse:
            sse, sse_truth = seg["steady_state_error"], seg["truth"]
        if i == 0:
            continue  # the first segment starts at contact, not after a step
        value = math.inf if seg["settling_time_s"] is None else seg["settling_time_s"]
        if value >= settle:
            settle, settle_truth = value, seg["truth"]
    signed = " ".join(f"{seg['truth']:.0f}:{(seg['mean_estimate'] / seg['truth'] - 1) * 100:+.2f}" for seg in segs)
    floors = [_noise_floor(run, axis, seg["start_s"], seg["end_s"]) for seg in segs]
    sigmas = [seg["steady_state_error"] / f for seg, f in zip(segs, floors, strict=True)]
    return Outcome(sse, sse_truth, settle, settle_truth, rest_error, signed, max(floors, default=math.nan),
                   max(sigmas, default=math.nan))


def _fmt_settle(value: float) -> str:
    return " never" if math.isinf(value) else f"{value:6.3f}"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", default="0-7", help="seeds of the default spec, e.g. 0-7 or 0,3,6 ('' none)")
    parser.add_argument("--variants", default=",".join(VARIANTS), help="variant names, comma separated ('' none)")
    parser.add_argument("--variant-seeds", default="0-1", help="seeds of each variant")
    parser.add_argument("--vary", action="append", default=[], help="KEY=V1|V2|... (JSON values), repeatable")
    parser.add_argument("--set", action="append", default=[], help="KEY=VALUE fixed for every candidate")
    parser.add_argument("--detail", action="store_true", help="per-case rows for every candidate")
    parser.add_argument("--true-rest", action="store_true",
                        help="run the observer with the true rest position (the observer's own error)")
    args = parser.parse_args()

    from deftrack_cli.synthetic import generate

    fixed = {k.strip(): json.loads(v) for k, _, v in (s.partition("=") for s in args.set)}
    variants = [v for v in args.variants.split(",") if v]
    cases = _cases(_ranges(args.seeds), variants, _ranges(args.variant_seeds) if variants else [])
    start = time.perf_counter()
    runs = {name: generate(spec) for name, spec in cases.items()}
    print(f"{len(runs)} synthetic runs generated in {time.perf_counter() - start:.1f} s")
    candidates = [{**fixed, **c} for c in _candidates(args.vary)]
    detail = args.detail or len(candidates) == 1
    ranking: list[tuple[tuple[int, float], int]] = []
    for number, overrides in enumerate(candidates):
        start = time.perf_counter()
        outcomes = {name: _evaluate(run, overrides, args.true_rest) for name, run in runs.items()}
        elapsed = time.perf_counter() - start
        label = json.dumps(overrides) if overrides else "(default preset)"
        if detail:
            print(f"\n#{number} {label}")
            print(f"  {'case':<14} {'worst SSE %':>11} {'at N/m':>7} {'worst settle s':>14} {'at N/m':>7} "
                  f"{'rest err um':>11} {'floor %':>7} {'err/fl':>6}  ok   signed errors %")
            for name, o in outcomes.items():
                ok = o.sse < SSE_TARGET and o.settling_s < SETTLING_TARGET_S
                print(f"  {name:<14} {o.sse * 100:11.2f} {o.sse_truth:7.0f} {_fmt_settle(o.settling_s):>14} "
                      f"{o.settling_truth:7.0f} {o.rest_error_m * 1e6:+11.1f} {o.floor * 100:7.2f} "
                      f"{o.worst_sigma:6.1f}  {'yes' if ok else 'NO ':<4} {o.signed}")
        worst_sse = max(o.sse for o in outcomes.values())
        worst_settle = max(o.settling_s for o in outcomes.values())
        fails = sum(not (o.sse < SSE_TARGET and o.settling_s < SETTLING_TARGET_S) for o in outcomes.values())
        default_sse = max((o.sse for n, o in outcomes.items() if n.startswith("default")), default=math.nan)
        default_text = "  -  " if math.isnan(default_sse) else f"{default_sse * 100:5.2f}"
        print(f"#{number:<3} fails {fails:2d}/{len(outcomes)}  worst SSE {worst_sse * 100:5.2f} % "
              f"(default spec {default_text} %)  worst settle {_fmt_settle(worst_settle)} s  "
              f"[{elapsed:4.1f} s]  {label}", flush=True)
        ranking.append(((fails, max(worst_sse / SSE_TARGET, worst_settle / SETTLING_TARGET_S)), number))
    if len(candidates) > 1:
        print("\nbest (fewest failing cases, then the worst ratio to the targets):")
        for (fails, ratio), number in sorted(ranking)[:5]:
            print(f"  #{number:<3} fails {fails}  worst/target {ratio:5.2f}  {json.dumps(candidates[number])}")


if __name__ == "__main__":
    main()
