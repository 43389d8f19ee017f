/* The ATmega328P firmware's entry point: bring up the hardware and the core, then poll
 * the core each time an interrupt wakes the MCU. */
#include "fw.h"
#include "hal.h"

/* OS_main: main never returns, so it need not save the registers a caller would expect
 * preserved (a few bytes of flash and stack). */
int main(void) __attribute__((OS_main));

int main(void)
{
    hal_init();
    fw_init();
    for (;;) {
        fw_poll();
        hal_watchdog_kick();
        hal_idle();
    }
}
