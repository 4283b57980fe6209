/*
 * The FMI 2.0 co-simulation API as the project's plain C test hosts use it
 * (tests/replay_host.c and the hosts compiled by tests/test_fmu_multistep.py,
 * tests/test_fmu_plant.py and tests/test_portable.py): the callback struct of
 * fmi2Instantiate and the functions of a binary looked up by name.
 *
 *     void *h = dlopen(path, RTLD_NOW | RTLD_LOCAL);
 *     Fmi2 f;
 *     fmi2_bind(h, &f);
 *     C c = f.inst("name", 1, guid, resource_uri, &cb, 0, 0);
 */
#ifndef SACFMU_FMI2_HOST_H
#define SACFMU_FMI2_HOST_H

#include <dlfcn.h>
#include <stdarg.h>
#include <stddef.h>
#include <stdio.h>
#include <stdlib.h>

typedef void *C;
typedef unsigned int VR;
typedef struct {
    void (*logger)(void *, const char *, int, const char *, const char *, ...);
    void *(*allocateMemory)(size_t, size_t);
    void (*freeMemory)(void *);
    void (*stepFinished)(void *, int);
    void *env;
} CB;

typedef struct {
    C (*inst)(const char *, int, const char *, const char *, const CB *, int, int);
    int (*setup)(C, int, double, double, int, double);
    int (*enter)(C);
    int (*leave)(C);
    int (*setr)(C, const VR *, size_t, const double *);
    int (*seti)(C, const VR *, size_t, const int *);
    int (*getr)(C, const VR *, size_t, double *);
    int (*dostep)(C, double, double, int);
    int (*term)(C);
    void (*freei)(C);
} Fmi2;

/* Look up the functions of Fmi2 in the binary h (from dlopen); a missing one is NULL. */
static void fmi2_bind(void *h, Fmi2 *f)
{
    *(void **)&f->inst = dlsym(h, "fmi2Instantiate");
    *(void **)&f->setup = dlsym(h, "fmi2SetupExperiment");
    *(void **)&f->enter = dlsym(h, "fmi2EnterInitializationMode");
    *(void **)&f->leave = dlsym(h, "fmi2ExitInitializationMode");
    *(void **)&f->setr = dlsym(h, "fmi2SetReal");
    *(void **)&f->seti = dlsym(h, "fmi2SetInteger");
    *(void **)&f->getr = dlsym(h, "fmi2GetReal");
    *(void **)&f->dostep = dlsym(h, "fmi2DoStep");
    *(void **)&f->term = dlsym(h, "fmi2Terminate");
    *(void **)&f->freei = dlsym(h, "fmi2FreeInstance");
}

#endif
