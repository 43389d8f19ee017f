/* zf-avr-sim: runs the AVR build of the firmware (an ATmega328P ELF) in simavr on the
 * reference board (board/uno_tb6612.h) around the simulated robot (model/): its UART on
 * a pty, the TB6612FNG read from Timer1 and the direction pins, the encoders driven onto
 * INT0/INT1 and PCINT8/9, an MPU-6050 on the TWI bus, all paced to the wall clock.
 *
 *   zf-avr-sim --elf PATH [--seed N] [--pose X,Y,THETA] [--on-blocks]
 *              [--truth-out PATH] [--motor-reversed L|R] [--encoder-reversed L|R]
 *              [--swapped] [--imu-flipped] [--counts-per-rev-factor F]
 *              [--report-stack] [--duration-s S] [--eeprom PATH]
 *              [--trace PATH] [--hang-at-s S]
 *
 * Prints "pty: /dev/pts/N" once the serial link is ready; runs until SIGTERM or SIGINT
 * (exit 0) or for S simulated seconds. Exit 2: bad option or unreadable ELF; exit 3:
 * the AVR crashed ("avr crashed at pc 0x...": the byte address, as avr-objdump shows
 * it). A watchdog reset reboots the firmware, as on the board ("avr reset (watchdog)"
 * on stderr). The truth lines carry, besides the pose and body rates, wheel_rad_s
 * [left, right], enc_counts [channel 0, 1] and duty [channel 0, 1]. ZF_AVR_SIM_LOG=4
 * in the environment shows simavr's trace on stderr.
 *
 * --trace PATH appends, for `fleet bench firmware`, one line per event, stamped with the
 * AVR's cycle count in microseconds (T, cycles / 16 at 16 MHz, since the simulation began):
 *   rx T XX          a byte the UART delivered: the firmware read XX (hex) out of UDR0
 *                    (simavr raises RXC for each host byte at the line rate)
 *   duty T D0 D1     the motor duties (-1..1, as the truth lines' duty) changed: after any
 *                    write to OCR1A/B, TCCR1A/B, or PORTB/D or DDRB/D (direction, standby)
 *   idle T A C       every 100 simulated ms: A cycles spent asleep (SLEEP) of C since start
 *   end T W U A C L  at exit: W wall seconds and U CPU seconds of the run, A and C as
 *                    idle's, L ms of lag dropped (simulated seconds / W: the speed
 *                    against real time)
 *
 * Wiring faults (model/robot_model.h): --motor-reversed, --encoder-reversed, --swapped;
 * --imu-flipped, the MPU-6050 mounted upside down (turned by pi about x: its y and z rates
 * and accelerations negated, accel z about -9.8 m/s^2 at rest); --counts-per-rev-factor F
 * (positive, default 1), encoders that give F times the board's BOARD_COUNTS_PER_REV per
 * revolution (the firmware's speed loop then turns the wheels at setpoint / F).
 *
 * SIGUSR2 moves the robot between blocks and floor while it runs (--on-blocks says where
 * it starts): the handler only counts the signal, the next 1 ms model step makes the move
 * and prints "placement: blocks" or "placement: floor" on stdout (after the pty line, one
 * line per signal, flushed).
 *
 * --hang-at-s S hangs the firmware S simulated seconds in (every interrupt source it
 * sleeps on is switched off), so that its hardware watchdog resets it, for the test that
 * a host sees such a reset through the boot counter.
 *
 * The firmware must: paint its stack with 0xC5 in .init1 (for --report-stack), drive
 * the motors with Timer1's OC1A/OC1B in a PWM mode (the board's: 8-bit fast PWM, TOP
 * 255), and leave the encoder inputs' pull-ups off (simavr would force those pins high
 * on every PORT write). It should sleep when idle: then it costs 10-20 % of a core.
 *
 * Two bugs of simavr 1.6's TWI and one trap of its UART are corrected here (twi_fix.c,
 * uart_bridge.c), so that a firmware written to the datasheet runs unchanged.
 *
 * Time: simavr advances the AVR's clock by whole sleeps when the firmware sleeps; the
 * harness's sleep callback waits for the wall clock to reach the end of each sleep (and
 * ends it early when host bytes arrive), and the 1 ms model step holds busy firmware
 * back, so simulated time never runs more than about 1 ms ahead of real time. When the
 * machine cannot keep up for more than 50 ms, the lag is dropped instead of being run
 * off at full speed. */
#include <errno.h>
#include <fcntl.h>
#include <getopt.h>
#include <math.h>
#include <signal.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/prctl.h>
#include <time.h>
#include <unistd.h>

#include "avr_eeprom.h"
#include "sim_avr.h"
#include "sim_elf.h"
#include "sim_time.h"

#include BOARD_HEADER
#include "drive.h"
#include "mpu6050.h"
#include "robot_model.h"
#include "twi_fix.h"
#include "uart_bridge.h"

#define PROG "zf-avr-sim"
#define AVR_MCU_NAME "atmega328p"
#define AVR_RAMSTART 0x100u
#define AVR_REG_MCUSR 0x54u
#define AVR_WDRF_BIT 3u
#define AVR_EM_AVR 83u
#define STACK_PAINT 0xC5u
#define TRUTH_EVERY_STEPS 10u          /* one truth line per 10 ms */
#define TRACE_IDLE_EVERY_STEPS 100u    /* one idle line per 100 ms */
#define REG_UCSR0A 0xC0u
#define REG_UCSR0B 0xC1u
#define REG_UDR0 0xC6u
#define UCSR0A_RXC 0x80u
#define UCSR0B_RXEN 0x10u
#define MAX_LAG_NS 50000000ull         /* behind the wall clock by more: drop the lag */

typedef struct {
    /* options */
    const char *elf_path;
    const char *truth_path;
    const char *eeprom_path;
    const char *trace_path;
    uint64_t seed;
    double pose[3];
    robot_params params;
    bool report_stack;
    uint64_t duration_steps; /* 0: until a signal */
    uint64_t hang_at_step;   /* 0: never; else the step at which the firmware is hung */

    avr_t *avr;
    elf_firmware_t fw;
    uint16_t heap_start; /* _end: the first RAM byte after .data, .bss and .noinit */
    robot_model model;
    drive drv;
    mpu6050 imu;
    twi_fix twi;
    uart_bridge uart;
    FILE *truth;
    FILE *trace;
    double trace_duty[2];        /* the duties of the last duty line */
    avr_io_read_t udr_read;      /* simavr's own UDR0 read handler, which the trace wraps */
    void *udr_param;

    avr_cycle_count_t cycles_per_ms;
    avr_cycle_count_t last_step_cycle;
    uint64_t steps;
    double duty[2];
    uint64_t wall_base_ns; /* wall-clock time of AVR cycle 0 */
    uint64_t wall_start_ns; /* when the run began (wall_base_ns moves with dropped lag) */
    avr_cycle_count_t asleep_cycles; /* cycles the AVR spent in SLEEP, since the start */
    uint64_t lag_dropped_ns;
    sig_atomic_t placements_applied; /* of g_placement_signals, modulo 128 */
    bool reset_seen;
    bool io_pending;
    bool halt_warned;
    unsigned stack_max; /* deepest stack seen before a reset repainted it */
    void (*core_reset)(struct avr_t *avr);
} harness;

static harness g_h; /* the simavr callbacks reach it through this */
static volatile sig_atomic_t g_stop;
/* SIGUSR2s received, modulo 128 (within any sig_atomic_t's range); only the handler
 * writes it, so none is lost while the model step catches up. */
static volatile sig_atomic_t g_placement_signals;

static void on_signal(int sig)
{
    (void)sig;
    g_stop = 1;
}

static void on_placement_signal(int sig)
{
    (void)sig;
    g_placement_signals = (sig_atomic_t)((g_placement_signals + 1) & 0x7F);
}

static void die(const char *fmt, ...)
{
    va_list ap;
    va_start(ap, fmt);
    fputs(PROG ": ", stderr);
    vfprintf(stderr, fmt, ap);
    fputc('\n', stderr);
    va_end(ap);
    exit(2);
}

static void usage(FILE *out)
{
    fputs("usage: " PROG " --elf PATH [--seed N] [--pose X,Y,THETA] [--on-blocks]\n"
          "       [--truth-out PATH] [--motor-reversed L|R] [--encoder-reversed L|R]\n"
          "       [--swapped] [--imu-flipped] [--counts-per-rev-factor F]\n"
          "       [--report-stack] [--duration-s S] [--eeprom PATH]\n"
          "       [--trace PATH] [--hang-at-s S]\n"
          "Runs an ATmega328P firmware ELF in simavr on the uno_tb6612 board around the\n"
          "simulated robot; prints \"pty: PATH\" (the serial link), then runs until SIGTERM\n"
          "or SIGINT, or for S simulated seconds. Wiring faults: --motor-reversed,\n"
          "--encoder-reversed, --swapped, --imu-flipped (the IMU upside down: y and z\n"
          "negated), --counts-per-rev-factor F (encoders with F times the board's counts per\n"
          "revolution, F > 0). SIGUSR2 moves the robot between blocks and floor, then prints\n"
          "\"placement: blocks\" or \"placement: floor\". --truth-out appends one JSON line per\n"
          "10 ms: t_s, x_m, y_m, theta_rad, v_m_s, omega_rad_s, wheel_rad_s [left, right],\n"
          "enc_counts [ch0, ch1], duty [ch0, ch1]. --report-stack prints, at exit,\n"
          "stack_high_water_bytes and ram_static_bytes. --eeprom keeps the AVR's EEPROM\n"
          "in a file across runs (loaded at start if it exists, saved at exit).\n"
          "--trace appends timing events for benchmarks, stamped in simulated us: rx T XX\n"
          "(a byte the firmware read from the UART), duty T D0 D1 (the duties changed),\n"
          "idle T ASLEEP CYCLES (every 100 ms), end T WALL_S CPU_S ASLEEP CYCLES LAG_MS.\n",
          out);
}

/* simavr's messages up to this level reach stderr: errors by default, more with the
 * environment variable ZF_AVR_SIM_LOG=3 (warnings), 4 (trace) or 5 (debug). */
static int g_log_level = LOG_ERROR;

static void simavr_logger(struct avr_t *avr, const int level, const char *fmt, va_list ap)
{
    (void)avr;
    /* Everything to stderr: stdout carries only the pty, placement and stack lines. */
    if (level > g_log_level) {
        return;
    }
    char buf[512];
    vsnprintf(buf, sizeof buf, fmt, ap);
    /* Drop the colour escapes (ESC [ ... m) simavr puts around its errors. */
    char *w = buf;
    for (const char *r = buf; *r; r++) {
        if (*r == '\033') {
            while (*r && *r != 'm') {
                r++;
            }
            if (!*r) {
                break;
            }
            continue;
        }
        *w++ = *r;
    }
    *w = '\0';
    fprintf(stderr, "simavr: %s%s", buf, w > buf && w[-1] == '\n' ? "" : "\n");
}

static uint64_t wall_ns(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (uint64_t)ts.tv_sec * 1000000000ull + (uint64_t)ts.tv_nsec;
}

static uint64_t cycles_to_ns(const avr_t *avr, avr_cycle_count_t c)
{
    const uint64_t f = avr->frequency;
    return (c / f) * 1000000000ull + (c % f) * 1000000000ull / f;
}

static avr_cycle_count_t ns_to_cycles(const avr_t *avr, uint64_t ns)
{
    const uint64_t f = avr->frequency;
    return (ns / 1000000000ull) * f + (ns % 1000000000ull) * f / 1000000000ull;
}

/* ---- options ---- */

static int parse_channel(const char *opt, const char *arg)
{
    if (strcmp(arg, "L") == 0 || strcmp(arg, "l") == 0) {
        return 0;
    }
    if (strcmp(arg, "R") == 0 || strcmp(arg, "r") == 0) {
        return 1;
    }
    die("%s takes L or R, not '%s'", opt, arg);
    return -1;
}

static double parse_double(const char *opt, const char *arg)
{
    char *end;
    errno = 0;
    double v = strtod(arg, &end);
    if (errno || end == arg || *end != '\0' || v != v) {
        die("%s: not a number: '%s'", opt, arg);
    }
    return v;
}

static void parse_options(harness *h, int argc, char **argv)
{
    enum { O_ELF = 1, O_SEED, O_POSE, O_BLOCKS, O_TRUTH, O_MREV, O_EREV, O_SWAP, O_IMUFLIP,
           O_CPRF, O_STACK, O_DUR, O_EEPROM, O_TRACE, O_HANG, O_HELP };
    static const struct option opts[] = {
        {"elf", required_argument, NULL, O_ELF},
        {"seed", required_argument, NULL, O_SEED},
        {"pose", required_argument, NULL, O_POSE},
        {"on-blocks", no_argument, NULL, O_BLOCKS},
        {"truth-out", required_argument, NULL, O_TRUTH},
        {"motor-reversed", required_argument, NULL, O_MREV},
        {"encoder-reversed", required_argument, NULL, O_EREV},
        {"swapped", no_argument, NULL, O_SWAP},
        {"imu-flipped", no_argument, NULL, O_IMUFLIP},
        {"counts-per-rev-factor", required_argument, NULL, O_CPRF},
        {"report-stack", no_argument, NULL, O_STACK},
        {"duration-s", required_argument, NULL, O_DUR},
        {"eeprom", required_argument, NULL, O_EEPROM},
        {"trace", required_argument, NULL, O_TRACE},
        {"hang-at-s", required_argument, NULL, O_HANG},
        {"help", no_argument, NULL, O_HELP},
        {NULL, 0, NULL, 0},
    };
    opterr = 0; /* our own one-line messages */
    for (;;) {
        int idx = 0;
        int c = getopt_long(argc, argv, ":", opts, &idx);
        if (c == -1) {
            break;
        }
        switch (c) {
        case O_ELF:
            h->elf_path = optarg;
            break;
        case O_SEED: {
            char *end;
            errno = 0;
            unsigned long long v = strtoull(optarg, &end, 0);
            if (errno || end == optarg || *end != '\0' || optarg[0] == '-') {
                die("--seed: not an unsigned integer: '%s'", optarg);
            }
            h->seed = v;
            break;
        }
        case O_POSE: {
            double x, y, t;
            int used = 0;
            if (sscanf(optarg, "%lf,%lf,%lf%n", &x, &y, &t, &used) != 3 ||
                optarg[used] != '\0' || x != x || y != y || t != t) {
                die("--pose takes X,Y,THETA (metres, metres, radians), not '%s'", optarg);
            }
            h->pose[0] = x;
            h->pose[1] = y;
            h->pose[2] = t;
            break;
        }
        case O_BLOCKS:
            h->params.on_blocks = true;
            break;
        case O_TRUTH:
            h->truth_path = optarg;
            break;
        case O_MREV:
            h->params.motor_reversed[parse_channel("--motor-reversed", optarg)] = true;
            break;
        case O_EREV:
            h->params.encoder_reversed[parse_channel("--encoder-reversed", optarg)] = true;
            break;
        case O_SWAP:
            h->params.swapped = true;
            break;
        case O_IMUFLIP:
            h->params.imu_flipped = true;
            break;
        case O_CPRF: {
            double f = parse_double("--counts-per-rev-factor", optarg);
            if (!(f > 0.0) || !isfinite(f)) {
                die("--counts-per-rev-factor must be positive and finite, not '%s'", optarg);
            }
            h->params.counts_per_rev_factor = f;
            break;
        }
        case O_STACK:
            h->report_stack = true;
            break;
        case O_DUR: {
            double s = parse_double("--duration-s", optarg);
            if (!(s > 0.0) || s > 1e7) {
                die("--duration-s must be positive, not '%s'", optarg);
            }
            h->duration_steps = (uint64_t)(s * 1000.0 + 0.5);
            if (h->duration_steps == 0) {
                h->duration_steps = 1;
            }
            break;
        }
        case O_EEPROM:
            h->eeprom_path = optarg;
            break;
        case O_HANG: {
            double s = parse_double("--hang-at-s", optarg);
            if (!(s > 0.0) || s > 1e7) {
                die("--hang-at-s must be positive, not '%s'", optarg);
            }
            h->hang_at_step = (uint64_t)(s * 1000.0 + 0.5);
            break;
        }
        case O_TRACE:
            h->trace_path = optarg;
            break;
        case O_HELP:
            usage(stdout);
            exit(0);
        case ':':
            die("option %s needs a value", argv[optind - 1]);
            break;
        default:
            die("unknown option '%s' (see --help)", argv[optind - 1]);
        }
    }
    if (optind < argc) {
        die("unexpected argument '%s' (see --help)", argv[optind]);
    }
    if (!h->elf_path) {
        die("--elf PATH is required (see --help)");
    }
}

/* ---- firmware ---- */

/* elf_read_firmware() accepts nearly anything (it "loads" an empty program from a text
 * file), so check the header ourselves: a 32-bit little-endian ELF for the AVR. */
static void check_elf(const char *path)
{
    int fd = open(path, O_RDONLY);
    if (fd < 0) {
        die("cannot read the ELF '%s': %s", path, strerror(errno));
    }
    uint8_t hdr[20];
    ssize_t n = read(fd, hdr, sizeof hdr);
    int err = errno;
    close(fd);
    if (n < 0) {
        die("cannot read the ELF '%s': %s", path, strerror(err));
    }
    if (n < (ssize_t)sizeof hdr || memcmp(hdr, "\177ELF", 4) != 0 || hdr[4] != 1 ||
        hdr[5] != 1 || (unsigned)(hdr[18] | hdr[19] << 8) != AVR_EM_AVR) {
        die("'%s' is not an AVR ELF file", path);
    }
}

static void load_firmware(harness *h)
{
    check_elf(h->elf_path);
    if (elf_read_firmware(h->elf_path, &h->fw) != 0) {
        die("cannot load the ELF '%s'", h->elf_path);
    }
    if (h->fw.mmcu[0] && strcmp(h->fw.mmcu, AVR_MCU_NAME) != 0) {
        fprintf(stderr, PROG ": warning: the ELF names the MCU '%s'; running it as an "
                        AVR_MCU_NAME "\n", h->fw.mmcu);
    }
    snprintf(h->fw.mmcu, sizeof h->fw.mmcu, "%s", AVR_MCU_NAME);
    h->fw.frequency = (uint32_t)BOARD_F_CPU_HZ;

    h->avr = avr_make_mcu_by_name(AVR_MCU_NAME);
    if (!h->avr) {
        die("simavr does not know the " AVR_MCU_NAME);
    }
    avr_init(h->avr);
    const int level = g_log_level < LOG_NONE ? LOG_NONE : g_log_level > LOG_DEBUG ? LOG_DEBUG
                                                                                  : g_log_level;
    h->avr->log = (unsigned)level & 0xFu; /* a 4-bit field */
    if (h->fw.flashsize == 0 || h->fw.flashsize > h->avr->flashend + 1u) {
        die("'%s' holds %u bytes of program, not 1..%u", h->elf_path,
            (unsigned)h->fw.flashsize, (unsigned)h->avr->flashend + 1u);
    }
    avr_load_firmware(h->avr, &h->fw);
    h->avr->frequency = (uint32_t)BOARD_F_CPU_HZ;

    /* _end (= __heap_start, which the linker defines only when something refers to it)
     * follows .data, .bss and .noinit: the stack's paint starts there. */
    uint32_t heap = AVR_RAMSTART + h->fw.datasize + h->fw.bsssize;
    for (uint32_t i = 0; i < h->fw.symbolcount; i++) {
        const char *name = h->fw.symbol[i]->symbol;
        if (strcmp(name, "_end") == 0 || strcmp(name, "__heap_start") == 0) {
            heap = h->fw.symbol[i]->addr & 0xFFFFu; /* data addresses carry 0x800000 */
            break;
        }
    }
    if (heap < AVR_RAMSTART || heap > h->avr->ramend) {
        heap = h->avr->ramend; /* static data fills the RAM: no stack to measure */
    }
    h->heap_start = (uint16_t)heap;
}

/* --eeprom: the EEPROM outlives the process, as the chip's outlives a power cycle. A
 * missing file is a new board: the ELF's .eeprom section over erased (0xFF) bytes. */
static void load_eeprom(harness *h)
{
    FILE *f = fopen(h->eeprom_path, "rb");
    if (!f) {
        if (errno != ENOENT) {
            die("cannot read --eeprom '%s': %s", h->eeprom_path, strerror(errno));
        }
        return;
    }
    uint8_t buf[4096];
    const size_t size = h->avr->e2end + 1u <= sizeof buf ? h->avr->e2end + 1u : sizeof buf;
    const size_t n = fread(buf, 1, size, f);
    fclose(f);
    if (n > 0) {
        avr_eeprom_desc_t d = {.ee = buf, .offset = 0, .size = (uint32_t)n};
        avr_ioctl(h->avr, AVR_IOCTL_EEPROM_SET, &d); /* returns -1 even when it worked */
    }
}

static void save_eeprom(harness *h)
{
    avr_eeprom_desc_t d = {.ee = NULL, .offset = 0, .size = h->avr->e2end + 1u};
    avr_ioctl(h->avr, AVR_IOCTL_EEPROM_GET, &d); /* NULL ee: a pointer to simavr's bytes */
    if (!d.ee) {
        return;
    }
    char tmp[4096 + 8];
    snprintf(tmp, sizeof tmp, "%s.tmp", h->eeprom_path);
    FILE *f = fopen(tmp, "wb");
    if (!f || fwrite(d.ee, 1, d.size, f) != d.size || fclose(f) != 0 ||
        rename(tmp, h->eeprom_path) != 0) {
        fprintf(stderr, PROG ": cannot save --eeprom '%s': %s\n", h->eeprom_path,
                strerror(errno));
    }
}

/* Bytes of stack used so far: from the top of RAM down to the lowest byte that no longer
 * holds the paint the firmware put there at start-up (.init1). */
static unsigned stack_high_water(const harness *h, bool *painted)
{
    const avr_t *avr = h->avr;
    unsigned a = h->heap_start;
    *painted = avr->data[a] == STACK_PAINT;
    while (a <= avr->ramend && avr->data[a] == STACK_PAINT) {
        a++;
    }
    return (unsigned)avr->ramend + 1u - a;
}

static void report_stack(harness *h)
{
    bool painted;
    unsigned used = stack_high_water(h, &painted);
    if (used < h->stack_max) {
        used = h->stack_max;
    }
    if (!painted) {
        fprintf(stderr, PROG ": warning: no stack paint (0x%02X) at _end 0x%04x: the "
                        "firmware does not paint its stack in .init1, or its stack reached "
                        "the static data\n", STACK_PAINT, h->heap_start);
    }
    printf("stack_high_water_bytes %u\n", used);
    printf("ram_static_bytes %u\n", (unsigned)(h->heap_start - AVR_RAMSTART));
    fflush(stdout);
}

/* ---- the trace (--trace) ---- */

static double trace_us(const avr_t *avr)
{
    return (double)avr->cycle * 1e6 / (double)avr->frequency;
}

/* After a write to a register the duties depend on (simavr raises a register's "all" IRQ
 * once its own handler has stored the value): a duty line if either duty changed. */
static void on_drive_register(struct avr_irq_t *irq, uint32_t value, void *param)
{
    (void)irq;
    (void)value;
    harness *h = param;
    const double d0 = drive_duty(&h->drv, 0), d1 = drive_duty(&h->drv, 1);
    if (d0 != h->trace_duty[0] || d1 != h->trace_duty[1]) {
        h->trace_duty[0] = d0;
        h->trace_duty[1] = d1;
        fprintf(h->trace, "duty %.4f %.6f %.6f\n", trace_us(h->avr), d0, d1);
    }
}

/* simavr's UDR0 read handler, wrapped: a read that takes a byte (RXEN on and RXC raised,
 * as simavr's handler checks; otherwise it returns 0 and nothing was received). */
static uint8_t trace_udr_read(struct avr_t *avr, avr_io_addr_t addr, void *param)
{
    harness *h = param;
    const bool byte = (avr->data[REG_UCSR0A] & UCSR0A_RXC) && (avr->data[REG_UCSR0B] & UCSR0B_RXEN);
    const uint8_t v = h->udr_read(avr, addr, h->udr_param);
    if (byte) {
        fprintf(h->trace, "rx %.4f %02x\n", trace_us(avr), v);
    }
    return v;
}

static void trace_attach(harness *h)
{
    avr_t *avr = h->avr;
    const avr_io_addr_t udr = AVR_DATA_TO_IO(REG_UDR0);
    if (!avr->io[udr].r.c) {
        die("--trace: simavr has no UDR0 read handler to wrap");
    }
    h->udr_read = avr->io[udr].r.c;
    h->udr_param = avr->io[udr].r.param;
    avr->io[udr].r.c = trace_udr_read;
    avr->io[udr].r.param = h;
    /* DDRB, PORTB, DDRD, PORTD, TCCR1A, TCCR1B, OCR1AL/H, OCR1BL/H: what drive_duty reads */
    static const avr_io_addr_t regs[] = {0x24, 0x25, 0x2A, 0x2B, 0x80, 0x81, 0x88, 0x89,
                                         0x8A, 0x8B};
    for (size_t i = 0; i < sizeof regs / sizeof regs[0]; i++) {
        avr_irq_register_notify(avr_iomem_getirq(avr, regs[i], NULL, AVR_IOMEM_IRQ_ALL),
                                on_drive_register, h);
    }
    h->trace_duty[0] = drive_duty(&h->drv, 0);
    h->trace_duty[1] = drive_duty(&h->drv, 1);
    fprintf(h->trace, "duty %.4f %.6f %.6f\n", trace_us(avr), h->trace_duty[0],
            h->trace_duty[1]);
}

static void trace_end(harness *h)
{
    struct timespec cpu;
    clock_gettime(CLOCK_PROCESS_CPUTIME_ID, &cpu);
    const double wall_s = (double)(wall_ns() - h->wall_start_ns) / 1e9;
    const double cpu_s = (double)cpu.tv_sec + (double)cpu.tv_nsec / 1e9;
    fprintf(h->trace, "end %.4f %.6f %.6f %llu %llu %.1f\n", trace_us(h->avr), wall_s, cpu_s,
            (unsigned long long)h->asleep_cycles, (unsigned long long)h->avr->cycle,
            (double)h->lag_dropped_ns / 1e6);
    fclose(h->trace);
    h->trace = NULL;
}

/* ---- time and the model ---- */

static void write_truth(harness *h)
{
    const robot_model *m = &h->model;
    fprintf(h->truth,
            "{\"t_s\":%.3f,\"x_m\":%.6f,\"y_m\":%.6f,\"theta_rad\":%.6f,\"v_m_s\":%.6f,"
            "\"omega_rad_s\":%.6f,\"wheel_rad_s\":[%.4f,%.4f],\"enc_counts\":[%ld,%ld],"
            "\"duty\":[%.4f,%.4f]}\n",
            m->time_s, m->x_m, m->y_m, m->theta_rad, m->v_m_s, m->omega_rad_s,
            m->wheel_speed_rad_s[0], m->wheel_speed_rad_s[1],
            (long)robot_model_encoder_count(m, 0), (long)robot_model_encoder_count(m, 1),
            h->duty[0], h->duty[1]);
    fflush(h->truth);
}

/* Hold the simulation back while it is ahead of the wall clock (busy firmware runs 3-4
 * times faster than real time), serving the pty meanwhile. */
static void pace(harness *h)
{
    const uint64_t sim = h->wall_base_ns + cycles_to_ns(h->avr, h->avr->cycle);
    uint64_t now = wall_ns();
    if (now > sim + MAX_LAG_NS) {
        h->lag_dropped_ns += now - sim;
        h->wall_base_ns += now - sim;
        return;
    }
    while (sim > now && !g_stop) {
        uart_bridge_wait(&h->uart, sim - now);
        now = wall_ns();
    }
}

/* --hang-at-s: a firmware that hangs, as a real one might (a bug, a stuck bus): every
 * interrupt source it sleeps on is switched off, so its main loop sleeps for ever and no
 * longer feeds the hardware watchdog, which resets the MCU; after the reset the firmware
 * turns them on again. Data-space addresses of the ATmega328P's enable registers. */
static void hang_firmware(avr_t *avr)
{
    static const uint16_t enables[] = {
        0x6E, 0x6F, 0x70, /* TIMSK0, TIMSK1, TIMSK2 */
        0x3D, 0x68,       /* EIMSK, PCICR */
    };
    for (size_t i = 0; i < sizeof enables / sizeof enables[0]; i++) {
        avr->data[enables[i]] = 0;
    }
    avr->data[0xC1] &= (uint8_t)~0xE0u; /* UCSR0B: RXCIE0, TXCIE0, UDRIE0 */
    avr->data[0xBC] &= (uint8_t)~0x01u; /* TWCR: TWIE */
    fprintf(stderr, "zf-avr-sim: firmware hung (--hang-at-s): every interrupt source off\n");
}

/* One move between blocks and floor per SIGUSR2 that arrived, each reported on stdout. */
static void apply_placement_signals(harness *h)
{
    while (h->placements_applied != g_placement_signals) {
        h->placements_applied = (sig_atomic_t)((h->placements_applied + 1) & 0x7F);
        const bool on_blocks = !h->model.p.on_blocks;
        robot_model_place(&h->model, on_blocks);
        printf("placement: %s\n", on_blocks ? "blocks" : "floor");
        fflush(stdout);
    }
}

static avr_cycle_count_t step_timer(struct avr_t *avr, avr_cycle_count_t when, void *param)
{
    harness *h = param;
    apply_placement_signals(h);
    if (h->hang_at_step && h->steps + 1 == h->hang_at_step) {
        hang_firmware(avr);
    }
    h->duty[0] = drive_duty(&h->drv, 0);
    h->duty[1] = drive_duty(&h->drv, 1);
    robot_model_step(&h->model, 0.001, h->duty[0], h->duty[1]);
    h->steps++;
    h->last_step_cycle = when;
    drive_schedule_edges(&h->drv);
    if (h->truth && h->steps % TRUTH_EVERY_STEPS == 0) {
        write_truth(h);
    }
    if (h->trace && h->steps % TRACE_IDLE_EVERY_STEPS == 0) {
        fprintf(h->trace, "idle %.4f %llu %llu\n", trace_us(h->avr),
                (unsigned long long)h->asleep_cycles, (unsigned long long)h->avr->cycle);
    }
    if (h->duration_steps && h->steps >= h->duration_steps) {
        g_stop = 1;
    }
    pace(h);
    uart_bridge_poll(&h->uart);
    return when + h->cycles_per_ms;
}

/* simavr calls this when the AVR sleeps, with the cycles until the next timer event
 * (which it then adds to the clock, with the SLEEP instruction's own cycle). */
static void harness_sleep(struct avr_t *avr, avr_cycle_count_t how_long)
{
    harness *h = &g_h;
    const uint64_t deadline = h->wall_base_ns + cycles_to_ns(avr, avr->cycle + how_long);
    uart_bridge_flush(&h->uart);
    for (;;) {
        uint64_t now = wall_ns();
        if (now >= deadline || g_stop) {
            h->asleep_cycles += how_long;
            return;
        }
        if (uart_bridge_wait(&h->uart, deadline - now)) {
            /* Host bytes the UART can take: end the sleep now rather than at the next
             * timer. The core adds 1 + how_long to the clock on return, so set it back
             * by what was not slept. */
            now = wall_ns();
            avr_cycle_count_t at = now > h->wall_base_ns ? ns_to_cycles(avr, now - h->wall_base_ns)
                                                         : 0;
            const avr_cycle_count_t lo = avr->cycle + 1, hi = avr->cycle + 1 + how_long;
            at = at < lo ? lo : at > hi ? hi : at;
            h->asleep_cycles += at - lo;
            avr->cycle = at - 1 - how_long;
            h->io_pending = true;
            return;
        }
    }
}

static void on_core_reset(struct avr_t *avr)
{
    if (g_h.core_reset) {
        g_h.core_reset(avr);
    }
    g_h.reset_seen = true;
}

/* After avr_reset() (the watchdog's): simavr cancelled every cycle timer, cleared the I/O
 * registers and reset its peripherals. The robot, the IMU and the host carry on. */
static void after_reset(harness *h)
{
    avr_t *avr = h->avr;
    h->reset_seen = false;
    const bool watchdog = (avr->data[AVR_REG_MCUSR] >> AVR_WDRF_BIT) & 1u;
    fputs(watchdog ? "avr reset (watchdog)\n" : "avr reset\n", stderr);
    bool painted;
    unsigned used = stack_high_water(h, &painted); /* before .init1 paints it again */
    if (used > h->stack_max && painted) {
        h->stack_max = used;
    }
    h->halt_warned = false;
    uart_bridge_on_reset(&h->uart);
    drive_on_reset(&h->drv);
    const avr_cycle_count_t next = h->last_step_cycle + h->cycles_per_ms;
    avr_cycle_timer_register(avr, next > avr->cycle ? next - avr->cycle : 1, step_timer, h);
}

/* SLEEP with interrupts disabled: simavr stops the core (cpu_Done). A real AVR sleeps
 * for ever, but its watchdog (a cycle timer here) still runs: keep time going. */
static void halted_step(harness *h)
{
    avr_t *avr = h->avr;
    if (!h->halt_warned) {
        fprintf(stderr, "avr halted at pc 0x%04x: sleep with interrupts disabled (only a "
                        "watchdog reset wakes it)\n", (unsigned)avr->pc);
        h->halt_warned = true;
    }
    avr_cycle_count_t how_long = avr_cycle_timer_process(avr);
    harness_sleep(avr, how_long);
    avr->cycle += 1 + how_long;
}

int main(int argc, char **argv)
{
    harness *h = &g_h;
    h->params = robot_params_default();
    h->params.counts_per_rev = (double)BOARD_COUNTS_PER_REV;
    h->params.no_load_speed_rad_s = (double)BOARD_NO_LOAD_SPEED_RAD_S;
    parse_options(h, argc, argv);

    const char *log_env = getenv("ZF_AVR_SIM_LOG");
    if (log_env && *log_env) {
        g_log_level = atoi(log_env);
    }
    avr_global_logger_set(simavr_logger);
    load_firmware(h);
    if (h->eeprom_path) {
        load_eeprom(h);
    }
    if (h->truth_path) {
        h->truth = fopen(h->truth_path, "a");
        if (!h->truth) {
            die("cannot open --truth-out '%s': %s", h->truth_path, strerror(errno));
        }
    }
    if (h->trace_path) {
        h->trace = fopen(h->trace_path, "a");
        if (!h->trace) {
            die("cannot open --trace '%s': %s", h->trace_path, strerror(errno));
        }
    }

    struct sigaction sa;
    memset(&sa, 0, sizeof sa);
    sa.sa_handler = on_signal; /* no SA_RESTART: a signal ends the harness's waits */
    sigemptyset(&sa.sa_mask);
    sigaction(SIGTERM, &sa, NULL);
    sigaction(SIGINT, &sa, NULL);
    sigaction(SIGHUP, &sa, NULL);
    sa.sa_handler = on_placement_signal;
    sigaction(SIGUSR2, &sa, NULL);
    signal(SIGPIPE, SIG_IGN); /* a parent that closed our stdout must not kill the report */
    (void)prctl(PR_SET_TIMERSLACK, 1000UL, 0UL, 0UL, 0UL); /* 1 us: sleeps end on time */

    avr_t *avr = h->avr;
    robot_model_init(&h->model, &h->params, h->seed, h->pose[0], h->pose[1], h->pose[2]);
    if (uart_bridge_open(&h->uart, avr) != 0) {
        fprintf(stderr, PROG ": cannot create a pty: %s\n", strerror(errno));
        return 1;
    }
    drive_attach(&h->drv, avr, &h->model);
    twi_fix_attach(&h->twi, avr);
    mpu6050_attach(&h->imu, avr, &h->model, (uint8_t)BOARD_IMU_I2C_ADDRESS);
    if (h->trace) {
        trace_attach(h);
    }
    avr->sleep = harness_sleep;
    h->core_reset = avr->reset;
    avr->reset = on_core_reset;
    h->cycles_per_ms = avr_usec_to_cycles(avr, 1000);
    avr_cycle_timer_register(avr, h->cycles_per_ms, step_timer, h);

    printf("pty: %s\n", h->uart.slave_path);
    fflush(stdout);

    int code = 0;
    h->wall_base_ns = wall_ns();
    h->wall_start_ns = h->wall_base_ns;
    while (!g_stop) {
        /* simavr moves the pc past a crashing instruction: keep where it started. */
        const avr_flashaddr_t pc = avr->pc;
        const int state = avr_run(avr);
        if (h->reset_seen) {
            after_reset(h);
        }
        if (h->io_pending) {
            h->io_pending = false;
            uart_bridge_poll(&h->uart);
        }
        if (state == cpu_Crashed) {
            fprintf(stderr, "avr crashed at pc 0x%04x\n", (unsigned)pc);
            code = 3;
            break;
        }
        if (state == cpu_Done) {
            halted_step(h);
        }
    }

    uart_bridge_flush(&h->uart);
    if (h->trace) {
        trace_end(h);
    }
    if (h->eeprom_path) {
        save_eeprom(h);
    }
    if (h->report_stack) {
        report_stack(h);
    }
    if (h->uart.tx_dropped) {
        fprintf(stderr, PROG ": %llu firmware bytes dropped: the host read nothing for 64 KiB\n",
                (unsigned long long)h->uart.tx_dropped);
    }
    if (h->lag_dropped_ns) {
        fprintf(stderr, PROG ": the simulation fell behind the wall clock; %.1f ms skipped\n",
                (double)h->lag_dropped_ns / 1e6);
    }
    uart_bridge_close(&h->uart);
    if (h->truth) {
        fclose(h->truth);
    }
    return code;
}
