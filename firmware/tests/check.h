/* A minimal test runner for the core's unit tests: CHECK records a failure with its line
 * and goes on; main() returns non-zero if any check failed. */
#ifndef FW_CHECK_H
#define FW_CHECK_H

#include <stdio.h>

extern int check_failures;
extern int check_count;

#define CHECK(cond)                                                              \
    do {                                                                         \
        check_count++;                                                           \
        if (!(cond)) {                                                           \
            check_failures++;                                                    \
            fprintf(stderr, "%s:%d: check failed: %s\n", __FILE__, __LINE__, #cond); \
        }                                                                        \
    } while (0)

#endif
