/* Collect bytes up to a 0x00 delimiter, then check what they hold (protocol section 2). */
#include "rx.h"

#include "cobs.h"
#include "crc16.h"

void rx_init(rx_state *rx) {
    rx->len = 0;
    rx->discarding = false;
    rx->version = PROTO_VERSION;
}

static int8_t check(rx_state *rx, rx_frame *out) {
    int16_t size = cobs_decode(rx->buf, rx->len, rx->buf);
    if (size < 0)
        return REJECT_STUFFING;
    if (size < (int16_t)(PROTO_HEADER_BYTES + PROTO_CRC_BYTES))
        return REJECT_BAD_LENGTH;
    uint8_t body = (uint8_t)(size - (int16_t)PROTO_CRC_BYTES);
    uint16_t crc = (uint16_t)(rx->buf[body] | (uint16_t)rx->buf[body + 1] << 8);
    if (crc16_ccitt_false(rx->buf, body) != crc)
        return REJECT_BAD_CRC; /* before the type: a corrupted type byte is a CRC error */
    int8_t expected = proto_payload_length(rx->buf[0], rx->version);
    if (expected < 0)
        return REJECT_UNKNOWN_TYPE;
    if (body - PROTO_HEADER_BYTES != (uint8_t)expected)
        return REJECT_BAD_LENGTH;
    out->type = rx->buf[0];
    out->seq = rx->buf[1];
    out->len = (uint8_t)expected;
    out->payload = rx->buf + PROTO_HEADER_BYTES;
    return RX_FRAME;
}

int8_t rx_byte(rx_state *rx, uint8_t byte, rx_frame *out) {
    if (byte != 0) {
        if (rx->discarding)
            return RX_PENDING;
        if (rx->len == PROTO_MAX_STUFFED_BYTES) { /* longer than the longest valid frame */
            rx->len = 0;
            rx->discarding = true;
            return REJECT_OVERSIZE;
        }
        rx->buf[rx->len++] = byte;
        return RX_PENDING;
    }
    if (rx->discarding) { /* the end of an oversize frame, already counted */
        rx->discarding = false;
        return RX_PENDING;
    }
    if (rx->len == 0)
        return RX_PENDING; /* an empty frame: senders may send extra delimiters */
    int8_t result = check(rx, out);
    rx->len = 0;
    return result;
}
