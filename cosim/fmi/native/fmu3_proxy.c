/*
 * FMI 3.0 front binary for pythonfmu3 FMUs (the FMI 2.0 one is fmu_proxy.c).
 *
 * pythonfmu3's binary (shipped beside this one as <id>_pythonfmu3.so) has the
 * properties of pythonfmu's that fmu_proxy.c works around:
 *
 *  1. it is not linked to libpython and expects the host process to provide
 *     Python's symbols before the interpreter starts, so a C host without
 *     Python cannot load it;
 *  2. every Python exception becomes fmi3Fatal, and a call that only logs an
 *     error (fmi3SetFloat64, fmi3ExitInitializationMode, ...) still returns
 *     fmi3OK: an FMU cannot reject a bad input with fmi3Error;
 *  3. its interpreter guard is a global shared_ptr released twice at process
 *     exit (the C++ exit handler, then the library's finaliser
 *     finalizePythonInterpreter): heap corruption at exit in every process
 *     that loaded two such FMUs.
 *
 * This library is the FMU's binary as the host sees it. It makes Python's
 * symbols global and starts the interpreter where none runs (fmu_python.h,
 * shared with fmu_proxy.c), loads pythonfmu3's binary privately while
 * instances exist, and forwards every FMI 3.0 call. The Python side of our
 * FMUs (cosim.fmi.adapter3) never raises; it logs an fmi3Error message
 * instead, and a call during which an error was logged returns fmi3Error.
 * Error messages always reach the host's logger, other messages only when
 * logging is on, never with a NULL category or text. An instantiation that
 * fails because the FMU's Python code cannot import a module (numpy) is one
 * message naming the module, the Python and FLEXCOSIM_PYTHON, and a NULL
 * instance. At exit the finaliser runs once, before pythonfmu3's static
 * objects are destroyed, so a host that exits with instances alive ends
 * cleanly.
 *
 * Value window, as in fmu_proxy.c: the Python side (cosim.fmi.adapter3)
 * shares the Float64 values of the FMU's table with this library
 * (flexcosim_window3_attach), so that while the FMU is stepping,
 * fmi3SetFloat64 of plain inputs (no range to check) with finite values and
 * fmi3GetFloat64 of outputs that are up to date are served here, without
 * Python. Anything else takes the full path, with the same behaviour. The
 * window also carries fmi3EnterInitializationMode's startTime, which
 * pythonfmu3's binary does not pass on to Python.
 *
 * Direct calls: pythonfmu3's C++ path around a call into Python (a method
 * looked up by name, the result's attributes by name, its log buffer read
 * attribute by attribute) costs about a microsecond more per call than
 * pythonfmu's. The Python side may give this library two functions
 * (flexcosim_window3_direct) that it then calls itself: `step`, called by
 * fmi3DoStep with (currentCommunicationPoint, communicationStepSize), returns
 * the fmi3Status; `refresh`, called by an fmi3GetFloat64 of outputs that are
 * out of date (a controller's outputs after new inputs), brings the window's
 * outputs up to date, which the get then serves. Both pass on what they
 * logged through flexcosim_window3_log, so an error logged during the call
 * makes it fail with fmi3Error, as through the core. Everything else still
 * goes through the core.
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

#include "fmi3Functions.h"

#include "fmu_python.h"

#define EXPORT __attribute__((visibility("default")))

/* ------------------------------------------------------------------ core */

typedef struct {
    fmi3InstantiateCoSimulationTYPE *instantiateCoSimulation;
    fmi3FreeInstanceTYPE *freeInstance;
    fmi3SetDebugLoggingTYPE *setDebugLogging;
    fmi3EnterInitializationModeTYPE *enterInitializationMode;
    fmi3ExitInitializationModeTYPE *exitInitializationMode;
    fmi3EnterEventModeTYPE *enterEventMode;
    fmi3TerminateTYPE *terminate;
    fmi3ResetTYPE *reset;
    fmi3GetFloat32TYPE *getFloat32;
    fmi3GetFloat64TYPE *getFloat64;
    fmi3GetInt8TYPE *getInt8;
    fmi3GetUInt8TYPE *getUInt8;
    fmi3GetInt16TYPE *getInt16;
    fmi3GetUInt16TYPE *getUInt16;
    fmi3GetInt32TYPE *getInt32;
    fmi3GetUInt32TYPE *getUInt32;
    fmi3GetInt64TYPE *getInt64;
    fmi3GetUInt64TYPE *getUInt64;
    fmi3GetBooleanTYPE *getBoolean;
    fmi3GetStringTYPE *getString;
    fmi3GetBinaryTYPE *getBinary;
    fmi3GetClockTYPE *getClock;
    fmi3SetFloat32TYPE *setFloat32;
    fmi3SetFloat64TYPE *setFloat64;
    fmi3SetInt8TYPE *setInt8;
    fmi3SetUInt8TYPE *setUInt8;
    fmi3SetInt16TYPE *setInt16;
    fmi3SetUInt16TYPE *setUInt16;
    fmi3SetInt32TYPE *setInt32;
    fmi3SetUInt32TYPE *setUInt32;
    fmi3SetInt64TYPE *setInt64;
    fmi3SetUInt64TYPE *setUInt64;
    fmi3SetBooleanTYPE *setBoolean;
    fmi3SetStringTYPE *setString;
    fmi3SetBinaryTYPE *setBinary;
    fmi3SetClockTYPE *setClock;
    fmi3GetNumberOfVariableDependenciesTYPE *getNumberOfVariableDependencies;
    fmi3GetVariableDependenciesTYPE *getVariableDependencies;
    fmi3GetFMUStateTYPE *getFMUState;
    fmi3SetFMUStateTYPE *setFMUState;
    fmi3FreeFMUStateTYPE *freeFMUState;
    fmi3SerializedFMUStateSizeTYPE *serializedFMUStateSize;
    fmi3SerializeFMUStateTYPE *serializeFMUState;
    fmi3DeserializeFMUStateTYPE *deserializeFMUState;
    fmi3GetDirectionalDerivativeTYPE *getDirectionalDerivative;
    fmi3GetAdjointDerivativeTYPE *getAdjointDerivative;
    fmi3EnterConfigurationModeTYPE *enterConfigurationMode;
    fmi3ExitConfigurationModeTYPE *exitConfigurationMode;
    fmi3GetIntervalDecimalTYPE *getIntervalDecimal;
    fmi3GetIntervalFractionTYPE *getIntervalFraction;
    fmi3GetShiftDecimalTYPE *getShiftDecimal;
    fmi3GetShiftFractionTYPE *getShiftFraction;
    fmi3SetIntervalDecimalTYPE *setIntervalDecimal;
    fmi3SetIntervalFractionTYPE *setIntervalFraction;
    fmi3SetShiftDecimalTYPE *setShiftDecimal;
    fmi3SetShiftFractionTYPE *setShiftFraction;
    fmi3EvaluateDiscreteStatesTYPE *evaluateDiscreteStates;
    fmi3UpdateDiscreteStatesTYPE *updateDiscreteStates;
    fmi3EnterContinuousTimeModeTYPE *enterContinuousTimeMode;
    fmi3CompletedIntegratorStepTYPE *completedIntegratorStep;
    fmi3SetTimeTYPE *setTime;
    fmi3SetContinuousStatesTYPE *setContinuousStates;
    fmi3GetContinuousStateDerivativesTYPE *getContinuousStateDerivatives;
    fmi3GetEventIndicatorsTYPE *getEventIndicators;
    fmi3GetContinuousStatesTYPE *getContinuousStates;
    fmi3GetNominalsOfContinuousStatesTYPE *getNominalsOfContinuousStates;
    fmi3GetNumberOfEventIndicatorsTYPE *getNumberOfEventIndicators;
    fmi3GetNumberOfContinuousStatesTYPE *getNumberOfContinuousStates;
    fmi3EnterStepModeTYPE *enterStepMode;
    fmi3GetOutputDerivativesTYPE *getOutputDerivatives;
    fmi3DoStepTYPE *doStep;
    fmi3ActivateModelPartitionTYPE *activateModelPartition;
    void (*finalize)(void);
} Core;

static Core core;
/* See fmu_proxy.c: the core is loaded while instances exist, its finaliser
 * empties its global when the last instance goes or when the process begins
 * to exit, whichever comes first, and from then on the core is left alone. */
static pthread_mutex_t core_lock = PTHREAD_MUTEX_INITIALIZER;
static void *core_handle = NULL;
static int core_users = 0;
static volatile int process_exiting = 0;

static void note_exit(void)
{
    pthread_mutex_lock(&core_lock);
    if (core.finalize != NULL)
        core.finalize();
    process_exiting = 1;
    pthread_mutex_unlock(&core_lock);
}

/* Load pythonfmu3's binary; 1 on success, else 0 with core_error set. */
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
    /* <dir>/<id>.so -> <dir>/<id>_pythonfmu3.so */
    size_t n = strlen(info.dli_fname);
    if (n < 3 || n + 16 >= sizeof path || strcmp(info.dli_fname + n - 3, ".so") != 0) {
        snprintf(core_error, sizeof core_error, "unexpected FMU binary name '%s'", info.dli_fname);
        return 0;
    }
    memcpy(path, info.dli_fname, n - 3);
    strcpy(path + n - 3, "_pythonfmu3.so");
    void *h = dlopen(path, RTLD_NOW | RTLD_LOCAL);
    if (h == NULL) {
        snprintf(core_error, sizeof core_error, "cannot load '%s': %s", path, dlerror());
        return 0;
    }
    core.instantiateCoSimulation = (void *)dlsym(h, "fmi3InstantiateCoSimulation");
    core.freeInstance = (void *)dlsym(h, "fmi3FreeInstance");
    core.setDebugLogging = (void *)dlsym(h, "fmi3SetDebugLogging");
    if (core.instantiateCoSimulation == NULL || core.freeInstance == NULL) {
        snprintf(core_error, sizeof core_error, "'%s' is not an FMI 3.0 Co-Simulation binary", path);
        dlclose(h);
        memset(&core, 0, sizeof core);
        return 0;
    }
    /* A function the core lacks stays NULL: the call then returns fmi3Error. */
#define RESOLVE(field, name) core.field = (void *)dlsym(h, name);
    RESOLVE(enterInitializationMode, "fmi3EnterInitializationMode")
    RESOLVE(exitInitializationMode, "fmi3ExitInitializationMode")
    RESOLVE(enterEventMode, "fmi3EnterEventMode")
    RESOLVE(terminate, "fmi3Terminate")
    RESOLVE(reset, "fmi3Reset")
    RESOLVE(getFloat32, "fmi3GetFloat32")
    RESOLVE(getFloat64, "fmi3GetFloat64")
    RESOLVE(getInt8, "fmi3GetInt8")
    RESOLVE(getUInt8, "fmi3GetUInt8")
    RESOLVE(getInt16, "fmi3GetInt16")
    RESOLVE(getUInt16, "fmi3GetUInt16")
    RESOLVE(getInt32, "fmi3GetInt32")
    RESOLVE(getUInt32, "fmi3GetUInt32")
    RESOLVE(getInt64, "fmi3GetInt64")
    RESOLVE(getUInt64, "fmi3GetUInt64")
    RESOLVE(getBoolean, "fmi3GetBoolean")
    RESOLVE(getString, "fmi3GetString")
    RESOLVE(getBinary, "fmi3GetBinary")
    RESOLVE(getClock, "fmi3GetClock")
    RESOLVE(setFloat32, "fmi3SetFloat32")
    RESOLVE(setFloat64, "fmi3SetFloat64")
    RESOLVE(setInt8, "fmi3SetInt8")
    RESOLVE(setUInt8, "fmi3SetUInt8")
    RESOLVE(setInt16, "fmi3SetInt16")
    RESOLVE(setUInt16, "fmi3SetUInt16")
    RESOLVE(setInt32, "fmi3SetInt32")
    RESOLVE(setUInt32, "fmi3SetUInt32")
    RESOLVE(setInt64, "fmi3SetInt64")
    RESOLVE(setUInt64, "fmi3SetUInt64")
    RESOLVE(setBoolean, "fmi3SetBoolean")
    RESOLVE(setString, "fmi3SetString")
    RESOLVE(setBinary, "fmi3SetBinary")
    RESOLVE(setClock, "fmi3SetClock")
    RESOLVE(getNumberOfVariableDependencies, "fmi3GetNumberOfVariableDependencies")
    RESOLVE(getVariableDependencies, "fmi3GetVariableDependencies")
    RESOLVE(getFMUState, "fmi3GetFMUState")
    RESOLVE(setFMUState, "fmi3SetFMUState")
    RESOLVE(freeFMUState, "fmi3FreeFMUState")
    RESOLVE(serializedFMUStateSize, "fmi3SerializedFMUStateSize")
    RESOLVE(serializeFMUState, "fmi3SerializeFMUState")
    RESOLVE(deserializeFMUState, "fmi3DeserializeFMUState")
    RESOLVE(getDirectionalDerivative, "fmi3GetDirectionalDerivative")
    RESOLVE(getAdjointDerivative, "fmi3GetAdjointDerivative")
    RESOLVE(enterConfigurationMode, "fmi3EnterConfigurationMode")
    RESOLVE(exitConfigurationMode, "fmi3ExitConfigurationMode")
    RESOLVE(getIntervalDecimal, "fmi3GetIntervalDecimal")
    RESOLVE(getIntervalFraction, "fmi3GetIntervalFraction")
    RESOLVE(getShiftDecimal, "fmi3GetShiftDecimal")
    RESOLVE(getShiftFraction, "fmi3GetShiftFraction")
    RESOLVE(setIntervalDecimal, "fmi3SetIntervalDecimal")
    RESOLVE(setIntervalFraction, "fmi3SetIntervalFraction")
    RESOLVE(setShiftDecimal, "fmi3SetShiftDecimal")
    RESOLVE(setShiftFraction, "fmi3SetShiftFraction")
    RESOLVE(evaluateDiscreteStates, "fmi3EvaluateDiscreteStates")
    RESOLVE(updateDiscreteStates, "fmi3UpdateDiscreteStates")
    RESOLVE(enterContinuousTimeMode, "fmi3EnterContinuousTimeMode")
    RESOLVE(completedIntegratorStep, "fmi3CompletedIntegratorStep")
    RESOLVE(setTime, "fmi3SetTime")
    RESOLVE(setContinuousStates, "fmi3SetContinuousStates")
    RESOLVE(getContinuousStateDerivatives, "fmi3GetContinuousStateDerivatives")
    RESOLVE(getEventIndicators, "fmi3GetEventIndicators")
    RESOLVE(getContinuousStates, "fmi3GetContinuousStates")
    RESOLVE(getNominalsOfContinuousStates, "fmi3GetNominalsOfContinuousStates")
    RESOLVE(getNumberOfEventIndicators, "fmi3GetNumberOfEventIndicators")
    RESOLVE(getNumberOfContinuousStates, "fmi3GetNumberOfContinuousStates")
    RESOLVE(enterStepMode, "fmi3EnterStepMode")
    RESOLVE(getOutputDerivatives, "fmi3GetOutputDerivatives")
    RESOLVE(doStep, "fmi3DoStep")
    RESOLVE(activateModelPartition, "fmi3ActivateModelPartition")
#undef RESOLVE
    core.finalize = (void (*)(void))dlsym(h, "finalizePythonInterpreter");
    core_handle = h;
    /* registered after the core's static objects, so it runs before their destructors */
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
    if (core_users > 0 && --core_users == 0 && !process_exiting) {
        if (core.finalize != NULL)
            core.finalize();
        dlclose(core_handle);
        core_handle = NULL;
        memset(&core, 0, sizeof core);
    }
    pthread_mutex_unlock(&core_lock);
}

/* ------------------------------------------------------------- instances */

typedef struct Held {
    struct Held *next;
    fmi3Status status;
    char *category, *message;
} Held;

/* The values the Python side shares (see flexcosim_window3_attach); all
 * NULL when there is none. Indices of `flags`, `first`, `count` are FMI 3.0
 * value references, of `values` the elements of the FMU's table. */
enum { WIN_ON = 0, WIN_INPUTS_PENDING = 1, WIN_OUTPUTS_VALID = 2 };
enum { FAST_SET = 1, FAST_GET = 2 };
typedef struct {
    double *values;
    const unsigned char *flags;
    int *control;
    const unsigned int *first, *count;
    size_t nvr, nvalues;
    int feedthrough;
    double *start_time; /* where fmi3EnterInitializationMode leaves its startTime for Python */
    void *step;         /* the Python step function (a borrowed PyObject *), or NULL */
    void *refresh;      /* the Python function making the outputs current (borrowed), or NULL */
} Window;

typedef struct {
    fmi3Instance inner;
    Window window;
    fmi3InstanceEnvironment host_env;
    fmi3LogMessageCallback host_log;
    char *instance_name;
    int logging_on;
    fmi3Status worst;   /* the worst status logged during the current call */
    int holding;        /* instantiating: keep messages until the outcome is known */
    Held *held, **held_end;
} Proxy;

static void to_host(Proxy *p, fmi3Status status, fmi3String category, fmi3String message)
{
    if (p->host_log == NULL || (status < fmi3Error && !p->logging_on))
        return;
    if (category == NULL || category[0] == '\0')
        category = status >= fmi3Error ? "logStatusError" : "logAll";
    p->host_log(p->host_env, status, category, message != NULL ? message : "");
}

static void proxy_logger(fmi3InstanceEnvironment env, fmi3Status status, fmi3String category,
                         fmi3String message)
{
    Proxy *p = (Proxy *)env;
    if (p == NULL)
        return;
    if (status > p->worst)
        p->worst = status;
    if (!p->holding) {
        to_host(p, status, category, message);
        return;
    }
    Held *h = calloc(1, sizeof *h);
    if (h == NULL)
        return;
    h->status = status;
    h->category = strdup(category != NULL ? category : "");
    h->message = strdup(message != NULL ? message : "");
    *p->held_end = h;
    p->held_end = &h->next;
}

static void release_held(Proxy *p, int send)
{
    p->holding = 0;
    for (Held *h = p->held, *next; h != NULL; h = next) {
        next = h->next;
        if (send)
            to_host(p, h->status, h->category, h->message);
        free(h->category);
        free(h->message);
        free(h);
    }
    p->held = NULL;
    p->held_end = &p->held;
}

/* Python run by import_slave_module: imports the module named in the
 * resources folder's slavemodule.txt, as pythonfmu3's constructor is about
 * to, and leaves `error` behind ("" when the import worked). */
static const char IMPORT_PY[] =
    "import importlib, os, sys, traceback\n"
    "error = ''\n"
    "try:\n"
    "    with open(os.path.join(location, 'slavemodule.txt')) as f:\n"
    "        module = f.readline().strip()\n"
    "    if location not in sys.path:\n"
    "        sys.path.insert(0, location)\n"
    "    importlib.import_module(module)\n"
    "except BaseException as e:\n"
    "    error = ''.join(traceback.format_exception_only(type(e), e)).strip()\n";

/* pythonfmu3's constructor prints a failed import of the FMU's module and then
 * goes on with a NULL module: the host crashes. So import it here first (the
 * module is then cached for the constructor); 1 if that worked, else 0 with
 * the error in `out`. */
static int import_slave_module(const char *location, char *out, size_t n)
{
    PyRunApi py;
    if (!py_run_api(&py)) {
        snprintf(out, n, "cannot instantiate: libpython lacks the functions to import the FMU's module");
        return 0;
    }
    char folder[PATH_MAX];
    const char *start = location != NULL ? location : "";
    if (strncmp(start, "file://", 7) == 0)
        start += 7;
    snprintf(folder, sizeof folder, "%s", start);
    size_t len = strlen(folder);
    while (len > 1 && folder[len - 1] == '/')
        folder[--len] = '\0';
    const int file_input = 257; /* Py_file_input */
    int ok = 0;
    int gil = py.ensure();
    void *scope = py.new_dict();
    void *where = py.from_string(folder);
    snprintf(out, n, "cannot instantiate: the FMU's Python module could not be imported from %s", folder);
    if (scope != NULL && where != NULL && py.set_item(scope, "location", where) == 0) {
        void *done = py.run(IMPORT_PY, file_input, scope, scope);
        if (done != NULL) {
            py.dec_ref(done);
            void *error = py.get_item(scope, "error");
            const char *e = error != NULL ? py.as_utf8(error) : NULL;
            if (e != NULL && e[0] == '\0')
                ok = 1;
            else if (e != NULL)
                snprintf(out, n, "cannot instantiate: importing the FMU's Python module from %s failed: %s",
                         folder, e);
        }
    }
    py.clear();
    if (where != NULL)
        py.dec_ref(where);
    if (scope != NULL)
        py.dec_ref(scope);
    py.release(gil);
    return ok;
}

/* The instance whose instantiation or reset is in the core on this thread:
 * the one a window attached from Python belongs to. */
static __thread Proxy *calling = NULL;

/* Called by the Python side while this library instantiates or resets its
 * instance; 1 if the window is now shared. The memory is Python's: it is
 * forgotten here before the Python object can go (reset, free). */
EXPORT int flexcosim_window3_attach(double *values, const unsigned char *flags, int *control,
                                    const unsigned int *first, const unsigned int *count, size_t nvr,
                                    size_t nvalues, int feedthrough, double *start_time)
{
    Proxy *p = calling;
    if (p == NULL || values == NULL || flags == NULL || control == NULL || first == NULL || count == NULL
        || start_time == NULL)
        return 0;
    for (size_t i = 0; i < nvr; i++)
        if ((flags[i] & (FAST_SET | FAST_GET)) && (size_t)first[i] + count[i] > nvalues)
            return 0;
    Window w = {values, flags, control, first, count, nvr, nvalues, feedthrough, start_time, NULL, NULL};
    p->window = w;
    return 1;
}

static size_t fast_size(const Window *w, const fmi3ValueReference vr[], size_t nvr, int flag);
static int fast_get(Proxy *p, const fmi3ValueReference vr[], size_t nvr, fmi3Float64 v[], size_t nv);

/* Called by the Python side, after flexcosim_window3_attach, with its step
 * and refresh functions (fmu_python.h). */
FLEXCOSIM_DIRECT_REGISTRATION(flexcosim_window3_direct)

/* A message the Python side logged during a direct doStep. */
EXPORT void flexcosim_window3_log(void *handle, int status, const char *category, const char *message)
{
    proxy_logger(handle, (fmi3Status)status, category, message);
}

/* One of the Python side's direct functions, with (t, h) for `step`; its
 * status, with an error logged during the call making it fmi3Error. */
static fmi3Status call_python(Proxy *p, void *function, const char *name, int timed, double t, double h)
{
    p->worst = fmi3OK;
    long status = py_call_status(function, timed, t, h);
    if (status < fmi3OK || status > fmi3Fatal) {
        status = fmi3Error;
        char text[128];
        snprintf(text, sizeof text, "%s: internal error: the FMU's Python function failed", name);
        to_host(p, fmi3Error, "logStatusError", text);
    }
    return status < fmi3Error && p->worst >= fmi3Error ? fmi3Error : (fmi3Status)status;
}

/* fmi3DoStep through the Python step function. */
static fmi3Status direct_step(Proxy *p, fmi3Float64 t, fmi3Float64 h, fmi3Boolean *event, fmi3Boolean *terminate,
                              fmi3Boolean *early, fmi3Float64 *last)
{
    fmi3Status status = call_python(p, p->window.step, "fmi3DoStep", 1, t, h);
    if (event != NULL)
        *event = fmi3False;
    if (terminate != NULL)
        *terminate = fmi3False;
    if (early != NULL)
        *early = fmi3False;
    if (last != NULL)
        *last = status == fmi3OK ? t + h : t;
    return status;
}

/* An fmi3GetFloat64 of outputs only, while stepping, that the window would
 * serve if they were up to date: 1 when it was served (status in `out`)
 * after the Python side refreshed them, 0 when the core must serve it. */
static int refreshed_get(Proxy *p, const fmi3ValueReference vr[], size_t nvr, fmi3Float64 v[], size_t nv,
                         fmi3Status *out)
{
    Window *w = &p->window;
    if (w->refresh == NULL || !w->control[WIN_ON] || nvr == 0 || fast_size(w, vr, nvr, FAST_GET) != nv)
        return 0;
    fmi3Status status = call_python(p, w->refresh, "fmi3GetFloat64", 0, 0.0, 0.0);
    if (status >= fmi3Error) {
        *out = status; /* what went wrong is logged */
        return 1;
    }
    if (!fast_get(p, vr, nvr, v, nv))
        return 0; /* not numbers, say: Python serves them */
    *out = status;
    return 1;
}

/* The number of values of `vr`, if every one has `flag`; 0 otherwise. */
static size_t fast_size(const Window *w, const fmi3ValueReference vr[], size_t nvr, int flag)
{
    size_t n = 0;
    for (size_t i = 0; i < nvr; i++) {
        if (vr[i] >= w->nvr || !(w->flags[vr[i]] & flag))
            return 0;
        n += w->count[vr[i]];
    }
    return n;
}

static int fast_set(Proxy *p, const fmi3ValueReference vr[], size_t nvr, const fmi3Float64 v[], size_t nv)
{
    Window *w = &p->window;
    if (w->values == NULL || !w->control[WIN_ON] || nvr == 0 || fast_size(w, vr, nvr, FAST_SET) != nv)
        return 0;
    for (size_t j = 0; j < nv; j++)
        if (!isfinite(v[j]))
            return 0; /* Python says why it is rejected */
    for (size_t i = 0, k = 0; i < nvr; k += w->count[vr[i]], i++)
        memcpy(w->values + w->first[vr[i]], v + k, w->count[vr[i]] * sizeof *v);
    w->control[WIN_INPUTS_PENDING] = 1;
    if (w->feedthrough)
        w->control[WIN_OUTPUTS_VALID] = 0;
    return 1;
}

static int fast_get(Proxy *p, const fmi3ValueReference vr[], size_t nvr, fmi3Float64 v[], size_t nv)
{
    Window *w = &p->window;
    if (w->values == NULL || !w->control[WIN_ON] || !w->control[WIN_OUTPUTS_VALID] || nvr == 0
        || fast_size(w, vr, nvr, FAST_GET) != nv)
        return 0;
    for (size_t i = 0, k = 0; i < nvr; k += w->count[vr[i]], i++)
        memcpy(v + k, w->values + w->first[vr[i]], w->count[vr[i]] * sizeof *v);
    return 1;
}

EXPORT const char *fmi3GetVersion(void) { return fmi3Version; }

EXPORT fmi3Instance fmi3InstantiateCoSimulation(
    fmi3String instanceName, fmi3String instantiationToken, fmi3String resourcePath, fmi3Boolean visible,
    fmi3Boolean loggingOn, fmi3Boolean eventModeUsed, fmi3Boolean earlyReturnAllowed,
    const fmi3ValueReference requiredIntermediateVariables[], size_t nRequiredIntermediateVariables,
    fmi3InstanceEnvironment instanceEnvironment, fmi3LogMessageCallback logMessage,
    fmi3IntermediateUpdateCallback intermediateUpdate)
{
    (void)intermediateUpdate; /* the FMU provides no intermediate update */
    Proxy *p = calloc(1, sizeof *p);
    if (p == NULL)
        return NULL;
    p->host_env = instanceEnvironment;
    p->host_log = logMessage;
    p->logging_on = loggingOn;
    p->held_end = &p->held;
    p->instance_name = strdup(instanceName != NULL ? instanceName : "");
    if (p->instance_name == NULL) {
        free(p);
        return NULL;
    }
    if (!acquire_core()) {
        to_host(p, fmi3Error, "logStatusError", core_error);
        free(p->instance_name);
        free(p);
        return NULL;
    }
    char why[2 * PATH_MAX + 1024];
    if (!import_slave_module(resourcePath, why, sizeof why)) {
        /* a module the FMU's code imports is missing: say which, where, and what to do */
        if (!explain_failed_instantiation(resourcePath, why, sizeof why))
            import_slave_module(resourcePath, why, sizeof why);
        to_host(p, fmi3Error, "logStatusError", why);
        free(p->instance_name);
        free(p);
        release_core();
        return NULL;
    }
    p->holding = 1;
    /* logging stays on inside, so that error messages always reach us */
    Proxy *outer = calling;
    calling = p;
    p->inner = core.instantiateCoSimulation(instanceName, instantiationToken, resourcePath, visible, fmi3True,
                                            eventModeUsed, earlyReturnAllowed, requiredIntermediateVariables,
                                            nRequiredIntermediateVariables, p, proxy_logger, NULL);
    calling = outer;
    if (p->inner == NULL) {
        /* pythonfmu3 reports a missing module as a traceback in an fmi3Fatal
         * message; say instead what is missing where and what to do */
        int explained = explain_failed_instantiation(resourcePath, why, sizeof why);
        release_held(p, !explained);
        if (explained)
            to_host(p, fmi3Error, "logStatusError", why);
        free(p->instance_name);
        free(p);
        release_core();
        return NULL;
    }
    release_held(p, 1);
    return p;
}

EXPORT fmi3Instance fmi3InstantiateModelExchange(fmi3String instanceName, fmi3String instantiationToken,
                                                 fmi3String resourcePath, fmi3Boolean visible,
                                                 fmi3Boolean loggingOn, fmi3InstanceEnvironment instanceEnvironment,
                                                 fmi3LogMessageCallback logMessage)
{
    (void)instantiationToken, (void)resourcePath, (void)visible, (void)loggingOn;
    if (logMessage != NULL)
        logMessage(instanceEnvironment, fmi3Error, "logStatusError",
                   "this FMU supports Co-Simulation only (use fmi3InstantiateCoSimulation)");
    (void)instanceName;
    return NULL;
}

EXPORT fmi3Instance fmi3InstantiateScheduledExecution(
    fmi3String instanceName, fmi3String instantiationToken, fmi3String resourcePath, fmi3Boolean visible,
    fmi3Boolean loggingOn, fmi3InstanceEnvironment instanceEnvironment, fmi3LogMessageCallback logMessage,
    fmi3ClockUpdateCallback clockUpdate, fmi3LockPreemptionCallback lockPreemption,
    fmi3UnlockPreemptionCallback unlockPreemption)
{
    (void)instanceName, (void)instantiationToken, (void)resourcePath, (void)visible, (void)loggingOn;
    (void)clockUpdate, (void)lockPreemption, (void)unlockPreemption;
    if (logMessage != NULL)
        logMessage(instanceEnvironment, fmi3Error, "logStatusError",
                   "this FMU supports Co-Simulation only (use fmi3InstantiateCoSimulation)");
    return NULL;
}

EXPORT void fmi3FreeInstance(fmi3Instance instance)
{
    Proxy *p = (Proxy *)instance;
    if (p == NULL || core.freeInstance == NULL)
        return;
    /* at exit, after the host's Python was finalised, the core would call
     * into a dead interpreter; the process is ending, so leave it be */
    memset(&p->window, 0, sizeof p->window); /* its memory goes with the Python object */
    if (!process_exiting || python_alive())
        core.freeInstance(p->inner);
    free(p->instance_name);
    free(p);
    release_core();
}

EXPORT fmi3Status fmi3SetDebugLogging(fmi3Instance instance, fmi3Boolean loggingOn, size_t nCategories,
                                      const fmi3String categories[])
{
    (void)nCategories, (void)categories;
    Proxy *p = (Proxy *)instance;
    if (p == NULL)
        return fmi3Error;
    p->logging_on = loggingOn;
    return fmi3OK;
}

/* Forward a call whose first argument is the instance; an error logged
 * during it makes it fail with fmi3Error. */
#define FORWARD(field, args)                                                                    \
    Proxy *p = (Proxy *)instance;                                                               \
    if (p == NULL)                                                                              \
        return fmi3Error;                                                                       \
    if (core.field == NULL) {                                                                   \
        to_host(p, fmi3Error, "logStatusError", "this FMU's binary does not provide " #field);   \
        return fmi3Error;                                                                       \
    }                                                                                           \
    p->worst = fmi3OK;                                                                          \
    fmi3Status status = core.field args;                                                        \
    return status < fmi3Error && p->worst >= fmi3Error ? fmi3Error : status;

/* FORWARD, with the status stored in `result` instead of returned. */
#define FORWARD_INTO(result, field, args)                                                       \
    Proxy *p = (Proxy *)instance;                                                               \
    if (p == NULL || core.field == NULL) {                                                      \
        result = fmi3Error;                                                                     \
    } else {                                                                                    \
        p->worst = fmi3OK;                                                                      \
        fmi3Status status = core.field args;                                                    \
        result = status < fmi3Error && p->worst >= fmi3Error ? fmi3Error : status;              \
    }

EXPORT fmi3Status fmi3EnterInitializationMode(fmi3Instance instance, fmi3Boolean toleranceDefined, fmi3Float64 tolerance, fmi3Float64 startTime, fmi3Boolean stopTimeDefined, fmi3Float64 stopTime)
{
    /* pythonfmu3 passes no start time to Python: the window carries it */
    if (instance != NULL && ((Proxy *)instance)->window.start_time != NULL)
        *((Proxy *)instance)->window.start_time = startTime;
    FORWARD(enterInitializationMode, (p->inner, toleranceDefined, tolerance, startTime, stopTimeDefined, stopTime))
}

EXPORT fmi3Status fmi3ExitInitializationMode(fmi3Instance instance)
{
    FORWARD(exitInitializationMode, (p->inner))
}

EXPORT fmi3Status fmi3EnterEventMode(fmi3Instance instance)
{
    FORWARD(enterEventMode, (p->inner))
}

EXPORT fmi3Status fmi3Terminate(fmi3Instance instance)
{
    FORWARD(terminate, (p->inner))
}

EXPORT fmi3Status fmi3Reset(fmi3Instance instance)
{
    /* pythonfmu3 makes a new Python object, which attaches a window of its own */
    Proxy *q = (Proxy *)instance;
    if (q != NULL)
        memset(&q->window, 0, sizeof q->window);
    Proxy *outer = calling;
    calling = q;
    fmi3Status result;
    {
        FORWARD_INTO(result, reset, (p->inner))
    }
    calling = outer;
    return result;
}

EXPORT fmi3Status fmi3GetFloat32(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences, fmi3Float32 values[], size_t nValues)
{
    FORWARD(getFloat32, (p->inner, valueReferences, nValueReferences, values, nValues))
}

EXPORT fmi3Status fmi3GetFloat64(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences, fmi3Float64 values[], size_t nValues)
{
    if (instance != NULL && fast_get((Proxy *)instance, valueReferences, nValueReferences, values, nValues))
        return fmi3OK;
    fmi3Status refreshed;
    if (instance != NULL && refreshed_get((Proxy *)instance, valueReferences, nValueReferences, values, nValues,
                                          &refreshed))
        return refreshed;
    FORWARD(getFloat64, (p->inner, valueReferences, nValueReferences, values, nValues))
}

EXPORT fmi3Status fmi3GetInt8(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences, fmi3Int8 values[], size_t nValues)
{
    FORWARD(getInt8, (p->inner, valueReferences, nValueReferences, values, nValues))
}

EXPORT fmi3Status fmi3GetUInt8(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences, fmi3UInt8 values[], size_t nValues)
{
    FORWARD(getUInt8, (p->inner, valueReferences, nValueReferences, values, nValues))
}

EXPORT fmi3Status fmi3GetInt16(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences, fmi3Int16 values[], size_t nValues)
{
    FORWARD(getInt16, (p->inner, valueReferences, nValueReferences, values, nValues))
}

EXPORT fmi3Status fmi3GetUInt16(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences, fmi3UInt16 values[], size_t nValues)
{
    FORWARD(getUInt16, (p->inner, valueReferences, nValueReferences, values, nValues))
}

EXPORT fmi3Status fmi3GetInt32(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences, fmi3Int32 values[], size_t nValues)
{
    FORWARD(getInt32, (p->inner, valueReferences, nValueReferences, values, nValues))
}

EXPORT fmi3Status fmi3GetUInt32(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences, fmi3UInt32 values[], size_t nValues)
{
    FORWARD(getUInt32, (p->inner, valueReferences, nValueReferences, values, nValues))
}

EXPORT fmi3Status fmi3GetInt64(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences, fmi3Int64 values[], size_t nValues)
{
    FORWARD(getInt64, (p->inner, valueReferences, nValueReferences, values, nValues))
}

EXPORT fmi3Status fmi3GetUInt64(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences, fmi3UInt64 values[], size_t nValues)
{
    FORWARD(getUInt64, (p->inner, valueReferences, nValueReferences, values, nValues))
}

EXPORT fmi3Status fmi3GetBoolean(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences, fmi3Boolean values[], size_t nValues)
{
    FORWARD(getBoolean, (p->inner, valueReferences, nValueReferences, values, nValues))
}

EXPORT fmi3Status fmi3GetString(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences, fmi3String values[], size_t nValues)
{
    FORWARD(getString, (p->inner, valueReferences, nValueReferences, values, nValues))
}

EXPORT fmi3Status fmi3GetBinary(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences, size_t valueSizes[], fmi3Binary values[], size_t nValues)
{
    FORWARD(getBinary, (p->inner, valueReferences, nValueReferences, valueSizes, values, nValues))
}

EXPORT fmi3Status fmi3GetClock(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences, fmi3Clock values[])
{
    FORWARD(getClock, (p->inner, valueReferences, nValueReferences, values))
}

EXPORT fmi3Status fmi3SetFloat32(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences, const fmi3Float32 values[], size_t nValues)
{
    FORWARD(setFloat32, (p->inner, valueReferences, nValueReferences, values, nValues))
}

EXPORT fmi3Status fmi3SetFloat64(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences, const fmi3Float64 values[], size_t nValues)
{
    if (instance != NULL && fast_set((Proxy *)instance, valueReferences, nValueReferences, values, nValues))
        return fmi3OK;
    FORWARD(setFloat64, (p->inner, valueReferences, nValueReferences, values, nValues))
}

EXPORT fmi3Status fmi3SetInt8(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences, const fmi3Int8 values[], size_t nValues)
{
    FORWARD(setInt8, (p->inner, valueReferences, nValueReferences, values, nValues))
}

EXPORT fmi3Status fmi3SetUInt8(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences, const fmi3UInt8 values[], size_t nValues)
{
    FORWARD(setUInt8, (p->inner, valueReferences, nValueReferences, values, nValues))
}

EXPORT fmi3Status fmi3SetInt16(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences, const fmi3Int16 values[], size_t nValues)
{
    FORWARD(setInt16, (p->inner, valueReferences, nValueReferences, values, nValues))
}

EXPORT fmi3Status fmi3SetUInt16(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences, const fmi3UInt16 values[], size_t nValues)
{
    FORWARD(setUInt16, (p->inner, valueReferences, nValueReferences, values, nValues))
}

EXPORT fmi3Status fmi3SetInt32(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences, const fmi3Int32 values[], size_t nValues)
{
    FORWARD(setInt32, (p->inner, valueReferences, nValueReferences, values, nValues))
}

EXPORT fmi3Status fmi3SetUInt32(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences, const fmi3UInt32 values[], size_t nValues)
{
    FORWARD(setUInt32, (p->inner, valueReferences, nValueReferences, values, nValues))
}

EXPORT fmi3Status fmi3SetInt64(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences, const fmi3Int64 values[], size_t nValues)
{
    FORWARD(setInt64, (p->inner, valueReferences, nValueReferences, values, nValues))
}

EXPORT fmi3Status fmi3SetUInt64(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences, const fmi3UInt64 values[], size_t nValues)
{
    FORWARD(setUInt64, (p->inner, valueReferences, nValueReferences, values, nValues))
}

EXPORT fmi3Status fmi3SetBoolean(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences, const fmi3Boolean values[], size_t nValues)
{
    FORWARD(setBoolean, (p->inner, valueReferences, nValueReferences, values, nValues))
}

EXPORT fmi3Status fmi3SetString(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences, const fmi3String values[], size_t nValues)
{
    FORWARD(setString, (p->inner, valueReferences, nValueReferences, values, nValues))
}

EXPORT fmi3Status fmi3SetBinary(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences, const size_t valueSizes[], const fmi3Binary values[], size_t nValues)
{
    FORWARD(setBinary, (p->inner, valueReferences, nValueReferences, valueSizes, values, nValues))
}

EXPORT fmi3Status fmi3SetClock(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences, const fmi3Clock values[])
{
    FORWARD(setClock, (p->inner, valueReferences, nValueReferences, values))
}

EXPORT fmi3Status fmi3GetNumberOfVariableDependencies(fmi3Instance instance, fmi3ValueReference valueReference, size_t* nDependencies)
{
    FORWARD(getNumberOfVariableDependencies, (p->inner, valueReference, nDependencies))
}

EXPORT fmi3Status fmi3GetVariableDependencies(fmi3Instance instance, fmi3ValueReference dependent, size_t elementIndicesOfDependent[], fmi3ValueReference independents[], size_t elementIndicesOfIndependents[], fmi3DependencyKind dependencyKinds[], size_t nDependencies)
{
    FORWARD(getVariableDependencies, (p->inner, dependent, elementIndicesOfDependent, independents, elementIndicesOfIndependents, dependencyKinds, nDependencies))
}

EXPORT fmi3Status fmi3GetFMUState(fmi3Instance instance, fmi3FMUState* FMUState)
{
    FORWARD(getFMUState, (p->inner, FMUState))
}

EXPORT fmi3Status fmi3SetFMUState(fmi3Instance instance, fmi3FMUState FMUState)
{
    FORWARD(setFMUState, (p->inner, FMUState))
}

EXPORT fmi3Status fmi3FreeFMUState(fmi3Instance instance, fmi3FMUState* FMUState)
{
    FORWARD(freeFMUState, (p->inner, FMUState))
}

EXPORT fmi3Status fmi3SerializedFMUStateSize(fmi3Instance instance, fmi3FMUState FMUState, size_t* size)
{
    FORWARD(serializedFMUStateSize, (p->inner, FMUState, size))
}

EXPORT fmi3Status fmi3SerializeFMUState(fmi3Instance instance, fmi3FMUState FMUState, fmi3Byte serializedState[], size_t size)
{
    FORWARD(serializeFMUState, (p->inner, FMUState, serializedState, size))
}

EXPORT fmi3Status fmi3DeserializeFMUState(fmi3Instance instance, const fmi3Byte serializedState[], size_t size, fmi3FMUState* FMUState)
{
    FORWARD(deserializeFMUState, (p->inner, serializedState, size, FMUState))
}

EXPORT fmi3Status fmi3GetDirectionalDerivative(fmi3Instance instance, const fmi3ValueReference unknowns[], size_t nUnknowns, const fmi3ValueReference knowns[], size_t nKnowns, const fmi3Float64 seed[], size_t nSeed, fmi3Float64 sensitivity[], size_t nSensitivity)
{
    FORWARD(getDirectionalDerivative, (p->inner, unknowns, nUnknowns, knowns, nKnowns, seed, nSeed, sensitivity, nSensitivity))
}

EXPORT fmi3Status fmi3GetAdjointDerivative(fmi3Instance instance, const fmi3ValueReference unknowns[], size_t nUnknowns, const fmi3ValueReference knowns[], size_t nKnowns, const fmi3Float64 seed[], size_t nSeed, fmi3Float64 sensitivity[], size_t nSensitivity)
{
    FORWARD(getAdjointDerivative, (p->inner, unknowns, nUnknowns, knowns, nKnowns, seed, nSeed, sensitivity, nSensitivity))
}

EXPORT fmi3Status fmi3EnterConfigurationMode(fmi3Instance instance)
{
    FORWARD(enterConfigurationMode, (p->inner))
}

EXPORT fmi3Status fmi3ExitConfigurationMode(fmi3Instance instance)
{
    FORWARD(exitConfigurationMode, (p->inner))
}

EXPORT fmi3Status fmi3GetIntervalDecimal(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences, fmi3Float64 intervals[], fmi3IntervalQualifier qualifiers[])
{
    FORWARD(getIntervalDecimal, (p->inner, valueReferences, nValueReferences, intervals, qualifiers))
}

EXPORT fmi3Status fmi3GetIntervalFraction(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences, fmi3UInt64 counters[], fmi3UInt64 resolutions[], fmi3IntervalQualifier qualifiers[])
{
    FORWARD(getIntervalFraction, (p->inner, valueReferences, nValueReferences, counters, resolutions, qualifiers))
}

EXPORT fmi3Status fmi3GetShiftDecimal(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences, fmi3Float64 shifts[])
{
    FORWARD(getShiftDecimal, (p->inner, valueReferences, nValueReferences, shifts))
}

EXPORT fmi3Status fmi3GetShiftFraction(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences, fmi3UInt64 counters[], fmi3UInt64 resolutions[])
{
    FORWARD(getShiftFraction, (p->inner, valueReferences, nValueReferences, counters, resolutions))
}

EXPORT fmi3Status fmi3SetIntervalDecimal(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences, const fmi3Float64 intervals[])
{
    FORWARD(setIntervalDecimal, (p->inner, valueReferences, nValueReferences, intervals))
}

EXPORT fmi3Status fmi3SetIntervalFraction(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences, const fmi3UInt64 counters[], const fmi3UInt64 resolutions[])
{
    FORWARD(setIntervalFraction, (p->inner, valueReferences, nValueReferences, counters, resolutions))
}

EXPORT fmi3Status fmi3SetShiftDecimal(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences, const fmi3Float64 shifts[])
{
    FORWARD(setShiftDecimal, (p->inner, valueReferences, nValueReferences, shifts))
}

EXPORT fmi3Status fmi3SetShiftFraction(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences, const fmi3UInt64 counters[], const fmi3UInt64 resolutions[])
{
    FORWARD(setShiftFraction, (p->inner, valueReferences, nValueReferences, counters, resolutions))
}

EXPORT fmi3Status fmi3EvaluateDiscreteStates(fmi3Instance instance)
{
    FORWARD(evaluateDiscreteStates, (p->inner))
}

EXPORT fmi3Status fmi3UpdateDiscreteStates(fmi3Instance instance, fmi3Boolean* discreteStatesNeedUpdate, fmi3Boolean* terminateSimulation, fmi3Boolean* nominalsOfContinuousStatesChanged, fmi3Boolean* valuesOfContinuousStatesChanged, fmi3Boolean* nextEventTimeDefined, fmi3Float64* nextEventTime)
{
    FORWARD(updateDiscreteStates, (p->inner, discreteStatesNeedUpdate, terminateSimulation, nominalsOfContinuousStatesChanged, valuesOfContinuousStatesChanged, nextEventTimeDefined, nextEventTime))
}

EXPORT fmi3Status fmi3EnterContinuousTimeMode(fmi3Instance instance)
{
    FORWARD(enterContinuousTimeMode, (p->inner))
}

EXPORT fmi3Status fmi3CompletedIntegratorStep(fmi3Instance instance, fmi3Boolean noSetFMUStatePriorToCurrentPoint, fmi3Boolean* enterEventMode, fmi3Boolean* terminateSimulation)
{
    FORWARD(completedIntegratorStep, (p->inner, noSetFMUStatePriorToCurrentPoint, enterEventMode, terminateSimulation))
}

EXPORT fmi3Status fmi3SetTime(fmi3Instance instance, fmi3Float64 time)
{
    FORWARD(setTime, (p->inner, time))
}

EXPORT fmi3Status fmi3SetContinuousStates(fmi3Instance instance, const fmi3Float64 continuousStates[], size_t nContinuousStates)
{
    FORWARD(setContinuousStates, (p->inner, continuousStates, nContinuousStates))
}

EXPORT fmi3Status fmi3GetContinuousStateDerivatives(fmi3Instance instance, fmi3Float64 derivatives[], size_t nContinuousStates)
{
    FORWARD(getContinuousStateDerivatives, (p->inner, derivatives, nContinuousStates))
}

EXPORT fmi3Status fmi3GetEventIndicators(fmi3Instance instance, fmi3Float64 eventIndicators[], size_t nEventIndicators)
{
    FORWARD(getEventIndicators, (p->inner, eventIndicators, nEventIndicators))
}

EXPORT fmi3Status fmi3GetContinuousStates(fmi3Instance instance, fmi3Float64 continuousStates[], size_t nContinuousStates)
{
    FORWARD(getContinuousStates, (p->inner, continuousStates, nContinuousStates))
}

EXPORT fmi3Status fmi3GetNominalsOfContinuousStates(fmi3Instance instance, fmi3Float64 nominals[], size_t nContinuousStates)
{
    FORWARD(getNominalsOfContinuousStates, (p->inner, nominals, nContinuousStates))
}

EXPORT fmi3Status fmi3GetNumberOfEventIndicators(fmi3Instance instance, size_t* nEventIndicators)
{
    FORWARD(getNumberOfEventIndicators, (p->inner, nEventIndicators))
}

EXPORT fmi3Status fmi3GetNumberOfContinuousStates(fmi3Instance instance, size_t* nContinuousStates)
{
    FORWARD(getNumberOfContinuousStates, (p->inner, nContinuousStates))
}

EXPORT fmi3Status fmi3EnterStepMode(fmi3Instance instance)
{
    FORWARD(enterStepMode, (p->inner))
}

EXPORT fmi3Status fmi3GetOutputDerivatives(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences, const fmi3Int32 orders[], fmi3Float64 values[], size_t nValues)
{
    FORWARD(getOutputDerivatives, (p->inner, valueReferences, nValueReferences, orders, values, nValues))
}

EXPORT fmi3Status fmi3DoStep(fmi3Instance instance, fmi3Float64 currentCommunicationPoint, fmi3Float64 communicationStepSize, fmi3Boolean noSetFMUStatePriorToCurrentPoint, fmi3Boolean* eventHandlingNeeded, fmi3Boolean* terminateSimulation, fmi3Boolean* earlyReturn, fmi3Float64* lastSuccessfulTime)
{
    if (instance != NULL && ((Proxy *)instance)->window.step != NULL)
        return direct_step((Proxy *)instance, currentCommunicationPoint, communicationStepSize, eventHandlingNeeded,
                           terminateSimulation, earlyReturn, lastSuccessfulTime);
    FORWARD(doStep, (p->inner, currentCommunicationPoint, communicationStepSize, noSetFMUStatePriorToCurrentPoint, eventHandlingNeeded, terminateSimulation, earlyReturn, lastSuccessfulTime))
}

EXPORT fmi3Status fmi3ActivateModelPartition(fmi3Instance instance, fmi3ValueReference clockReference, fmi3Float64 activationTime)
{
    FORWARD(activateModelPartition, (p->inner, clockReference, activationTime))
}
