/*
 * sac-fmu: FMI 2.0 status forwarder in front of a pythonfmu 0.7.0 binary.
 *
 * pythonfmu's C++ wrapper returns fmi2OK from every call unless Python
 * raises (which is fatal: fmi2Fatal, then the wrapper uses freed objects), and
 * fmi2Discard when doStep returns False. So an error found on the Python side
 * (bad bytes in fmi2DeSerializeFMUstate, a fixed parameter set after
 * initialization, an invalid parameter set at fmi2ExitInitializationMode, a
 * step size other than the sample period) could not be returned as
 * fmi2Error by the call that failed.
 *
 * This library is the FMU's binary (binaries/linux64/<ID>.so). It exports
 * every fmi2* function and forwards it to the pythonfmu binary, renamed to
 * lib<ID>_pythonfmu.so in the same folder. It is not linked to libpython:
 * fmi2Instantiate first asks the loader library SACFMU_SHIM
 * (lib<ID>_pyload.so, pyload_shim.c) to check and load the Python runtime,
 * and only then loads the pythonfmu binary (RTLD_LOCAL); on a missing piece
 * it logs the loader's message through the host's logger and returns NULL,
 * so the interpreter never starts half-equipped (Py_Initialize aborts the
 * host process when the standard library is missing). A message reported by
 * the slave script while fmi2Instantiate fails (e.g. numpy not importable in
 * a Python host) is logged too.
 * Before each call it clears a per-thread status level; the Python slave
 * raises it through sacfmu_report(level, message) (ctypes, on the same
 * thread, while the call runs) when it logs a warning (1) or an error (2).
 * After the call the status returned is at least fmi2Warning or fmi2Error;
 * fmi2Discard of a refused doStep becomes fmi2Error. A message passed to
 * sacfmu_report is logged here with the instance's logger (used by the
 * class-level deserialization, which has no instance logger).
 * A state rejected in fmi2DeSerializeFMUstate is freed and NULL returned.
 *
 * Build: gcc -shared -fPIC -O2 -DSACFMU_INNER='"lib<ID>_pythonfmu.so"'
 *        [-DSACFMU_SHIM='"lib<ID>_pyload.so"'] -o <ID>.so status_forwarder.c -ldl -lpthread
 */
#define _GNU_SOURCE
#include <dlfcn.h>
#include <pthread.h>
#include <stddef.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#ifndef SACFMU_INNER
#error "define SACFMU_INNER as the file name of the pythonfmu binary"
#endif

typedef void *fmi2Component;
typedef void *fmi2ComponentEnvironment;
typedef void *fmi2FMUstate;
typedef unsigned int fmi2ValueReference;
typedef double fmi2Real;
typedef int fmi2Integer;
typedef int fmi2Boolean;
typedef char fmi2Char;
typedef const fmi2Char *fmi2String;
typedef char fmi2Byte;
typedef enum { fmi2OK, fmi2Warning, fmi2Discard, fmi2Error, fmi2Fatal, fmi2Pending } fmi2Status;
typedef enum { fmi2ModelExchange, fmi2CoSimulation } fmi2Type;
typedef enum { fmi2DoStepStatus, fmi2PendingStatus, fmi2LastSuccessfulTime, fmi2Terminated } fmi2StatusKind;
typedef void (*fmi2CallbackLogger)(fmi2ComponentEnvironment, fmi2String, fmi2Status, fmi2String,
                                   fmi2String, ...);
typedef struct {
    fmi2CallbackLogger logger;
    void *(*allocateMemory)(size_t, size_t);
    void (*freeMemory)(void *);
    void (*stepFinished)(fmi2ComponentEnvironment, fmi2Status);
    fmi2ComponentEnvironment componentEnvironment;
} fmi2CallbackFunctions;

#define EXPORT __attribute__((visibility("default")))

/* ------------------------------------------------------------ status level */
static __thread int tls_level = 0;
static __thread char tls_msg[2048];

/* Called by the Python slave (ctypes) while an FMI call runs on this thread. */
EXPORT void sacfmu_report(int level, const char *message)
{
    if (level > tls_level) {
        tls_level = level;
    }
    if (message != NULL && tls_msg[0] == '\0') {
        strncpy(tls_msg, message, sizeof tls_msg - 1);
        tls_msg[sizeof tls_msg - 1] = '\0';
    }
}

/* ------------------------------------------------------------ instances */
typedef struct inst {
    fmi2Component c;
    fmi2CallbackLogger logger;
    fmi2ComponentEnvironment env;
    char name[128];
    struct inst *next;
} inst;

static inst *instances = NULL;
static pthread_mutex_t inst_lock = PTHREAD_MUTEX_INITIALIZER;

static void log_message(fmi2Component c, fmi2Status status, const char *msg)
{
    fmi2CallbackLogger logger = NULL;
    fmi2ComponentEnvironment env = NULL;
    char name[128] = "";
    pthread_mutex_lock(&inst_lock);
    for (inst *i = instances; i != NULL; i = i->next) {
        if (i->c == c) {
            logger = i->logger;
            env = i->env;
            memcpy(name, i->name, sizeof name);
            break;
        }
    }
    pthread_mutex_unlock(&inst_lock);
    if (logger != NULL) {
        logger(env, name, status, status >= fmi2Error ? "logStatusError" : "logStatusWarning",
               "%s", msg);
    }
}

/* ------------------------------------------------------------ inner binary */
static void *inner = NULL;
static pthread_mutex_t inner_lock = PTHREAD_MUTEX_INITIALIZER;

/* <folder of this binary>/<file> into path; 0 if it does not fit */
static int beside_me(const char *file, char *path, size_t len)
{
    Dl_info info;
    if (dladdr((void *)&sacfmu_report, &info) == 0 || info.dli_fname == NULL) {
        return 0;
    }
    const char *slash = strrchr(info.dli_fname, '/');
    size_t dir = slash == NULL ? 0 : (size_t)(slash - info.dli_fname + 1);
    if (dir + strlen(file) + 1 > len) {
        return 0;
    }
    memcpy(path, info.dli_fname, dir);
    strcpy(path + dir, file);
    return 1;
}

/*
 * Load the pythonfmu binary (only from fmi2Instantiate, after the Python
 * runtime was checked: its Py* references need libpython in the global
 * scope). A failed load is retried at the next fmi2Instantiate.
 */
static int load_inner(char *why, size_t len)
{
    char path[4096];
    pthread_mutex_lock(&inner_lock);
    if (inner == NULL) {
        if (!beside_me(SACFMU_INNER, path, sizeof path)) {
            snprintf(why, len, "sac-fmu: cannot locate the FMU binary");
        } else {
            inner = dlopen(path, RTLD_NOW | RTLD_LOCAL);
            if (inner == NULL) {
                snprintf(why, len, "sac-fmu: cannot load %s: %s", path, dlerror());
            }
        }
    }
    int ok = inner != NULL;
    pthread_mutex_unlock(&inner_lock);
    return ok;
}

static void *sym(const char *name)
{
    pthread_mutex_lock(&inner_lock);
    void *h = inner;
    pthread_mutex_unlock(&inner_lock);
    return h == NULL ? NULL : dlsym(h, name);
}

#ifdef SACFMU_SHIM
/*
 * The loader library (pyload_shim.c) checks libpython, its standard library
 * and numpy/scipy before any Python code runs, and loads libpython; on a
 * miss its message names what is missing and where it looked.
 * Returns 0 (ready), 1 (ready, warning in why) or -1 (reason in why).
 */
static int prepare_python(char *why, size_t len)
{
    char path[4096];
    if (!beside_me(SACFMU_SHIM, path, sizeof path)) {
        snprintf(why, len, "sac-fmu: cannot locate the FMU binary");
        return -1;
    }
    void *h = dlopen(path, RTLD_NOW | RTLD_LOCAL);
    if (h == NULL) {
        snprintf(why, len, "sac-fmu: cannot load the Python loader %s: %s", path, dlerror());
        return -1;
    }
    int (*prepare)(char *, size_t) = NULL;
    *(void **)(&prepare) = dlsym(h, "sacfmu_prepare_python");
    if (prepare == NULL) {
        snprintf(why, len, "sac-fmu: %s has no sacfmu_prepare_python", path);
        return -1;
    }
    return prepare(why, len);
}
#else
static int prepare_python(char *why, size_t len)
{
    (void)why;
    (void)len;
    return 0; /* built without the loader: a Python host provides the runtime */
}
#endif

static fmi2Status fix(fmi2Component c, fmi2Status s)
{
    int level = tls_level;
    if (tls_msg[0] != '\0') {
        log_message(c, level >= 2 ? fmi2Error : fmi2Warning, tls_msg);
        tls_msg[0] = '\0';
    }
    tls_level = 0;
    if (s == fmi2Fatal || s == fmi2Pending) {
        return s;
    }
    if (level >= 2 || (s == fmi2Discard && level >= 1)) {
        return fmi2Error;
    }
    if (level == 1 && s == fmi2OK) {
        return fmi2Warning;
    }
    return s;
}

/* ------------------------------------------------------------ thread states */
/*
 * The wrapper brackets every call with PyGILState_Ensure/Release. From a host
 * thread without a Python thread state (libcosim's worker threads) that
 * creates and destroys one per call (about 9 us). The first call from such a
 * thread creates one here and keeps it (GIL released), so that the wrapper's
 * Ensure/Release only take and give back the GIL. The Python C API is looked
 * up in the global scope (the host's, or libpython loaded globally by the
 * loader library); if it is not there, nothing is done.
 */
typedef int (*py_int_fn)(void);
typedef void *(*py_ptr_fn)(void);
typedef int (*py_ensure_fn)(void);
static __thread int tls_thread_state = 0;
static py_int_fn p_Py_IsInitialized = NULL;
static py_ptr_fn p_PyGILState_GetThisThreadState = NULL;
static py_ensure_fn p_PyGILState_Ensure = NULL;
static py_ptr_fn p_PyEval_SaveThread = NULL;
static pthread_once_t py_once = PTHREAD_ONCE_INIT;

static void resolve_python(void)
{
    *(void **)(&p_Py_IsInitialized) = dlsym(RTLD_DEFAULT, "Py_IsInitialized");
    *(void **)(&p_PyGILState_GetThisThreadState) = dlsym(RTLD_DEFAULT,
                                                         "PyGILState_GetThisThreadState");
    *(void **)(&p_PyGILState_Ensure) = dlsym(RTLD_DEFAULT, "PyGILState_Ensure");
    *(void **)(&p_PyEval_SaveThread) = dlsym(RTLD_DEFAULT, "PyEval_SaveThread");
}

static void keep_thread_state(void)
{
    if (tls_thread_state) {
        return;
    }
    pthread_once(&py_once, resolve_python);
    if (p_Py_IsInitialized == NULL || p_PyGILState_GetThisThreadState == NULL
        || p_PyGILState_Ensure == NULL || p_PyEval_SaveThread == NULL) {
        tls_thread_state = 1; /* no Python C API in the global scope */
        return;
    }
    if (!p_Py_IsInitialized()) {
        return; /* before the first fmi2Instantiate: try again later */
    }
    if (p_PyGILState_GetThisThreadState() == NULL) {
        p_PyGILState_Ensure();  /* new thread state, GIL taken */
        p_PyEval_SaveThread();  /* GIL released, thread state kept */
    }
    tls_thread_state = 1;
}

#define BEGIN() (keep_thread_state(), tls_level = 0, tls_msg[0] = '\0')

/* Forward a function returning fmi2Status, with the status fix. */
#define FWD(name, params, args)                                   \
    EXPORT fmi2Status name params                                  \
    {                                                              \
        static fmi2Status(*f) params = NULL;                       \
        if (f == NULL) {                                           \
            *(void **)(&f) = sym(#name);                           \
            if (f == NULL) {                                       \
                return fmi2Error;                                  \
            }                                                      \
        }                                                          \
        BEGIN();                                                   \
        return fix(c, f args);                                     \
    }

EXPORT const char *fmi2GetTypesPlatform(void) { return "default"; }
EXPORT const char *fmi2GetVersion(void) { return "2.0"; }

static void host_log(const fmi2CallbackFunctions *functions, fmi2String instanceName,
                     fmi2Status status, const char *msg)
{
    if (functions != NULL && functions->logger != NULL) {
        functions->logger(functions->componentEnvironment, instanceName, status,
                          status >= fmi2Error ? "logStatusError" : "logStatusWarning", "%s",
                          msg);
    } else {
        fprintf(stderr, "%s\n", msg);
    }
}

EXPORT fmi2Component fmi2Instantiate(fmi2String instanceName, fmi2Type fmuType, fmi2String guid,
                                     fmi2String resourceLocation,
                                     const fmi2CallbackFunctions *functions, fmi2Boolean visible,
                                     fmi2Boolean loggingOn)
{
    char why[4096] = "";
    /* never let the interpreter start (and abort the host) on a missing piece */
    int ready = prepare_python(why, sizeof why);
    if (ready < 0) {
        host_log(functions, instanceName, fmi2Error, why);
        return NULL;
    }
    if (ready > 0) {
        host_log(functions, instanceName, fmi2Warning, why);
    }
    if (!load_inner(why, sizeof why)) {
        host_log(functions, instanceName, fmi2Error, why);
        return NULL;
    }
    fmi2Component (*f)(fmi2String, fmi2Type, fmi2String, fmi2String,
                       const fmi2CallbackFunctions *, fmi2Boolean, fmi2Boolean);
    *(void **)(&f) = sym("fmi2Instantiate");
    if (f == NULL) {
        host_log(functions, instanceName, fmi2Error,
                 "sac-fmu: " SACFMU_INNER " has no fmi2Instantiate");
        return NULL;
    }
    BEGIN();
    fmi2Component c = f(instanceName, fmuType, guid, resourceLocation, functions, visible,
                        loggingOn);
    if (c == NULL && tls_msg[0] != '\0') {
        /* reported by the slave script (e.g. numpy not importable): pythonfmu
         * passes its own message on only when logging is on */
        host_log(functions, instanceName, fmi2Error, tls_msg);
    }
    tls_level = 0;
    tls_msg[0] = '\0';
    if (c != NULL && functions != NULL) {
        inst *i = calloc(1, sizeof *i);
        if (i != NULL) {
            i->c = c;
            i->logger = functions->logger;
            i->env = functions->componentEnvironment;
            if (instanceName != NULL) {
                strncpy(i->name, instanceName, sizeof i->name - 1);
            }
            pthread_mutex_lock(&inst_lock);
            i->next = instances;
            instances = i;
            pthread_mutex_unlock(&inst_lock);
        }
    }
    return c;
}

EXPORT void fmi2FreeInstance(fmi2Component c)
{
    void (*f)(fmi2Component);
    *(void **)(&f) = sym("fmi2FreeInstance");
    pthread_mutex_lock(&inst_lock);
    for (inst **p = &instances; *p != NULL; p = &(*p)->next) {
        if ((*p)->c == c) {
            inst *dead = *p;
            *p = dead->next;
            free(dead);
            break;
        }
    }
    pthread_mutex_unlock(&inst_lock);
    if (f != NULL) {
        BEGIN();
        f(c);
        tls_level = 0;
        tls_msg[0] = '\0';
    }
}

FWD(fmi2SetDebugLogging, (fmi2Component c, fmi2Boolean loggingOn, size_t nCategories,
                          const fmi2String categories[]), (c, loggingOn, nCategories, categories))
FWD(fmi2SetupExperiment, (fmi2Component c, fmi2Boolean toleranceDefined, fmi2Real tolerance,
                          fmi2Real startTime, fmi2Boolean stopTimeDefined, fmi2Real stopTime),
    (c, toleranceDefined, tolerance, startTime, stopTimeDefined, stopTime))
FWD(fmi2EnterInitializationMode, (fmi2Component c), (c))
FWD(fmi2ExitInitializationMode, (fmi2Component c), (c))
FWD(fmi2Terminate, (fmi2Component c), (c))
FWD(fmi2Reset, (fmi2Component c), (c))
FWD(fmi2GetReal, (fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Real value[]),
    (c, vr, nvr, value))
FWD(fmi2GetInteger, (fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                     fmi2Integer value[]), (c, vr, nvr, value))
FWD(fmi2GetBoolean, (fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                     fmi2Boolean value[]), (c, vr, nvr, value))
FWD(fmi2GetString, (fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                    fmi2String value[]), (c, vr, nvr, value))
FWD(fmi2SetReal, (fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                  const fmi2Real value[]), (c, vr, nvr, value))
FWD(fmi2SetInteger, (fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                     const fmi2Integer value[]), (c, vr, nvr, value))
FWD(fmi2SetBoolean, (fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                     const fmi2Boolean value[]), (c, vr, nvr, value))
FWD(fmi2SetString, (fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                    const fmi2String value[]), (c, vr, nvr, value))
FWD(fmi2GetFMUstate, (fmi2Component c, fmi2FMUstate *state), (c, state))
FWD(fmi2SetFMUstate, (fmi2Component c, fmi2FMUstate state), (c, state))
FWD(fmi2FreeFMUstate, (fmi2Component c, fmi2FMUstate *state), (c, state))
FWD(fmi2SerializedFMUstateSize, (fmi2Component c, fmi2FMUstate state, size_t *size),
    (c, state, size))
FWD(fmi2SerializeFMUstate, (fmi2Component c, fmi2FMUstate state, fmi2Byte serializedState[],
                            size_t size), (c, state, serializedState, size))
FWD(fmi2GetDirectionalDerivative, (fmi2Component c, const fmi2ValueReference vUnknown_ref[],
                                   size_t nUnknown, const fmi2ValueReference vKnown_ref[],
                                   size_t nKnown, const fmi2Real dvKnown[], fmi2Real dvUnknown[]),
    (c, vUnknown_ref, nUnknown, vKnown_ref, nKnown, dvKnown, dvUnknown))
FWD(fmi2SetRealInputDerivatives, (fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                  const fmi2Integer order[], const fmi2Real value[]),
    (c, vr, nvr, order, value))
FWD(fmi2GetRealOutputDerivatives, (fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                   const fmi2Integer order[], fmi2Real value[]),
    (c, vr, nvr, order, value))
FWD(fmi2DoStep, (fmi2Component c, fmi2Real currentCommunicationPoint,
                 fmi2Real communicationStepSize, fmi2Boolean noSetFMUStatePriorToCurrentPoint),
    (c, currentCommunicationPoint, communicationStepSize, noSetFMUStatePriorToCurrentPoint))
FWD(fmi2CancelStep, (fmi2Component c), (c))
FWD(fmi2GetStatus, (fmi2Component c, const fmi2StatusKind s, fmi2Status *value), (c, s, value))
FWD(fmi2GetRealStatus, (fmi2Component c, const fmi2StatusKind s, fmi2Real *value), (c, s, value))
FWD(fmi2GetIntegerStatus, (fmi2Component c, const fmi2StatusKind s, fmi2Integer *value),
    (c, s, value))
FWD(fmi2GetBooleanStatus, (fmi2Component c, const fmi2StatusKind s, fmi2Boolean *value),
    (c, s, value))
FWD(fmi2GetStringStatus, (fmi2Component c, const fmi2StatusKind s, fmi2String *value),
    (c, s, value))

/* A rejected state is freed here: the host gets fmi2Error and no state. */
EXPORT fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte serializedState[],
                                          size_t size, fmi2FMUstate *state)
{
    static fmi2Status (*f)(fmi2Component, const fmi2Byte[], size_t, fmi2FMUstate *) = NULL;
    static fmi2Status (*freef)(fmi2Component, fmi2FMUstate *) = NULL;
    if (f == NULL) {
        *(void **)(&f) = sym("fmi2DeSerializeFMUstate");
        *(void **)(&freef) = sym("fmi2FreeFMUstate");
        if (f == NULL) {
            return fmi2Error;
        }
    }
    fmi2FMUstate before = state != NULL ? *state : NULL;
    BEGIN();
    fmi2Status s = fix(c, f(c, serializedState, size, state));
    /* only a state created by this call (the host passed NULL) is freed */
    if (s >= fmi2Error && s != fmi2Fatal && before == NULL && state != NULL && *state != NULL
        && freef != NULL) {
        BEGIN();
        freef(c, state);
        tls_level = 0;
        tls_msg[0] = '\0';
        *state = NULL;
    }
    return s;
}
