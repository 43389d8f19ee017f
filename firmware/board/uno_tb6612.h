/* The reference board: an Arduino Uno (ATmega328P at 16 MHz) with a TB6612FNG dual
 * H-bridge, two quadrature encoders and an MPU-6050 IMU on I2C, and the robot's constants.
 * A robot with other wiring or other motors gets a header of its own (as
 * linorobot2_hardware keeps one per robot), chosen with `make BOARD=name`.
 *
 * Pin map (Arduino pin, AVR pin, function):
 *   D0  PD0  UART RX (from the host)        D1  PD1  UART TX (to the host)
 *   D2  PD2  left encoder A  (INT0)         A0  PC0  left encoder B  (PCINT8)
 *   D3  PD3  right encoder A (INT1)         A1  PC1  right encoder B (PCINT9)
 *   D9  PB1  left PWM  (TB6612 PWMA, OC1A)  D10 PB2  right PWM (TB6612 PWMB, OC1B)
 *   D4  PD4  TB6612 AIN1                    D7  PD7  TB6612 AIN2
 *   D8  PB0  TB6612 BIN1                    D12 PB4  TB6612 BIN2
 *   D6  PD6  TB6612 STBY (high: driver on)
 *   A4  PC4  I2C SDA (MPU-6050)             A5  PC5  I2C SCL (MPU-6050, address 0x68)
 * Encoder inputs have external pull-ups (most encoder boards have them); the firmware
 * turns no internal pull-up on.
 *
 * Motor direction: AIN1 high, AIN2 low turns the left motor "forward as wired" (positive
 * duty); both high brakes. The same for B. Whether "forward as wired" drives the robot
 * forward is the robot's wiring, corrected by the host (protocol version 3, wiring).
 */
#ifndef FW_BOARD_H
#define FW_BOARD_H

#define BOARD_NAME "zf-uno"       /* firmware_name in HELLO_REPLY, at most 8 characters */
#define BOARD_F_CPU_HZ 16000000UL
#define BOARD_UART_BAUD 115200UL  /* U2X, UBRR 16: 117,647 baud, +2.1 % (any adapter copes) */

/* The robot: encoder counts per wheel revolution after x4 decoding, the wheels' limits. */
#define BOARD_COUNTS_PER_REV 1440UL
#define BOARD_MAX_WHEEL_SPEED_RAD_S 20.0f
#define BOARD_MAX_WHEEL_ACCEL_RAD_S2 40.0f
/* The motor at full duty, no load: the speed controller's feed-forward. */
#define BOARD_NO_LOAD_SPEED_RAD_S 25.0f

/* Defaults of the protocol's settings (HELLO_REPLY reports those in force). */
#define BOARD_WATCHDOG_MS 200u
#define BOARD_TELEMETRY_HZ 50u

/* The TB6612FNG's direction and standby pins, as AVR port, data-direction register and
 * bit (hal/avr reads them; PWM is Timer1's OC1A/OC1B and the encoders' A channels INT0
 * and INT1 on every ATmega328P board, their B channels PCINT8 and PCINT9). */
#define BOARD_AIN1_PORT PORTD
#define BOARD_AIN1_DDR DDRD
#define BOARD_AIN1_BIT PD4
#define BOARD_AIN2_PORT PORTD
#define BOARD_AIN2_DDR DDRD
#define BOARD_AIN2_BIT PD7
#define BOARD_BIN1_PORT PORTB
#define BOARD_BIN1_DDR DDRB
#define BOARD_BIN1_BIT PB0
#define BOARD_BIN2_PORT PORTB
#define BOARD_BIN2_DDR DDRB
#define BOARD_BIN2_BIT PB4
#define BOARD_STBY_PORT PORTD
#define BOARD_STBY_DDR DDRD
#define BOARD_STBY_BIT PD6

/* The MPU-6050: gyro full scale ±2000 °/s, accelerometer ±16 g, I2C address 0x68. */
#define BOARD_IMU_I2C_ADDRESS 0x68u

#endif
