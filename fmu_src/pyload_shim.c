/*
 * sac-fmu: make libpython visible to the pythonfmu binary in non-Python hosts.
 *
 * The pythonfmu 0.7.0 binary leaves the Py* symbols undefined and is not
 * linked to libpython. This tiny library is added as NEEDED to the FMU's
 * binary (patchelf). It is itself linked to the build Python's libpython
 * (found through its RUNPATH), so the binary's Py* references resolve when
 * the host loads the FMU; its constructor then re-opens libpython with
 * RTLD_GLOBAL so that Python extension modules (numpy, scipy) imported by
 * the embedded interpreter also find the Py* symbols.
 *
 * It also sets PYTHONHOME (unless set) to the build Python's base prefix,
 * so that the embedded interpreter finds the right standard library.
 *
 * If the host process already exports the Python C API (a Python host such
 * as fmpy or libcosimpy), nothing is done.
 *
 * Build: gcc -shared -fPIC -O2 -DSACFMU_LIBPYTHON='"/path/libpython3.X.so.1.0"'
 *        -DSACFMU_PYTHONHOME='"/base/prefix"'
 *        -o libX_pyload.so pyload_shim.c -L<libdir> -lpython3.X -ldl
 *        -Wl,-rpath,<libdir> -Wl,--enable-new-dtags
 */
#define _GNU_SOURCE
#include <dlfcn.h>
#include <stdio.h>

#include <stdlib.h>

#ifndef SACFMU_LIBPYTHON
#error "define SACFMU_LIBPYTHON as the path of the build Python's shared libpython"
#endif
#ifndef SACFMU_PYTHONHOME
#error "define SACFMU_PYTHONHOME as the build Python's base prefix (sys.base_prefix)"
#endif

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
int sacfmu_register_exit_hook(const char *fmu_binary)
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

__attribute__((constructor)) static void sacfmu_make_libpython_global(void)
{
    /* the global scope (not this library's own dependencies) */
    void *program = dlopen(NULL, RTLD_NOW);
    if (program != NULL && dlsym(program, "Py_IsInitialized") != NULL) {
        return; /* the host already exports the Python C API */
    }
    /* The embedded interpreter otherwise derives its home from the host's
     * PATH (it may find another installation's python3 and stdlib there).
     * A PYTHONHOME set by the user is kept. */
    setenv("PYTHONHOME", SACFMU_PYTHONHOME, 0);
    if (dlopen(SACFMU_LIBPYTHON, RTLD_NOW | RTLD_GLOBAL) == NULL) {
        fprintf(stderr, "sac-fmu: cannot load %s: %s\n", SACFMU_LIBPYTHON, dlerror());
        return;
    }
    sacfmu_loaded_python = 1;
}
