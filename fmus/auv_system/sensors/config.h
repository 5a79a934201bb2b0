/* The sensors of the reference AUV system: names, value references, storage (model.c: equations).
 *
 * Ten channels (x y z theta psi u v w q r): measured = true + bias, then rounded to a multiple of
 * the channel group's quantum when it is > 0 (positions, angles, velocities, rates).  With the
 * defaults (bias 0, quantum 0) the sensors are ideal.  The value references here and in FMI2.xml
 * must agree.
 */
#ifndef config_h
#define config_h

#define MODEL_IDENTIFIER SENSORS
#define MODEL_IDENTIFIER_STRING "SENSORS"

/* no dynamics: one placeholder state the plumbing integrates at zero rate */
#define NX 1
#define STATE_NAMES {"unused"}
#define CS_SUBSTEPS n_substeps
#define NCH 10

typedef enum {
    vr_time = 0,
    vr_in = 1,          /* inputs x .. r: vr 1..10 */
    vr_out = 11,        /* outputs x_m .. r_m: vr 11..20 */
    vr_bias = 21,       /* parameters bias_x .. bias_r: vr 21..30 */
    vr_q_pos = 31, vr_q_ang, vr_q_vel, vr_q_rate,  /* quanta [m], [rad], [m/s], [rad/s] */
    vr_n_substeps = 35,
    vr_unused = 36, vr_der_unused = 37
} ValueReference;

typedef struct {
    double in[NCH], bias[NCH];
    double q_pos, q_ang, q_vel, q_rate;
    double unused;
    int n_substeps;
} ModelData;

#endif /* config_h */
