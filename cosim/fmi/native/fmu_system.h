/*
 * The headers of the front binaries (fmu_proxy.c, fmu3_proxy.c), first in
 * each: a portable FMU's binary (FLEXCOSIM_PORTABLE) takes PyConfig's layout
 * from Python.h (fmu_portable.h), which must come before any system header;
 * then the C library's headers that fmu_python.h and fmu_front.h use.
 */
#ifndef FLEXCOSIM_FMU_SYSTEM_H
#define FLEXCOSIM_FMU_SYSTEM_H

#ifdef FLEXCOSIM_PORTABLE
#include <Python.h>
#endif
#ifndef _GNU_SOURCE
#define _GNU_SOURCE
#endif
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

#endif /* FLEXCOSIM_FMU_SYSTEM_H */
