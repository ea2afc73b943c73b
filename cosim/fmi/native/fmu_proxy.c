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

#ifndef FLEXCOSIM_LIBPYTHON_SONAME
#define FLEXCOSIM_LIBPYTHON_SONAME ""
#endif
#ifndef FLEXCOSIM_LIBPYTHON_PATH
#define FLEXCOSIM_LIBPYTHON_PATH ""
#endif
#ifndef FLEXCOSIM_PYTHON_EXECUTABLE
#define FLEXCOSIM_PYTHON_EXECUTABLE ""
#endif

#define EXPORT __attribute__((visibility("default")))

typedef void PyThreadStateLike; /* only ever held, never looked into */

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
static char core_error[PATH_MAX + 512];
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
/* The interpreter this library started in a host without Python; never
 * finalised, so no FMU can pull it away from another. */
static PyThreadStateLike *own_thread_state = NULL;
/* The attribute of `sys` that names the FMU binary which started Python. */
#define STARTER_ATTRIBUTE "_flexcosim_python_started_by"
/* Set once the process has begun to exit (see note_exit). */
static volatile int process_exiting = 0;

static int python_is_global(void)
{
    return dlsym(RTLD_DEFAULT, "Py_IsInitialized") != NULL;
}

/* "3.11" of the libpython whose symbols are global (callable before the
 * interpreter starts); "" if it cannot say. */
static void libpython_version(char *out, size_t n)
{
    typedef const char *(*version_t)(void);
    version_t version = (version_t)dlsym(RTLD_DEFAULT, "Py_GetVersion");
    int major, minor;
    out[0] = '\0';
    if (version != NULL && sscanf(version(), "%d.%d", &major, &minor) == 2)
        snprintf(out, n, "%d.%d", major, minor);
}

/* The file of the libpython in use, for messages: the one the host provided
 * or the one make_python_global opened. */
static const char *libpython_file(void)
{
    Dl_info info;
    void *symbol = dlsym(RTLD_DEFAULT, "Py_IsInitialized");
    if (symbol != NULL && dladdr(symbol, &info) != 0 && info.dli_fname != NULL && info.dli_fname[0] != '\0')
        return info.dli_fname;
    return "(linked into the host program)";
}

/* The major.minor version a virtual environment's pyvenv.cfg records for
 * the Python executable `exe` (the file sits beside it or one folder up);
 * "" if `exe` is not in a virtual environment or the file does not say. */
static void venv_version(const char *exe, char *out, size_t n)
{
    char dir[PATH_MAX], cfg[PATH_MAX + 16], line[PATH_MAX + 16];
    out[0] = '\0';
    snprintf(dir, sizeof dir, "%s", exe);
    for (int up = 0; up < 2; up++) {
        char *slash = strrchr(dir, '/');
        if (slash == NULL)
            return;
        *slash = '\0';
        snprintf(cfg, sizeof cfg, "%s/pyvenv.cfg", dir);
        FILE *f = fopen(cfg, "r");
        if (f == NULL)
            continue;
        int major, minor;
        while (fgets(line, sizeof line, f) != NULL)
            /* "version" (venv) or "version_info" (virtualenv), "= 3.11.7" */
            if (sscanf(line, " version = %d.%d", &major, &minor) == 2
                || sscanf(line, " version_info = %d.%d", &major, &minor) == 2) {
                snprintf(out, n, "%d.%d", major, minor);
                break;
            }
        fclose(f);
        return;
    }
}

/* The Python to name as the program: FLEXCOSIM_PYTHON (an executable, or a
 * virtual environment's or installation's folder with bin/python), else the
 * Python that built the FMU. 1 with `out` set ("" when there is nothing to
 * name); 0 with core_error set when FLEXCOSIM_PYTHON names no usable Python:
 * falling back to another Python then would hide the user's mistake. */
static int choose_python(char *out, size_t n)
{
    const char *wanted = getenv("FLEXCOSIM_PYTHON");
    out[0] = '\0';
    if (wanted == NULL || wanted[0] == '\0') {
        /* The building Python may be gone; the interpreter then guesses. */
        if (FLEXCOSIM_PYTHON_EXECUTABLE[0] != '\0' && access(FLEXCOSIM_PYTHON_EXECUTABLE, X_OK) == 0)
            snprintf(out, n, "%s", FLEXCOSIM_PYTHON_EXECUTABLE);
        return 1;
    }
    char version[16];
    libpython_version(version, sizeof version);
    const char *suffixes[3] = {"", "/bin/python", "/bin/python3"};
    for (int i = 0; i < 3; i++) {
        snprintf(out, n, "%s%s", wanted, suffixes[i]);
        struct stat st;
        if (stat(out, &st) == 0 && S_ISREG(st.st_mode) && access(out, X_OK) == 0)
            break;
        out[0] = '\0';
    }
    if (out[0] == '\0') {
        snprintf(core_error, sizeof core_error,
                 "FLEXCOSIM_PYTHON='%s' is neither a Python executable nor a folder with bin/python "
                 "or bin/python3 (a virtual environment or a Python installation)", wanted);
        return 0;
    }
    /* An interpreter of one version with another's environment finds neither
     * its standard library's extension modules nor its packages. */
    char theirs[16];
    venv_version(out, theirs, sizeof theirs);
    if (theirs[0] != '\0' && version[0] != '\0' && strcmp(theirs, version) != 0) {
        snprintf(core_error, sizeof core_error,
                 "FLEXCOSIM_PYTHON='%s' is a virtual environment of Python %s, but this FMU runs in "
                 "Python %s (libpython %s): name a Python %s environment", wanted, theirs, version,
                 libpython_file(), version);
        out[0] = '\0';
        return 0;
    }
    return 1;
}

/* Before pythonfmu's binary starts the interpreter in a host without Python,
 * name a Python as the program, as if that Python were running: its prefix
 * and, for a virtual environment, its pyvenv.cfg then decide sys.prefix and
 * sys.path (standard library, site-packages) the way they do for that
 * executable, before any import. The packages the FMU needs (numpy) are thus
 * those of the Python that built it, or of FLEXCOSIM_PYTHON. Without this the
 * interpreter guesses from the host's executable and may pick another
 * installation's standard library. */
static int name_the_program(void)
{
    char exe[PATH_MAX];
    if (!choose_python(exe, sizeof exe))
        return 0;
    if (exe[0] == '\0')
        return 1;
    typedef wchar_t *(*decode_t)(const char *, size_t *);
    typedef void (*set_name_t)(const wchar_t *);
    decode_t decode = (decode_t)dlsym(RTLD_DEFAULT, "Py_DecodeLocale");
    set_name_t set_name = (set_name_t)dlsym(RTLD_DEFAULT, "Py_SetProgramName");
    if (decode == NULL || set_name == NULL)
        return 1;
    wchar_t *wide = decode(exe, NULL);
    if (wide != NULL)
        set_name(wide); /* kept for the interpreter's lifetime, as the API requires */
    return 1;
}

/* Leave in the interpreter which FMU binary started it, so that a second FMU
 * of the process that finds a module missing can say where its Python came
 * from (the host did not start it, and FLEXCOSIM_PYTHON applied to that FMU).
 * Called with the GIL held, right after the interpreter starts. */
static void record_starter(void)
{
    typedef void *(*from_string_t)(const char *);
    typedef int (*set_object_t)(const char *, void *);
    typedef void (*dec_ref_t)(void *);
    from_string_t from_string = (from_string_t)dlsym(RTLD_DEFAULT, "PyUnicode_FromString");
    set_object_t set_object = (set_object_t)dlsym(RTLD_DEFAULT, "PySys_SetObject");
    dec_ref_t dec_ref = (dec_ref_t)dlsym(RTLD_DEFAULT, "Py_DecRef");
    Dl_info info;
    if (from_string == NULL || set_object == NULL || dec_ref == NULL
        || dladdr((void *)&record_starter, &info) == 0 || info.dli_fname == NULL)
        return;
    void *name = from_string(info.dli_fname);
    if (name != NULL) {
        set_object(STARTER_ATTRIBUTE, name);
        dec_ref(name);
    }
}

/* Start the interpreter here, in a host that has Python's symbols but no
 * running interpreter (a C host, once libpython is loaded). pythonfmu's binary
 * would otherwise start it and own it: it finalises the interpreter when that
 * binary is unloaded, under any other FMU still using it. Started here it is
 * never finalised, so every pythonfmu binary can be unloaded safely. */
static int start_python(void)
{
    typedef int (*is_init_t)(void);
    typedef void (*init_ex_t)(int);
    typedef PyThreadStateLike *(*save_t)(void);
    is_init_t is_initialized = (is_init_t)dlsym(RTLD_DEFAULT, "Py_IsInitialized");
    init_ex_t initialize_ex = (init_ex_t)dlsym(RTLD_DEFAULT, "Py_InitializeEx");
    save_t save_thread = (save_t)dlsym(RTLD_DEFAULT, "PyEval_SaveThread");
    if (is_initialized == NULL || initialize_ex == NULL || save_thread == NULL) {
        snprintf(core_error, sizeof core_error, "libpython lacks Py_IsInitialized/Py_InitializeEx/PyEval_SaveThread");
        return 0;
    }
    if (is_initialized())
        return 1; /* the host's own Python: FLEXCOSIM_PYTHON cannot apply */
    if (!name_the_program())
        return 0;
    initialize_ex(0); /* 0: leave the host's signal handlers alone */
    record_starter();
    /* Release the GIL: pythonfmu takes it per call (PyGILState_Ensure), from
     * whichever thread the host calls on. */
    own_thread_state = save_thread();
    return 1;
}

/* Make libpython's symbols global. The host may already have them (a Python
 * process, or one that loaded libpython itself); otherwise try, in order, the
 * library named by FLEXCOSIM_LIBPYTHON, the file of the Python the FMU was
 * built with, and that library's soname on the loader's path (which may be
 * another installation of the same version). */
static int make_python_global(void)
{
    if (python_is_global())
        return 1;
    const char *candidates[3] = {getenv("FLEXCOSIM_LIBPYTHON"), FLEXCOSIM_LIBPYTHON_PATH,
                                 FLEXCOSIM_LIBPYTHON_SONAME};
    for (int i = 0; i < 3; i++) {
        if (candidates[i] == NULL || candidates[i][0] == '\0')
            continue;
        /* NODELETE: the interpreter must outlive every FMU that used it, and
         * unloading it under a second FMU is what crashed hosts at exit. */
        if (dlopen(candidates[i], RTLD_NOW | RTLD_GLOBAL | RTLD_NODELETE) != NULL)
            return 1;
    }
    snprintf(core_error, sizeof core_error,
             "cannot load libpython: tried $FLEXCOSIM_LIBPYTHON, '%s' and '%s' (%s); "
             "install that Python's shared library or point FLEXCOSIM_LIBPYTHON at it",
             FLEXCOSIM_LIBPYTHON_PATH, FLEXCOSIM_LIBPYTHON_SONAME, dlerror());
    return 0;
}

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

/* Whether an interpreter runs that the core may still call into: at exit a
 * Python host has already finalised its own. */
static int python_alive(void)
{
    typedef int (*is_init_t)(void);
    is_init_t is_initialized = (is_init_t)dlsym(RTLD_DEFAULT, "Py_IsInitialized");
    return is_initialized != NULL && is_initialized();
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
    Window w = {values, flags, control, n, feedthrough};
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

/* Python run by explain_failed_instantiation, in a dict holding `location`
 * (the resource URI); it leaves `missing` (the module the FMU's code cannot
 * import, "" if that is not why), `stdlib` ("1" if that module belongs to the
 * standard library), `executable` and `version` behind. It repeats the import
 * pythonfmu's constructor does (the module named in slavemodule.txt, from the
 * resources folder), which fails the same way. */
static const char EXPLAIN_PY[] =
    "import importlib, os, sys, urllib.parse\n"
    "missing = ''\n"
    "executable = sys.executable or '(unknown)'\n"
    "version = '%d.%d.%d' % sys.version_info[:3]\n"
    "folder = location\n"
    "if folder.startswith('file:'):\n"
    "    folder = urllib.parse.unquote(urllib.parse.urlparse(folder).path)\n"
    "try:\n"
    "    with open(os.path.join(folder, 'slavemodule.txt')) as f:\n"
    "        module = f.readline().strip()\n"
    "except OSError:\n"
    "    module = ''\n"
    "if module:\n"
    "    added = folder not in sys.path\n"
    "    if added:\n"
    "        sys.path.insert(0, folder)\n"
    "    try:\n"
    "        importlib.import_module(module)\n"
    "    except ModuleNotFoundError as e:\n"
    "        missing = e.name or ''\n"
    "    except Exception:\n"
    "        pass\n"
    "    finally:\n"
    "        if added and folder in sys.path:\n"
    "            sys.path.remove(folder)\n"
    "stdlib = '1' if missing.split('.')[0] in getattr(sys, 'stdlib_module_names', ()) else ''\n"
    "starter = str(getattr(sys, '" STARTER_ATTRIBUTE "', ''))\n";

/* After the core failed to make an instance: if the reason is a module the
 * FMU's Python code cannot import in this interpreter, write into `out` one
 * message that names it, the interpreter and the way to choose another, and
 * return 1; else return 0 (the core's own messages then stand). */
static int explain_failed_instantiation(fmi2String location, char *out, size_t n)
{
    typedef int (*ensure_t)(void);
    typedef void (*release_t)(int);
    typedef void *(*new_dict_t)(void);
    typedef void *(*from_string_t)(const char *);
    typedef int (*set_item_t)(void *, const char *, void *);
    typedef void *(*get_item_t)(void *, const char *);
    typedef void *(*run_t)(const char *, int, void *, void *);
    typedef const char *(*as_utf8_t)(void *);
    typedef void (*dec_ref_t)(void *);
    typedef void (*clear_t)(void);
    ensure_t ensure = (ensure_t)dlsym(RTLD_DEFAULT, "PyGILState_Ensure");
    release_t release = (release_t)dlsym(RTLD_DEFAULT, "PyGILState_Release");
    new_dict_t new_dict = (new_dict_t)dlsym(RTLD_DEFAULT, "PyDict_New");
    from_string_t from_string = (from_string_t)dlsym(RTLD_DEFAULT, "PyUnicode_FromString");
    set_item_t set_item = (set_item_t)dlsym(RTLD_DEFAULT, "PyDict_SetItemString");
    get_item_t get_item = (get_item_t)dlsym(RTLD_DEFAULT, "PyDict_GetItemString");
    run_t run = (run_t)dlsym(RTLD_DEFAULT, "PyRun_String");
    as_utf8_t as_utf8 = (as_utf8_t)dlsym(RTLD_DEFAULT, "PyUnicode_AsUTF8");
    dec_ref_t dec_ref = (dec_ref_t)dlsym(RTLD_DEFAULT, "Py_DecRef");
    clear_t clear = (clear_t)dlsym(RTLD_DEFAULT, "PyErr_Clear");
    if (location == NULL || ensure == NULL || release == NULL || new_dict == NULL || from_string == NULL
        || set_item == NULL || get_item == NULL || run == NULL || as_utf8 == NULL || dec_ref == NULL
        || clear == NULL)
        return 0;
    const int file_input = 257; /* Py_file_input */
    int explained = 0;
    int gil = ensure();
    void *scope = new_dict();
    void *where = from_string(location);
    if (scope != NULL && where != NULL && set_item(scope, "location", where) == 0) {
        void *done = run(EXPLAIN_PY, file_input, scope, scope);
        if (done != NULL) {
            dec_ref(done);
            void *missing = get_item(scope, "missing"), *stdlib = get_item(scope, "stdlib"),
                 *exe = get_item(scope, "executable"), *version = get_item(scope, "version"),
                 *starter = get_item(scope, "starter");
            const char *m = missing != NULL ? as_utf8(missing) : NULL;
            const char *lib = stdlib != NULL ? as_utf8(stdlib) : NULL;
            const char *e = exe != NULL ? as_utf8(exe) : NULL;
            const char *v = version != NULL ? as_utf8(version) : NULL;
            const char *by = starter != NULL ? as_utf8(starter) : NULL;
            if (m != NULL && m[0] != '\0' && lib != NULL && e != NULL && v != NULL && by != NULL) {
                char short_version[16];
                libpython_version(short_version, sizeof short_version);
                int len = snprintf(out, n,
                                   "cannot instantiate: this FMU's Python code imports the module '%s', "
                                   "which Python %s (executable %s, libpython %s) does not have. ",
                                   m, v, e, libpython_file());
                size_t used = len < 0 ? 0 : (size_t)len < n ? (size_t)len : n - 1;
                if (own_thread_state == NULL && by[0] != '\0')
                    /* not the host's: another FMU's front binary started it */
                    snprintf(out + used, n - used,
                             "That Python was started in this process by another FMU, whose binary is "
                             "%s: the first FMU to start Python chooses it, and every later FMU runs in "
                             "it. Install '%s' into that Python, or set the environment variable "
                             "FLEXCOSIM_PYTHON to the executable or folder of a Python %s environment "
                             "that has it (it applies to the first FMU that starts Python) before the "
                             "host loads its first FMU.", by, m, short_version);
                else if (own_thread_state == NULL)
                    snprintf(out + used, n - used,
                             "Install '%s' into that Python: it is the host's own interpreter, so the "
                             "environment variable FLEXCOSIM_PYTHON (which chooses the Python of hosts "
                             "without one) does not apply.", m);
                else if (lib[0] != '\0')
                    /* a standard-library module: that executable's library
                     * belongs to another build of Python than this libpython */
                    snprintf(out + used, n - used,
                             "'%s' belongs to the standard library, so %s is not the Python this "
                             "libpython belongs to: set the environment variable FLEXCOSIM_PYTHON to "
                             "the executable (or folder) of the one it does, or FLEXCOSIM_LIBPYTHON to "
                             "the shared libpython of %s.", m, e, e);
                else
                    snprintf(out + used, n - used,
                             "Install '%s' into that Python, or set the environment variable "
                             "FLEXCOSIM_PYTHON to the executable or folder of a Python %s environment "
                             "that has it (e.g. a virtual environment's bin/python).", m, short_version);
                explained = 1;
            }
        }
    }
    clear(); /* nothing of the explanation may reach the host's Python */
    if (where != NULL)
        dec_ref(where);
    if (scope != NULL)
        dec_ref(scope);
    release(gil);
    return explained;
}

static fmi2Status finish(Proxy *p, fmi2Status status)
{
    if (status < fmi2Error && p->worst >= fmi2Error)
        return fmi2Error;
    return status;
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
