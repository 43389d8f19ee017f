/* The hosted build's own settings and controls, beyond hal.h: what main.c sets from the
 * command line before hal_init, whether a signal asked the process to stop, and where
 * the simulated robot stands. */
#ifndef FW_HOSTED_H
#define FW_HOSTED_H

#include <stdbool.h>
#include <stdint.h>
#include <stdio.h>

#include "robot_model.h"

typedef struct {
    robot_params robot;
    uint64_t seed;
    double pose[3];
    FILE *truth_out;            /* the true pose every 10 ms as JSON lines, or NULL */
    const char *boot_count_path; /* the "EEPROM": a file holding the boot count, or NULL */
    uint32_t initial_time_us;   /* the MCU clock at boot (to test its wrap) */
    FILE *trace;                /* timing events for benchmarks (--trace), or NULL */
} hosted_settings;

extern hosted_settings hosted;

/* The pty's device path (valid after hal_init). */
const char *hosted_pty_path(void);

/* False once SIGTERM or SIGINT arrived. */
bool hosted_running(void);

/* Whether the simulated robot stands on blocks now (valid after hal_init). */
bool hosted_on_blocks(void);

/* Lift the simulated robot onto blocks or set it down on the floor, between two of its
 * steps (robot_model_place). */
void hosted_place(bool on_blocks);

#endif
