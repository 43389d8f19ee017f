/* The ATmega328P's IMU: an MPU-6050 on the TWI (I2C) bus at 400 kHz. A transaction (a
 * register address written, optionally a repeated START and bytes read back) runs in the
 * TWI interrupt; the caller waits for it with a deadline (TWI_TIMEOUT_US), so a missing
 * sensor or a stuck bus costs the main loop at most about a millisecond, and a sensor that
 * failed is set up again at most once a second.
 *
 * Why interrupt-driven rather than polling TWINT: in simavr 1.6 (the CI target) TWINT is
 * a "sticky" flag that writing 1 never clears, so a poller sees every step done at once;
 * the interrupt fires once per step there as on the chip. Each step the ISR starts writes
 * TWINT = 1, which is what both expect. */
#include <avr/interrupt.h>
#include <avr/io.h>

#include "hal_avr.h"

#define TWI_HZ 400000UL
#define TWI_TIMEOUT_US 1000u          /* per transaction; a 14-byte read takes ~0.45 ms */
#define IMU_RETRY_US 1000000UL

/* SCL = F_CPU / (16 + 2 * TWBR * prescaler), prescaler 1: TWBR 12 at 16 MHz. */
#define TWI_TWBR ((F_CPU / TWI_HZ - 16u) / 2u)
typedef char twbr_in_range[TWI_TWBR >= 10u && TWI_TWBR <= 255u ? 1 : -1];

/* TWSR status codes (prescaler bits masked off), master modes. */
#define TW_START 0x08u
#define TW_REP_START 0x10u
#define TW_MT_SLA_ACK 0x18u
#define TW_MT_DATA_ACK 0x28u
#define TW_MR_SLA_ACK 0x40u
#define TW_MR_DATA_ACK 0x50u
#define TW_MR_DATA_NACK 0x58u

/* TWCR values: every step clears TWINT (writing 1) with the TWI and its interrupt on. */
#define TWCR_STEP (_BV(TWINT) | _BV(TWEN) | _BV(TWIE))
#define TWCR_STOP (_BV(TWINT) | _BV(TWEN) | _BV(TWSTO)) /* no TWIE: a STOP sets no TWINT */

/* MPU-6050 registers and the settings written to them. */
#define MPU_SMPLRT_DIV 0x19u   /* 0: sample rate = gyro output rate (1 kHz with the DLPF) */
#define MPU_CONFIG 0x1Au       /* 0x03: DLPF ~44 Hz accel / 42 Hz gyro */
#define MPU_GYRO_CONFIG 0x1Bu  /* 0x18: +-2000 deg/s, 16.4 LSB per deg/s */
#define MPU_ACCEL_CONFIG 0x1Cu /* 0x18: +-16 g, 2048 LSB per g */
#define MPU_ACCEL_XOUT_H 0x3Bu /* accel xyz, temperature, gyro xyz: 14 bytes, big-endian */
#define MPU_PWR_MGMT_1 0x6Bu   /* 0x01: awake, clock from the x gyro's PLL */
#define MPU_WHO_AM_I 0x75u     /* reads 0x68 on an MPU-6050 */
#define MPU_WHO_AM_I_VALUE 0x68u

#define IMU_SLA_W ((uint8_t)(BOARD_IMU_I2C_ADDRESS << 1))
#define IMU_SLA_R ((uint8_t)(BOARD_IMU_I2C_ADDRESS << 1 | 1u))

/* Sensor units to SI: (pi / 180) / 16.4 rad/s and 9.80665 / 2048 m/s^2 per LSB. */
#define GYRO_RAD_S_PER_LSB (3.14159265f / 180.0f / 16.4f)
#define ACCEL_M_S2_PER_LSB (9.80665f / 2048.0f)

enum { TWI_BUSY, TWI_OK, TWI_FAILED };

/* The transaction in progress: set by twi_run before it starts the ISR, then the ISR's. */
static volatile uint8_t twi_result;
static const uint8_t *twi_out; /* bytes to write after SLA+W (the register address...) */
static uint8_t twi_out_len;
static uint8_t *twi_in;        /* where the bytes read after SLA+R go, if twi_in_len */
static uint8_t twi_in_len;
static uint8_t twi_index;

static bool imu_ok;
static uint32_t imu_tried_us; /* the last set-up attempt or failure */

static void twi_finish(uint8_t result)
{
    TWCR = TWCR_STOP;
    twi_result = result;
}

ISR(TWI_vect)
{
    switch (TWSR & 0xF8u) {
    case TW_START:
        twi_index = 0;
        TWDR = IMU_SLA_W;
        TWCR = TWCR_STEP;
        break;
    case TW_REP_START:
        TWDR = IMU_SLA_R;
        TWCR = TWCR_STEP;
        break;
    /* simavr 1.6 reports an acknowledged SLA+W as 0x28 (data ACK), the chip as 0x18:
     * both mean "send the next byte" here. */
    case TW_MT_SLA_ACK:
    case TW_MT_DATA_ACK:
        if (twi_index < twi_out_len) {
            TWDR = twi_out[twi_index++];
            TWCR = TWCR_STEP;
        } else if (twi_in_len != 0) {
            TWCR = TWCR_STEP | _BV(TWSTA); /* repeated START, then SLA+R */
        } else {
            twi_finish(TWI_OK);
        }
        break;
    case TW_MR_SLA_ACK:
        twi_index = 0;
        /* TWEA: acknowledge the byte to come, unless it is the last one. */
        TWCR = twi_in_len > 1u ? (TWCR_STEP | _BV(TWEA)) : TWCR_STEP;
        break;
    case TW_MR_DATA_ACK:
        twi_in[twi_index++] = TWDR;
        TWCR = (uint8_t)(twi_index + 1u) < twi_in_len ? (TWCR_STEP | _BV(TWEA)) : TWCR_STEP;
        break;
    case TW_MR_DATA_NACK:
        twi_in[twi_index] = TWDR;
        twi_finish(TWI_OK);
        break;
    default: /* an address or byte not acknowledged, arbitration lost, bus error */
        twi_finish(TWI_FAILED);
        break;
    }
}

/* Disable the TWI (which releases SDA and SCL and resets its state machine, and stops
 * its interrupt) and enable it again idle. */
static void twi_reset(void)
{
    uint8_t sreg = SREG;
    cli();
    TWCR = 0;
    TWCR = _BV(TWEN);
    twi_result = TWI_FAILED;
    SREG = sreg;
}

/* One transaction with the IMU: write out_len (>= 1) bytes, then if in_len (0..255) read
 * that many; false if not acknowledged or not done within TWI_TIMEOUT_US. */
static bool twi_run(const uint8_t *out, uint8_t out_len, uint8_t *in, uint8_t in_len)
{
    uint32_t start_us = hal_time_us();
    while (TWCR & _BV(TWSTO)) { /* the previous transaction's STOP still going out */
        if ((uint32_t)(hal_time_us() - start_us) > TWI_TIMEOUT_US) {
            twi_reset();
            return false;
        }
    }
    twi_out = out;
    twi_out_len = out_len;
    twi_in = in;
    twi_in_len = in_len;
    twi_result = TWI_BUSY;
    __asm__ volatile("" ::: "memory"); /* `out` in memory before the ISR reads it */
    TWCR = TWCR_STEP | _BV(TWSTA);
    while (twi_result == TWI_BUSY) {
        if ((uint32_t)(hal_time_us() - start_us) > TWI_TIMEOUT_US) {
            twi_reset(); /* after which the ISR cannot touch `in` any more */
            return false;
        }
    }
    __asm__ volatile("" ::: "memory"); /* `in` was written by the ISR */
    return twi_result == TWI_OK;
}

static bool imu_write(uint8_t reg, uint8_t value)
{
    uint8_t out[2] = {reg, value};
    return twi_run(out, 2, 0, 0);
}

static bool imu_read(uint8_t reg, uint8_t *buf, uint8_t len)
{
    return twi_run(&reg, 1, buf, len);
}

/* Identify, wake and configure the sensor; stops at the first failure. */
static bool imu_setup(void)
{
    uint8_t who = 0;
    return imu_read(MPU_WHO_AM_I, &who, 1) && who == MPU_WHO_AM_I_VALUE &&
           imu_write(MPU_PWR_MGMT_1, 0x01u) && imu_write(MPU_CONFIG, 0x03u) &&
           imu_write(MPU_SMPLRT_DIV, 0x00u) && imu_write(MPU_GYRO_CONFIG, 0x18u) &&
           imu_write(MPU_ACCEL_CONFIG, 0x18u);
}

void hal_avr_imu_init(void)
{
    /* SDA/SCL get no internal pull-ups: the MPU-6050 board has its own. */
    TWSR = 0;          /* prescaler 1 */
    TWBR = (uint8_t)TWI_TWBR;
    TWCR = _BV(TWEN);
    imu_ok = imu_setup();
    imu_tried_us = hal_time_us();
}

static int16_t be16(const uint8_t *p)
{
    return (int16_t)((uint16_t)p[0] << 8 | p[1]);
}

bool hal_imu_read(float gyro_rad_s[3], float accel_m_s2[3])
{
    if (!imu_ok) {
        uint32_t now = hal_time_us();
        if ((uint32_t)(now - imu_tried_us) >= IMU_RETRY_US) {
            imu_tried_us = now;
            imu_ok = imu_setup(); /* the sample waits for the next call: one bus job a call */
        }
        return false;
    }
    uint8_t raw[14];
    if (!imu_read(MPU_ACCEL_XOUT_H, raw, sizeof raw)) {
        /* Set it up again later: a sensor that lost power comes back asleep. */
        imu_ok = false;
        imu_tried_us = hal_time_us();
        return false;
    }
    /* Body frame = sensor frame (x forward, y left, z up), as mounted. raw[6..7] is
     * the temperature. */
    for (uint8_t i = 0; i < 3; i++) {
        accel_m_s2[i] = (float)be16(&raw[2u * i]) * ACCEL_M_S2_PER_LSB;
        gyro_rad_s[i] = (float)be16(&raw[8u + 2u * i]) * GYRO_RAD_S_PER_LSB;
    }
    return true;
}
