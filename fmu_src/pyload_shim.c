/*
 * sac-fmu: check and load the Python runtime of an FMU before any Python code runs.
 *
 * The pythonfmu 0.7.0 binary leaves the Py* symbols undefined and is not
 * linked to libpython; it calls Py_Initialize in its fmi2Instantiate when no
 * interpreter runs yet. Py_Initialize aborts the whole host process when the
 * standard library is missing (init_fs_encoding: "No module named
 * 'encodings'"), and a missing libpython or numpy fails in ways a host cannot
 * report well. So the FMU's front binary (status_forwarder.c) calls
 * sacfmu_prepare_python() in fmi2Instantiate, BEFORE it loads the pythonfmu
 * binary, and returns NULL with this library's message when it fails.
 *
 * This library does not depend on libpython (no NEEDED entry): it is loaded
 * by path from the FMU's binaries folder. sacfmu_prepare_python():
 *
 * - If the process already exports the Python C API (a Python host such as
 *   fmpy or libcosimpy, or a libpython loaded by another FMU), that Python's
 *   version (Py_GetVersion) must have the recorded major.minor: a second
 *   libpython cannot join the process. numpy and scipy are then checked by
 *   the slave script (Python code, the host's sys.path plus the recorded
 *   site-packages).
 * - Otherwise (a C/C++ host), in this order, each with a message naming what
 *   is missing and where it looked:
 *   1. libpython at the recorded path exists and loads (RTLD_LOCAL first);
 *   2. its Py_GetVersion() has the recorded major.minor (a different micro
 *      version is accepted, with a warning);
 *   3. the standard library: <home>/lib/pythonX.Y/encodings/__init__.py,
 *      <home> the PYTHONHOME the interpreter will use (the user's
 *      PYTHONHOME if set, else the recorded one; a standalone FMU always
 *      uses its bundled runtime);
 *   4. each required module (numpy, scipy) as <dir>/<name>/__init__.py in the
 *      directories the embedded interpreter will search: PYTHONPATH,
 *      <home>/lib/pythonX.Y/site-packages, then the recorded site-packages;
 *   then libpython is promoted to RTLD_GLOBAL (extension modules need its
 *   symbols) and PYTHONHOME is set for Py_Initialize.
 *
 * Paths are compile-time constants. With SACFMU_RELATIVE=1 (the standalone
 * build) they are relative to the FMU's unzipped root (found from this
 * library's own path: <root>/binaries/linux64/lib<ID>_pyload.so).
 *
 * It also registers an exit hook for pythonfmu's double destruction (below).
 *
 * Build: gcc -shared -fPIC -O2 -DSACFMU_LIBPYTHON='"/prefix/lib/libpython3.X.so.1.0"'
 *        -DSACFMU_PYTHONHOME='"/prefix"' -DSACFMU_PYVERSION='"3.X.Y"'
 *        -DSACFMU_SITE_PACKAGES='"/venv/lib/python3.X/site-packages"'
 *        -DSACFMU_MODULES='"numpy:scipy"' [-DSACFMU_RELATIVE=1]
 *        -o lib<ID>_pyload.so pyload_shim.c -ldl
 */
#define _GNU_SOURCE
#include <dlfcn.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>

#ifndef SACFMU_LIBPYTHON
#error "define SACFMU_LIBPYTHON as the path of the shared libpython"
#endif
#ifndef SACFMU_PYTHONHOME
#error "define SACFMU_PYTHONHOME as the Python base prefix (sys.base_prefix)"
#endif
#ifndef SACFMU_PYVERSION
#error "define SACFMU_PYVERSION as the build Python's version (platform.python_version())"
#endif
#ifndef SACFMU_SITE_PACKAGES
#define SACFMU_SITE_PACKAGES ""
#endif
#ifndef SACFMU_MODULES
#define SACFMU_MODULES "numpy:scipy"
#endif
#ifndef SACFMU_RELATIVE
#define SACFMU_RELATIVE 0
#endif

#define EXPORT __attribute__((visibility("default")))
#define PATH_LEN 4096

/* 1 when this library loaded libpython itself (a non-Python host). */
static int sacfmu_loaded_python = 0;
static void (*sacfmu_finalize)(void) = NULL;

static void sacfmu_exit_hook(void)
{
    void (*f)(void) = sacfmu_finalize;
    sacfmu_finalize = NULL;
    if (f != NULL) {
        f();
    }
}

/*
 * pythonfmu 0.7.0 destroys its interpreter holder twice at exit: the static
 * std::shared_ptr<PyState> is destroyed by the C++ static destructors, then
 * the library's __attribute__((destructor)) calls finalizePythonInterpreter(),
 * which assigns nullptr to that destroyed shared_ptr (valgrind: invalid read;
 * an intermittent heap corruption and SIGSEGV at exit). Calling
 * finalizePythonInterpreter() from an atexit handler registered after the
 * library's static constructors (i.e. at the first fmi2Instantiate: the slave
 * calls this function) resets the pointer before both, which are then no-ops.
 * The extra dlopen reference keeps the FMU binary loaded until exit, so an
 * fmi2FreeInstance + dlclose by the host does not run the faulty pair either.
 * Python hosts have the same double destruction at exit (there the holder
 * owns no interpreter: finalizePythonInterpreter() then only joins its idle
 * thread, which is safe after the host's Py_Finalize), seen as an
 * intermittent "corrupted double-linked list" abort at the exit of a process
 * that loaded the FMU through fmpy and libcosim: the hook is registered there
 * too.
 * Returns 1 if registered in a non-Python host, 2 if registered in a Python
 * host, 0 if already registered, < 0 on error.
 */
EXPORT int sacfmu_register_exit_hook(const char *fmu_binary)
{
    if (sacfmu_finalize != NULL) {
        return 0;
    }
    void *h = dlopen(fmu_binary, RTLD_NOW | RTLD_NOLOAD);
    if (h == NULL) {
        return -1;
    }
    void *f = dlsym(h, "finalizePythonInterpreter");
    if (f == NULL) {
        return -2;
    }
    *(void **)(&sacfmu_finalize) = f;
    if (atexit(sacfmu_exit_hook) != 0) {
        sacfmu_finalize = NULL;
        return -3;
    }
    return sacfmu_loaded_python ? 1 : 2;
}

/* ------------------------------------------------------------ helpers */
static int is_file(const char *path)
{
    struct stat st;
    return stat(path, &st) == 0 && S_ISREG(st.st_mode);
}

static void say(char *msg, size_t len, const char *fmt, ...)
{
    va_list ap;
    va_start(ap, fmt);
    vsnprintf(msg, len, fmt, ap);
    va_end(ap);
}

/* "3.11.7 (main, ...)" -> major, minor, micro; 0 if not parsed */
static int parse_version(const char *s, int *major, int *minor, int *micro)
{
    *micro = 0;
    return s != NULL && sscanf(s, "%d.%d.%d", major, minor, micro) >= 2;
}

/* The FMU's root folder (SACFMU_RELATIVE): <root>/binaries/linux64/this.so */
static int fmu_root(char *out, size_t len)
{
    Dl_info info;
    if (dladdr((void *)&sacfmu_register_exit_hook, &info) == 0 || info.dli_fname == NULL) {
        return 0;
    }
    char buf[PATH_LEN];
    if (realpath(info.dli_fname, buf) == NULL) {
        snprintf(buf, sizeof buf, "%s", info.dli_fname);
    }
    for (int up = 0; up < 3; up++) {
        char *slash = strrchr(buf, '/');
        if (slash == NULL) {
            return 0;
        }
        *slash = '\0';
    }
    snprintf(out, len, "%s", buf[0] ? buf : "/");
    return 1;
}

/* A configured path, made absolute under the FMU root for SACFMU_RELATIVE. */
static void resolve(const char *root, const char *path, char *out, size_t len)
{
    if (SACFMU_RELATIVE && path[0] != '/') {
        snprintf(out, len, "%s/%s", root, path);
    } else {
        snprintf(out, len, "%s", path);
    }
}

/*
 * Look for <dir>/<name>/__init__.py in the colon-separated lists; on a miss,
 * write the directories searched into `where`.
 */
static int find_package(const char *root, const char *name, const char *const lists[], int nlists,
                        char *where, size_t wlen)
{
    size_t used = 0;
    where[0] = '\0';
    for (int l = 0; l < nlists; l++) {
        const char *p = lists[l];
        while (p != NULL && *p) {
            const char *colon = strchr(p, ':');
            size_t n = colon ? (size_t)(colon - p) : strlen(p);
            if (n > 0 && n < PATH_LEN) {
                char dir[PATH_LEN], abs[PATH_LEN], probe[PATH_LEN + 64];
                memcpy(dir, p, n);
                dir[n] = '\0';
                resolve(root, dir, abs, sizeof abs);
                snprintf(probe, sizeof probe, "%s/%s/__init__.py", abs, name);
                if (is_file(probe)) {
                    return 1;
                }
                if (used + strlen(abs) + 3 < wlen) {
                    used += (size_t)snprintf(where + used, wlen - used, "%s%s",
                                             used ? ", " : "", abs);
                }
            }
            p = colon ? colon + 1 : NULL;
        }
    }
    return 0;
}

/* ------------------------------------------------------------ the check */
/*
 * Make sure the Python runtime this FMU needs is there before any Python
 * code runs. Returns 0 when it is ready (or the host provides a compatible
 * Python), 1 when ready with a warning in `msg`, -1 with the reason in `msg`
 * otherwise (nothing else was changed then, except that a libpython that
 * could not be used was unloaded again).
 */
EXPORT int sacfmu_prepare_python(char *msg, size_t len)
{
    int want_major = 0, want_minor = 0, want_micro = 0;
    msg[0] = '\0';
    parse_version(SACFMU_PYVERSION, &want_major, &want_minor, &want_micro);
    if (sacfmu_loaded_python) {
        return 0; /* checked and loaded by an earlier fmi2Instantiate */
    }
    /* a Python C API already in the global scope: the host's (or another FMU's) */
    const char *(*host_version)(void) = NULL;
    *(void **)(&host_version) = dlsym(RTLD_DEFAULT, "Py_GetVersion");
    if (host_version != NULL) {
        int ma, mi, mc;
        const char *v = host_version();
        if (!parse_version(v, &ma, &mi, &mc) || ma != want_major || mi != want_minor) {
            say(msg, len,
                "sac-fmu: this FMU needs Python %d.%d (built with %s), but the host process "
                "already runs Python %s; a second libpython cannot be loaded into one process. "
                "Use a host with Python %d.%d, or a C/C++ host",
                want_major, want_minor, SACFMU_PYVERSION, v ? v : "(unknown)", want_major,
                want_minor);
            return -1;
        }
        return 0;
    }

    char root[PATH_LEN] = "";
    if (SACFMU_RELATIVE && !fmu_root(root, sizeof root)) {
        say(msg, len, "sac-fmu: cannot locate the FMU's folder (dladdr failed)");
        return -1;
    }
    /* 1. libpython */
    char lib[PATH_LEN];
    resolve(root, SACFMU_LIBPYTHON, lib, sizeof lib);
    if (!is_file(lib)) {
        say(msg, len,
            "sac-fmu: libpython %d.%d not found: no file %s (the Python %s this FMU was built "
            "with%s). Install that Python there, or build a standalone FMU "
            "(sac-fmu build --standalone)",
            want_major, want_minor, lib, SACFMU_PYVERSION,
            SACFMU_RELATIVE ? ", bundled in the FMU: the FMU is incomplete" : "");
        return -1;
    }
    void *h = dlopen(lib, RTLD_NOW | RTLD_LOCAL);
    if (h == NULL) {
        say(msg, len, "sac-fmu: cannot load libpython %s: %s", lib, dlerror());
        return -1;
    }
    /* 2. its version */
    const char *(*lib_version)(void) = NULL;
    *(void **)(&lib_version) = dlsym(h, "Py_GetVersion");
    const char *v = lib_version != NULL ? lib_version() : NULL;
    int ma = 0, mi = 0, mc = 0;
    if (!parse_version(v, &ma, &mi, &mc) || ma != want_major || mi != want_minor) {
        say(msg, len,
            "sac-fmu: %s is Python %s, but this FMU was built with Python %s (needs %d.%d)",
            lib, v ? v : "(no Py_GetVersion)", SACFMU_PYVERSION, want_major, want_minor);
        dlclose(h);
        return -1;
    }
    int warn = mc != want_micro;
    /* 3. the standard library under the PYTHONHOME the interpreter will use */
    char home[PATH_LEN];
    const char *user_home = SACFMU_RELATIVE ? NULL : getenv("PYTHONHOME");
    if (user_home != NULL && user_home[0] != '\0') {
        snprintf(home, sizeof home, "%s", user_home);
        /* PYTHONHOME may be prefix:exec_prefix */
        char *colon = strchr(home, ':');
        if (colon != NULL) {
            *colon = '\0';
        }
    } else {
        resolve(root, SACFMU_PYTHONHOME, home, sizeof home);
        user_home = NULL;
    }
    char stdlib[PATH_LEN + 32], probe[PATH_LEN + 64];
    snprintf(stdlib, sizeof stdlib, "%s/lib/python%d.%d", home, want_major, want_minor);
    snprintf(probe, sizeof probe, "%s/encodings/__init__.py", stdlib);
    if (!is_file(probe)) {
        say(msg, len,
            "sac-fmu: the Python %d.%d standard library is missing: no %s (PYTHONHOME %s%s)",
            want_major, want_minor, probe, home,
            user_home ? ", from the environment" : ", recorded at build");
        dlclose(h);
        return -1;
    }
    /* 4. the required packages */
    char home_site[PATH_LEN + 48];
    snprintf(home_site, sizeof home_site, "%s/site-packages", stdlib);
    const char *pythonpath = SACFMU_RELATIVE ? NULL : getenv("PYTHONPATH");
    const char *lists[3] = {pythonpath ? pythonpath : "", home_site, SACFMU_SITE_PACKAGES};
    const char *m = SACFMU_MODULES;
    while (*m) {
        const char *colon = strchr(m, ':');
        size_t n = colon ? (size_t)(colon - m) : strlen(m);
        char name[128];
        if (n > 0 && n < sizeof name) {
            memcpy(name, m, n);
            name[n] = '\0';
            char where[2048];
            if (!find_package(root, name, lists, 3, where, sizeof where)) {
                say(msg, len,
                    "sac-fmu: Python package '%s' not found: no %s/__init__.py in %s",
                    name, name, where);
                dlclose(h);
                return -1;
            }
        }
        if (colon == NULL) {
            break;
        }
        m = colon + 1;
    }
    /* all there: make the Py* symbols global and point the interpreter home */
    if (dlopen(lib, RTLD_NOW | RTLD_GLOBAL | RTLD_NOLOAD) == NULL) {
        say(msg, len, "sac-fmu: cannot make %s global: %s", lib, dlerror());
        dlclose(h);
        return -1;
    }
    if (user_home == NULL) {
        /* (without it the interpreter derives its home from the host's PATH) */
        setenv("PYTHONHOME", home, 1);
    }
    sacfmu_loaded_python = 1;
    if (warn) {
        say(msg, len, "sac-fmu: %s is Python %s; this FMU was built with Python %s", lib, v,
            SACFMU_PYVERSION);
        return 1;
    }
    return 0;
}
