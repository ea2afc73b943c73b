/*
 * A minimal FMI 2.0 Co-Simulation host in C, without Python, for the tests of
 * the front binary (tests/test_native.py).
 *
 *     fmi2_host UNZIPPED_FMU MODEL_IDENTIFIER GUID [STEPS]
 *
 * Loads UNZIPPED_FMU/binaries/linux64/MODEL_IDENTIFIER.so, instantiates it
 * (logging off: only errors reach the logger), and if that worked
 * initialises it and takes STEPS steps of 1 ms (default 1). It prints one
 * line per event, tab-separated, so that a test can compare them exactly:
 *
 *     log     STATUS  CATEGORY  MESSAGE    (newlines as \n, backslashes as \\)
 *     instantiate  ok | NULL
 *     CALL    STATUS                       (setupExperiment, doStep, ...)
 *     null-strings  N                      (category/message passed as NULL)
 *
 * A NULL category or message is printed as (NULL) and counted, and never
 * dereferenced, so that the test sees it instead of a crash. Exit status 0
 * unless the arguments or the FMU's binary are unusable.
 */
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmi2Functions.h"

#include "../cosim/fmi/native/fmi_host.h"

static int null_strings = 0;

static void print_escaped(const char *text)
{
    for (; *text != '\0'; text++) {
        if (*text == '\n')
            fputs("\\n", stdout);
        else if (*text == '\\')
            fputs("\\\\", stdout);
        else
            putchar(*text);
    }
}

static void logger(fmi2ComponentEnvironment env, fmi2String instance, fmi2Status status,
                   fmi2String category, fmi2String message, ...)
{
    (void)env;
    (void)instance;
    char text[16384];
    if (category == NULL || message == NULL)
        null_strings++;
    printf("log\t%d\t%s\t", (int)status, category != NULL ? category : "(NULL)");
    if (message == NULL) {
        fputs("(NULL)", stdout);
    } else {
        va_list args;
        va_start(args, message);
        vsnprintf(text, sizeof text, message, args);
        va_end(args);
        print_escaped(text);
    }
    putchar('\n');
    fflush(stdout);
}

static int report(const char *call, fmi2Status status)
{
    printf("%s\t%d\n", call, (int)status);
    fflush(stdout);
    return status;
}

int main(int argc, char **argv)
{
    if (argc < 4 || argc > 5) {
        fprintf(stderr, "usage: %s UNZIPPED_FMU MODEL_IDENTIFIER GUID [STEPS]\n", argv[0]);
        return 2;
    }
    int steps = argc == 5 ? atoi(argv[4]) : 1;
    Binary fmu;
    if (!open_binary(&fmu, FMI2_BINARY, FMI2_RESOURCES, argv[1], argv[2]))
        return 2;
    FMI2_HOST_CALLS(FMI2_SYMBOL)

    fmi2Component c = instantiate2(fmi2Instantiate, argv[3], fmu.resources, logger);
    printf("instantiate\t%s\n", c != NULL ? "ok" : "NULL");
    if (c != NULL) {
        /* after fmi2Fatal no call is allowed, not even fmi2FreeInstance */
        fmi2Status worst = fmi2OK;
        worst = report("setupExperiment", fmi2SetupExperiment(c, fmi2False, 0.0, 0.0, fmi2False, 0.0));
        if (worst < fmi2Error)
            worst = report("enterInitializationMode", fmi2EnterInitializationMode(c));
        if (worst < fmi2Error)
            worst = report("exitInitializationMode", fmi2ExitInitializationMode(c));
        for (int k = 0; k < steps && worst < fmi2Error; k++)
            worst = report("doStep", fmi2DoStep(c, k * 1e-3, 1e-3, fmi2True));
        if (worst < fmi2Error)
            report("terminate", fmi2Terminate(c));
        if (worst < fmi2Fatal)
            fmi2FreeInstance(c);
    }
    printf("null-strings\t%d\n", null_strings);
    return 0;
}
