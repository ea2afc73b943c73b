/*
 * The smallest FMI 2.0 Co-Simulation host: C only, no Python, no libraries
 * beyond libc and libdl. `flexcosim check` compiles it and runs an FMU in it
 * (cosim/tools/hosts.py), as an embedded or C++ host would.
 *
 *     fmi2_runner [--log] UNZIPPED_FMU MODEL_IDENTIFIER GUID START STEP_SIZE STEPS VR [VR ...]
 *
 * Instantiates the FMU (logging off; --log: on, every message to stderr), sets up the experiment from START,
 * initialises it with its inputs at their start values, takes STEPS steps of
 * STEP_SIZE (from START + k STEP_SIZE, never accumulated) and prints the Real values of the value references VR after
 * initialisation and after each step: one line per row, tab-separated, with
 * 17 significant digits (every double read back exactly). Terminates and
 * frees the instance. The FMU's error messages go to stderr.
 *
 * Exit status: 0 on success; 1 when an FMI call returns fmi2Error or worse
 * (its name on stderr); 2 for unusable arguments or binary.
 */
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmi2Functions.h"

#include "fmi_host.h"

static int log_all = 0; /* --log */

static void logger(fmi2ComponentEnvironment env, fmi2String instance, fmi2Status status,
                   fmi2String category, fmi2String message, ...)
{
    (void)env;
    (void)instance;
    if (status < fmi2Error && !log_all)
        return;
    va_list args;
    va_start(args, message);
    fprintf(stderr, "[%s] ", category != NULL ? category : "");
    vfprintf(stderr, message != NULL ? message : "", args);
    fputc('\n', stderr);
    va_end(args);
}

int main(int argc, char **argv)
{
    log_all = argc > 1 && strcmp(argv[1], "--log") == 0;
    argv += log_all;
    argc -= log_all;
    if (argc < 8) {
        fprintf(stderr, "usage: %s [--log] UNZIPPED_FMU MODEL_IDENTIFIER GUID START STEP_SIZE STEPS VR [VR ...]\n",
                argv[0]);
        return 2;
    }
    double t0, h;
    long steps;
    if (!read_steps(argv + 4, &t0, &h, &steps))
        return 2;
    size_t n = (size_t)(argc - 7);
    fmi2ValueReference *vr = calloc(n, sizeof *vr);
    fmi2Real *values = calloc(n, sizeof *values);
    if (vr == NULL || values == NULL)
        return 2;
    for (size_t i = 0; i < n; i++)
        vr[i] = (fmi2ValueReference)strtoul(argv[7 + i], NULL, 10);

    Binary fmu;
    if (!open_binary(&fmu, FMI2_BINARY, FMI2_RESOURCES, argv[1], argv[2]))
        return 2;
    FMI2_HOST_CALLS(FMI2_SYMBOL)
    SYMBOL(fmi2GetRealTYPE, fmi2GetReal)

    fmi2Component c = instantiate2_logging(fmi2Instantiate, argv[3], fmu.resources, logger, log_all);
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
        print_row(values, n);
    }
    CALL("fmi2Terminate", fmi2Terminate(c))
    fmi2FreeInstance(c);
    free(vr);
    free(values);
    return 0;
}
