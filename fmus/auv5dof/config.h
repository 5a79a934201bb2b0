/* The variables of the reference 5-DOF AUV (model.c has its equations): names, value references, storage.
 *
 * The value references here and in FMI2.xml / FMI3.xml must agree (tests/test_fmu_build.py checks
 * it by reading every variable back through FMPy).  The FMI plumbing in fmus/common reads NX,
 * CS_SUBSTEPS and MODEL_IDENTIFIER from this file; the equations are in model.c.
 */
#ifndef config_h
#define config_h

#define MODEL_IDENTIFIER AUV5DOF
#define MODEL_IDENTIFIER_STRING "AUV5DOF"

/* number of continuous states, and their names (for error messages) */
#define NX 10
#define STATE_NAMES {"x", "y", "z", "theta", "psi", "u", "v", "w", "q", "r"}

/* ModelData field that holds the co-simulation RK4 substep count (per communication step) */
#define CS_SUBSTEPS n_substeps

typedef enum {
    vr_time = 0,

    /* continuous states = outputs: earth-fixed position [m], pitch and yaw [rad],
       body-fixed velocities [m/s] and angular rates [rad/s] */
    vr_x = 1, vr_y, vr_z, vr_theta, vr_psi, vr_u, vr_v, vr_w, vr_q, vr_r,

    /* their derivatives: der(x) = vr_der_x, ... */
    vr_der_x = 11, vr_der_y, vr_der_z, vr_der_theta, vr_der_psi,
    vr_der_u, vr_der_v, vr_der_w, vr_der_q, vr_der_r,

    /* inputs: surge force [N], pitch and yaw moments [N m], disturbances tau_d1..3 [N], tau_d4..5 [N m] */
    vr_tau_u = 21, vr_tau_q, vr_tau_r, vr_tau_d1, vr_tau_d2, vr_tau_d3, vr_tau_d4, vr_tau_d5,

    /* parameters, Appendix A of He et al. 2025 */
    vr_M = 29,   /* mass [kg] */
    vr_I_yy,     /* pitch moment of inertia [kg m^2] */
    vr_I_zz,     /* yaw moment of inertia [kg m^2] */
    vr_X_udot,   /* added mass [kg] */
    vr_Y_vdot,   /* added mass [kg] */
    vr_Z_wdot,   /* added mass [kg] */
    vr_M_qdot,   /* added inertia [kg m^2] */
    vr_N_rdot,   /* added inertia [kg m^2] */
    vr_X_u,      /* linear damping [kg/s] */
    vr_X_uu,     /* quadratic damping [kg/m] */
    vr_Y_v,      /* [kg/s] */
    vr_Y_vv,     /* [kg/m] */
    vr_Z_w,      /* [kg/s] */
    vr_Z_ww,     /* [kg/m] */
    vr_M_q,      /* [kg m^2/s] */
    vr_M_qq,     /* [kg m^2] */
    vr_N_r,      /* [kg m^2/s] */
    vr_N_rr,     /* [kg m^2] */
    vr_W,        /* weight (= buoyancy) [N] */
    vr_BG_z,     /* vertical distance from the centre of buoyancy down to the centre of gravity [m] */

    /* initial state */
    vr_x0 = 49, vr_y0, vr_z0, vr_theta0, vr_psi0, vr_u0, vr_v0, vr_w0, vr_q0, vr_r0,

    /* co-simulation: RK4 substeps per communication step (Integer / Int32) */
    vr_n_substeps = 59
} ValueReference;

typedef struct {
    /* states */
    double x, y, z, theta, psi, u, v, w, q, r;
    /* inputs */
    double tau_u, tau_q, tau_r, tau_d1, tau_d2, tau_d3, tau_d4, tau_d5;
    /* parameters */
    double M, I_yy, I_zz, X_udot, Y_vdot, Z_wdot, M_qdot, N_rdot;
    double X_u, X_uu, Y_v, Y_vv, Z_w, Z_ww, M_q, M_qq, N_r, N_rr;
    double W, BG_z;
    double x0, y0, z0, theta0, psi0, u0, v0, w0, q0, r0;
    int n_substeps;
} ModelData;

#endif /* config_h */
