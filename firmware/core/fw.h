/* The firmware's portable core: everything but the hardware layer (hal/hal.h). A board's
 * main() calls fw_init() once after hal_init(), then fw_poll() each time it wakes. */
#ifndef FW_FW_H
#define FW_FW_H

/* Set the boot state (protocol section 7): wheels held, STOPPED, not handshaken. */
void fw_init(void);

/* Take every byte received, run what is due (watchdog, wheel control, telemetry) and
 * send what is to be sent. Returns quickly; call it again after every wake-up. */
void fw_poll(void);

#endif
