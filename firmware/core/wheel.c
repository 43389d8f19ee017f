/* The per-wheel PI speed loop. Feed-forward carries the setpoint (the motor's duty for that
 * speed at no load), so the PI only corrects the load and the model's error; the integral
 * stops growing while the output is saturated in the direction it pushes (conditional
 * integration), so it does not wind up during a ramp the motor cannot follow. */
#include "wheel.h"

#define TWO_PI 6.28318530718f
#define DUTY_FULL 255.0f

void wheel_init(wheel_ctl *w, int32_t count) {
    w->target_rad_s = w->ramped_rad_s = w->speed_rad_s = w->integral = 0.0f;
    w->last_count = count;
    w->duty = 0;
}

void wheel_brake(wheel_ctl *w) {
    w->target_rad_s = w->ramped_rad_s = w->integral = 0.0f;
    w->duty = 0;
}

int16_t wheel_update(wheel_ctl *w, const wheel_params *p, int32_t count, float dt_s) {
    /* the difference of two wrapping int32 counts, as unsigned to keep the wrap defined */
    int32_t delta = (int32_t)((uint32_t)count - (uint32_t)w->last_count);
    w->last_count = count;
    float raw_rad_s = (float)delta * (TWO_PI / p->counts_per_rev) / dt_s;
    w->speed_rad_s += (raw_rad_s - w->speed_rad_s) * (dt_s / (dt_s + p->speed_filter_s));

    float step = p->max_accel_rad_s2 * dt_s;
    float gap = w->target_rad_s - w->ramped_rad_s;
    w->ramped_rad_s += gap > step ? step : (gap < -step ? -step : gap);

    if (w->ramped_rad_s == 0.0f && w->target_rad_s == 0.0f) {
        w->integral = 0.0f; /* held at zero: brake, nothing to correct */
        w->duty = 0;
        return 0;
    }
    float error = w->ramped_rad_s - w->speed_rad_s;
    float u = w->ramped_rad_s / p->no_load_speed_rad_s + p->kp_per_rad_s * error + w->integral;
    if (u > 1.0f) {
        u = 1.0f;
        if (error < 0.0f)
            w->integral += p->ki_per_rad * error * dt_s;
    } else if (u < -1.0f) {
        u = -1.0f;
        if (error > 0.0f)
            w->integral += p->ki_per_rad * error * dt_s;
    } else {
        w->integral += p->ki_per_rad * error * dt_s;
    }
    float scaled = u * DUTY_FULL;
    w->duty = (int16_t)(scaled >= 0.0f ? scaled + 0.5f : scaled - 0.5f);
    return w->duty;
}
