/* Consistent Overhead Byte Stuffing (Cheshire & Baker 1999): the framing of
 * docs/protocol.md section 2. */
#ifndef FW_COBS_H
#define FW_COBS_H

#include <stddef.h>
#include <stdint.h>

/* Stuff `len` bytes of `src` into `dst` (room for len + len / 254 + 1 bytes); returns the
 * stuffed length. No delimiter is written. */
size_t cobs_encode(const uint8_t *src, size_t len, uint8_t *dst);

/* Un-stuff `len` bytes (no delimiter, no zero byte in them) into `dst` (room for len - 1);
 * returns the un-stuffed length, or -1 if a code byte points past the end (a stuffing
 * error). `dst` may be `src`. */
int16_t cobs_decode(const uint8_t *src, size_t len, uint8_t *dst);

#endif
