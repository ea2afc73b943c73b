/*
 * An FMI 2.0 host in C that ends the way many C++ hosts do: it calls exit()
 * with its instances alive, and frees them from an exit handler, after the
 * exit handlers and static destructors of the libraries it loaded (for the
 * tests of the front binary's teardown, tests/test_teardown.py).
 *
 *     fmi2_exit_host free|keep UNZIPPED_FMU MODEL_IDENTIFIER GUID [UNZIPPED_FMU MODEL_IDENTIFIER GUID ...]
 *
 * Loads and instantiates each FMU in turn (a NULL instance does not stop
 * it), then exits. With `free`, the handler that frees the instances was
 * registered before any FMU was loaded, so it runs last, as a C++ host's
 * static destructor does; with `keep`, nothing frees them. One line per
 * event, tab-separated:
 *
 *     log          STATUS  MESSAGE
 *     instantiate  INDEX   ok | NULL
 *     freed        INDEX
 *
 * Exit status 0 (from exit()), 2 if the arguments or a binary are unusable.
 */
#include <dlfcn.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmi2Functions.h"

#define MAX_FMUS 8

static int count = 0;
static fmi2Component instances[MAX_FMUS];
static fmi2FreeInstanceTYPE *free_instance[MAX_FMUS];

static void logger(fmi2ComponentEnvironment env, fmi2String instance, fmi2Status status,
                   fmi2String category, fmi2String message, ...)
{
    (void)env;
    (void)instance;
    (void)category;
    char text[16384];
    va_list args;
    va_start(args, message);
    vsnprintf(text, sizeof text, message != NULL ? message : "(NULL)", args);
    va_end(args);
    for (char *c = text; *c != '\0'; c++)
        if (*c == '\n' || *c == '\t')
            *c = ' ';
    printf("log\t%d\t%s\n", (int)status, text);
    fflush(stdout);
}

static void free_all(void)
{
    for (int k = count - 1; k >= 0; k--)
        if (instances[k] != NULL) {
            free_instance[k](instances[k]);
            printf("freed\t%d\n", k);
            fflush(stdout);
        }
}

int main(int argc, char **argv)
{
    if (argc < 5 || (argc - 2) % 3 != 0 || (argc - 2) / 3 > MAX_FMUS
        || (strcmp(argv[1], "free") != 0 && strcmp(argv[1], "keep") != 0)) {
        fprintf(stderr, "usage: %s free|keep UNZIPPED_FMU MODEL_IDENTIFIER GUID [...]\n", argv[0]);
        return 2;
    }
    if (strcmp(argv[1], "free") == 0)
        atexit(free_all);
    static fmi2CallbackFunctions callbacks = {logger, calloc, free, NULL, NULL};
    for (int a = 2; a < argc; a += 3) {
        char binary[8192], resources[8192];
        snprintf(binary, sizeof binary, "%s/binaries/linux64/%s.so", argv[a], argv[a + 1]);
        snprintf(resources, sizeof resources, "file://%s/resources", argv[a]);
        void *lib = dlopen(binary, RTLD_NOW | RTLD_LOCAL);
        if (lib == NULL) {
            fprintf(stderr, "cannot load %s: %s\n", binary, dlerror());
            return 2;
        }
        fmi2InstantiateTYPE *instantiate = (fmi2InstantiateTYPE *)dlsym(lib, "fmi2Instantiate");
        free_instance[count] = (fmi2FreeInstanceTYPE *)dlsym(lib, "fmi2FreeInstance");
        if (instantiate == NULL || free_instance[count] == NULL) {
            fprintf(stderr, "%s does not export fmi2Instantiate and fmi2FreeInstance\n", binary);
            return 2;
        }
        instances[count] = instantiate("instance", fmi2CoSimulation, argv[a + 2], resources, &callbacks,
                                       fmi2False, fmi2False);
        printf("instantiate\t%d\t%s\n", count, instances[count] != NULL ? "ok" : "NULL");
        fflush(stdout);
        count++;
    }
    exit(0);
}
