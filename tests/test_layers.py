"""The layering of the packages and the value checks of fmu_src.

Read from the source (``ast``): nothing in ``controller/`` or
``plant_models/`` imports FMI libraries or the glue; nothing in ``fmu_src/``
imports ``scenarios`` or ``sac_fmu``; nothing in ``tests/`` and
``benchmarks/`` imports the other (shared helpers live in
:mod:`sac_fmu.testing`); no code or docstring of the packages points outside
the repository. And the checks of :mod:`fmu_src.validation` against their
definitions.
"""
from __future__ import annotations

import ast
import math
from pathlib import Path

import pytest

from fmu_src import validation as V

ROOT = Path(__file__).resolve().parents[1]


def _imports(folder: str) -> dict[str, set[str]]:
    """Top-level module names imported by each .py file of ``folder`` (also by ``import_module``)."""
    out = {}
    for f in sorted((ROOT / folder).rglob("*.py")):
        names = set()
        for node in ast.walk(ast.parse(f.read_text(encoding="utf-8"))):
            if isinstance(node, ast.Import):
                names |= {a.name.split(".")[0] for a in node.names}
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                names.add(node.module.split(".")[0])
            elif (isinstance(node, ast.Call) and getattr(node.func, "attr", None) == "import_module"
                  and node.args and isinstance(node.args[0], ast.Constant)
                  and isinstance(node.args[0].value, str)):
                names.add(node.args[0].value.split(".")[0])  # importlib.import_module("x.y")
        out[str(f.relative_to(ROOT))] = names
    return out


@pytest.mark.parametrize("folder, forbidden", [
    ("controller", {"fmpy", "pythonfmu", "libcosimpy", "fmu_src", "scenarios", "sac_fmu"}),
    ("plant_models", {"fmpy", "pythonfmu", "libcosimpy", "fmu_src", "scenarios", "sac_fmu"}),
    ("fmu_src", {"scenarios", "sac_fmu"}),
    ("scenarios", {"sac_fmu"}),
])
def test_lower_layers_do_not_import_upper_ones(folder, forbidden):
    bad = {f: sorted(names & forbidden) for f, names in _imports(folder).items()
           if names & forbidden}
    assert not bad, bad


def test_tests_and_benchmarks_do_not_import_each_other():
    test_modules = {f.stem for f in (ROOT / "tests").glob("*.py")}
    bench_modules = {f.stem for f in (ROOT / "benchmarks").glob("*.py")}
    bad = {f: sorted(n & test_modules) for f, n in _imports("benchmarks").items()
           if n & (test_modules | {"tests"})}
    bad.update({f: sorted(n & bench_modules) for f, n in _imports("tests").items()
                if n & (bench_modules | {"benchmarks"})})
    assert not bad, bad
    for f in (ROOT / "tests").glob("*.py"):  # no loading by path either
        text = f.read_text(encoding="utf-8")
        if f.name != Path(__file__).name and "benchmarks" in text:
            assert "spec_from_file_location" not in text and "sys.path" not in text, f.name


@pytest.mark.parametrize("folder", ["fmu_src", "scenarios", "sac_fmu"])
def test_no_reference_outside_the_repository(folder):
    for f in (ROOT / folder).rglob("*.py"):
        text = f.read_text(encoding="utf-8")
        for ref in ("../shared", "/work/shared", "CONTRACT.md", "paper-notes.md",
                    "pythonfmu-notes.md"):
            assert ref not in text, (f.relative_to(ROOT), ref)


# ------------------------------------------------------------------ fmu_src.validation
def test_check_value_converts_and_bounds_like_the_fmi_types():
    assert V.check_value("x", "Real", 2) == 2.0 and type(V.check_value("x", "Real", 2)) is float
    assert V.check_value("n", "Integer", 3, 1, 3) == 3
    assert V.check_value("b", "Boolean", 0) is False
    assert V.check_value("s", "String", "a") == "a"
    for typ, bad in (("Real", True), ("Real", "1"), ("Integer", 1.0), ("Integer", True),
                     ("Boolean", "yes"), ("String", 1)):
        with pytest.raises(TypeError, match=f"{typ.lower() if typ != 'Real' else 'real'}"):
            V.check_value("v", typ, bad)
    with pytest.raises(ValueError, match=r"x must be finite, got nan"):
        V.check_value("x", "Real", math.nan)
    with pytest.raises(ValueError, match=r"n must be <= 3, got 4"):
        V.check_value("n", "Integer", 4, 1, 3)
    with pytest.raises(ValueError, match=r"x must be >= 0.5, got 0.25"):
        V.check_value("x", "Real", 0.25, 0.5)
    assert V.check_real("y", math.inf, finite=False) == math.inf


def test_varspec_checks_through_the_validation_module():
    from fmu_src.fmi_base import VarSpec

    v = VarSpec("arm", "Real", "parameter", "tunable", "arm", start=0.5, unit="1", min=0.0,
                max=1.0)
    assert v.check_value(1) == 1.0
    with pytest.raises(ValueError, match=r"arm must be <= 1.0, got 1.5"):
        v.check_value(1.5)
    with pytest.raises(ValueError, match="causality must be one of"):
        VarSpec("x", "Real", "inside", "fixed", "x", start=0.0, unit="1")
    with pytest.raises(ValueError, match="unit must be one of"):
        VarSpec("x", "Real", "parameter", "fixed", "x", start=0.0, unit="furlong")


def test_number_and_range_checks_name_the_range():
    assert V.check_number("t", 2.0, lo=0.0, lo_open=True) == 2.0
    for bad in (0.0, -1.0, math.nan, math.inf, "2"):
        with pytest.raises(V.UsageError, match=r"t must be .*> 0 s"):
            V.check_number("t", bad, lo=0.0, lo_open=True, unit="s", error=V.UsageError)
    assert V.check_int_range("n", 24, 1, 24) == 24
    for bad in (0, 25, 2.0, True):
        with pytest.raises(ValueError, match=r"n must be an integer in \[1, 24\]"):
            V.check_int_range("n", bad, 1, 24)
    with pytest.raises(ValueError, match="mode must be one of a, b; got 'c'"):
        V.check_choice("mode", "c", ("a", "b"))


# ------------------------------------------------------------------ stale text
def test_capacity_descriptions_give_the_declared_range():
    from fmu_src.sac_controller_slave import controller_variables

    for cap in (4, 12):
        rows = {v.name: v for v in controller_variables(cap)}
        for name in ("n_max", "n_init"):
            assert rows[name].max == cap
            assert f"allowed [1, {cap}]" in rows[name].description, rows[name].description
            assert "24" not in rows[name].description


def test_build_defaults_to_the_controllers_default_capacity():
    from controller.parameters import SPEC_BY_NAME

    from fmu_src import build

    assert build.default_capacity() == SPEC_BY_NAME["n_max"].default
    specs = {s.model_identifier: s for s in build.fmu_specs()}
    ctl = specs["SupervisoryAdaptiveController"]
    assert sum(v.name.startswith("a[") for v in ctl.variables) == build.default_capacity()


def test_no_function_level_imports_of_the_package_in_controller():
    """The controller FMU bundles ``controller`` under a private alias
    (``fmu_src.fmi_base.import_bundled``): an import of the package made inside a
    function, at call time, finds no ``controller`` there (a host without the checkout
    fails the step). Every such import is at module level."""
    import ast

    root = Path(__file__).resolve().parents[1] / "controller"
    late = []
    for f in sorted(root.glob("*.py")):
        tree = ast.parse(f.read_text())
        for fn in ast.walk(tree):
            if not isinstance(fn, (ast.FunctionDef, ast.AsyncFunctionDef)):
                continue
            for node in ast.walk(fn):
                if isinstance(node, ast.ImportFrom) and (
                        node.level > 0 or (node.module or "").split(".")[0] == "controller"):
                    late.append(f"{f.name}:{node.lineno}")
                if isinstance(node, ast.Import) and any(
                        a.name.split(".")[0] == "controller" for a in node.names):
                    late.append(f"{f.name}:{node.lineno}")
    assert late == []
