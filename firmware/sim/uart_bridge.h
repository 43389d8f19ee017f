/* The simavr harness's serial link: the AVR's UART0 bridged to a pseudo-terminal, in the
 * harness's one thread (Debian's uart_pty part uses a thread and drops bytes under load).
 *
 * Host to AVR: bytes read from the pty wait in a queue here and are handed to the UART
 * only while simavr's receiver signals XON (room in its FIFO); simavr then delivers them
 * to the firmware at the line rate. A full queue stops reading the pty, so the kernel's
 * buffer and then the host's write() wait: no byte is ever dropped on the way in.
 * AVR to host: every byte the firmware sends is queued and written to the pty. */
#ifndef SIM_UART_BRIDGE_H
#define SIM_UART_BRIDGE_H

#include <stdbool.h>
#include <stddef.h>
#include <stdint.h>

#include "sim_avr.h"

#define UART_BRIDGE_RX_QUEUE 65536u
#define UART_BRIDGE_TX_QUEUE 65536u

typedef struct {
    avr_t *avr;
    int master_fd;
    int slave_fd; /* kept open, so the pty survives the host closing and reopening it */
    char slave_path[64];
    avr_irq_t *irq_input;
    bool xon; /* simavr's receiver can take bytes now */
    uint8_t rx[UART_BRIDGE_RX_QUEUE];
    size_t rx_head, rx_len;
    uint8_t tx[UART_BRIDGE_TX_QUEUE];
    size_t tx_head, tx_len;
    uint64_t tx_dropped; /* firmware bytes lost because the host read nothing for long */
} uart_bridge;

/* Create the pty (raw mode) and connect to UART0's IRQs. Returns 0, or -1 with errno. */
int uart_bridge_open(uart_bridge *b, avr_t *avr);

/* Read what the host has written (without blocking), hand the UART what it can take and
 * write out what the firmware has sent. */
void uart_bridge_poll(uart_bridge *b);

/* Write out what the firmware has sent, as far as the pty takes it. */
void uart_bridge_flush(uart_bridge *b);

/* Wait at most timeout_ns for host bytes (flushing output meanwhile). Returns true if
 * bytes were queued that the UART can take at once (the caller should wake the AVR). */
bool uart_bridge_wait(uart_bridge *b, uint64_t timeout_ns);

/* Hand queued bytes to the UART while it signals XON. */
void uart_bridge_feed(uart_bridge *b);

/* The AVR was reset: its receiver is off until the firmware enables it again. */
void uart_bridge_on_reset(uart_bridge *b);

void uart_bridge_close(uart_bridge *b);

#endif
