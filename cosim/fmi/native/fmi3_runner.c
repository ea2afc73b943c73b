/*
 * The smallest FMI 3.0 Co-Simulation host: C only, no Python, no libraries
 * beyond libc and libdl (the FMI 3.0 sibling of fmi2_runner.c). `flexcosim
 * check` compiles it and runs an FMI 3.0 FMU in it (cosim/tools/hosts3.py).
 *
 *     fmi3_runner [--keep-alive] [--log] UNZIPPED_FMU MODEL_IDENTIFIER TOKEN START STEP_SIZE STEPS VR[:N] ...
 *
 * Instantiates the FMU (logging off; --log: on, every message to stderr),
 * enters initialization mode at START,
 * leaves it with its inputs at their start values, takes STEPS steps of
 * STEP_SIZE (from START + k STEP_SIZE, never accumulated) and prints the
 * Float64 values of the value references VR (N values for an array of N
 * elements, default 1) after initialization and after each step: one line
 * per row, tab-separated, 17 significant digits. Terminates and frees the
 * instance, unless --keep-alive: then it exits with the instance alive, as
 * hosts that never free their FMUs do. The FMU's error messages go to stderr.
 *
 * Exit status: 0 on success; 1 when an FMI call returns fmi3Error or worse
 * (its name on stderr); 2 for unusable arguments or binary.
 */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmi3Functions.h"

#include "fmi_host.h"

static int log_all = 0; /* --log */

static void logger(fmi3InstanceEnvironment env, fmi3Status status, fmi3String category, fmi3String message)
{
    (void)env;
    if (status < fmi3Error && !log_all)
        return;
    fprintf(stderr, "[%s] %s\n", category != NULL ? category : "", message != NULL ? message : "");
}

int main(int argc, char **argv)
{
    int keep_alive = 0;
    for (; argc > 1 && (strcmp(argv[1], "--keep-alive") == 0 || strcmp(argv[1], "--log") == 0); argv++, argc--)
        *(strcmp(argv[1], "--log") == 0 ? &log_all : &keep_alive) = 1;
    if (argc < 8) {
        fprintf(stderr, "usage: fmi3_runner [--keep-alive] [--log] UNZIPPED_FMU MODEL_IDENTIFIER TOKEN START STEP_SIZE "
                        "STEPS VR[:N] [VR[:N] ...]\n");
        return 2;
    }
    double t0, h;
    long steps;
    if (!read_steps(argv + 4, &t0, &h, &steps))
        return 2;
    size_t nvr = (size_t)(argc - 7), nvalues = 0;
    fmi3ValueReference *vr = calloc(nvr, sizeof *vr);
    if (vr == NULL)
        return 2;
    for (size_t i = 0; i < nvr; i++) {
        char *rest;
        vr[i] = (fmi3ValueReference)strtoul(argv[7 + i], &rest, 10);
        long count = *rest == ':' ? strtol(rest + 1, &rest, 10) : 1;
        if (*rest != '\0' || count < 1) {
            fprintf(stderr, "bad VR[:N] '%s'\n", argv[7 + i]);
            return 2;
        }
        nvalues += (size_t)count;
    }
    fmi3Float64 *values = calloc(nvalues, sizeof *values);
    if (values == NULL)
        return 2;

    Binary fmu;
    if (!open_binary(&fmu, FMI3_BINARY, FMI3_RESOURCES, argv[1], argv[2]))
        return 2;
    SYMBOL(fmi3InstantiateCoSimulationTYPE, fmi3InstantiateCoSimulation)
    SYMBOL(fmi3EnterInitializationModeTYPE, fmi3EnterInitializationMode)
    SYMBOL(fmi3ExitInitializationModeTYPE, fmi3ExitInitializationMode)
    SYMBOL(fmi3GetFloat64TYPE, fmi3GetFloat64)
    SYMBOL(fmi3DoStepTYPE, fmi3DoStep)
    SYMBOL(fmi3TerminateTYPE, fmi3Terminate)
    SYMBOL(fmi3FreeInstanceTYPE, fmi3FreeInstance)

    fmi3Instance c = fmi3InstantiateCoSimulation("instance", argv[3], fmu.resources, fmi3False, log_all ? fmi3True : fmi3False,
                                                 fmi3False, fmi3False, NULL, 0, NULL, logger, NULL);
    if (c == NULL) {
        fprintf(stderr, "fmi3InstantiateCoSimulation returned NULL\n");
        return 1;
    }
    CALL("fmi3EnterInitializationMode", fmi3EnterInitializationMode(c, fmi3False, 0.0, t0, fmi3False, 0.0))
    CALL("fmi3ExitInitializationMode", fmi3ExitInitializationMode(c))
    for (long k = 0; k <= steps; k++) {
        if (k > 0) {
            fmi3Boolean event, terminate, early;
            fmi3Float64 last;
            CALL("fmi3DoStep", fmi3DoStep(c, t0 + (k - 1) * h, h, fmi3True, &event, &terminate, &early, &last))
        }
        CALL("fmi3GetFloat64", fmi3GetFloat64(c, vr, nvr, values, nvalues))
        print_row(values, nvalues);
    }
    fflush(stdout);
    if (keep_alive)
        return 0;
    CALL("fmi3Terminate", fmi3Terminate(c))
    fmi3FreeInstance(c);
    free(vr);
    free(values);
    return 0;
}
