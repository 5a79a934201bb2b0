/* The thrusters of the reference AUV system: names, value references, storage (model.c: equations).
 *
 * Three channels (surge force, pitch and yaw moments): the commanded value saturated at +-limit,
 * then a first-order lag with time constant T (T = 0: no lag, the output is the saturated command).
 * The value references here and in FMI2.xml must agree.
 */
#ifndef config_h
#define config_h

#define MODEL_IDENTIFIER THRUSTERS
#define MODEL_IDENTIFIER_STRING "THRUSTERS"

#define NX 3
#define STATE_NAMES {"f_u", "f_q", "f_r"}
#define CS_SUBSTEPS n_substeps

typedef enum {
    vr_time = 0,
    vr_tau_u_cmd = 1, vr_tau_q_cmd, vr_tau_r_cmd,   /* inputs: commanded force [N], moments [N m] */
    vr_tau_u = 4, vr_tau_q, vr_tau_r,               /* outputs: applied force [N], moments [N m] */
    vr_f_u = 7, vr_f_q, vr_f_r,                     /* states of the lag */
    vr_der_f_u = 10, vr_der_f_q, vr_der_f_r,
    vr_T = 13,                                      /* time constant [s], 0: ideal */
    vr_tau_u_max, vr_tau_q_max, vr_tau_r_max,       /* saturation [N], [N m] */
    vr_n_substeps = 17
} ValueReference;

typedef struct {
    double tau_u_cmd, tau_q_cmd, tau_r_cmd;
    double f_u, f_q, f_r;
    double T, tau_u_max, tau_q_max, tau_r_max;
    int n_substeps;
} ModelData;

#endif /* config_h */
