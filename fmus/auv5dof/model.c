/* The reference 5-DOF underactuated AUV: the equations, and nothing else.
 *
 * He et al. 2025, Eq. (11) with roll neglected and sway unactuated, signs reconstructed as the
 * standard underactuated AUV model (docs/plants.md, "The reference plant").  States eta = (x, y, z, theta, psi) earth-fixed
 * [m, m, m (down), rad, rad], nu = (u, v, w, q, r) body-fixed [m/s, m/s, m/s, rad/s, rad/s].
 *
 *   xdot     = u cos(psi) cos(theta) - v sin(psi) + w cos(psi) sin(theta)
 *   ydot     = u sin(psi) cos(theta) + v cos(psi) + w sin(psi) sin(theta)
 *   zdot     = -u sin(theta) + w cos(theta)
 *   thetadot = q
 *   psidot   = r / cos(theta)
 *   m1 udot  =  m2 v r - m3 w q - d1 u + tau_u + tau_d1
 *   m2 vdot  = -m1 u r - d2 v + tau_d2
 *   m3 wdot  =  m1 u q - d3 w + tau_d3
 *   m4 qdot  = (m3 - m1) u w - d4 q - g4 + tau_q + tau_d4
 *   m5 rdot  = (m1 - m2) u v - d5 r + tau_r + tau_d5
 *
 * m1 = M - X_udot, m2 = M - Y_vdot, m3 = M - Z_wdot, m4 = I_yy - M_qdot, m5 = I_zz - N_rdot,
 * d1 = -X_u - X_uu |u|, d2 = -Y_v - Y_vv |v|, d3 = -Z_w - Z_ww |w|, d4 = -M_q - M_qq |q|,
 * d5 = -N_r - N_rr |r|  (Appendix A: the hydrodynamic derivatives are negative),
 * g4 = BG_z W sin(theta): the pitch restoring moment of the metacentric height BG_z (zero when
 * BG_z = 0, the paper's Assumption 1).
 */
#include <math.h>

#include "model.h"

void setStartValues(ModelInstance *comp) {
    ModelData *p = &comp->modelData;

    /* Appendix A (SI) */
    p->M = 33.68;
    p->I_yy = 3.54;
    p->I_zz = 3.54;
    p->X_udot = -0.93;
    p->Y_vdot = -35.5;
    p->Z_wdot = -35.5;
    p->M_qdot = -4.88;
    p->N_rdot = -4.88;
    p->X_u = -8.105;
    p->X_uu = -3.9;
    p->Y_v = -62.025;
    p->Y_vv = -131.0;
    p->Z_w = -61.701;
    p->Z_ww = -131.0;
    p->M_q = -42.637;
    p->M_qq = -188.0;
    p->N_r = -48.776;
    p->N_rr = -94.0;
    p->W = 330.4;      /* M g [N] */
    p->BG_z = 0.0;     /* [m]: g4 = 0 */

    p->x0 = p->y0 = p->z0 = p->theta0 = p->psi0 = 0.0;
    p->u0 = p->v0 = p->w0 = p->q0 = p->r0 = 0.0;

    p->tau_u = p->tau_q = p->tau_r = 0.0;
    p->tau_d1 = p->tau_d2 = p->tau_d3 = p->tau_d4 = p->tau_d5 = 0.0;

    p->n_substeps = 10;

    calculateValues(comp);
}

Status calculateValues(ModelInstance *comp) {
    ModelData *p = &comp->modelData;
    if (IN_INITIALIZATION(comp)) {
        p->x = p->x0; p->y = p->y0; p->z = p->z0; p->theta = p->theta0; p->psi = p->psi0;
        p->u = p->u0; p->v = p->v0; p->w = p->w0; p->q = p->q0; p->r = p->r0;
    }
    return OK;
}

void getDerivatives(ModelInstance *comp, double dx[], size_t nx) {
    const ModelData *p = &comp->modelData;
    const double u = p->u, v = p->v, w = p->w, q = p->q, r = p->r;
    const double ct = cos(p->theta), st = sin(p->theta), cp = cos(p->psi), sp = sin(p->psi);
    (void)nx;

    const double m1 = p->M - p->X_udot;
    const double m2 = p->M - p->Y_vdot;
    const double m3 = p->M - p->Z_wdot;
    const double m4 = p->I_yy - p->M_qdot;
    const double m5 = p->I_zz - p->N_rdot;

    const double d1 = -p->X_u - p->X_uu * fabs(u);
    const double d2 = -p->Y_v - p->Y_vv * fabs(v);
    const double d3 = -p->Z_w - p->Z_ww * fabs(w);
    const double d4 = -p->M_q - p->M_qq * fabs(q);
    const double d5 = -p->N_r - p->N_rr * fabs(r);

    const double g4 = p->BG_z * p->W * st;

    /* kinematics */
    dx[0] = u * cp * ct - v * sp + w * cp * st;
    dx[1] = u * sp * ct + v * cp + w * sp * st;
    dx[2] = -u * st + w * ct;
    dx[3] = q;
    dx[4] = r / ct;

    /* kinetics */
    dx[5] = ( m2 * v * r - m3 * w * q - d1 * u + p->tau_u + p->tau_d1) / m1;
    dx[6] = (-m1 * u * r - d2 * v + p->tau_d2) / m2;
    dx[7] = ( m1 * u * q - d3 * w + p->tau_d3) / m3;
    dx[8] = ((m3 - m1) * u * w - d4 * q - g4 + p->tau_q + p->tau_d4) / m4;
    dx[9] = ((m1 - m2) * u * v - d5 * r + p->tau_r + p->tau_d5) / m5;
}

void getContinuousStates(ModelInstance *comp, double x[], size_t nx) {
    const ModelData *p = &comp->modelData;
    (void)nx;
    x[0] = p->x; x[1] = p->y; x[2] = p->z; x[3] = p->theta; x[4] = p->psi;
    x[5] = p->u; x[6] = p->v; x[7] = p->w; x[8] = p->q; x[9] = p->r;
}

void setContinuousStates(ModelInstance *comp, const double x[], size_t nx) {
    ModelData *p = &comp->modelData;
    (void)nx;
    p->x = x[0]; p->y = x[1]; p->z = x[2]; p->theta = x[3]; p->psi = x[4];
    p->u = x[5]; p->v = x[6]; p->w = x[7]; p->q = x[8]; p->r = x[9];
}

/* ---- get/set by value reference ---- */

static double *float64Field(ModelData *p, ValueReference vr) {
    switch (vr) {
        case vr_x: return &p->x;          case vr_y: return &p->y;
        case vr_z: return &p->z;          case vr_theta: return &p->theta;
        case vr_psi: return &p->psi;      case vr_u: return &p->u;
        case vr_v: return &p->v;          case vr_w: return &p->w;
        case vr_q: return &p->q;          case vr_r: return &p->r;
        case vr_tau_u: return &p->tau_u;  case vr_tau_q: return &p->tau_q;
        case vr_tau_r: return &p->tau_r;  case vr_tau_d1: return &p->tau_d1;
        case vr_tau_d2: return &p->tau_d2; case vr_tau_d3: return &p->tau_d3;
        case vr_tau_d4: return &p->tau_d4; case vr_tau_d5: return &p->tau_d5;
        case vr_M: return &p->M;          case vr_I_yy: return &p->I_yy;
        case vr_I_zz: return &p->I_zz;    case vr_X_udot: return &p->X_udot;
        case vr_Y_vdot: return &p->Y_vdot; case vr_Z_wdot: return &p->Z_wdot;
        case vr_M_qdot: return &p->M_qdot; case vr_N_rdot: return &p->N_rdot;
        case vr_X_u: return &p->X_u;      case vr_X_uu: return &p->X_uu;
        case vr_Y_v: return &p->Y_v;      case vr_Y_vv: return &p->Y_vv;
        case vr_Z_w: return &p->Z_w;      case vr_Z_ww: return &p->Z_ww;
        case vr_M_q: return &p->M_q;      case vr_M_qq: return &p->M_qq;
        case vr_N_r: return &p->N_r;      case vr_N_rr: return &p->N_rr;
        case vr_W: return &p->W;          case vr_BG_z: return &p->BG_z;
        case vr_x0: return &p->x0;        case vr_y0: return &p->y0;
        case vr_z0: return &p->z0;        case vr_theta0: return &p->theta0;
        case vr_psi0: return &p->psi0;    case vr_u0: return &p->u0;
        case vr_v0: return &p->v0;        case vr_w0: return &p->w0;
        case vr_q0: return &p->q0;        case vr_r0: return &p->r0;
        default: return NULL;
    }
}

Status getFloat64(ModelInstance *comp, ValueReference vr, double *value) {
    if (vr == vr_time) {
        *value = comp->time;
        return OK;
    }
    if (vr >= vr_der_x && vr <= vr_der_r) {
        double dx[NX];
        getDerivatives(comp, dx, NX);
        *value = dx[vr - vr_der_x];
        return OK;
    }
    double *field = float64Field(&comp->modelData, vr);
    if (!field) {
        logError(comp, "Unknown Float64 value reference %u.", (unsigned)vr);
        return Error;
    }
    *value = *field;
    return OK;
}

Status setFloat64(ModelInstance *comp, ValueReference vr, double value) {
    if (vr >= vr_x && vr <= vr_r) {
        logError(comp, "The state with value reference %u is calculated from its start parameter "
                 "(x0 .. r0) and cannot be set.", (unsigned)vr);
        return Error;
    }
    if (vr >= vr_x0 && vr <= vr_r0 && !IN_INITIALIZATION(comp)) {
        logError(comp, "The initial-state parameter with value reference %u has variability fixed: "
                 "set it before the end of initialization.", (unsigned)vr);
        return Error;
    }
    double *field = float64Field(&comp->modelData, vr);
    if (!field) {
        logError(comp, "Float64 value reference %u cannot be set.", (unsigned)vr);
        return Error;
    }
    *field = value;
    return OK;
}

Status getInt32(ModelInstance *comp, ValueReference vr, int *value) {
    if (vr != vr_n_substeps) {
        logError(comp, "Unknown Int32 value reference %u.", (unsigned)vr);
        return Error;
    }
    *value = comp->modelData.n_substeps;
    return OK;
}

Status setInt32(ModelInstance *comp, ValueReference vr, int value) {
    if (vr != vr_n_substeps) {
        logError(comp, "Unknown Int32 value reference %u.", (unsigned)vr);
        return Error;
    }
    if (!IN_INITIALIZATION(comp)) {
        logError(comp, "n_substeps has variability fixed: set it before the end of initialization.");
        return Error;
    }
    if (value < 1) {
        logError(comp, "n_substeps = %d is invalid: it must be an integer >= 1.", value);
        return Error;
    }
    comp->modelData.n_substeps = value;
    return OK;
}
