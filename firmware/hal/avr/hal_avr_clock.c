/* The ATmega328P's clock: Timer2 ticks at 1 kHz, counting milliseconds in its compare
 * interrupt; hal_time_us() adds the timer's count within the millisecond (4 us steps).
 * The tick is also what wakes hal_idle() at least once a millisecond. */
#include <avr/interrupt.h>
#include <avr/io.h>

#include "hal_avr.h"

#if F_CPU != 16000000UL
#error "Timer2 is set for 16 MHz: clk/64 = 4 us per count, 250 counts per millisecond"
#endif

#define CLOCK_TOP 249u /* OCR2A: counts 0..249, 250 x 4 us = 1 ms */

static volatile uint32_t clock_ms;

ISR(TIMER2_COMPA_vect)
{
    clock_ms++;
}

void hal_avr_clock_init(void)
{
    TCCR2B = 0;            /* stopped while it is set up */
    TCCR2A = _BV(WGM21);   /* CTC: count to OCR2A, then back to 0 (WGM2 = 2) */
    TCNT2 = 0;
    OCR2A = CLOCK_TOP;
    TIFR2 = _BV(OCF2A);    /* a stale compare flag (written 1 to clear) */
    TIMSK2 = _BV(OCIE2A);  /* interrupt on compare match A */
    clock_ms = 0;
    TCCR2B = _BV(CS22);    /* start, clk/64 (Timer2's CS2 = 4 is /64, not Timer0's /256) */
}

uint32_t hal_time_us(void)
{
    uint8_t sreg = SREG;
    cli();
    uint32_t ms = clock_ms;
    uint8_t count = TCNT2;
    /* The timer may have passed its compare (and restarted from 0) after the interrupts
     * went off here: the millisecond is counted by the ISR only once they are back on.
     * A pending flag with a low count means it wrapped after clock_ms was current; with
     * a high count (still at TOP) the millisecond has not begun yet. */
    if ((TIFR2 & _BV(OCF2A)) && count < (CLOCK_TOP + 1u) / 2u) {
        ms++;
    }
    SREG = sreg;
    /* Both terms wrap together modulo 2^32 (2^32 x 1000 is 0 modulo 2^32). */
    return ms * 1000u + (uint32_t)count * 4u;
}

bool hal_avr_tick_pending(void)
{
    return (TIFR2 & _BV(OCF2A)) != 0;
}
