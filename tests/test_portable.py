"""The FMUs on hosts that lack a piece of their Python runtime, and the platforms they claim.

Each piece the controller FMU needs (libpython, a libpython of its Python
version, the standard library, numpy, scipy) is hidden in a mount namespace
(``unshare -m`` and bind mounts of empty folders, as root) and the FMU is
instantiated by a C host (compiled here), by ecos and by Python hosts (fmpy;
a ctypes host for numpy, which fmpy itself needs). Reference: the same host
with nothing hidden instantiates and steps the FMU; with a piece hidden,
fmi2Instantiate must return NULL and the host's logger must get one line
naming the missing piece and where the loader looked, and the host process
must not be killed (before the loader, a hidden build Python killed the host
in Py_Initialize: "Fatal Python error: init_fs_encoding").
"""
from __future__ import annotations

import json
import os
import shlex
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

pytestmark = pytest.mark.fmu

MI = "SupervisoryAdaptiveController"
H = 0.0025

_PROBE = r'''
#include "fmi2_host.h"
static void logger(void *e, const char *i, int s, const char *c, const char *m, ...)
{
    va_list ap;
    va_start(ap, m);
    printf("LOG %d %s: ", s, c);
    vprintf(m, ap);
    printf("\n");
    fflush(stdout);
    va_end(ap);
}
int main(int argc, char **argv)
{
    /* probe <binary.so> <resource-uri> <guid> <steps> */
    void *h = dlopen(argv[1], RTLD_NOW | RTLD_LOCAL);
    if (!h) { printf("DLOPEN-FAILED %s\n", dlerror()); return 3; }
    Fmi2 f;
    fmi2_bind(h, &f);
    CB cb = {logger, calloc, free, NULL, NULL};
    C c = f.inst("probe", 1, argv[3], argv[2], &cb, 0, 0);
    if (!c) { printf("INSTANCE-NULL\n"); return 4; }
    printf("INSTANCE-OK\n");
    fflush(stdout);
    int n = atoi(argv[4]);
    if (f.setup(c, 0, 0.0, 0.0, 0, 0.0) || f.enter(c) || f.leave(c)) return 5;
    for (int k = 0; k < n; k++)
        if (f.dostep(c, k * 0.0025, 0.0025, 1)) return 7;
    if (f.term(c)) return 8;
    f.freei(c);
    printf("DONE\n");
    return 0;
}
'''

#: A Python host without fmpy (fmpy needs numpy): fmi2Instantiate through ctypes.
_CTYPES_HOST = r'''
import ctypes, sys
so, uri, guid = sys.argv[1:4]
# (the logger is variadic; the loader's lines come as "%s", message: on x86-64
# the first variadic pointer is passed like a sixth argument)
LOGGER = ctypes.CFUNCTYPE(None, ctypes.c_void_p, ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p,
                          ctypes.c_char_p, ctypes.c_char_p)
class CB(ctypes.Structure):
    _fields_ = [("logger", LOGGER), ("allocateMemory", ctypes.c_void_p),
                ("freeMemory", ctypes.c_void_p), ("stepFinished", ctypes.c_void_p),
                ("env", ctypes.c_void_p)]
def log(env, inst, status, cat, fmt, arg):
    msg = arg.decode() if fmt == b"%s" and arg else fmt.decode()
    print("LOG", status, cat.decode(), msg, flush=True)
libc = ctypes.CDLL(None)
cb = CB(LOGGER(log), ctypes.cast(libc.calloc, ctypes.c_void_p),
        ctypes.cast(libc.free, ctypes.c_void_p), None, None)
lib = ctypes.CDLL(so)
lib.fmi2Instantiate.restype = ctypes.c_void_p
lib.fmi2Instantiate.argtypes = [ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p, ctypes.c_char_p,
                                ctypes.POINTER(CB), ctypes.c_int, ctypes.c_int]
c = lib.fmi2Instantiate(b"pyhost", 1, guid.encode(), uri.encode(), ctypes.byref(cb), 0, 0)
print("INSTANCE-OK" if c else "INSTANCE-NULL", flush=True)
sys.exit(0 if c else 4)
'''

_FMPY_HOST = r'''
import sys
from fmpy import read_model_description
from fmpy.fmi2 import FMU2Slave
d = sys.argv[1]
md = read_model_description(d)
f = FMU2Slave(guid=md.guid, unzipDirectory=d, modelIdentifier=md.coSimulation.modelIdentifier,
              instanceName="fmpyhost")
try:
    f.instantiate(loggingOn=False)
except Exception as exc:
    print("INSTANCE-NULL", exc, flush=True)
    sys.exit(4)
print("INSTANCE-OK", flush=True)
f.setupExperiment(startTime=0.0); f.enterInitializationMode(); f.exitInitializationMode()
for k in range(5):
    f.doStep(k * 0.0025, 0.0025)
f.terminate(); f.freeInstance()
print("DONE")
'''


def _unshare_works() -> str | None:
    """None if ``unshare -m`` with bind mounts works here, else the reason."""
    if shutil.which("unshare") is None:
        return "no unshare command"
    if os.geteuid() != 0:
        return "unshare -m and bind mounts need root"
    r = subprocess.run(["unshare", "-m", "sh", "-c", "mount --bind / /mnt && true"],
                       capture_output=True, text=True)
    return None if r.returncode == 0 else f"unshare -m not permitted: {r.stderr.strip()}"


_NO_UNSHARE = _unshare_works()
needs_unshare = pytest.mark.skipif(_NO_UNSHARE is not None, reason=str(_NO_UNSHARE))


def clean_env(**extra: str) -> dict:
    """Environment of a host that knows nothing of the build's Python."""
    env = {k: v for k, v in os.environ.items()
           if k not in ("PYTHONPATH", "LD_PRELOAD", "PYTHONHOME", "VIRTUAL_ENV")
           and not k.startswith("PYENV")}
    env["PATH"] = "/usr/bin:/bin"
    env.update(extra)
    return env


def hidden_run(cmd: list, hide=(), over: dict | None = None, empty: Path | None = None,
               env: dict | None = None, timeout: float = 300,
               cwd: Path | None = None) -> subprocess.CompletedProcess:
    """Run ``cmd`` in a mount namespace with ``hide`` covered by an empty folder.

    ``over`` maps a target path to a file bound over it (e.g. another libpython).
    """
    mounts = [f"mount --bind {shlex.quote(str(empty))} {shlex.quote(str(p))}" for p in hide]
    mounts += [f"mount --bind {shlex.quote(str(src))} {shlex.quote(str(dst))}"
               for dst, src in (over or {}).items()]
    script = " && ".join(mounts + ['exec "$@"'])
    return subprocess.run(["unshare", "-m", "sh", "-c", script, "sh", *map(str, cmd)],
                          capture_output=True, text=True, env=env or clean_env(),
                          timeout=timeout, cwd=cwd)


class Unzipped:
    """An unzipped FMU: front binary, resource URI, GUID and recorded build environment."""

    def __init__(self, fmu: Path, dest: Path):
        from fmpy import read_model_description

        with zipfile.ZipFile(fmu) as z:
            z.extractall(dest)
        md = read_model_description(str(fmu))
        self.dir = dest
        self.mi = md.coSimulation.modelIdentifier
        self.guid = md.guid
        self.so = dest / "binaries" / "linux64" / f"{self.mi}.so"
        self.uri = (dest / "resources").as_uri()
        self.env = json.loads((dest / "resources" / f"{self.mi}_buildenv.json").read_text())

    def site_dirs(self, package: str) -> list:
        """Every folder ``<site>/<package>`` the embedded interpreter could import."""
        home = Path(self.env["python_home"])
        ver = ".".join(self.env["python_version"].split(".")[:2])
        sites = [home / "lib" / f"python{ver}" / "site-packages", *map(Path,
                                                                        self.env["site_packages"])]
        return [s / package for s in dict.fromkeys(sites) if (s / package).is_dir()]


@pytest.fixture(scope="module")
def ctl(fmu_dir, tmp_path_factory) -> Unzipped:
    return Unzipped(fmu_dir / f"{MI}.fmu", tmp_path_factory.mktemp("ctl"))


@pytest.fixture(scope="module")
def probe(tmp_path_factory) -> Path:
    gcc = shutil.which("gcc")
    if gcc is None:
        pytest.skip("no gcc: the FMUs then work in Python hosts only")
    d = tmp_path_factory.mktemp("probe")
    (d / "probe.c").write_text(_PROBE)
    subprocess.run([gcc, "-O1", "-I", str(Path(__file__).parent), "-o", str(d / "probe"),
                    str(d / "probe.c"), "-ldl"], check=True,
                   capture_output=True)
    return d / "probe"


@pytest.fixture(scope="module")
def empty(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("empty")


def fake_libpython(folder: Path, version: str) -> Path:
    """A shared library whose ``Py_GetVersion()`` says ``version`` (nothing else)."""
    src = folder / "fakepy.c"
    src.write_text('const char *Py_GetVersion(void) { return "%s (fake)"; }\n' % version)
    out = folder / "libpython-fake.so"
    subprocess.run([shutil.which("gcc") or "gcc", "-shared", "-fPIC", "-o", str(out), str(src)],
                   check=True, capture_output=True)
    return out


def assert_refused(r: subprocess.CompletedProcess, *parts: str) -> None:
    """NULL instance, the host alive, one error log line naming the miss."""
    out = r.stdout + r.stderr
    assert r.returncode == 4 and "INSTANCE-NULL" in r.stdout, out[-3000:]
    assert "Fatal Python error" not in out, out[-3000:]
    lines = [ln for ln in r.stdout.splitlines() if ln.startswith("LOG 3") and "sac-fmu:" in ln]
    assert lines, out[-3000:]
    for p in parts:
        assert p in lines[0], (p, lines[0])


def _c_host(probe: Path, u: Unzipped, steps: int = 3) -> list:
    return [probe, u.so, u.uri, u.guid, str(steps)]


# ---------------------------------------------------------------- C host
@needs_unshare
def test_c_host_reference_nothing_hidden(probe, ctl, empty, tmp_path):
    # the harness itself (a bind mount over an unrelated folder) changes nothing
    (tmp_path / "other").mkdir()
    r = hidden_run(_c_host(probe, ctl, 10), hide=[tmp_path / "other"], empty=empty)
    assert r.returncode == 0 and "INSTANCE-OK" in r.stdout and "DONE" in r.stdout, r.stderr[-3000:]
    assert "LOG 3" not in r.stdout, r.stdout


@needs_unshare
def test_c_host_build_python_hidden_another_libpython_present(probe, ctl, empty):
    """The case that killed the host: the build prefix gone, /usr/lib's libpython3.11 there."""
    r = hidden_run(_c_host(probe, ctl), hide=[ctl.env["python_home"]], empty=empty)
    assert_refused(r, "libpython 3.11 not found", f"no file {ctl.env['libpython']}")


@needs_unshare
def test_c_host_libpython_of_another_version(probe, ctl, empty, tmp_path):
    fake = fake_libpython(tmp_path, "3.12.1")
    r = hidden_run(_c_host(probe, ctl), over={ctl.env["libpython"]: fake}, empty=empty)
    assert_refused(r, f"{ctl.env['libpython']} is Python 3.12.1",
                   f"built with Python {ctl.env['python_version']}")


@needs_unshare
def test_c_host_other_micro_version_is_accepted_with_a_warning(probe, ctl, empty):
    other = Path("/usr/lib/x86_64-linux-gnu/libpython3.11.so.1.0")
    if not other.is_file() or other.resolve() == Path(ctl.env["libpython"]).resolve():
        pytest.skip("no second libpython3.11 on this machine")
    r = hidden_run(_c_host(probe, ctl, 10), over={ctl.env["libpython"]: other}, empty=empty)
    warn = [ln for ln in r.stdout.splitlines() if ln.startswith("LOG 1") and "sac-fmu:" in ln]
    if "is Python " + ctl.env["python_version"] in r.stdout:
        pytest.skip("the second libpython3.11 has the build's micro version")
    assert r.returncode == 0 and "DONE" in r.stdout, (r.stdout + r.stderr)[-3000:]
    assert warn and f"built with Python {ctl.env['python_version']}" in warn[0], r.stdout


@needs_unshare
def test_c_host_standard_library_hidden(probe, ctl, empty):
    ver = ".".join(ctl.env["python_version"].split(".")[:2])
    enc = Path(ctl.env["python_home"]) / "lib" / f"python{ver}" / "encodings"
    r = hidden_run(_c_host(probe, ctl), hide=[enc], empty=empty)
    assert_refused(r, "standard library is missing", f"no {enc}/__init__.py",
                   f"PYTHONHOME {ctl.env['python_home']}")


def test_c_host_wrong_pythonhome_from_the_environment(probe, ctl, tmp_path):
    # the user's PYTHONHOME is the one the interpreter would use: checked too
    r = subprocess.run(_c_host(probe, ctl), capture_output=True, text=True,
                       env=clean_env(PYTHONHOME=str(tmp_path)), timeout=300)
    assert_refused(r, "standard library is missing", f"PYTHONHOME {tmp_path}, from the environment")


@needs_unshare
@pytest.mark.parametrize("package", ["numpy", "scipy"])
def test_c_host_required_package_hidden(probe, ctl, empty, package):
    dirs = ctl.site_dirs(package)
    assert dirs, f"{package} not found where the build recorded it"
    r = hidden_run(_c_host(probe, ctl), hide=dirs, empty=empty)
    assert_refused(r, f"Python package '{package}' not found",
                   *(str(d.parent) for d in dirs))


@needs_unshare
def test_ecos_gets_the_log_line_when_the_build_python_is_hidden(fmu_dir, ctl, empty, ecos_cli,
                                                              tmp_path):
    """ecos (C++ host): the loader's line reaches its log instead of a fatal Python error.

    ecos 0.7 does not check the NULL instance and dies later of SIGFPE
    (a fault of that host, documented in docs/hosts.md); the FMU's part is the
    NULL return and the line.
    """
    r = hidden_run([ecos_cli, "simulate", "--path", fmu_dir / f"{MI}.fmu", "--stepSize", repr(H), "--stopTime",
                    "0.01", "--noParallel", "-l", "debug"], hide=[ctl.env["python_home"]],
                   empty=empty, env=clean_env(HOME=str(tmp_path)), cwd=tmp_path)
    out = r.stdout + r.stderr
    assert "Fatal Python error" not in out, out[-3000:]
    assert "fmi2Error sac-fmu: libpython 3.11 not found" in out, out[-3000:]


# ---------------------------------------------------------------- Python hosts
@needs_unshare
def test_fmpy_scipy_hidden(ctl, empty):
    r = hidden_run([sys.executable, "-c", _FMPY_HOST, ctl.dir], hide=ctl.site_dirs("scipy"),
                   empty=empty)
    out = r.stdout + r.stderr
    assert r.returncode == 4 and "INSTANCE-NULL" in r.stdout, out[-3000:]
    assert "sac-fmu: Python package 'scipy' not importable by Python" in out, out[-3000:]


def test_fmpy_reference_runs(ctl):
    r = subprocess.run([sys.executable, "-c", _FMPY_HOST, ctl.dir], capture_output=True,
                       text=True, timeout=300)
    assert r.returncode == 0 and "DONE" in r.stdout, (r.stdout + r.stderr)[-3000:]


@needs_unshare
def test_python_host_numpy_hidden(ctl, empty):
    r = hidden_run([sys.executable, "-c", _CTYPES_HOST, ctl.so, ctl.uri, ctl.guid],
                   hide=ctl.site_dirs("numpy"), empty=empty)
    out = r.stdout + r.stderr
    assert r.returncode == 4 and "INSTANCE-NULL" in r.stdout, out[-3000:]
    assert "LOG 3 logStatusError sac-fmu: Python package 'numpy' not importable" in out, out[-3000:]


def test_python_host_of_another_python_version_is_refused(ctl, tmp_path):
    """A loader recorded for Python 3.12 in this 3.11 fmpy process: refused, not loaded."""
    from fmu_src.build import HERE

    gcc = shutil.which("gcc")
    if gcc is None:
        pytest.skip("no gcc")
    copy = tmp_path / "ctl312"
    shutil.copytree(ctl.dir, copy)
    shim = copy / "binaries" / "linux64" / f"lib{MI}_pyload.so"
    subprocess.run([gcc, "-shared", "-fPIC", "-O2", '-DSACFMU_LIBPYTHON="/nowhere/libpython3.12.so"',
                    '-DSACFMU_PYTHONHOME="/nowhere"', '-DSACFMU_PYVERSION="3.12.0"',
                    "-o", str(shim), str(HERE / "pyload_shim.c"), "-ldl"], check=True,
                   capture_output=True)
    r = subprocess.run([sys.executable, "-c", _FMPY_HOST, copy], capture_output=True, text=True,
                       timeout=300)
    out = r.stdout + r.stderr
    assert r.returncode == 4, out[-3000:]
    assert "this FMU needs Python 3.12 (built with 3.12.0), but the host process already runs " \
           f"Python {sys.version.split()[0]}" in out, out[-3000:]


# ---------------------------------------------------------------- platforms
def test_fmus_claim_and_carry_linux64_only(fmu_dir):
    """pythonfmu ships binaries/win64; the FMUs carry (and fmpy lists) linux64 only."""
    import pythonfmu
    from fmpy import supported_platforms

    # the builder's source does carry win64 (so the check below is not vacuous)
    assert (Path(pythonfmu.__file__).parent / "resources" / "binaries" / "win64").is_dir()
    fmus = sorted(fmu_dir.glob("*.fmu"))
    assert len(fmus) >= 2
    for fmu in fmus:
        with zipfile.ZipFile(fmu) as z:
            names = z.namelist()
            md = z.read("modelDescription.xml").decode()
        platforms = {n.split("/")[1] for n in names if n.startswith("binaries/") and n.count("/") > 1}
        assert platforms == {"linux64"}, (fmu.name, platforms)
        assert "win64" not in md and "win32" not in md and "darwin" not in md
        assert supported_platforms(str(fmu)) == ["linux64"], fmu.name


# ---------------------------------------------------------------- standalone
@pytest.fixture(scope="module")
def replay_host(tmp_path_factory) -> Path:
    gcc = shutil.which("gcc")
    if gcc is None:
        pytest.skip("no gcc")
    d = tmp_path_factory.mktemp("replay")
    subprocess.run([gcc, "-O1", "-o", str(d / "replay"), str(Path(__file__).parent /
                                                               "replay_host.c"), "-ldl"],
                   check=True, capture_output=True)
    return d / "replay"


@pytest.fixture(scope="module")
def standalone(tmp_path_factory) -> Unzipped:
    from fmu_src.standalone import build_standalone

    d = tmp_path_factory.mktemp("standalone")
    fmu = build_standalone(d / "dist", n_max=8, compresslevel=1)  # (level 1: faster)
    return Unzipped(fmu, d / "unzipped")


def reference_inputs(md, n: int) -> tuple:
    """(y, u_ref, direction) rows of a Python closed loop (controller + plant, extended
    preset, moves both ways) and the Python controller's u: the independent reference."""
    from controller import SupervisoryAdaptiveController
    from plant_models import PRESETS

    sys.path.insert(0, str(Path(__file__).parent))
    from test_fmu_controller import closed_loop, start_parameters

    py = SupervisoryAdaptiveController(**start_parameters(md))
    rows = []

    def step(y, ur, d):
        rows.append((y, ur, d))
        return py.step(y, ur, d)

    u = [o["u"] for o in closed_loop(step, n, PRESETS["extended"])]
    return rows, u


def replay(host: Path, u: Unzipped, rows, outs: list, hide=(), empty=None) -> tuple:
    """Outputs ``outs`` (Real names) after each step of the replay host, and STEP_NS."""
    from fmpy import read_model_description

    md = read_model_description(str(u.dir))
    vr = {v.name: v.valueReference for v in md.modelVariables}
    cmd = [host, u.so, u.uri, u.guid, str(len(rows)), str(vr["y"]), str(vr["u_ref"]),
           str(vr["direction"]), *(str(vr[o]) for o in outs)]
    text = "".join(f"{float(y).hex()} {float(ur).hex()} {int(d)}\n" for y, ur, d in rows)
    if hide:
        mounts = [f"mount --bind {shlex.quote(str(empty))} {shlex.quote(str(p))}" for p in hide]
        r = subprocess.run(["unshare", "-m", "sh", "-c", " && ".join(mounts + ['exec "$@"']),
                            "sh", *map(str, cmd)], input=text, capture_output=True, text=True,
                           env=clean_env(), timeout=600)
    else:
        r = subprocess.run(list(map(str, cmd)), input=text, capture_output=True, text=True,
                           env=clean_env(), timeout=600)
    assert r.returncode == 0, r.stderr[-3000:]
    got = [[float.fromhex(x) for x in line.split()] for line in r.stdout.splitlines()]
    ns = int(r.stderr.split("STEP_NS")[1].split()[0])
    return got, ns


def test_standalone_carries_its_runtime_and_no_build_paths(standalone, ctl):
    home = standalone.dir / "resources" / "python"
    ver = ".".join(ctl.env["python_version"].split(".")[:2])
    assert (home / "lib" / Path(ctl.env["libpython"]).name).is_file()
    assert (home / "lib" / f"python{ver}" / "encodings" / "__init__.py").is_file()
    for pkg in ("numpy", "scipy", "pythonfmu"):
        assert (home / "lib" / f"python{ver}" / "site-packages" / pkg / "__init__.py").is_file()
    assert standalone.env["standalone"] is True
    # the bundled .pyc are hash-checked (PEP 552 flags 0b11): unzipping resets
    # the sources' mtimes, which would make timestamp-checked ones all stale
    pycs = list((home / "lib").rglob("*.pyc"))
    assert len(pycs) > 500
    assert {int.from_bytes(p.read_bytes()[4:8], "little") for p in pycs} == {3}
    # the loader records no absolute path of the build machine
    loader = (standalone.dir / "binaries" / "linux64" / f"lib{MI}_pyload.so").read_bytes()
    for p in (ctl.env["python_home"], *ctl.env["site_packages"]):
        assert p.encode() not in loader, p


@needs_unshare
def test_standalone_in_c_host_build_python_hidden_equals_the_normal_build(
        standalone, ctl, replay_host, empty):
    """Build Python and venv hidden: the plain C host runs the standalone FMU bit for bit
    like the normal build (nothing hidden), and both equal the Python controller's u."""
    from fmpy import read_model_description

    n = 400
    rows, u_py = reference_inputs(read_model_description(str(ctl.dir)), n)
    outs = ["u", "u_c", "a[1]", "b[0]"]
    normal, _ = replay(replay_host, ctl, rows, outs)
    hide = [ctl.env["python_home"], sys.prefix]
    alone, _ = replay(replay_host, standalone, rows, outs, hide=hide, empty=empty)
    import numpy as np

    a, b = np.array(alone), np.array(normal)
    assert a.shape == (n, len(outs))
    assert np.array_equal(a.view(np.uint64), b.view(np.uint64))
    assert np.array_equal(a[:, 0].view(np.uint64), np.array(u_py).view(np.uint64))
    assert np.max(np.abs(a[:, 0])) > 0.05  # the controller acted


def test_standalone_in_fmpy_of_the_same_python_uses_the_host_interpreter(standalone):
    r = subprocess.run([sys.executable, "-c", _FMPY_HOST, standalone.dir], capture_output=True,
                       text=True, timeout=300)
    assert r.returncode == 0 and "DONE" in r.stdout, (r.stdout + r.stderr)[-3000:]


@needs_unshare
def test_standalone_in_ecos_build_python_hidden(standalone, ctl, empty, ecos_cli, tmp_path):
    """ecos (C++ host) runs the standalone FMU with the build Python and venv hidden; its
    CSV equals that of a run with nothing hidden."""
    fmu = next(standalone.dir.parent.glob("dist/*.fmu"))
    csv = {}
    for label, hide in (("visible", []), ("hidden", [ctl.env["python_home"], sys.prefix])):
        d = tmp_path / label
        d.mkdir()
        cmd = [ecos_cli, "simulate", "--path", fmu, "--stepSize", repr(H), "--stopTime", "0.05",
               "--noParallel"]
        (tmp_path / "unrelated").mkdir(exist_ok=True)  # (the same harness for both runs)
        r = hidden_run(cmd, hide=hide or [tmp_path / "unrelated"], empty=empty,
                       env=clean_env(HOME=str(d)), cwd=d)
        out = r.stdout + r.stderr
        assert r.returncode == 0 and "Fatal Python error" not in out, (label, out[-3000:])
        files = list(d.glob("*.csv"))
        assert len(files) == 1, (label, files, out[-2000:])
        csv[label] = files[0].read_text().splitlines()
    assert len(csv["hidden"]) >= 20 and csv["hidden"] == csv["visible"]


def test_cli_build_standalone_calls_build_standalone(tmp_path, monkeypatch, capsys):
    """``sac-fmu build --standalone --out DIR`` builds the standalone FMU into DIR/standalone."""
    import fmu_src.standalone as standalone_mod
    from sac_fmu import cli

    calls = []

    def fake(out, n_max=None, compresslevel=6):
        calls.append((Path(out), n_max))
        Path(out).mkdir(parents=True)
        fmu = Path(out) / f"{MI}.fmu"
        fmu.write_bytes(b"x" * 2_000_000)
        return fmu

    monkeypatch.setattr(standalone_mod, "build_standalone", fake)
    assert cli.main(["build", "--standalone", "--out", str(tmp_path), "--n-max", "6"]) == 0
    assert calls == [(tmp_path / "standalone", 6)]
    assert "2.0 MB, with its own Python runtime" in capsys.readouterr().out


@pytest.mark.parametrize("kw, match", [({"n_max": 0}, "n_max must be >= 1, got 0"),
                                       ({"compresslevel": 12},
                                        "compresslevel must be in 0..9, got 12")])
def test_build_standalone_rejects_bad_arguments(tmp_path, kw, match):
    from fmu_src.standalone import build_standalone

    with pytest.raises(ValueError, match=match):
        build_standalone(tmp_path / "x", **kw)
    assert not (tmp_path / "x").exists()
