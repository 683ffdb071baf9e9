"""Text tables beyond plain CSV (issue 16): whitespace-aligned, headerless (--columns by position), European
(';' and decimal commas), a units row under the header."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from deftrack_cli.cli.app import app
from deftrack_cli.errors import ConfigError, LogError
from deftrack_cli.io import read_run
from deftrack_cli.io.base import ReadOptions
from deftrack_cli.model import Run
from deftrack_cli.synthetic import SyntheticSpec, generate

REAL_LOGS = Path(__file__).resolve().parents[1].parent / "shared" / "real_logs"
UR5 = REAL_LOGS / "ur5_netft" / "max_force_Fz.txt"
UR5_COLUMNS = "0=time,43=x,44=y,45=z,19=fx,20=fy,21=fz,22=tx,23=ty,24=tz"
runner = CliRunner()


@pytest.fixture(scope="module")
def press() -> Run:
    return generate(SyntheticSpec(duration_s=3.0, seed=4))


def table_of(run: Run) -> np.ndarray:
    """Time [s] at the wrench stamps, pose position at those stamps, force: (N, 7), as a logger would write it."""
    t = run.wrench.t_ns
    index = np.searchsorted(run.pose.t_ns, t).clip(0, len(run.pose) - 1)
    return np.column_stack([(t - t[0]) / 1e9, run.pose.position_m[index], run.wrench.force_n])


def assert_table_read(run: Run, table: np.ndarray, scale_position: float = 1.0) -> None:
    np.testing.assert_array_equal(run.pose.t_ns - run.pose.t_ns[0], np.round(table[:, 0] * 1e9).astype(np.int64))
    np.testing.assert_allclose(run.pose.position_m, table[:, 1:4] * scale_position, rtol=1e-15, atol=0)
    np.testing.assert_array_equal(run.wrench.force_n, table[:, 4:7])


def test_headerless_whitespace_table_mapped_by_position(press: Run, tmp_path: Path) -> None:
    """67 columns, no header, aligned with spaces (like ur5_netft): --columns POSITION=KEY picks them."""
    table = table_of(press)
    filler = np.zeros((len(table), 60))
    wide = np.column_stack([table[:, :1], filler[:, :10], table[:, 1:4], filler[:, 10:], table[:, 4:7]])
    path = tmp_path / "log.txt"
    np.savetxt(path, wide, fmt="%.17g", delimiter="  ")  # runs of spaces, trailing none
    with pytest.raises(LogError, match=r"no header line, so no column is known to be the time; give its position "
                                       r"with --columns 0=time \(0 is the first of the 67 columns\)"):
        read_run(path)
    columns = {"0": "time", "11": "x", "12": "y", "13": "z", "64": "fx", "65": "fy", "66": "fz"}
    run = read_run(path, ReadOptions(columns=columns))
    assert_table_read(run, table)
    assert "columns separated by whitespace" in run.notes
    assert any("no header line: 67 columns named column_0..column_66; map them by position" in n for n in run.notes)
    result = runner.invoke(app, ["info", str(path), "--columns", ",".join(f"{k}={v}" for k, v in columns.items())])
    assert result.exit_code == 0, result.output
    with pytest.raises(ConfigError, match=r"--columns 67=x: .* has 67 columns, so positions 0 to 66"):
        read_run(path, ReadOptions(columns={"0": "time", "67": "x"}))


def test_whitespace_table_with_a_header(press: Run, tmp_path: Path) -> None:
    table = table_of(press)
    lines = ["  time      x        y        z       fx      fy      fz   "]
    lines += ["  ".join(f"{v:.17g}" for v in row) + "  " for row in table]
    path = tmp_path / "aligned.dat"
    path.write_text("\n".join(lines) + "\n")
    assert_table_read(read_run(path), table)


def test_prose_is_still_not_a_table(tmp_path: Path) -> None:
    path = tmp_path / "notes.txt"
    path.write_text("a plain text file\nwith words in it\nand no columns\n")
    with pytest.raises(LogError, match="cannot tell the delimiter"):
        read_run(path)


def test_european_csv_with_decimal_commas(press: Run, tmp_path: Path) -> None:
    """';' between fields and ',' as the decimal mark: the comma must not be taken as the delimiter."""
    table = table_of(press)
    lines = ["time;x;y;z;fx;fy;fz"] + [";".join(f"{v:.17g}".replace(".", ",") for v in row) for row in table]
    path = tmp_path / "euro.csv"
    path.write_text("\n".join(lines) + "\n")
    run = read_run(path)
    assert_table_read(run, table)
    assert "decimal commas (0,5 = 0.5) in a table delimited by ';'" in run.notes
    result = runner.invoke(app, ["info", str(path)])
    assert result.exit_code == 0 and "decimal commas" in result.output


@pytest.mark.parametrize("units", ["ms;mm;mm;mm;N;N;N", "[ms];(mm);[mm];mm;[N];N;N"])
def test_units_row_under_the_header(press: Run, tmp_path: Path, units: str) -> None:
    table = table_of(press)
    in_file = table * np.array([1e3, 1e3, 1e3, 1e3, 1, 1, 1])  # ms and mm in the file
    lines = ["time;x;y;z;fx;fy;fz", units] + [";".join(f"{v:.17g}" for v in row) for row in in_file]
    path = tmp_path / "units.csv"
    path.write_text("\n".join(lines) + "\n")
    run = read_run(path)
    np.testing.assert_allclose((run.pose.t_ns - run.pose.t_ns[0]) / 1e9, table[:, 0], atol=1e-9)
    np.testing.assert_allclose(run.pose.position_m, table[:, 1:4], rtol=1e-12)
    np.testing.assert_array_equal(run.wrench.force_n, table[:, 4:7])
    assert any(n.startswith("line 2 under the header gives the columns' units (time [") for n in run.notes), run.notes
    assert "pose: position from x, y, z in mm, converted to m" in run.notes
    assert "time from column 'time' in ms (from its units row)" in run.notes


def test_units_row_with_a_cell_it_does_not_know(tmp_path: Path) -> None:
    path = tmp_path / "units.csv"
    rows = "".join(f"{i * 0.01},{i},1,2,0,0,{i * 0.1}\n" for i in range(50))
    path.write_text("time,x,y,z,fx,fy,fz\ns,furlong,mm,mm,N,N,N\n" + rows)
    run = read_run(path)
    assert any("units row: 'furlong' not understood as units" in n for n in run.notes), run.notes


@pytest.mark.skipif(not UR5.is_file(), reason=f"{UR5} is absent (real recordings are not shipped)")
def test_ur5_netft_with_columns_by_position() -> None:
    result = runner.invoke(app, ["estimate", str(UR5), "--columns", UR5_COLUMNS])
    assert result.exit_code == 0, result.output
    assert "not identifiable" in result.output  # a stiff contact, as the real_logs README says
    run = read_run(UR5, ReadOptions(columns=dict(item.split("=") for item in UR5_COLUMNS.split(","))))
    assert len(run.pose) == len(run.wrench) == 318
    assert float(run.wrench.force_n[:, 2].min()) == pytest.approx(-49.9516, abs=1e-4)
