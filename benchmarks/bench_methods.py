"""The estimators side by side: accuracy, convergence after a step and cost per sample (cf. T-RO 2012).

On the same simulated press logs (``deftrack simulate``, Kelvin-Voigt with stiffness steps, seeds
0..N-1) every method of ``estimate --compare`` is scored against the logged truth with the metrics
of ``estimate``: the worst steady-state error over the constant stretches and the settling time
(into ±5 % for good) after each step.  Hunt-Crossley is fitted per contact, so on a stepped profile
it can only give one value: it is scored on Hunt-Crossley presses instead (exponent and k against
the truth).  The cost per sample is measured on 1,000,000 synthetic wrench samples of one axis,
each estimator alone (the EKF on the pose and wrench events of the same run).

    python benchmarks/bench_methods.py [--seeds 3] [--duration 9] [--samples 1000000]
"""

from __future__ import annotations

import argparse
import time

import numpy as np


def _score(result: object, run: object) -> dict[str, tuple[float, float | None]]:
    """method -> (worst steady-state error, worst settling time [s]) on the z axis."""
    from deftrack_cli.metrics import segment_metrics, summary_of
    from deftrack_cli.model import Role

    table = result.table  # type: ignore[attr-defined]
    t_s = table["time_s"].to_numpy()
    truth = run.require(Role.TRUTH_STIFFNESS)  # type: ignore[attr-defined]
    idx = np.clip(np.searchsorted(truth.t_ns, table["stamp_ns"].to_numpy(), side="right") - 1, 0, len(truth) - 1)
    true_k = truth.values[idx, 2]
    out = {}
    for method, column in (("ekf", "stiffness_z_n_per_m"), ("rls", "rls_stiffness_z_n_per_m"),
                           ("window-ls", "window_ls_stiffness_z_n_per_m")):
        summary = summary_of(segment_metrics(t_s, table[column].to_numpy(), true_k))
        out[method] = (summary["max_steady_state_error"], summary["max_settling_time_s"])
    return out


def accuracy(seeds: int, duration_s: float) -> None:
    from deftrack_cli.analysis import estimate_run
    from deftrack_cli.config import load_config
    from deftrack_cli.sim.loop import SimParams, simulate

    config = load_config()
    print(f"Kelvin-Voigt press, step:1500,3000@3,1000@6, {duration_s:g} s, seeds 0-{seeds - 1}")
    print(f"  {'method':<11}{'worst steady-state error':>26}{'worst settling s':>18}")
    scores: dict[str, list[tuple[float, float | None]]] = {}
    for seed in range(seeds):
        run = simulate(SimParams(duration_s=duration_s, seed=seed, stiffness_profile="step:1500,3000@3,1000@6",
                                 config=config))
        for method, score in _score(estimate_run(run, config, compare=True), run).items():
            scores.setdefault(method, []).append(score)
    for method, values in scores.items():
        errors = [v[0] for v in values]
        settles = [v[1] for v in values]
        settle = "never" if any(s is None for s in settles) else f"{max(s for s in settles if s is not None):.3f}"
        print(f"  {method:<11}{100 * max(errors):>25.2f}%{settle:>18}")
    print(f"Hunt-Crossley press, n = 1.5, k = 200000 N/m^1.5, {duration_s:g} s, seeds 0-{seeds - 1}")
    for seed in range(seeds):
        run = simulate(SimParams(duration_s=duration_s, seed=seed, stiffness_profile="const:200000",
                                 contact_model="hunt-crossley", hc_exponent=1.5, config=config))
        result = estimate_run(run, config, compare=True)
        hc = result.summary["methods"]["hunt-crossley"]["z"]["per_contact"][0]
        # the filter's K̂ over the last 40 % of the log (its headline is "not identifiable" on such a body)
        k_series = result.table["stiffness_z_n_per_m"].to_numpy()
        slope = hc["truth"]["equivalent_stiffness_n_per_m"]
        k_ekf = float(np.nanmean(k_series[int(0.6 * len(k_series)):]))
        print(f"  seed {seed}: n {hc['exponent']:.3f} ± {hc['exponent_std']:.3f}, k {hc['k']:.4g} "
              f"({100 * (hc['k'] / 200000 - 1):+.1f} %), dF/dδ {hc['equivalent_stiffness_n_per_m']:.0f} N/m "
              f"(truth {slope:.0f}); EKF {k_ekf:.0f} N/m ({100 * (k_ekf / slope - 1):+.1f} %)")


def cost(samples: int) -> None:
    from deftrack_cli.contact import ContactGeometry
    from deftrack_cli.observer import ObserverConfig, run_observer
    from deftrack_cli.observer.hunt_crossley import fit_hunt_crossley
    from deftrack_cli.observer.least_squares import fit_kelvin_voigt
    from deftrack_cli.observer.recursive import local_rate, rls_kelvin_voigt, window_kelvin_voigt

    rng = np.random.default_rng(0)
    t_s = np.arange(samples) * 1e-3
    t_ns = np.round(t_s * 1e9).astype(np.int64)
    depth = 0.003 + 0.0005 * np.sin(2 * np.pi * 0.3 * t_s)
    k = np.where((t_s // 5) % 2 == 0, 1000.0, 3000.0)
    force = k * depth + rng.normal(0, 0.15, samples)
    measured = depth + rng.normal(0, 1e-5, samples)
    position = np.zeros((samples, 3))
    position[:, 2] = -measured
    wrench = np.zeros((samples, 3))
    wrench[:, 2] = force
    geometry = ContactGeometry(np.zeros(3), np.array([0.0, 0.0, -1.0]), (2,), np.array([1.0, 1.0, -1.0]))
    small = slice(0, 2000)
    rate = local_rate(t_ns[small], measured[small], 0.02)   # load the compiled kernels first
    rls_kelvin_voigt(t_ns[small], measured[small], rate, force[small])
    run_observer(t_ns[small], position[small], t_ns[small], wrench[small], geometry, ObserverConfig())
    fit_hunt_crossley(t_ns[small], measured[small], force[small])   # scipy's import (~1.5 s) is not the fit's cost
    timings: list[tuple[str, float]] = []

    def timed(name: str, call: object) -> object:
        start = time.perf_counter()
        out = call()  # type: ignore[operator]
        timings.append((name, time.perf_counter() - start))
        return out

    rate = timed("δ̇ (local parabola, ±20 ms)", lambda: local_rate(t_ns, measured, 0.02))
    timed("ekf (pose + wrench events)", lambda: run_observer(t_ns, position, t_ns, wrench, geometry, ObserverConfig()))
    timed("rls", lambda: rls_kelvin_voigt(t_ns, measured, rate, force))
    timed("window-ls (0.5 s)", lambda: window_kelvin_voigt(t_ns, measured, rate, force))
    timed("hunt-crossley (one fit)", lambda: fit_hunt_crossley(t_ns, measured, force))
    timed("kelvin-voigt fit (one fit)", lambda: fit_kelvin_voigt(t_ns, measured, force))
    print(f"cost per wrench sample, {samples:,} samples of one axis at 1 kHz:")
    for name, seconds in timings:
        print(f"  {name:<30}{seconds * 1e9 / samples:8.1f} ns/sample  ({seconds:.2f} s)")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=3)
    parser.add_argument("--duration", type=float, default=9.0)
    parser.add_argument("--samples", type=int, default=1_000_000)
    args = parser.parse_args()
    accuracy(args.seeds, args.duration)
    cost(args.samples)


if __name__ == "__main__":
    main()
