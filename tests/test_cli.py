"""The ``sac-fmu`` command line: misuse gets one line naming the problem and the fix.

Each misuse a first-time user tries (a run before the build, a capacity out
of range, an unknown plant, a folder given to ``validate``, a negative stop
time) must exit non-zero with one line on stderr, no traceback, and nothing
written. None of these tests builds an FMU: the checks come before any work,
so empty files stand in for the FMUs where only their names matter.
"""
from __future__ import annotations

import importlib.util
import subprocess
import sys
from pathlib import Path

import pytest

from fmu_src.master import CONTROLLER_FMU, PLANT_FMUS, TUNABLE_PLANT_FMU
from fmu_src.validation import MissingFmuError, UsageError
from sac_fmu import cli

ALL_FMUS = (CONTROLLER_FMU, TUNABLE_PLANT_FMU, *PLANT_FMUS.values())


def _fake_dist(folder: Path, names=ALL_FMUS) -> Path:
    """A folder with empty files named like the built FMUs."""
    folder.mkdir(parents=True, exist_ok=True)
    for name in names:
        (folder / name).write_bytes(b"")
    return folder


def _one_line_error(capsys, rc: int) -> str:
    out, err = capsys.readouterr()
    assert rc == 2
    assert "Traceback" not in err
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    return lines[0]


def test_run_before_build_names_the_fix_and_leaves_no_results_folder(tmp_path, capsys):
    results = tmp_path / "results"
    rc = cli.main(["run", "table2", "--dist", str(tmp_path / "dist"), "--results", str(results)])
    line = _one_line_error(capsys, rc)
    assert "no FMUs in" in line and "sac-fmu build" in line, line
    assert not results.exists()


def test_run_with_some_fmus_missing_names_them(tmp_path, capsys):
    dist = _fake_dist(tmp_path / "dist", [CONTROLLER_FMU])
    rc = cli.main(["run", "table2", "--dist", str(dist), "--results", str(tmp_path / "r")])
    line = _one_line_error(capsys, rc)
    assert PLANT_FMUS["mid"] in line and CONTROLLER_FMU not in line.split("lacks")[1], line
    assert not (tmp_path / "r").exists()


def test_run_before_build_as_a_process_exits_2_with_one_line(tmp_path):
    r = subprocess.run([sys.executable, "-m", "sac_fmu.cli", "run", "table2"], cwd=tmp_path,
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 2
    assert r.stderr.strip() == "sac-fmu run: error: no FMUs in dist/: run `sac-fmu build` first"
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("n_max", ["0", "100", "-3"])
def test_build_refuses_a_capacity_out_of_range_before_any_work(tmp_path, capsys, n_max):
    out = tmp_path / "dist"
    rc = cli.main(["build", "--n-max", n_max, "--out", str(out)])
    line = _one_line_error(capsys, rc)
    assert "[1, 24]" in line and f"got {n_max}" in line, line
    assert not out.exists()


def test_build_all_refuses_the_same_capacities(tmp_path):
    from fmu_src.build import build_all

    for bad in (0, 25, 2.5, True):
        with pytest.raises(UsageError, match=r"\[1, 24\]"):
            build_all(tmp_path / "dist", n_max=bad)
    assert not (tmp_path / "dist").exists()


def test_ssp_with_an_unknown_plant_lists_the_plants_found(tmp_path, capsys):
    dist = _fake_dist(tmp_path / "dist")
    out = tmp_path / "x.ssp"
    rc = cli.main(["ssp", "--dist", str(dist), "--plant", "CMMPlant_nope", "--out", str(out)])
    line = _one_line_error(capsys, rc)
    assert "CMMPlant_nope.fmu" in line
    for name in ALL_FMUS[1:]:
        assert Path(name).stem in line, line
    assert "SupervisoryAdaptiveController" not in line  # plants only
    assert not out.exists()


def test_ssp_before_build_says_to_build(tmp_path, capsys):
    rc = cli.main(["ssp", "--dist", str(tmp_path / "dist"), "--out", str(tmp_path / "x.ssp")])
    assert "run `sac-fmu build --out" in _one_line_error(capsys, rc)


@pytest.mark.parametrize("stop", ["-1", "0", "nan", "inf"])
def test_ssp_refuses_a_stop_time_not_above_zero(tmp_path, capsys, stop):
    dist = _fake_dist(tmp_path / "dist")
    out = tmp_path / "x.ssp"
    rc = cli.main(["ssp", "--dist", str(dist), "--stop-time", stop, "--out", str(out)])
    line = _one_line_error(capsys, rc)
    assert "stop_time must be" in line and "> 0 s" in line, line
    assert not out.exists()


def test_validate_a_folder_says_so_and_lists_its_fmus(tmp_path, capsys):
    dist = _fake_dist(tmp_path / "dist")
    line = _one_line_error(capsys, cli.main(["validate", str(dist)]))
    assert "is a folder" in line
    for name in ALL_FMUS:
        assert name in line, line


def test_validate_an_empty_folder_and_a_missing_file(tmp_path, capsys):
    (tmp_path / "empty").mkdir()
    line = _one_line_error(capsys, cli.main(["validate", str(tmp_path / "empty")]))
    assert "is a folder" in line and "no .fmu file" in line and "sac-fmu build" in line
    line = _one_line_error(capsys, cli.main(["validate", str(tmp_path / "nope.fmu")]))
    assert "no such file" in line and "nope.fmu" in line


def test_help_lists_every_subcommand_without_rest_markup(capsys):
    with pytest.raises(SystemExit) as e:
        cli.main(["--help"])
    assert e.value.code == 0
    text = capsys.readouterr().out
    assert "``" not in text and ":func:" not in text
    names = ["build", "run", "validate", "ssp"]
    if importlib.util.find_spec("sac_fmu.campaign") is not None:
        names.append("campaign")
    for name in names:
        assert f"\n    {name} " in text, (name, text)


@pytest.mark.parametrize("command, defaults", [
    ("run", ["(default: dist)", "(default: results)"]),
    ("ssp", ["(default: dist)", "(default: CMMPlant_mid)", "(default: dist/table2.ssp)",
             "(default: 2.0)"]),
    ("build", ["(default: dist)"]),
])
def test_subcommand_help_shows_defaults(capsys, command, defaults):
    with pytest.raises(SystemExit):
        cli.main([command, "--help"])
    text = " ".join(capsys.readouterr().out.split())  # argparse wraps lines
    for d in defaults:
        assert d in text, (d, text)
    if command == "run":
        assert "for tests" not in text
        assert "SCENARIO-short/" in text.replace("- ", "-")  # argparse breaks at hyphens
        assert "not the documented results" in text
        for name in cli.SCENARIOS:
            assert name in text


def test_unknown_scenario_is_refused_with_the_list(capsys):
    with pytest.raises(SystemExit) as e:
        cli.main(["run", "tabel2"])
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert "tabel2" in err and "table2" in err and "Traceback" not in err


# ------------------------------------------------------------------ run: where results go
@pytest.fixture
def fake_scenario(tmp_path, monkeypatch):
    """A scenario module that writes one file (or fails when asked)."""
    mod = tmp_path / "mods" / "sacfmu_fake_scenario.py"
    mod.parent.mkdir()
    mod.write_text(
        "from pathlib import Path\n"
        "def run(dist, out, short=False):\n"
        "    out = Path(out)\n"
        "    out.mkdir(parents=True, exist_ok=True)\n"
        "    (out / 'data.csv').write_text('short' if short else 'full')\n"
        "    if (Path(dist) / 'FAIL').exists():\n"
        "        raise RuntimeError('scenario failed half-way')\n"
        "    return 'line 1 of the summary\\nline 2 of the summary'\n")
    monkeypatch.syspath_prepend(str(mod.parent))
    monkeypatch.setitem(cli.SCENARIOS, "fake", "sacfmu_fake_scenario")
    return _fake_dist(tmp_path / "dist")


def test_short_run_has_its_own_folder_and_the_path_is_printed_last(tmp_path, capsys,
                                                                   fake_scenario):
    res = tmp_path / "results"
    args = ["run", "fake", "--dist", str(fake_scenario), "--results", str(res)]
    assert cli.main(args) == 0
    assert cli.main(args + ["--short"]) == 0
    assert (res / "fake" / "data.csv").read_text() == "full"
    assert (res / "fake-short" / "data.csv").read_text() == "short"
    out = capsys.readouterr().out.strip().splitlines()
    assert out[-1] == f"results written to {res / 'fake-short'}/"
    assert out[-2] == "line 2 of the summary"
    assert sorted(p.name for p in res.iterdir()) == ["fake", "fake-short"]


def test_a_failed_run_leaves_the_previous_results_and_nothing_half_written(tmp_path,
                                                                           fake_scenario):
    res = tmp_path / "results"
    args = ["run", "fake", "--dist", str(fake_scenario), "--results", str(res)]
    assert cli.main(args) == 0
    (fake_scenario / "FAIL").write_text("")
    with pytest.raises(RuntimeError, match="half-way"):  # a bug keeps its traceback
        cli.main(args)
    assert sorted(p.name for p in res.iterdir()) == ["fake"]
    assert (res / "fake" / "data.csv").read_text() == "full"


def test_a_failed_first_run_leaves_no_results_folder(tmp_path, fake_scenario):
    (fake_scenario / "FAIL").write_text("")
    res = tmp_path / "results"
    with pytest.raises(RuntimeError):
        cli.main(["run", "fake", "--dist", str(fake_scenario), "--results", str(res)])
    assert not res.exists()


# ------------------------------------------------------------------ library errors
def test_library_errors_are_builtin_subclasses(tmp_path):
    from fmu_src.master import open_controller, open_plant

    with pytest.raises(MissingFmuError) as e:
        open_controller(tmp_path, {})
    assert isinstance(e.value, FileNotFoundError) and isinstance(e.value, ValueError)
    with pytest.raises(FileNotFoundError, match="sac-fmu build"):
        open_plant(tmp_path, "mid")
    with pytest.raises(ValueError, match="preset must be one of"):
        open_plant(tmp_path, "middle")


def test_build_help_states_the_capacity_limit_of_the_controller(capsys):
    from controller.parameters import N_MAX_LIMIT

    with pytest.raises(SystemExit):
        cli.main(["build", "--help"])
    assert f"1 to {N_MAX_LIMIT}" in " ".join(capsys.readouterr().out.split())
