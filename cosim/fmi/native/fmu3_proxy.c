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
 * symbols global and starts the interpreter where none runs (fmu_python.h),
 * loads pythonfmu3's binary privately while instances exist, and forwards
 * every FMI 3.0 call (fmu_front.h; both headers are shared with fmu_proxy.c,
 * this file holds what is FMI 3.0's own). The Python side of our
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
 * pythonfmu3's binary does not pass on to Python, and the number of values
 * of every value reference, by which a get or set whose nValues is not its
 * references' is refused here (counts_agree): pythonfmu3's binary takes
 * nValues on trust. FMU-state calls given a NULL state fail here too.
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
#include "fmu_system.h"

#include "fmi3Functions.h"

#include "fmu_python.h"

#define EXPORT __attribute__((visibility("default")))

typedef fmi3Status Status;
#define STATUS_OK fmi3OK
#define STATUS_ERROR fmi3Error
#define STATUS_LAST fmi3Fatal
#define FMI_PREFIX "fmi3"
#define CORE_SUFFIX "_pythonfmu3.so"

/* The types of values an FMI 3.0 call gets or sets in arrays of their own
 * (fmi3Get<Type>, fmi3Set<Type>) and that go to the core as they are;
 * Float64 goes through the window first. */
#define PLAIN_TYPES(X) X(Float32) X(Int8) X(UInt8) X(Int16) X(UInt16) X(Int32) X(UInt32) X(Int64) X(UInt64) \
    X(Boolean) X(String)
/* The calls with the instance as their only argument that go to the core as they are. */
#define INSTANCE_CALLS(X) X(ExitInitializationMode) X(EnterEventMode) X(Terminate) X(EnterConfigurationMode) \
    X(ExitConfigurationMode) X(EvaluateDiscreteStates) X(EnterContinuousTimeMode) X(EnterStepMode)

/* The core's other functions, after "fmi3". It must have the first two; any
 * other it lacks stays NULL, and the call then returns fmi3Error. */
#define CORE_FUNCTIONS(X)                                                                       \
    X(InstantiateCoSimulation) X(FreeInstance) X(SetDebugLogging) X(EnterInitializationMode)     \
    X(Reset) X(GetFloat64) X(SetFloat64) X(GetBinary) X(SetBinary) X(GetClock) X(SetClock)       \
    X(GetNumberOfVariableDependencies) X(GetVariableDependencies)                               \
    X(GetFMUState) X(SetFMUState) X(FreeFMUState) X(SerializedFMUStateSize) X(SerializeFMUState) \
    X(DeserializeFMUState) X(GetDirectionalDerivative) X(GetAdjointDerivative)                  \
    X(GetIntervalDecimal) X(GetIntervalFraction) X(GetShiftDecimal) X(GetShiftFraction)         \
    X(SetIntervalDecimal) X(SetIntervalFraction) X(SetShiftDecimal) X(SetShiftFraction)         \
    X(UpdateDiscreteStates) X(CompletedIntegratorStep) X(SetTime) X(SetContinuousStates)        \
    X(GetContinuousStateDerivatives) X(GetEventIndicators) X(GetContinuousStates)               \
    X(GetNominalsOfContinuousStates) X(GetNumberOfEventIndicators)                              \
    X(GetNumberOfContinuousStates) X(GetOutputDerivatives) X(DoStep) X(ActivateModelPartition)

typedef struct {
#define FIELD(Name) fmi3##Name##TYPE *Name;
#define FIELDS_OF(Type) FIELD(Get##Type) FIELD(Set##Type)
    CORE_FUNCTIONS(FIELD)
    INSTANCE_CALLS(FIELD)
    PLAIN_TYPES(FIELDS_OF)
#undef FIELDS_OF
#undef FIELD
    void (*finalize)(void);
} Core;

/* The values the Python side shares (see flexcosim_window3_attach); all
 * NULL when there is none. Indices of `flags`, `first`, `count` are FMI 3.0
 * value references, of `values` the elements of the FMU's table. */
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
    fmi3InstanceEnvironment env;
    fmi3LogMessageCallback log;
} Host;

#include "fmu_front.h"

static int resolve_core(void *h, const char *path)
{
#define RESOLVE(Name) core.Name = (void *)dlsym(h, FMI_PREFIX #Name);
#define RESOLVE_BOTH(Type) RESOLVE(Get##Type) RESOLVE(Set##Type)
    CORE_FUNCTIONS(RESOLVE)
    INSTANCE_CALLS(RESOLVE)
    PLAIN_TYPES(RESOLVE_BOTH)
#undef RESOLVE_BOTH
#undef RESOLVE
    if (core.InstantiateCoSimulation == NULL || core.FreeInstance == NULL) {
        snprintf(core_error, sizeof core_error, "'%s' is not an FMI 3.0 Co-Simulation binary", path);
        return 0;
    }
    return 1;
}

/* ------------------------------------------------------------- instances */

/* FMI 3.0's logger takes no instance name: the host knows its instance by
 * its environment. */
static void to_host(Proxy *p, const char *instance, Status status, const char *category, const char *message)
{
    (void)instance;
    if (p->host.log == NULL)
        return;
    if (category == NULL || category[0] == '\0')
        category = status >= fmi3Error ? "logStatusError" : "logAll";
    p->host.log(p->host.env, status, category, message != NULL ? message : "");
}

static void proxy_logger(fmi3InstanceEnvironment env, fmi3Status status, fmi3String category,
                         fmi3String message)
{
    note_message((Proxy *)env, NULL, status, category, message);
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

typedef struct {
    Text text;
    const char *folder;
} ImportReport;

/* 1 if IMPORT_PY's import worked, else 0 with its error in the report. */
static int import_worked(const PyRunApi *py, void *scope, void *context)
{
    ImportReport *report = context;
    void *error = py->get_item(scope, "error");
    const char *e = error != NULL ? py->as_utf8(error) : NULL;
    if (e != NULL && e[0] != '\0')
        snprintf(report->text.out, report->text.n,
                 "cannot instantiate: importing the FMU's Python module from %s failed: %s", report->folder, e);
    return e != NULL && e[0] == '\0';
}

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
    snprintf(out, n, "cannot instantiate: the FMU's Python module could not be imported from %s", folder);
    ImportReport report = {{out, n}, folder};
    return run_in_scope(&py, IMPORT_PY, folder, import_worked, &report);
}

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

/* Called by the Python side, after flexcosim_window3_attach, with its step
 * and refresh functions (fmu_front.h). */
FLEXCOSIM_DIRECT_CALLS(flexcosim_window3_direct, flexcosim_window3_log)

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

/* The number of values of `vr`, if every one has `flag`; 0 otherwise (the
 * window serves no call of no values: one naming a variable that has values
 * must fail). */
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
    if (w->values == NULL || !w->control[WINDOW_ON] || nvr == 0 || nv == 0
        || fast_size(w, vr, nvr, FAST_SET) != nv)
        return 0;
    for (size_t j = 0; j < nv; j++)
        if (!isfinite(v[j]))
            return 0; /* Python says why it is rejected */
    for (size_t i = 0, k = 0; i < nvr; k += w->count[vr[i]], i++)
        memcpy(w->values + w->first[vr[i]], v + k, w->count[vr[i]] * sizeof *v);
    w->control[WINDOW_INPUTS_PENDING] = 1;
    if (w->feedthrough)
        w->control[WINDOW_OUTPUTS_VALID] = 0;
    return 1;
}

static int fast_get(Proxy *p, const fmi3ValueReference vr[], size_t nvr, fmi3Float64 v[], size_t nv)
{
    Window *w = &p->window;
    if (w->values == NULL || !w->control[WINDOW_ON] || !w->control[WINDOW_OUTPUTS_VALID] || nvr == 0 || nv == 0
        || fast_size(w, vr, nvr, FAST_GET) != nv)
        return 0;
    for (size_t i = 0, k = 0; i < nvr; k += w->count[vr[i]], i++)
        memcpy(v + k, w->values + w->first[vr[i]], w->count[vr[i]] * sizeof *v);
    return 1;
}

/* An fmi3GetFloat64 of outputs only, while stepping, that the window would
 * serve if they were up to date: 1 when it was served (status in `out`)
 * after the Python side refreshed them, 0 when the core must serve it. */
static int refreshed_get(Proxy *p, const fmi3ValueReference vr[], size_t nvr, fmi3Float64 v[], size_t nv,
                         fmi3Status *out)
{
    Window *w = &p->window;
    if (w->refresh == NULL || !w->control[WINDOW_ON] || nvr == 0 || nv == 0
        || fast_size(w, vr, nvr, FAST_GET) != nv)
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

/* The number of values the `nvr` value references `vr` stand for, counted as
 * the Python side counts them: an array its elements; the independent
 * variable (time, listed in the window without elements) and a reference the
 * FMU does not have one each (a call naming such a reference fails in
 * Python, with a message naming it). */
static size_t values_of(const Window *w, const fmi3ValueReference vr[], size_t nvr)
{
    size_t n = 0;
    for (size_t i = 0; i < nvr; i++)
        n += vr[i] != 0 && vr[i] < w->nvr ? w->count[vr[i]] : 1;
    return n;
}

/* Whether fmi3Get<Type> or fmi3Set<Type> (`function`) of `nValues` values
 * for the `nvr` value references `vr` may go to the core; if not, the reason
 * is logged. pythonfmu3's binary takes nValues on trust: a get copies
 * nValues values out of the list Python returns, which is as long as the
 * variables are (too many: a Python exception left set in the host, or a
 * crash; too few: fmi3OK with values missing), and a set hands Python
 * nValues values. So a count that is not the variables' never reaches it.
 * Without a window (no sizes known) the call goes on as it is. */
static int counts_agree(Proxy *p, const char *function, const fmi3ValueReference vr[], size_t nvr,
                        const void *values, size_t nValues)
{
    char text[320];
    if ((vr == NULL && nvr > 0) || (values == NULL && nValues > 0)) {
        snprintf(text, sizeof text, "%s: %s is NULL", function,
                 vr == NULL && nvr > 0 ? "valueReferences" : "values");
        log_error(p, text);
        return 0;
    }
    const Window *w = &p->window;
    if (w->count == NULL)
        return 1;
    size_t want = values_of(w, vr, nvr);
    if (want == nValues)
        return 1;
    int k = snprintf(text, sizeof text, "%s: nValues = %zu, but the valueReferences [", function, nValues);
    size_t i = 0;
    for (; i < nvr && k < (int)sizeof text - 96; i++)
        k += snprintf(text + k, sizeof text - k, i > 0 ? ", %u" : "%u", (unsigned)vr[i]);
    snprintf(text + k, sizeof text - k, "%s] have %zu value%s (an array counts its elements)",
             i < nvr ? ", ..." : "", want, want == 1 ? "" : "s");
    log_error(p, text);
    return 0;
}

/* Return fmi3Error from the calling get or set of `Type` unless its counts agree. */
#define COUNTS_AGREE(Type)                                                                             \
    if (instance != NULL && !counts_agree((Proxy *)instance, "fmi3" #Type, valueReferences, nValueReferences, \
                                          values, nValues))                                          \
        return fmi3Error;

/* 1, with an error logged, when the argument `what` of `function`, which it
 * needs, is NULL (pythonfmu3's binary would pass it to Python, which makes
 * that fmi3Fatal, or write through it). */
static int missing(fmi3Instance instance, const char *function, const char *what, const void *pointer)
{
    if (instance == NULL || pointer != NULL)
        return 0;
    char text[160];
    snprintf(text, sizeof text, "%s: %s is NULL", function, what);
    log_error((Proxy *)instance, text);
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
    Proxy *p = new_proxy(instanceName, loggingOn);
    if (p == NULL)
        return NULL;
    p->host.env = instanceEnvironment;
    p->host.log = logMessage;
    if (!acquire_core()) {
        log_error(p, core_error);
        drop_proxy(p);
        return NULL;
    }
    char why[2 * PATH_MAX + 1024];
    long path_before = path_length(); /* the import below may add the folder too */
    if (!import_slave_module(resourcePath, why, sizeof why)) {
        /* a module the FMU's code imports is missing: say which, where, and what to do */
        if (!explain_failed_instantiation(resourcePath, why, sizeof why))
            import_slave_module(resourcePath, why, sizeof why);
        log_error(p, why);
        drop_proxy(p);
        release_core();
        return NULL;
    }
    p->holding = 1;
    /* logging stays on inside, so that error messages always reach us */
    Proxy *outer = calling;
    calling = p;
    p->inner = core.InstantiateCoSimulation(instanceName, instantiationToken, resourcePath, visible, fmi3True,
                                            eventModeUsed, earlyReturnAllowed, requiredIntermediateVariables,
                                            nRequiredIntermediateVariables, p, proxy_logger, NULL);
    calling = outer;
    return instantiated(p, resourcePath, path_before);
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

EXPORT void fmi3FreeInstance(fmi3Instance instance) { free_instance((Proxy *)instance); }

EXPORT fmi3Status fmi3SetDebugLogging(fmi3Instance instance, fmi3Boolean loggingOn, size_t nCategories,
                                      const fmi3String categories[])
{
    (void)nCategories, (void)categories;
    return set_debug_logging((Proxy *)instance, loggingOn);
}

EXPORT fmi3Status fmi3EnterInitializationMode(fmi3Instance instance, fmi3Boolean toleranceDefined,
                                              fmi3Float64 tolerance, fmi3Float64 startTime,
                                              fmi3Boolean stopTimeDefined, fmi3Float64 stopTime)
{
    /* pythonfmu3 passes no start time to Python: the window carries it */
    if (instance != NULL && ((Proxy *)instance)->window.start_time != NULL)
        *((Proxy *)instance)->window.start_time = startTime;
    FORWARD(EnterInitializationMode, (p->inner, toleranceDefined, tolerance, startTime, stopTimeDefined, stopTime))
}

EXPORT fmi3Status fmi3Reset(fmi3Instance instance)
{
    /* pythonfmu3 makes a new Python object, which attaches a window of its own */
    if (instance != NULL)
        memset(&((Proxy *)instance)->window, 0, sizeof(Window));
    FORWARD(Reset, (p->inner))
}

EXPORT fmi3Status fmi3GetFloat64(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                                 size_t nValueReferences, fmi3Float64 values[], size_t nValues)
{
    if (instance != NULL && fast_get((Proxy *)instance, valueReferences, nValueReferences, values, nValues))
        return fmi3OK;
    fmi3Status refreshed;
    if (instance != NULL && refreshed_get((Proxy *)instance, valueReferences, nValueReferences, values, nValues,
                                          &refreshed))
        return refreshed;
    COUNTS_AGREE(GetFloat64)
    FORWARD(GetFloat64, (p->inner, valueReferences, nValueReferences, values, nValues))
}

EXPORT fmi3Status fmi3SetFloat64(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                                 size_t nValueReferences, const fmi3Float64 values[], size_t nValues)
{
    if (instance != NULL && fast_set((Proxy *)instance, valueReferences, nValueReferences, values, nValues))
        return fmi3OK;
    COUNTS_AGREE(SetFloat64)
    FORWARD(SetFloat64, (p->inner, valueReferences, nValueReferences, values, nValues))
}

EXPORT fmi3Status fmi3DoStep(fmi3Instance instance, fmi3Float64 currentCommunicationPoint,
                             fmi3Float64 communicationStepSize, fmi3Boolean noSetFMUStatePriorToCurrentPoint,
                             fmi3Boolean *eventHandlingNeeded, fmi3Boolean *terminateSimulation,
                             fmi3Boolean *earlyReturn, fmi3Float64 *lastSuccessfulTime)
{
    if (instance != NULL && ((Proxy *)instance)->window.step != NULL)
        return direct_step((Proxy *)instance, currentCommunicationPoint, communicationStepSize, eventHandlingNeeded,
                           terminateSimulation, earlyReturn, lastSuccessfulTime);
    FORWARD(DoStep, (p->inner, currentCommunicationPoint, communicationStepSize, noSetFMUStatePriorToCurrentPoint,
                     eventHandlingNeeded, terminateSimulation, earlyReturn, lastSuccessfulTime))
}

/* ------------------------------------------- calls the core serves alone */

/* fmi3Get<Type> and fmi3Set<Type> of the PLAIN_TYPES. */
#define GET_AND_SET(Type)                                                                       \
    EXPORT fmi3Status fmi3Get##Type(fmi3Instance instance, const fmi3ValueReference valueReferences[], \
                                    size_t nValueReferences, fmi3##Type values[], size_t nValues)      \
    {                                                                                           \
        COUNTS_AGREE(Get##Type)                                                                 \
        FORWARD(Get##Type, (p->inner, valueReferences, nValueReferences, values, nValues))      \
    }                                                                                           \
    EXPORT fmi3Status fmi3Set##Type(fmi3Instance instance, const fmi3ValueReference valueReferences[], \
                                    size_t nValueReferences, const fmi3##Type values[], size_t nValues) \
    {                                                                                           \
        COUNTS_AGREE(Set##Type)                                                                 \
        FORWARD(Set##Type, (p->inner, valueReferences, nValueReferences, values, nValues))      \
    }
PLAIN_TYPES(GET_AND_SET)

#define INSTANCE_CALL(Name) \
    EXPORT fmi3Status fmi3##Name(fmi3Instance instance) { FORWARD(Name, (p->inner)) }
INSTANCE_CALLS(INSTANCE_CALL)

/* fmi3<Name> with the parameters `params` (after the instance), forwarded
 * with the arguments `args` (after the core's instance). */
#define FORWARDED(Name, params, args) \
    EXPORT fmi3Status fmi3##Name(fmi3Instance instance, PARAMETERS params) { FORWARD(Name, (p->inner, ARGUMENTS args)) }
#define PARAMETERS(...) __VA_ARGS__
#define ARGUMENTS(...) __VA_ARGS__

EXPORT fmi3Status fmi3GetBinary(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                                size_t nValueReferences, size_t valueSizes[], fmi3Binary values[], size_t nValues)
{
    COUNTS_AGREE(GetBinary)
    FORWARD(GetBinary, (p->inner, valueReferences, nValueReferences, valueSizes, values, nValues))
}
EXPORT fmi3Status fmi3SetBinary(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                                size_t nValueReferences, const size_t valueSizes[], const fmi3Binary values[],
                                size_t nValues)
{
    COUNTS_AGREE(SetBinary)
    FORWARD(SetBinary, (p->inner, valueReferences, nValueReferences, valueSizes, values, nValues))
}
FORWARDED(GetClock, (const fmi3ValueReference vr[], size_t nvr, fmi3Clock values[]), (vr, nvr, values))
FORWARDED(SetClock, (const fmi3ValueReference vr[], size_t nvr, const fmi3Clock values[]), (vr, nvr, values))
FORWARDED(GetNumberOfVariableDependencies, (fmi3ValueReference valueReference, size_t *nDependencies),
          (valueReference, nDependencies))
FORWARDED(GetVariableDependencies,
          (fmi3ValueReference dependent, size_t elementIndicesOfDependent[], fmi3ValueReference independents[],
           size_t elementIndicesOfIndependents[], fmi3DependencyKind dependencyKinds[], size_t nDependencies),
          (dependent, elementIndicesOfDependent, independents, elementIndicesOfIndependents, dependencyKinds,
           nDependencies))
/* The FMU-state calls refuse a NULL state, or a NULL place for their
 * result, with fmi3Error and a message, as the FMI 2.0 front binary does:
 * pythonfmu3's binary would hand Python a NULL object (fmi3Fatal) or write
 * through the NULL pointer. */
EXPORT fmi3Status fmi3GetFMUState(fmi3Instance instance, fmi3FMUState *FMUState)
{
    if (missing(instance, "fmi3GetFMUState", "the place for the FMU state (FMUState)", FMUState))
        return fmi3Error;
    FORWARD(GetFMUState, (p->inner, FMUState))
}
EXPORT fmi3Status fmi3SetFMUState(fmi3Instance instance, fmi3FMUState FMUState)
{
    if (missing(instance, "fmi3SetFMUState", "the FMU state", FMUState))
        return fmi3Error;
    FORWARD(SetFMUState, (p->inner, FMUState))
}
/* Freeing no state does nothing, as FMI 3.0 says; a freed state's handle is
 * set to NULL, so that freeing it again does nothing too. */
static fmi3Status free_in_core(fmi3Instance instance, fmi3FMUState *FMUState)
{
    FORWARD(FreeFMUState, (p->inner, FMUState))
}
EXPORT fmi3Status fmi3FreeFMUState(fmi3Instance instance, fmi3FMUState *FMUState)
{
    if (instance != NULL && (FMUState == NULL || *FMUState == NULL))
        return fmi3OK;
    fmi3Status freed = free_in_core(instance, FMUState);
    if (freed <= fmi3Warning)
        *FMUState = NULL;
    return freed;
}
EXPORT fmi3Status fmi3SerializedFMUStateSize(fmi3Instance instance, fmi3FMUState FMUState, size_t *size)
{
    if (missing(instance, "fmi3SerializedFMUStateSize", "the FMU state", FMUState)
        || missing(instance, "fmi3SerializedFMUStateSize", "the place for the size (size)", size))
        return fmi3Error;
    FORWARD(SerializedFMUStateSize, (p->inner, FMUState, size))
}
EXPORT fmi3Status fmi3SerializeFMUState(fmi3Instance instance, fmi3FMUState FMUState, fmi3Byte serializedState[],
                                        size_t size)
{
    if (missing(instance, "fmi3SerializeFMUState", "the FMU state", FMUState)
        || (size > 0 && missing(instance, "fmi3SerializeFMUState", "serializedState", serializedState)))
        return fmi3Error;
    FORWARD(SerializeFMUState, (p->inner, FMUState, serializedState, size))
}
EXPORT fmi3Status fmi3DeserializeFMUState(fmi3Instance instance, const fmi3Byte serializedState[], size_t size,
                                          fmi3FMUState *FMUState)
{
    if (missing(instance, "fmi3DeserializeFMUState", "the place for the FMU state (FMUState)", FMUState)
        || (size > 0 && missing(instance, "fmi3DeserializeFMUState", "serializedState", serializedState)))
        return fmi3Error;
    FORWARD(DeserializeFMUState, (p->inner, serializedState, size, FMUState))
}
FORWARDED(GetDirectionalDerivative,
          (const fmi3ValueReference unknowns[], size_t nUnknowns, const fmi3ValueReference knowns[], size_t nKnowns,
           const fmi3Float64 seed[], size_t nSeed, fmi3Float64 sensitivity[], size_t nSensitivity),
          (unknowns, nUnknowns, knowns, nKnowns, seed, nSeed, sensitivity, nSensitivity))
FORWARDED(GetAdjointDerivative,
          (const fmi3ValueReference unknowns[], size_t nUnknowns, const fmi3ValueReference knowns[], size_t nKnowns,
           const fmi3Float64 seed[], size_t nSeed, fmi3Float64 sensitivity[], size_t nSensitivity),
          (unknowns, nUnknowns, knowns, nKnowns, seed, nSeed, sensitivity, nSensitivity))
FORWARDED(GetIntervalDecimal, (const fmi3ValueReference vr[], size_t nvr, fmi3Float64 intervals[],
                               fmi3IntervalQualifier qualifiers[]), (vr, nvr, intervals, qualifiers))
FORWARDED(GetIntervalFraction, (const fmi3ValueReference vr[], size_t nvr, fmi3UInt64 counters[],
                                fmi3UInt64 resolutions[], fmi3IntervalQualifier qualifiers[]),
          (vr, nvr, counters, resolutions, qualifiers))
FORWARDED(GetShiftDecimal, (const fmi3ValueReference vr[], size_t nvr, fmi3Float64 shifts[]), (vr, nvr, shifts))
FORWARDED(GetShiftFraction, (const fmi3ValueReference vr[], size_t nvr, fmi3UInt64 counters[],
                             fmi3UInt64 resolutions[]), (vr, nvr, counters, resolutions))
FORWARDED(SetIntervalDecimal, (const fmi3ValueReference vr[], size_t nvr, const fmi3Float64 intervals[]),
          (vr, nvr, intervals))
FORWARDED(SetIntervalFraction, (const fmi3ValueReference vr[], size_t nvr, const fmi3UInt64 counters[],
                                const fmi3UInt64 resolutions[]), (vr, nvr, counters, resolutions))
FORWARDED(SetShiftDecimal, (const fmi3ValueReference vr[], size_t nvr, const fmi3Float64 shifts[]),
          (vr, nvr, shifts))
FORWARDED(SetShiftFraction, (const fmi3ValueReference vr[], size_t nvr, const fmi3UInt64 counters[],
                             const fmi3UInt64 resolutions[]), (vr, nvr, counters, resolutions))
FORWARDED(UpdateDiscreteStates,
          (fmi3Boolean *discreteStatesNeedUpdate, fmi3Boolean *terminateSimulation,
           fmi3Boolean *nominalsOfContinuousStatesChanged, fmi3Boolean *valuesOfContinuousStatesChanged,
           fmi3Boolean *nextEventTimeDefined, fmi3Float64 *nextEventTime),
          (discreteStatesNeedUpdate, terminateSimulation, nominalsOfContinuousStatesChanged,
           valuesOfContinuousStatesChanged, nextEventTimeDefined, nextEventTime))
FORWARDED(CompletedIntegratorStep, (fmi3Boolean noSetFMUStatePriorToCurrentPoint, fmi3Boolean *enterEventMode,
                                    fmi3Boolean *terminateSimulation),
          (noSetFMUStatePriorToCurrentPoint, enterEventMode, terminateSimulation))
FORWARDED(SetTime, (fmi3Float64 time), (time))
FORWARDED(SetContinuousStates, (const fmi3Float64 continuousStates[], size_t nContinuousStates),
          (continuousStates, nContinuousStates))
FORWARDED(GetContinuousStateDerivatives, (fmi3Float64 derivatives[], size_t nContinuousStates),
          (derivatives, nContinuousStates))
FORWARDED(GetEventIndicators, (fmi3Float64 eventIndicators[], size_t nEventIndicators),
          (eventIndicators, nEventIndicators))
FORWARDED(GetContinuousStates, (fmi3Float64 continuousStates[], size_t nContinuousStates),
          (continuousStates, nContinuousStates))
FORWARDED(GetNominalsOfContinuousStates, (fmi3Float64 nominals[], size_t nContinuousStates),
          (nominals, nContinuousStates))
FORWARDED(GetNumberOfEventIndicators, (size_t *nEventIndicators), (nEventIndicators))
FORWARDED(GetNumberOfContinuousStates, (size_t *nContinuousStates), (nContinuousStates))
FORWARDED(GetOutputDerivatives, (const fmi3ValueReference vr[], size_t nvr, const fmi3Int32 orders[],
                                 fmi3Float64 values[], size_t nValues), (vr, nvr, orders, values, nValues))
FORWARDED(ActivateModelPartition, (fmi3ValueReference clockReference, fmi3Float64 activationTime),
          (clockReference, activationTime))
