/* The unit tests' hardware layer: a clock the test sets, bytes the test feeds, the frames
 * the firmware sent decoded back, encoders and an IMU the test drives. */
#ifndef FW_FAKE_HAL_H
#define FW_FAKE_HAL_H

#include <stdbool.h>
#include <stdint.h>

typedef struct {
    uint8_t type, seq, len;
    uint8_t payload[64];
} sent_frame;

extern uint32_t fake_time_us;
extern int32_t fake_encoder[2];
extern int16_t fake_duty[2];
extern bool fake_imu_ok;
extern float fake_gyro[3], fake_accel[3];
extern bool fake_motor_fault;
extern uint32_t fake_boot_count;
extern uint16_t fake_tx_room; /* what hal_uart_tx_free reports */

void fake_reset(void);
void fake_feed(const uint8_t *bytes, uint16_t len);
/* Encode and feed one frame of the host's: type, seq, payload. */
void fake_send(uint8_t type, uint8_t seq, const uint8_t *payload, uint8_t len);
/* Run fw_poll every `step_us` until `until_us` (the clock moves in those steps). */
void fake_run_until(uint32_t until_us, uint32_t step_us);
/* The frames sent since the last call (decoded), at most `max`; returns how many. */
int fake_take(sent_frame *out, int max);
/* Of the frames sent since the last fake_take: how many of `type`, and the newest one. */
int fake_count(uint8_t type, sent_frame *newest);

#endif
