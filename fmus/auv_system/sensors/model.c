/* The sensors of the reference AUV system (config.h has the variables).
 *
 *   m_i = true_i + bias_i, rounded to quantum * round(m_i / quantum) when the channel's quantum > 0
 *
 * The outputs depend directly on the inputs (direct feed-through, no state).
 */
#include <math.h>

#include "model.h"

static double quantum(const ModelData *p, int i) {
    return i < 3 ? p->q_pos : i < 5 ? p->q_ang : i < 8 ? p->q_vel : p->q_rate;
}

void setStartValues(ModelInstance *comp) {
    ModelData *p = &comp->modelData;
    for (int i = 0; i < NCH; i++) p->in[i] = p->bias[i] = 0.0;
    p->q_pos = p->q_ang = p->q_vel = p->q_rate = 0.0;
    p->unused = 0.0;
    p->n_substeps = 1;
}

Status calculateValues(ModelInstance *comp) {
    const ModelData *p = &comp->modelData;
    if (!(p->q_pos >= 0) || !(p->q_ang >= 0) || !(p->q_vel >= 0) || !(p->q_rate >= 0)) {
        logError(comp, "the quanta (%g, %g, %g, %g) must be >= 0.", p->q_pos, p->q_ang, p->q_vel, p->q_rate);
        return Error;
    }
    return OK;
}

void getDerivatives(ModelInstance *comp, double dx[], size_t nx) { (void)comp; (void)nx; dx[0] = 0.0; }

void getContinuousStates(ModelInstance *comp, double x[], size_t nx) {
    (void)nx;
    x[0] = comp->modelData.unused;
}

void setContinuousStates(ModelInstance *comp, const double x[], size_t nx) {
    (void)nx;
    comp->modelData.unused = x[0];
}

Status getFloat64(ModelInstance *comp, ValueReference vr, double *value) {
    ModelData *p = &comp->modelData;
    if (vr == vr_time) { *value = comp->time; return OK; }
    if (vr >= vr_in && vr < vr_in + NCH) { *value = p->in[vr - vr_in]; return OK; }
    if (vr >= vr_out && vr < vr_out + NCH) {
        const int i = vr - vr_out;
        const double m = p->in[i] + p->bias[i], q = quantum(p, i);
        *value = q > 0 ? q * round(m / q) : m;
        return OK;
    }
    if (vr >= vr_bias && vr < vr_bias + NCH) { *value = p->bias[vr - vr_bias]; return OK; }
    switch (vr) {
        case vr_q_pos: *value = p->q_pos; return OK;
        case vr_q_ang: *value = p->q_ang; return OK;
        case vr_q_vel: *value = p->q_vel; return OK;
        case vr_q_rate: *value = p->q_rate; return OK;
        case vr_unused: *value = p->unused; return OK;
        case vr_der_unused: *value = 0.0; return OK;
        default: break;
    }
    logError(comp, "Unknown Float64 value reference %u.", (unsigned)vr);
    return Error;
}

Status setFloat64(ModelInstance *comp, ValueReference vr, double value) {
    ModelData *p = &comp->modelData;
    if (vr >= vr_in && vr < vr_in + NCH) { p->in[vr - vr_in] = value; return OK; }
    if (!IN_INITIALIZATION(comp)) {
        logError(comp, "Parameter with value reference %u has variability fixed: set it before the end "
                 "of initialization.", (unsigned)vr);
        return Error;
    }
    if (vr >= vr_bias && vr < vr_bias + NCH) { p->bias[vr - vr_bias] = value; return OK; }
    switch (vr) {
        case vr_q_pos: p->q_pos = value; return OK;
        case vr_q_ang: p->q_ang = value; return OK;
        case vr_q_vel: p->q_vel = value; return OK;
        case vr_q_rate: p->q_rate = value; return OK;
        default: break;
    }
    logError(comp, "Float64 value reference %u cannot be set.", (unsigned)vr);
    return Error;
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
        logError(comp, "Int32 value reference %u = %d cannot be set.", (unsigned)vr, value);
        return Error;
    }
    comp->modelData.n_substeps = value;
    return OK;
}
