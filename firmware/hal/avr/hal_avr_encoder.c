/* The ATmega328P's wheel encoders: x4 quadrature decoding in interrupts, every edge of
 * both channels. A channels on INT0 (left, PD2) and INT1 (right, PD3), B channels on the
 * pin-change group PCINT8 (left, PC0) and PCINT9 (right, PC1). Counting up when A leads
 * B. No internal pull-ups: the encoder boards have their own (and in simavr a pull-up
 * overrides injected levels on every port write). */
#include <avr/interrupt.h>
#include <avr/io.h>

#include "hal_avr.h"
#include "quadrature.h"

/* The decoding table and its convention (state = A << 1 | B, A leading B counts up, a
 * skipped state counts 0) are the core's, core/quadrature.h, so the unit-tested table and
 * this one cannot drift apart. */
static volatile int32_t encoder_count[2];
static uint8_t encoder_state[2]; /* touched by the ISRs only (and init, before them) */

static inline uint8_t left_state(uint8_t pind, uint8_t pinc)
{
    return (uint8_t)((((unsigned)pind >> AVR_ENC_LEFT_A_BIT) & 1u) << 1 |
                     (((unsigned)pinc >> AVR_ENC_LEFT_B_BIT) & 1u));
}

static inline uint8_t right_state(uint8_t pind, uint8_t pinc)
{
    return (uint8_t)((((unsigned)pind >> AVR_ENC_RIGHT_A_BIT) & 1u) << 1 |
                     (((unsigned)pinc >> AVR_ENC_RIGHT_B_BIT) & 1u));
}

/* Inlined into each ISR: a call from an ISR would make it save every call-clobbered
 * register, doubling its time at the highest edge rates. */
static inline __attribute__((always_inline)) void encoder_step(uint8_t wheel, uint8_t state)
{
    int8_t step = quadrature_step(encoder_state[wheel], state);
    encoder_state[wheel] = state;
    if (step != 0) {
        encoder_count[wheel] += step;
    }
}

/* Each ISR decodes from the pins as they are now, not from which pin changed: an edge
 * another ISR has already taken in decodes as "no change". */
ISR(INT0_vect)
{
    encoder_step(HAL_WHEEL_LEFT, left_state(PIND, PINC));
}

ISR(INT1_vect)
{
    encoder_step(HAL_WHEEL_RIGHT, right_state(PIND, PINC));
}

/* Both B channels share the group's one vector: decode both wheels. */
ISR(PCINT1_vect)
{
    uint8_t pind = PIND;
    uint8_t pinc = PINC;
    encoder_step(HAL_WHEEL_LEFT, left_state(pind, pinc));
    encoder_step(HAL_WHEEL_RIGHT, right_state(pind, pinc));
}

void hal_avr_encoder_init(void)
{
    /* Inputs, pull-ups off (DDR 0, PORT 0). */
    DDRD &= (uint8_t)~(_BV(AVR_ENC_LEFT_A_BIT) | _BV(AVR_ENC_RIGHT_A_BIT));
    PORTD &= (uint8_t)~(_BV(AVR_ENC_LEFT_A_BIT) | _BV(AVR_ENC_RIGHT_A_BIT));
    DDRC &= (uint8_t)~(_BV(AVR_ENC_LEFT_B_BIT) | _BV(AVR_ENC_RIGHT_B_BIT));
    PORTC &= (uint8_t)~(_BV(AVR_ENC_LEFT_B_BIT) | _BV(AVR_ENC_RIGHT_B_BIT));

    uint8_t pind = PIND;
    uint8_t pinc = PINC;
    encoder_state[HAL_WHEEL_LEFT] = left_state(pind, pinc);
    encoder_state[HAL_WHEEL_RIGHT] = right_state(pind, pinc);
    encoder_count[HAL_WHEEL_LEFT] = 0;
    encoder_count[HAL_WHEEL_RIGHT] = 0;

    /* The edge mode first, then clear the flags, then unmask: INT0/INT1 in their reset
     * mode (low level) would fire continuously while a channel rests low. */
    EICRA = _BV(ISC00) | _BV(ISC10);      /* INT0, INT1: any logical change */
    EIFR = _BV(INTF0) | _BV(INTF1);
    EIMSK = _BV(INT0) | _BV(INT1);
    PCMSK1 = _BV(PCINT8) | _BV(PCINT9);   /* PC0, PC1 only; PC4/PC5 are the I2C bus */
    PCIFR = _BV(PCIF1);
    PCICR = _BV(PCIE1);
}

int32_t hal_encoder_count(uint8_t wheel)
{
    if (wheel > HAL_WHEEL_RIGHT) {
        return 0;
    }
    uint8_t sreg = SREG;
    cli(); /* four bytes the ISRs write: read them together */
    int32_t count = encoder_count[wheel];
    SREG = sreg;
    return count;
}
