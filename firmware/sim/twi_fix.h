/* Corrections to simavr 1.6's TWI (I2C) master: see twi_fix.c. */
#ifndef SIM_TWI_FIX_H
#define SIM_TWI_FIX_H

#include <stdbool.h>

#include "sim_avr.h"

typedef struct {
    avr_t *avr;
    bool sla_w_sent; /* an SLA+W went out and its status is still to come */
    unsigned corrected;
} twi_fix;

void twi_fix_attach(twi_fix *f, avr_t *avr);

#endif
