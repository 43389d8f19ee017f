/* The simavr harness's MPU-6050 (see mpu6050.h), modelled on simavr's i2c_eeprom part:
 * the AVR's TWI raises TWI_IRQ_OUTPUT messages (START with the address byte, WRITE with
 * a data byte, READ asking for one, STOP) and expects the device to answer at once on
 * TWI_IRQ_INPUT (an ACK, or a READ carrying the byte); no answer is a NACK. */
#include "mpu6050.h"

#include <math.h>
#include <string.h>

#include "avr_twi.h"

#define MPU_PI 3.14159265358979323846
#define MPU_G_M_S2 9.80665
#define MPU_SLEEP_BIT 0x40u
#define MPU_DEVICE_RESET_BIT 0x80u
/* TEMP_OUT = (T - 36.53 degC) * 340: a board at 25 degC. */
#define MPU_TEMP_RAW_25C (-3920)

static void power_on_reset(mpu6050 *d)
{
    memset(d->reg, 0, sizeof d->reg);
    d->reg[MPU6050_REG_PWR_MGMT_1] = MPU_SLEEP_BIT;
    d->reg[MPU6050_REG_WHO_AM_I] = 0x68u; /* whatever AD0 says: it is the part's ID */
    d->ptr = 0;
}

static int16_t to_raw(double value)
{
    double r = floor(value + 0.5);
    if (r > 32767.0) {
        return 32767;
    }
    if (r < -32768.0) {
        return -32768;
    }
    return (int16_t)r;
}

static void put_be16(uint8_t *p, int16_t v)
{
    uint16_t u = (uint16_t)v;
    p[0] = (uint8_t)(u >> 8);
    p[1] = (uint8_t)(u & 0xFFu);
}

/* Latch one sample of the model into ACCEL_XOUT_H..GYRO_ZOUT_L, scaled by the full
 * scales configured now. Asleep, the chip does not sample: the registers keep their
 * last values (zeros after power-up), as the real part's do. */
static void take_sample(mpu6050 *d)
{
    if (d->reg[MPU6050_REG_PWR_MGMT_1] & MPU_SLEEP_BIT) {
        return;
    }
    static const double accel_lsb_per_g[4] = {16384.0, 8192.0, 4096.0, 2048.0};
    static const double gyro_lsb_per_dps[4] = {131.0, 65.5, 32.8, 16.4};
    const double a_lsb = accel_lsb_per_g[(d->reg[MPU6050_REG_ACCEL_CONFIG] >> 3) & 3u];
    const double g_lsb = gyro_lsb_per_dps[(d->reg[MPU6050_REG_GYRO_CONFIG] >> 3) & 3u];
    double gyro[3], accel[3];
    robot_model_imu(d->model, gyro, accel);
    uint8_t *out = &d->reg[MPU6050_REG_ACCEL_XOUT_H];
    for (int i = 0; i < 3; i++) {
        put_be16(out + 2 * i, to_raw(accel[i] / MPU_G_M_S2 * a_lsb));
    }
    put_be16(out + 6, MPU_TEMP_RAW_25C);
    for (int i = 0; i < 3; i++) {
        put_be16(out + 8 + 2 * i, to_raw(gyro[i] * (180.0 / MPU_PI) * g_lsb));
    }
    d->samples++;
}

static void write_reg(mpu6050 *d, uint8_t r, uint8_t v)
{
    if (r >= MPU6050_REG_ACCEL_XOUT_H && r <= 0x60u) {
        return; /* the data registers are read-only */
    }
    if (r == MPU6050_REG_WHO_AM_I) {
        return;
    }
    if (r == MPU6050_REG_PWR_MGMT_1 && (v & MPU_DEVICE_RESET_BIT)) {
        power_on_reset(d); /* the reset bit clears itself; the part wakes up asleep */
        return;
    }
    d->reg[r] = v;
}

static void reply(mpu6050 *d, uint8_t msg, uint8_t addr, uint8_t data)
{
    avr_raise_irq(d->twi_in, avr_twi_irq_msg(msg, addr, data));
}

static void on_twi_output(struct avr_irq_t *irq, uint32_t value, void *param)
{
    (void)irq;
    mpu6050 *d = param;
    avr_twi_msg_irq_t m;
    m.u.v = value;
    const uint8_t msg = (uint8_t)m.u.twi.msg;
    const uint8_t addr = (uint8_t)m.u.twi.addr;
    const uint8_t data = (uint8_t)m.u.twi.data;

    if (msg & TWI_COND_STOP) {
        d->selected = false;
    }
    if (msg & TWI_COND_START) {
        /* START carries the address byte (7-bit address << 1 | read). */
        d->selected = (addr >> 1) == d->address;
        d->byte_index = 0;
        if (!d->selected) {
            return; /* not us: no ACK, the master sees a NACK */
        }
        if ((addr & 1u) && d->ptr >= MPU6050_REG_ACCEL_XOUT_H &&
            d->ptr <= MPU6050_REG_GYRO_ZOUT_L) {
            take_sample(d);
        }
        reply(d, TWI_COND_ACK, addr, 1);
        return;
    }
    if (!d->selected) {
        return;
    }
    if (msg & TWI_COND_WRITE) {
        reply(d, TWI_COND_ACK, addr, 1);
        if (d->byte_index == 0) {
            d->ptr = data & 0x7Fu;
        } else {
            write_reg(d, d->ptr, data);
            d->ptr = (uint8_t)((d->ptr + 1u) & 0x7Fu);
        }
        d->byte_index++;
    }
    if (msg & TWI_COND_READ) {
        uint8_t v = d->reg[d->ptr];
        d->ptr = (uint8_t)((d->ptr + 1u) & 0x7Fu);
        reply(d, TWI_COND_READ, addr, v);
    }
}

void mpu6050_attach(mpu6050 *d, avr_t *avr, robot_model *model, uint8_t address_7bit)
{
    memset(d, 0, sizeof *d);
    d->model = model;
    d->address = address_7bit;
    power_on_reset(d);
    /* The TWI of the ATmega328P is declared without a name: its IRQs are under 0. */
    d->twi_in = avr_io_getirq(avr, AVR_IOCTL_TWI_GETIRQ(0), TWI_IRQ_INPUT);
    avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_TWI_GETIRQ(0), TWI_IRQ_OUTPUT),
                            on_twi_output, d);
}
