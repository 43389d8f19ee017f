/* One wheel's speed controller: the setpoint ramped within the acceleration limit, the
 * speed estimated from the encoder, and a PI loop with feed-forward and anti-windup that
 * gives the motor's duty. Pure: the caller brings the encoder count and the time step. */
#ifndef FW_WHEEL_H
#define FW_WHEEL_H

#include <stdint.h>

typedef struct {
    float counts_per_rev;
    float max_accel_rad_s2;     /* the ramp's limit, as HELLO_REPLY announces it */
    float no_load_speed_rad_s;  /* the motor at full duty: duty = setpoint / this, fed forward */
    float kp_per_rad_s;         /* duty (-1..1) per rad/s of speed error */
    float ki_per_rad;           /* duty per rad of integrated speed error */
    float speed_filter_s;       /* time constant of the speed estimate's low-pass filter */
} wheel_params;

typedef struct {
    float target_rad_s;  /* the setpoint in force */
    float ramped_rad_s;  /* the setpoint the loop follows, within the acceleration limit */
    float speed_rad_s;   /* estimated from the encoder */
    float integral;      /* the PI's integral term, in duty */
    int32_t last_count;
    int16_t duty;        /* the last output, -255..255 */
} wheel_ctl;

void wheel_init(wheel_ctl *w, int32_t count);

/* Brake: setpoints, integral and duty to zero at once (protocol section 6: no ramp). */
void wheel_brake(wheel_ctl *w);

/* One control step of `dt_s` with the wheel's encoder at `count` (as the wheel drives
 * forward); returns the duty, -255..255, forward positive. */
int16_t wheel_update(wheel_ctl *w, const wheel_params *p, int32_t count, float dt_s);

#endif
