/*
 * Python for the project's front binaries (fmu_proxy.c for FMI 2.0,
 * fmu3_proxy.c for FMI 3.0): make libpython's symbols global, start the
 * interpreter in a host without one (named after the Python that built the
 * FMU, or FLEXCOSIM_PYTHON), and explain an instantiation that fails because
 * the FMU's Python code cannot import a module. Included once by each front
 * binary (before fmu_front.h); every name is static, so the two binaries
 * share no state.
 *
 * Before the include, the includer defines nothing; it includes
 * fmu_system.h (the C headers this file uses, and Python.h in a portable
 * FMU's binary).
 */
#ifndef FLEXCOSIM_FMU_PYTHON_H
#define FLEXCOSIM_FMU_PYTHON_H

#ifndef FLEXCOSIM_LIBPYTHON_SONAME
#define FLEXCOSIM_LIBPYTHON_SONAME ""
#endif
#ifndef FLEXCOSIM_LIBPYTHON_PATH
#define FLEXCOSIM_LIBPYTHON_PATH ""
#endif
#ifndef FLEXCOSIM_PYTHON_EXECUTABLE
#define FLEXCOSIM_PYTHON_EXECUTABLE ""
#endif

typedef void PyThreadStateLike; /* only ever held, never looked into */

static char core_error[PATH_MAX + 512];
/* The interpreter this library started in a host without Python; never
 * finalised, so no FMU can pull it away from another. */
static PyThreadStateLike *own_thread_state = NULL;
/* The attribute of `sys` that names the FMU binary which started Python. */
#define STARTER_ATTRIBUTE "_flexcosim_python_started_by"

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

#ifdef FLEXCOSIM_PORTABLE
#include "fmu_portable.h"
#endif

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
#ifdef FLEXCOSIM_PORTABLE
    if (!python_chosen_on_purpose()) {
        if (!start_bundled_python())
            return 0;
    } else
#endif
    {
        if (!name_the_program())
            return 0;
        initialize_ex(0); /* 0: leave the host's signal handlers alone */
    }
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
 * another installation of the same version). A portable FMU's binary takes
 * the host's Python only if it is the version the FMU was built for, and
 * otherwise the libpython it carries unless FLEXCOSIM_LIBPYTHON names one. */
static int make_python_global(void)
{
#ifdef FLEXCOSIM_PORTABLE
    if (python_is_global())
        return host_python_fits();
    /* the bundled libpython serves FLEXCOSIM_PYTHON too (same version) */
    const char *chosen_lib = getenv("FLEXCOSIM_LIBPYTHON");
    if (chosen_lib == NULL || chosen_lib[0] == '\0')
        return load_bundled_libpython();
#else
    if (python_is_global())
        return 1;
#endif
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

/* Whether an interpreter runs that the core may still call into: at exit a
 * Python host has already finalised its own. */
static int python_alive(void)
{
    typedef int (*is_init_t)(void);
    is_init_t is_initialized = (is_init_t)dlsym(RTLD_DEFAULT, "Py_IsInitialized");
    return is_initialized != NULL && is_initialized();
}

/* The Python C API functions that run a snippet of Python in a scratch dict
 * (explaining or checking the FMU module's import), looked up at run time:
 * this library is linked to no libpython. */
typedef struct {
    int (*ensure)(void);
    void (*release)(int);
    void *(*new_dict)(void);
    void *(*from_string)(const char *);
    int (*set_item)(void *, const char *, void *);
    void *(*get_item)(void *, const char *);
    void *(*run)(const char *, int, void *, void *);
    const char *(*as_utf8)(void *);
    void (*dec_ref)(void *);
    void (*clear)(void);
} PyRunApi;

/* Fill `api`; 1 when libpython has every one of them. */
static int py_run_api(PyRunApi *api)
{
    *(void **)&api->ensure = dlsym(RTLD_DEFAULT, "PyGILState_Ensure");
    *(void **)&api->release = dlsym(RTLD_DEFAULT, "PyGILState_Release");
    *(void **)&api->new_dict = dlsym(RTLD_DEFAULT, "PyDict_New");
    *(void **)&api->from_string = dlsym(RTLD_DEFAULT, "PyUnicode_FromString");
    *(void **)&api->set_item = dlsym(RTLD_DEFAULT, "PyDict_SetItemString");
    *(void **)&api->get_item = dlsym(RTLD_DEFAULT, "PyDict_GetItemString");
    *(void **)&api->run = dlsym(RTLD_DEFAULT, "PyRun_String");
    *(void **)&api->as_utf8 = dlsym(RTLD_DEFAULT, "PyUnicode_AsUTF8");
    *(void **)&api->dec_ref = dlsym(RTLD_DEFAULT, "Py_DecRef");
    *(void **)&api->clear = dlsym(RTLD_DEFAULT, "PyErr_Clear");
    return api->ensure != NULL && api->release != NULL && api->new_dict != NULL && api->from_string != NULL
           && api->set_item != NULL && api->get_item != NULL && api->run != NULL && api->as_utf8 != NULL
           && api->dec_ref != NULL && api->clear != NULL;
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

/* What reads the scratch dict `scope` after a snippet ran in it, with the
 * GIL held; its result is run_in_scope's. */
typedef int (*ScopeReader)(const PyRunApi *py, void *scope, void *context);

/* Run `code` in a scratch dict holding `location` (a str), then `read` it;
 * 0 without running `read` if the snippet could not run. Nothing of it may
 * reach the host's Python: the error indicator is cleared. */
static int run_in_scope(const PyRunApi *py, const char *code, const char *location, ScopeReader read,
                        void *context)
{
    const int file_input = 257; /* Py_file_input */
    int result = 0;
    int gil = py->ensure();
    void *scope = py->new_dict();
    void *where = py->from_string(location);
    if (scope != NULL && where != NULL && py->set_item(scope, "location", where) == 0) {
        void *done = py->run(code, file_input, scope, scope);
        if (done != NULL) {
            py->dec_ref(done);
            result = read(py, scope, context);
        }
    }
    py->clear();
    if (where != NULL)
        py->dec_ref(where);
    if (scope != NULL)
        py->dec_ref(scope);
    py->release(gil);
    return result;
}

typedef struct {
    char *out;
    size_t n;
} Text;

/* The message of explain_failed_instantiation, from what EXPLAIN_PY left in
 * `scope`; 0 if the reason is not a module the FMU cannot import. */
static int explain_from(const PyRunApi *py, void *scope, void *context)
{
    char *out = ((Text *)context)->out;
    size_t n = ((Text *)context)->n;
    void *missing = py->get_item(scope, "missing"), *stdlib = py->get_item(scope, "stdlib"),
         *exe = py->get_item(scope, "executable"), *version = py->get_item(scope, "version"),
         *starter = py->get_item(scope, "starter");
    const char *m = missing != NULL ? py->as_utf8(missing) : NULL;
    const char *lib = stdlib != NULL ? py->as_utf8(stdlib) : NULL;
    const char *e = exe != NULL ? py->as_utf8(exe) : NULL;
    const char *v = version != NULL ? py->as_utf8(version) : NULL;
    const char *by = starter != NULL ? py->as_utf8(starter) : NULL;
    if (m == NULL || m[0] == '\0' || lib == NULL || e == NULL || v == NULL || by == NULL)
        return 0;
    char short_version[16];
    libpython_version(short_version, sizeof short_version);
    int len = snprintf(out, n,
                       "cannot instantiate: this FMU's Python code imports the module '%s', "
                       "which Python %s (executable %s, libpython %s) does not have. ",
                       m, v, e, libpython_file());
    size_t used = len < 0 ? 0 : (size_t)len < n ? (size_t)len : n - 1;
#ifdef FLEXCOSIM_PORTABLE
    if (own_thread_state != NULL && interpreter_note[0] != '\0') {
        /* the FMU's own runtime: what it lacks, only a new build can add */
        snprintf(out + used, n - used,
                 "That Python is the one this portable FMU carries, and '%s' is missing from it: build the FMU "
                 "again (flexcosim build --portable), or set FLEXCOSIM_PYTHON to a Python %s environment that "
                 "has it.", m, short_version);
        return 1;
    }
#endif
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
    return 1;
}

/* After the core failed to make an instance: if the reason is a module the
 * FMU's Python code cannot import in this interpreter, write into `out` one
 * message that names it, the interpreter and the way to choose another, and
 * return 1; else return 0 (the core's own messages then stand). */
static int explain_failed_instantiation(const char *location, char *out, size_t n)
{
    PyRunApi py;
    Text text = {out, n};
    if (location == NULL || !py_run_api(&py))
        return 0;
    return run_in_scope(&py, EXPLAIN_PY, location, explain_from, &text);
}

/* Direct calls: a Python function the FMU's Python side handed to the front
 * binary (its doStep, say) called from C, past pythonfmu's C++ path around a
 * call (a method looked up by name, the result's attributes by name, its log
 * queue fetched by another call). The Python C API functions they need are
 * found once. */
typedef struct {
    int (*ensure)(void);
    void (*release)(int);
    void *(*call)(void *callable, const char *format, ...);
    long (*as_long)(void *);
    void (*dec_ref)(void *);
    void *(*occurred)(void);
    void (*clear)(void);
    int (*matches)(void *);
    void **keyboard_interrupt;
    void (*set_interrupt)(void);
    void *(*frame)(void);
    int ready;
} PyCallApi;

static PyCallApi py_call;

/* 1 when libpython has every function of a direct call. */
static int py_call_api(void)
{
    if (!py_call.ready) {
        *(void **)&py_call.ensure = dlsym(RTLD_DEFAULT, "PyGILState_Ensure");
        *(void **)&py_call.release = dlsym(RTLD_DEFAULT, "PyGILState_Release");
        *(void **)&py_call.call = dlsym(RTLD_DEFAULT, "PyObject_CallFunction");
        *(void **)&py_call.as_long = dlsym(RTLD_DEFAULT, "PyLong_AsLong");
        *(void **)&py_call.dec_ref = dlsym(RTLD_DEFAULT, "Py_DecRef");
        *(void **)&py_call.occurred = dlsym(RTLD_DEFAULT, "PyErr_Occurred");
        *(void **)&py_call.clear = dlsym(RTLD_DEFAULT, "PyErr_Clear");
        *(void **)&py_call.matches = dlsym(RTLD_DEFAULT, "PyErr_ExceptionMatches");
        py_call.keyboard_interrupt = (void **)dlsym(RTLD_DEFAULT, "PyExc_KeyboardInterrupt");
        *(void **)&py_call.set_interrupt = dlsym(RTLD_DEFAULT, "PyErr_SetInterrupt");
        *(void **)&py_call.frame = dlsym(RTLD_DEFAULT, "PyEval_GetFrame");
        py_call.ready = py_call.ensure && py_call.release && py_call.call && py_call.as_long
                        && py_call.dec_ref && py_call.occurred && py_call.clear && py_call.matches
                        && py_call.keyboard_interrupt && py_call.set_interrupt && py_call.frame ? 1 : -1;
    }
    return py_call.ready == 1;
}

/* Call `function` (a borrowed PyObject *) with the doubles (t, h) if `timed`,
 * else with no argument: the int it returns, or -1 if it raised or returned
 * something else (the Python error is cleared).
 *
 * A KeyboardInterrupt is a host's Ctrl-C that Python noticed as the call
 * began (inside it, the Python side finishes the call itself and hands the
 * interrupt on): the call is made again, and when a Python host called us
 * (a Python frame is below) the interrupt is requested again, so that the
 * host's own code raises it once this call has returned. A second one, or one
 * with no Python host, fails the call. */
static long py_call_status(void *function, int timed, double t, double h)
{
    int gil = py_call.ensure();
    int interrupted = 0;
    long status;
    for (;;) {
        void *result = timed ? py_call.call(function, "dd", t, h) : py_call.call(function, NULL);
        status = result != NULL ? py_call.as_long(result) : -1;
        if (result == NULL || py_call.occurred() != NULL) {
            int again = !interrupted && py_call.matches(*py_call.keyboard_interrupt) && py_call.frame() != NULL;
            py_call.clear();
            status = -1;
            if (result != NULL)
                py_call.dec_ref(result);
            if (again) {
                interrupted = 1;
                continue;
            }
            break;
        }
        py_call.dec_ref(result);
        break;
    }
    if (interrupted)
        py_call.set_interrupt();
    py_call.release(gil);
    return status;
}

#ifdef FLEXCOSIM_PORTABLE
/* Python run by which_interpreter: `note`, which interpreter serves the FMU
 * when this library did not start it. */
static const char NOTE_PY[] =
    "import sys\n"
    "by = str(getattr(sys, '" STARTER_ATTRIBUTE "', ''))\n"
    "where = sys.executable or sys.prefix\n"
    "note = ('Python %d.%d.%d (%s), started in this process by the FMU binary %s' % (sys.version_info[:3] + (where, by))\n"
    "        if by else 'Python %d.%d.%d of the host (%s)' % (sys.version_info[:3] + (where,)))\n";

static int read_note(const PyRunApi *py, void *scope, void *context)
{
    (void)context;
    void *note = py->get_item(scope, "note");
    const char *text = note != NULL ? py->as_utf8(note) : NULL;
    if (text == NULL)
        return 0;
    snprintf(interpreter_note, sizeof interpreter_note, "%s", text);
    return 1;
}

/* The log line saying which interpreter runs the FMU (found once). */
static const char *which_interpreter(void)
{
    PyRunApi py;
    if (interpreter_note[0] == '\0' && py_run_api(&py))
        run_in_scope(&py, NOTE_PY, "", read_note, NULL);
    return interpreter_note[0] != '\0' ? interpreter_note : "Python of unknown origin";
}
#endif

#endif /* FLEXCOSIM_FMU_PYTHON_H */
