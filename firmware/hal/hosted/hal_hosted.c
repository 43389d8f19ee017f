/* hal.h on Linux: the MCU clock is the monotonic clock, the UART a pseudo-terminal, and
 * the motors, encoders and IMU the simulated robot (model/robot_model.h), stepped every
 * millisecond of wall time while the firmware sleeps in hal_idle. */
#include <errno.h>
#include <fcntl.h>
#include <poll.h>
#include <pty.h>
#include <signal.h>
#include <stdlib.h>
#include <string.h>
#include <termios.h>
#include <time.h>
#include <unistd.h>

#include "hal.h"
#include "hosted.h"
#include BOARD_HEADER

#define STEP_US 1000u
#define TRUTH_EVERY_STEPS 10u
#define TX_BUFFER_BYTES 4096u
#define MAX_CATCH_UP_STEPS 200u

hosted_settings hosted;

static struct {
    int master, slave;
    char path[64];
    struct timespec start;
    uint64_t model_us; /* simulated time the model has reached, since hal_init */
    uint32_t steps;
    robot_model robot;
    int16_t duty[2];
    uint8_t rx[256];
    unsigned rx_head, rx_len;
    uint8_t tx[TX_BUFFER_BYTES];
    unsigned tx_len;
    uint32_t boot_count;
} h;

static volatile sig_atomic_t stop_requested;

static void on_signal(int signum) {
    (void)signum;
    stop_requested = 1;
}

bool hosted_running(void) { return !stop_requested; }
const char *hosted_pty_path(void) { return h.path; }
bool hosted_on_blocks(void) { return h.robot.p.on_blocks; }
void hosted_place(bool on_blocks) { robot_model_place(&h.robot, on_blocks); }

static uint64_t elapsed_us(void) {
    struct timespec now;
    clock_gettime(CLOCK_MONOTONIC, &now);
    int64_t ns = (int64_t)(now.tv_sec - h.start.tv_sec) * 1000000000 + (now.tv_nsec - h.start.tv_nsec);
    return (uint64_t)(ns / 1000);
}

static void fail(const char *what) {
    fprintf(stderr, "zf-firmware: %s: %s\n", what, strerror(errno));
    exit(2);
}

static uint32_t load_boot_count(void) {
    uint32_t count = 0;
    if (hosted.boot_count_path) {
        FILE *f = fopen(hosted.boot_count_path, "r");
        if (f) {
            unsigned long value;
            if (fscanf(f, "%lu", &value) == 1)
                count = (uint32_t)value;
            fclose(f);
        }
    }
    count++;
    if (hosted.boot_count_path) {
        FILE *f = fopen(hosted.boot_count_path, "w");
        if (!f)
            fail(hosted.boot_count_path);
        fprintf(f, "%lu\n", (unsigned long)count);
        fclose(f);
    }
    return count;
}

void hal_init(void) {
    memset(&h, 0, sizeof h);
    if (openpty(&h.master, &h.slave, h.path, NULL, NULL) != 0)
        fail("openpty");
    struct termios raw;
    tcgetattr(h.slave, &raw);
    cfmakeraw(&raw);
    tcsetattr(h.slave, TCSANOW, &raw);
    fcntl(h.master, F_SETFL, fcntl(h.master, F_GETFL) | O_NONBLOCK);
    struct sigaction action;
    memset(&action, 0, sizeof action);
    action.sa_handler = on_signal;
    sigaction(SIGTERM, &action, NULL);
    sigaction(SIGINT, &action, NULL);
    signal(SIGPIPE, SIG_IGN);
    robot_model_init(&h.robot, &hosted.robot, hosted.seed, hosted.pose[0], hosted.pose[1],
                     hosted.pose[2]);
    h.boot_count = load_boot_count();
    clock_gettime(CLOCK_MONOTONIC, &h.start);
}

uint32_t hal_time_us(void) { return (uint32_t)(hosted.initial_time_us + elapsed_us()); }

static void read_pty(void) {
    if (h.rx_len == sizeof h.rx)
        return;
    unsigned tail = (h.rx_head + h.rx_len) % sizeof h.rx;
    unsigned room = tail >= h.rx_head ? (unsigned)sizeof h.rx - tail : h.rx_head - tail;
    ssize_t n = read(h.master, h.rx + tail, room);
    if (n > 0)
        h.rx_len += (unsigned)n;
}

int16_t hal_uart_read(void) {
    if (h.rx_len == 0)
        read_pty();
    if (h.rx_len == 0)
        return -1;
    uint8_t byte = h.rx[h.rx_head];
    h.rx_head = (h.rx_head + 1u) % sizeof h.rx;
    h.rx_len--;
    if (hosted.trace && byte == 0)
        fprintf(hosted.trace, "rx %lu 00\n", (unsigned long)hal_time_us());
    return byte;
}

static void flush_tx(void) {
    if (h.tx_len == 0)
        return;
    ssize_t n = write(h.master, h.tx, h.tx_len);
    if (n <= 0)
        return; /* nobody reading yet (EAGAIN, EIO): kept until the host drains the pty */
    memmove(h.tx, h.tx + n, h.tx_len - (unsigned)n);
    h.tx_len -= (unsigned)n;
}

uint8_t hal_uart_write(const uint8_t *data, uint8_t len) {
    unsigned room = TX_BUFFER_BYTES - h.tx_len;
    uint8_t n = (uint8_t)(len < room ? len : room);
    memcpy(h.tx + h.tx_len, data, n);
    h.tx_len += n;
    flush_tx();
    return n;
}

uint16_t hal_uart_tx_free(void) { return (uint16_t)(TX_BUFFER_BYTES - h.tx_len); }
uint32_t hal_uart_baud(void) { return BOARD_UART_BAUD; }

void hal_motor_drive(uint8_t wheel, int16_t duty) {
    if (hosted.trace && h.duty[wheel & 1u] != duty) {
        int16_t d0 = wheel & 1u ? h.duty[0] : duty, d1 = wheel & 1u ? duty : h.duty[1];
        fprintf(hosted.trace, "duty %lu %.6f %.6f\n", (unsigned long)hal_time_us(),
                d0 / (double)HAL_DUTY_MAX, d1 / (double)HAL_DUTY_MAX);
    }
    h.duty[wheel & 1u] = duty;
}
bool hal_motor_fault(void) { return false; }
int32_t hal_encoder_count(uint8_t wheel) { return robot_model_encoder_count(&h.robot, wheel & 1); }

bool hal_imu_read(float gyro_rad_s[3], float accel_m_s2[3]) {
    double gyro[3], accel[3];
    robot_model_imu(&h.robot, gyro, accel);
    for (int i = 0; i < 3; i++) {
        gyro_rad_s[i] = (float)gyro[i];
        accel_m_s2[i] = (float)accel[i];
    }
    return true;
}

uint32_t hal_boot_count(void) { return h.boot_count; }
void hal_watchdog_kick(void) {}

static void step_model(void) {
    double duty0 = h.duty[0] / (double)HAL_DUTY_MAX, duty1 = h.duty[1] / (double)HAL_DUTY_MAX;
    robot_model_step(&h.robot, STEP_US * 1e-6, duty0, duty1);
    h.model_us += STEP_US;
    if (hosted.truth_out && ++h.steps % TRUTH_EVERY_STEPS == 0) {
        fprintf(hosted.truth_out,
                "{\"t_s\": %.3f, \"x_m\": %.6f, \"y_m\": %.6f, \"theta_rad\": %.6f, "
                "\"v_m_s\": %.6f, \"omega_rad_s\": %.6f}\n",
                (double)h.model_us * 1e-6, h.robot.x_m, h.robot.y_m, h.robot.theta_rad, h.robot.v_m_s,
                h.robot.omega_rad_s);
        fflush(hosted.truth_out);
    }
}

void hal_idle(void) {
    flush_tx();
    uint64_t now = elapsed_us();
    if (h.rx_len == 0 && now < h.model_us + STEP_US) {
        struct pollfd fd = {.fd = h.master, .events = POLLIN};
        int timeout_ms = (int)((h.model_us + STEP_US - now + 999u) / 1000u);
        if (poll(&fd, 1, timeout_ms) < 0 && errno != EINTR)
            fail("poll");
        now = elapsed_us();
    }
    unsigned steps = 0;
    while (h.model_us + STEP_US <= now && steps++ < MAX_CATCH_UP_STEPS)
        step_model();
    if (h.model_us + STEP_US <= now) /* far behind (a stopped process): no catching up */
        h.model_us = now - now % STEP_US;
}
