/* The simavr harness's TB6612FNG and quadrature encoders (see drive.h). The duty is read
 * from Timer1's registers, not from the PWM pin's edges: port writes glitch the pin as
 * simavr shows it. The encoders are driven one edge at a time on the pins' IRQs. */
#include "drive.h"

#include <stdio.h>

#include "avr_extint.h"
#include "avr_ioport.h"
#include "sim_time.h"

/* ATmega328P data-space addresses. */
enum {
    REG_PINB = 0x23, REG_DDRB = 0x24, REG_PORTB = 0x25,
    REG_PINC = 0x26, REG_DDRC = 0x27, REG_PORTC = 0x28,
    REG_PIND = 0x29, REG_DDRD = 0x2A, REG_PORTD = 0x2B,
    REG_TCCR1A = 0x80, REG_TCCR1B = 0x81,
    REG_ICR1L = 0x86, REG_ICR1H = 0x87,
    REG_OCR1AL = 0x88, REG_OCR1AH = 0x89, REG_OCR1BL = 0x8A, REG_OCR1BH = 0x8B,
};

/* The pin map of board/uno_tb6612.h. */
#define PWMA_PB 1 /* OC1A */
#define PWMB_PB 2 /* OC1B */
#define AIN1_PD 4
#define AIN2_PD 7
#define BIN1_PB 0
#define BIN2_PB 4
#define STBY_PD 6
#define ENC_L_A_PD 2 /* INT0 */
#define ENC_R_A_PD 3 /* INT1 */
#define ENC_L_B_PC 0 /* PCINT8 */
#define ENC_R_B_PC 1 /* PCINT9 */

/* What an output pin drives: its PORT bit if it is an output, else low (the TB6612's
 * inputs have pull-down resistors, so an undriven input reads low). */
static bool driven_high(const avr_t *avr, int port_reg, int ddr_reg, int bit)
{
    return ((avr->data[ddr_reg] >> bit) & 1u) && ((avr->data[port_reg] >> bit) & 1u);
}

static uint16_t reg16(const avr_t *avr, int low)
{
    return (uint16_t)(avr->data[low] | (avr->data[low + 1] << 8));
}

/* Timer1's PWM duty on OC1A (channel 0) or OC1B (channel 1), 0..1. */
static double pwm_fraction(const avr_t *avr, int channel)
{
    const uint8_t tccr1a = avr->data[REG_TCCR1A];
    const uint8_t tccr1b = avr->data[REG_TCCR1B];
    const unsigned wgm = (tccr1a & 3u) | (((unsigned)tccr1b >> 3 & 3u) << 2);
    const unsigned com = channel == 0 ? (tccr1a >> 6) & 3u : (tccr1a >> 4) & 3u;
    const int pin = channel == 0 ? PWMA_PB : PWMB_PB;
    if ((tccr1b & 7u) == 0 || (com != 2u && com != 3u) || !((avr->data[REG_DDRB] >> pin) & 1u)) {
        return 0.0; /* timer stopped, compare output disconnected, or the pin an input */
    }
    unsigned top;
    switch (wgm) {
    case 1: case 5: top = 0xFFu; break;    /* 8-bit phase correct / fast: the board's mode 5 */
    case 2: case 6: top = 0x1FFu; break;
    case 3: case 7: top = 0x3FFu; break;
    case 8: case 10: case 14: top = reg16(avr, REG_ICR1L); break;
    case 9: case 11: case 15: top = reg16(avr, REG_OCR1AL); break;
    default: return 0.0; /* normal or CTC mode: no PWM */
    }
    if (top == 0) {
        return 0.0;
    }
    unsigned ocr = reg16(avr, channel == 0 ? REG_OCR1AL : REG_OCR1BL);
    if (ocr > top) {
        ocr = top;
    }
    double f = (double)ocr / (double)top;
    return com == 3u ? 1.0 - f : f; /* COM 3 is the inverting mode */
}

double drive_duty(const drive *d, int channel)
{
    const avr_t *avr = d->avr;
    if (!driven_high(avr, REG_PORTD, REG_DDRD, STBY_PD)) {
        return 0.0; /* standby: the outputs are off (coast; the model knows only brake) */
    }
    bool in1, in2;
    if (channel == 0) {
        in1 = driven_high(avr, REG_PORTD, REG_DDRD, AIN1_PD);
        in2 = driven_high(avr, REG_PORTD, REG_DDRD, AIN2_PD);
    } else {
        in1 = driven_high(avr, REG_PORTB, REG_DDRB, BIN1_PB);
        in2 = driven_high(avr, REG_PORTB, REG_DDRB, BIN2_PB);
    }
    if (in1 == in2) {
        return 0.0; /* both high: short brake; both low: stop */
    }
    const double f = pwm_fraction(avr, channel);
    return in1 ? f : -f;
}

/* Gray code, A leading B when counting up: (A,B) 00 -> 10 -> 11 -> 01 -> 00. */
static void levels_of(int32_t count, bool *a, bool *b)
{
    const unsigned phase = (uint32_t)count & 3u;
    *a = phase == 1u || phase == 2u;
    *b = phase >= 2u;
}

static void show_levels(drive_encoder *e)
{
    bool a, b;
    levels_of(e->shown, &a, &b);
    if (a != e->a) {
        e->a = a;
        avr_raise_irq(e->pin_a, a ? 1u : 0u);
    }
    if (b != e->b) {
        e->b = b;
        avr_raise_irq(e->pin_b, b ? 1u : 0u);
    }
}

static avr_cycle_count_t edge_timer(struct avr_t *avr, avr_cycle_count_t when, void *param)
{
    (void)avr;
    drive_encoder *e = param;
    if (e->shown == e->target) {
        return 0;
    }
    e->shown = (int32_t)((uint32_t)e->shown + (e->sign > 0 ? 1u : 0xFFFFFFFFu));
    show_levels(e);
    return e->shown == e->target ? 0 : when + e->interval;
}

void drive_schedule_edges(drive *d)
{
    for (int c = 0; c < 2; c++) {
        drive_encoder *e = &d->enc[c];
        e->target = robot_model_encoder_count(d->model, c);
        /* The difference as the firmware's int32 counter sees it, across a wrap too. */
        const int32_t diff = (int32_t)((uint32_t)e->target - (uint32_t)e->shown);
        if (diff == 0) {
            avr_cycle_timer_cancel(d->avr, edge_timer, e);
            continue;
        }
        e->sign = diff > 0 ? 1 : -1;
        int64_t n = diff > 0 ? (int64_t)diff : -(int64_t)diff;
        if (n > DRIVE_MAX_EDGES_PER_MS) {
            n = DRIVE_MAX_EDGES_PER_MS;
        }
        /* n edges at n equal intervals: the last one lands at the end of the ms. */
        e->interval = d->cycles_per_ms / (avr_cycle_count_t)n;
        avr_cycle_timer_register(d->avr, e->interval, edge_timer, e);
    }

    /* An internal pull-up on an encoder input makes every PORT write force the pin
     * back to 1 in simavr, over the level simulated here: the counts go wrong. */
    if (!d->warned_pullup) {
        const avr_t *avr = d->avr;
        const unsigned pd = avr->data[REG_PORTD] & ~avr->data[REG_DDRD] &
                            ((1u << ENC_L_A_PD) | (1u << ENC_R_A_PD));
        const unsigned pc = avr->data[REG_PORTC] & ~avr->data[REG_DDRC] &
                            ((1u << ENC_L_B_PC) | (1u << ENC_R_B_PC));
        if (pd || pc) {
            fprintf(stderr, "zf-avr-sim: warning: the firmware turned on an internal pull-up "
                            "on an encoder input (PORTD 0x%02x, PORTC 0x%02x): simulated "
                            "encoder levels will be overwritten\n", pd, pc);
            d->warned_pullup = true;
        }
    }
}

void drive_on_reset(drive *d)
{
    /* The pins' IRQs filter repeated values, so raising the same level again would not
     * reach the PIN register: write the bits as simavr's ioport would. */
    static const unsigned bit_a[2] = {ENC_L_A_PD, ENC_R_A_PD};
    static const unsigned bit_b[2] = {ENC_L_B_PC, ENC_R_B_PC};
    uint8_t *pind = &d->avr->data[REG_PIND];
    uint8_t *pinc = &d->avr->data[REG_PINC];
    for (int c = 0; c < 2; c++) {
        const drive_encoder *e = &d->enc[c];
        avr_cycle_timer_cancel(d->avr, edge_timer, &d->enc[c]);
        *pind = (uint8_t)((*pind & ~(1u << bit_a[c])) | ((e->a ? 1u : 0u) << bit_a[c]));
        *pinc = (uint8_t)((*pinc & ~(1u << bit_b[c])) | ((e->b ? 1u : 0u) << bit_b[c]));
    }
    /* INT0/INT1 sense a low level until the firmware picks an edge; simavr's "strict"
     * level mode (which its extint reset turns on again) then re-raises them every cycle
     * while a pin is low, which fires endlessly and corrupts RAM. Non-strict level
     * sensing acts like a falling edge. */
    avr_extint_set_strict_lvl_trig(d->avr, 0, 0);
    avr_extint_set_strict_lvl_trig(d->avr, 1, 0);
}

void drive_attach(drive *d, avr_t *avr, robot_model *model)
{
    d->avr = avr;
    d->model = model;
    d->cycles_per_ms = avr_usec_to_cycles(avr, 1000);
    d->warned_pullup = false;
    d->enc[0].pin_a = avr_io_getirq(avr, AVR_IOCTL_IOPORT_GETIRQ('D'), ENC_L_A_PD);
    d->enc[0].pin_b = avr_io_getirq(avr, AVR_IOCTL_IOPORT_GETIRQ('C'), ENC_L_B_PC);
    d->enc[1].pin_a = avr_io_getirq(avr, AVR_IOCTL_IOPORT_GETIRQ('D'), ENC_R_A_PD);
    d->enc[1].pin_b = avr_io_getirq(avr, AVR_IOCTL_IOPORT_GETIRQ('C'), ENC_R_B_PC);
    for (int c = 0; c < 2; c++) {
        d->enc[c].shown = robot_model_encoder_count(model, c);
        d->enc[c].target = d->enc[c].shown;
        levels_of(d->enc[c].shown, &d->enc[c].a, &d->enc[c].b);
    }
    drive_on_reset(d);
}

