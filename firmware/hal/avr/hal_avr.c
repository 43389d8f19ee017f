/* The ATmega328P hardware layer's system side: hal_init (the order of bring-up), the
 * boot counter in EEPROM, the hardware watchdog, idle sleep, and two start-up hooks that
 * run before main: stack painting (.init1) and disabling the watchdog (.init3). */
#include <avr/eeprom.h>
#include <avr/interrupt.h>
#include <avr/io.h>
#include <avr/sleep.h>
#include <avr/wdt.h>

#include "hal_avr.h"

#define STACK_PAINT 0xC5u
#define BOOT_COUNT_BLANK 0xFFFFFFFFUL /* an erased EEPROM */

static uint32_t EEMEM boot_count_nvm;
static uint32_t boot_count;

/* In .noinit: written in .init3, before .bss is cleared, so it must not be in .bss. */
uint8_t hal_avr_reset_cause __attribute__((section(".noinit")));

/* .init1, before the stack pointer and r1 are set up (.init2) and before .data/.bss:
 * fill the RAM above the variables (from __heap_start: there is no heap, no malloc) up to
 * just below the stack pointer with STACK_PAINT. The stack's high-water mark is then the
 * lowest address no longer holding it, which the simavr harness scans for. Assembly:
 * compiled C would assume r1 = 0, not yet true here. Falls through to .init2. */
void hal_avr_paint_stack(void) __attribute__((naked, used, section(".init1")));
void hal_avr_paint_stack(void)
{
    __asm__ volatile(
        "    ldi r30, lo8(__heap_start)\n"
        "    ldi r31, hi8(__heap_start)\n"
        "    ldi r24, %[paint]\n"
        "    in r26, __SP_L__\n"
        "    in r27, __SP_H__\n"
        "1:  cp r30, r26\n"
        "    cpc r31, r27\n"
        "    brsh 2f\n"
        "    st Z+, r24\n"
        "    rjmp 1b\n"
        "2:\n"
        :
        : [paint] "M"(STACK_PAINT)
        : "r24", "r26", "r27", "r30", "r31", "memory");
}

/* .init3, after the stack and r1 are set up: a watchdog reset leaves the watchdog
 * running with its shortest timeout (16 ms), which would reset again before main. WDRF
 * in MCUSR forces WDE on, so MCUSR is cleared first; its value is kept. (Behind an Uno's
 * Optiboot the bootloader has already read and cleared MCUSR, so this reads 0 there; under
 * simavr or with the firmware flashed by ISP it is the chip's.) */
void hal_avr_disable_watchdog(void) __attribute__((naked, used, section(".init3")));
void hal_avr_disable_watchdog(void)
{
    hal_avr_reset_cause = MCUSR;
    MCUSR = 0;
    wdt_disable();
}

void hal_init(void)
{
    cli();
    hal_avr_motor_init(); /* first: the bridges braked, whatever follows */
    hal_avr_encoder_init();
    hal_avr_uart_init();
    hal_avr_clock_init();
    set_sleep_mode(SLEEP_MODE_IDLE); /* timers, UART and TWI keep running while asleep */

    /* ~3.4 ms per byte written; eeprom_update_dword skips bytes already equal. */
    uint32_t count = eeprom_read_dword(&boot_count_nvm);
    if (count == BOOT_COUNT_BLANK) {
        count = 0;
    }
    boot_count = count + 1u;
    eeprom_update_dword(&boot_count_nvm, boot_count);

    sei();
    hal_avr_imu_init(); /* its timeouts need the clock's interrupt */
    wdt_enable(WDTO_250MS);
}

uint32_t hal_boot_count(void)
{
    return boot_count;
}

void hal_watchdog_kick(void)
{
    wdt_reset();
}

/* The race-free idle: check that nothing is waiting with interrupts off, then `sei` and
 * `sleep` back to back. `sei` takes effect only after the instruction that follows it,
 * so an interrupt that arrives after the check cannot be serviced before the `sleep` (and
 * leave the CPU asleep until the next tick with its work undone): it is serviced after
 * the `sleep` starts, and it wakes the CPU at once. */
void hal_idle(void)
{
    cli();
    if (!hal_avr_uart_rx_pending() && !hal_avr_tick_pending()) {
        sleep_enable();
        sei();
        sleep_cpu();
        sleep_disable();
    }
    sei();
}
