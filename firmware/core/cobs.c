/* COBS: each block of up to 254 non-zero bytes is sent after a code byte (its length + 1);
 * the zero that ended a block is implied, except after a full block (code 0xFF). */
#include "cobs.h"

size_t cobs_encode(const uint8_t *src, size_t len, uint8_t *dst) {
    size_t code_at = 0, out = 1;
    uint8_t code = 1;
    for (size_t i = 0; i < len; i++) {
        if (src[i] == 0) {
            dst[code_at] = code;
            code_at = out++;
            code = 1;
            continue;
        }
        dst[out++] = src[i];
        if (++code == 0xFF) {
            dst[code_at] = code;
            code_at = out++;
            code = 1;
        }
    }
    dst[code_at] = code;
    return out;
}

int16_t cobs_decode(const uint8_t *src, size_t len, uint8_t *dst) {
    size_t in = 0, out = 0;
    while (in < len) {
        uint8_t code = src[in];
        if (code == 0 || in + code > len)
            return -1;
        in++;
        for (uint8_t k = 1; k < code; k++)
            dst[out++] = src[in++];
        if (code != 0xFF && in < len)
            dst[out++] = 0;
    }
    return (int16_t)out;
}
