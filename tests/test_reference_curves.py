"""Reference curves for ``compare-data`` and ``calibrate``: refusals, coverage of the reference, valid JSON, BOM.

Every bad reference (or damaged ``outlet.csv``) is refused with one line naming
the file and the field, exit code 2, and nothing written. The run folders are
faked: an ``outlet.csv`` of equal samples is all ``compare-data`` reads. The
calibrations that go past the checks have their runs replaced by a stand-in that
writes such an ``outlet.csv`` (a whole discharge per evaluation is what
``tests/test_calibrate.py`` pays for).
"""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import numpy as np
import pytest
from cli_errors import one_line_error as _error

from fipyseg import calibrate as calibration
from fipyseg.cli import main
from fipyseg.discharge import nrmse, read_curve
from fipyseg.scene import read_scene_file

BOM = b"\xef\xbb\xbf"
CASE = "short-funnel-r4.3-w0.20"
CASE_B = "short-funnel-r4.3-w0.50"
HEADER = "mass_discharged,normalized_fines\n"


def _strict_json(text: str):
    """``json.loads`` that refuses NaN, Infinity and -Infinity (not JSON)."""

    def refuse(name: str):
        raise ValueError(f"not JSON: {name}")

    return json.loads(text, parse_constant=refuse)


def _outlet_run(path: Path, ends, values) -> Path:
    """A run folder holding only an ``outlet.csv``: samples ending at ``ends`` (fraction discharged)."""
    path.mkdir()
    with open(path / "outlet.csv", "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["sample", "mass_discharged", "fines_fraction", "normalized_fines"])
        for k, (end, v) in enumerate(zip(ends, values, strict=True), start=1):
            w.writerow([k, end, 0.2 * v, v])
    return path


@pytest.fixture
def run(tmp_path) -> Path:
    """A whole discharge in 10 equal samples."""
    ends = np.linspace(0.1, 1.0, 10)
    return _outlet_run(tmp_path / "run", ends, 1.0 + 0.3 * np.cos(3.0 * ends))


# -- compare-data: refused references -----------------------------------------------------
BAD_REFERENCES = [
    # (name, CSV text, words the message must hold)
    ("nan_fines", HEADER + "0.1,1.0\n0.5,nan\n0.9,1.0\n", ["line 3", "normalized_fines", "finite", "nan"]),
    ("inf_mass", HEADER + "0.1,1.0\n0.5,1.0\ninf,1.0\n", ["line 4", "mass_discharged", "finite", "inf"]),
    ("minus_inf", HEADER + "0.1,-inf\n0.5,1.0\n0.9,1.0\n", ["line 2", "normalized_fines", "finite"]),
    ("negative_fines", HEADER + "0.1,1.0\n0.5,-0.2\n0.9,1.0\n", ["line 3", "normalized_fines", "at least 0"]),
    ("zero_fines", HEADER + "0.1,0\n0.5,0\n0.9,0.0\n", ["normalized_fines", "all 0", "mean"]),
    ("per_cent", HEADER + "5,1.2\n50,1.0\n95,0.8\n", ["mass_discharged", "[0, 1]", "per cent", "divide", "100"]),
    ("negative_mass", HEADER + "-0.1,1.2\n0.5,1.0\n0.9,0.8\n", ["mass_discharged", "[0, 1]", "-0.1"]),
    ("above_100", HEADER + "10,1.2\n150,1.0\n300,0.8\n", ["mass_discharged", "[0, 1]", "300"]),
    ("decreasing", HEADER + "0.1,1.2\n0.6,1.0\n0.4,0.8\n", ["line 4", "increase", "0.4 after 0.6"]),
    ("repeated", HEADER + "0.1,1.2\n0.5,1.0\n0.5,0.8\n0.9,1\n", ["line 4", "increase"]),
    ("two_points", HEADER + "0.1,1.2\n0.9,1.0\n", ["at least 3 rows", "got 2"]),
    ("header_only", HEADER, ["at least 3 rows", "got 0"]),
    ("empty", "", ["needs columns", "mass_discharged", "normalized_fines", "empty"]),
    ("no_fines_column", "mass_discharged,fines\n0.1,1\n0.5,1\n0.9,1\n", ["needs columns", "found: mass_discharged"]),
    ("no_mass_column", "x,normalized_fines\n0.1,1\n0.5,1\n0.9,1\n", ["needs columns", "mass_discharged"]),
    ("word", HEADER + "0.1,1.0\n0.5,high\n0.9,1.0\n", ["line 3", "normalized_fines", "a number", "'high'"]),
    ("blank_value", HEADER + "0.1,1.0\n,1.0\n0.9,1.0\n", ["line 3", "mass_discharged", "a number", "nothing"]),
    ("short_row", HEADER + "0.1,1.0\n0.5\n0.9,1.0\n", ["line 3", "normalized_fines", "nothing"]),
]


@pytest.mark.parametrize(("name", "text", "words"), BAD_REFERENCES, ids=[b[0] for b in BAD_REFERENCES])
def test_compare_data_refuses_a_bad_reference(tmp_path, capsys, run, name, text, words):
    ref = tmp_path / f"{name}.csv"
    ref.write_text(text)
    msg = _error(capsys, ["compare-data", str(run), str(ref)])
    assert msg.startswith(f"fipyseg: error: REFERENCE.csv: {ref}")  # the field, then the file
    for word in words:
        assert word in msg, msg
    assert sorted(p.name for p in run.iterdir()) == ["outlet.csv"]  # nothing written


def test_only_a_per_cent_looking_axis_is_told_to_divide_by_100(tmp_path, capsys, run):
    ref = tmp_path / "ref.csv"
    ref.write_text(HEADER + "0.5,1.2\n1.5,1.0\n2.5,0.8\n")  # max in (1, 100]: looks like per cent
    assert "divide the column by 100" in _error(capsys, ["compare-data", str(run), str(ref)])
    ref.write_text(HEADER + "0.5,1.2\n50,1.0\n101,0.8\n")  # beyond 100: not per cent either
    msg = _error(capsys, ["compare-data", str(run), str(ref)])
    assert "got 0.5 to 101" in msg and "per cent" not in msg and "divide" not in msg


def test_a_reference_that_is_not_utf8_text_is_one_line(tmp_path, capsys, run):
    ref = tmp_path / "latin.csv"
    ref.write_bytes(HEADER.encode() + "0.1,1.0\n0.5,1.0\n0.9,1.0 \xb5\n".encode("latin-1"))
    msg = _error(capsys, ["compare-data", str(run), str(ref)])
    assert "REFERENCE.csv" in msg and "UTF-8" in msg
    assert sorted(p.name for p in run.iterdir()) == ["outlet.csv"]


# -- compare-data: a damaged outlet.csv ---------------------------------------------------
OUTLET_HEAD = "sample,mass_discharged,fines_fraction,normalized_fines\n"
BAD_OUTLETS = [
    ("nan", OUTLET_HEAD + "1,0.5,0.2,1.0\n2,1.0,nan,nan\n", ["line 3", "finite"]),
    ("column", "sample,mass_discharged,normalized_fines\n1,0.5,1.0\n2,1.0,1.0\n", ["missing: fines_fraction"]),
    ("word", OUTLET_HEAD + "1,0.5,0.2,1.0\n2,half,0.2,1.0\n", ["line 3", "mass_discharged", "a number"]),
    ("back", OUTLET_HEAD + "1,0.5,0.2,1.0\n2,0.4,0.2,1.0\n", ["line 3", "increase"]),
    ("per_cent", OUTLET_HEAD + "1,50,0.2,1.0\n2,100,0.2,1.0\n", ["line 2", "[0, 1]"]),
]


@pytest.mark.parametrize(("name", "text", "words"), BAD_OUTLETS, ids=[b[0] for b in BAD_OUTLETS])
def test_compare_data_refuses_a_damaged_outlet_csv(tmp_path, capsys, name, text, words):
    folder = tmp_path / "run"
    folder.mkdir()
    (folder / "outlet.csv").write_text(text)
    ref = tmp_path / "ref.csv"
    ref.write_text(HEADER + "0.1,1.0\n0.5,1.0\n0.9,1.0\n")
    msg = _error(capsys, ["compare-data", str(folder), str(ref)])
    assert msg.startswith("fipyseg: error: RUN_DIR:") and "outlet.csv" in msg
    for word in words:
        assert word in msg, msg
    assert [p.name for p in folder.iterdir()] == ["outlet.csv"]


# -- coverage of the reference --------------------------------------------------------------
def _reference(path: Path, x, y, bom: bool = False) -> Path:
    text = HEADER + "".join(f"{float(a)!r},{float(b)!r}\n" for a, b in zip(x, y, strict=True))
    path.write_bytes((BOM if bom else b"") + text.encode())
    return path


def _midpoints(ends):
    ends = np.asarray(ends, dtype=float)
    return 0.5 * (np.r_[0.0, ends[:-1]] + ends)


def test_a_run_that_stops_early_is_scored_on_all_points_and_warned_about(tmp_path, capsys):
    # a run stopped at 20 % discharged against a curve to 95 %
    ends, values = [0.05, 0.1, 0.15, 0.2], [1.3, 1.1, 1.0, 0.9]
    run = _outlet_run(tmp_path / "run", ends, values)
    rx = np.linspace(0.025, 0.95, 12)
    ry = 1.0 + 0.4 * (rx - 0.5) ** 2
    ref = _reference(tmp_path / "dem.csv", rx, ry)
    assert main(["compare-data", str(run), str(ref)]) == 0
    out, err = capsys.readouterr()
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("fipyseg: warning: "), err
    covered = rx <= 0.2
    m = int(covered.sum())
    assert f"{len(rx) - m} of {len(rx)} reference points lie beyond the last sample" in lines[0]
    assert "0-20.0% discharged" in lines[0] and "2.5%-95.0%" in lines[0]
    result = _strict_json((run / "comparison_dem.json").read_text())
    # expected by hand: the simulated midpoints interpolated at the reference points, held beyond the ends
    at = np.interp(rx, _midpoints(ends), values)
    whole = np.sqrt(np.mean((at - ry) ** 2)) / ry.mean() * 100
    part = np.sqrt(np.mean((at[covered] - ry[covered]) ** 2)) / ry[covered].mean() * 100
    assert result["nrmse_percent"] == pytest.approx(whole, rel=1e-12)
    assert result["nrmse_covered_percent"] == pytest.approx(part, rel=1e-12)
    assert f"NRMSE over the {m} covered points {part:.3g} %" in lines[0]
    cov = result["coverage"]
    assert cov["run"] == [0.0, 0.2] and cov["reference"] == pytest.approx([0.025, 0.95])
    assert cov["fraction"] == pytest.approx((0.2 - 0.025) / (0.95 - 0.025))
    assert cov["points"] == m and cov["reference_points"] == len(rx)
    assert result["warning"] == lines[0].removeprefix("fipyseg: warning: ")
    assert f"NRMSE = {whole:.1f} % over {len(rx)} reference points" in out


def test_a_run_that_covers_the_reference_gives_no_warning(tmp_path, capsys, run):
    rx = np.linspace(0.05, 0.95, 10)
    ref = _reference(tmp_path / "ref.csv", rx, 1.0 + 0.1 * rx)
    assert main(["compare-data", str(run), str(ref)]) == 0
    assert capsys.readouterr().err == ""
    result = _strict_json((run / "comparison_ref.json").read_text())
    assert result["warning"] is None
    assert result["coverage"]["fraction"] == 1.0 and result["coverage"]["points"] == 10
    assert result["nrmse_covered_percent"] == pytest.approx(result["nrmse_percent"], rel=1e-12)


def test_the_comparison_is_valid_json_when_a_score_is_not_a_number(tmp_path, capsys):
    # the covered reference points hold no fines: their NRMSE has no normalisation, written as null
    run = _outlet_run(tmp_path / "run", [0.1, 0.2], [0.0, 0.1])
    ref = _reference(tmp_path / "ref.csv", [0.05, 0.15, 0.6, 0.9], [0.0, 0.0, 1.0, 2.0])
    assert main(["compare-data", str(run), str(ref)]) == 0
    text = (run / "comparison_ref.json").read_text()
    assert "NaN" not in text and "Infinity" not in text
    result = _strict_json(text)
    assert result["nrmse_covered_percent"] is None
    assert math.isfinite(result["nrmse_percent"]) and result["warning"]
    assert "NRMSE over the" not in result["warning"]  # no number to give
    capsys.readouterr()


def test_the_strict_parser_refuses_what_python_json_writes_for_nan():
    with pytest.raises(ValueError, match="NaN"):
        _strict_json(json.dumps({"nrmse_percent": math.nan}))
    with pytest.raises(ValueError, match="Infinity"):
        _strict_json(json.dumps({"nrmse_percent": math.inf}))


def test_json_text_writes_non_finite_numbers_as_null():
    from fipyseg.output import json_text

    data = {"a": math.nan, "b": [np.float64(np.inf), 1.5, np.int64(3)], "c": {"d": -math.inf, "e": np.bool_(True)}}
    assert _strict_json(json_text(data)) == {"a": None, "b": [None, 1.5, 3], "c": {"d": None, "e": True}}


# -- byte-order marks -------------------------------------------------------------------------
def test_a_reference_and_an_outlet_csv_with_a_bom_are_read(tmp_path, capsys, run):
    rx = np.linspace(0.05, 0.95, 7)
    plain = _reference(tmp_path / "plain.csv", rx, 1.0 + 0.2 * rx)
    marked = _reference(tmp_path / "marked.csv", rx, 1.0 + 0.2 * rx, bom=True)
    assert marked.read_bytes().startswith(BOM)
    for x, y in zip(read_curve(plain), read_curve(marked), strict=True):
        np.testing.assert_array_equal(x, y)
    # through the command line, with a BOM before the outlet.csv's header as well
    (run / "outlet.csv").write_bytes(BOM + (run / "outlet.csv").read_bytes())
    assert main(["compare-data", str(run), str(plain)]) == 0
    assert main(["compare-data", str(run), str(marked)]) == 0
    capsys.readouterr()
    a = _strict_json((run / "comparison_plain.json").read_text())
    b = _strict_json((run / "comparison_marked.json").read_text())
    assert a["simulated_samples"] == 10 and a["reference_points"] == 7
    assert b["nrmse_percent"] == a["nrmse_percent"] and b["coverage"] == a["coverage"]


def test_a_scene_file_with_a_bom_is_read(tmp_path, capsys):
    text = '[geometry]\npreset = "sheared-column"\n[mixture]\nomega0 = 0.3\n'
    plain, marked = tmp_path / "plain.toml", tmp_path / "marked.toml"
    plain.write_text(text)
    marked.write_bytes(BOM + text.encode())
    expected = {"geometry": {"preset": "sheared-column"}, "mixture": {"omega0": 0.3}}
    assert read_scene_file(marked) == read_scene_file(plain) == expected
    # through the command line: the value is what is wrong, not the file
    marked.write_bytes(BOM + text.replace("0.3", '"a lot"').encode())
    msg = _error(capsys, ["run", str(marked), "--out", str(tmp_path / "o")])
    assert "mixture.omega0" in msg and "TOML" not in msg
    assert not (tmp_path / "o").exists()


def test_a_cases_file_with_a_bom_is_read(tmp_path, capsys):
    ref = _reference(tmp_path / "ref.csv", [0.1, 0.5, 0.9], [1.2, 1.0, 0.8], bom=True)
    cases = tmp_path / "cases.toml"
    cases.write_bytes(BOM + f'[[case]]\nname = "bom"\nscene = "{CASE}"\nreference = "{ref.name}"\n'.encode())
    (case,) = calibration.read_case_file(cases)
    assert case.name == "bom" and case.reference == ref
    # the command line reads the file and the reference, then refuses an --out that is a file
    out = tmp_path / "cal"
    out.write_text("a file of the user's")
    msg = _error(capsys, ["calibrate", "--cases", str(cases), "--out", str(out), "--no-progress"])
    assert "--out" in msg
    assert out.read_text() == "a file of the user's"


# -- calibrate ----------------------------------------------------------------------------------
@pytest.fixture
def no_runs(monkeypatch):
    """Any run of a calibration fails the test: refusals come before the first run."""

    def refuse(*args, **kwargs):
        raise AssertionError("a run started")

    monkeypatch.setattr(calibration, "evaluate", refuse)


CALIBRATE_CHECKS = {"nan_fines", "inf_mass", "zero_fines", "per_cent", "decreasing", "two_points", "no_fines_column"}
CALIBRATE_REFUSALS = [b for b in BAD_REFERENCES if b[0] in CALIBRATE_CHECKS | {"word"}]


@pytest.mark.parametrize(("name", "text", "words"), CALIBRATE_REFUSALS, ids=[b[0] for b in CALIBRATE_REFUSALS])
def test_calibrate_refuses_a_bad_reference_before_any_run(tmp_path, capsys, no_runs, name, text, words):
    ref = tmp_path / f"{name}.csv"
    ref.write_text(text)
    out = tmp_path / "cal"
    msg = _error(capsys, ["calibrate", "--case", f"{CASE}={ref}", "--out", str(out), "--no-progress"])
    assert msg.startswith(f"fipyseg: error: --case: reference of case '{CASE}': {ref}")
    for word in words:
        assert word in msg, msg
    assert not out.exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == [ref.name]


def _stand_in_runs(monkeypatch, end: float) -> None:
    """Replace every calibration run by an outlet.csv discharged to ``end``, best at |K| = 2 against a flat 1.

    The samples are equal (a tenth of the silo each), all of normalised fines
    1 + 0.05 ln(|K|/2), scored with the real NRMSE.
    """

    def evaluate(case, K, run_dir, reference):
        ends = np.arange(1, round(end * 10) + 1) / 10
        _outlet_run(Path(run_dir), ends, np.full(ends.size, 1.0 + 0.05 * math.log(-K / 2.0)))
        x, y = calibration.outlet_curve(run_dir)
        return calibration.Evaluation(case.name, K, nrmse(x, y, *reference), Path(run_dir), 0.01)

    monkeypatch.setattr(calibration, "evaluate", evaluate)


def _rows(path: Path) -> list[dict[str, str]]:
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


@pytest.mark.parametrize("end", [0.2, 1.0])
def test_calibrate_flags_a_case_whose_runs_cover_less_than_the_reference(tmp_path, capsys, monkeypatch, end):
    _stand_in_runs(monkeypatch, end)
    rx = np.linspace(0.05, 0.95, 10)
    ref = _reference(tmp_path / "ref.csv", rx, np.ones_like(rx))
    out = tmp_path / "cal"
    argv = ["calibrate", "--case", f"{CASE}={ref}", "--case", f"{CASE_B}={ref}", "--out", str(out)]
    argv += ["--jobs", "1", "--no-progress", "--bounds", "0.5", "8"]
    if end < 0.95:
        argv += ["--set", f"discharge.stop_fraction={end}"]  # else the default, 0.95
    assert main(argv) == 0
    std = capsys.readouterr()
    rows = {r["case"]: r for r in _rows(out / "calibration.csv")}
    assert list(rows) == [CASE, CASE_B]
    covered = int((rx <= end).sum())
    for r in rows.values():
        assert r["converged"] == "true" and float(r["K_best"]) == pytest.approx(-2.0, rel=0.02)
        if end < 0.95:
            assert float(r["coverage"]) == pytest.approx((end - 0.05) / 0.9, rel=1e-3)
            assert f"{10 - covered} of 10 reference points lie beyond the last sample" in r["warning"]
            assert r["warning"] in r["message"]
        else:
            assert float(r["coverage"]) == 1.0 and r["warning"] == "" and r["message"] == ""
    warned = [ln for ln in std.err.splitlines() if ln.startswith("fipyseg: warning:")]
    if end < 0.95:  # said before the first run, once per case, and repeated in the printed summary
        assert len(warned) == 2 and all("the runs stop at 20.0% discharged" in ln for ln in warned)
        assert std.out.count("lie beyond the last sample") == 2
    else:
        assert warned == [] and "beyond" not in std.out
    assert std.err.count("\n") == len(warned)
    for name in ("settings.json", "correlation.json"):
        text = (out / name).read_text()
        assert "NaN" not in text and "Infinity" not in text
        data = _strict_json(text)
    assert [c["coverage"] for c in data["cases"]] == pytest.approx([float(r["coverage"]) for r in rows.values()], 1e-3)
    assert all((c["warning"] is None) == (end >= 0.95) for c in data["cases"])
