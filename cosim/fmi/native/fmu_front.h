/*
 * What the two front binaries (fmu_proxy.c for FMI 2.0, fmu3_proxy.c for
 * FMI 3.0) do alike, whatever the FMI version: load the pythonfmu core
 * privately while instances exist, in an interpreter fmu_python.h made ready,
 * and empty its global at the right time; keep the instances (the host's
 * messages held while instantiating, the worst status logged during a call,
 * so that a call during which an error was logged returns Error); forward a
 * call to the core; hand the Python side's direct calls their messages.
 * Included once by each front binary, after fmu_python.h; every name is
 * static, so the two binaries share no state.
 *
 * Before the include, the includer defines
 *   Status, STATUS_OK, STATUS_ERROR and STATUS_LAST (its version's fmi2Status
 *       or fmi3Status, OK and Error, and the last status a call may return);
 *   FMI_PREFIX ("fmi2" or "fmi3") and CORE_SUFFIX, the end of the core's file
 *       name that replaces ".so" in the front binary's ("_pythonfmu.so");
 *   Core, the core's functions, named after the FMI functions without
 *       FMI_PREFIX, and `finalize` (pythonfmu's finalizePythonInterpreter);
 *   Window, the value window shared with the Python side (`values`, NULL
 *       when there is none; `control`; the direct calls `step` and `refresh`);
 *   Host, what the host gave for its logger;
 * and, after it, the two functions declared below: resolve_core and to_host.
 */
#ifndef FLEXCOSIM_FMU_FRONT_H
#define FLEXCOSIM_FMU_FRONT_H

/* The control words of the value window, and its flags per value reference
 * (the Python side numbers them the same). */
enum { WINDOW_ON, WINDOW_INPUTS_PENDING, WINDOW_OUTPUTS_VALID };
enum { FAST_SET = 1, FAST_GET = 2 };

/* ------------------------------------------------------------------ core */

static Core core;

/* Fill `core` from the core's library `handle` (its file `path`); 1 when it
 * has what the front binary cannot do without, else 0 with core_error set. */
static int resolve_core(void *handle, const char *path);

/* pythonfmu's binary keeps its interpreter guard in a global shared_ptr that
 * two things release at process exit: the C++ exit handler of the global and
 * the library's finaliser (finalizePythonInterpreter). The handler runs first
 * and leaves the pointer behind, so the finaliser drops a freed control block
 * a second time: heap corruption at exit, in every process that loaded such
 * an FMU (dlclose cannot unload the library earlier: it has STB_GNU_UNIQUE
 * symbols). Calling the finaliser when the last instance is freed empties the
 * global, after which both exit-time releases do nothing. pythonfmu3's binary
 * does the same. */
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

/* Load the core, the pythonfmu binary beside this one; 1 on success, else 0
 * with core_error set. */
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
    /* <dir>/<id>.so -> <dir>/<id>CORE_SUFFIX */
    size_t n = strlen(info.dli_fname);
    if (n < 3 || n + 16 >= sizeof path || strcmp(info.dli_fname + n - 3, ".so") != 0) {
        snprintf(core_error, sizeof core_error, "unexpected FMU binary name '%s'", info.dli_fname);
        return 0;
    }
    memcpy(path, info.dli_fname, n - 3);
    strcpy(path + n - 3, CORE_SUFFIX);
    void *h = dlopen(path, RTLD_NOW | RTLD_LOCAL);
    if (h == NULL) {
        snprintf(core_error, sizeof core_error, "cannot load '%s': %s", path, dlerror());
        return 0;
    }
    if (!resolve_core(h, path)) {
        dlclose(h);
        memset(&core, 0, sizeof core);
        return 0;
    }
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

/* One more instance uses the core; 0 (core_error set) if it cannot load. */
static int acquire_core(void)
{
    pthread_mutex_lock(&core_lock);
    int ok = core_users > 0 || load_core();
    if (ok)
        core_users++;
    pthread_mutex_unlock(&core_lock);
    return ok;
}

/* One instance fewer; the last one empties the core's global and unloads it,
 * unless the process is exiting: note_exit ran the finaliser then, its global
 * may be destroyed by now, and nothing needs unloading before the end. */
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

/* A message of the core's, kept while instantiating. */
typedef struct Held {
    struct Held *next;
    Status status;
    char *category, *message; /* NULL as the core sent them */
} Held;

typedef struct {
    void *inner;          /* the core's instance */
    Window window;
    Host host;
    char *instance_name;
    int logging_on;
    Status worst;         /* the worst status logged during the current call */
    /* During the instantiation the core's messages wait here, so that a
     * failure we can explain replaces them with one message. */
    int holding;
    Held *held, **held_end;
    /* repr() of the list of sys.path entries the instantiation added (see
     * path_length), taken out again when the instance is freed; NULL if none
     * could be noted */
    char *path_added;
} Proxy;

/* Pass a message of `p` to the host's logger (the core's instance name
 * `instance`, for an FMI 2.0 host), never with a NULL category or text. */
static void to_host(Proxy *p, const char *instance, Status status, const char *category, const char *message);

static void log_error(Proxy *p, const char *message)
{
    to_host(p, p->instance_name, STATUS_ERROR, "logStatusError", message);
}

/* The instance whose call into the core is running on this thread: the one a
 * Python-side window attach or direct-call registration belongs to. */
static __thread Proxy *calling = NULL;

/* A new instance named `name`, without a core instance yet; NULL without memory. */
static Proxy *new_proxy(const char *name, int logging_on)
{
    Proxy *p = calloc(1, sizeof *p);
    if (p == NULL)
        return NULL;
    p->instance_name = strdup(name != NULL ? name : "");
    if (p->instance_name == NULL) {
        free(p);
        return NULL;
    }
    p->logging_on = logging_on;
    p->held_end = &p->held;
    return p;
}

static void drop_proxy(Proxy *p)
{
    free(p->path_added);
    free(p->instance_name);
    free(p);
}

/* ----------------------------------------------------------- sys.path */

/* pythonfmu's constructor puts the FMU's resources folder at the front of
 * sys.path on every instantiation and never takes it out (pythonfmu3's does
 * too, and so does fmu3_proxy.c's import check, once per folder): a process
 * that makes and frees instances grew sys.path by an entry per instance, and
 * kept an importer for every folder, long after the folder was deleted (about
 * 3 kB per instance in a host that reuses one extraction, more in one that
 * extracts the FMU anew each time). So the length of sys.path is read before
 * an instantiation (path_length), the entries of this FMU's resources folder
 * that came in front of it are noted after it (note_path_added), and those are
 * taken out when the instance is freed (take_path_out): every entry lives as
 * long as the instance that added it, and the FMU's lazy imports still find
 * its folder while any of its instances is alive. */
static const char PATH_LENGTH_PY[] = "import sys\nn = str(len(sys.path))\n";

/* The first line is a format: the length of sys.path before the instantiation. */
static const char NOTE_ADDED_PY[] =
    "before = %ld\n"
    "import os, sys, urllib.parse\n"
    "folder = location\n"
    "if folder.startswith('file:'):\n"
    "    folder = urllib.parse.unquote(urllib.parse.urlparse(folder).path)\n"
    "folder = os.path.normpath(folder)\n"
    "front = sys.path[:max(len(sys.path) - before, 0)]\n"
    "added = repr([e for e in front if isinstance(e, str) and os.path.normpath(e) == folder])\n";

/* Run with `location` the repr() that NOTE_ADDED_PY left. */
static const char TAKE_OUT_PY[] =
    "import ast, sys\n"
    "for entry in ast.literal_eval(location):\n"
    "    if entry in sys.path:\n"
    "        sys.path.remove(entry)\n"
    "    if entry not in sys.path:\n"
    "        sys.path_importer_cache.pop(entry, None)\n";

static int read_length(const PyRunApi *py, void *scope, void *context)
{
    void *n = py->get_item(scope, "n");
    const char *text = n != NULL ? py->as_utf8(n) : NULL;
    if (text == NULL)
        return 0;
    *(long *)context = strtol(text, NULL, 10);
    return 1;
}

static int read_added(const PyRunApi *py, void *scope, void *context)
{
    void *added = py->get_item(scope, "added");
    const char *text = added != NULL ? py->as_utf8(added) : NULL;
    if (text == NULL)
        return 0;
    *(char **)context = strdup(text);
    return *(char **)context != NULL;
}

static int read_nothing(const PyRunApi *py, void *scope, void *context)
{
    (void)py, (void)scope, (void)context;
    return 1;
}

/* The length of sys.path now; -1 if it cannot be read. */
static long path_length(void)
{
    PyRunApi py;
    long n = -1;
    if (!py_run_api(&py) || !run_in_scope(&py, PATH_LENGTH_PY, "", read_length, &n))
        return -1;
    return n;
}

/* Note in `p` the entries of its resources folder (`location`, a URI or a
 * path) that came in front of sys.path since it was `before` long. */
static void note_path_added(Proxy *p, const char *location, long before)
{
    PyRunApi py;
    char code[sizeof NOTE_ADDED_PY + 32];
    if (before < 0 || location == NULL || !py_run_api(&py))
        return;
    snprintf(code, sizeof code, NOTE_ADDED_PY, before);
    run_in_scope(&py, code, location, read_added, &p->path_added);
}

/* Take out of sys.path what the instantiation of `p` put in. */
static void take_path_out(Proxy *p)
{
    PyRunApi py;
    if (p->path_added == NULL || !py_run_api(&py))
        return;
    run_in_scope(&py, TAKE_OUT_PY, p->path_added, read_nothing, NULL);
}

static void hold(Proxy *p, Status status, const char *category, const char *message)
{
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
        to_host(p, p->instance_name, status, category, message);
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
            to_host(p, p->instance_name, h->status, h->category, h->message);
        free(h->category);
        free(h->message);
        free(h);
        h = next;
    }
    p->held = NULL;
    p->held_end = &p->held;
    p->holding = 0;
}

/* A message the core or a direct call logged for `p`: error messages always
 * reach the host, other messages only when the host switched logging on. */
static void note_message(Proxy *p, const char *instance, Status status, const char *category, const char *message)
{
    if (p == NULL)
        return;
    if (status > p->worst)
        p->worst = status;
    if (!p->logging_on && status < STATUS_ERROR)
        return;
    if (p->holding)
        hold(p, status, category, message); /* the instance is p's: the core makes it */
    else
        to_host(p, instance != NULL ? instance : p->instance_name, status, category, message);
}

/* A call's status, Error when an error was logged during it. */
static Status finish(const Proxy *p, Status status)
{
    return status < STATUS_ERROR && p->worst >= STATUS_ERROR ? STATUS_ERROR : status;
}

/* After the core's instantiation of `p` (its resources at `location`): p, or
 * NULL with p freed if the core made no instance. pythonfmu reports a missing
 * module as a Python traceback in a Fatal message; say instead what is
 * missing where and what to do. */
static Proxy *instantiated(Proxy *p, const char *location, long path_before)
{
    if (p->inner == NULL) {
        char why[2 * PATH_MAX + 1024];
        int explained = explain_failed_instantiation(location, why, sizeof why);
        release_held(p, !explained);
        if (explained)
            log_error(p, why);
        drop_proxy(p);
        release_core();
        return NULL;
    }
    release_held(p, 1);
    note_path_added(p, location, path_before);
#ifdef FLEXCOSIM_PORTABLE
    if (p->logging_on) /* after the core's messages: it has made the instance by now */
        to_host(p, p->instance_name, STATUS_OK, "logAll", which_interpreter());
#endif
    return p;
}

static void free_instance(Proxy *p)
{
    if (p == NULL || core.FreeInstance == NULL)
        return;
    memset(&p->window, 0, sizeof p->window); /* its memory goes with the Python object */
    /* At exit, after the host's Python was finalised, the core would call
     * into a dead interpreter; the process is ending, so leave it be. */
    if (!process_exiting || python_alive()) {
        core.FreeInstance(p->inner);
        take_path_out(p);
    }
    drop_proxy(p);
    release_core();
}

/* The categories are not looked at: every message the host may see is passed on. */
static Status set_debug_logging(Proxy *p, int logging_on)
{
    if (p == NULL)
        return STATUS_ERROR;
    p->logging_on = logging_on;
    return STATUS_OK;
}

/* Forward a call whose first argument is `instance` to the core's `Name`
 * with the arguments `args`; an error logged during it makes it fail with
 * Error. */
#define FORWARD(Name, args)                                                                     \
    Proxy *p = (Proxy *)instance;                                                               \
    if (p == NULL)                                                                              \
        return STATUS_ERROR;                                                                    \
    if (core.Name == NULL) {                                                                    \
        log_error(p, "this FMU's binary does not provide " FMI_PREFIX #Name);                   \
        return STATUS_ERROR;                                                                    \
    }                                                                                           \
    p->worst = STATUS_OK;                                                                       \
    Proxy *outer = calling;                                                                     \
    calling = p;                                                                                \
    Status status = core.Name args;                                                             \
    calling = outer;                                                                            \
    return finish(p, status);

/* ---------------------------------------------------------- direct calls */

/* One of the Python side's direct functions (fmu_python.h), with (t, h) for
 * `step`; its status, with an error logged during the call making it Error. */
static Status call_python(Proxy *p, void *function, const char *name, int timed, double t, double h)
{
    p->worst = STATUS_OK;
    long status = py_call_status(function, timed, t, h);
    if (status < STATUS_OK || status > STATUS_LAST) {
        char text[128];
        snprintf(text, sizeof text, "%s: internal error: the FMU's Python function failed", name);
        log_error(p, text);
        return STATUS_ERROR;
    }
    return finish(p, (Status)status);
}

/* The two functions the Python side of an instance calls to hand over its
 * direct calls. `registration(step, refresh)` is called with the functions
 * (kept alive by the Python object, which outlives the window) while the
 * instance's call into the core runs (`calling`, set while the Python object
 * is made); the instance keeps them in its window. It returns the handle the
 * functions' messages go to, NULL if every call keeps going through the core.
 * `log(handle, status, category, message)` passes on a message the Python
 * side logged during a direct call. */
#define FLEXCOSIM_DIRECT_CALLS(registration, log)                                            \
    EXPORT void *registration(void *step, void *refresh)                                     \
    {                                                                                        \
        Proxy *p = calling;                                                                  \
        if (p == NULL || p->window.values == NULL || step == NULL || refresh == NULL         \
            || !py_call_api())                                                               \
            return NULL;                                                                     \
        p->window.step = step;                                                               \
        p->window.refresh = refresh;                                                         \
        return p;                                                                            \
    }                                                                                        \
    EXPORT void log(void *handle, int status, const char *category, const char *message)     \
    {                                                                                        \
        note_message((Proxy *)handle, NULL, (Status)status, category, message);              \
    }

#endif /* FLEXCOSIM_FMU_FRONT_H */
