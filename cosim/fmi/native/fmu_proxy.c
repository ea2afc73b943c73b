/*
 * FMI 2.0 front binary for pythonfmu FMUs.
 *
 * pythonfmu's own binary (shipped beside this one as <id>_pythonfmu.so) has
 * two properties that hurt users of other FMI hosts:
 *
 *  1. it is not linked to libpython and expects the host process to provide
 *     Python's symbols, in the global scope, before the interpreter starts
 *     (otherwise extension modules such as `math` fail to import); a C host
 *     without Python crashes on it, and unloading two such FMUs crashes too;
 *  2. every Python exception becomes fmi2Fatal, so an FMU cannot reject a bad
 *     input with fmi2Error and stay usable.
 *
 * This library is the FMU's binary as the host sees it. It makes Python's
 * symbols global (re-opening the libpython the FMU was built with, with
 * RTLD_GLOBAL | RTLD_NODELETE, unless the host already provides them), starts
 * the interpreter itself where none runs, loads pythonfmu's binary privately
 * while instances exist, and forwards every FMI call. The Python side
 * of our FMUs never raises; it logs an fmi2Error message instead, and this
 * proxy turns a call during which an error was logged into an fmi2Error
 * return. Error messages always reach the host's logger; other messages only
 * when the host switched logging on; never with a NULL category or text. An
 * instantiation that fails because the FMU's Python code cannot import a
 * module is reported as one message saying which module, which Python, and
 * how to choose another one (FLEXCOSIM_PYTHON).
 *
 * Value window. Entering Python costs about as much per FMI call as a small
 * model's work (pythonfmu takes the GIL, builds lists, calls a method and
 * drains its log queue every time), and a co-simulation step is mostly
 * fmi2SetReal/fmi2GetReal calls. So the Python side of our FMUs shares a
 * table of Real values with this library (flexcosim_window_attach): while
 * the FMU is stepping, setting plain inputs (no range to check) to finite
 * values and getting outputs that are up to date are served here, without
 * Python. Anything else (a NaN, a parameter, an output that needs computing,
 * any other state) takes the full path, so behaviour and messages are the
 * same either way.
 *
 * Direct calls: the calls that still need Python while stepping (fmi2DoStep,
 * and an fmi2GetReal of outputs that are out of date) call functions the
 * Python side handed over (flexcosim_window_direct), past pythonfmu's C++
 * path around a call; see the functions below.
 */
#define _GNU_SOURCE
#include <dlfcn.h>
#include <limits.h>
#include <math.h>
#include <pthread.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>
#include <unistd.h>
#include <wchar.h>

#include "fmi2Functions.h"

#include "fmu_python.h"

#define EXPORT __attribute__((visibility("default")))


/* ------------------------------------------------------------------ core */

typedef struct {
    fmi2InstantiateTYPE *instantiate;
    fmi2FreeInstanceTYPE *freeInstance;
    fmi2SetDebugLoggingTYPE *setDebugLogging;
    fmi2SetupExperimentTYPE *setupExperiment;
    fmi2EnterInitializationModeTYPE *enterInitializationMode;
    fmi2ExitInitializationModeTYPE *exitInitializationMode;
    fmi2TerminateTYPE *terminate;
    fmi2ResetTYPE *reset;
    fmi2GetRealTYPE *getReal;
    fmi2GetIntegerTYPE *getInteger;
    fmi2GetBooleanTYPE *getBoolean;
    fmi2GetStringTYPE *getString;
    fmi2SetRealTYPE *setReal;
    fmi2SetIntegerTYPE *setInteger;
    fmi2SetBooleanTYPE *setBoolean;
    fmi2SetStringTYPE *setString;
    fmi2GetFMUstateTYPE *getFMUstate;
    fmi2SetFMUstateTYPE *setFMUstate;
    fmi2FreeFMUstateTYPE *freeFMUstate;
    fmi2SerializedFMUstateSizeTYPE *serializedFMUstateSize;
    fmi2SerializeFMUstateTYPE *serializeFMUstate;
    fmi2DeSerializeFMUstateTYPE *deSerializeFMUstate;
    fmi2DoStepTYPE *doStep;
    fmi2GetRealStatusTYPE *getRealStatus;
    void (*finalize)(void);
} Core;

static Core core;
/* pythonfmu's binary keeps its interpreter guard in a global shared_ptr that
 * two things release at process exit: the C++ exit handler of the global and
 * the library's finaliser (finalizePythonInterpreter). The handler runs first
 * and leaves the pointer behind, so the finaliser drops a freed control block
 * a second time: heap corruption at exit, in every process that loaded such
 * an FMU (dlclose cannot unload the library earlier: it has STB_GNU_UNIQUE
 * symbols). Calling the finaliser when the last instance is freed empties the
 * global, after which both exit-time releases do nothing. */
static pthread_mutex_t core_lock = PTHREAD_MUTEX_INITIALIZER;
static void *core_handle = NULL;
static int core_users = 0;
/* Set once the process has begun to exit (see note_exit). */
static volatile int process_exiting = 0;


/* At exit, before pythonfmu's static objects are destroyed. Instances may
 * still be alive: a host may free them later, from its own exit handler or a
 * static destructor, or never. Either way pythonfmu's finaliser would run
 * after its global is destroyed (from release_core, or as the library's
 * destructor) and read freed memory: the process aborts with heap
 * corruption. So empty the global now, while it exists (that releases only
 * a guard whose interpreter this library or the host started, so nothing is
 * finalised), and from here on leave pythonfmu's binary alone. */
static void note_exit(void)
{
    pthread_mutex_lock(&core_lock);
    if (core.finalize != NULL)
        core.finalize();
    process_exiting = 1;
    pthread_mutex_unlock(&core_lock);
}


/* Load pythonfmu's binary; 1 on success, else 0 with core_error set. */
static int load_core(void)
{
    Dl_info info;
    char path[PATH_MAX];
    if (!make_python_global() || !start_python())
        return 0;
    if (dladdr((void *)&load_core, &info) == 0 || info.dli_fname == NULL) {
        snprintf(core_error, sizeof core_error, "cannot find the FMU binary's own path");
        return 0;
    }
    /* <dir>/<id>.so -> <dir>/<id>_pythonfmu.so */
    size_t n = strlen(info.dli_fname);
    if (n < 3 || n + 16 >= sizeof path || strcmp(info.dli_fname + n - 3, ".so") != 0) {
        snprintf(core_error, sizeof core_error, "unexpected FMU binary name '%s'", info.dli_fname);
        return 0;
    }
    memcpy(path, info.dli_fname, n - 3);
    strcpy(path + n - 3, "_pythonfmu.so");
    void *h = dlopen(path, RTLD_NOW | RTLD_LOCAL);
    if (h == NULL) {
        snprintf(core_error, sizeof core_error, "cannot load '%s': %s", path, dlerror());
        return 0;
    }
#define RESOLVE(field, name)                                                                    \
    if ((core.field = (void *)dlsym(h, name)) == NULL) {                                        \
        snprintf(core_error, sizeof core_error, "'%s' does not export %s", path, name);         \
        dlclose(h);                                                                             \
        return 0;                                                                               \
    }
    RESOLVE(instantiate, "fmi2Instantiate")
    RESOLVE(freeInstance, "fmi2FreeInstance")
    RESOLVE(setDebugLogging, "fmi2SetDebugLogging")
    RESOLVE(setupExperiment, "fmi2SetupExperiment")
    RESOLVE(enterInitializationMode, "fmi2EnterInitializationMode")
    RESOLVE(exitInitializationMode, "fmi2ExitInitializationMode")
    RESOLVE(terminate, "fmi2Terminate")
    RESOLVE(reset, "fmi2Reset")
    RESOLVE(getReal, "fmi2GetReal")
    RESOLVE(getInteger, "fmi2GetInteger")
    RESOLVE(getBoolean, "fmi2GetBoolean")
    RESOLVE(getString, "fmi2GetString")
    RESOLVE(setReal, "fmi2SetReal")
    RESOLVE(setInteger, "fmi2SetInteger")
    RESOLVE(setBoolean, "fmi2SetBoolean")
    RESOLVE(setString, "fmi2SetString")
    RESOLVE(getFMUstate, "fmi2GetFMUstate")
    RESOLVE(setFMUstate, "fmi2SetFMUstate")
    RESOLVE(freeFMUstate, "fmi2FreeFMUstate")
    RESOLVE(serializedFMUstateSize, "fmi2SerializedFMUstateSize")
    RESOLVE(serializeFMUstate, "fmi2SerializeFMUstate")
    RESOLVE(deSerializeFMUstate, "fmi2DeSerializeFMUstate")
    RESOLVE(doStep, "fmi2DoStep")
    RESOLVE(getRealStatus, "fmi2GetRealStatus")
#undef RESOLVE
    core.finalize = (void (*)(void))dlsym(h, "finalizePythonInterpreter"); /* optional */
    core_handle = h;
    /* Registered after pythonfmu's binary registered the destructors of its
     * static objects, so it runs before them at exit (handlers run in reverse
     * order). Registered once: that binary is never really unloaded (see
     * core_lock), so its destructors are registered once too. */
    static int exit_noted = 0;
    if (!exit_noted && atexit(note_exit) == 0)
        exit_noted = 1;
    return 1;
}

static int acquire_core(void)
{
    pthread_mutex_lock(&core_lock);
    int ok = core_users > 0 || load_core();
    if (ok)
        core_users++;
    pthread_mutex_unlock(&core_lock);
    return ok;
}

static void release_core(void)
{
    pthread_mutex_lock(&core_lock);
    if (core_users > 0 && --core_users == 0) {
        if (process_exiting) {
            /* note_exit ran the finaliser; its global may be destroyed by now,
             * and nothing needs unloading before the process ends. */
            pthread_mutex_unlock(&core_lock);
            return;
        }
        if (core.finalize != NULL)
            core.finalize();
        dlclose(core_handle);
        core_handle = NULL;
        memset(&core, 0, sizeof core);
    }
    pthread_mutex_unlock(&core_lock);
}

/* ------------------------------------------------------------- instances */

/* The table the Python side shares (indices are value references). */
enum { WINDOW_ON, WINDOW_INPUTS_PENDING, WINDOW_OUTPUTS_VALID };
enum { FAST_SET = 1, FAST_GET = 2 };
typedef struct {
    double *values;              /* NULL: no window, every call goes to Python */
    const unsigned char *flags;  /* FAST_SET: plain Real input; FAST_GET: Real output */
    int *control;                /* WINDOW_ON: stepping; the other two as named */
    size_t n;
    int feedthrough;             /* setting an input makes the outputs stale */
    void *step;                  /* the Python side's doStep (a borrowed PyObject *), or NULL */
    void *refresh;               /* its function making the outputs current (borrowed), or NULL */
} Window;

typedef struct {
    fmi2Component inner;
    Window window;
    fmi2CallbackFunctions host;     /* what the host gave us */
    fmi2CallbackFunctions for_core; /* what the core calls: our logger */
    fmi2Boolean logging_on;
    fmi2Status worst;               /* worst status logged during the current call */
    char *instance_name;
    /* During fmi2Instantiate the core's messages wait here, so that a failure
     * we can explain replaces them with one message (see fmi2Instantiate). */
    int holding;
    struct Held *held, **held_end;
} Proxy;

typedef struct Held {
    struct Held *next;
    fmi2Status status;
    char *category, *message;
} Held;

/* The instance whose call into the core is running on this thread: the one a
 * Python-side flexcosim_window_attach() belongs to. */
static __thread Proxy *calling = NULL;

/* Called by the Python side of an instance, while the proxy forwards a call
 * of that instance (its construction in fmi2Instantiate or fmi2Reset). The
 * memory stays owned by the Python object; the proxy forgets it before that
 * object can go (fmi2Reset, fmi2FreeInstance). Returns 1 if attached. */
EXPORT int flexcosim_window_attach(double *values, const unsigned char *flags, int *control, size_t n,
                                   int feedthrough)
{
    if (calling == NULL || values == NULL || flags == NULL || control == NULL)
        return 0;
    Window w = {values, flags, control, n, feedthrough, NULL, NULL};
    calling->window = w;
    return 1;
}

static int fast_set_real(Proxy *p, const fmi2ValueReference vr[], size_t nvr, const fmi2Real value[])
{
    const Window *w = &p->window;
    if (w->values == NULL || !w->control[WINDOW_ON] || (nvr > 0 && (vr == NULL || value == NULL)))
        return 0;
    for (size_t i = 0; i < nvr; i++)
        if (vr[i] >= w->n || !(w->flags[vr[i]] & FAST_SET) || !isfinite(value[i]))
            return 0;
    for (size_t i = 0; i < nvr; i++)
        w->values[vr[i]] = value[i];
    if (nvr > 0) {
        w->control[WINDOW_INPUTS_PENDING] = 1;
        if (w->feedthrough)
            w->control[WINDOW_OUTPUTS_VALID] = 0;
    }
    return 1;
}

static int fast_get_real(Proxy *p, const fmi2ValueReference vr[], size_t nvr, fmi2Real value[])
{
    const Window *w = &p->window;
    if (w->values == NULL || !w->control[WINDOW_ON] || !w->control[WINDOW_OUTPUTS_VALID]
        || (nvr > 0 && (vr == NULL || value == NULL)))
        return 0;
    for (size_t i = 0; i < nvr; i++)
        if (vr[i] >= w->n || !(w->flags[vr[i]] & FAST_GET))
            return 0;
    for (size_t i = 0; i < nvr; i++)
        value[i] = w->values[vr[i]];
    return 1;
}

/* FMI 2.0 names these log categories for messages of a status. pythonfmu
 * sends some messages (every Python exception it turns into fmi2Fatal) with
 * a NULL category, and hosts that build a string from it abort (OMSimulator:
 * std::logic_error). */
static const char *category_for(fmi2Status status)
{
    switch (status) {
    case fmi2OK: return "logAll";
    case fmi2Warning: return "logStatusWarning";
    case fmi2Discard: return "logStatusDiscard";
    case fmi2Error: return "logStatusError";
    case fmi2Fatal: return "logStatusFatal";
    case fmi2Pending: return "logStatusPending";
    }
    return "logAll";
}

/* The one way into the host's logger: never with a NULL string, never with
 * the message as a format (the text is finished: a '%' in it is a '%'). */
static void to_host(const fmi2CallbackFunctions *f, fmi2String instance, fmi2Status status,
                    fmi2String category, fmi2String message)
{
    if (f == NULL || f->logger == NULL)
        return;
    f->logger(f->componentEnvironment, instance != NULL ? instance : "", status,
              category != NULL ? category : category_for(status), "%s",
              message != NULL ? message : "(the FMU logged a message without text)");
}

static void hold(Proxy *p, fmi2String instance, fmi2Status status, fmi2String category, fmi2String message)
{
    (void)instance; /* always p's: the core logs for the instance it is making */
    Held *h = calloc(1, sizeof *h);
    if (h != NULL) {
        h->status = status;
        h->category = category != NULL ? strdup(category) : NULL;
        h->message = message != NULL ? strdup(message) : NULL;
    }
    if (h == NULL || (category != NULL && h->category == NULL) || (message != NULL && h->message == NULL)) {
        /* no memory to wait in: better early than lost */
        if (h != NULL) {
            free(h->category);
            free(h->message);
            free(h);
        }
        to_host(&p->host, p->instance_name, status, category, message);
        return;
    }
    *p->held_end = h;
    p->held_end = &h->next;
}

/* Pass the held messages on (send != 0) or drop them; stop holding. */
static void release_held(Proxy *p, int send)
{
    Held *h = p->held;
    while (h != NULL) {
        Held *next = h->next;
        if (send)
            to_host(&p->host, p->instance_name, h->status, h->category, h->message);
        free(h->category);
        free(h->message);
        free(h);
        h = next;
    }
    p->held = NULL;
    p->held_end = &p->held;
    p->holding = 0;
}

static void proxy_logger(fmi2ComponentEnvironment env, fmi2String instance, fmi2Status status,
                         fmi2String category, fmi2String message, ...)
{
    Proxy *p = (Proxy *)env;
    if (status > p->worst)
        p->worst = status;
    if (!p->logging_on && status < fmi2Error)
        return;
    if (p->holding)
        hold(p, instance, status, category, message);
    else
        to_host(&p->host, instance != NULL ? instance : p->instance_name, status, category, message);
}

static void host_log(const fmi2CallbackFunctions *f, fmi2String instance, const char *message)
{
    to_host(f, instance, fmi2Error, "logStatusError", message);
}


static fmi2Status finish(Proxy *p, fmi2Status status)
{
    if (status < fmi2Error && p->worst >= fmi2Error)
        return fmi2Error;
    return status;
}

/* Direct calls (fmu_python.h). After flexcosim_window_attach, the Python side
 * may hand over its doStep (`step`, called with (currentCommunicationPoint,
 * communicationStepSize), returning the fmi2Status) and `refresh` (making the
 * window's outputs current for an fmi2GetReal of outputs that are out of
 * date); both pass on what they logged through flexcosim_window_log, so an
 * error logged during the call makes it fail with fmi2Error, as through the
 * core. Returns the handle for those messages, NULL if every call keeps
 * going through the core. */
FLEXCOSIM_DIRECT_REGISTRATION(flexcosim_window_direct)

/* A message the Python side logged during a direct call. */
EXPORT void flexcosim_window_log(void *handle, int status, const char *category, const char *message)
{
    Proxy *p = (Proxy *)handle;
    proxy_logger(p, p->instance_name, (fmi2Status)status, category, message);
}

/* One of the Python side's direct functions, with (t, h) for `step`. */
static fmi2Status call_python(Proxy *p, void *function, const char *name, int timed, double t, double h)
{
    p->worst = fmi2OK;
    long status = py_call_status(function, timed, t, h);
    if (status < fmi2OK || status > fmi2Pending) {
        char text[128];
        snprintf(text, sizeof text, "%s: internal error: the FMU's Python function failed", name);
        host_log(&p->host, p->instance_name, text);
        return fmi2Error;
    }
    return finish(p, (fmi2Status)status);
}

/* Whether the direct calls may run: not once the host's Python is gone at exit. */
static int direct_ok(const Proxy *p, const void *function)
{
    return function != NULL && p->window.control[WINDOW_ON] && (!process_exiting || python_alive());
}

/* An fmi2GetReal of outputs only, while stepping, that the window would serve
 * if they were up to date: 1 when served (status in `out`) after the Python
 * side refreshed them, 0 when the core must serve it. */
static int refreshed_get(Proxy *p, const fmi2ValueReference vr[], size_t nvr, fmi2Real value[], fmi2Status *out)
{
    const Window *w = &p->window;
    if (w->values == NULL || !direct_ok(p, w->refresh) || nvr == 0 || vr == NULL || value == NULL)
        return 0;
    for (size_t i = 0; i < nvr; i++)
        if (vr[i] >= w->n || !(w->flags[vr[i]] & FAST_GET))
            return 0;
    fmi2Status status = call_python(p, w->refresh, "fmi2GetReal", 0, 0.0, 0.0);
    if (status >= fmi2Error) {
        *out = status; /* what went wrong is logged */
        return 1;
    }
    if (!fast_get_real(p, vr, nvr, value))
        return 0; /* not numbers, say: Python serves them */
    *out = status;
    return 1;
}

EXPORT const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }
EXPORT const char *fmi2GetVersion(void) { return fmi2Version; }

EXPORT fmi2Component fmi2Instantiate(fmi2String instanceName, fmi2Type fmuType, fmi2String fmuGUID,
                                     fmi2String fmuResourceLocation,
                                     const fmi2CallbackFunctions *functions, fmi2Boolean visible,
                                     fmi2Boolean loggingOn)
{
    if (fmuType != fmi2CoSimulation) {
        host_log(functions, instanceName, "this FMU supports Co-Simulation only (fmuType must be fmi2CoSimulation)");
        return NULL;
    }
    if (!acquire_core()) {
        host_log(functions, instanceName, core_error);
        return NULL;
    }
    Proxy *p = calloc(1, sizeof *p);
    if (p == NULL) {
        release_core();
        return NULL;
    }
    if (functions != NULL)
        p->host = *functions;
    p->for_core = p->host;
    p->for_core.logger = proxy_logger;
    p->for_core.componentEnvironment = p;
    p->logging_on = loggingOn;
    p->instance_name = strdup(instanceName != NULL ? instanceName : "");
    if (p->instance_name == NULL) {
        free(p);
        release_core();
        return NULL;
    }
    p->held_end = &p->held;
    p->holding = 1;
    /* Logging stays on inside so that error messages always reach us. */
    Proxy *outer = calling;
    calling = p;
    p->inner = core.instantiate(instanceName, fmuType, fmuGUID, fmuResourceLocation, &p->for_core,
                                visible, fmi2True);
    calling = outer;
    if (p->inner == NULL) {
        /* pythonfmu reports a missing module as a Python traceback in an
         * fmi2Fatal message; say instead what is missing where and what to do. */
        char why[2 * PATH_MAX + 1024];
        int explained = explain_failed_instantiation(fmuResourceLocation, why, sizeof why);
        release_held(p, !explained);
        if (explained)
            host_log(&p->host, p->instance_name, why);
        free(p->instance_name);
        free(p);
        release_core();
        return NULL;
    }
    release_held(p, 1);
    return p;
}

EXPORT void fmi2FreeInstance(fmi2Component c)
{
    Proxy *p = (Proxy *)c;
    if (p == NULL || core.freeInstance == NULL)
        return;
    memset(&p->window, 0, sizeof p->window); /* its memory goes with the Python object */
    /* At exit, after the host's Python was finalised, the core would call
     * into a dead interpreter; the process is ending, so leave it be. */
    if (!process_exiting || python_alive())
        core.freeInstance(p->inner);
    free(p->instance_name);
    free(p);
    release_core();
}

EXPORT fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean loggingOn, size_t nCategories,
                                      const fmi2String categories[])
{
    (void)nCategories;
    (void)categories;
    Proxy *p = (Proxy *)c;
    if (p == NULL)
        return fmi2Error;
    p->logging_on = loggingOn;
    return fmi2OK;
}

/* Forward a call whose first argument is the component. */
#define FORWARD(call)                                                                           \
    Proxy *p = (Proxy *)c;                                                                      \
    if (p == NULL)                                                                              \
        return fmi2Error;                                                                       \
    p->worst = fmi2OK;                                                                          \
    Proxy *outer = calling;                                                                     \
    calling = p;                                                                                \
    fmi2Status status = core.call;                                                              \
    calling = outer;                                                                            \
    return finish(p, status);

EXPORT fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean toleranceDefined, fmi2Real tolerance,
                                      fmi2Real startTime, fmi2Boolean stopTimeDefined, fmi2Real stopTime)
{
    FORWARD(setupExperiment(p->inner, toleranceDefined, tolerance, startTime, stopTimeDefined, stopTime))
}

EXPORT fmi2Status fmi2EnterInitializationMode(fmi2Component c) { FORWARD(enterInitializationMode(p->inner)) }
EXPORT fmi2Status fmi2ExitInitializationMode(fmi2Component c) { FORWARD(exitInitializationMode(p->inner)) }
EXPORT fmi2Status fmi2Terminate(fmi2Component c) { FORWARD(terminate(p->inner)) }
EXPORT fmi2Status fmi2Reset(fmi2Component c)
{
    /* pythonfmu replaces the Python object, and with it the window's memory;
     * the new object attaches its own */
    if (c != NULL)
        memset(&((Proxy *)c)->window, 0, sizeof(Window));
    FORWARD(reset(p->inner))
}

EXPORT fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Real value[])
{
    if (c != NULL && fast_get_real((Proxy *)c, vr, nvr, value))
        return fmi2OK;
    fmi2Status refreshed;
    if (c != NULL && refreshed_get((Proxy *)c, vr, nvr, value, &refreshed))
        return refreshed;
    FORWARD(getReal(p->inner, vr, nvr, value))
}
EXPORT fmi2Status fmi2GetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Integer value[])
{
    FORWARD(getInteger(p->inner, vr, nvr, value))
}
EXPORT fmi2Status fmi2GetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Boolean value[])
{
    FORWARD(getBoolean(p->inner, vr, nvr, value))
}
EXPORT fmi2Status fmi2GetString(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2String value[])
{
    FORWARD(getString(p->inner, vr, nvr, value))
}
EXPORT fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Real value[])
{
    if (c != NULL && fast_set_real((Proxy *)c, vr, nvr, value))
        return fmi2OK;
    FORWARD(setReal(p->inner, vr, nvr, value))
}
EXPORT fmi2Status fmi2SetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                 const fmi2Integer value[])
{
    FORWARD(setInteger(p->inner, vr, nvr, value))
}
EXPORT fmi2Status fmi2SetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                 const fmi2Boolean value[])
{
    FORWARD(setBoolean(p->inner, vr, nvr, value))
}
EXPORT fmi2Status fmi2SetString(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                const fmi2String value[])
{
    FORWARD(setString(p->inner, vr, nvr, value))
}

EXPORT fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate *state) { FORWARD(getFMUstate(p->inner, state)) }
EXPORT fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate state)
{
    Proxy *p = (Proxy *)c;
    if (p == NULL)
        return fmi2Error;
    if (state == NULL) {
        host_log(&p->host, p->instance_name, "fmi2SetFMUstate: the state is NULL");
        return fmi2Error;
    }
    p->worst = fmi2OK;
    return finish(p, core.setFMUstate(p->inner, state));
}
EXPORT fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate *state)
{
    Proxy *p = (Proxy *)c;
    if (p == NULL)
        return fmi2Error;
    if (state == NULL || *state == NULL)
        return fmi2OK; /* freeing nothing is allowed */
    p->worst = fmi2OK;
    fmi2Status s = finish(p, core.freeFMUstate(p->inner, state));
    *state = NULL;
    return s;
}
EXPORT fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate state, size_t *size)
{
    Proxy *p = (Proxy *)c;
    if (p == NULL || state == NULL)
        return fmi2Error;
    p->worst = fmi2OK;
    return finish(p, core.serializedFMUstateSize(p->inner, state, size));
}
EXPORT fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate state, fmi2Byte serializedState[],
                                        size_t size)
{
    Proxy *p = (Proxy *)c;
    if (p == NULL || state == NULL)
        return fmi2Error;
    p->worst = fmi2OK;
    return finish(p, core.serializeFMUstate(p->inner, state, serializedState, size));
}
EXPORT fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte serializedState[], size_t size,
                                          fmi2FMUstate *state)
{
    FORWARD(deSerializeFMUstate(p->inner, serializedState, size, state))
}

EXPORT fmi2Status fmi2GetDirectionalDerivative(fmi2Component c, const fmi2ValueReference vUnknown_ref[],
                                               size_t nUnknown, const fmi2ValueReference vKnown_ref[],
                                               size_t nKnown, const fmi2Real dvKnown[], fmi2Real dvUnknown[])
{
    (void)vUnknown_ref; (void)nUnknown; (void)vKnown_ref; (void)nKnown; (void)dvKnown; (void)dvUnknown;
    Proxy *p = (Proxy *)c;
    if (p != NULL)
        host_log(&p->host, p->instance_name, "fmi2GetDirectionalDerivative is not provided (providesDirectionalDerivative=false)");
    return fmi2Error;
}

EXPORT fmi2Status fmi2SetRealInputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                              const fmi2Integer order[], const fmi2Real value[])
{
    (void)vr; (void)nvr; (void)order; (void)value;
    Proxy *p = (Proxy *)c;
    if (p != NULL)
        host_log(&p->host, p->instance_name, "fmi2SetRealInputDerivatives is not supported (canInterpolateInputs=false)");
    return fmi2Error;
}

EXPORT fmi2Status fmi2GetRealOutputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                               const fmi2Integer order[], fmi2Real value[])
{
    (void)vr; (void)nvr; (void)order; (void)value;
    Proxy *p = (Proxy *)c;
    if (p != NULL)
        host_log(&p->host, p->instance_name, "fmi2GetRealOutputDerivatives is not supported (maxOutputDerivativeOrder=0)");
    return fmi2Error;
}

EXPORT fmi2Status fmi2DoStep(fmi2Component c, fmi2Real currentCommunicationPoint,
                             fmi2Real communicationStepSize, fmi2Boolean noSetFMUStatePriorToCurrentPoint)
{
    Proxy *direct = (Proxy *)c;
    if (direct != NULL && direct->window.values != NULL && direct_ok(direct, direct->window.step))
        return call_python(direct, direct->window.step, "fmi2DoStep", 1, currentCommunicationPoint,
                           communicationStepSize);
    FORWARD(doStep(p->inner, currentCommunicationPoint, communicationStepSize, noSetFMUStatePriorToCurrentPoint))
}

EXPORT fmi2Status fmi2CancelStep(fmi2Component c)
{
    Proxy *p = (Proxy *)c;
    if (p != NULL)
        host_log(&p->host, p->instance_name, "fmi2CancelStep: doStep never runs asynchronously here");
    return fmi2Error;
}

EXPORT fmi2Status fmi2GetStatus(fmi2Component c, const fmi2StatusKind s, fmi2Status *value)
{
    (void)s;
    Proxy *p = (Proxy *)c;
    if (p == NULL || value == NULL)
        return fmi2Error;
    if (s == fmi2DoStepStatus) {
        *value = fmi2OK;
        return fmi2OK;
    }
    host_log(&p->host, p->instance_name, "fmi2GetStatus: only fmi2DoStepStatus is available");
    return fmi2Discard;
}

EXPORT fmi2Status fmi2GetRealStatus(fmi2Component c, const fmi2StatusKind s, fmi2Real *value)
{
    FORWARD(getRealStatus(p->inner, s, value))
}

EXPORT fmi2Status fmi2GetIntegerStatus(fmi2Component c, const fmi2StatusKind s, fmi2Integer *value)
{
    (void)s; (void)value;
    (void)c;
    return fmi2Discard;
}

EXPORT fmi2Status fmi2GetBooleanStatus(fmi2Component c, const fmi2StatusKind s, fmi2Boolean *value)
{
    if (c == NULL || value == NULL)
        return fmi2Error;
    if (s == fmi2Terminated) {
        *value = fmi2False;
        return fmi2OK;
    }
    return fmi2Discard;
}

EXPORT fmi2Status fmi2GetStringStatus(fmi2Component c, const fmi2StatusKind s, fmi2String *value)
{
    (void)s; (void)value;
    (void)c;
    return fmi2Discard;
}
