/* The fake hardware layer behind the unit tests (fake_hal.h). */
#include "fake_hal.h"

#include <string.h>

#include "cobs.h"
#include "crc16.h"
#include "fw.h"
#include "hal.h"

uint32_t fake_time_us;
int32_t fake_encoder[2];
int16_t fake_duty[2];
bool fake_imu_ok;
float fake_gyro[3], fake_accel[3];
bool fake_motor_fault;
uint32_t fake_boot_count;
uint16_t fake_tx_room;

static uint8_t in_buf[4096];
static uint16_t in_head, in_tail;
static uint8_t out_buf[16384];
static uint16_t out_len;

void fake_reset(void) {
    fake_time_us = 0;
    memset(fake_encoder, 0, sizeof fake_encoder);
    memset(fake_duty, 0, sizeof fake_duty);
    fake_imu_ok = true;
    fake_gyro[0] = fake_gyro[1] = fake_gyro[2] = 0.0f;
    fake_accel[0] = fake_accel[1] = 0.0f;
    fake_accel[2] = 9.81f;
    fake_motor_fault = false;
    fake_boot_count = 7;
    fake_tx_room = 1024;
    in_head = in_tail = 0;
    out_len = 0;
}

void fake_feed(const uint8_t *bytes, uint16_t len) {
    for (uint16_t i = 0; i < len; i++)
        in_buf[in_tail++ % sizeof in_buf] = bytes[i];
}

void fake_send(uint8_t type, uint8_t seq, const uint8_t *payload, uint8_t len) {
    uint8_t body[64], wire[80];
    body[0] = type;
    body[1] = seq;
    if (len)
        memcpy(body + 2, payload, len);
    uint16_t crc = crc16_ccitt_false(body, (size_t)len + 2u);
    body[len + 2] = (uint8_t)crc;
    body[len + 3] = (uint8_t)(crc >> 8);
    size_t n = cobs_encode(body, (size_t)len + 4u, wire);
    wire[n++] = 0;
    fake_feed(wire, (uint16_t)n);
}

void fake_run_until(uint32_t until_us, uint32_t step_us) {
    do {
        fw_poll();
        if ((int32_t)(until_us - fake_time_us) <= 0)
            break;
        fake_time_us += step_us;
    } while (1);
}

int fake_take(sent_frame *out, int max) {
    int n = 0;
    uint16_t start = 0;
    for (uint16_t i = 0; i < out_len; i++) {
        if (out_buf[i] != 0)
            continue;
        uint8_t raw[80];
        if (i > start && n < max) {
            int16_t size = cobs_decode(out_buf + start, i - start, raw);
            if (size >= 4) {
                out[n].type = raw[0];
                out[n].seq = raw[1];
                out[n].len = (uint8_t)(size - 4);
                memcpy(out[n].payload, raw + 2, (size_t)(size - 4));
                n++;
            }
        }
        start = (uint16_t)(i + 1u);
    }
    out_len = 0;
    return n;
}

int fake_count(uint8_t type, sent_frame *newest) {
    static sent_frame frames[400];
    int n = fake_take(frames, 400), count = 0;
    for (int i = 0; i < n; i++)
        if (frames[i].type == type) {
            count++;
            if (newest)
                *newest = frames[i];
        }
    return count;
}

/* --- hal.h -------------------------------------------------------------------------- */
void hal_init(void) {}
uint32_t hal_time_us(void) { return fake_time_us; }
int16_t hal_uart_read(void) {
    if (in_head == in_tail)
        return -1;
    return in_buf[in_head++ % sizeof in_buf];
}
uint8_t hal_uart_write(const uint8_t *data, uint8_t len) {
    for (uint8_t i = 0; i < len && out_len < sizeof out_buf; i++)
        out_buf[out_len++] = data[i];
    return len;
}
uint16_t hal_uart_tx_free(void) { return fake_tx_room; }
void hal_motor_drive(uint8_t wheel, int16_t duty) { fake_duty[wheel] = duty; }
bool hal_motor_fault(void) { return fake_motor_fault; }
int32_t hal_encoder_count(uint8_t wheel) { return fake_encoder[wheel]; }
bool hal_imu_read(float gyro_rad_s[3], float accel_m_s2[3]) {
    if (!fake_imu_ok)
        return false;
    memcpy(gyro_rad_s, fake_gyro, sizeof fake_gyro);
    memcpy(accel_m_s2, fake_accel, sizeof fake_accel);
    return true;
}
uint32_t hal_boot_count(void) { return fake_boot_count; }
void hal_watchdog_kick(void) {}
void hal_idle(void) {}
uint32_t hal_uart_baud(void) { return 115200u; }
