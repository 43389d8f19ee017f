/* What the ATmega328P hardware layer's files share among themselves (never with the core,
 * which sees hal.h only): the board's pins as AVR registers and bits, and each
 * peripheral's init, which hal_init() calls in order.
 *
 * The pins follow the map in the board header (board/uno_tb6612.h): the direction and
 * standby pins come from its macros, the rest are fixed by the ATmega328P's peripherals. */
#ifndef FW_HAL_AVR_H
#define FW_HAL_AVR_H

#include <stdbool.h>
#include <stdint.h>
#include <avr/io.h>

#include "hal.h"
#include BOARD_HEADER

/* TB6612FNG: PWMA/PWMB are OC1A (PB1) and OC1B (PB2), driven by Timer1; the direction
 * and standby pins are the board's (its header). */
#define AVR_AIN1_PORT BOARD_AIN1_PORT
#define AVR_AIN1_DDR BOARD_AIN1_DDR
#define AVR_AIN1_BIT BOARD_AIN1_BIT
#define AVR_AIN2_PORT BOARD_AIN2_PORT
#define AVR_AIN2_DDR BOARD_AIN2_DDR
#define AVR_AIN2_BIT BOARD_AIN2_BIT
#define AVR_BIN1_PORT BOARD_BIN1_PORT
#define AVR_BIN1_DDR BOARD_BIN1_DDR
#define AVR_BIN1_BIT BOARD_BIN1_BIT
#define AVR_BIN2_PORT BOARD_BIN2_PORT
#define AVR_BIN2_DDR BOARD_BIN2_DDR
#define AVR_BIN2_BIT BOARD_BIN2_BIT
#define AVR_STBY_PORT BOARD_STBY_PORT
#define AVR_STBY_DDR BOARD_STBY_DDR
#define AVR_STBY_BIT BOARD_STBY_BIT

/* Encoders: A channels on the external interrupts, B channels on pin-change group 1.
 * The decoder in hal_avr_encoder.c reads these pins directly. */
#define AVR_ENC_LEFT_A_BIT PD2  /* INT0 */
#define AVR_ENC_RIGHT_A_BIT PD3 /* INT1 */
#define AVR_ENC_LEFT_B_BIT PC0  /* PCINT8 */
#define AVR_ENC_RIGHT_B_BIT PC1 /* PCINT9 */

/* The reset cause: MCUSR as it was at reset, saved in .init3 before it is cleared.
 * hal.h has no accessor; a debugger or the simavr harness reads it by this symbol. */
extern uint8_t hal_avr_reset_cause;

void hal_avr_motor_init(void);   /* hal_avr_motor.c: Timer1 PWM, direction pins, STBY */
void hal_avr_encoder_init(void); /* hal_avr_encoder.c: INT0, INT1, PCINT8/9 */
void hal_avr_uart_init(void);    /* hal_avr_uart.c: UART0 with its rings */
void hal_avr_clock_init(void);   /* hal_avr_clock.c: Timer2, the 1 kHz tick */
void hal_avr_imu_init(void);     /* hal_avr_imu.c: TWI and the MPU-6050; needs the clock
                                  * running and interrupts enabled (its timeouts) */

/* For hal_idle(), called with interrupts disabled: whether a wake-up is already due. */
bool hal_avr_uart_rx_pending(void);
bool hal_avr_tick_pending(void);

#endif
