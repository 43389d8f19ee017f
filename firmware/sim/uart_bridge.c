/* The simavr harness's UART0 <-> pty bridge, single-threaded: see uart_bridge.h. */
#include "uart_bridge.h"

#include <errno.h>
#include <fcntl.h>
#include <pty.h>
#include <string.h>
#include <sys/ioctl.h>
#include <sys/select.h>
#include <termios.h>
#include <unistd.h>

#include "avr_uart.h"

static void on_xon(struct avr_irq_t *irq, uint32_t value, void *param)
{
    (void)irq;
    (void)value;
    uart_bridge *b = param;
    b->xon = true;
    uart_bridge_feed(b);
}

static void on_xoff(struct avr_irq_t *irq, uint32_t value, void *param)
{
    (void)irq;
    uart_bridge *b = param;
    /* simavr raises XOFF 1 when its FIFO is full, and XOFF 0 just before XON. */
    if (value) {
        b->xon = false;
    }
}

static void on_output(struct avr_irq_t *irq, uint32_t value, void *param)
{
    (void)irq;
    uart_bridge *b = param;
    if (b->tx_len == UART_BRIDGE_TX_QUEUE) {
        uart_bridge_flush(b);
    }
    if (b->tx_len == UART_BRIDGE_TX_QUEUE) {
        b->tx_dropped++; /* the host has read nothing for 64 KiB: a wire nobody listens to */
        return;
    }
    b->tx[(b->tx_head + b->tx_len) % UART_BRIDGE_TX_QUEUE] = (uint8_t)value;
    b->tx_len++;
    if (b->tx_len >= 1024u) {
        uart_bridge_flush(b);
    }
}

/* simavr computes the UART's byte time only when UBRR is written. A firmware that sets
 * U2X or the frame format after UBRR (as legal on the chip as the other order) would
 * get half the baud rate: recompute on writes to UCSR0A and UCSR0C by replaying the
 * current UBRR0L through simavr's own handler. */
enum { REG_UCSR0A = 0xC0, REG_UCSR0C = 0xC2, REG_UBRR0L = 0xC4 };

static void on_uart_format_write(struct avr_t *avr, avr_io_addr_t addr, uint8_t v, void *param)
{
    (void)addr;
    (void)v;
    (void)param;
    const avr_io_addr_t io = AVR_DATA_TO_IO(REG_UBRR0L);
    if (avr->io[io].w.c) {
        avr->io[io].w.c(avr, REG_UBRR0L, avr->data[REG_UBRR0L], avr->io[io].w.param);
    }
}

int uart_bridge_open(uart_bridge *b, avr_t *avr)
{
    memset(b, 0, sizeof *b);
    b->avr = avr;
    b->master_fd = -1;
    b->slave_fd = -1;
    struct termios tio;
    if (openpty(&b->master_fd, &b->slave_fd, b->slave_path, NULL, NULL) < 0) {
        return -1;
    }
    /* Raw: no echo, no line editing, no CR/LF translation, 8-bit clean. */
    if (tcgetattr(b->slave_fd, &tio) == 0) {
        cfmakeraw(&tio);
        tio.c_cc[VMIN] = 1;
        tio.c_cc[VTIME] = 0;
        (void)tcsetattr(b->slave_fd, TCSANOW, &tio);
    }
    int fl = fcntl(b->master_fd, F_GETFL);
    if (fl < 0 || fcntl(b->master_fd, F_SETFL, fl | O_NONBLOCK) < 0) {
        return -1;
    }
    (void)fcntl(b->master_fd, F_SETFD, FD_CLOEXEC);
    (void)fcntl(b->slave_fd, F_SETFD, FD_CLOEXEC);

    b->irq_input = avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_INPUT);
    avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_OUTPUT),
                            on_output, b);
    avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_OUT_XON),
                            on_xon, b);
    avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_OUT_XOFF),
                            on_xoff, b);

    /* Registered after simavr's UART handlers, so these run after them. */
    avr_register_io_write(avr, REG_UCSR0A, on_uart_format_write, b);
    avr_register_io_write(avr, REG_UCSR0C, on_uart_format_write, b);

    /* simavr sleeps 1 us on every status-register poll by default ("idle sleep"), which
     * throttles the link to a third of its rate; and it echoes lines to the console. */
    uint32_t flags = 0;
    avr_ioctl(avr, AVR_IOCTL_UART_GET_FLAGS('0'), &flags);
    flags &= ~(uint32_t)(AVR_UART_FLAG_POLL_SLEEP | AVR_UART_FLAG_STDIO);
    avr_ioctl(avr, AVR_IOCTL_UART_SET_FLAGS('0'), &flags);
    return 0;
}

void uart_bridge_feed(uart_bridge *b)
{
    /* on_xoff runs inside avr_raise_irq when this byte fills simavr's FIFO. */
    while (b->xon && b->rx_len > 0) {
        uint8_t byte = b->rx[b->rx_head];
        b->rx_head = (b->rx_head + 1) % UART_BRIDGE_RX_QUEUE;
        b->rx_len--;
        avr_raise_irq(b->irq_input, byte);
    }
}

/* Move what the pty holds into the queue, as far as there is room. Returns bytes read. */
static size_t read_host(uart_bridge *b)
{
    size_t total = 0;
    while (b->rx_len < UART_BRIDGE_RX_QUEUE) {
        size_t tail = (b->rx_head + b->rx_len) % UART_BRIDGE_RX_QUEUE;
        size_t room = UART_BRIDGE_RX_QUEUE - b->rx_len;
        if (room > UART_BRIDGE_RX_QUEUE - tail) {
            room = UART_BRIDGE_RX_QUEUE - tail;
        }
        ssize_t n = read(b->master_fd, b->rx + tail, room);
        if (n > 0) {
            b->rx_len += (size_t)n;
            total += (size_t)n;
            continue;
        }
        if (n < 0 && errno == EINTR) {
            continue;
        }
        break; /* EAGAIN: nothing more; EIO cannot happen while slave_fd is open */
    }
    return total;
}

void uart_bridge_flush(uart_bridge *b)
{
    while (b->tx_len > 0) {
        size_t chunk = b->tx_len;
        if (chunk > UART_BRIDGE_TX_QUEUE - b->tx_head) {
            chunk = UART_BRIDGE_TX_QUEUE - b->tx_head;
        }
        ssize_t n = write(b->master_fd, b->tx + b->tx_head, chunk);
        if (n > 0) {
            b->tx_head = (b->tx_head + (size_t)n) % UART_BRIDGE_TX_QUEUE;
            b->tx_len -= (size_t)n;
            continue;
        }
        if (n < 0 && errno == EINTR) {
            continue;
        }
        break; /* EAGAIN: the host is not reading; keep the bytes for later */
    }
    if (b->tx_len == 0) {
        b->tx_head = 0;
    }
}

void uart_bridge_poll(uart_bridge *b)
{
    read_host(b);
    uart_bridge_feed(b);
    uart_bridge_flush(b);
}

bool uart_bridge_wait(uart_bridge *b, uint64_t timeout_ns)
{
    uart_bridge_flush(b);
    fd_set rd, wr;
    FD_ZERO(&rd);
    FD_ZERO(&wr);
    /* With a full queue, leave the bytes in the kernel (the host's write then waits). */
    if (b->rx_len < UART_BRIDGE_RX_QUEUE) {
        FD_SET(b->master_fd, &rd);
    }
    if (b->tx_len > 0) {
        FD_SET(b->master_fd, &wr);
    }
    struct timeval tv;
    tv.tv_sec = (time_t)(timeout_ns / 1000000000u);
    tv.tv_usec = (suseconds_t)((timeout_ns % 1000000000u) / 1000u);
    int r = select(b->master_fd + 1, &rd, &wr, NULL, &tv);
    if (r <= 0) {
        return false; /* timeout, or a signal (the caller checks its stop flag) */
    }
    if (FD_ISSET(b->master_fd, &wr)) {
        uart_bridge_flush(b);
    }
    if (FD_ISSET(b->master_fd, &rd) && read_host(b) > 0) {
        return b->xon;
    }
    return false;
}

void uart_bridge_on_reset(uart_bridge *b)
{
    /* avr_reset() empties simavr's FIFO and turns the receiver off without raising
     * XOFF; XON comes again when the firmware sets RXEN. Queued host bytes wait. */
    b->xon = false;
}

void uart_bridge_close(uart_bridge *b)
{
    /* Closing the master hangs the pty up, and what the host has not read yet is lost:
     * the firmware's last words before a crash, the end of a timed run. Wait while the
     * host keeps reading them, up to 0.5 s; 50 ms without progress means nobody reads.
     * The kernel moves written bytes to the slave's queue a little later (the flip
     * buffer), so "nothing unread" must hold for a few checks in a row. */
    int last = -1, stalled = 0, empty = 0;
    for (int i = 0; i < 250 && b->master_fd >= 0; i++) {
        uart_bridge_flush(b);
        int unread = 0;
        if (ioctl(b->slave_fd, FIONREAD, &unread) < 0) {
            break;
        }
        const int pending = unread + (int)b->tx_len;
        empty = pending == 0 ? empty + 1 : 0;
        if (empty >= 3) {
            break;
        }
        stalled = pending == last ? stalled + 1 : 0;
        if (stalled >= 25) {
            break;
        }
        last = pending;
        usleep(2000);
    }
    if (b->master_fd >= 0) {
        close(b->master_fd);
        b->master_fd = -1;
    }
    if (b->slave_fd >= 0) {
        close(b->slave_fd);
        b->slave_fd = -1;
    }
}
