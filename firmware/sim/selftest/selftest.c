/* A self-test firmware for the simavr harness (sim/), not for a robot: it exercises every
 * part of the harness through the board's pins (board/uno_tb6612.h) so that the harness
 * can be proven before the real firmware exists (tests/firmware/test_simavr_harness.py).
 * It is not part of the Makefile's builds; build it with:
 *
 *   avr-gcc -std=gnu99 -Os -g -Wall -Wextra -Werror -mmcu=atmega328p -DF_CPU=16000000UL \
 *       -o selftest.elf firmware/sim/selftest/selftest.c
 *
 * (add -DSELFTEST_BUSY for a variant that never sleeps, to test the harness's pacing).
 *
 * UART0 at 115200 baud (U2X, UBRR 16), interrupt-driven rings; sleeps (idle) whenever it
 * has nothing to do; paints the stack with 0xC5 in .init1. On boot it sends
 * "BOOT <MCUSR hex>". Commands are lines ending in '\n'; each gets one reply line:
 *
 *   E <n>          "E <n>", then echoes the next n bytes verbatim (any byte values)
 *   P <n>          "P <n>", then echoes the next n bytes by polling UCSR0A, interrupts
 *                  off (the way simavr's UART "idle sleep" slows down)
 *   M <l> <r>      duty -255..255 per motor: OCR1A/OCR1B = |duty|, AIN1/AIN2 and BIN1/BIN2
 *                  by sign (0: both high, brake); STBY high            -> "M OK"
 *   Y <0|1>        STBY low/high                                        -> "Y OK"
 *   C              "C <left> <right> <bad>": x4 counts from INT0/PCINT8 and INT1/PCINT9,
 *                  and the transitions that skipped a state
 *   I <fs>         MPU-6050: WHO_AM_I, wake, GYRO_CONFIG/ACCEL_CONFIG full scale fs (0..3),
 *                  CONFIG, SMPLRT_DIV, then a 14-byte burst from ACCEL_XOUT_H
 *                  -> "I <who> <ax> <ay> <az> <temp> <gx> <gy> <gz>" (raw int16)
 *                  or "I ERR <step> <TWSR>"
 *   T              "T <ms> <rx_overruns>": a 1 kHz Timer0 tick count
 *   R              "R <n>": EEPROM byte 0 plus one, written back (runs of the harness
 *                  with the same --eeprom file count up)
 *   K <n>          recurse n levels deep -> "K <lowest SP seen>" (stack report check)
 *   W              "W OK", then hangs with interrupts off under a 15 ms watchdog
 *   H              "H OK", then sleeps with interrupts off under a 15 ms watchdog
 *   X              "X OK", then writes outside RAM (simavr: a crash)
 */
#include <avr/eeprom.h>
#include <avr/interrupt.h>
#include <avr/io.h>
#include <avr/sleep.h>
#include <avr/wdt.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>

/* ---- start-up ---- */

/* Fill the RAM between the static data and the top of RAM with 0xC5 before anything
 * uses the stack, so the harness can see how deep it ever went. In assembly: nothing of
 * C's (r1 = 0, a stack) is set up this early. */
void paint_stack(void) __attribute__((naked, used, section(".init1")));
void paint_stack(void)
{
    __asm__ volatile("ldi r30, lo8(_end)\n\t"
                     "ldi r31, hi8(_end)\n\t"
                     "ldi r24, 0xC5\n\t"
                     "ldi r25, hi8(__stack + 1)\n"
                     "1:\n\t"
                     "st Z+, r24\n\t"
                     "cpi r30, lo8(__stack + 1)\n\t"
                     "cpc r31, r25\n\t"
                     "brne 1b\n\t" ::: "r24", "r25", "r30", "r31", "memory");
}

/* After a watchdog reset the watchdog stays on at 16 ms: turn it off first thing, and
 * keep the reset cause for the boot line. */
uint8_t reset_cause __attribute__((section(".noinit")));
void early_watchdog_off(void) __attribute__((naked, used, section(".init3")));
void early_watchdog_off(void)
{
    reset_cause = MCUSR;
    MCUSR = 0;
    wdt_disable();
}

/* ---- UART ---- */

static volatile uint8_t rx_buf[256], tx_buf[256];
static volatile uint8_t rx_head, rx_tail, tx_head, tx_tail;
static volatile uint16_t rx_overruns;

ISR(USART_RX_vect)
{
    uint8_t c = UDR0;
    uint8_t next = (uint8_t)(rx_head + 1);
    if (next == rx_tail) {
        rx_overruns++;
        return;
    }
    rx_buf[rx_head] = c;
    rx_head = next;
}

ISR(USART_UDRE_vect)
{
    if (tx_head == tx_tail) {
        UCSR0B &= (uint8_t)~_BV(UDRIE0);
        return;
    }
    /* Clear TXC with every byte written, so a set TXC means the last byte has left
     * (drain_tx). FE, DOR and UPE must be written as 0, U2X kept. */
    UCSR0A = _BV(U2X0) | _BV(TXC0);
    UDR0 = tx_buf[tx_tail];
    tx_tail = (uint8_t)(tx_tail + 1);
}

/* Sleep until an interrupt unless `ready` already holds; no interrupt can slip in
 * between the test and the SLEEP (sei takes effect after the next instruction). */
static void idle_until(uint8_t (*ready)(void))
{
#ifdef SELFTEST_BUSY
    /* Built with -DSELFTEST_BUSY: never sleep, to test the harness's pacing of busy
     * firmware. */
    (void)ready;
    return;
#endif
    cli();
    if (!ready()) {
        sleep_enable();
        sei();
        sleep_cpu();
        sleep_disable();
    }
    sei();
}

static uint8_t tx_has_room(void)
{
    return (uint8_t)(tx_head + 1) != tx_tail;
}

static uint8_t rx_has_data(void)
{
    return rx_head != rx_tail;
}

static uint8_t tx_empty(void)
{
    return tx_head == tx_tail && (UCSR0A & _BV(TXC0));
}

static void put_byte(uint8_t c)
{
    while (!tx_has_room()) {
        idle_until(tx_has_room);
    }
    tx_buf[tx_head] = c;
    tx_head = (uint8_t)(tx_head + 1);
    UCSR0B |= _BV(UDRIE0);
}

static void put_str(const char *s)
{
    while (*s) {
        put_byte((uint8_t)*s++);
    }
}

/* Wait until every queued byte is on the wire (only called after sending something). */
static void drain_tx(void)
{
    while (!tx_empty()) {
        idle_until(tx_empty);
    }
}

static int16_t get_byte(void)
{
    if (!rx_has_data()) {
        return -1;
    }
    uint8_t c = rx_buf[rx_tail];
    rx_tail = (uint8_t)(rx_tail + 1);
    return c;
}

/* ---- time ---- */

static volatile uint32_t ticks_ms;

ISR(TIMER0_COMPA_vect)
{
    ticks_ms++;
}

static uint32_t millis(void)
{
    cli();
    uint32_t t = ticks_ms;
    sei();
    return t;
}

/* ---- motors (TB6612FNG) ---- */

static void motor_set(uint8_t ch, int16_t duty)
{
    if (duty > 255) {
        duty = 255;
    }
    if (duty < -255) {
        duty = -255;
    }
    uint8_t mag = (uint8_t)(duty < 0 ? -duty : duty);
    uint8_t in1 = duty >= 0, in2 = duty <= 0; /* 0: both high, short brake */
    if (ch == 0) {
        OCR1A = mag;
        PORTD = (uint8_t)((PORTD & ~(_BV(PD4) | _BV(PD7))) | (in1 ? _BV(PD4) : 0) |
                          (in2 ? _BV(PD7) : 0));
    } else {
        OCR1B = mag;
        PORTB = (uint8_t)((PORTB & ~(_BV(PB0) | _BV(PB4))) | (in1 ? _BV(PB0) : 0) |
                          (in2 ? _BV(PB4) : 0));
    }
}

/* ---- encoders: x4 decoding on every edge of A (INT0/INT1) and B (PCINT8/9) ---- */

static volatile int32_t enc_count[2];
static volatile uint16_t enc_bad;
static uint8_t enc_phase[2];

/* (A << 1 | B) -> position in the Gray cycle 00, 10, 11, 01 (A leads B counting up). */
static const uint8_t phase_of[4] = {0, 3, 1, 2};

static uint8_t read_phase(uint8_t ch)
{
    uint8_t a = ch == 0 ? (PIND >> PD2) & 1u : (PIND >> PD3) & 1u;
    uint8_t b = ch == 0 ? (PINC >> PC0) & 1u : (PINC >> PC1) & 1u;
    return phase_of[(uint8_t)(a << 1 | b)];
}

static void enc_update(uint8_t ch)
{
    uint8_t ph = read_phase(ch);
    uint8_t step = (uint8_t)((ph - enc_phase[ch]) & 3u);
    if (step == 1) {
        enc_count[ch]++;
    } else if (step == 3) {
        enc_count[ch]--;
    } else if (step == 2) {
        enc_bad++;
    }
    enc_phase[ch] = ph;
}

ISR(INT0_vect)
{
    enc_update(0);
}

ISR(INT1_vect)
{
    enc_update(1);
}

ISR(PCINT1_vect)
{
    enc_update(0);
    enc_update(1);
}

/* ---- I2C (TWI master, polled) and the MPU-6050 ---- */

#define MPU_ADDR 0x68u

static uint8_t twi_wait(void)
{
    uint16_t n = 0;
    while (!(TWCR & _BV(TWINT))) {
        if (++n == 0) {
            return 0xFF; /* no answer from the TWI at all */
        }
    }
    return TWSR & 0xF8u;
}

static uint8_t twi_start(void)
{
    TWCR = _BV(TWINT) | _BV(TWSTA) | _BV(TWEN);
    return twi_wait();
}

static uint8_t twi_send(uint8_t b)
{
    TWDR = b;
    TWCR = _BV(TWINT) | _BV(TWEN);
    return twi_wait();
}

static void twi_stop(void)
{
    TWCR = _BV(TWINT) | _BV(TWSTO) | _BV(TWEN);
}

static uint8_t twi_err_step, twi_err_status;

static uint8_t twi_fail(uint8_t step, uint8_t status)
{
    twi_err_step = step;
    twi_err_status = status;
    twi_stop();
    return 0;
}

static uint8_t mpu_write(uint8_t reg, uint8_t v)
{
    uint8_t s;
    if ((s = twi_start()) != 0x08) {
        return twi_fail(1, s);
    }
    if ((s = twi_send(MPU_ADDR << 1)) != 0x18) {
        return twi_fail(2, s);
    }
    if ((s = twi_send(reg)) != 0x28) {
        return twi_fail(3, s);
    }
    if ((s = twi_send(v)) != 0x28) {
        return twi_fail(4, s);
    }
    twi_stop();
    return 1;
}

static uint8_t mpu_read(uint8_t reg, uint8_t *out, uint8_t n)
{
    uint8_t s;
    if ((s = twi_start()) != 0x08) {
        return twi_fail(5, s);
    }
    if ((s = twi_send(MPU_ADDR << 1)) != 0x18) {
        return twi_fail(6, s);
    }
    if ((s = twi_send(reg)) != 0x28) {
        return twi_fail(7, s);
    }
    if ((s = twi_start()) != 0x10) { /* repeated start */
        return twi_fail(8, s);
    }
    if ((s = twi_send((MPU_ADDR << 1) | 1u)) != 0x40) {
        return twi_fail(9, s);
    }
    for (uint8_t i = 0; i < n; i++) {
        uint8_t last = i + 1u == n;
        TWCR = _BV(TWINT) | _BV(TWEN) | (last ? 0 : _BV(TWEA));
        s = twi_wait();
        if (s != (last ? 0x58 : 0x50)) {
            return twi_fail(10, s);
        }
        out[i] = TWDR;
    }
    twi_stop();
    return 1;
}

static void cmd_imu(uint8_t fs)
{
    uint8_t who = 0, d[14];
    char line[96];
    fs &= 3u;
    if (!mpu_read(0x75, &who, 1) || !mpu_write(0x6B, 0x00) || !mpu_write(0x1B, (uint8_t)(fs << 3)) ||
        !mpu_write(0x1C, (uint8_t)(fs << 3)) || !mpu_write(0x1A, 0x03) ||
        !mpu_write(0x19, 0x04) || !mpu_read(0x3B, d, 14)) {
        snprintf(line, sizeof line, "I ERR %u %u\n", twi_err_step, twi_err_status);
        put_str(line);
        return;
    }
    int16_t v[7];
    for (uint8_t i = 0; i < 7; i++) {
        v[i] = (int16_t)((uint16_t)d[2 * i] << 8 | d[2 * i + 1]);
    }
    snprintf(line, sizeof line, "I %u %d %d %d %d %d %d %d\n", who, v[0], v[1], v[2], v[3],
             v[4], v[5], v[6]);
    put_str(line);
}

/* ---- stack depth ---- */

static uint16_t lowest_sp;

static uint8_t __attribute__((noinline)) recurse(uint8_t n)
{
    volatile uint8_t pad[16];
    pad[0] = n;
    uint16_t sp = SP;
    if (sp < lowest_sp) {
        lowest_sp = sp;
    }
    return n ? (uint8_t)(recurse((uint8_t)(n - 1)) + pad[0]) : pad[0];
}

/* ---- commands ---- */

static uint16_t echo_left;

/* Echo n bytes with the UART polled: RXC for each byte in, UDRE for each byte out
 * (clearing TXC with each, as a firmware that watches TXC does). */
static void polled_echo(uint16_t n)
{
    drain_tx();
    cli();
    for (; n; n--) {
        int16_t c = get_byte(); /* what the interrupt took in before, first */
        if (c < 0) {
            while (!(UCSR0A & _BV(RXC0))) {
            }
            c = UDR0;
        }
        while (!(UCSR0A & _BV(UDRE0))) {
        }
        UCSR0A = _BV(U2X0) | _BV(TXC0);
        UDR0 = (uint8_t)c;
    }
    sei();
}

static void command(char *line)
{
    char out[64];
    char *p = line + 1;
    switch (line[0]) {
    case 'E':
        echo_left = (uint16_t)strtoul(p, NULL, 10);
        snprintf(out, sizeof out, "E %u\n", echo_left);
        put_str(out);
        break;
    case 'P': {
        uint16_t n = (uint16_t)strtoul(p, NULL, 10);
        snprintf(out, sizeof out, "P %u\n", n);
        put_str(out);
        polled_echo(n);
        break;
    }
    case 'M': {
        char *end;
        long l = strtol(p, &end, 10);
        long r = strtol(end, NULL, 10);
        motor_set(0, (int16_t)l);
        motor_set(1, (int16_t)r);
        PORTD |= _BV(PD6);
        put_str("M OK\n");
        break;
    }
    case 'Y':
        if (strtol(p, NULL, 10)) {
            PORTD |= _BV(PD6);
        } else {
            PORTD &= (uint8_t)~_BV(PD6);
        }
        put_str("Y OK\n");
        break;
    case 'C': {
        cli();
        int32_t l = enc_count[0], r = enc_count[1];
        uint16_t bad = enc_bad;
        sei();
        snprintf(out, sizeof out, "C %ld %ld %u\n", (long)l, (long)r, bad);
        put_str(out);
        break;
    }
    case 'I':
        cmd_imu((uint8_t)strtoul(p, NULL, 10));
        break;
    case 'T':
        snprintf(out, sizeof out, "T %lu %u\n", (unsigned long)millis(), rx_overruns);
        put_str(out);
        break;
    case 'R': {
        uint8_t n = (uint8_t)(eeprom_read_byte((const uint8_t *)0) + 1u);
        eeprom_update_byte((uint8_t *)0, n);
        snprintf(out, sizeof out, "R %u\n", n);
        put_str(out);
        break;
    }
    case 'K':
        lowest_sp = 0xFFFF;
        recurse((uint8_t)strtoul(p, NULL, 10));
        snprintf(out, sizeof out, "K %u\n", lowest_sp);
        put_str(out);
        break;
    case 'W':
        put_str("W OK\n");
        drain_tx();
        cli();
        wdt_enable(WDTO_15MS);
        for (;;) {
        }
    case 'H':
        put_str("H OK\n");
        drain_tx();
        cli();
        wdt_enable(WDTO_15MS);
        sleep_enable();
        sleep_cpu();
        for (;;) {
        }
    case 'X': {
        put_str("X OK\n");
        drain_tx();
        volatile uint8_t *outside = (volatile uint8_t *)(RAMEND + 0x100u); /* no RAM there */
        *outside = 1;
        break;
    }
    default:
        put_str("? unknown\n");
        break;
    }
}

int main(void)
{
    /* UART0: 115200 baud with U2X (UBRR 16), 8N1, receive interrupt. */
    UBRR0 = 16;
    UCSR0A = _BV(U2X0);
    UCSR0C = _BV(UCSZ01) | _BV(UCSZ00);
    UCSR0B = _BV(RXEN0) | _BV(TXEN0) | _BV(RXCIE0);

    /* Timer0: CTC, 16 MHz / 64 / 250 = 1 kHz. */
    TCCR0A = _BV(WGM01);
    OCR0A = 249;
    TCCR0B = _BV(CS01) | _BV(CS00);
    TIMSK0 = _BV(OCIE0A);

    /* Timer1: 8-bit fast PWM (mode 5) on OC1A/OC1B, non-inverting, 16 MHz / 8 / 256. */
    TCCR1A = _BV(COM1A1) | _BV(COM1B1) | _BV(WGM10);
    TCCR1B = _BV(WGM12) | _BV(CS11);
    OCR1A = 0;
    OCR1B = 0;
    DDRB |= _BV(PB1) | _BV(PB2) | _BV(PB0) | _BV(PB4);
    DDRD |= _BV(PD4) | _BV(PD7) | _BV(PD6);
    motor_set(0, 0);
    motor_set(1, 0);
    PORTD |= _BV(PD6);

    /* Encoders: inputs without pull-ups; INT0/INT1 on any change, PCINT8/9. */
    DDRD &= (uint8_t) ~(_BV(PD2) | _BV(PD3));
    DDRC &= (uint8_t) ~(_BV(PC0) | _BV(PC1));
    enc_phase[0] = read_phase(0);
    enc_phase[1] = read_phase(1);
    EICRA = _BV(ISC00) | _BV(ISC10);
    EIFR = _BV(INTF0) | _BV(INTF1);
    EIMSK = _BV(INT0) | _BV(INT1);
    PCMSK1 = _BV(PCINT8) | _BV(PCINT9);
    PCIFR = _BV(PCIF1);
    PCICR = _BV(PCIE1);

    /* I2C at 400 kHz. */
    TWSR = 0;
    TWBR = (uint8_t)((F_CPU / 400000UL - 16) / 2);

    set_sleep_mode(SLEEP_MODE_IDLE);
    sei();

    char line[48];
    uint8_t len = 0;
    snprintf(line, sizeof line, "BOOT %02x\n", reset_cause);
    put_str(line);

    for (;;) {
        int16_t c;
        while ((c = get_byte()) >= 0) {
            if (echo_left) {
                put_byte((uint8_t)c);
                echo_left--;
                continue;
            }
            if (c == '\n') {
                line[len] = '\0';
                if (len) {
                    command(line);
                }
                len = 0;
            } else if (c != '\r' && len < sizeof line - 1) {
                line[len++] = (char)c;
            }
        }
        idle_until(rx_has_data);
    }
}
