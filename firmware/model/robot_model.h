/* The simulated robot around the firmware: two DC motors, their quadrature encoders, an
 * MPU-6050's rates and specific force, and the diff-drive body. Seeded, so a run repeats.
 * One model for the hosted build (hal/hosted) and the simavr harness (sim/), so the
 * firmware meets the same robot in both.
 *
 * The motor is a first-order DC motor: at duty d (-1..1, as the motor's terminals see
 * it) its wheel speed w approaches d * no_load_speed_rad_s with the mechanical time
 * constant tau:  dw/dt = (d * no_load_speed_rad_s - w) / tau.  A duty of exactly 0 is a
 * short brake: the same law with d = 0. The encoder counts x4 quadrature edges,
 * counts_per_rev_factor * counts_per_rev per wheel revolution (counts_per_rev is what the
 * firmware believes, the factor 1 unless the encoders are not the ones it was built for).
 * On blocks the wheels turn and the body stays; robot_model_place moves the robot between
 * blocks and floor while it runs.
 *
 * Wiring as built: `motor_reversed[c]` (motor channel c turns backwards for a positive
 * duty), `encoder_reversed[c]` (its encoder counts down while the wheel drives forward)
 * and `swapped` (channel 0 drives the right wheel). Channel 0 is the firmware's left,
 * channel 1 its right. `imu_flipped`: the IMU is mounted upside down, turned by pi about
 * its x (forward) axis, so the rates and the specific force it measures have y and z
 * negated (at rest its z reads -g). A correctly wired robot has all of them false and
 * the factor 1.
 */
#ifndef FW_ROBOT_MODEL_H
#define FW_ROBOT_MODEL_H

#include <stdbool.h>
#include <stdint.h>

typedef struct {
    double no_load_speed_rad_s;  /* wheel speed at full duty, no load */
    double time_constant_s;      /* the motor's mechanical time constant */
    double counts_per_rev;       /* encoder counts per wheel revolution (x4), as the
                                  * firmware is built for */
    double counts_per_rev_factor; /* the encoders' true counts per revolution over
                                   * counts_per_rev (> 0; 1 when they match) */
    double wheel_radius_m[2];    /* left, right */
    double wheel_separation_m;
    double gyro_bias_std_rad_s;  /* the gyro's z bias is drawn from N(0, this) */
    double gyro_noise_std_rad_s; /* white noise on every gyro sample */
    double accel_noise_std_m_s2; /* white noise on every accelerometer sample */
    bool on_blocks;
    bool motor_reversed[2];
    bool encoder_reversed[2];
    bool swapped;
    bool imu_flipped;
} robot_params;

/* The defaults: the reference board's motors (board/uno_tb6612.h), the simulated
 * firmware's geometry (0.033 m wheels, 0.16 m apart). */
robot_params robot_params_default(void);

typedef struct {
    robot_params p;
    uint64_t rng;                /* xorshift64* state */
    double wheel_speed_rad_s[2]; /* left, right wheel (not channel) */
    double wheel_angle_rad[2];
    double x_m, y_m, theta_rad;  /* the body's true pose in the world */
    double v_m_s, omega_rad_s;
    double v_prev_m_s, accel_forward_m_s2;
    double gyro_bias_rad_s;
    double time_s;
} robot_model;

void robot_model_init(robot_model *m, const robot_params *p, uint64_t seed,
                      double x_m, double y_m, double theta_rad);

/* Let dt_s pass with the motor channels at these duties (-1..1 each, clamped). */
void robot_model_step(robot_model *m, double dt_s, double duty_channel0, double duty_channel1);

/* Lift the robot onto blocks (true) or set it down on the floor (false), between two
 * steps. The wheels keep turning as they were; the body's rates take the new placement
 * at once (on the floor, the wheels' speeds; on blocks, zero) and the accelerometer sees
 * no step from the change itself. */
void robot_model_place(robot_model *m, bool on_blocks);

/* The count encoder channel c reports (x4 quadrature, cumulative, as wired). */
int32_t robot_model_encoder_count(const robot_model *m, int channel);

/* One IMU sample, with bias and noise: in the body frame (x forward, y left, z up), or
 * with y and z negated when the IMU is flipped (the bias and the noise are the sensor's
 * own, in its frame). */
void robot_model_imu(robot_model *m, double gyro_rad_s[3], double accel_m_s2[3]);

/* A standard normal draw from the model's generator. */
double robot_model_gauss(robot_model *m);

#endif
