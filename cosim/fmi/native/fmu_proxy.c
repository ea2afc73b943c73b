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
 * how to choose another one (FLEXCOSIM_PYTHON). What the FMI 3.0 front
 * binary (fmu3_proxy.c) does alike is in fmu_python.h (Python) and
 * fmu_front.h (the core, the instances, the forwarding); this file holds
 * what is FMI 2.0's own.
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
#include "fmu_system.h"

#include "fmi2Functions.h"

#include "fmu_python.h"

#define EXPORT __attribute__((visibility("default")))

typedef fmi2Status Status;
#define STATUS_OK fmi2OK
#define STATUS_ERROR fmi2Error
#define STATUS_LAST fmi2Pending
#define FMI_PREFIX "fmi2"
#define CORE_SUFFIX "_pythonfmu.so"

/* The core's functions, after "fmi2"; it must have every one. */
#define CORE_FUNCTIONS(X)                                                                       \
    X(Instantiate) X(FreeInstance) X(SetDebugLogging) X(SetupExperiment)                        \
    X(EnterInitializationMode) X(ExitInitializationMode) X(Terminate) X(Reset)                  \
    X(GetReal) X(GetInteger) X(GetBoolean) X(GetString)                                         \
    X(SetReal) X(SetInteger) X(SetBoolean) X(SetString)                                         \
    X(GetFMUstate) X(SetFMUstate) X(FreeFMUstate)                                               \
    X(SerializedFMUstateSize) X(SerializeFMUstate) X(DeSerializeFMUstate)                       \
    X(DoStep) X(GetRealStatus)

typedef struct {
#define FIELD(Name) fmi2##Name##TYPE *Name;
    CORE_FUNCTIONS(FIELD)
#undef FIELD
    void (*finalize)(void);
} Core;

/* The table the Python side shares (indices are value references). */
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
    fmi2CallbackFunctions given;    /* what the host gave us */
    fmi2CallbackFunctions for_core; /* what the core calls: our logger */
} Host;

#include "fmu_front.h"

static int resolve_core(void *h, const char *path)
{
#define RESOLVE(Name)                                                                           \
    if ((core.Name = (void *)dlsym(h, FMI_PREFIX #Name)) == NULL) {                             \
        snprintf(core_error, sizeof core_error, "'%s' does not export %s", path, FMI_PREFIX #Name); \
        return 0;                                                                               \
    }
    CORE_FUNCTIONS(RESOLVE)
#undef RESOLVE
    return 1;
}

/* ------------------------------------------------------------- instances */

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
static void to_logger(const fmi2CallbackFunctions *f, fmi2String instance, fmi2Status status,
                      fmi2String category, fmi2String message)
{
    if (f == NULL || f->logger == NULL)
        return;
    f->logger(f->componentEnvironment, instance != NULL ? instance : "", status,
              category != NULL ? category : category_for(status), "%s",
              message != NULL ? message : "(the FMU logged a message without text)");
}

static void to_host(Proxy *p, const char *instance, Status status, const char *category, const char *message)
{
    to_logger(&p->host.given, instance, status, category, message);
}

/* An error before the instance exists. */
static void host_log(const fmi2CallbackFunctions *f, fmi2String instance, const char *message)
{
    to_logger(f, instance, fmi2Error, "logStatusError", message);
}

static void proxy_logger(fmi2ComponentEnvironment env, fmi2String instance, fmi2Status status,
                         fmi2String category, fmi2String message, ...)
{
    note_message((Proxy *)env, instance, status, category, message);
}

/* Direct calls (fmu_python.h, fmu_front.h). After flexcosim_window_attach,
 * the Python side may hand over its doStep (`step`, called with
 * (currentCommunicationPoint, communicationStepSize), returning the
 * fmi2Status) and `refresh` (making the window's outputs current for an
 * fmi2GetReal of outputs that are out of date); both pass on what they
 * logged through flexcosim_window_log, so an error logged during the call
 * makes it fail with fmi2Error, as through the core. */
FLEXCOSIM_DIRECT_CALLS(flexcosim_window_direct, flexcosim_window_log)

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
    Proxy *p = new_proxy(instanceName, loggingOn);
    if (p == NULL) {
        release_core();
        return NULL;
    }
    if (functions != NULL)
        p->host.given = *functions;
    p->host.for_core = p->host.given;
    p->host.for_core.logger = proxy_logger;
    p->host.for_core.componentEnvironment = p;
    p->holding = 1;
    long path_before = path_length();
    /* Logging stays on inside so that error messages always reach us. */
    Proxy *outer = calling;
    calling = p;
    p->inner = core.Instantiate(instanceName, fmuType, fmuGUID, fmuResourceLocation, &p->host.for_core,
                                visible, fmi2True);
    calling = outer;
    return instantiated(p, fmuResourceLocation, path_before);
}

EXPORT void fmi2FreeInstance(fmi2Component c) { free_instance((Proxy *)c); }

EXPORT fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean loggingOn, size_t nCategories,
                                      const fmi2String categories[])
{
    (void)nCategories;
    (void)categories;
    return set_debug_logging((Proxy *)c, loggingOn);
}

EXPORT fmi2Status fmi2SetupExperiment(fmi2Component instance, fmi2Boolean toleranceDefined, fmi2Real tolerance,
                                      fmi2Real startTime, fmi2Boolean stopTimeDefined, fmi2Real stopTime)
{
    FORWARD(SetupExperiment, (p->inner, toleranceDefined, tolerance, startTime, stopTimeDefined, stopTime))
}

EXPORT fmi2Status fmi2EnterInitializationMode(fmi2Component instance) { FORWARD(EnterInitializationMode, (p->inner)) }
EXPORT fmi2Status fmi2ExitInitializationMode(fmi2Component instance) { FORWARD(ExitInitializationMode, (p->inner)) }
EXPORT fmi2Status fmi2Terminate(fmi2Component instance) { FORWARD(Terminate, (p->inner)) }
EXPORT fmi2Status fmi2Reset(fmi2Component instance)
{
    /* pythonfmu replaces the Python object, and with it the window's memory;
     * the new object attaches its own */
    if (instance != NULL)
        memset(&((Proxy *)instance)->window, 0, sizeof(Window));
    FORWARD(Reset, (p->inner))
}

EXPORT fmi2Status fmi2GetReal(fmi2Component instance, const fmi2ValueReference vr[], size_t nvr, fmi2Real value[])
{
    if (instance != NULL && fast_get_real((Proxy *)instance, vr, nvr, value))
        return fmi2OK;
    fmi2Status refreshed;
    if (instance != NULL && refreshed_get((Proxy *)instance, vr, nvr, value, &refreshed))
        return refreshed;
    FORWARD(GetReal, (p->inner, vr, nvr, value))
}
EXPORT fmi2Status fmi2GetInteger(fmi2Component instance, const fmi2ValueReference vr[], size_t nvr, fmi2Integer value[])
{
    FORWARD(GetInteger, (p->inner, vr, nvr, value))
}
EXPORT fmi2Status fmi2GetBoolean(fmi2Component instance, const fmi2ValueReference vr[], size_t nvr, fmi2Boolean value[])
{
    FORWARD(GetBoolean, (p->inner, vr, nvr, value))
}
EXPORT fmi2Status fmi2GetString(fmi2Component instance, const fmi2ValueReference vr[], size_t nvr, fmi2String value[])
{
    FORWARD(GetString, (p->inner, vr, nvr, value))
}
EXPORT fmi2Status fmi2SetReal(fmi2Component instance, const fmi2ValueReference vr[], size_t nvr, const fmi2Real value[])
{
    if (instance != NULL && fast_set_real((Proxy *)instance, vr, nvr, value))
        return fmi2OK;
    FORWARD(SetReal, (p->inner, vr, nvr, value))
}
EXPORT fmi2Status fmi2SetInteger(fmi2Component instance, const fmi2ValueReference vr[], size_t nvr,
                                 const fmi2Integer value[])
{
    FORWARD(SetInteger, (p->inner, vr, nvr, value))
}
EXPORT fmi2Status fmi2SetBoolean(fmi2Component instance, const fmi2ValueReference vr[], size_t nvr,
                                 const fmi2Boolean value[])
{
    FORWARD(SetBoolean, (p->inner, vr, nvr, value))
}
EXPORT fmi2Status fmi2SetString(fmi2Component instance, const fmi2ValueReference vr[], size_t nvr,
                                const fmi2String value[])
{
    FORWARD(SetString, (p->inner, vr, nvr, value))
}

EXPORT fmi2Status fmi2GetFMUstate(fmi2Component instance, fmi2FMUstate *state) { FORWARD(GetFMUstate, (p->inner, state)) }
EXPORT fmi2Status fmi2SetFMUstate(fmi2Component instance, fmi2FMUstate state)
{
    Proxy *p = (Proxy *)instance;
    if (p == NULL)
        return fmi2Error;
    if (state == NULL) {
        log_error(p, "fmi2SetFMUstate: the state is NULL");
        return fmi2Error;
    }
    p->worst = fmi2OK;
    return finish(p, core.SetFMUstate(p->inner, state));
}
EXPORT fmi2Status fmi2FreeFMUstate(fmi2Component instance, fmi2FMUstate *state)
{
    Proxy *p = (Proxy *)instance;
    if (p == NULL)
        return fmi2Error;
    if (state == NULL || *state == NULL)
        return fmi2OK; /* freeing nothing is allowed */
    p->worst = fmi2OK;
    fmi2Status s = finish(p, core.FreeFMUstate(p->inner, state));
    *state = NULL;
    return s;
}
EXPORT fmi2Status fmi2SerializedFMUstateSize(fmi2Component instance, fmi2FMUstate state, size_t *size)
{
    Proxy *p = (Proxy *)instance;
    if (p == NULL || state == NULL)
        return fmi2Error;
    p->worst = fmi2OK;
    return finish(p, core.SerializedFMUstateSize(p->inner, state, size));
}
EXPORT fmi2Status fmi2SerializeFMUstate(fmi2Component instance, fmi2FMUstate state, fmi2Byte serializedState[],
                                        size_t size)
{
    Proxy *p = (Proxy *)instance;
    if (p == NULL || state == NULL)
        return fmi2Error;
    p->worst = fmi2OK;
    return finish(p, core.SerializeFMUstate(p->inner, state, serializedState, size));
}
EXPORT fmi2Status fmi2DeSerializeFMUstate(fmi2Component instance, const fmi2Byte serializedState[], size_t size,
                                          fmi2FMUstate *state)
{
    FORWARD(DeSerializeFMUstate, (p->inner, serializedState, size, state))
}

EXPORT fmi2Status fmi2GetDirectionalDerivative(fmi2Component instance, const fmi2ValueReference vUnknown_ref[],
                                               size_t nUnknown, const fmi2ValueReference vKnown_ref[],
                                               size_t nKnown, const fmi2Real dvKnown[], fmi2Real dvUnknown[])
{
    (void)vUnknown_ref; (void)nUnknown; (void)vKnown_ref; (void)nKnown; (void)dvKnown; (void)dvUnknown;
    Proxy *p = (Proxy *)instance;
    if (p != NULL)
        log_error(p, "fmi2GetDirectionalDerivative is not provided (providesDirectionalDerivative=false)");
    return fmi2Error;
}

EXPORT fmi2Status fmi2SetRealInputDerivatives(fmi2Component instance, const fmi2ValueReference vr[], size_t nvr,
                                              const fmi2Integer order[], const fmi2Real value[])
{
    (void)vr; (void)nvr; (void)order; (void)value;
    Proxy *p = (Proxy *)instance;
    if (p != NULL)
        log_error(p, "fmi2SetRealInputDerivatives is not supported (canInterpolateInputs=false)");
    return fmi2Error;
}

EXPORT fmi2Status fmi2GetRealOutputDerivatives(fmi2Component instance, const fmi2ValueReference vr[], size_t nvr,
                                               const fmi2Integer order[], fmi2Real value[])
{
    (void)vr; (void)nvr; (void)order; (void)value;
    Proxy *p = (Proxy *)instance;
    if (p != NULL)
        log_error(p, "fmi2GetRealOutputDerivatives is not supported (maxOutputDerivativeOrder=0)");
    return fmi2Error;
}

EXPORT fmi2Status fmi2DoStep(fmi2Component instance, fmi2Real currentCommunicationPoint,
                             fmi2Real communicationStepSize, fmi2Boolean noSetFMUStatePriorToCurrentPoint)
{
    Proxy *direct = (Proxy *)instance;
    if (direct != NULL && direct->window.values != NULL && direct_ok(direct, direct->window.step))
        return call_python(direct, direct->window.step, "fmi2DoStep", 1, currentCommunicationPoint,
                           communicationStepSize);
    FORWARD(DoStep, (p->inner, currentCommunicationPoint, communicationStepSize, noSetFMUStatePriorToCurrentPoint))
}

EXPORT fmi2Status fmi2CancelStep(fmi2Component instance)
{
    Proxy *p = (Proxy *)instance;
    if (p != NULL)
        log_error(p, "fmi2CancelStep: doStep never runs asynchronously here");
    return fmi2Error;
}

EXPORT fmi2Status fmi2GetStatus(fmi2Component instance, const fmi2StatusKind s, fmi2Status *value)
{
    (void)s;
    Proxy *p = (Proxy *)instance;
    if (p == NULL || value == NULL)
        return fmi2Error;
    if (s == fmi2DoStepStatus) {
        *value = fmi2OK;
        return fmi2OK;
    }
    log_error(p, "fmi2GetStatus: only fmi2DoStepStatus is available");
    return fmi2Discard;
}

EXPORT fmi2Status fmi2GetRealStatus(fmi2Component instance, const fmi2StatusKind s, fmi2Real *value)
{
    FORWARD(GetRealStatus, (p->inner, s, value))
}

EXPORT fmi2Status fmi2GetIntegerStatus(fmi2Component instance, const fmi2StatusKind s, fmi2Integer *value)
{
    (void)s; (void)value;
    (void)instance;
    return fmi2Discard;
}

EXPORT fmi2Status fmi2GetBooleanStatus(fmi2Component instance, const fmi2StatusKind s, fmi2Boolean *value)
{
    if (instance == NULL || value == NULL)
        return fmi2Error;
    if (s == fmi2Terminated) {
        *value = fmi2False;
        return fmi2OK;
    }
    return fmi2Discard;
}

EXPORT fmi2Status fmi2GetStringStatus(fmi2Component instance, const fmi2StatusKind s, fmi2String *value)
{
    (void)s; (void)value;
    (void)instance;
    return fmi2Discard;
}
