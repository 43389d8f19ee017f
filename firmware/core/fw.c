/* The motor controller's protocol and control (docs/protocol.md, version 2): frames in,
 * the handshake, commands, the watchdog, the wheel loops, telemetry, STATS and FAULT
 * replies out. Time is the hardware layer's microsecond clock; every comparison is modulo
 * 2^32, so the 71-minute wrap changes nothing. No dynamic memory. */
#include "fw.h"

#include <math.h>
#include <stdbool.h>
#include <string.h>

#include "cobs.h"
#include "crc16.h"
#include "hal.h"
#include "proto.h"
#include "rx.h"
#include "wheel.h"
#include "wire.h"
#include BOARD_HEADER

#define FIRMWARE_MAJOR 1u
#define FIRMWARE_MINOR 0u
#define CONTROL_PERIOD_US 5000u /* the wheel loops at 200 Hz */
#define IMU_EVERY_CONTROLS 2u   /* the IMU read at 100 Hz */
#define FAULT_TOKEN_US (1000000u / FAULT_REPLIES_PER_S)

static const wheel_params wheel_config = {
    .counts_per_rev = (float)BOARD_COUNTS_PER_REV,
    .max_accel_rad_s2 = BOARD_MAX_WHEEL_ACCEL_RAD_S2,
    .no_load_speed_rad_s = BOARD_NO_LOAD_SPEED_RAD_S,
    .kp_per_rad_s = 0.04f,
    .ki_per_rad = 0.8f,
    .speed_filter_s = 0.02f,
};

static struct {
    rx_state rx;
    uint8_t tx_seq;
    bool handshaken;
    bool rx_seq_known;
    uint8_t rx_expected_seq;
    uint8_t last_command_seq;
    uint8_t status;
    uint16_t watchdog_ms;
    uint16_t telemetry_hz;
    uint16_t max_telemetry_hz;
    uint32_t last_command_us;
    uint32_t telemetry_period_us;
    uint32_t next_telemetry_us;
    uint32_t next_control_us;
    uint8_t controls_since_imu;
    bool motor_fault;
    wheel_ctl wheel[2];
    /* the IMU over the telemetry period: the yaw rate's mean, the newest of the rest */
    float gyro_z_sum;
    uint16_t gyro_z_samples;
    float gyro[3];
    float accel[3];
    bool imu_valid;
    /* STATS */
    uint32_t frames_rx;
    uint16_t rejected[REJECT_VERSION + 1];
    uint16_t rx_seq_gaps;
    uint16_t faults_sent;
    uint16_t faults_suppressed;
    uint16_t watchdog_trips;
    uint32_t fault_bucket_us; /* FAULT tokens, in microseconds of refill */
    uint32_t fault_bucket_at_us;
} fw;

static bool due(uint32_t now_us, uint32_t at_us) { return (int32_t)(now_us - at_us) >= 0; }

/* STATS counters saturate at 65535 rather than wrap (protocol section 8). */
static uint16_t plus(uint16_t counter, uint16_t n) {
    return (uint16_t)(counter > 0xFFFFu - n ? 0xFFFFu : counter + n);
}

/* --- sending ------------------------------------------------------------------------- */
/* Send one frame whole, or nothing if the transmit ring cannot take it (the next
 * telemetry carries the state anyway). The seq advances with every frame sent. */
static void send(uint8_t type, const uint8_t *payload, uint8_t len) {
    uint8_t body[PROTO_MAX_FRAME_BYTES];
    uint8_t wire[PROTO_MAX_WIRE_BYTES];
    body[0] = type;
    body[1] = fw.tx_seq;
    memcpy(body + PROTO_HEADER_BYTES, payload, len);
    uint8_t n = (uint8_t)(PROTO_HEADER_BYTES + len);
    uint16_t crc = crc16_ccitt_false(body, n);
    body[n++] = (uint8_t)crc;
    body[n++] = (uint8_t)(crc >> 8);
    uint8_t size = (uint8_t)cobs_encode(body, n, wire);
    wire[size++] = 0;
    if (hal_uart_tx_free() < size)
        return;
    hal_uart_write(wire, size);
    fw.tx_seq++;
}

static void send_hello_reply(void) {
    uint8_t p[LEN_HELLO_REPLY];
    memset(p, 0, sizeof p);
    p[0] = PROTO_VERSION;
    p[1] = FIRMWARE_MAJOR;
    p[2] = FIRMWARE_MINOR;
    memcpy(p + 3, BOARD_NAME, strlen(BOARD_NAME) < 8u ? strlen(BOARD_NAME) : 8u);
    put_u32(p + 11, BOARD_COUNTS_PER_REV);
    put_f32(p + 15, BOARD_MAX_WHEEL_SPEED_RAD_S);
    put_f32(p + 19, BOARD_MAX_WHEEL_ACCEL_RAD_S2);
    put_u16(p + 23, fw.watchdog_ms);
    put_u16(p + 25, fw.telemetry_hz);
    send(MSG_HELLO_REPLY, p, sizeof p);
}

static void send_fault(uint8_t code, uint8_t related_type, uint8_t related_seq, bool limited) {
    if (limited) { /* token bucket: a burst of FAULT_REPLY_BURST, then FAULT_REPLIES_PER_S */
        uint32_t now = hal_time_us();
        uint32_t elapsed = now - fw.fault_bucket_at_us;
        uint32_t full = FAULT_REPLY_BURST * FAULT_TOKEN_US;
        fw.fault_bucket_at_us = now;
        fw.fault_bucket_us = elapsed >= full - fw.fault_bucket_us ? full : fw.fault_bucket_us + elapsed;
        if (fw.fault_bucket_us < FAULT_TOKEN_US) {
            fw.faults_suppressed = plus(fw.faults_suppressed, 1);
            return;
        }
        fw.fault_bucket_us -= FAULT_TOKEN_US;
    }
    uint8_t p[LEN_FAULT];
    p[0] = code;
    p[1] = related_type;
    p[2] = related_seq;
    put_u32(p + 3, hal_time_us());
    fw.faults_sent = plus(fw.faults_sent, 1);
    send(MSG_FAULT, p, sizeof p);
}

static void send_stats(void) {
    uint8_t p[LEN_STATS];
    put_u32(p + 0, hal_boot_count());
    put_u32(p + 4, hal_time_us());
    put_u16(p + 8, fw.max_telemetry_hz);
    put_u32(p + 10, fw.frames_rx);
    put_u16(p + 14, fw.rejected[REJECT_BAD_CRC]);
    put_u16(p + 16, fw.rejected[REJECT_BAD_LENGTH]);
    put_u16(p + 18, fw.rejected[REJECT_UNKNOWN_TYPE]);
    put_u16(p + 20, fw.rejected[REJECT_STUFFING]);
    put_u16(p + 22, fw.rejected[REJECT_OVERSIZE]);
    put_u16(p + 24, fw.rejected[REJECT_VERSION]);
    put_u16(p + 26, fw.rx_seq_gaps);
    put_u16(p + 28, fw.faults_sent);
    put_u16(p + 30, fw.faults_suppressed);
    put_u16(p + 32, fw.watchdog_trips);
    send(MSG_STATS, p, sizeof p);
}

static int32_t encoder(uint8_t wheel) { return hal_encoder_count(wheel); }

static void send_telemetry(uint32_t now_us) {
    uint8_t p[LEN_TELEMETRY];
    float nan = NAN;
    float gyro_z = fw.gyro_z_samples ? fw.gyro_z_sum / (float)fw.gyro_z_samples : nan;
    put_u32(p + 0, now_us);
    put_i32(p + 4, encoder(HAL_WHEEL_LEFT));
    put_i32(p + 8, encoder(HAL_WHEEL_RIGHT));
    put_f32(p + 12, fw.imu_valid ? fw.gyro[0] : nan);
    put_f32(p + 16, fw.imu_valid ? fw.gyro[1] : nan);
    put_f32(p + 20, gyro_z);
    put_f32(p + 24, fw.imu_valid ? fw.accel[0] : nan);
    put_f32(p + 28, fw.imu_valid ? fw.accel[1] : nan);
    put_f32(p + 32, fw.imu_valid ? fw.accel[2] : nan);
    p[36] = fw.status;
    p[37] = fw.last_command_seq;
    send(MSG_TELEMETRY, p, sizeof p);
    fw.status &= (uint8_t)~STATUS_RX_ERROR;
    fw.gyro_z_sum = 0.0f;
    fw.gyro_z_samples = 0;
    fw.imu_valid = false;
}

/* --- commands ------------------------------------------------------------------------ */
static void brake(void) {
    wheel_brake(&fw.wheel[0]);
    wheel_brake(&fw.wheel[1]);
    hal_motor_drive(HAL_WHEEL_LEFT, 0);
    hal_motor_drive(HAL_WHEEL_RIGHT, 0);
    fw.status &= (uint8_t)~STATUS_SPEED_LIMITED; /* the setpoint in force is now zero */
}

static void command_applied(uint8_t seq) {
    fw.last_command_us = hal_time_us();
    fw.last_command_seq = seq;
}

static float clamp_speed(float v) {
    if (v > BOARD_MAX_WHEEL_SPEED_RAD_S)
        return BOARD_MAX_WHEEL_SPEED_RAD_S;
    if (v < -BOARD_MAX_WHEEL_SPEED_RAD_S)
        return -BOARD_MAX_WHEEL_SPEED_RAD_S;
    return v;
}

static void set_wheel_speeds(const rx_frame *f) {
    float left = get_f32(f->payload), right = get_f32(f->payload + 4);
    if (!isfinite(left) || !isfinite(right)) { /* refused whole, the watchdog not fed */
        send_fault(FAULT_NON_FINITE_COMMAND, f->type, f->seq, true);
        return;
    }
    float left_in_force = clamp_speed(left), right_in_force = clamp_speed(right);
    fw.status &= (uint8_t)~(STATUS_STOPPED | STATUS_WATCHDOG_TRIPPED);
    if (left_in_force != left || right_in_force != right)
        fw.status |= STATUS_SPEED_LIMITED;
    else
        fw.status &= (uint8_t)~STATUS_SPEED_LIMITED;
    if (!(fw.status & STATUS_MOTOR_FAULT)) {
        fw.wheel[0].target_rad_s = left_in_force;
        fw.wheel[1].target_rad_s = right_in_force;
    }
    command_applied(f->seq);
}

static void configure(const rx_frame *f) {
    uint16_t watchdog_ms = get_u16(f->payload), telemetry_hz = get_u16(f->payload + 2);
    if (watchdog_ms < WATCHDOG_MS_MIN || watchdog_ms > WATCHDOG_MS_MAX ||
        telemetry_hz < TELEMETRY_HZ_MIN || telemetry_hz > fw.max_telemetry_hz) {
        send_fault(FAULT_CONFIG_OUT_OF_RANGE, f->type, f->seq, true);
        return;
    }
    fw.watchdog_ms = watchdog_ms;
    fw.telemetry_hz = telemetry_hz;
    fw.telemetry_period_us = (1000000u + telemetry_hz / 2u) / telemetry_hz;
    fw.next_telemetry_us = hal_time_us() + fw.telemetry_period_us;
}

/* A frame that passed checks 1 to 6: the version of a handshake (check 7), then the
 * judgement of protocol section 6: direction, handshake, values. */
static void handle(const rx_frame *f) {
    bool handshake_type = f->type == MSG_HELLO || f->type == MSG_HELLO_REPLY;
    if (handshake_type && f->payload[0] != PROTO_VERSION) {
        fw.rejected[REJECT_VERSION] = plus(fw.rejected[REJECT_VERSION], 1);
        if (f->type == MSG_HELLO)
            send_hello_reply(); /* a host can always learn which version this speaks */
        return;
    }
    fw.frames_rx++;
    bool new_session = f->type == MSG_HELLO; /* the host's seq restarts: no frames lost */
    if (fw.rx_seq_known && !new_session)
        fw.rx_seq_gaps = plus(fw.rx_seq_gaps, (uint8_t)(f->seq - fw.rx_expected_seq));
    fw.rx_seq_known = true;
    fw.rx_expected_seq = (uint8_t)(f->seq + 1u);
    if (f->type & 0x80u) {
        send_fault(FAULT_UNEXPECTED_MESSAGE, f->type, f->seq, true);
        return;
    }
    switch (f->type) {
    case MSG_HELLO:
        fw.handshaken = true;
        fw.last_command_seq = 0;
        send_hello_reply();
        return;
    case MSG_PING: {
        uint8_t p[LEN_PONG];
        memcpy(p, f->payload, 4);
        put_u32(p + 4, hal_time_us());
        send(MSG_PONG, p, sizeof p);
        return;
    }
    case MSG_GET_STATS:
        send_stats();
        return;
    case MSG_STOP: /* stopping is always safe: obeyed before a handshake too */
        brake();
        fw.status = (uint8_t)((fw.status | STATUS_STOPPED) & ~STATUS_WATCHDOG_TRIPPED);
        command_applied(f->seq);
        return;
    default:
        break;
    }
    if (!fw.handshaken) {
        send_fault(FAULT_HANDSHAKE_REQUIRED, f->type, f->seq, true);
        return;
    }
    if (f->type == MSG_SET_WHEEL_SPEEDS)
        set_wheel_speeds(f);
    else if (f->type == MSG_CONFIGURE)
        configure(f);
}

/* --- time ---------------------------------------------------------------------------- */
static void control(uint32_t now_us) {
    bool fault = hal_motor_fault();
    if (fault && !fw.motor_fault) {
        brake();
        fw.status |= STATUS_MOTOR_FAULT;
        send_fault(FAULT_MOTOR_FAULT, 0, 0, false); /* a driver fault is never held back */
    } else if (!fault && fw.motor_fault) {
        fw.status &= (uint8_t)~STATUS_MOTOR_FAULT;
    }
    fw.motor_fault = fault;
    const float dt_s = (float)CONTROL_PERIOD_US * 1e-6f;
    for (uint8_t w = 0; w < 2; w++)
        hal_motor_drive(w, wheel_update(&fw.wheel[w], &wheel_config, encoder(w), dt_s));
    if (++fw.controls_since_imu >= IMU_EVERY_CONTROLS) {
        fw.controls_since_imu = 0;
        float gyro[3], accel[3];
        if (hal_imu_read(gyro, accel)) {
            memcpy(fw.gyro, gyro, sizeof gyro);
            memcpy(fw.accel, accel, sizeof accel);
            fw.imu_valid = true;
            fw.gyro_z_sum += gyro[2];
            fw.gyro_z_samples++;
        }
    }
    (void)now_us;
}

void fw_init(void) {
    memset(&fw, 0, sizeof fw);
    rx_init(&fw.rx);
    uint32_t now = hal_time_us();
    fw.status = STATUS_STOPPED;
    fw.watchdog_ms = BOARD_WATCHDOG_MS;
    fw.telemetry_hz = BOARD_TELEMETRY_HZ;
    uint32_t per_s = hal_uart_baud() / 10u * TELEMETRY_LINK_SHARE_NUM / TELEMETRY_LINK_SHARE_DEN;
    uint32_t cap = per_s / (LEN_TELEMETRY + 6u);
    fw.max_telemetry_hz = (uint16_t)(cap < TELEMETRY_HZ_MAX ? cap : TELEMETRY_HZ_MAX);
    fw.telemetry_period_us = (1000000u + fw.telemetry_hz / 2u) / fw.telemetry_hz;
    fw.next_telemetry_us = now + fw.telemetry_period_us;
    fw.next_control_us = now + CONTROL_PERIOD_US;
    fw.last_command_us = now; /* the watchdog counts from boot */
    fw.fault_bucket_us = FAULT_REPLY_BURST * FAULT_TOKEN_US;
    fw.fault_bucket_at_us = now;
    for (uint8_t w = 0; w < 2; w++)
        wheel_init(&fw.wheel[w], encoder(w));
    brake();
    static const uint8_t delimiter = 0;
    hal_uart_write(&delimiter, 1); /* drop whatever partial frame the host holds */
}

void fw_poll(void) {
    int16_t byte;
    while ((byte = hal_uart_read()) >= 0) {
        rx_frame frame;
        int8_t result = rx_byte(&fw.rx, (uint8_t)byte, &frame);
        if (result == RX_FRAME) {
            handle(&frame);
        } else if (result > 0) {
            fw.rejected[result] = plus(fw.rejected[result], 1);
            fw.status |= STATUS_RX_ERROR;
        }
    }
    uint32_t now = hal_time_us();
    if (!(fw.status & STATUS_WATCHDOG_TRIPPED) &&
        due(now, fw.last_command_us + (uint32_t)fw.watchdog_ms * 1000u)) {
        brake();
        fw.status |= STATUS_WATCHDOG_TRIPPED;
        fw.watchdog_trips = plus(fw.watchdog_trips, 1);
    }
    if (due(now, fw.next_control_us)) {
        control(now);
        fw.next_control_us += CONTROL_PERIOD_US;
        if (due(now, fw.next_control_us)) /* fell behind: no burst to catch up */
            fw.next_control_us = now + CONTROL_PERIOD_US;
    }
    if (due(now, fw.next_telemetry_us)) {
        send_telemetry(now);
        fw.next_telemetry_us += fw.telemetry_period_us;
        if (due(now, fw.next_telemetry_us))
            fw.next_telemetry_us = now + fw.telemetry_period_us;
    }
}
