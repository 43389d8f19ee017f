/* The motor controller's protocol and control (docs/protocol.md, version 3, and version 2
 * for a host that asks for it): frames in, the handshake, commands, the wiring
 * corrections, the watchdog, the wheel loops, telemetry, STATS, CONFIGURE_REPLY and FAULT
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

/* A token bucket on the MCU clock: a burst of FAULT_REPLY_BURST, then FAULT_REPLIES_PER_S. */
typedef struct {
    uint32_t level_us; /* tokens, in microseconds of refill */
    uint32_t at_us;
} bucket;

/* A reply that waits for its bucket: one slot, the newest replacing the older. */
typedef struct {
    bool waiting;
    uint8_t type;
    uint8_t len;
    uint8_t payload[LEN_CONFIGURE_REPLY];
} pending_reply;

static struct {
    rx_state rx;
    uint8_t tx_seq;
    uint8_t session; /* the protocol version of the host's session, 0 before any */
    uint8_t rx_expected_seq;
    uint8_t rejected_since_good; /* frames rejected since the last that passed (seq rule) */
    uint8_t wiring;              /* SET_WIRING's corrections in force */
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
    uint16_t rx_duplicates;
    bucket faults;             /* the rate-limited FAULTs, all codes together */
    bucket configure_replies;  /* CONFIGURE_REPLY (version 3) */
    bucket handshake_refusals; /* FAULT HANDSHAKE_REQUIRED: never lost, coalesced */
    pending_reply configure_reply_waiting;
    pending_reply handshake_refusal_waiting;
} fw;

static bool due(uint32_t now_us, uint32_t at_us) { return (int32_t)(now_us - at_us) >= 0; }

/* STATS counters saturate at 65535 rather than wrap (protocol section 8). */
static uint16_t plus(uint16_t counter, uint16_t n) {
    return (uint16_t)(counter > 0xFFFFu - n ? 0xFFFFu : counter + n);
}

static void bucket_fill(bucket *b, uint32_t now_us) {
    b->level_us = FAULT_REPLY_BURST * FAULT_TOKEN_US; /* the limiters start full */
    b->at_us = now_us;
}

/* Take a token if there is one (refilled by the time since the last call). */
static bool bucket_take(bucket *b) {
    uint32_t now = hal_time_us();
    uint32_t elapsed = now - b->at_us;
    uint32_t full = FAULT_REPLY_BURST * FAULT_TOKEN_US;
    b->at_us = now;
    b->level_us = elapsed >= full - b->level_us ? full : b->level_us + elapsed;
    if (b->level_us < FAULT_TOKEN_US)
        return false;
    b->level_us -= FAULT_TOKEN_US;
    return true;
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

static void send_hello_reply(uint8_t version) {
    uint8_t p[LEN_HELLO_REPLY];
    memset(p, 0, sizeof p);
    p[0] = version;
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

static void fault_payload(uint8_t *p, uint8_t code, uint8_t related_type, uint8_t related_seq) {
    p[0] = code;
    p[1] = related_type;
    p[2] = related_seq;
    put_u32(p + 3, hal_time_us());
}

/* A FAULT; `limited`: through the shared FAULT bucket (a burst of 5, then 20 a second). */
static void send_fault(uint8_t code, uint8_t related_type, uint8_t related_seq, bool limited) {
    if (limited && !bucket_take(&fw.faults)) {
        fw.faults_suppressed = plus(fw.faults_suppressed, 1);
        return;
    }
    uint8_t p[LEN_FAULT];
    fault_payload(p, code, related_type, related_seq);
    fw.faults_sent = plus(fw.faults_sent, 1);
    send(MSG_FAULT, p, sizeof p);
}

/* Send a reply through its own bucket, or keep it waiting in its slot (replacing an
 * older one, which counts as suppressed): the newest is never lost. */
static void send_or_keep(pending_reply *slot, bucket *b, uint8_t type, const uint8_t *payload,
                         uint8_t len) {
    if (!slot->waiting && bucket_take(b)) {
        if (type == MSG_FAULT)
            fw.faults_sent = plus(fw.faults_sent, 1);
        send(type, payload, len);
        return;
    }
    if (slot->waiting)
        fw.faults_suppressed = plus(fw.faults_suppressed, 1);
    slot->waiting = true;
    slot->type = type;
    slot->len = len;
    memcpy(slot->payload, payload, len);
}

static void send_waiting(pending_reply *slot, bucket *b) {
    if (slot->waiting && bucket_take(b)) {
        slot->waiting = false;
        if (slot->type == MSG_FAULT)
            fw.faults_sent = plus(fw.faults_sent, 1);
        send(slot->type, slot->payload, slot->len);
    }
}

static void refuse_before_handshake(const rx_frame *f) {
    uint8_t p[LEN_FAULT];
    fault_payload(p, FAULT_HANDSHAKE_REQUIRED, f->type, f->seq);
    send_or_keep(&fw.handshake_refusal_waiting, &fw.handshake_refusals, MSG_FAULT, p, sizeof p);
}

/* Version 3: the values in force after judging a CONFIGURE or SET_WIRING. */
static void send_configure_reply(uint8_t result, const rx_frame *f) {
    uint8_t p[LEN_CONFIGURE_REPLY];
    p[0] = result;
    p[1] = f->type;
    p[2] = f->seq;
    put_u16(p + 3, fw.watchdog_ms);
    put_u16(p + 5, fw.telemetry_hz);
    p[7] = fw.wiring;
    send_or_keep(&fw.configure_reply_waiting, &fw.configure_replies, MSG_CONFIGURE_REPLY, p,
                 sizeof p);
}

static void send_stats(void) {
    uint8_t p[LEN_STATS]; /* a version-2 session gets the first LEN_STATS_V2 bytes */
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
    put_u16(p + 34, fw.rx_duplicates);
    send(MSG_STATS, p, fw.session == 2u ? LEN_STATS_V2 : LEN_STATS);
}

/* The wheel's encoder count, corrected for the wiring (SET_WIRING): swapped channels
 * first, then the sign of the wheel as seen after the swap. */
static uint8_t channel_of(uint8_t wheel) {
    return (fw.wiring & WIRING_SWAPPED) ? (uint8_t)(1u - wheel) : wheel;
}

static int32_t encoder(uint8_t wheel) {
    int32_t count = hal_encoder_count(channel_of(wheel));
    uint8_t reversed = wheel == HAL_WHEEL_LEFT ? WIRING_LEFT_ENCODER_REVERSED
                                               : WIRING_RIGHT_ENCODER_REVERSED;
    return (fw.wiring & reversed) ? (int32_t)(0u - (uint32_t)count) : count;
}

static void drive(uint8_t wheel, int16_t duty) {
    uint8_t reversed = wheel == HAL_WHEEL_LEFT ? WIRING_LEFT_MOTOR_REVERSED
                                               : WIRING_RIGHT_MOTOR_REVERSED;
    hal_motor_drive(channel_of(wheel), (fw.wiring & reversed) ? (int16_t)-duty : duty);
}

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
    fw.status |= STATUS_STOPPED; /* held at zero until a SET_WHEEL_SPEEDS lifts it */
}

static void command_applied(uint8_t seq) {
    fw.last_command_us = hal_time_us();
    if (fw.session) /* a STOP obeyed before any session leaves it 0 */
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

static bool configure(const rx_frame *f) {
    uint16_t watchdog_ms = get_u16(f->payload), telemetry_hz = get_u16(f->payload + 2);
    if (watchdog_ms < WATCHDOG_MS_MIN || watchdog_ms > WATCHDOG_MS_MAX ||
        telemetry_hz < TELEMETRY_HZ_MIN || telemetry_hz > fw.max_telemetry_hz)
        return false;
    fw.watchdog_ms = watchdog_ms;
    fw.telemetry_hz = telemetry_hz;
    fw.telemetry_period_us = (1000000u + telemetry_hz / 2u) / telemetry_hz;
    fw.next_telemetry_us = hal_time_us() + fw.telemetry_period_us;
    return true;
}

/* What the wheel loops mean changes with the wiring: brake, and restart them from the
 * corrected counts. */
static void set_wiring(uint8_t flags) {
    fw.wiring = flags;
    brake();
    for (uint8_t w = 0; w < 2; w++)
        wheel_init(&fw.wheel[w], encoder(w));
}

/* The seq rules of protocol section 4, for a frame that passed every check. */
static void track_seq(const rx_frame *f, bool opens_session) {
    uint8_t rejected = fw.rejected_since_good;
    fw.rejected_since_good = 0;
    if (opens_session) { /* the host's seq restarts with its session: no frames lost */
        fw.rx_expected_seq = (uint8_t)(f->seq + 1u);
        return;
    }
    if (!fw.session)
        return; /* before any session nothing is counted as lost */
    uint8_t ahead = (uint8_t)(f->seq - fw.rx_expected_seq);
    if (ahead >= 128u) { /* a repeat or an old frame: acted on, the order unchanged */
        fw.rx_duplicates = plus(fw.rx_duplicates, 1);
        return;
    }
    if (ahead > rejected) /* a rejected frame is counted once, as its rejection */
        fw.rx_seq_gaps = plus(fw.rx_seq_gaps, (uint16_t)(ahead - rejected));
    fw.rx_expected_seq = (uint8_t)(f->seq + 1u);
}

static void note_rejected(void) {
    if (fw.rejected_since_good < 0xFFu)
        fw.rejected_since_good++;
}

/* A frame that passed checks 1 to 6: the version of a handshake (check 7), then the
 * judgement of protocol section 6: direction, handshake, values. */
static void handle(const rx_frame *f) {
    if (f->type == MSG_HELLO || f->type == MSG_HELLO_REPLY) {
        uint8_t version = f->payload[0];
        if (version < PROTO_VERSION_OLDEST || version > PROTO_VERSION) {
            fw.rejected[REJECT_VERSION] = plus(fw.rejected[REJECT_VERSION], 1);
            note_rejected();
            if (f->type == MSG_HELLO)
                send_hello_reply(PROTO_VERSION); /* a host can always learn what this speaks */
            return;
        }
    }
    fw.frames_rx++;
    bool opens_session = f->type == MSG_HELLO;
    track_seq(f, opens_session);
    if (f->type & 0x80u) {
        send_fault(FAULT_UNEXPECTED_MESSAGE, f->type, f->seq, true);
        return;
    }
    switch (f->type) {
    case MSG_HELLO: /* a session of the version asked for: 2 or 3 */
        /* what the last session left waiting is not this one's: dropped, and counted */
        if (fw.configure_reply_waiting.waiting)
            fw.faults_suppressed = plus(fw.faults_suppressed, 1);
        if (fw.handshake_refusal_waiting.waiting)
            fw.faults_suppressed = plus(fw.faults_suppressed, 1);
        fw.configure_reply_waiting.waiting = fw.handshake_refusal_waiting.waiting = false;
        fw.session = f->payload[0];
        fw.rx.version = fw.session;
        fw.last_command_seq = 0;
        if (fw.wiring)
            set_wiring(0); /* stateless: the host sends its corrections after each HELLO */
        send_hello_reply(fw.session);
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
        fw.status &= (uint8_t)~STATUS_WATCHDOG_TRIPPED; /* the host is back */
        command_applied(f->seq);
        return;
    default:
        break;
    }
    if (!fw.session) {
        refuse_before_handshake(f);
        return;
    }
    if (f->type == MSG_SET_WHEEL_SPEEDS) {
        set_wheel_speeds(f);
    } else if (f->type == MSG_CONFIGURE) {
        bool applied = configure(f);
        if (fw.session >= 3u)
            send_configure_reply(applied ? 0u : FAULT_CONFIG_OUT_OF_RANGE, f);
        else if (!applied)
            send_fault(FAULT_CONFIG_OUT_OF_RANGE, f->type, f->seq, true);
    } else if (f->type == MSG_SET_WIRING) { /* known in version-3 sessions only */
        uint8_t flags = f->payload[0];
        bool valid = (flags & (uint8_t)~WIRING_ALL) == 0;
        if (valid)
            set_wiring(flags);
        send_configure_reply(valid ? 0u : FAULT_CONFIG_OUT_OF_RANGE, f);
    }
}

/* --- time ---------------------------------------------------------------------------- */
static void control(void) {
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
        drive(w, wheel_update(&fw.wheel[w], &wheel_config, encoder(w), dt_s));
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
}

void fw_init(void) {
    memset(&fw, 0, sizeof fw);
    rx_init(&fw.rx);
    uint32_t now = hal_time_us();
    fw.status = STATUS_STOPPED;
    fw.watchdog_ms = BOARD_WATCHDOG_MS;
    uint32_t per_s = hal_uart_baud() / 10u * TELEMETRY_LINK_SHARE_NUM / TELEMETRY_LINK_SHARE_DEN;
    uint32_t cap = per_s / (LEN_TELEMETRY + 6u);
    fw.max_telemetry_hz = (uint16_t)(cap < TELEMETRY_HZ_MAX ? cap : TELEMETRY_HZ_MAX);
    /* a default the link cannot carry is clamped to it, and reported so */
    fw.telemetry_hz = BOARD_TELEMETRY_HZ < fw.max_telemetry_hz ? BOARD_TELEMETRY_HZ
                                                               : fw.max_telemetry_hz;
    fw.telemetry_period_us = (1000000u + fw.telemetry_hz / 2u) / fw.telemetry_hz;
    fw.next_telemetry_us = now + fw.telemetry_period_us;
    fw.next_control_us = now + CONTROL_PERIOD_US;
    fw.last_command_us = now; /* the watchdog counts from boot */
    bucket_fill(&fw.faults, now);
    bucket_fill(&fw.configure_replies, now);
    bucket_fill(&fw.handshake_refusals, now);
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
            note_rejected();
        }
    }
    send_waiting(&fw.configure_reply_waiting, &fw.configure_replies);
    send_waiting(&fw.handshake_refusal_waiting, &fw.handshake_refusals);
    uint32_t now = hal_time_us();
    if (!(fw.status & STATUS_WATCHDOG_TRIPPED) &&
        due(now, fw.last_command_us + (uint32_t)fw.watchdog_ms * 1000u)) {
        brake(); /* STOPPED, and WATCHDOG_TRIPPED: the brake is the watchdog's */
        fw.status |= STATUS_WATCHDOG_TRIPPED;
        fw.watchdog_trips = plus(fw.watchdog_trips, 1);
    }
    if (due(now, fw.next_control_us)) {
        control();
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
