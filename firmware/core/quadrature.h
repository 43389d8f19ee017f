/* x4 quadrature decoding: from the previous and the new level of channels A and B (bit 1
 * A, bit 0 B), the step of the count: +1, -1, or 0 (no change, or a skipped state, which
 * a counter cannot place and so leaves out). A leads B when counting up. For a hardware
 * layer's encoder interrupts. */
#ifndef FW_QUADRATURE_H
#define FW_QUADRATURE_H

#include <stdint.h>

static inline int8_t quadrature_step(uint8_t previous_ab, uint8_t new_ab) {
    /* Gray sequence counting up: 00 -> 10 -> 11 -> 01 -> 00 (A rises first). */
    static const int8_t table[16] = {
        0, -1, +1, 0,  /* from 00: to 00, 01, 10, 11 */
        +1, 0, 0, -1,  /* from 01 */
        -1, 0, 0, +1,  /* from 10 */
        0, +1, -1, 0,  /* from 11 */
    };
    return table[((previous_ab & 3u) << 2) | (new_ab & 3u)];
}

#endif
