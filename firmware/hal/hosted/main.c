/* The hosted firmware: the portable core on Linux, its UART a pty (printed as
 * `pty: /dev/pts/N`), its robot simulated. Options:
 *   --seed N  --pose X,Y,THETA  --on-blocks  --truth-out PATH  --boot-count-file PATH
 *   --motor-reversed L|R  --encoder-reversed L|R  --swapped  --imu-flipped
 *   --counts-per-rev-factor F  --initial-time-us N  --duration-s S  --trace PATH
 * It stops with exit 0 on SIGTERM or SIGINT (or after --duration-s); a bad option exits 2.
 *
 * Wiring faults: --motor-reversed, --encoder-reversed and --swapped (model/robot_model.h);
 * --imu-flipped, the IMU mounted upside down (turned by pi about x: its y and z rates and
 * accelerations negated, accel z about -9.8 m/s^2 at rest); --counts-per-rev-factor F
 * (positive, default 1), encoders that give F times the counts per revolution the
 * firmware is built for (its speed loop then turns the wheels at setpoint / F).
 *
 * SIGUSR2 moves the robot between blocks and floor while it runs (--on-blocks says where
 * it starts): the handler only counts the signal, the main loop makes the move and then
 * prints `placement: blocks` or `placement: floor` on stdout (after the pty line, one
 * line per signal, flushed).
 *
 * --trace appends one line per event, stamped with hal_time_us() (T, the MCU clock):
 *   rx T 00        a frame delimiter read from the UART (hal_uart_read returned 0x00)
 *   duty T D0 D1   a hal_motor_drive call changed a duty (-1..1: duty / HAL_DUTY_MAX) */
#include <errno.h>
#include <math.h>
#include <signal.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fw.h"
#include "hal.h"
#include "hosted.h"

static void usage(const char *why) {
    fprintf(stderr, "zf-firmware: %s\n", why);
    exit(2);
}

static int wheel_of(const char *text) {
    if (strcmp(text, "L") == 0)
        return 0;
    if (strcmp(text, "R") == 0)
        return 1;
    usage("a wheel is L or R");
    return 0;
}

static double counts_per_rev_factor(const char *text) {
    char *end;
    errno = 0;
    double f = strtod(text, &end);
    if (errno != 0 || end == text || *end != '\0' || !isfinite(f) || !(f > 0.0)) {
        fprintf(stderr, "zf-firmware: --counts-per-rev-factor takes a positive finite number, "
                        "not '%s'\n", text);
        exit(2);
    }
    return f;
}

/* SIGUSR2s received, modulo 128 (within any sig_atomic_t's range); only the handler
 * writes it, so none is lost while the main loop catches up. */
static volatile sig_atomic_t placement_signals;

static void on_placement_signal(int signum) {
    (void)signum;
    placement_signals = (sig_atomic_t)((placement_signals + 1) & 0x7F);
}

/* One move between blocks and floor per SIGUSR2 that arrived, each reported on stdout. */
static void apply_placement_signals(sig_atomic_t *applied) {
    while (*applied != placement_signals) {
        *applied = (sig_atomic_t)((*applied + 1) & 0x7F);
        bool on_blocks = !hosted_on_blocks();
        hosted_place(on_blocks);
        printf("placement: %s\n", on_blocks ? "blocks" : "floor");
        fflush(stdout);
    }
}

int main(int argc, char **argv) {
    hosted.robot = robot_params_default();
    hosted.seed = 1;
    double duration_s = -1.0;
    for (int i = 1; i < argc; i++) {
        const char *arg = argv[i];
        const char *value = i + 1 < argc ? argv[i + 1] : NULL;
        if (strcmp(arg, "--on-blocks") == 0) {
            hosted.robot.on_blocks = true;
            continue;
        }
        if (strcmp(arg, "--swapped") == 0) {
            hosted.robot.swapped = true;
            continue;
        }
        if (strcmp(arg, "--imu-flipped") == 0) {
            hosted.robot.imu_flipped = true;
            continue;
        }
        if (!value)
            usage("an option lacks its value (see the comment at the top of main.c)");
        i++;
        if (strcmp(arg, "--seed") == 0)
            hosted.seed = strtoull(value, NULL, 10);
        else if (strcmp(arg, "--pose") == 0) {
            if (sscanf(value, "%lf,%lf,%lf", &hosted.pose[0], &hosted.pose[1], &hosted.pose[2]) != 3)
                usage("--pose is X,Y,THETA");
        } else if (strcmp(arg, "--truth-out") == 0) {
            hosted.truth_out = fopen(value, "a");
            if (!hosted.truth_out)
                usage("--truth-out: cannot open the file");
        } else if (strcmp(arg, "--boot-count-file") == 0)
            hosted.boot_count_path = value;
        else if (strcmp(arg, "--motor-reversed") == 0)
            hosted.robot.motor_reversed[wheel_of(value)] = true;
        else if (strcmp(arg, "--encoder-reversed") == 0)
            hosted.robot.encoder_reversed[wheel_of(value)] = true;
        else if (strcmp(arg, "--counts-per-rev-factor") == 0)
            hosted.robot.counts_per_rev_factor = counts_per_rev_factor(value);
        else if (strcmp(arg, "--initial-time-us") == 0)
            hosted.initial_time_us = (uint32_t)strtoul(value, NULL, 10);
        else if (strcmp(arg, "--duration-s") == 0)
            duration_s = strtod(value, NULL);
        else if (strcmp(arg, "--trace") == 0) {
            hosted.trace = fopen(value, "a");
            if (!hosted.trace)
                usage("--trace: cannot open the file");
        }
        else
            usage("unknown option (see the comment at the top of main.c)");
    }
    hal_init();
    fw_init();
    struct sigaction placement;
    memset(&placement, 0, sizeof placement);
    placement.sa_handler = on_placement_signal;
    sigemptyset(&placement.sa_mask);
    sigaction(SIGUSR2, &placement, NULL); /* before the pty line: a caller may signal then */
    sig_atomic_t placements_applied = 0;
    printf("pty: %s\n", hosted_pty_path());
    fflush(stdout);
    uint32_t start_us = hal_time_us();
    while (hosted_running()) {
        apply_placement_signals(&placements_applied);
        fw_poll();
        hal_watchdog_kick();
        hal_idle();
        if (duration_s >= 0 && (hal_time_us() - start_us) * 1e-6 >= duration_s)
            break;
    }
    if (hosted.truth_out)
        fclose(hosted.truth_out);
    if (hosted.trace)
        fclose(hosted.trace);
    return 0;
}
