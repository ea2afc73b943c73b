/*
 * The Python runtime a portable FMU carries (`flexcosim build --portable`,
 * cosim/fmi/portable.py): the folder "python" beside the front binary holds
 *
 *     lib/libpython3.X.so.1.0   the building interpreter's shared library
 *     lib/lib*.so*              libraries the runtime's extension modules
 *                               need beyond the C runtime (libffi, ...)
 *     lib/python3X.zip          the pruned standard library (compiled)
 *     lib/python3.X/lib-dynload the standard library's extension modules
 *     lib/python3.X/site-packages  numpy and its numpy.libs
 *
 * In a host without Python, and unless the user chose a Python on purpose
 * (FLEXCOSIM_PYTHON or FLEXCOSIM_LIBPYTHON), the front binary loads that
 * libpython and starts it isolated from the machine: no user site, no
 * PYTHONPATH, PYTHONHOME or other PYTHON* variable, sys.path only the
 * runtime's folders, no bytecode written into the FMU's folder. A host
 * whose Python runs already (fmpy, a second FMU of ours) keeps its own.
 *
 * Included by fmu_python.h when FLEXCOSIM_PORTABLE is defined; the includer
 * included <Python.h> first (for PyConfig's layout only: every function is
 * looked up at run time, this library is linked to no libpython).
 * FLEXCOSIM_PYTHON_VERSION ("3.11") and FLEXCOSIM_STDLIB_ZIP ("python311.zip")
 * are defined by the compiler's command line.
 */
#ifndef FLEXCOSIM_FMU_PORTABLE_H
#define FLEXCOSIM_FMU_PORTABLE_H

#include <dirent.h>

/* Which interpreter runs this FMU's Python code, for the log: set when this
 * library loads or starts one, or found at the first instantiation. */
static char interpreter_note[PATH_MAX + 256];

/* Whether the user named a Python or libpython: the runtime then stays unused. */
static int python_chosen_on_purpose(void)
{
    const char *python = getenv("FLEXCOSIM_PYTHON"), *lib = getenv("FLEXCOSIM_LIBPYTHON");
    return (python != NULL && python[0] != '\0') || (lib != NULL && lib[0] != '\0');
}

/* The runtime folder beside this binary ("<binaries>/python"); 0 if unknown. */
static int runtime_folder(char *out, size_t n)
{
    Dl_info info;
    if (dladdr((void *)&runtime_folder, &info) == 0 || info.dli_fname == NULL)
        return 0;
    snprintf(out, n, "%s", info.dli_fname);
    char *slash = strrchr(out, '/');
    if (slash == NULL)
        return 0;
    snprintf(slash, n - (size_t)(slash - out), "/python");
    return 1;
}

/* The file name of the bundled libpython. */
#define BUNDLED_LIBPYTHON "libpython" FLEXCOSIM_PYTHON_VERSION ".so.1.0"

/* Open the runtime's libraries, the other ones first, by their full paths:
 * the loader then finds them by soname when an extension module needs one,
 * and searches no folder of the machine. 1, or 0 with core_error set. */
static int load_bundled_libpython(void)
{
    char dir[PATH_MAX], path[2 * PATH_MAX];
    if (!runtime_folder(dir, sizeof dir)) {
        snprintf(core_error, sizeof core_error, "cannot find the FMU binary's own path");
        return 0;
    }
    char lib[PATH_MAX + 8];
    snprintf(lib, sizeof lib, "%s/lib", dir);
    DIR *folder = opendir(lib);
    if (folder == NULL) {
        snprintf(core_error, sizeof core_error,
                 "this portable FMU lacks its Python runtime: no folder '%s' (the FMU was extracted "
                 "incompletely)", lib);
        return 0;
    }
    struct dirent *entry;
    while ((entry = readdir(folder)) != NULL) {
        const char *name = entry->d_name;
        if (strncmp(name, "lib", 3) != 0 || strstr(name, ".so") == NULL
            || strncmp(name, "libpython", 9) == 0)
            continue;
        snprintf(path, sizeof path, "%s/%s", lib, name);
        if (dlopen(path, RTLD_NOW | RTLD_GLOBAL | RTLD_NODELETE) == NULL) {
            snprintf(core_error, sizeof core_error, "cannot load the runtime's '%s': %s", path, dlerror());
            closedir(folder);
            return 0;
        }
    }
    closedir(folder);
    snprintf(path, sizeof path, "%s/" BUNDLED_LIBPYTHON, lib);
    /* NODELETE: as in make_python_global */
    if (dlopen(path, RTLD_NOW | RTLD_GLOBAL | RTLD_NODELETE) == NULL) {
        snprintf(core_error, sizeof core_error, "cannot load the FMU's own Python '%s': %s", path, dlerror());
        return 0;
    }
    return 1;
}

/* In a host whose Python runs already, that Python serves only if it is the
 * version the FMU's binary and numpy were built for. 1, or 0 with core_error
 * set. */
static int host_python_fits(void)
{
    char version[16];
    libpython_version(version, sizeof version);
    if (version[0] == '\0' || strcmp(version, FLEXCOSIM_PYTHON_VERSION) == 0)
        return 1;
    snprintf(core_error, sizeof core_error,
             "this FMU needs Python " FLEXCOSIM_PYTHON_VERSION ", but the host runs Python %s (%s): run it in "
             "a Python " FLEXCOSIM_PYTHON_VERSION " host or in a host without Python, where it starts its own",
             version, libpython_file());
    return 0;
}

/* The runtime's library folders, in sys.path order. */
static int runtime_paths(const char *dir, char paths[4][PATH_MAX + 64])
{
    snprintf(paths[0], PATH_MAX + 64, "%s/lib/" FLEXCOSIM_STDLIB_ZIP, dir);
    snprintf(paths[1], PATH_MAX + 64, "%s/lib/python" FLEXCOSIM_PYTHON_VERSION, dir);
    snprintf(paths[2], PATH_MAX + 64, "%s/lib/python" FLEXCOSIM_PYTHON_VERSION "/lib-dynload", dir);
    snprintf(paths[3], PATH_MAX + 64, "%s/lib/python" FLEXCOSIM_PYTHON_VERSION "/site-packages", dir);
    return 4;
}

/* Start the bundled interpreter, isolated (see the top of this file). 1, or
 * 0 with core_error set. */
static int start_bundled_python(void)
{
    typedef void (*init_config_t)(PyConfig *);
    typedef PyStatus (*set_string_t)(PyConfig *, wchar_t **, const char *);
    typedef PyStatus (*append_t)(PyWideStringList *, const wchar_t *);
    typedef PyStatus (*from_config_t)(const PyConfig *);
    typedef int (*exception_t)(PyStatus);
    typedef wchar_t *(*decode_t)(const char *, size_t *);
    typedef void (*free_t)(void *);
    init_config_t init_isolated = (init_config_t)dlsym(RTLD_DEFAULT, "PyConfig_InitIsolatedConfig");
    init_config_t clear = (init_config_t)dlsym(RTLD_DEFAULT, "PyConfig_Clear");
    set_string_t set_string = (set_string_t)dlsym(RTLD_DEFAULT, "PyConfig_SetBytesString");
    append_t append = (append_t)dlsym(RTLD_DEFAULT, "PyWideStringList_Append");
    from_config_t from_config = (from_config_t)dlsym(RTLD_DEFAULT, "Py_InitializeFromConfig");
    exception_t failed = (exception_t)dlsym(RTLD_DEFAULT, "PyStatus_Exception");
    decode_t decode = (decode_t)dlsym(RTLD_DEFAULT, "Py_DecodeLocale");
    free_t mem_free = (free_t)dlsym(RTLD_DEFAULT, "PyMem_RawFree");
    if (!init_isolated || !clear || !set_string || !append || !from_config || !failed || !decode || !mem_free) {
        snprintf(core_error, sizeof core_error, "the FMU's libpython lacks the PyConfig functions");
        return 0;
    }
    char dir[PATH_MAX], paths[4][PATH_MAX + 64];
    if (!runtime_folder(dir, sizeof dir)) {
        snprintf(core_error, sizeof core_error, "cannot find the FMU binary's own path");
        return 0;
    }
    PyConfig config;
    init_isolated(&config); /* isolated, no environment, no user site, no signal handlers */
    config.site_import = 0;       /* sys.path is complete without site's additions */
    config.write_bytecode = 0;    /* the FMU's folder may be read-only or shared */
    config.pathconfig_warnings = 0;
    config.module_search_paths_set = 1;
    PyStatus status = set_string(&config, &config.home, dir);
    /* a path, not a name: a bare name would send the interpreter searching PATH for the
     * machine's python3.X to call its sys.executable */
    char program[PATH_MAX + 32];
    snprintf(program, sizeof program, "%s/bin/python" FLEXCOSIM_PYTHON_VERSION, dir);
    if (!failed(status))
        status = set_string(&config, &config.program_name, program);
    int n = runtime_paths(dir, paths);
    for (int i = 0; i < n && !failed(status); i++) {
        wchar_t *wide = decode(paths[i], NULL);
        if (wide == NULL) {
            snprintf(core_error, sizeof core_error, "cannot decode the path '%s'", paths[i]);
            clear(&config);
            return 0;
        }
        status = append(&config.module_search_paths, wide);
        mem_free(wide);
    }
    if (!failed(status))
        status = from_config(&config);
    clear(&config);
    if (failed(status)) {
        snprintf(core_error, sizeof core_error, "the FMU's own Python (%s) did not start: %s%s%s", dir,
                 status.func != NULL ? status.func : "", status.func != NULL ? ": " : "",
                 status.err_msg != NULL ? status.err_msg : "(no reason given)");
        return 0;
    }
    snprintf(interpreter_note, sizeof interpreter_note,
             "Python " FLEXCOSIM_PYTHON_VERSION " bundled with this FMU (%s), started isolated from the machine",
             dir);
    return 1;
}

#endif /* FLEXCOSIM_FMU_PORTABLE_H */
