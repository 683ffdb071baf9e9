"""What every command shares: error mapping, read options, progress bars.

Only typer and the standard library are imported at module level so that ``deftrack --help``
stays instant; each command imports the heavy parts of the library inside its body.
"""

from __future__ import annotations

import functools
import inspect
import os
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any, Literal, TypeVar

import typer

from deftrack_cli.errors import DeftrackError

F = TypeVar("F", bound=Callable[..., Any])


_debug_flag = False  # set by the root callback on every invocation (never leaks into the next one)


def set_debug(enabled: bool) -> None:
    global _debug_flag
    _debug_flag = enabled


def debug_enabled() -> bool:
    return _debug_flag or os.environ.get("DEFTRACK_DEBUG", "") not in ("", "0")


def user_errors(func: F) -> F:
    """Map user-facing errors to one sentence on stderr and exit 1, Ctrl-C to exit 130.

    Any other exception is a bug and keeps its traceback.  ``--debug`` (or ``DEFTRACK_DEBUG=1``)
    shows the traceback of user-facing errors too.  The command's outputs are all-or-nothing
    (:func:`deftrack_cli.io.atomic.all_or_nothing`): an error or Ctrl-C leaves none of them.
    """

    signature = inspect.signature(func, eval_str=True)
    own = [p for p in signature.parameters.values() if p.name != "debug"]

    @functools.wraps(func)
    def wrapper(*args: Any, debug: bool = False, **kwargs: Any) -> Any:
        if debug:
            set_debug(True)
        try:
            from deftrack_cli.io.atomic import all_or_nothing  # here, not at import: keeps --help light

            with all_or_nothing():
                return func(*args, **kwargs)
        except DeftrackError as err:
            if debug_enabled():
                raise
            typer.echo(f"error: {err}", err=True)
            raise typer.Exit(err.exit_code) from None
        except KeyboardInterrupt:
            typer.echo("interrupted; no output was written", err=True)
            raise typer.Exit(130) from None

    # --debug after the command too (`deftrack estimate LOG --debug`), not only before it
    _with_parameters(wrapper, signature, [*own, inspect.Parameter("debug", inspect.Parameter.KEYWORD_ONLY,
                                                                   default=False, annotation=Debug)])
    return wrapper  # type: ignore[return-value]


def _with_parameters(wrapper: Any, signature: inspect.Signature, parameters: list[inspect.Parameter]) -> None:
    """Give ``wrapper`` the signature typer reads its options from."""
    wrapper.__signature__ = signature.replace(parameters=parameters)
    wrapper.__annotations__ = {p.name: p.annotation for p in parameters} | {"return": signature.return_annotation}


def warn(message: str) -> None:
    typer.echo(f"warning: {message}", err=True)


def note(message: str) -> None:
    typer.echo(message, err=True)


def parse_mapping(text: str | None, option: str) -> dict[str, str]:
    """Parse ``a=b,c=d`` into a dict; a malformed item is a usage error (exit 2)."""
    if not text:
        return {}
    out: dict[str, str] = {}
    for item in text.split(","):
        key, sep, value = item.partition("=")
        if not sep or not key.strip() or not value.strip():
            raise typer.BadParameter(f"expected name=value pairs separated by commas, got {item!r}",
                                     param_hint=option)
        out[key.strip()] = value.strip()
    return out


def quantity_parser(quantity: str) -> Callable[[Any], float]:
    """A typer ``parser`` reading a number with an optional unit of ``quantity`` (``3mm``, ``0.5N``) in SI."""

    def parse(value: Any) -> float:
        if isinstance(value, int | float):  # a default
            return float(value)
        from deftrack_cli.io.units import parse_quantity  # here, not at import: deftrack_cli.io imports numpy

        try:
            return parse_quantity(str(value), quantity)
        except ValueError as err:
            raise typer.BadParameter(str(err)) from None

    return parse


@dataclass(frozen=True)
class AxisValues:
    """One value per base-frame axis x, y, z, in SI units, as an option gave it (a class of its own:
    typer would read a tuple annotation as three separate arguments)."""

    values: tuple[float, float, float]


def vector_parser(quantity: str) -> Callable[[Any], AxisValues | None]:
    """A typer ``parser`` reading one value for x, y, z or three separated by commas, units allowed."""

    def parse(value: Any) -> AxisValues | None:
        if value is None or isinstance(value, AxisValues):
            return value
        from deftrack_cli.io.units import parse_vector3  # here, not at import: deftrack_cli.io imports numpy

        try:
            return AxisValues(parse_vector3(str(value), quantity))
        except ValueError as err:
            raise typer.BadParameter(str(err)) from None

    return parse


# Arguments and options several commands share, declared once.  Units in help texts: "[unit]".
PRESETS = ("default", "paper")  # deftrack_cli/presets/*.toml (a test keeps the two in step)
LogArg = Annotated[list[Path], typer.Argument(
    metavar="LOG", show_default=False,
    help="MCAP file, ROS 1 .bag, ROS 2 bag folder or CSV; several files (or a folder of split bags) are read as the "
         "parts of one recording.")]
ConfigFile = Annotated[Path | None, typer.Option("--config", metavar="FILE.toml",
                                                 help="TOML configuration file (see `deftrack config`).")]
Preset = Annotated[Literal["default", "paper"] | None, typer.Option(
    "--preset", help="Configuration preset: default (SI, tuned on simulated logs) or paper (the paper's noise "
                     "values).  [default: default]")]
Force = Annotated[bool, typer.Option("--force", help="Overwrite existing output files.")]
Debug = Annotated[bool, typer.Option("--debug", help="Show the traceback of an error (also DEFTRACK_DEBUG=1).")]
Deformation = Annotated[float | None, typer.Option(
    "--deformation", metavar="LENGTH", parser=quantity_parser("length"),
    help="Desired deformation x_d of the control law [m], or with a unit: 3mm.  [default: the log's "
         "metadata, else [control] of the configuration]")]
Normal = Annotated[str | None, typer.Option(
    "--normal", metavar="AXIS", help="Contact normal into the environment: x, y, z, -x, -y, -z or nx,ny,nz.  "
                                     "[default: from the force direction and the approach motion]")]
Kp = Annotated[AxisValues | None, typer.Option(
    "--kp", metavar="GAIN", parser=vector_parser("gain"),
    help="Force-tracking gain K_p of eq. (2), one value or x,y,z.  [default: the log's metadata, else [control]]")]
RobotStiffness = Annotated[AxisValues | None, typer.Option(
    "--robot-stiffness", metavar="STIFFNESS", parser=vector_parser("stiffness"),
    help="Robot stiffness K of eq. (2) [N/m] (or 1.5kN/m), one value or x,y,z.  [default: the log's metadata, "
         "else [control]]")]
ControlPeriod = Annotated[float | None, typer.Option(
    "--control-period", metavar="TIME", parser=quantity_parser("time"),
    help="Period of the control law [s], or with a unit: 10ms.  [default: [control] period_s, 10 ms]")]

# Options shared by every command that reads a log.
PoseTopic = Annotated[str | None, typer.Option(
    "--pose-topic", metavar="TOPIC[:FIELDS]",
    help="Topic of the measured tool pose, or TOPIC:FIELDS for fields of any message: a 4x4 16-array (add "
    ":column-major or :row-major if its values do not tell), x,y,z,qx,qy,qz,qw, x,y,z,roll,pitch,yaw, or an index "
    "into a PoseArray.")]
WrenchTopic = Annotated[str | None, typer.Option(
    "--wrench-topic", metavar="TOPIC[:FIELDS]",
    help="Topic of the measured wrench, or TOPIC:FIELDS (fx,fy,fz,tx,ty,tz or a 6-array).")]
CmdTopic = Annotated[str | None, typer.Option("--cmd-topic", metavar="TOPIC", help="Topic of the commanded pose.")]
ToolFrame = Annotated[str | None, typer.Option("--tool-frame", metavar="FRAME", help="Child frame to use from /tf.")]
WrenchFrameOpt = Annotated[Literal["base", "tool"] | None, typer.Option(
    "--wrench-frame", help="Frame of the wrench when the log does not say.")]
Columns = Annotated[str | None, typer.Option(
    "--columns", metavar="ROLE=COLUMN,...",
    help="CSV column mapping, e.g. time=stamp,x=PosX,fz=Force_Z, or by position (0 is the first column) "
         "0=time,1=x,2=y,3=z.")]
Units = Annotated[list[str] | None, typer.Option(
    "--units", metavar="QUANTITY=UNIT,...",
    help="Units of CSV columns or of TOPIC:FIELDS, e.g. position=mm,angle=deg,force=N,time=ms; may be repeated "
         "(--units position=mm --units time=ms).")]
RateHz = Annotated[float | None, typer.Option("--rate", metavar="HZ",
                                              help="Sample rate of a CSV with no time column [Hz].")]
AllowClockJumps = Annotated[bool, typer.Option(
    "--allow-clock-jumps", help="Sort samples whose clock jumps backwards instead of refusing.")]
InvertPose = Annotated[bool, typer.Option(
    "--invert-pose", help="The pose topic gives the base in the tool frame: invert it.")]
Urdf = Annotated[str | None, typer.Option(
    "--urdf", metavar="FILE|kuka_iiwa|franka_panda",
    help="Pose from the joint states by forward kinematics of this URDF file, or kuka_iiwa / franka_panda "
         "(pybullet_data's).")]
TipLink = Annotated[str | None, typer.Option(
    "--tip-link", metavar="LINK",
    help="URDF link whose pose --urdf gives.  [default: the log's tool link, else the chain's end]")]

# Options of the commands that find the contact (estimate, segment).
FreeSpaceUntil = Annotated[float | None, typer.Option(
    "--free-space-until", metavar="TIME", parser=quantity_parser("time"),
    help="The tool is in free space from the start of the log until this time [s], or with a unit: 800ms; its "
         "median force there is the sensor's bias.  [default: found from the force]")]
ForceBias = Annotated[str | None, typer.Option(
    "--force-bias", metavar="FX,FY,FZ",
    help="The sensor's bias [N] (units allowed: 0.2N,0,-150mN), instead of estimating it; 0,0,0 for a tared sensor "
         "or a log that starts pressing.")]


def contact_overrides(free_space_until: float | None, force_bias: str | None) -> dict[str, Any]:
    """Configuration overrides (``contact.*``) of ``--free-space-until`` and ``--force-bias``; bad values exit 2."""
    out: dict[str, Any] = {}
    if free_space_until is not None:
        if not free_space_until > 0:
            raise typer.BadParameter("must be a positive time in s from the start of the log",
                                     param_hint="--free-space-until")
        out["contact.free_space_until_s"] = float(free_space_until)
    if force_bias is not None:
        from deftrack_cli.io.units import parse_quantity

        parts = force_bias.split(",")
        try:
            values = [parse_quantity(v, "force") for v in parts] if len(parts) == 3 else []
        except ValueError:
            values = []
        if len(values) != 3:
            raise typer.BadParameter(f"expected three forces FX,FY,FZ in N (or with a unit: 0.2N,0,-150mN), got "
                                     f"{force_bias!r}", param_hint="--force-bias")
        out["contact.force_bias_n"] = values
    return out


def read_options(pose_topic: str | None = None, wrench_topic: str | None = None, cmd_topic: str | None = None,
                 tool_frame: str | None = None, wrench_frame: str | None = None, columns: str | None = None,
                 units: str | Sequence[str] | None = None, rate_hz: float | None = None,
                 allow_clock_jumps: bool = False, invert_pose: bool = False, urdf: str | None = None,
                 tip_link: str | None = None) -> Any:
    """Build :class:`deftrack_cli.io.base.ReadOptions` from the shared options.

    ``units``: one ``--units`` value or several (repeated options accumulate; a later value of the
    same quantity wins).
    """
    from deftrack_cli.io.base import ReadOptions

    if wrench_frame not in (None, "base", "tool"):
        raise typer.BadParameter("must be 'base' or 'tool'", param_hint="--wrench-frame")
    if rate_hz is not None and not rate_hz > 0:
        raise typer.BadParameter("must be a positive rate in Hz", param_hint="--rate")
    unit_mapping: dict[str, str] = {}
    for text in [units] if isinstance(units, str) else (units or ()):
        unit_mapping.update(parse_mapping(text, "--units"))
    return ReadOptions(pose_topic=pose_topic, wrench_topic=wrench_topic, cmd_topic=cmd_topic,
                       tool_frame=tool_frame, wrench_frame=wrench_frame,  # type: ignore[arg-type]
                       columns=parse_mapping(columns, "--columns"), units=unit_mapping,
                       rate_hz=rate_hz, allow_clock_jumps=allow_clock_jumps, invert_pose=invert_pose, urdf=urdf,
                       tip_link=tip_link)


def control_overrides(deformation_m: float | None, kp: AxisValues | None, robot_stiffness: AxisValues | None,
                      period_s: float | None) -> Any:
    """The :class:`deftrack_cli.control.ControlOverrides` of ``--deformation``, ``--kp``,
    ``--robot-stiffness`` and ``--control-period``."""
    from deftrack_cli.control import ControlOverrides

    return ControlOverrides(desired_deformation_m=deformation_m, kp=None if kp is None else kp.values,
                            robot_stiffness_n_per_m=None if robot_stiffness is None else robot_stiffness.values,
                            period_s=period_s)


def stderr_is_tty() -> bool:
    return sys.stderr.isatty()


_READ_PARAMETERS: tuple[tuple[str, Any, Any], ...] = (
    ("pose_topic", PoseTopic, None), ("wrench_topic", WrenchTopic, None), ("cmd_topic", CmdTopic, None),
    ("tool_frame", ToolFrame, None), ("wrench_frame", WrenchFrameOpt, None), ("columns", Columns, None),
    ("units", Units, None), ("rate", RateHz, None), ("allow_clock_jumps", AllowClockJumps, False),
    ("invert_pose", InvertPose, False), ("urdf", Urdf, None), ("tip_link", TipLink, None),
)


def reads_logs(func: F) -> F:
    """Give a command the options shared by every command that reads a log.

    The command declares one parameter ``options`` instead of the shared ones and receives a
    :class:`deftrack_cli.io.base.ReadOptions`; its signature, as typer sees it, gets ``--pose-topic``,
    ``--wrench-topic``, ``--cmd-topic``, ``--tool-frame``, ``--wrench-frame``, ``--columns``,
    ``--units``, ``--rate``, ``--allow-clock-jumps``, ``--invert-pose``, ``--urdf`` and ``--tip-link``, declared
    once here.
    """
    signature = inspect.signature(func, eval_str=True)
    own = [p for name, p in signature.parameters.items() if name != "options"]
    shared = [inspect.Parameter(name, inspect.Parameter.KEYWORD_ONLY, default=default, annotation=annotation)
              for name, annotation, default in _READ_PARAMETERS]

    @functools.wraps(func)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        values = {name: kwargs.pop(name, default) for name, _, default in _READ_PARAMETERS}
        kwargs["options"] = read_options(values["pose_topic"], values["wrench_topic"], values["cmd_topic"],
                                         values["tool_frame"], values["wrench_frame"], values["columns"],
                                         values["units"], values["rate"], values["allow_clock_jumps"],
                                         values["invert_pose"], values["urdf"], values["tip_link"])
        return func(*args, **kwargs)

    _with_parameters(wrapper, signature, [*own, *shared])
    return wrapper  # type: ignore[return-value]
