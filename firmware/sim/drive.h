/* The simavr harness's drive train on the reference board's pins (board/uno_tb6612.h):
 * the TB6612FNG H-bridge as the firmware's registers command it, and the two quadrature
 * encoders, whose edges are driven onto the AVR's input pins from the robot model. */
#ifndef SIM_DRIVE_H
#define SIM_DRIVE_H

#include <stdbool.h>
#include <stdint.h>

#include "robot_model.h"
#include "sim_avr.h"

/* Edges one channel may be given per millisecond: 40 k edges/s, seven times what the
 * default motors reach (about 5.7 k/s at no load); more would outrun the firmware's
 * interrupt handler (simavr then crashes rather than missing edges). A faster model
 * falls behind and catches up later instead. */
#define DRIVE_MAX_EDGES_PER_MS 40

typedef struct {
    avr_irq_t *pin_a, *pin_b;
    int32_t shown;  /* the count the pins show now */
    int32_t target; /* the model's count at the last step */
    int sign;       /* direction of the edges still to come */
    avr_cycle_count_t interval;
    bool a, b;      /* the pin levels */
} drive_encoder;

typedef struct {
    avr_t *avr;
    robot_model *model;
    avr_cycle_count_t cycles_per_ms;
    drive_encoder enc[2];
    bool warned_pullup;
} drive;

void drive_attach(drive *d, avr_t *avr, robot_model *model);

/* The duty (-1..1) the H-bridge applies to motor channel 0 (A, left) or 1 (B, right):
 * Timer1's compare register over TOP, signed by IN1/IN2, 0 when braking, in standby, or
 * when the PWM output is not connected to its pin. */
double drive_duty(const drive *d, int channel);

/* Plan the encoder edges towards the model's counts, spread evenly over the next
 * millisecond. Called after each model step. */
void drive_schedule_edges(drive *d);

/* After an AVR reset (which clears the PIN registers): put the encoder levels back on
 * the pins; the edge timers were cancelled with all the others. */
void drive_on_reset(drive *d);

#endif
