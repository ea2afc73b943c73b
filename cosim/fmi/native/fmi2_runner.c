/*
 * The smallest FMI 2.0 Co-Simulation host: C only, no Python, no libraries
 * beyond libc and libdl. `flexcosim check` compiles it and runs an FMU in it
 * (cosim/tools/hosts.py), as an embedded or C++ host would.
 *
 *     fmi2_runner UNZIPPED_FMU MODEL_IDENTIFIER GUID START STEP_SIZE STEPS VR [VR ...]
 *
 * Instantiates the FMU (logging off), sets up the experiment from START,
 * initialises it with its inputs at their start values, takes STEPS steps of
 * STEP_SIZE (from START + k STEP_SIZE, never accumulated) and prints the Real values of the value references VR after
 * initialisation and after each step: one line per row, tab-separated, with
 * 17 significant digits (every double read back exactly). Terminates and
 * frees the instance. The FMU's error messages go to stderr.
 *
 * Exit status: 0 on success; 1 when an FMI call returns fmi2Error or worse
 * (its name on stderr); 2 for unusable arguments or binary.
 */
#include <dlfcn.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmi2Functions.h"

static void logger(fmi2ComponentEnvironment env, fmi2String instance, fmi2Status status,
                   fmi2String category, fmi2String message, ...)
{
    (void)env;
    (void)instance;
    if (status < fmi2Error)
        return;
    va_list args;
    va_start(args, message);
    fprintf(stderr, "[%s] ", category != NULL ? category : "");
    vfprintf(stderr, message != NULL ? message : "", args);
    fputc('\n', stderr);
    va_end(args);
}

#define SYMBOL(type, name)                                                                      \
    type *name = (type *)dlsym(lib, #name);                                                     \
    if (name == NULL) {                                                                         \
        fprintf(stderr, "%s does not export %s\n", binary, #name);                              \
        return 2;                                                                               \
    }

#define CALL(name, expr)                                                                        \
    if ((expr) >= fmi2Error) {                                                                  \
        fprintf(stderr, "%s failed\n", name);                                                   \
        return 1;                                                                               \
    }

int main(int argc, char **argv)
{
    if (argc < 8) {
        fprintf(stderr, "usage: %s UNZIPPED_FMU MODEL_IDENTIFIER GUID START STEP_SIZE STEPS VR [VR ...]\n",
                argv[0]);
        return 2;
    }
    char *end_start, *end_step;
    double t0 = strtod(argv[4], &end_start);
    double h = strtod(argv[5], &end_step);
    long steps = strtol(argv[6], NULL, 10);
    if (*end_start != '\0' || *end_step != '\0' || !(h > 0) || steps < 0) {
        fprintf(stderr, "bad START '%s', STEP_SIZE '%s' or STEPS '%s'\n", argv[4], argv[5], argv[6]);
        return 2;
    }
    size_t n = (size_t)(argc - 7);
    fmi2ValueReference *vr = calloc(n, sizeof *vr);
    fmi2Real *values = calloc(n, sizeof *values);
    if (vr == NULL || values == NULL)
        return 2;
    for (size_t i = 0; i < n; i++)
        vr[i] = (fmi2ValueReference)strtoul(argv[7 + i], NULL, 10);

    char binary[8192], resources[8192];
    snprintf(binary, sizeof binary, "%s/binaries/linux64/%s.so", argv[1], argv[2]);
    snprintf(resources, sizeof resources, "file://%s/resources", argv[1]);
    void *lib = dlopen(binary, RTLD_NOW | RTLD_LOCAL);
    if (lib == NULL) {
        fprintf(stderr, "cannot load %s: %s\n", binary, dlerror());
        return 2;
    }
    SYMBOL(fmi2InstantiateTYPE, fmi2Instantiate)
    SYMBOL(fmi2SetupExperimentTYPE, fmi2SetupExperiment)
    SYMBOL(fmi2EnterInitializationModeTYPE, fmi2EnterInitializationMode)
    SYMBOL(fmi2ExitInitializationModeTYPE, fmi2ExitInitializationMode)
    SYMBOL(fmi2GetRealTYPE, fmi2GetReal)
    SYMBOL(fmi2DoStepTYPE, fmi2DoStep)
    SYMBOL(fmi2TerminateTYPE, fmi2Terminate)
    SYMBOL(fmi2FreeInstanceTYPE, fmi2FreeInstance)

    fmi2CallbackFunctions callbacks = {logger, calloc, free, NULL, NULL};
    fmi2Component c = fmi2Instantiate("instance", fmi2CoSimulation, argv[3], resources, &callbacks,
                                      fmi2False, fmi2False);
    if (c == NULL) {
        fprintf(stderr, "fmi2Instantiate returned NULL\n");
        return 1;
    }
    CALL("fmi2SetupExperiment", fmi2SetupExperiment(c, fmi2False, 0.0, t0, fmi2False, 0.0))
    CALL("fmi2EnterInitializationMode", fmi2EnterInitializationMode(c))
    CALL("fmi2ExitInitializationMode", fmi2ExitInitializationMode(c))
    for (long k = 0; k <= steps; k++) {
        if (k > 0)
            CALL("fmi2DoStep", fmi2DoStep(c, t0 + (k - 1) * h, h, fmi2True))
        CALL("fmi2GetReal", fmi2GetReal(c, vr, n, values))
        for (size_t i = 0; i < n; i++)
            printf(i + 1 < n ? "%.17g\t" : "%.17g\n", values[i]);
    }
    CALL("fmi2Terminate", fmi2Terminate(c))
    fmi2FreeInstance(c);
    free(vr);
    free(values);
    return 0;
}
