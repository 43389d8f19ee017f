/* Two corrections to simavr 1.6's TWI (I2C) master, both fixed upstream since (commits
 * ecbd0e6 and later, 2020) but not in Debian's 1.6; a firmware written to the datasheet
 * fails on both. With a fixed simavr they change nothing.
 *
 * 1. Writing TWCR with TWINT = 1 must clear TWINT; simavr 1.6 leaves it set (the flag is
 *    "sticky"), so a polling firmware sees the previous status at once instead of
 *    waiting for the byte. Cleared here after simavr's own handler has run; its status
 *    timer sets TWINT again when the byte is done.
 * 2. After a master sends SLA+W, simavr 1.6 reports 0x28/0x30 ("data byte sent,
 *    ACK/NACK") instead of 0x18/0x20 ("SLA+W sent"), because writing the address to
 *    TWDR sets the same latch a data byte does. The next status after an address with
 *    the write bit is rewritten in TWSR; the status IRQ comes after TWSR is set and
 *    before TWINT is raised, so the firmware never sees the wrong one. */
#include "twi_fix.h"

#include "avr_twi.h"

enum { REG_TWSR = 0xB9, REG_TWCR = 0xBC, TWINT_MASK = 0x80 };
enum { MT_SLA_ACK = 0x18, MT_SLA_NACK = 0x20, MT_DATA_ACK = 0x28, MT_DATA_NACK = 0x30 };

static void on_twi_output(struct avr_irq_t *irq, uint32_t value, void *param)
{
    (void)irq;
    twi_fix *f = param;
    avr_twi_msg_irq_t m;
    m.u.v = value;
    /* The master raises START with the address byte when it sends SLA+R/W. */
    if ((m.u.twi.msg & TWI_COND_START) && !(m.u.twi.addr & 1u)) {
        f->sla_w_sent = true;
    }
}

static void on_twi_status(struct avr_irq_t *irq, uint32_t value, void *param)
{
    (void)irq;
    twi_fix *f = param;
    if (!f->sla_w_sent) {
        return;
    }
    f->sla_w_sent = false;
    uint8_t fixed;
    if (value == MT_DATA_ACK) {
        fixed = MT_SLA_ACK;
    } else if (value == MT_DATA_NACK) {
        fixed = MT_SLA_NACK;
    } else {
        return;
    }
    uint8_t *twsr = &f->avr->data[REG_TWSR];
    *twsr = (uint8_t)((*twsr & 0x07u) | fixed);
    f->corrected++;
}

static void on_twcr_write(struct avr_t *avr, avr_io_addr_t addr, uint8_t v, void *param)
{
    (void)addr;
    (void)param;
    if (v & TWINT_MASK) {
        avr->data[REG_TWCR] = (uint8_t)(avr->data[REG_TWCR] & ~TWINT_MASK);
    }
}

void twi_fix_attach(twi_fix *f, avr_t *avr)
{
    f->avr = avr;
    f->sla_w_sent = false;
    f->corrected = 0;
    avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_TWI_GETIRQ(0), TWI_IRQ_OUTPUT),
                            on_twi_output, f);
    avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_TWI_GETIRQ(0), TWI_IRQ_STATUS),
                            on_twi_status, f);
    /* Registered after simavr's TWI handler on TWCR, so it runs after it. */
    avr_register_io_write(avr, REG_TWCR, on_twcr_write, f);
}
