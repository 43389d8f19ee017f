/* The simulated robot (robot_model.h): two first-order DC motors with x4 quadrature
 * encoders, a diff-drive body and an MPU-6050's rates and specific force. Plain C99, no
 * globals and no dynamic memory, so the hosted build and the simavr harness both link it.
 */
#include "robot_model.h"

#include <math.h>
#include <string.h>

#define MODEL_PI 3.14159265358979323846
#define MODEL_GRAVITY_M_S2 9.80665

robot_params robot_params_default(void)
{
    robot_params p;
    memset(&p, 0, sizeof p);
    p.no_load_speed_rad_s = 25.0;
    p.time_constant_s = 0.05;
    p.counts_per_rev = 1440.0;
    p.counts_per_rev_factor = 1.0;
    p.wheel_radius_m[0] = 0.033;
    p.wheel_radius_m[1] = 0.033;
    p.wheel_separation_m = 0.16;
    p.gyro_bias_std_rad_s = 0.005;
    p.gyro_noise_std_rad_s = 0.002;
    p.accel_noise_std_m_s2 = 0.05;
    return p;
}

/* splitmix64, only to spread a user's seed (0, 1, 2 ...) over the xorshift state: a
 * xorshift generator started from a small number gives correlated first outputs, and
 * it must never start from 0. */
static uint64_t seed_mix(uint64_t z)
{
    z += 0x9E3779B97F4A7C15ull;
    z = (z ^ (z >> 30)) * 0xBF58476D1CE4E5B9ull;
    z = (z ^ (z >> 27)) * 0x94D049BB133111EBull;
    return z ^ (z >> 31);
}

/* xorshift64* (Vigna): 64 bits per call. */
static uint64_t rng_next(robot_model *m)
{
    uint64_t x = m->rng;
    x ^= x >> 12;
    x ^= x << 25;
    x ^= x >> 27;
    m->rng = x;
    return x * 2685821657736338717ull;
}

/* Uniform in (0, 1]: the top 53 bits, never 0 (Box-Muller takes its logarithm). */
static double rng_uniform_open0(robot_model *m)
{
    return ((double)(rng_next(m) >> 11) + 1.0) * (1.0 / 9007199254740992.0);
}

double robot_model_gauss(robot_model *m)
{
    /* Box-Muller, one of the pair per call: the model has no slot to keep the spare. */
    double u1 = rng_uniform_open0(m);
    double u2 = rng_uniform_open0(m);
    return sqrt(-2.0 * log(u1)) * cos(2.0 * MODEL_PI * u2);
}

void robot_model_init(robot_model *m, const robot_params *p, uint64_t seed,
                      double x_m, double y_m, double theta_rad)
{
    memset(m, 0, sizeof *m);
    m->p = *p;
    m->rng = seed_mix(seed);
    if (m->rng == 0) {
        m->rng = 0x9E3779B97F4A7C15ull;
    }
    m->x_m = x_m;
    m->y_m = y_m;
    m->theta_rad = theta_rad;
    m->gyro_bias_rad_s = p->gyro_bias_std_rad_s * robot_model_gauss(m);
}

static double clamp_duty(double d)
{
    if (d > 1.0) {
        return 1.0;
    }
    if (d >= -1.0) {
        return d;
    }
    return d < -1.0 ? -1.0 : 0.0; /* the last case is NaN: treat as a brake */
}

/* The body's speed and turn rate from the wheels' speeds; zero on blocks. */
static void body_rates(robot_model *m)
{
    const double r_l = m->p.wheel_radius_m[0];
    const double r_r = m->p.wheel_radius_m[1];
    const double sep = m->p.wheel_separation_m;
    if (m->p.on_blocks || !(sep > 0.0)) {
        m->v_m_s = 0.0;
        m->omega_rad_s = 0.0;
    } else {
        m->v_m_s = 0.5 * (r_l * m->wheel_speed_rad_s[0] + r_r * m->wheel_speed_rad_s[1]);
        m->omega_rad_s = (r_r * m->wheel_speed_rad_s[1] - r_l * m->wheel_speed_rad_s[0]) / sep;
    }
}

void robot_model_place(robot_model *m, bool on_blocks)
{
    m->p.on_blocks = on_blocks;
    body_rates(m);
    /* The next step's forward acceleration is then the wheels' own, not the jump from
     * the old placement's speed to the new one's. */
    m->v_prev_m_s = m->v_m_s;
}

/* The wheel (0 left, 1 right) that motor/encoder channel c is connected to. A swapped
 * robot has both of a wheel's cables (motor and encoder) on the other channel. */
static int wheel_of_channel(const robot_params *p, int c)
{
    return p->swapped ? 1 - c : c;
}

void robot_model_step(robot_model *m, double dt_s, double duty_channel0, double duty_channel1)
{
    if (!(dt_s > 0.0)) {
        return;
    }
    const double duty_ch[2] = {clamp_duty(duty_channel0), clamp_duty(duty_channel1)};
    double wheel_duty[2] = {0.0, 0.0};
    for (int c = 0; c < 2; c++) {
        double d = m->p.motor_reversed[c] ? -duty_ch[c] : duty_ch[c];
        wheel_duty[wheel_of_channel(&m->p, c)] = d;
    }

    /* The first-order law solved exactly for a duty held over dt: the speed relaxes
     * towards its target exponentially, the angle is the integral of that speed. */
    double dist_m[2];
    const double tau = m->p.time_constant_s;
    for (int w = 0; w < 2; w++) {
        const double target = wheel_duty[w] * m->p.no_load_speed_rad_s;
        const double w0 = m->wheel_speed_rad_s[w];
        double w1;
        double dangle;
        if (tau > 0.0) {
            const double decay = exp(-dt_s / tau);
            w1 = target + (w0 - target) * decay;
            dangle = target * dt_s + (w0 - target) * tau * (1.0 - decay);
        } else {
            w1 = target;
            dangle = target * dt_s;
        }
        m->wheel_speed_rad_s[w] = w1;
        m->wheel_angle_rad[w] += dangle;
        dist_m[w] = dangle * m->p.wheel_radius_m[w];
    }

    const double sep = m->p.wheel_separation_m;
    body_rates(m);
    if (!m->p.on_blocks && sep > 0.0) {
        /* The pose over the step from the distances the wheels rolled: an arc of constant
         * curvature (exact for that), the midpoint rule when it is all but straight. */
        const double ds = 0.5 * (dist_m[0] + dist_m[1]);
        const double dth = (dist_m[1] - dist_m[0]) / sep;
        const double th = m->theta_rad;
        if (fabs(dth) > 1e-9) {
            const double radius = ds / dth;
            m->x_m += radius * (sin(th + dth) - sin(th));
            m->y_m -= radius * (cos(th + dth) - cos(th));
        } else {
            m->x_m += ds * cos(th + 0.5 * dth);
            m->y_m += ds * sin(th + 0.5 * dth);
        }
        m->theta_rad = remainder(th + dth, 2.0 * MODEL_PI);
    }

    m->accel_forward_m_s2 = (m->v_m_s - m->v_prev_m_s) / dt_s;
    m->v_prev_m_s = m->v_m_s;
    m->time_s += dt_s;
}

int32_t robot_model_encoder_count(const robot_model *m, int channel)
{
    if (channel < 0 || channel > 1) {
        return 0;
    }
    const int w = wheel_of_channel(&m->p, channel);
    /* The edges sit at fixed angles, so a reversed encoder reports exactly the negated
     * count (not floor of the negated angle). */
    const double counts_per_rev = m->p.counts_per_rev * m->p.counts_per_rev_factor;
    const double edges = floor(m->wheel_angle_rad[w] * counts_per_rev / (2.0 * MODEL_PI));
    /* Cumulative counts wrap as an int32 does in the firmware; fmod keeps the
     * conversion defined however long the run. */
    const int64_t wrapped = (int64_t)fmod(edges, 4294967296.0);
    uint32_t count = (uint32_t)wrapped;
    if (m->p.encoder_reversed[channel]) {
        count = 0u - count;
    }
    return (int32_t)count;
}

void robot_model_imu(robot_model *m, double gyro_rad_s[3], double accel_m_s2[3])
{
    const double gn = m->p.gyro_noise_std_rad_s;
    const double an = m->p.accel_noise_std_m_s2;
    /* The body's rates, and its specific force: the forward acceleration, the centripetal
     * acceleration v * omega towards the turn's centre (+y for a left turn), and the
     * reaction to gravity on z. An IMU turned by pi about x sees y and z negated. */
    const double flip = m->p.imu_flipped ? -1.0 : 1.0;
    const double rate_z = flip * m->omega_rad_s;
    const double force_y = flip * (m->v_m_s * m->omega_rad_s);
    const double force_z = flip * MODEL_GRAVITY_M_S2;
    gyro_rad_s[0] = gn * robot_model_gauss(m);
    gyro_rad_s[1] = gn * robot_model_gauss(m);
    gyro_rad_s[2] = rate_z + m->gyro_bias_rad_s + gn * robot_model_gauss(m);
    accel_m_s2[0] = m->accel_forward_m_s2 + an * robot_model_gauss(m);
    accel_m_s2[1] = force_y + an * robot_model_gauss(m);
    accel_m_s2[2] = force_z + an * robot_model_gauss(m);
}
