/* The ATmega328P's motor outputs to the TB6612FNG: Timer1 PWM on PWMA (OC1A) and PWMB
 * (OC1B), direction on AIN1/AIN2 and BIN1/BIN2, STBY held high (driver on). */
#include <avr/io.h>

#include "hal_avr.h"

void hal_avr_motor_init(void)
{
    /* Both inputs of each bridge high: short brake until the core drives. Set before
     * the pins become outputs so they never pass through another state. */
    AVR_AIN1_PORT |= _BV(AVR_AIN1_BIT);
    AVR_AIN2_PORT |= _BV(AVR_AIN2_BIT);
    AVR_BIN1_PORT |= _BV(AVR_BIN1_BIT);
    AVR_BIN2_PORT |= _BV(AVR_BIN2_BIT);
    AVR_STBY_PORT |= _BV(AVR_STBY_BIT);
    AVR_AIN1_DDR |= _BV(AVR_AIN1_BIT);
    AVR_AIN2_DDR |= _BV(AVR_AIN2_BIT);
    AVR_BIN1_DDR |= _BV(AVR_BIN1_BIT);
    AVR_BIN2_DDR |= _BV(AVR_BIN2_BIT);
    AVR_STBY_DDR |= _BV(AVR_STBY_BIT);

    /* PWM pins low as plain outputs; the timer takes them over below. */
    PORTB &= (uint8_t)~(_BV(PB1) | _BV(PB2));
    DDRB |= _BV(PB1) | _BV(PB2);

    OCR1A = 0;
    OCR1B = 0;
    /* Fast PWM 8-bit (WGM1 = 5: WGM10 + WGM12, TOP 0xFF), non-inverting on OC1A and
     * OC1B (COM1x = 2: cleared on compare, set at BOTTOM), clk/8: 16 MHz / 8 / 256 =
     * 7812.5 Hz (the TB6612FNG takes up to 100 kHz). */
    TCCR1A = _BV(COM1A1) | _BV(COM1B1) | _BV(WGM10);
    TCCR1B = _BV(WGM12) | _BV(CS11);
}

/* Direction changes set the input that goes high before clearing the one that goes low,
 * so the bridge passes through brake (H/H), never through coast (L/L). */
void hal_motor_drive(uint8_t wheel, int16_t duty)
{
    if (duty > HAL_DUTY_MAX) {
        duty = HAL_DUTY_MAX;
    } else if (duty < -HAL_DUTY_MAX) {
        duty = -HAL_DUTY_MAX;
    }
    uint8_t pwm = (uint8_t)(duty < 0 ? -duty : duty);

    if (wheel == HAL_WHEEL_LEFT) {
        if (duty > 0) {
            AVR_AIN1_PORT |= _BV(AVR_AIN1_BIT);
            AVR_AIN2_PORT &= (uint8_t)~_BV(AVR_AIN2_BIT);
        } else if (duty < 0) {
            AVR_AIN2_PORT |= _BV(AVR_AIN2_BIT);
            AVR_AIN1_PORT &= (uint8_t)~_BV(AVR_AIN1_BIT);
        } else {
            AVR_AIN1_PORT |= _BV(AVR_AIN1_BIT); /* short brake; PWM does not matter */
            AVR_AIN2_PORT |= _BV(AVR_AIN2_BIT);
        }
        OCR1A = pwm;
    } else if (wheel == HAL_WHEEL_RIGHT) {
        if (duty > 0) {
            AVR_BIN1_PORT |= _BV(AVR_BIN1_BIT);
            AVR_BIN2_PORT &= (uint8_t)~_BV(AVR_BIN2_BIT);
        } else if (duty < 0) {
            AVR_BIN2_PORT |= _BV(AVR_BIN2_BIT);
            AVR_BIN1_PORT &= (uint8_t)~_BV(AVR_BIN1_BIT);
        } else {
            AVR_BIN1_PORT |= _BV(AVR_BIN1_BIT);
            AVR_BIN2_PORT |= _BV(AVR_BIN2_BIT);
        }
        OCR1B = pwm;
    }
}

bool hal_motor_fault(void)
{
    return false; /* the TB6612FNG has no fault output */
}
