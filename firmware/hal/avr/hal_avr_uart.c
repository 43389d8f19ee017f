/* The ATmega328P's serial link: UART0, 8N1 at BOARD_UART_BAUD with double speed (U2X),
 * a receive ring filled by the RX-complete interrupt and a transmit ring drained by the
 * data-register-empty interrupt.
 *
 * Each ring has one writer and one reader (an ISR on one side, the main loop on the
 * other) and free-running 8-bit indices: the fill is head - tail modulo 256, the slot
 * index & (size - 1). Each side writes only its own index, a single byte, so neither
 * needs the interrupts off. */
#include <avr/interrupt.h>
#include <avr/io.h>

#include "hal_avr.h"

#define RX_SIZE 64u
#define TX_SIZE 128u

/* Powers of two that divide 256, for the free-running indices. */
typedef char rx_size_must_divide_256[(RX_SIZE & (RX_SIZE - 1u)) == 0 && RX_SIZE <= 128u ? 1 : -1];
typedef char tx_size_must_divide_256[(TX_SIZE & (TX_SIZE - 1u)) == 0 && TX_SIZE <= 128u ? 1 : -1];

/* UBRR for U2X mode (8 samples a bit), rounded to nearest: 16 for 115200 at 16 MHz
 * (117,647 baud, +2.1 %); 7, 3, 1 for 250 k, 500 k, 1 M (exact). */
#define UART_UBRR ((F_CPU + 4u * BOARD_UART_BAUD) / (8u * BOARD_UART_BAUD) - 1u)
typedef char ubrr_must_fit_12_bits[UART_UBRR <= 4095u ? 1 : -1];

static volatile uint8_t rx_buf[RX_SIZE];
static volatile uint8_t rx_head; /* written by the RX ISR */
static volatile uint8_t rx_tail; /* written by hal_uart_read */
static volatile uint8_t tx_buf[TX_SIZE];
static volatile uint8_t tx_head; /* written by hal_uart_write */
static volatile uint8_t tx_tail; /* written by the UDRE ISR */

ISR(USART_RX_vect)
{
    uint8_t byte = UDR0; /* read even when full: it clears the interrupt */
    uint8_t head = rx_head;
    if ((uint8_t)(head - rx_tail) < RX_SIZE) {
        rx_buf[head & (RX_SIZE - 1u)] = byte;
        rx_head = (uint8_t)(head + 1u);
    }
}

ISR(USART_UDRE_vect)
{
    uint8_t tail = tx_tail;
    if (tail != tx_head) {
        UDR0 = tx_buf[tail & (TX_SIZE - 1u)];
        tail = (uint8_t)(tail + 1u);
        tx_tail = tail;
    }
    if (tail == tx_head) {
        /* Empty: stop the interrupt (UDRE stays set while the register is empty) until
         * hal_uart_write queues more. */
        UCSR0B &= (uint8_t)~_BV(UDRIE0);
    }
}

void hal_avr_uart_init(void)
{
    rx_head = rx_tail = 0;
    tx_head = tx_tail = 0;
    /* U2X and the frame format before UBRR: the hardware does not care about the order,
     * but simavr computes its byte time when UBRR is written, from U2X and UCSZ as they
     * are then (written after, the simulated link would run at half speed). */
    UCSR0A = _BV(U2X0);                   /* double speed: divider 8, not 16 */
    UCSR0C = _BV(UCSZ01) | _BV(UCSZ00);   /* asynchronous, 8 data bits, no parity, 1 stop */
    UBRR0 = UART_UBRR;
    UCSR0B = _BV(RXEN0) | _BV(TXEN0) | _BV(RXCIE0); /* UDRIE0 only while bytes wait */
}

int16_t hal_uart_read(void)
{
    uint8_t tail = rx_tail;
    if (tail == rx_head) {
        return -1;
    }
    uint8_t byte = rx_buf[tail & (RX_SIZE - 1u)];
    rx_tail = (uint8_t)(tail + 1u); /* after the byte is read: the ISR may reuse the slot */
    return byte;
}

uint8_t hal_uart_write(const uint8_t *data, uint8_t len)
{
    uint8_t head = tx_head;
    uint8_t room = (uint8_t)(TX_SIZE - (uint8_t)(head - tx_tail));
    uint8_t n = len < room ? len : room;
    for (uint8_t i = 0; i < n; i++) {
        tx_buf[(uint8_t)(head + i) & (TX_SIZE - 1u)] = data[i];
    }
    if (n != 0) {
        tx_head = (uint8_t)(head + n); /* publish after the bytes are in */
        /* A read-modify-write the UDRE ISR may interrupt: it clears UDRIE0 only when it
         * finds the ring empty, which it is not now, and this sets it regardless. */
        UCSR0B |= _BV(UDRIE0);
    }
    return n;
}

uint16_t hal_uart_tx_free(void)
{
    return (uint16_t)(TX_SIZE - (uint8_t)(tx_head - tx_tail));
}

uint32_t hal_uart_baud(void)
{
    return BOARD_UART_BAUD;
}

bool hal_avr_uart_rx_pending(void)
{
    return rx_head != rx_tail;
}
