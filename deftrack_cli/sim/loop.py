"""The closed loop of the paper's Fig. 2 in pybullet: ``simulate(params) -> Run``.

Per 1 ms physics step: the robot's impedance law (eqs. (4)-(5), :mod:`deftrack_cli.sim.robot`),
the environment's Kelvin-Voigt force (eq. (6)) with the profile's K_e(t), D_e(t), and the F/T
sensor (noise and bias).  Every control period (10 ms) the observer
(:class:`deftrack_cli.observer.OnlineObserver`) takes the period's pose and wrench samples in one
batch (the same result as one update per sample) and the deformation-tracking law
(:class:`deftrack_cli.control.ControlLaw`, eqs. (1)-(2)) moves the reference x⁰.  Contact is
found with :mod:`deftrack_cli.contact`, exactly as ``deftrack estimate`` finds it offline.

Everything is recorded at 1 kHz into a :class:`~deftrack_cli.model.Run` with the canonical
topics and metadata of docs/architecture.md; the same seed gives the same run.
"""

from __future__ import annotations

import gc
import math
import time
from array import array
from collections.abc import Iterator, Mapping
from contextlib import contextmanager
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from deftrack_cli.errors import ConfigError
from deftrack_cli.model import (
    PHASE_LABELS,
    POSE_COLUMNS,
    POSE_UNITS,
    VECTOR_COLUMNS,
    WRENCH_COLUMNS,
    WRENCH_UNITS,
    FloatArray,
    IntArray,
    Role,
    Run,
    Stream,
)
from deftrack_cli.sim.config import SimConfig, check_contact_model
from deftrack_cli.sim.scenarios import PHASE_A

SCENARIOS = ("press", "assembly")
START_NS = 1_700_000_000 * 1_000_000_000  # a fixed wall-clock origin: same seed, same file


@dataclass(frozen=True)
class SimParams:
    """What ``deftrack simulate`` asks for.

    scenario : "press" or "assembly"
    duration_s : simulated time [s]
    seed : random seed (rest position, noise, operator profiles use their own seeds)
    stiffness_profile, damping_profile : profile strings (None: the scenario's default from [sim])
    desired_deformation_m : x_e^d [m] (None: [sim] desired_deformation_m)
    contact_model : "kelvin-voigt" or "hunt-crossley" (None: [sim] contact_model); press only
    hc_exponent : Hunt-Crossley n (None: [sim] hc_exponent)
    config : effective configuration (None: the built-in defaults)
    gui : show the pybullet window
    progress : show a progress bar (None: when stderr is a terminal)
    """

    scenario: str = "press"
    duration_s: float = 10.0
    seed: int = 0
    stiffness_profile: str | None = None
    damping_profile: str | None = None
    desired_deformation_m: float | None = None
    contact_model: str | None = None
    hc_exponent: float | None = None
    config: Mapping[str, Any] | None = None
    gui: bool = False
    progress: bool | None = None
    profile_dir: Path | None = None
    joint_state_rate_hz: float | None = None  # None: [sim] joint_states_rate_hz


class Tracker:
    """The controller side of Fig. 2: contact detection, observer, control law, at their rates.

    It only sees what a real controller sees: the measured pose and the measured force (with
    noise and bias), as recorded.  It uses the project's own contact detector, observer and
    control law — the code ``deftrack estimate`` runs offline.
    """

    def __init__(self, config: Mapping[str, Any], cfg: SimConfig, rec: Recorder,
                 approach_direction: FloatArray, desired_deformation_m: float) -> None:
        from deftrack_cli.contact import ContactConfig
        from deftrack_cli.control import METADATA_KP, METADATA_ROBOT_STIFFNESS, ControlConfig
        from deftrack_cli.observer import ObserverConfig

        self.cfg = cfg
        self.rec = rec
        self.contact_config = ContactConfig.from_config(config.get("contact", {}))
        self.observer_config = ObserverConfig.from_config(config.get("observer", {}))
        # The law's K and K_p are the simulated robot's unless [control] sets them explicitly.
        robot = {METADATA_ROBOT_STIFFNESS: ",".join(f"{v:g}" for v in cfg.robot_stiffness_n_per_m),
                 METADATA_KP: ",".join(f"{v:g}" for v in cfg.kp)}
        self.control_config = ControlConfig.resolve(config.get("control", {}), robot, desired_deformation_m)
        self.period_steps = max(1, round(self.control_config.period_s / cfg.dt_s))
        self.approach = approach_direction / np.linalg.norm(approach_direction)
        self.mode = "approach"
        self.onset_index: int | None = None
        self.geometry: Any = None
        self.observer: Any = None
        self.law: Any = None
        self._bias = np.zeros(3)
        self._fed = 0  # first recorded step the observer has not seen yet
        self.notes: list[str] = []
        self.hold_mask = np.ones(3)
        self._hold: tuple[float, float, float] = (1.0, 1.0, 1.0)  # hold_mask as floats
        self._warm_up()

    def _warm_up(self) -> None:
        """Load what the first contact needs now, so that the real-time loop does not stall there.

        The observer's compiled kernel (with the argument types of :meth:`feed`), and whatever the
        contact detector and locator load on first use, run once on a synthetic press: 1 s of
        approach at 20 mm/s, then 1 s against a 1000 N/m spring.
        """
        from deftrack_cli.contact import ContactGeometry, detect_contacts, locate_environment
        from deftrack_cli.errors import DeftrackError
        from deftrack_cli.observer import OnlineObserver

        dummy = ContactGeometry(np.zeros(3), np.array([0.0, 0.0, -1.0]), (2,))
        observer = OnlineObserver(self.observer_config, dummy, 0)
        # int64 stamps, float64 (N, 7) poses and (N, 6) wrenches, bool rows, as the recorder has them
        observer.update_rows(np.arange(3, dtype=np.int64) * 1_000_000, np.tile([0.0, 0.0, -1e-3, 0, 0, 0, 1], (3, 1)),
                             np.tile([0.0, 0.0, 1.0, 0, 0, 0], (3, 1)), None, np.ones(3, dtype=np.bool_))
        noise = np.random.default_rng(0)  # its own generator: the run's draws stay as they are
        t_s = np.arange(2000) * 1e-3
        position = np.zeros((len(t_s), 3))
        position[:, 2] = -0.02 * np.minimum(t_s, 1.0 + 0.1 * (t_s - 1.0))
        force = noise.normal(0.0, 0.1, (len(t_s), 3))
        force[:, 2] += 1000.0 * np.maximum(0.0, -0.02 - position[:, 2])
        t_ns = (t_s * 1e9).astype(np.int64)
        try:
            intervals = detect_contacts(t_ns, force, self.contact_config)
            if intervals:
                locate_environment(t_ns, position, t_ns, force, intervals[0], self.contact_config)
        except DeftrackError:
            pass  # only a warm-up: the real contact is located from the run's own data

    # -- per control period ------------------------------------------------------------------
    def feed(self, i: int) -> None:
        """Give the observer the samples recorded up to step ``i`` (pose and force, 1 kHz).

        They go in one batch per control period (the filter's result is the same as one update per
        sample); the estimate is recorded at every control step, what the controller believes.
        """
        if self.observer is None:
            return
        rec, period = self.rec, self.period_steps
        while self._fed <= i:
            start = self._fed
            end = min(i, start + (-start) % period)  # the next control step, or i
            self.observer.update_rows(rec.t_ns, rec.pose, rec.wrench, rec.pose_valid, rec.wrench_valid, start, end + 1)
            self._fed = end + 1
            if end % period == 0:
                rec.estimate_k[end] = self.observer.stiffness_n_per_m

    def control(self, i: int) -> FloatArray | tuple[float, float, float] | None:
        """Reference update Δx⁰ (3,) [m] when a control period is due, else None."""
        if i % self.period_steps or i == 0:
            return None
        if self.mode in ("approach", "paused"):
            if self.mode == "approach":
                self._detect(i)
            return None
        force = self.rec.wrench[i, :3]
        if self.mode == "release":  # eq. (2) with f_d = 0 on every axis: let go of all contact forces
            from deftrack_cli.control import reference_update

            du: FloatArray = reference_update(np.zeros(3), -(force - self._bias), np.array(self.cfg.release_kp),
                                              self.control_config.robot_stiffness_n_per_m)
            return du
        if self.mode == "push":
            self._locate_axes(i)
            return None
        if self.mode == "seek":
            # Transient of section III: force tracking (2) with a small f_d along the approach.  The
            # controller knows its own sensor: the logged force is the force on the tool.
            from deftrack_cli.control import reference_update

            f_env = -float((force - self._bias) @ self.approach)
            du = reference_update(np.array([self.cfg.contact_force_n]), np.array([f_env]),
                                  self.control_config.kp[2:], self.control_config.robot_stiffness_n_per_m[2:])
            if i - (self.onset_index or 0) >= round(self.contact_config.fit_window_s / self.cfg.dt_s) + 20:
                self._start_tracking(i)
            out: FloatArray = float(np.asarray(du).reshape(-1)[0]) * self.approach
            return out
        stiffness = self.rec.estimate_k[i]  # the observer's K̂_e, recorded by feed(i) just before
        update = self.law.step(int(self.rec.t_ns[i]), stiffness, self.geometry.environment_force_n(force),
                               self.geometry.normal)
        if update is None:
            return None
        # three plain floats (numpy's per-call overhead on 3-vectors is most of a control tick)
        u0, u1, u2 = np.asarray(update, dtype=np.float64).tolist()
        m0, m1, m2 = self._hold
        isfinite = math.isfinite
        return (u0 * m0 if isfinite(u0) else 0.0, u1 * m1 if isfinite(u1) else 0.0,
                u2 * m2 if isfinite(u2) else 0.0)

    # -- transitions -------------------------------------------------------------------------
    def _detect(self, i: int) -> None:
        from deftrack_cli.contact import detect_contacts

        rec = self.rec
        n = i + 1
        if n * self.cfg.dt_s < self.contact_config.noise_window_s + 0.05:
            return  # the detector learns the noise floor from the free-space start
        valid = rec.wrench_valid[:n]  # the F/T samples themselves, not the values held between them
        intervals = detect_contacts(rec.t_ns[:n][valid], rec.wrench[:n, :3][valid], self.contact_config)
        if not intervals:
            return
        first = intervals[0]
        self.onset_index = int(np.searchsorted(rec.t_ns[:n], first.start_ns))
        self._interval = first
        self._bias = np.asarray(first.bias_n, dtype=np.float64)
        self.mode = "seek"
        self.notes.append(f"contact detected online: {first.evidence}")

    def _start_tracking(self, i: int) -> None:
        from deftrack_cli.contact import locate_environment
        from deftrack_cli.control import ControlLaw
        from deftrack_cli.observer import OnlineObserver

        rec = self.rec
        n = i + 1
        valid = rec.wrench_valid[:n]
        self.geometry = locate_environment(rec.t_ns[:n], rec.pose[:n, :3], rec.t_ns[:n][valid],
                                           rec.wrench[:n, :3][valid], self._interval, self.contact_config)
        self.observer = OnlineObserver(self.observer_config, self.geometry, int(self._interval.start_ns))
        self._fed = self.onset_index or 0  # catch up from the onset
        self.feed(i)
        self.law = ControlLaw(self.control_config)
        self.hold_mask = (np.abs(self.geometry.normal) >= 0.5).astype(np.float64)
        hold = self.hold_mask.tolist()
        self._hold = (hold[0], hold[1], hold[2])
        self.mode = "track"
        self.notes.extend(f"online contact location: {note}" for note in self.geometry.notes)
        rest = ", ".join(f"{v:.6f}" for v in self.geometry.rest_position_m)
        self.notes.append(f"online contact location: rest position ({rest}) m, observer started "
                          f"{(int(rec.t_ns[i]) - self._interval.start_ns) * 1e-9:.3f} s after the onset")

    def pause(self) -> None:
        """Assembly phase C: the roto-translation makes observation unreliable (section IV): hold off."""
        self.mode = "paused"
        self.observer = None

    def start_release(self, i: int) -> None:
        """Assembly phase D, first: relax every contact force (the reference follows the force)."""
        self.mode = "release"
        self._bias = np.zeros(3)

    def start_push(self, i: int) -> None:
        """Assembly phase D, then: push into the hole's wall and bottom; contact is located per axis."""
        self.mode = "push"
        self._push_start = i
        self._axis_geometry: dict[int, Any] = {}
        # per axis: the detector's bias and on threshold, and the earliest F/T sample its contact can start at
        self._watch: list[tuple[float, float]] | None = None
        self._earliest: list[int | None] = [None, None, None]
        self._seen = 0  # the steps before this one have been looked at (_earliest_onsets)

    def _earliest_onsets(self, start: int, n: int, t_wrench: IntArray, cfg: Any) -> list[int | None]:
        """Per axis, the earliest F/T sample (an index of ``t_wrench``, the samples of steps [start, n)) at which
        :func:`~deftrack_cli.contact.detect_contacts` can find a contact starting; None while there is none.

        It is the first sample above the detector's on threshold, and the contact's onset once detected (the
        caller writes it in): the detector's bias and threshold come from the same quiet stretch at every call,
        so the levels before them, and a detected onset, do not change as samples are added.  They are computed
        once here, and each call looks at the new samples only, so that a control period of the push costs a
        few samples, not a detector run over all of them.
        """
        from deftrack_cli.contact import contact_thresholds, noise_floor

        rec = self.rec
        if self._watch is None:
            quiet = rec.wrench[start:n, :3][rec.wrench_valid[start:n]]
            self._watch = []
            for a in range(3):
                force = np.zeros((len(t_wrench), 3))
                force[:, a] = quiet[:, a]
                floor = noise_floor(t_wrench, force, cfg)
                self._watch.append((floor.bias_n[a], contact_thresholds(floor, cfg)[0]))
            self._seen = start
        new = slice(self._seen, n)
        component = rec.wrench[new, :3][rec.wrench_valid[new]]
        offset = len(t_wrench) - len(component)  # the samples looked at before
        for a, (bias, on) in enumerate(self._watch):
            if self._earliest[a] is None:
                # a hair below on: the detector's |f - bias| is a 3-vector norm, this one an absolute value
                above = np.flatnonzero(np.abs(component[:, a] - bias) > on * (1.0 - 1e-9))
                if len(above):
                    self._earliest[a] = offset + int(above[0])
        self._seen = n
        return self._earliest

    def _locate_axes(self, i: int) -> None:
        """Per axis: the project's contact detector and locator on that force component alone."""
        from dataclasses import replace

        from deftrack_cli.contact import detect_contacts, locate_environment

        rec, cfg = self.rec, self.contact_config
        start = max(0, self._push_start - round(cfg.noise_window_s / self.cfg.dt_s))
        n = i + 1
        t = rec.t_ns[start:n]
        valid = rec.wrench_valid[start:n]  # the F/T samples themselves, not the values held between them
        t_wrench = t[valid]
        if not len(t_wrench):
            return
        # the detector learns the bias and noise floor from the quiet end of the release, the free space it is
        # told of (found from the force, the free space would grow with the push until the contact)
        cfg = replace(cfg, free_space_until_s=max(float(rec.t_ns[self._push_start] - t_wrench[0]) * 1e-9,
                                                  3 * self.cfg.dt_s))
        earliest = self._earliest_onsets(start, n, t_wrench, cfg)
        stride = max(1, round(len(t) / max(1, len(t_wrench))))
        fit_steps = round(cfg.fit_window_s / self.cfg.dt_s) + 20
        for a in range(3):
            # the contact is located once fit_steps follow its onset, which is not before the earliest one
            first = earliest[a]
            if a in self._axis_geometry or first is None or (len(t_wrench) - first) * stride < fit_steps:
                continue
            force = np.zeros((len(t_wrench), 3))
            force[:, a] = rec.wrench[start:n, a][valid]
            intervals = detect_contacts(t_wrench, force, cfg)
            if not intervals:
                continue
            onset = earliest[a] = int(np.searchsorted(t_wrench, intervals[0].start_ns))
            if (len(t_wrench) - onset) * stride < fit_steps:
                continue
            axis_config = replace(cfg, axes="xyz"[a])
            normal = np.zeros(3)
            normal[a] = -np.sign(np.mean(force[onset:, a]))  # into the environment: against the force on the tool
            self._axis_geometry[a] = (intervals[0], locate_environment(
                t, rec.pose[start:n, :3], t_wrench, force, intervals[0], axis_config, normal=normal))
        if len(self._axis_geometry) < 3:
            return
        from deftrack_cli.contact import ContactGeometry
        from deftrack_cli.control import ControlLaw
        from deftrack_cli.observer import OnlineObserver

        parts = [self._axis_geometry[a][1] for a in range(3)]
        rest = np.array([parts[a].rest_position_m[a] for a in range(3)])
        signs = np.array([parts[a].axis_signs[a] for a in range(3)])
        bias = np.array([parts[a].bias_n[a] for a in range(3)])
        fitted = np.array([parts[a].fitted_stiffness_n_per_m[a] for a in range(3)])
        onset_ns = max(int(self._axis_geometry[a][0].start_ns) for a in range(3))
        normal = signs / np.linalg.norm(signs)
        notes = tuple(f"{'xyz'[a]}: {note}" for a in range(3) for note in parts[a].notes)
        self.geometry = ContactGeometry(rest, normal, (0, 1, 2), signs, parts[0].force_sign, bias, onset_ns,
                                        fitted, notes)
        self.observer = OnlineObserver(self.observer_config, self.geometry, onset_ns)
        self._fed = int(np.searchsorted(rec.t_ns[:n], onset_ns))
        self.feed(i)
        from dataclasses import replace as replace_config

        self.law = ControlLaw(replace_config(self.control_config,
                                             desired_deformation_m=np.array(self.cfg.hold_deformation_m)))
        self.hold_mask = np.ones(3)
        self._hold = (1.0, 1.0, 1.0)
        self.mode = "track"
        self.notes.append("phase D: contact located per axis, rest position "
                          + ", ".join(f"{v:.6f}" for v in rest) + " m; deformation tracked on x, y, z")


class Recorder:
    """Preallocated 1 kHz arrays of everything the run writes.

    The loop writes each step's raw position and F/T sample into ``raw_position`` / ``raw_wrench``
    (through ``position_cells`` / ``wrench_cells``) and appends the rest to Python lists
    (``quaternion_rows`` … ``phase_rows``): cheap at 1 kHz, no noise added; :meth:`sync` moves the
    measured pose and wrench, noise added, into the arrays the controller reads (at every control
    step), :meth:`finish` the rest.
    """

    def __init__(self, n_steps: int, n_joints: int, dt_s: float) -> None:
        step_ns = round(dt_s * 1e9)
        self.t_ns = START_NS + step_ns * np.arange(n_steps, dtype=np.int64)
        self.pose = np.zeros((n_steps, 7))
        self.cmd = np.zeros((n_steps, 7))
        self.wrench = np.zeros((n_steps, 6))
        self.wrench_valid = np.ones(n_steps, dtype=bool)
        self.pose_valid = np.ones(n_steps, dtype=bool)  # every step has a pose sample
        self.joints = np.zeros((n_steps, 3 * n_joints))
        self.truth_k = np.zeros((n_steps, 3))
        self.truth_d = np.zeros((n_steps, 3))
        self.phase = np.zeros(n_steps)
        self.estimate_k = np.full((n_steps, 3), np.nan)
        self.n = 0
        # the measured rows read at every control tick as flat lists of floats (3 and 6 per step):
        # a slice of floats converts to an array several times faster than one of tuples
        # true TCP position x, y, z and the wrench of the step's F/T sample per step [m, N, N·m], written
        # by the loop element by element through flat memoryviews (cheaper than any per-step numpy call;
        # sync then adds the noise with one numpy call per control period)
        self.raw_position = np.zeros((n_steps, 3))
        self.raw_wrench = np.zeros((n_steps, 6))
        self.position_cells = self.raw_position.reshape(-1).data
        self.wrench_cells = self.raw_wrench.reshape(-1).data
        self.quaternion_rows: list[tuple[float, ...]] = []  # (4,) TCP orientation per step
        self.cmd_position_rows: list[tuple[float, ...]] = []
        self.cmd_quaternion_rows: list[tuple[float, ...]] = []
        self.phase_rows: list[int] = []
        # assembly: the substrate's displacement from its rest position per step [m] (the truth's labels)
        self.substrate_rows: list[tuple[float, ...]] = []
        self._synced = 0
        self._position_noise = np.zeros((n_steps, 3))
        self._wrench_noise = np.zeros((n_steps, 6))
        self._wrench_stride = 1

    def set_sensors(self, position_noise_m: FloatArray, wrench_noise: FloatArray, wrench_stride: int) -> None:
        """Noise (n, 3) [m] and (n, 6) [N, N·m] (bias included) added to the recorded pose and wrench;
        the F/T sensor samples every ``wrench_stride`` steps and holds its value in between."""
        self._position_noise, self._wrench_noise = position_noise_m, wrench_noise
        self._wrench_stride = wrench_stride
        self.wrench_valid[:] = np.arange(len(self.wrench_valid)) % wrench_stride == 0

    def sync(self, n: int) -> None:
        """Measured positions and wrenches of steps < ``n`` into ``pose[:, :3]`` and ``wrench``."""
        a = self._synced
        if n <= a:
            return
        np.add(self.raw_position[a:n], self._position_noise[a:n],
               out=self.pose[a:n, :3])
        if self._wrench_stride == 1:
            np.add(self.raw_wrench[a:n], self._wrench_noise[a:n], out=self.wrench[a:n])
        else:
            sample = np.arange(a, n)
            sample -= sample % self._wrench_stride  # between F/T samples the sensor holds the last one
            np.add(self.raw_wrench[sample], self._wrench_noise[sample], out=self.wrench[a:n])
        self._synced = n

    def finish(self, n: int) -> None:
        """Everything of the first ``n`` steps into the arrays."""
        self.sync(n)
        self.pose[:n, 3:] = _rows(self.quaternion_rows, 0, n, 4)
        self.cmd[:n, :3] = _rows(self.cmd_position_rows, 0, n, 3)
        self.cmd[:n, 3:] = _rows(self.cmd_quaternion_rows, 0, n, 4)
        self.phase[:n] = self.phase_rows[:n]
        self.n = n


def _rows(rows: list[tuple[float, ...]], a: int, n: int, width: int) -> FloatArray:
    """``rows[a:n]`` (tuples of ``width`` floats) as an (n - a, width) array (np.fromiter: the
    element-wise list conversion of np.asarray costs several times more)."""
    from itertools import chain

    flat = np.fromiter(chain.from_iterable(rows[a:n]), dtype=np.float64, count=(n - a) * width)
    return flat.reshape(n - a, width)


def simulate(params: SimParams) -> Run:
    """Run one closed-loop simulation and return it as a canonical :class:`Run`.

    Raises
    ------
    ConfigError
        Unknown scenario, bad profile string, bad duration or configuration value.
    SimError
        ``gui`` without a display, or the simulation became unstable.
    """
    from deftrack_cli.config import load_config, section
    from deftrack_cli.progress import Progress
    from deftrack_cli.sim.profiles import parse_profile
    from deftrack_cli.sim.robot import ImpedanceGains

    if params.scenario not in SCENARIOS:
        raise ConfigError(f"unknown scenario {params.scenario!r}; choose one of {', '.join(SCENARIOS)}")
    if not 0 < params.duration_s <= 3600:
        raise ConfigError(f"--duration must be between 0 and 3600 s, got {params.duration_s:g}")
    config = dict(params.config) if params.config is not None else load_config()
    sim_section = dict(section(config, "sim"))
    if params.joint_state_rate_hz is not None:
        sim_section["joint_states_rate_hz"] = params.joint_state_rate_hz
    try:
        cfg = SimConfig.from_config(sim_section)
    except ConfigError as err:
        if params.joint_state_rate_hz is None:
            raise
        raise ConfigError(f"--joint-state-rate {params.joint_state_rate_hz:g}: {err}") from err
    desired = cfg.desired_deformation_m if params.desired_deformation_m is None else params.desired_deformation_m
    if not 0 < desired < 0.05:
        raise ConfigError(f"--deformation must be between 0 and 0.05 m, got {desired:g}")
    contact_model = params.contact_model or cfg.contact_model
    hc_exponent = cfg.hc_exponent if params.hc_exponent is None else params.hc_exponent
    check_contact_model(contact_model, hc_exponent, "--contact-model", "--hc-exponent")
    if contact_model != "kelvin-voigt" and params.scenario != "press":
        raise ConfigError(f"the {contact_model} contact model is simulated in the press scenario only")
    cfg = replace(cfg, contact_model=contact_model, hc_exponent=hc_exponent)
    k_text = params.stiffness_profile or getattr(cfg, f"{params.scenario}_stiffness_profile")
    d_text = params.damping_profile or getattr(cfg, f"{params.scenario}_damping_profile")
    stiffness = parse_profile(k_text, "stiffness", base_dir=params.profile_dir)
    damping = parse_profile(d_text, "damping", base_dir=params.profile_dir)
    rng = np.random.default_rng(params.seed)
    n_steps = round(params.duration_s / cfg.dt_s)
    t_s = np.arange(n_steps) * cfg.dt_s
    truth_k_all, truth_d_all = stiffness(t_s), damping(t_s)

    gains = ImpedanceGains(np.array(cfg.robot_stiffness_n_per_m), np.array(cfg.robot_damping_ns_per_m),
                           np.array(cfg.rot_stiffness_nm_per_rad), np.array(cfg.rot_damping_nms_per_rad),
                           cfg.nullspace_damping_nms_per_rad)
    scenario_setup = _setup_assembly if params.scenario == "assembly" else _setup_press
    world, scenario, tracker, rec = scenario_setup(config, cfg, rng, gains, desired, n_steps, params.gui)
    # Sensor noise drawn up front so the loop only indexes (and the same seed gives the same data).
    force_noise = rng.normal(0.0, cfg.force_noise_n, (n_steps, 3)) + np.array(cfg.force_bias_n)
    torque_noise = rng.normal(0.0, cfg.torque_noise_nm, (n_steps, 3))
    pos_noise = rng.normal(0.0, cfg.position_noise_m, (n_steps, 3))
    is_assembly = params.scenario == "assembly"
    # the truth as plain floats for the loop: press needs z only (no row of three to make at every step)
    truth_k_rows = truth_k_all.tolist() if is_assembly else []
    truth_d_rows = truth_d_all.tolist() if is_assembly else []
    truth_kz, truth_dz = truth_k_all[:, 2].tolist(), truth_d_all[:, 2].tolist()
    t_list = t_s.tolist()
    js_stride = max(1, round(1.0 / (cfg.joint_states_rate_hz * cfg.dt_s)))
    wrench_stride = max(1, round(1.0 / (cfg.wrench_rate_hz * cfg.dt_s)))
    rec.set_sensors(pos_noise, np.hstack([force_noise, torque_noise]), wrench_stride)
    force_noise_z = force_noise[:, 2].tolist()
    period = tracker.period_steps
    progress = Progress(f"simulate {params.scenario}", params.duration_s, enabled=params.progress)
    wall0, cpu0 = time.perf_counter(), time.process_time()
    # the step's values: position and F/T sample into the recorder's arrays, the rest to plain lists
    # (Recorder.sync / finish turn them into the arrays)
    position_cells, wrench_cells = rec.position_cells, rec.wrench_cells
    add_quaternion, add_phase = rec.quaternion_rows.append, rec.phase_rows.append
    add_substrate = rec.substrate_rows.append
    add_cmd_position, add_cmd_quaternion = rec.cmd_position_rows.append, rec.cmd_quaternion_rows.append
    no_torque = (0.0,) * len(world.joints)
    measured_z = 0.0
    phase = scenario.phase
    environment_force: Any = getattr(scenario, "environment_force", None)  # press: the simulated body's force
    # The loop makes tuples by the million and keeps most (the recorded rows): the cyclic garbage
    # collector would walk all of them again and again (~6 % of the loop); it makes no cycles.
    completed = False
    try:
        with without_cyclic_gc():
            state = world.state
            for i in range(n_steps):
                t_i = t_list[i]
                # What the sensors report about the current state (recorded, and all the controller sees).
                p = state.position_m
                position_cells[3 * i] = p[0]
                position_cells[3 * i + 1] = p[1]
                position_cells[3 * i + 2] = p[2]
                add_quaternion(state.quaternion_xyzw)
                sample = i % wrench_stride == 0  # between F/T samples the sensor holds the last one
                if is_assembly:
                    truth_k, truth_d = truth_k_rows[i], truth_d_rows[i]
                    disp, vel = world.substrate_state()
                    add_substrate(disp)
                    if sample:
                        f_true, tq_true = world.contact_wrench()
                        wrench_cells[6 * i:6 * i + 6] = array("d", (*f_true, *tq_true))
                        measured_z = f_true[2] + force_noise_z[i]
                else:
                    fz = environment_force(state, truth_kz[i], truth_dz[i])
                    if sample:  # (0, 0, fz, 0, 0, 0): the other five stay zero
                        wrench_cells[6 * i + 2] = fz
                if i % period == 0:  # the controller's turn: measured samples into the arrays, then the observer
                    rec.sync(i + 1)
                    tracker.feed(i)
                if is_assembly:
                    # only phase A asks whether the peg touches (pybullet's contact query is not free)
                    touching = scenario.phase == PHASE_A and world.in_contact()
                    cmd = scenario.step(t_i, i, state, touching, measured_z)
                    cmd.substrate_force_n = scenario.substrate_force(disp, vel, truth_k, truth_d)
                else:
                    cmd = scenario.step(t_i, i, state, fz)
                add_cmd_position(cmd.x0_position_m)
                add_cmd_quaternion(cmd.x0_quaternion_xyzw)
                if scenario.phase != phase:
                    began_s = getattr(scenario, "phase_began_s", None)
                    if began_s is not None and i > 0:  # relabel back to the true start
                        start = max(0, round(began_s / cfg.dt_s))
                        rec.phase_rows[start:i] = [scenario.phase] * len(rec.phase_rows[start:i])
                    phase = scenario.phase
                add_phase(phase)
                if i % js_stride == 0:
                    rec.joints[i] = (*state.q_rad, *state.dq_rad_s, *(state.tau_nm or no_torque))
                state = world.step(cmd.x0_position_m, cmd.x0_quaternion_xyzw, cmd.tool_force_n, cmd.substrate_force_n,
                                   read_joints=(i + 1) % js_stride == 0)
                if i % 1000 == 999:
                    world.check(t_i)
                    wall = time.perf_counter() - wall0
                    progress.update(t_i, f"{t_i / max(wall, 1e-9):5.1f}x real time")
            rec.finish(n_steps)
            tracker.feed(n_steps - 1)  # the observer sees every sample (its final state)
            rec.truth_k[:] = truth_k_all
            rec.truth_d[:] = truth_d_all
            truth_notes = _label_unobservable(rec, n_steps) if is_assembly else []
        completed = True
    finally:
        world.close()
        progress.close(finished=completed)  # an interrupted run's bar stays where it stopped
    wall, cpu = time.perf_counter() - wall0, time.process_time() - cpu0
    # the CPU time too: on a shared machine the wall time says more about the others' load
    notes = [f"simulated by deftrack ({params.scenario}), {params.duration_s:g} s in {wall:.2f} s "
             f"({params.duration_s / max(wall, 1e-9):.1f}x real time, {cpu:.1f} s CPU)",
             "wrench: the force the environment applies to the tool (F/T sensor, ROS convention), base frame",
             "/deftrack/sim/online_stiffness: the simulated controller's own estimate K̂_e at the control rate "
             "(0 on axes it does not estimate); /deftrack/truth/*: the simulator's ground truth",
             *([f"contact: Hunt-Crossley, f = k δ^n + λ δ^n δ̇ with n = {cfg.hc_exponent:g}; the truth streams hold k "
                f"[N/m^{cfg.hc_exponent:g}] and λ [N·s/m^{cfg.hc_exponent + 1:g}]"]
               if cfg.contact_model == "hunt-crossley" else []),
             *truth_notes, *tracker.notes]
    metadata = _metadata(params, cfg, tracker, k_text, d_text, desired, scenario) | _tool_metadata(world)
    return _make_run(rec, world.joint_names, cfg, metadata, notes)


def _label_unobservable(rec: Recorder, n: int) -> list[str]:
    """Assembly: the true stiffness and damping NaN where the contact is not the substrate's spring.

    Where the tool slides over the substrate or sinks into its hole along an axis it loads
    (:func:`deftrack_cli.sim.scenarios.spring_observable`), the force is not K_e times the tool's
    displacement, so no estimator can observe K_e there; a truth of K_e would score an estimate that
    follows the contact's force / displacement as wrong.  Returns the note saying how much was labelled.
    """
    from deftrack_cli.sim.scenarios import spring_observable

    substrate = np.asarray(rec.substrate_rows[:n], dtype=np.float64).reshape(-1, 3)
    observable = spring_observable(rec.raw_position[:n], substrate, rec.truth_k[:n] * substrate)
    rec.truth_k[:n][~observable] = np.nan
    rec.truth_d[:n][~observable] = np.nan
    shares = ", ".join(f"{axis} {100 * float(np.mean(~observable[:, a])):.0f} %" for a, axis in enumerate("xyz"))
    return [f"/deftrack/truth/stiffness and damping: NaN where the contact is not a spring along that axis (the "
            f"tool sliding over the substrate or sinking into the hole while loading it: F/Δx is not K_e); "
            f"{shares} of the run"]


def _setup_press(config: Mapping[str, Any], cfg: SimConfig, rng: np.random.Generator, gains: Any,
                 desired: float, n_steps: int, gui: bool) -> tuple[Any, Any, Any, Any]:
    from deftrack_cli.sim.robot import SimWorld
    from deftrack_cli.sim.scenarios import PressScenario

    world = SimWorld(gains, dt_s=cfg.dt_s, gui=gui, model_period_steps=cfg.model_period_steps)
    rec = Recorder(n_steps, len(world.joints), cfg.dt_s)
    tracker = Tracker(config, cfg, rec, PressScenario.normal_into_env, desired)
    s = world.state
    scenario = PressScenario(cfg, rng, s.position_m, s.quaternion_xyzw, tracker, contact_model=cfg.contact_model,
                             hc_exponent=cfg.hc_exponent)
    return world, scenario, tracker, rec


def _setup_assembly(config: Mapping[str, Any], cfg: SimConfig, rng: np.random.Generator, gains: Any,
                    desired: float, n_steps: int,
                    gui: bool) -> tuple[Any, Any, Any, Any]:
    from deftrack_cli.sim.robot import PegSpec, SimWorld, SubstrateSpec
    from deftrack_cli.sim.scenarios import AssemblyScenario

    peg = PegSpec(radius_m=cfg.peg_radius_m, length_m=0.06, mass_kg=0.05, tilt_rad=cfg.peg_tilt_rad)
    probe = SimWorld(gains, dt_s=cfg.dt_s, peg=PegSpec(radius_m=cfg.peg_radius_m, length_m=0.06, mass_kg=0.05))
    upright = probe.state.quaternion_xyzw
    probe.close()
    # Where the hole really is: the believed position (ahead of the start along the sweep) plus an
    # error of up to hole_uncertainty_m per axis; the surface height is jittered too.
    unc, jitter = cfg.hole_uncertainty_m, cfg.rest_position_jitter_m
    world = SimWorld(gains, dt_s=cfg.dt_s, peg=peg, gui=gui, model_period_steps=cfg.model_period_steps)
    start = world.state.position_m
    world.close()
    hole = (start[0] + cfg.hole_ahead_m + float(rng.uniform(-unc, unc)), start[1] + float(rng.uniform(-unc, unc)),
            start[2] - cfg.approach_clearance_m + float(rng.uniform(-jitter, jitter)))
    substrate = SubstrateSpec(hole_center_m=hole, hole_radius_m=cfg.hole_radius_m, hole_depth_m=cfg.hole_depth_m,
                              mass_kg=cfg.substrate_weight_n / 9.81, friction=cfg.friction)
    world = SimWorld(gains, dt_s=cfg.dt_s, peg=peg, substrate=substrate, gui=gui,
                     model_period_steps=cfg.model_period_steps)
    rec = Recorder(n_steps, len(world.joints), cfg.dt_s)
    tracker = Tracker(config, cfg, rec, np.array([0.0, 0.0, -1.0]), desired)
    s = world.state
    scenario = AssemblyScenario(cfg, s.position_m, s.quaternion_xyzw, upright, hole, tracker)
    return world, scenario, tracker, rec


def _metadata(params: SimParams, cfg: SimConfig, tracker: Tracker, k_text: str, d_text: str, desired: float,
              scenario: Any) -> dict[str, str]:
    def join(values: Any) -> str:
        return ",".join(f"{float(v):g}" for v in values)

    meta = {
        "deftrack.robot_stiffness_n_per_m": join(cfg.robot_stiffness_n_per_m),
        "deftrack.robot_damping_ns_per_m": join(cfg.robot_damping_ns_per_m),
        "deftrack.rot_stiffness_nm_per_rad": join(cfg.rot_stiffness_nm_per_rad),
        "deftrack.kp": join(tracker.control_config.kp),
        "deftrack.scenario": params.scenario,
        "deftrack.stiffness_profile": k_text,
        "deftrack.damping_profile": d_text,
        "deftrack.seed": str(params.seed),
        "deftrack.desired_deformation_m": f"{desired:g}",
        "deftrack.force_noise_n": f"{cfg.force_noise_n:g}",
        "deftrack.force_bias_n": join(cfg.force_bias_n),
        "deftrack.position_noise_m": f"{cfg.position_noise_m:g}",
        "deftrack.control_period_s": f"{tracker.control_config.period_s:g}",
        "deftrack.duration_s": f"{params.duration_s:g}",
        "deftrack.simulator": "pybullet kuka_iiwa/model.urdf, torque control, 1 kHz",
    }
    meta["deftrack.contact_model"] = cfg.contact_model
    if cfg.contact_model == "hunt-crossley":
        meta["deftrack.truth.hc_exponent"] = f"{cfg.hc_exponent:g}"
        meta["deftrack.truth.hc_units"] = (f"/deftrack/truth/stiffness: k in N/m^{cfg.hc_exponent:g}; "
                                           f"/deftrack/truth/damping: lambda in N*s/m^{cfg.hc_exponent + 1:g}")
    if hasattr(scenario, "surface_z_m"):
        meta["deftrack.truth.rest_position_z_m"] = f"{scenario.surface_z_m:.9g}"
    if hasattr(scenario, "hole"):
        meta["deftrack.truth.hole_center_m"] = ",".join(f"{v:.9g}" for v in scenario.hole)
        meta["deftrack.hold_deformation_m"] = join(cfg.hold_deformation_m)
    return meta


def _tool_metadata(world: Any) -> dict[str, str]:
    """The robot's URDF, the link its tool is fixed to and the TCP offset on it: what forward kinematics of the
    logged joint states needs (``deftrack estimate --urdf kuka_iiwa``, :mod:`deftrack_cli.io.kinematics`)."""
    from deftrack_cli.io.kinematics import META_TOOL_LINK, META_TOOL_RPY, META_TOOL_XYZ, META_URDF
    from deftrack_cli.sim.robot import FLANGE_LINK, URDF_NAME

    def join(values: Any) -> str:
        return ",".join(f"{float(v)!r}" for v in values)

    return {META_URDF: URDF_NAME, META_TOOL_LINK: FLANGE_LINK, META_TOOL_XYZ: join(world.tool_offset_xyz_m),
            META_TOOL_RPY: join(world.tool_offset_rpy_rad)}


def _make_run(rec: Recorder, joint_names: list[str], cfg: SimConfig, metadata: dict[str, str],
              notes: list[str]) -> Run:
    n = rec.n
    t = rec.t_ns[:n]
    js_stride = max(1, round(1.0 / (cfg.joint_states_rate_hz * cfg.dt_s)))
    truth_stride = max(1, round(1.0 / (cfg.truth_rate_hz * cfg.dt_s)))
    nj = len(joint_names)
    js_columns = tuple([f"{j}/position" for j in joint_names] + [f"{j}/velocity" for j in joint_names]
                       + [f"{j}/effort" for j in joint_names])
    js_units = ("rad",) * nj + ("rad/s",) * nj + ("N·m",) * nj
    streams = [
        Stream("/robot/tcp_pose", "geometry_msgs/msg/PoseStamped", Role.POSE, t, rec.pose[:n], POSE_COLUMNS,
               POSE_UNITS, frame_id="base"),
        Stream("/robot/wrench", "geometry_msgs/msg/WrenchStamped", Role.WRENCH, t[rec.wrench_valid[:n]],
               rec.wrench[:n][rec.wrench_valid[:n]], WRENCH_COLUMNS, WRENCH_UNITS, frame_id="base"),
        Stream("/robot/cmd_pose", "geometry_msgs/msg/PoseStamped", Role.CMD_POSE, t, rec.cmd[:n], POSE_COLUMNS,
               POSE_UNITS, frame_id="base"),
        Stream("/robot/joint_states", "sensor_msgs/msg/JointState", Role.JOINT_STATES, t[::js_stride],
               rec.joints[:n:js_stride], js_columns, js_units),
        Stream("/deftrack/truth/stiffness", "geometry_msgs/msg/Vector3Stamped", Role.TRUTH_STIFFNESS,
               t[::truth_stride], rec.truth_k[:n:truth_stride], VECTOR_COLUMNS, ("N/m",) * 3, frame_id="base"),
        Stream("/deftrack/truth/damping", "geometry_msgs/msg/Vector3Stamped", Role.TRUTH_DAMPING,
               t[::truth_stride], rec.truth_d[:n:truth_stride], VECTOR_COLUMNS, ("N·s/m",) * 3, frame_id="base"),
        # the true phase at every step (issue 4), whatever the rate of the stiffness / damping truth
        Stream("/deftrack/truth/phase", "std_msgs/msg/String", Role.TRUTH_PHASE, t, rec.phase[:n], ("label",), ("",),
               labels=PHASE_LABELS),
    ]
    online = np.isfinite(rec.estimate_k[:n]).any(axis=1)
    if online.any():  # what the controller believed (NaN axes written as 0 would lie: keep rows with data)
        streams.append(Stream("/deftrack/sim/online_stiffness", "geometry_msgs/msg/Vector3Stamped", Role.OTHER,
                              t[online], np.nan_to_num(rec.estimate_k[:n][online]), VECTOR_COLUMNS, ("N/m",) * 3,
                              frame_id="base"))
    return Run(source="deftrack simulate", format="sim", streams=tuple(streams), base_frame="base",
               tool_frame="tcp", metadata=metadata, notes=tuple(notes))


@contextmanager
def without_cyclic_gc() -> Iterator[None]:
    """Disable the cyclic garbage collector inside, as it was before afterwards."""
    was_enabled = gc.isenabled()
    gc.disable()
    try:
        yield
    finally:
        if was_enabled:
            gc.enable()


