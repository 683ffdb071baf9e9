"""Section ``[sim]`` of the configuration: the simulated robot, sensors, environment and scenarios (SI units).

Shared by the loop (:mod:`deftrack_cli.sim.loop`) and the scenarios (:mod:`deftrack_cli.sim.scenarios`),
which both read it; presets/default.toml documents every key.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, fields
from typing import Any

from deftrack_cli.config import vector3
from deftrack_cli.errors import ConfigError

CONTACT_MODELS = ("kelvin-voigt", "hunt-crossley")  # the environment's force law (scenarios.*_force_n)


@dataclass(frozen=True)
class SimConfig:
    """Section ``[sim]`` of the configuration (SI units); see presets/default.toml for each key."""

    dt_s: float = 0.001
    robot_stiffness_n_per_m: tuple[float, float, float] = (1000.0, 1000.0, 1000.0)
    robot_damping_ratio: float = 0.9
    robot_effective_mass_kg: float = 3.0
    rot_stiffness_nm_per_rad: tuple[float, float, float] = (60.0, 60.0, 60.0)
    rot_damping_nms_per_rad: tuple[float, float, float] = (0.25, 0.25, 0.25)
    nullspace_damping_nms_per_rad: float = 0.5
    model_period_steps: int = 10
    kp: tuple[float, float, float] = (0.05, 0.05, 0.05)
    force_noise_n: float = 0.15
    force_bias_n: tuple[float, float, float] = (0.0, 0.0, 0.0)
    torque_noise_nm: float = 0.005
    position_noise_m: float = 1e-5
    joint_states_rate_hz: float = 100.0
    wrench_rate_hz: float = 1000.0
    truth_rate_hz: float = 1000.0
    desired_deformation_m: float = 0.003
    contact_force_n: float = 1.0
    approach_speed_m_s: float = 0.02
    approach_clearance_m: float = 0.02
    rest_position_jitter_m: float = 0.005
    press_stiffness_profile: str = "step:1500,3000@3,1000@6"
    press_damping_profile: str = "const:20"
    contact_model: str = "kelvin-voigt"
    hc_exponent: float = 1.5
    assembly_stiffness_profile: str = "x=operator:1,3000;y=operator:2,3000;z=operator:3,2000"
    assembly_damping_profile: str = "const:30"
    hole_uncertainty_m: float = 0.003
    hole_ahead_m: float = 0.026
    hole_radius_m: float = 0.0112
    hole_depth_m: float = 0.015
    peg_radius_m: float = 0.01
    peg_tilt_rad: float = 0.12
    friction: float = 0.15
    substrate_weight_n: float = 1.962
    search_speed_m_s: float = 0.008
    hole_drop_m: float = 0.001
    insertion_speed_m_s: float = 0.01
    insertion_rotation_s: float = 0.5
    insertion_depth_m: float = 0.009
    settle_rate_rad_s: float = 0.02
    settle_time_s: float = 0.2
    release_time_s: float = 1.0
    release_kp: tuple[float, float, float] = (0.2, 0.2, 0.2)
    push_speed_m_s: float = 0.003
    hold_deformation_m: tuple[float, float, float] = (0.001, 0.001, 0.002)

    @classmethod
    def from_config(cls, section: Mapping[str, Any]) -> SimConfig:
        values: dict[str, Any] = {}
        for f in fields(cls):
            if f.name not in section:
                continue
            value = section[f.name]
            default: Any = f.default
            if isinstance(default, tuple):
                values[f.name] = tuple(float(v) for v in vector3(value, f"[sim] {f.name}"))
            else:
                values[f.name] = type(default)(value)
        config = cls(**values)
        if not 1e-4 <= config.dt_s <= 5e-3:
            raise ConfigError(f"[sim] dt_s must be between 0.0001 and 0.005 s, got {config.dt_s:g}")
        if min(config.robot_stiffness_n_per_m) <= 0 or config.robot_damping_ratio < 0:
            raise ConfigError("[sim] robot_stiffness_n_per_m must be positive and robot_damping_ratio >= 0")
        if not 0 < config.wrench_rate_hz <= 1.0 / config.dt_s or \
                not 0 < config.joint_states_rate_hz <= 1.0 / config.dt_s * (1 + 1e-9):
            raise ConfigError("[sim] wrench_rate_hz and joint_states_rate_hz must be in (0, 1/dt_s] (the physics "
                              f"rate, {1.0 / config.dt_s:g} Hz)")
        if config.force_noise_n < 0 or config.position_noise_m < 0:
            raise ConfigError("[sim] force_noise_n and position_noise_m must not be negative")
        check_contact_model(config.contact_model, config.hc_exponent, "[sim] contact_model", "[sim] hc_exponent")
        return config

    @property
    def robot_damping_ns_per_m(self) -> tuple[float, float, float]:
        """Near-critical translational damping 2ζ·sqrt(K·m) [N·s/m]."""
        m, z = self.robot_effective_mass_kg, self.robot_damping_ratio
        k = self.robot_stiffness_n_per_m
        return (2 * z * math.sqrt(k[0] * m), 2 * z * math.sqrt(k[1] * m), 2 * z * math.sqrt(k[2] * m))


def check_contact_model(model: str, exponent: float, model_name: str, exponent_name: str) -> None:
    """A ConfigError unless ``model`` is one of CONTACT_MODELS and ``exponent`` a usable Hunt-Crossley n."""
    if model not in CONTACT_MODELS:
        raise ConfigError(f"{model_name} must be {' or '.join(CONTACT_MODELS)}, got {model!r}")
    if not (math.isfinite(exponent) and 0.5 <= exponent <= 3.0):
        raise ConfigError(f"{exponent_name} must be between 0.5 and 3, got {exponent:g}")
