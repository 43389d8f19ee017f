/* Unit tests of the firmware's portable core, on the fake hardware layer: the codec, the
 * receiver's checks in their order, quadrature, the wheel loop, and the protocol's rules
 * (docs/protocol.md). Run by `make test`, under the address and UB sanitizers. */
#include <math.h>
#include <string.h>

#include "check.h"
#include "cobs.h"
#include "crc16.h"
#include "fake_hal.h"
#include "fw.h"
#include "proto.h"
#include "quadrature.h"
#include "rx.h"
#include "wheel.h"
#include "wire.h"

int check_failures;
int check_count;

static void test_crc_and_cobs(void) {
    CHECK(crc16_ccitt_false((const uint8_t *)"123456789", 9) == 0x29B1u);
    const uint8_t data[] = {0x11, 0x00, 0x00, 0x22, 0x33, 0x00};
    uint8_t stuffed[16], back[16];
    size_t n = cobs_encode(data, sizeof data, stuffed);
    const uint8_t expected[] = {0x02, 0x11, 0x01, 0x03, 0x22, 0x33, 0x01};
    CHECK(n == sizeof expected && memcmp(stuffed, expected, n) == 0);
    CHECK(cobs_decode(stuffed, n, back) == (int16_t)sizeof data && memcmp(back, data, sizeof data) == 0);
    const uint8_t bad[] = {0x05, 0x11, 0x22};
    CHECK(cobs_decode(bad, sizeof bad, back) == -1);
    uint8_t long_run[300], long_stuffed[310], long_back[310];
    for (int i = 0; i < 300; i++)
        long_run[i] = (uint8_t)(i % 255 + 1);
    n = cobs_encode(long_run, sizeof long_run, long_stuffed);
    CHECK(n == 302 && long_stuffed[0] == 0xFF);
    CHECK(cobs_decode(long_stuffed, n, long_back) == 300 && memcmp(long_back, long_run, 300) == 0);
}

static int8_t feed_rx(rx_state *rx, const uint8_t *bytes, size_t len, rx_frame *f) {
    int8_t result = RX_PENDING;
    for (size_t i = 0; i < len; i++) {
        int8_t r = rx_byte(rx, bytes[i], f);
        if (r != RX_PENDING)
            result = r;
    }
    return result;
}

static size_t frame_bytes(uint8_t type, uint8_t seq, const uint8_t *payload, uint8_t len,
                          uint8_t *wire) {
    uint8_t body[64];
    body[0] = type;
    body[1] = seq;
    memcpy(body + 2, payload, len);
    uint16_t crc = crc16_ccitt_false(body, (size_t)len + 2u);
    body[len + 2] = (uint8_t)crc;
    body[len + 3] = (uint8_t)(crc >> 8);
    size_t n = cobs_encode(body, (size_t)len + 4u, wire);
    wire[n++] = 0;
    return n;
}

static void test_receiver_checks_in_order(void) {
    rx_state rx;
    rx_frame f;
    uint8_t wire[80];
    rx_init(&rx);
    const uint8_t ping[4] = {1, 2, 3, 4};
    size_t n = frame_bytes(MSG_PING, 9, ping, 4, wire);
    CHECK(feed_rx(&rx, wire, n, &f) == RX_FRAME && f.type == MSG_PING && f.seq == 9 && f.len == 4);
    CHECK(memcmp(f.payload, ping, 4) == 0);
    const uint8_t two_delimiters[] = {0, 0};
    CHECK(feed_rx(&rx, two_delimiters, 2, &f) == RX_PENDING); /* empty frames: ignored */
    uint8_t oversize[60];
    memset(oversize, 0x01, sizeof oversize);
    oversize[59] = 0;
    CHECK(feed_rx(&rx, oversize, sizeof oversize, &f) == REJECT_OVERSIZE);
    CHECK(feed_rx(&rx, wire, n, &f) == RX_FRAME); /* resynchronised at the delimiter */
    const uint8_t stuffing[] = {0x09, 0x11, 0x22, 0x00};
    CHECK(feed_rx(&rx, stuffing, sizeof stuffing, &f) == REJECT_STUFFING);
    const uint8_t short_frame[] = {0x03, 0x01, 0x02, 0x00};
    CHECK(feed_rx(&rx, short_frame, sizeof short_frame, &f) == REJECT_BAD_LENGTH);
    wire[2] ^= 0x40; /* a corrupted type byte: a CRC error, not an unknown type */
    CHECK(feed_rx(&rx, wire, n, &f) == REJECT_BAD_CRC);
    n = frame_bytes(0x33, 0, ping, 4, wire);
    CHECK(feed_rx(&rx, wire, n, &f) == REJECT_UNKNOWN_TYPE);
    n = frame_bytes(MSG_PING, 0, ping, 3, wire);
    CHECK(feed_rx(&rx, wire, n, &f) == REJECT_BAD_LENGTH);
}

static void test_quadrature(void) {
    const uint8_t up[] = {0, 2, 3, 1, 0, 2, 3, 1, 0};
    int sum = 0;
    for (int i = 0; i < 8; i++)
        sum += quadrature_step(up[i], up[i + 1]);
    CHECK(sum == 8);
    sum = 0;
    for (int i = 8; i > 0; i--)
        sum += quadrature_step(up[i], up[i - 1]);
    CHECK(sum == -8);
    CHECK(quadrature_step(0, 3) == 0 && quadrature_step(2, 2) == 0);
}

static void test_wheel_loop_reaches_the_setpoint_within_the_ramp(void) {
    const wheel_params p = {1440.0f, 40.0f, 25.0f, 0.04f, 0.8f, 0.02f};
    wheel_ctl w;
    wheel_init(&w, 0);
    w.target_rad_s = 10.0f;
    double speed = 0.0, angle = 0.0;
    const double tau = 0.05, no_load = 22.0, dt = 0.005; /* a weaker motor than assumed */
    float peak_step = 0.0f, last_ramped = 0.0f;
    for (int k = 0; k < 400; k++) {
        int32_t count = (int32_t)floor(angle * 1440.0 / (2.0 * M_PI));
        int16_t duty = wheel_update(&w, &p, count, (float)dt);
        float ramp_step = w.ramped_rad_s - last_ramped;
        last_ramped = w.ramped_rad_s;
        peak_step = ramp_step > peak_step ? ramp_step : peak_step;
        for (int i = 0; i < 5; i++) { /* the motor at 1 kHz */
            speed += (duty / 255.0 * no_load - speed) / tau * (dt / 5);
            angle += speed * (dt / 5);
        }
    }
    CHECK(fabs(speed - 10.0) < 0.3);                 /* the integral took up the error */
    CHECK(peak_step <= 40.0f * 0.005f + 1e-5f);      /* never faster than the ramp */
    wheel_brake(&w);
    CHECK(wheel_update(&w, &p, 0, 0.005f) == 0 && w.integral == 0.0f);
}

/* --- the protocol ------------------------------------------------------------------- */
static sent_frame frames[400];

static void boot(void) {
    fake_reset();
    fw_init();
    fake_take(frames, 400);
}

static void hello(uint8_t version, uint8_t seq) {
    fake_send(MSG_HELLO, seq, &version, 1);
}

static void wheels(uint8_t seq, float left, float right) {
    uint8_t p[8];
    put_f32(p, left);
    put_f32(p + 4, right);
    fake_send(MSG_SET_WHEEL_SPEEDS, seq, p, 8);
}

static sent_frame stats(uint8_t seq) {
    sent_frame s;
    fake_take(frames, 400);
    fake_send(MSG_GET_STATS, seq, NULL, 0);
    fw_poll();
    memset(&s, 0, sizeof s);
    fake_count(MSG_STATS, &s);
    return s;
}

static void test_boot_state_and_telemetry_rate(void) {
    boot();
    fake_run_until(1000000u, 1000u);
    sent_frame t;
    int n = fake_count(MSG_TELEMETRY, &t);
    CHECK(n == 50); /* the board's 50 Hz */
    CHECK(t.payload[36] == (STATUS_STOPPED | STATUS_WATCHDOG_TRIPPED));
    CHECK(t.payload[37] == 0);
    CHECK(get_u32(t.payload) == 1000000u);
}

static void test_handshake_is_required_and_other_versions_answered(void) {
    boot();
    wheels(0, 1.0f, 1.0f);
    fw_poll();
    sent_frame f;
    CHECK(fake_count(MSG_FAULT, &f) == 1 && f.payload[0] == FAULT_HANDSHAKE_REQUIRED);
    CHECK(f.payload[1] == MSG_SET_WHEEL_SPEEDS);
    hello(1, 1); /* another version: answered, handshakes nothing */
    fw_poll();
    CHECK(fake_count(MSG_HELLO_REPLY, &f) == 1 && f.payload[0] == PROTO_VERSION);
    CHECK(memcmp(f.payload + 3, "zf-uno\0\0", 8) == 0 && get_u32(f.payload + 11) == 1440u);
    CHECK(get_u16(f.payload + 23) == 200u && get_u16(f.payload + 25) == 50u);
    wheels(2, 1.0f, 1.0f);
    fw_poll();
    CHECK(fake_count(MSG_FAULT, &f) == 1 && f.payload[0] == FAULT_HANDSHAKE_REQUIRED);
    hello(PROTO_VERSION, 0);
    wheels(1, 1.0f, -1.0f);
    fake_run_until(fake_time_us + 20000u, 1000u);
    CHECK(fake_count(MSG_TELEMETRY, &f) >= 1 && f.payload[37] == 1 && f.payload[36] == 0);
    sent_frame s = stats(2);
    CHECK(get_u16(s.payload + 24) == 1); /* rx_version */
    /* the new session's seq restarted: no gap there (a HELLO of another version counts
     * as a rejection, never as a gap) */
    CHECK(get_u16(s.payload + 26) == 0);
    CHECK(get_u32(s.payload) == 7u);     /* boot_count */
    CHECK(get_u16(s.payload + 8) == 196u);
}

static void test_commands_clamp_refuse_and_drive(void) {
    boot();
    hello(PROTO_VERSION, 0);
    wheels(1, 100.0f, 5.0f);
    fake_run_until(20000u, 1000u);
    sent_frame t;
    fake_count(MSG_TELEMETRY, &t);
    CHECK(t.payload[36] & STATUS_SPEED_LIMITED);
    CHECK(fake_duty[0] > 0 && fake_duty[1] > 0);
    wheels(2, NAN, 1.0f);
    fw_poll();
    sent_frame f;
    CHECK(fake_count(MSG_FAULT, &f) == 1 && f.payload[0] == FAULT_NON_FINITE_COMMAND && f.payload[2] == 2);
    wheels(3, -3.0f, 3.0f);
    fake_run_until(fake_time_us + 40000u, 1000u);
    fake_count(MSG_TELEMETRY, &t);
    CHECK(!(t.payload[36] & STATUS_SPEED_LIMITED) && t.payload[37] == 3);
    CHECK(fake_duty[0] < 0 && fake_duty[1] > 0);
    fake_send(MSG_STOP, 4, NULL, 0);
    fw_poll();
    CHECK(fake_duty[0] == 0 && fake_duty[1] == 0);
    fake_run_until(fake_time_us + 20000u, 1000u);
    fake_count(MSG_TELEMETRY, &t);
    CHECK(t.payload[36] == STATUS_STOPPED && t.payload[37] == 4);
    fake_send(MSG_TELEMETRY, 5, t.payload, LEN_TELEMETRY); /* the wrong way */
    fw_poll();
    CHECK(fake_count(MSG_FAULT, &f) == 1 && f.payload[0] == FAULT_UNEXPECTED_MESSAGE);
}

static void test_watchdog_trips_on_time(void) {
    boot();
    hello(PROTO_VERSION, 0);
    fake_time_us = 10000u;
    wheels(1, 2.0f, 2.0f);
    fake_run_until(10000u + 199000u, 100u);
    sent_frame t;
    fake_count(MSG_TELEMETRY, &t);
    CHECK(!(t.payload[36] & STATUS_WATCHDOG_TRIPPED));
    fake_run_until(10000u + 200100u, 100u);
    CHECK(fake_duty[0] == 0 && fake_duty[1] == 0);
    fake_run_until(10000u + 240000u, 1000u);
    fake_count(MSG_TELEMETRY, &t);
    CHECK(t.payload[36] & STATUS_WATCHDOG_TRIPPED);
    sent_frame s = stats(2);
    CHECK(get_u16(s.payload + 32) == 1); /* the command came before boot's expiry */
}

static void test_configure_ranges_and_rates(void) {
    boot();
    hello(PROTO_VERSION, 0);
    uint8_t p[4];
    put_u16(p, 500);
    put_u16(p + 2, 197); /* above the link's 196 Hz at 115200 baud */
    fake_send(MSG_CONFIGURE, 1, p, 4);
    fw_poll();
    sent_frame f;
    CHECK(fake_count(MSG_CONFIGURE_REPLY, &f) == 1 && f.payload[0] == FAULT_CONFIG_OUT_OF_RANGE);
    CHECK(f.payload[2] == 1 && get_u16(f.payload + 3) == 200u && get_u16(f.payload + 5) == 50u);
    put_u16(p + 2, 100);
    fake_send(MSG_CONFIGURE, 2, p, 4);
    fw_poll();
    CHECK(fake_count(MSG_CONFIGURE_REPLY, &f) == 1 && f.payload[0] == 0 &&
          get_u16(f.payload + 3) == 500u && get_u16(f.payload + 5) == 100u);
    uint32_t from = fake_time_us;
    fake_run_until(from + 1000000u, 1000u);
    CHECK(fake_count(MSG_TELEMETRY, NULL) == 100);
    hello(PROTO_VERSION, 0);
    fw_poll();
    CHECK(fake_count(MSG_HELLO_REPLY, &f) == 1 && get_u16(f.payload + 23) == 500u &&
          get_u16(f.payload + 25) == 100u);
}

static void nan_wheels(uint8_t seq) {
    uint8_t p[8];
    put_u32(p, 0x7FC00000u); /* NaN */
    put_f32(p + 4, 1.0f);
    fake_send(MSG_SET_WHEEL_SPEEDS, seq, p, 8);
}

static void test_faults_are_rate_limited(void) {
    boot();
    hello(PROTO_VERSION, 0);
    for (uint8_t k = 1; k <= 10; k++)
        nan_wheels(k); /* each one a FAULT, but a burst of 5 */
    fw_poll();
    CHECK(fake_count(MSG_FAULT, NULL) == 5);
    fake_time_us += 100000u; /* 0.1 s: two tokens back */
    for (uint8_t k = 11; k <= 20; k++)
        nan_wheels(k);
    fw_poll();
    CHECK(fake_count(MSG_FAULT, NULL) == 2);
    sent_frame s = stats(21);
    CHECK(get_u16(s.payload + 28) == 7 && get_u16(s.payload + 30) == 13);
    CHECK(get_u32(s.payload + 10) == 22u); /* frames_rx: HELLO, the twenty, this GET_STATS */
    /* a CONFIGURE after the flood still gets its answer: a bucket of its own */
    uint8_t p[4];
    put_u16(p, 5); /* out of range */
    put_u16(p + 2, 50);
    fake_send(MSG_CONFIGURE, 22, p, 4);
    fw_poll();
    sent_frame f;
    CHECK(fake_count(MSG_CONFIGURE_REPLY, &f) == 1 && f.payload[0] == FAULT_CONFIG_OUT_OF_RANGE);
}

static void test_refusals_before_the_handshake_are_never_lost(void) {
    boot();
    for (uint8_t k = 0; k < 10; k++)
        wheels(k, 1.0f, 1.0f);
    fw_poll();
    CHECK(fake_count(MSG_FAULT, NULL) == 5); /* a burst of 5, the newest kept waiting */
    fake_run_until(fake_time_us + 60000u, 1000u);
    sent_frame f;
    CHECK(fake_count(MSG_FAULT, &f) == 1 && f.payload[0] == FAULT_HANDSHAKE_REQUIRED &&
          f.payload[2] == 9);
    sent_frame s = stats(10);
    CHECK(get_u16(s.payload + 28) == 6 && get_u16(s.payload + 30) == 4); /* 4 coalesced */
    fake_send(MSG_STOP, 11, NULL, 0); /* obeyed before any session: no command seq yet */
    fake_run_until(fake_time_us + 25000u, 1000u);
    sent_frame t;
    fake_count(MSG_TELEMETRY, &t);
    CHECK(t.payload[37] == 0 && (t.payload[36] & STATUS_STOPPED));
}

static void test_duplicates_and_rejections_are_not_gaps(void) {
    boot();
    hello(PROTO_VERSION, 0);
    wheels(1, 0.5f, 0.5f);
    wheels(1, 0.5f, 0.5f); /* sent twice */
    const uint8_t corrupt[] = {0x05, 0x99, 0x98, 0x77, 0x00};
    fake_feed(corrupt, sizeof corrupt); /* seq 2, lost to corruption */
    wheels(3, 0.5f, 0.5f);
    wheels(7, 0.5f, 0.5f); /* 4, 5, 6 never came */
    fw_poll();
    sent_frame s = stats(8);
    CHECK(get_u16(s.payload + 34) == 1); /* rx_duplicates */
    CHECK(get_u16(s.payload + 26) == 3); /* rx_seq_gaps: 4, 5, 6; not 2 */
    CHECK(s.len == LEN_STATS);
}

static void test_wiring_corrections(void) {
    boot();
    hello(PROTO_VERSION, 0);
    fake_encoder[0] = 100; /* channel 0 is the right wheel once swapped, its count reversed */
    fake_encoder[1] = 40;
    uint8_t flags = WIRING_SWAPPED | WIRING_LEFT_MOTOR_REVERSED | WIRING_RIGHT_ENCODER_REVERSED;
    fake_send(MSG_SET_WIRING, 1, &flags, 1);
    fw_poll();
    sent_frame f;
    CHECK(fake_count(MSG_CONFIGURE_REPLY, &f) == 1 && f.payload[0] == 0 && f.payload[7] == flags);
    wheels(2, 3.0f, 3.0f);
    fake_run_until(fake_time_us + 25000u, 1000u);
    sent_frame t;
    fake_count(MSG_TELEMETRY, &t);
    CHECK((int32_t)get_u32(t.payload + 4) == 40 && (int32_t)get_u32(t.payload + 8) == -100);
    CHECK(fake_duty[1] < 0 && fake_duty[0] > 0); /* left on channel 1, reversed */
    uint8_t reserved = 0x20;
    fake_send(MSG_SET_WIRING, 3, &reserved, 1);
    fw_poll();
    CHECK(fake_count(MSG_CONFIGURE_REPLY, &f) == 1 && f.payload[0] == FAULT_CONFIG_OUT_OF_RANGE &&
          f.payload[7] == flags);
    hello(PROTO_VERSION, 0); /* stateless: a new session starts as built */
    fw_poll();
    fake_take(frames, 400);
    fake_run_until(fake_time_us + 25000u, 1000u);
    fake_count(MSG_TELEMETRY, &t);
    CHECK((int32_t)get_u32(t.payload + 4) == 100 && (t.payload[36] & STATUS_STOPPED));
}

static void test_a_version_2_session_speaks_version_2(void) {
    boot();
    hello(2, 0);
    fw_poll();
    sent_frame f;
    CHECK(fake_count(MSG_HELLO_REPLY, &f) == 1 && f.payload[0] == 2);
    uint8_t flags = WIRING_SWAPPED;
    fake_send(MSG_SET_WIRING, 1, &flags, 1); /* an unknown type in version 2 */
    uint8_t p[4];
    put_u16(p, 5);
    put_u16(p + 2, 50);
    fake_send(MSG_CONFIGURE, 2, p, 4);
    fw_poll();
    int replies = fake_count(MSG_CONFIGURE_REPLY, NULL);
    CHECK(replies == 0);
    sent_frame s = stats(3);
    CHECK(s.len == LEN_STATS_V2 && get_u16(s.payload + 18) == 1); /* rx_unknown_type */
    hello(1, 4); /* another version: answered with the highest */
    fw_poll();
    CHECK(fake_count(MSG_HELLO_REPLY, &f) == 1 && f.payload[0] == PROTO_VERSION);
}

static void test_a_watchdog_trip_stops(void) {
    boot();
    hello(PROTO_VERSION, 0);
    wheels(1, 1.0f, 1.0f);
    fake_run_until(fake_time_us + 250000u, 1000u);
    sent_frame t;
    fake_count(MSG_TELEMETRY, &t);
    CHECK(t.payload[36] == (STATUS_STOPPED | STATUS_WATCHDOG_TRIPPED));
    fake_send(MSG_STOP, 2, NULL, 0);
    fake_run_until(fake_time_us + 25000u, 1000u);
    fake_count(MSG_TELEMETRY, &t);
    CHECK(t.payload[36] == STATUS_STOPPED && t.payload[37] == 2);
}

static void test_corruption_seq_gaps_and_ping(void) {
    boot();
    hello(PROTO_VERSION, 0);
    const uint8_t garbage[] = {0x05, 0x99, 0x98, 0x00};
    fake_feed(garbage, sizeof garbage);
    fake_run_until(fake_time_us + 21000u, 1000u);
    sent_frame t;
    fake_count(MSG_TELEMETRY, &t);
    CHECK(t.payload[36] & STATUS_RX_ERROR);
    fake_run_until(fake_time_us + 21000u, 1000u);
    fake_count(MSG_TELEMETRY, &t);
    CHECK(!(t.payload[36] & STATUS_RX_ERROR)); /* once, in the next telemetry */
    uint8_t token[4];
    put_u32(token, 0xDEADBEEFu);
    fake_send(MSG_PING, 5, token, 4); /* seq 1..4 lost: one of them the garbage */
    fw_poll();
    sent_frame f;
    CHECK(fake_count(MSG_PONG, &f) == 1 && get_u32(f.payload) == 0xDEADBEEFu &&
          get_u32(f.payload + 4) == fake_time_us);
    sent_frame s = stats(6);
    CHECK(get_u16(s.payload + 26) == 3 && get_u16(s.payload + 20) == 1);
}

static void test_motor_fault_and_clock_wrap(void) {
    boot();
    hello(PROTO_VERSION, 0);
    wheels(1, 2.0f, 2.0f);
    fake_motor_fault = true;
    fake_run_until(fake_time_us + 10000u, 1000u);
    sent_frame f;
    CHECK(fake_duty[0] == 0 && fake_duty[1] == 0);
    fake_count(MSG_FAULT, &f);
    CHECK(f.payload[0] == FAULT_MOTOR_FAULT);
    fake_reset();
    fake_time_us = 0xFFFFFFFFu - 50000u; /* the clock wraps 50 ms after boot */
    fw_init();
    fake_send(MSG_HELLO, 0, (const uint8_t[]){PROTO_VERSION}, 1);
    wheels(1, 1.0f, 1.0f);
    fake_run_until(fake_time_us + 150000u, 1000u);
    sent_frame t;
    CHECK(fake_count(MSG_TELEMETRY, &t) >= 7 && !(t.payload[36] & STATUS_WATCHDOG_TRIPPED));
}

int main(void) {
    test_crc_and_cobs();
    test_receiver_checks_in_order();
    test_quadrature();
    test_wheel_loop_reaches_the_setpoint_within_the_ramp();
    test_boot_state_and_telemetry_rate();
    test_handshake_is_required_and_other_versions_answered();
    test_commands_clamp_refuse_and_drive();
    test_watchdog_trips_on_time();
    test_configure_ranges_and_rates();
    test_faults_are_rate_limited();
    test_refusals_before_the_handshake_are_never_lost();
    test_duplicates_and_rejections_are_not_gaps();
    test_wiring_corrections();
    test_a_version_2_session_speaks_version_2();
    test_a_watchdog_trip_stops();
    test_corruption_seq_gaps_and_ping();
    test_motor_fault_and_clock_wrap();
    printf("%d checks, %d failed\n", check_count, check_failures);
    return check_failures ? 1 : 0;
}
