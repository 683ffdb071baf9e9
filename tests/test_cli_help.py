"""Help that teaches: examples per command, choices and defaults shown, one option style everywhere."""

from __future__ import annotations

import re
import shlex
from pathlib import Path

import pytest
import typer
from typer.testing import CliRunner

from deftrack_cli.cli.app import app
from deftrack_cli.cli.common import PRESETS
from deftrack_cli.io.units import parse_quantity, parse_vector3

runner = CliRunner()
COMMANDS = ("info", "estimate", "segment", "view", "simulate", "batch", "config")


def _help(*args: str) -> str:
    result = runner.invoke(app, [*args, "--help"])
    assert result.exit_code == 0, result.output
    return result.stdout


def _examples(text: str) -> list[str]:
    section = text.split("\nExamples:\n", 1)[1]
    return [line.strip() for line in section.splitlines() if line.strip().startswith("deftrack ")]


@pytest.mark.parametrize("name", COMMANDS)
def test_every_help_ends_with_two_to_four_examples_that_parse(name: str) -> None:
    text = _help(name)
    examples = _examples(text)
    assert 2 <= len(examples) <= 4, text
    command = typer.main.get_command(app)
    for line in examples:
        words = shlex.split(line.split(" | ")[0].split(" > ")[0])  # the deftrack part of a pipe or redirect
        assert words[:2] == ["deftrack", name]
        # every option and value of the example is one the command accepts (click parses it: unknown
        # options, bad choices and unparsable quantities fail here)
        context = command.make_context("deftrack", words[1:], resilient_parsing=False)
        sub = command.get_command(context, name)  # type: ignore[attr-defined]
        sub.make_context(name, words[2:], parent=context)


@pytest.mark.parametrize("name", COMMANDS)
def test_usage_names_arguments_plainly_and_options_have_no_python_types(name: str) -> None:
    text = _help(name)
    usage = text.splitlines()[0]
    assert "{" not in usage, usage
    assert "<str>" not in text and "<list[str]>" not in text and "range>" not in text, text
    assert "<file>" not in text and "<path>" not in text


def test_the_command_list_is_not_cut_mid_phrase() -> None:
    text = _help()
    listing = text.split("Commands:\n", 1)[1]
    entries = re.findall(r"^  (\w+)\s+(.*(?:\n {12,}.*)*)", listing, flags=re.M)
    assert {name for name, _ in entries} == set(COMMANDS)
    for name, description in entries:
        assert description.rstrip().endswith(".") and "..." not in description, (name, description)


def test_choices_and_defaults_are_shown() -> None:
    simulate = _help("simulate")
    assert "--scenario <press|assembly>" in simulate and "[default: press]" in simulate
    assert "--format <mcap|ros1bag|ros2bag|csv>" in simulate
    assert "[default: 10.0]" in simulate  # --duration
    estimate = _help("estimate")
    assert "--preset <default|paper>" in estimate and "--wrench-frame <base|tool>" in estimate
    assert "[default: the log's metadata" in estimate  # what an unset --kp / --deformation means


def test_presets_offered_are_the_preset_files() -> None:
    folder = Path(__file__).parents[1] / "deftrack_cli" / "presets"
    assert set(PRESETS) == {p.stem for p in folder.glob("*.toml")}


def test_a_bad_choice_is_a_usage_error_naming_the_choices() -> None:
    result = runner.invoke(app, ["estimate", "x.mcap", "--preset", "Paper"])
    assert result.exit_code == 2
    assert "'default', 'paper'" in result.output


@pytest.mark.parametrize("name", ["estimate", "segment", "simulate", "batch"])
def test_dash_o_is_out_everywhere(name: str) -> None:
    assert "-o, --out" in _help(name)


def test_units_are_written_one_way() -> None:
    for name in COMMANDS:
        text = _help(name)
        assert "(m)" not in text and " in m " not in text and "(s)" not in text, name


def test_debug_is_accepted_after_the_command(tmp_path: Path) -> None:
    missing = tmp_path / "missing.mcap"
    plain = runner.invoke(app, ["info", str(missing)])
    assert plain.exit_code == 1 and "no such file" in plain.output and plain.exception is not None
    debug = runner.invoke(app, ["info", str(missing), "--debug"])
    assert debug.exit_code == 1
    from deftrack_cli.errors import LogError

    assert isinstance(debug.exception, LogError)  # the traceback is shown, not mapped to one sentence
    after = runner.invoke(app, ["info", str(missing)])  # and it does not leak into the next command
    assert isinstance(after.exception, SystemExit)


@pytest.mark.parametrize(("text", "quantity", "si"), [
    ("3mm", "length", 0.003), ("0.003", "length", 0.003), ("3 mm", "length", 0.003), ("1.5e-3m", "length", 0.0015),
    ("0.5N", "force", 0.5), ("500mN", "force", 0.5), ("10ms", "time", 0.01), ("2min", "time", 120.0),
    ("1.5kN/m", "stiffness", 1500.0), ("2N/mm", "stiffness", 2000.0), ("0.05", "gain", 0.05),
])
def test_quantities_with_units(text: str, quantity: str, si: float) -> None:
    assert parse_quantity(text, quantity) == pytest.approx(si)


@pytest.mark.parametrize(("text", "quantity", "said"), [
    ("3N", "length", "not a unit of length"), ("three", "length", "not a number"), ("inf", "length", "not a number"),
    ("1kN", "gain", "not a unit of gain"), ("1e999", "time", "not a finite number"),
])
def test_quantities_refused_with_a_reason(text: str, quantity: str, said: str) -> None:
    with pytest.raises(ValueError, match=said):
        parse_quantity(text, quantity)


def test_vectors_one_value_or_three() -> None:
    assert parse_vector3("0.05", "gain") == (0.05, 0.05, 0.05)
    assert parse_vector3("800,800,1.2kN/m", "stiffness") == (800.0, 800.0, 1200.0)
    with pytest.raises(ValueError, match="three separated by commas"):
        parse_vector3("1,2", "gain")


def test_a_unit_suffix_on_the_command_line(tmp_path: Path) -> None:
    bad = runner.invoke(app, ["estimate", str(tmp_path / "x.mcap"), "--deformation", "3inches"])
    assert bad.exit_code == 2 and "'inches' is not a unit of length" in bad.output
    bad = runner.invoke(app, ["estimate", str(tmp_path / "x.mcap"), "--kp", "1,2"])
    assert bad.exit_code == 2 and "--kp" in bad.output
    good = runner.invoke(app, ["estimate", str(tmp_path / "x.mcap"), "--deformation", "3mm", "--kp", "0.05",
                               "--robot-stiffness", "1kN/m", "--control-period", "20ms"])
    assert good.exit_code == 1 and "no such file" in good.output  # parsed; the missing log is what stops it


def test_force_bias_and_free_space_take_units(tmp_path: Path) -> None:
    from deftrack_cli.cli.common import contact_overrides

    assert contact_overrides(None, "0.2N,0,-150mN") == {"contact.force_bias_n": [0.2, 0.0, -0.15]}
    bad = runner.invoke(app, ["estimate", str(tmp_path / "x.mcap"), "--force-bias", "0.2m,0,0"])
    assert bad.exit_code == 2 and "FX,FY,FZ" in bad.output
    parsed = runner.invoke(app, ["estimate", str(tmp_path / "x.mcap"), "--free-space-until", "800ms"])
    assert parsed.exit_code == 1 and "no such file" in parsed.output


def test_methods_and_contact_models_offered_are_the_implemented_ones() -> None:
    from deftrack_cli.methods import METHODS
    from deftrack_cli.sim.config import CONTACT_MODELS

    estimate, simulate = _help("estimate"), _help("simulate")
    assert f"--method <{'|'.join(METHODS)}>" in estimate
    assert f"--contact-model <{'|'.join(CONTACT_MODELS)}>" in simulate
