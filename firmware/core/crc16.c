/* Bitwise, as the protocol document's reference: 40 bytes take a few microseconds at
 * 16 MHz, and a 512-byte table would cost flash for nothing at these frame rates. */
#include "crc16.h"

uint16_t crc16_ccitt_false(const uint8_t *data, size_t len) {
    unsigned int crc = 0xFFFFu; /* at least 16 bits; kept to 16 by the mask */
    while (len--) {
        crc ^= (unsigned int)*data++ << 8;
        for (uint8_t i = 0; i < 8; i++) {
            if (crc & 0x8000u)
                crc = ((crc << 1) ^ 0x1021u) & 0xFFFFu;
            else
                crc = (crc << 1) & 0xFFFFu;
        }
    }
    return (uint16_t)crc;
}
