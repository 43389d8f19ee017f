/* The frame receiver: bytes in, checked frames out. It applies checks 1 to 6 of
 * docs/protocol.md section 2 (size, stuffing, minimum length, CRC, type, payload length),
 * in that order; the version of a HELLO (check 7) is the protocol layer's. */
#ifndef FW_RX_H
#define FW_RX_H

#include <stdbool.h>
#include <stdint.h>

#include "proto.h"

typedef struct {
    uint8_t buf[PROTO_MAX_STUFFED_BYTES];
    uint8_t len;
    bool discarding; /* oversize: dropping bytes up to the next delimiter */
    uint8_t version; /* the protocol version whose types and lengths are checked */
} rx_state;

typedef struct {
    uint8_t type;
    uint8_t seq;
    uint8_t len;
    const uint8_t *payload; /* into the receiver's buffer: valid until the next byte */
} rx_frame;

#define RX_PENDING (-1) /* no frame completed with this byte (or an empty one) */
#define RX_FRAME 0      /* a frame passed checks 1 to 6: `*out` holds it */
/* otherwise: an enum proto_reject, the check the frame failed */

void rx_init(rx_state *rx);
int8_t rx_byte(rx_state *rx, uint8_t byte, rx_frame *out);

#endif
