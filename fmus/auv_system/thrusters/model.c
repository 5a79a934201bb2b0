/* The thrusters of the reference AUV system (config.h has the variables).
 *
 *   s_i   = min(max(cmd_i, -max_i), max_i)          saturation
 *   T f_i' = s_i - f_i                               first-order lag (T > 0)
 *   out_i = f_i if T > 0 else s_i                    T = 0: ideal (output = saturated command)
 */
#include <math.h>

#include "model.h"

static double saturate(double v, double limit) { return v > limit ? limit : (v < -limit ? -limit : v); }

void setStartValues(ModelInstance *comp) {
    ModelData *p = &comp->modelData;
    p->tau_u_cmd = p->tau_q_cmd = p->tau_r_cmd = 0.0;
    p->f_u = p->f_q = p->f_r = 0.0;
    p->T = 0.0;
    p->tau_u_max = 1e6;
    p->tau_q_max = 1e6;
    p->tau_r_max = 1e6;
    p->n_substeps = 10;
}

Status calculateValues(ModelInstance *comp) {
    ModelData *p = &comp->modelData;
    if (IN_INITIALIZATION(comp)) {
        p->f_u = p->f_q = p->f_r = 0.0;
    }
    if (p->T < 0 || !(p->tau_u_max >= 0) || !(p->tau_q_max >= 0) || !(p->tau_r_max >= 0)) {
        logError(comp, "T = %g and the limits (%g, %g, %g) must be >= 0.", p->T, p->tau_u_max,
                 p->tau_q_max, p->tau_r_max);
        return Error;
    }
    return OK;
}

void getDerivatives(ModelInstance *comp, double dx[], size_t nx) {
    const ModelData *p = &comp->modelData;
    (void)nx;
    if (p->T > 0) {
        dx[0] = (saturate(p->tau_u_cmd, p->tau_u_max) - p->f_u) / p->T;
        dx[1] = (saturate(p->tau_q_cmd, p->tau_q_max) - p->f_q) / p->T;
        dx[2] = (saturate(p->tau_r_cmd, p->tau_r_max) - p->f_r) / p->T;
    } else {
        dx[0] = dx[1] = dx[2] = 0.0;
    }
}

void getContinuousStates(ModelInstance *comp, double x[], size_t nx) {
    const ModelData *p = &comp->modelData;
    (void)nx;
    x[0] = p->f_u; x[1] = p->f_q; x[2] = p->f_r;
}

void setContinuousStates(ModelInstance *comp, const double x[], size_t nx) {
    ModelData *p = &comp->modelData;
    (void)nx;
    p->f_u = x[0]; p->f_q = x[1]; p->f_r = x[2];
}

static double *float64Field(ModelData *p, ValueReference vr) {
    switch (vr) {
        case vr_tau_u_cmd: return &p->tau_u_cmd;  case vr_tau_q_cmd: return &p->tau_q_cmd;
        case vr_tau_r_cmd: return &p->tau_r_cmd;
        case vr_f_u: return &p->f_u;  case vr_f_q: return &p->f_q;  case vr_f_r: return &p->f_r;
        case vr_T: return &p->T;
        case vr_tau_u_max: return &p->tau_u_max;  case vr_tau_q_max: return &p->tau_q_max;
        case vr_tau_r_max: return &p->tau_r_max;
        default: return NULL;
    }
}

Status getFloat64(ModelInstance *comp, ValueReference vr, double *value) {
    ModelData *p = &comp->modelData;
    if (vr == vr_time) { *value = comp->time; return OK; }
    if (vr >= vr_tau_u && vr <= vr_tau_r) {
        const int i = vr - vr_tau_u;
        const double cmd[3] = {p->tau_u_cmd, p->tau_q_cmd, p->tau_r_cmd};
        const double lim[3] = {p->tau_u_max, p->tau_q_max, p->tau_r_max};
        const double state[3] = {p->f_u, p->f_q, p->f_r};
        *value = p->T > 0 ? state[i] : saturate(cmd[i], lim[i]);
        return OK;
    }
    if (vr >= vr_der_f_u && vr <= vr_der_f_r) {
        double dx[NX];
        getDerivatives(comp, dx, NX);
        *value = dx[vr - vr_der_f_u];
        return OK;
    }
    double *field = float64Field(p, vr);
    if (!field) {
        logError(comp, "Unknown Float64 value reference %u.", (unsigned)vr);
        return Error;
    }
    *value = *field;
    return OK;
}

Status setFloat64(ModelInstance *comp, ValueReference vr, double value) {
    if (vr >= vr_f_u && vr <= vr_der_f_r) {
        logError(comp, "Value reference %u is a state or derivative and cannot be set.", (unsigned)vr);
        return Error;
    }
    if (vr >= vr_T && !IN_INITIALIZATION(comp)) {
        logError(comp, "Parameter with value reference %u has variability fixed: set it before the end "
                 "of initialization.", (unsigned)vr);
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
    if (vr != vr_n_substeps || !IN_INITIALIZATION(comp) || value < 1) {
        logError(comp, "Int32 value reference %u = %d cannot be set (n_substeps: an integer >= 1, "
                 "before the end of initialization).", (unsigned)vr, value);
        return Error;
    }
    comp->modelData.n_substeps = value;
    return OK;
}
