"""A controller FMU that carries its own Python runtime (``sac-fmu build --standalone``).

The normal build (:mod:`fmu_src.build`) records the build Python's absolute
paths: the FMU runs only beside that installation. The standalone build adds
the runtime to the FMU, under ``resources/python/`` (a Python home)::

    lib/libpython3.X.so.1.0          the interpreter library of the build
    lib/lib*.so.*                    shared libraries the bundled extension
                                     modules need beyond glibc (libffi, ...)
    lib/python3.X/                   the standard library modules the FMU
                                     imports (whole top-level packages), and
    lib/python3.X/lib-dynload/       their extension modules
    lib/python3.X/site-packages/     numpy, scipy and pythonfmu as far as the
                                     FMU uses them (every package folder a
                                     module was imported from, whole; the
                                     ``*.libs`` folders of the wheels)

The modules the FMU imports are found by running the normally built FMU
(:func:`trace_modules`: a child interpreter drives it through fmpy for a
closed-loop-like run with moves, a bad sample, state save/restore and
serialization, and lists every module file loaded), so nothing is guessed
from import statements. The loader library (``pyload_shim.c``) of the
standalone FMU is compiled with paths relative to the FMU's folder, and the
embedded interpreter uses only the bundled home (see the slave script in
:mod:`fmu_src.build`: ``sys.path`` is limited to the FMU's resources).

Hosts (see ``docs/hosts.md``): a C/C++ host on Linux x86-64 with glibc needs
nothing else. A Python host runs the FMU in its own interpreter (a second
libpython cannot join a process): of the same major.minor version as the
bundled one, the FMU uses the host's interpreter with the bundled packages
appended to ``sys.path``; of another version, ``fmi2Instantiate`` returns NULL
with a line naming both versions (no out-of-process mode).
"""
from __future__ import annotations

import json
import os
import platform
import re
import shutil
import subprocess
import sys
import sysconfig
import tempfile
import zipfile
from pathlib import Path
from typing import Iterable

HERE = Path(__file__).resolve().parent

#: Libraries every Linux x86-64 host has (glibc); not bundled.
GLIBC = ("libc.so", "libm.so", "libpthread.so", "libdl.so", "librt.so", "libutil.so",
         "libresolv.so", "ld-linux-x86-64.so", "linux-vdso.so")

#: Folder of the bundled Python home inside the FMU's resources.
HOME = "python"

_TRACE = r'''
import json, math, sys
from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Slave

path = sys.argv[1]
md = read_model_description(path)
vr = {v.name: v.valueReference for v in md.modelVariables}
d = extract(path)
f = FMU2Slave(guid=md.guid, unzipDirectory=d, modelIdentifier=md.coSimulation.modelIdentifier,
              instanceName="trace")
f.instantiate(loggingOn=True)
f.setupExperiment(startTime=0.0)
f.enterInitializationMode(); f.exitInitializationMode()
h = 0.0025
state = None
for k in range(int(sys.argv[2])):
    u_ref = 1.0 if 10 <= k < 150 else (-1.0 if 250 <= k < 350 else 0.0)
    y = 0.02 * math.sin(0.7 * k) * math.exp(-0.01 * (k % 100)) + 1e-3 * math.cos(3.1 * k)
    if k == 200:
        y = float("nan")  # a bad sample (the warning path)
    f.setReal([vr["y"], vr["u_ref"]], [y, u_ref])
    f.setInteger([vr["direction"]], [int(math.copysign(1, u_ref)) if u_ref else 0])
    f.doStep(k * h, h)
    f.getReal([vr["u"]])
    if k == 300:
        state = f.getFMUstate()
        raw = f.serializeFMUstate(state)
        f.setFMUstate(f.deSerializeFMUstate(raw))
        try:
            f.deSerializeFMUstate(bytes(len(raw)))  # rejected bytes (the error path)
        except Exception:
            pass
f.terminate(); f.freeInstance()
print(json.dumps(sorted({getattr(m, "__file__", None) or "" for m in list(sys.modules.values())}
                        - {""})))
'''


def trace_modules(fmu: Path, n_steps: int = 400) -> list[str]:
    """Files of every module loaded while a child interpreter runs ``fmu``.

    Parameters
    ----------
    fmu : pathlib.Path
        A normally built controller FMU.
    n_steps : int
        Samples of the run (moves in both directions, a NaN sample at 200,
        a state round trip and rejected state bytes at 300).

    Returns
    -------
    list of str
        Absolute module file paths (``.py`` and extension modules).
    """
    r = subprocess.run([sys.executable, "-c", _TRACE, str(fmu), str(int(n_steps))],
                       capture_output=True, text=True, timeout=600)
    if r.returncode != 0:
        raise RuntimeError(f"tracing the modules of {fmu} failed:\n{r.stderr[-3000:]}")
    return json.loads(r.stdout.strip().splitlines()[-1])


def _under(path: Path, base: Path) -> Path | None:
    try:
        return path.resolve().relative_to(base.resolve())
    except ValueError:
        return None


def _copy(src: Path, dst: Path) -> None:
    dst.parent.mkdir(parents=True, exist_ok=True)
    shutil.copy2(src, dst)


def _copy_dir_files(src: Path, dst: Path) -> None:
    """The files directly in ``src`` (no ``__pycache__``: see :func:`_compile_home`)."""
    for f in src.iterdir():
        if f.is_file() and not f.name.endswith((".pyi", ".pxd", ".c", ".h", ".pyx", ".pyc")):
            _copy(f, dst / f.name)


def _compile_home(home: Path) -> None:
    """Byte-compile the bundled modules into hash-checked ``.pyc`` files (PEP 552).

    The usual ``.pyc`` files are validated by the source's modification time,
    which unzipping the FMU resets: they would all be stale, and the
    interpreter would compile every module at every start when it cannot
    write the cache (a read-only folder, ``PYTHONDONTWRITEBYTECODE``):
    measured 15 s instead of 5 s per start. Hash-checked ones stay valid.
    """
    import compileall
    import py_compile

    compileall.compile_dir(str(home), quiet=2, workers=1,
                           invalidation_mode=py_compile.PycInvalidationMode.CHECKED_HASH)


def _elf_deps(files: Iterable[Path]) -> dict[str, Path]:
    """Non-glibc shared libraries the ELF ``files`` load (from ``ldd``), by soname."""
    deps: dict[str, Path] = {}
    for f in files:
        r = subprocess.run(["ldd", str(f)], capture_output=True, text=True)
        for line in r.stdout.splitlines():
            m = re.match(r"\s*(\S+)\s+=>\s+(/\S+)", line)
            if m and not m.group(1).startswith(GLIBC):
                deps.setdefault(m.group(1), Path(m.group(2)))
    return deps


def collect_runtime(modules: Iterable[str], packages: Iterable[str], dest: Path) -> dict:
    """Fill the Python home ``dest`` with what ``modules`` need.

    Parameters
    ----------
    modules : sequence of str
        Module files loaded by the FMU (:func:`trace_modules`).
    packages : sequence of str
        Third-party top-level packages the FMU imports
        (:func:`fmu_src.build.third_party_imports`); only these are bundled
        from site-packages.
    dest : pathlib.Path
        The home to fill (``<dest>/lib/...``).

    Returns
    -------
    dict
        ``libpython`` (path relative to ``dest``), ``stdlib`` (top-level
        names), ``site_packages`` (folders copied), ``libraries`` (sonames).
    """
    from fmu_src.build import _libpython, _package_dir

    ver = f"{sys.version_info.major}.{sys.version_info.minor}"
    stdlib = Path(sysconfig.get_paths()["stdlib"])
    dynload = stdlib / "lib-dynload"
    lib_out = dest / "lib"
    std_out = lib_out / f"python{ver}"
    site_out = std_out / "site-packages"
    libpython = _libpython()
    if libpython is None:
        raise RuntimeError("the build Python has no shared libpython: no standalone FMU")
    _copy(libpython, lib_out / libpython.name)
    # the standard library: whole top-level modules/packages that were loaded
    tops = {"encodings", "site", "os", "_sitebuiltins", "sitecustomize", "_collections_abc",
            "sysconfig", f"_sysconfigdata_{sys.abiflags}_{sys.platform}_"}
    elves = [libpython]
    for m in map(Path, modules):
        rel = _under(m, dynload)
        if rel is not None:
            _copy(m, std_out / "lib-dynload" / rel)
            elves.append(m)
            continue
        rel = _under(m, stdlib)
        if rel is not None and rel.parts[0] != "site-packages":
            tops.add(rel.parts[0].split(".")[0])
    for f in stdlib.iterdir():
        name = f.name.split(".")[0]
        if name in tops or any(f.name.startswith(t) for t in tops if t.startswith("_sysconfigdata")):
            if f.is_dir():
                shutil.copytree(f, std_out / f.name, dirs_exist_ok=True,
                                ignore=shutil.ignore_patterns("test", "tests", "idle_test",
                                                              "__pycache__"))
            elif f.suffix == ".py":
                _copy(f, std_out / f.name)
    # site-packages: every package folder a module was loaded from, whole
    copied = []
    for pkg in packages:
        base = _package_dir(pkg)
        site = base.parent
        dirs = {Path(".")}
        for m in map(Path, modules):
            rel = _under(m, base)
            if rel is not None:
                for i in range(len(rel.parts)):  # the folder and its parents
                    dirs.add(Path(*rel.parts[:i]) if i else Path("."))
        for d in sorted(dirs):
            if "tests" in d.parts or "resources" in d.parts and pkg == "pythonfmu":
                continue
            _copy_dir_files(base / d, site_out / pkg / d)
        copied.append(pkg)
        for libs in site.glob(f"{pkg}.libs"):  # the wheel's bundled libraries
            shutil.copytree(libs, site_out / libs.name, dirs_exist_ok=True)
            copied.append(libs.name)
        elves += [f for f in (site_out / pkg).rglob("*.so")]
    # shared libraries beyond glibc (the wheels' own come with their *.libs)
    libraries = []
    for soname, path in sorted(_elf_deps(elves).items()):
        if _under(path, site_out) is not None or ".libs/" in str(path):
            continue
        if soname == libpython.name:
            continue
        _copy(path.resolve(), lib_out / soname)
        libraries.append(soname)
    return {"libpython": f"lib/{libpython.name}", "stdlib": sorted(tops),
            "site_packages": copied, "libraries": libraries}



def _set_runpath(home: Path) -> None:
    """The bundled extension modules and libpython find the bundled libraries."""
    from fmu_src.build import _patchelf

    pe = _patchelf()
    if pe is None:
        raise RuntimeError("patchelf is needed for a standalone FMU (pip install patchelf)")
    lib = home / "lib"
    ver = f"{sys.version_info.major}.{sys.version_info.minor}"
    targets = [(p, "$ORIGIN/../..") for p in (lib / f"python{ver}" / "lib-dynload").glob("*.so")]
    targets += [(p, "$ORIGIN") for p in lib.glob("lib*.so*")]
    for p, rpath in targets:
        subprocess.run([pe, "--set-rpath", rpath, str(p)], check=True, capture_output=True)


def build_standalone(out: Path, n_max: int | None = None, compresslevel: int = 6) -> Path:
    """Build the controller FMU with its own Python runtime into ``out``.

    Parameters
    ----------
    out : pathlib.Path
        Output folder (created); the FMU is
        ``out / "SupervisoryAdaptiveController.fmu"`` (the contract's model
        identifier: do not put it beside a normal build's FMU).
    n_max : int, optional
        Capacity (highest model order); default: the controller's default.
    compresslevel : int
        Deflate level of the archive, 0..9 (measured: level 1 builds about
        twice as fast and gives a 12% larger FMU than the default 6).

    Returns
    -------
    pathlib.Path
        The FMU.

    Raises
    ------
    RuntimeError
        If the build Python has no shared libpython, gcc or patchelf is
        missing, or a step fails (with its error output).
    """
    from fmu_src.build import default_capacity

    if n_max is None:
        n_max = default_capacity()
    if int(n_max) < 1:
        raise ValueError(f"n_max must be >= 1, got {n_max}")
    if not 0 <= int(compresslevel) <= 9:
        raise ValueError(f"compresslevel must be in 0..9, got {compresslevel}")
    if shutil.which("gcc") is None and shutil.which("cc") is None:
        raise RuntimeError("a C compiler (gcc) is needed for a standalone FMU")
    out = Path(out).resolve()
    r = subprocess.run([sys.executable, "-m", "fmu_src.standalone", "--out", str(out),
                        "--n-max", str(int(n_max)), "--compresslevel", str(int(compresslevel))],
                       capture_output=True, text=True)
    if r.returncode != 0:
        raise RuntimeError(f"building the standalone FMU failed:\n{r.stderr[-4000:]}")
    return Path(json.loads(r.stdout.strip().splitlines()[-1]))


def _build_here(out: Path, n_max: int, compresslevel: int = 6) -> Path:
    from fmu_src.build import (_compile_shim, _patchelf, _rewrite_zip, build_fmu, fmu_specs,
                               third_party_imports)

    spec = next(s for s in fmu_specs(n_max) if s.model_identifier == "SupervisoryAdaptiveController")
    mi = spec.model_identifier
    out.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix="sacfmu_standalone_") as td:
        root = Path(td)
        normal = build_fmu(spec, root / "normal")
        required = third_party_imports(spec)
        modules = trace_modules(normal)
        home = root / HOME
        info = collect_runtime(modules, required, home)
        _compile_home(home)
        _set_runpath(home)
        ver = f"{sys.version_info.major}.{sys.version_info.minor}"
        site = f"resources/{HOME}/lib/python{ver}/site-packages"
        shim = _compile_shim(mi, root, required, runtime={
            "libpython": f"resources/{HOME}/{info['libpython']}", "home": f"resources/{HOME}",
            "site_packages": [site], "relative": 1})
        if shim is None:
            raise RuntimeError("building the loader library failed (see the warnings)")
        env_name = f"resources/{mi}_buildenv.json"
        with zipfile.ZipFile(normal) as z:
            env = json.loads(z.read(env_name))
        env.update({"standalone": True, "site_packages": [f"{HOME}/lib/python{ver}/site-packages"],
                    "libpython": f"{HOME}/{info['libpython']}", "python_home": HOME,
                    "executable": None, "bundled": info,
                    "python_version": platform.python_version()})
        (root / "buildenv.json").write_text(json.dumps(env, indent=1), encoding="utf-8")
        # pythonfmu's binary needs a recent libstdc++ (GLIBCXX_3.4.30): the
        # bundled one is found when the host has none loaded
        inner = f"binaries/linux64/lib{mi}_pythonfmu.so"
        with zipfile.ZipFile(normal) as z:
            (root / "inner.so").write_bytes(z.read(inner))
        subprocess.run([_patchelf(), "--set-rpath", f"$ORIGIN/../../resources/{HOME}/lib",
                        str(root / "inner.so")], check=True, capture_output=True)
        add = {env_name: root / "buildenv.json", f"binaries/linux64/{shim.name}": shim,
               inner: root / "inner.so"}
        for f in sorted(home.rglob("*")):
            if f.is_file():
                add[f"resources/{HOME}/{f.relative_to(home).as_posix()}"] = f
        _rewrite_zip(normal, {env_name: None, f"binaries/linux64/{shim.name}": None, inner: None},
                     add,
                     compresslevel=compresslevel)
        fmu = out / f"{mi}.fmu"
        shutil.move(str(normal), fmu)
    return fmu


def _main(argv=None) -> int:
    import argparse

    ap = argparse.ArgumentParser(description="build the standalone controller FMU (here)")
    ap.add_argument("--out", required=True)
    ap.add_argument("--n-max", type=int, default=8)
    ap.add_argument("--compresslevel", type=int, default=6)
    args = ap.parse_args(argv)
    print(json.dumps(str(_build_here(Path(args.out), args.n_max, args.compresslevel))))
    return 0


if __name__ == "__main__":
    sys.exit(_main())
