/* The hardware layer the portable core runs on: one implementation per board (hal/avr/
 * for the ATmega328P, hal/hosted/ for Linux with a simulated robot). The core calls
 * nothing else of the hardware; porting the firmware to another MCU (an RP2040, an
 * STM32) is a new implementation of these functions, not a new core.
 *
 * Every function may be called from the main loop only, never from an interrupt, unless
 * it says otherwise. None of them blocks. */
#ifndef FW_HAL_H
#define FW_HAL_H

#include <stdbool.h>
#include <stdint.h>

#define HAL_WHEEL_LEFT 0u
#define HAL_WHEEL_RIGHT 1u

/* Bring up the clock, the UART, PWM, encoders, the I2C bus and the IMU, and increment the
 * boot counter in non-volatile memory (hal_boot_count() returns the new value). Interrupts
 * are enabled when it returns. */
void hal_init(void);

/* The MCU clock in microseconds since hal_init, wrapping modulo 2^32. Monotonic, with a
 * resolution of at most 4 us. */
uint32_t hal_time_us(void);

/* The next byte received on the serial link, or -1 if none is waiting. Bytes arrive
 * into a receive ring from the UART's interrupt; one that arrives while the ring is full
 * is lost (and the frame it belonged to fails its CRC). */
int16_t hal_uart_read(void);

/* Queue bytes for sending; returns how many were queued (all of them, or fewer if the
 * transmit ring is full: the caller sends whole frames only, see hal_uart_tx_free). */
uint8_t hal_uart_write(const uint8_t *data, uint8_t len);

/* Free space in the transmit ring, in bytes. */
uint16_t hal_uart_tx_free(void);

/* Drive one motor: duty in -HAL_DUTY_MAX..HAL_DUTY_MAX, the sign the motor's own
 * direction as wired (the core applies the direction corrections before calling); 0
 * brakes (both H-bridge inputs high: short brake). */
#define HAL_DUTY_MAX 255
void hal_motor_drive(uint8_t wheel, int16_t duty);

/* Whether the motor driver reports a fault (a TB6612FNG has no fault output: always
 * false there; the hosted build can inject one). */
bool hal_motor_fault(void);

/* A wheel's encoder count as decoded (x4 quadrature), cumulative since boot, wrapping
 * as int32, the sign as wired (the core corrects it). */
int32_t hal_encoder_count(uint8_t wheel);

/* One IMU sample in the body frame (x forward, y left, z up): rad/s and m/s^2. Returns
 * false, leaving the arrays as they were, if the sensor could not be read. */
bool hal_imu_read(float gyro_rad_s[3], float accel_m_s2[3]);

/* Power-ups of this MCU, kept in non-volatile memory (incremented by hal_init). */
uint32_t hal_boot_count(void);

/* Feed the hardware watchdog, which resets the MCU if the main loop stops calling this. */
void hal_watchdog_kick(void);

/* Sleep until the next interrupt (a byte, a timer tick). Returns at once if one is
 * already pending. */
void hal_idle(void);

/* The baud rate of the serial link, for the telemetry rate the link can carry. */
uint32_t hal_uart_baud(void);

#endif
