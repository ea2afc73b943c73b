/*
 * What the project's small C hosts share (fmi2_runner.c and fmi3_runner.c,
 * which `flexcosim check` runs FMUs in, and the tests' fmi2_host.c): where an
 * unzipped FMU keeps its binary and resources, loading the binary and looking
 * up its functions, and the runners' command line and rows. Included after
 * the version's fmi2Functions.h or fmi3Functions.h; it needs neither.
 */
#ifndef FLEXCOSIM_FMI_HOST_H
#define FLEXCOSIM_FMI_HOST_H

#include <dlfcn.h>
#include <stdio.h>
#include <stdlib.h>

/* The binary of the model identifier (second %s) in an unzipped FMU (first
 * %s) on this platform, and the resources as the version's instantiation
 * wants them (FMI 2.0: a file URI; FMI 3.0: a path ending in '/'). */
#define FMI2_BINARY "%s/binaries/linux64/%s.so"
#define FMI3_BINARY "%s/binaries/x86_64-linux/%s.so"
#define FMI2_RESOURCES "file://%s/resources"
#define FMI3_RESOURCES "%s/resources/"

/* An unzipped FMU's binary, loaded. */
typedef struct {
    char binary[8192];    /* its file */
    char resources[8192]; /* the FMU's resources, for the instantiation */
    void *lib;
} Binary;

/* Load the binary of the unzipped FMU `fmu` for the model identifier `id`,
 * with the version's BINARY and RESOURCES formats; 0 with the reason on
 * stderr. */
static inline int open_binary(Binary *b, const char *binary_format, const char *resources_format,
                              const char *fmu, const char *id)
{
    snprintf(b->binary, sizeof b->binary, binary_format, fmu, id);
    snprintf(b->resources, sizeof b->resources, resources_format, fmu);
    b->lib = dlopen(b->binary, RTLD_NOW | RTLD_LOCAL);
    if (b->lib == NULL)
        fprintf(stderr, "cannot load %s: %s\n", b->binary, dlerror());
    return b->lib != NULL;
}

/* Inside main: the function `name` of the Binary `fmu` as a local of that
 * name, or exit status 2. */
#define SYMBOL(type, name)                                                                      \
    type *name = (type *)dlsym(fmu.lib, #name);                                                 \
    if (name == NULL) {                                                                         \
        fprintf(stderr, "%s does not export %s\n", fmu.binary, #name);                          \
        return 2;                                                                               \
    }

/* The FMI 2.0 calls every host here makes, after "fmi2", and SYMBOL of one. */
#define FMI2_HOST_CALLS(X)                                                                      \
    X(Instantiate) X(SetupExperiment) X(EnterInitializationMode) X(ExitInitializationMode)      \
    X(DoStep) X(Terminate) X(FreeInstance)
#define FMI2_SYMBOL(Name) SYMBOL(fmi2##Name##TYPE, fmi2##Name)

#ifdef fmi2Functions_h
/* The instantiation of the FMI 2.0 hosts here: "instance", Co-Simulation,
 * not visible, logging on or off (off: only errors reach `logger`). */
static inline fmi2Component instantiate2_logging(fmi2InstantiateTYPE *instantiate, const char *guid,
                                                 const char *resources, fmi2CallbackLogger logger, int logging_on)
{
    /* the callbacks must outlive the instance */
    static fmi2CallbackFunctions callbacks;
    callbacks = (fmi2CallbackFunctions){logger, calloc, free, NULL, NULL};
    return instantiate("instance", fmi2CoSimulation, guid, resources, &callbacks, fmi2False,
                       logging_on ? fmi2True : fmi2False);
}

/* instantiate2_logging with logging off. */
static inline fmi2Component instantiate2(fmi2InstantiateTYPE *instantiate, const char *guid, const char *resources,
                                         fmi2CallbackLogger logger)
{
    return instantiate2_logging(instantiate, guid, resources, logger, 0);
}
#endif

/* Inside a runner's main: the call `expr` of the FMI function `name`, or
 * exit status 1 when it returns Error or worse (fmi2Error and fmi3Error are
 * both 3). */
#define CALL(name, expr)                                                                        \
    if ((int)(expr) >= 3) {                                                                     \
        fprintf(stderr, "%s failed\n", name);                                                   \
        return 1;                                                                               \
    }

/* A runner's START STEP_SIZE STEPS (`args`, three of them); 0 with the
 * reason on stderr when they are unusable. */
static inline int read_steps(char **args, double *t0, double *h, long *steps)
{
    char *end_start, *end_step;
    *t0 = strtod(args[0], &end_start);
    *h = strtod(args[1], &end_step);
    *steps = strtol(args[2], NULL, 10);
    if (*end_start != '\0' || *end_step != '\0' || !(*h > 0) || *steps < 0) {
        fprintf(stderr, "bad START '%s', STEP_SIZE '%s' or STEPS '%s'\n", args[0], args[1], args[2]);
        return 0;
    }
    return 1;
}

/* One row of a runner's output: tab-separated, 17 significant digits (every
 * double read back exactly). */
static inline void print_row(const double *values, size_t n)
{
    for (size_t i = 0; i < n; i++)
        printf(i + 1 < n ? "%.17g\t" : "%.17g\n", values[i]);
}

#endif /* FLEXCOSIM_FMI_HOST_H */
