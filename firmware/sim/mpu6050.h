/* The simavr harness's MPU-6050 on the AVR's TWI (I2C) bus: a register file with the
 * registers the firmware uses, its data registers filled from the robot model at the
 * moment a read of them starts (one consistent sample per burst). */
#ifndef SIM_MPU6050_H
#define SIM_MPU6050_H

#include <stdbool.h>
#include <stdint.h>

#include "robot_model.h"
#include "sim_avr.h"

#define MPU6050_REG_SMPLRT_DIV 0x19u
#define MPU6050_REG_CONFIG 0x1Au
#define MPU6050_REG_GYRO_CONFIG 0x1Bu
#define MPU6050_REG_ACCEL_CONFIG 0x1Cu
#define MPU6050_REG_ACCEL_XOUT_H 0x3Bu
#define MPU6050_REG_GYRO_ZOUT_L 0x48u
#define MPU6050_REG_PWR_MGMT_1 0x6Bu
#define MPU6050_REG_WHO_AM_I 0x75u

typedef struct {
    robot_model *model;
    avr_irq_t *twi_in; /* the AVR's TWI input: our ACKs and read data */
    uint8_t address;   /* 7-bit */
    uint8_t reg[128];
    uint8_t ptr;       /* register pointer, kept across transactions as the chip does */
    bool selected;
    unsigned byte_index; /* bytes written in this transaction (the first sets ptr) */
    uint64_t samples;    /* data-register snapshots taken */
} mpu6050;

/* Power-on state (asleep: PWR_MGMT_1 = 0x40) and hook the TWI's IRQs. */
void mpu6050_attach(mpu6050 *d, avr_t *avr, robot_model *model, uint8_t address_7bit);

#endif
