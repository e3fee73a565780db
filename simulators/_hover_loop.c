/* The hover episode of simulators/_hover_episode.py with the linear hover controller
 * (policies/hover.py), as one C loop: no Python bytecode runs between two fdm.run() calls.
 *
 * It calls the same JSBSim bindings the Python path calls (fdm.run, the property nodes'
 * get_double_value / set_double_value) and does the same double arithmetic in the same
 * order: measure, controller, stick clipping, cost terms and termination are line for line
 * the Python code (compiled with -ffp-contract=off, so no fused multiply-add changes a
 * rounding). The Python code stays the reference; tests/test_hover_fast.py compares them.
 *
 * fly(run, getters, setters, config, noise, gains, integral, max_steps)
 *   run      fdm.run
 *   getters  13 callables, simulators._hover_episode.STATE order
 *   setters  4 callables, the sticks (collective, elevator, aileron, rudder)
 *   config   tuple of 42 floats, the order of CONFIG below
 *   noise    None, or a C-contiguous float64 buffer of (max_steps + 1) x 12 sensor noise values
 *   gains    12 or 15 floats; integral: whether the 3 integral gains are used
 * returns (total, steps, reason, saturated, sum_e2, sum_yaw2, (5 cost totals))
 *   total is the sum of minus each step's returned cost (no crash penalty); reason is an
 *   index into _hover_episode.REASONS (0: none).
 *
 * Stepper(run, getters, setters, config, noise, max_steps, obs_out, info_keys): the same episode
 * one step at a time, for HoverEnv.step (any policy). tick(a0, a1, a2, a3) writes the observation
 * into obs_out (a writable float64 buffer of 15) and returns (capped cost, reason, steps, info),
 * as _hover_episode.Episode.tick; info maps the 5 info_keys to the step's cost terms. state() ->
 * (steps, saturated, sum_e2, sum_yaw2, (5 cost totals)). config's controller fields (position,
 * integral and action limits) are not used. Both paths run step_once below.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <math.h>
#include <string.h>

enum { N_STATE = 13, N_STICKS = 4, N_NOISE = 12, N_OBS = 15, MAX_DELAY = 1024 };
enum { R_NONE, R_NONFINITE, R_BOX, R_ATTITUDE, R_LOW, R_RPM };

/* config: t00..t22 (9), psi_trim, trim sticks (4), stick low (4), stick high (4), target n e d (3),
 * weights wp wv wa wu wr (5, already times dt; wr over dt^2), cap, dt, ft, max_e2, attitude limit,
 * lowest height (ft), rpm low, rpm high, position limit, integral limit, action limit, delay */
enum { CONFIG = 42 };

typedef struct {
    PyObject *get[N_STATE];
    PyObject *set[N_STICKS];
    PyObject *run;
    double t00, t01, t02, t10, t11, t12, t20, t21, t22, psi_trim;
    double k[4], lo[4], hi[4];
    double tn, te, td, wp, wv, wa, wu, wr, cap, dt, ft;
    double max_e2, att_lim, h_min, rpm_low, rpm_high;
    double pos_lim, int_lim, act_lim;
    long delay;
    const double *noise;
    double i0, i1, i2;
} Loop;

typedef struct {
    double values[N_OBS];
    double en, ee, ed, e2, n2, v2, rpm, h, phi, theta, yaw;
} Measure;

static int read_state(Loop *L, int i, double *out)
{
    PyObject *v = PyObject_CallNoArgs(L->get[i]);
    if (v == NULL)
        return -1;
    *out = PyFloat_AsDouble(v);
    Py_DECREF(v);
    return (*out == -1.0 && PyErr_Occurred()) ? -1 : 0;
}

static int write_stick(Loop *L, int i, double value)
{
    PyObject *v = PyFloat_FromDouble(value);
    if (v == NULL)
        return -1;
    PyObject *r = PyObject_CallOneArg(L->set[i], v);
    Py_DECREF(v);
    if (r == NULL)
        return -1;
    Py_DECREF(r);
    return 0;
}

/* Python's x % y for floats. */
static double py_mod(double x, double y)
{
    double mod = fmod(x, y);
    if (mod) {
        if ((y < 0) != (mod < 0))
            mod += y;
    } else {
        mod = copysign(0.0, y);
    }
    return mod;
}

/* Python's max(a, b) and min(a, b): the first argument unless the second is larger / smaller. */
static double py_max(double a, double b) { return b > a ? b : a; }
static double py_min(double a, double b) { return b < a ? b : a; }

static int measure(Loop *L, long step, Measure *m)
{
    double north, east, h, u, v, w, p, q, r, phi, theta, psi, rpm;
    if (read_state(L, 0, &north) || read_state(L, 1, &east) || read_state(L, 2, &h))
        return -1;
    if (read_state(L, 3, &u) || read_state(L, 4, &v) || read_state(L, 5, &w))
        return -1;
    u = u * L->ft;
    v = v * L->ft;
    w = w * L->ft;
    if (read_state(L, 6, &p) || read_state(L, 7, &q) || read_state(L, 8, &r))
        return -1;
    if (read_state(L, 9, &phi) || read_state(L, 10, &theta) || read_state(L, 11, &psi))
        return -1;
    double sf = sin(phi), cf = cos(phi), st = sin(theta), ct = cos(theta), sp = sin(psi), cp = cos(psi);
    double r00 = ct * cp, r01 = ct * sp, r02 = -st;
    double r10 = sf * st * cp - cf * sp, r11 = sf * st * sp + cf * cp, r12 = sf * ct;
    double r20 = cf * st * cp + sf * sp, r21 = cf * st * sp - sf * cp, r22 = cf * ct;
    double trace = (r00 * L->t00 + r01 * L->t01 + r02 * L->t02 + r10 * L->t10 + r11 * L->t11 + r12 * L->t12
                    + r20 * L->t20 + r21 * L->t21 + r22 * L->t22);
    double cos_angle = 0.5 * (trace - 1.0);
    double k;
    if (cos_angle > 0.9999999) {
        k = 0.5;
    } else {
        double angle = acos(cos_angle > -1.0 ? cos_angle : -1.0);
        k = 0.5 * angle / py_max(sin(angle), 1e-9);
    }
    double nx = k * ((r20 * L->t10 + r21 * L->t11 + r22 * L->t12) - (r10 * L->t20 + r11 * L->t21 + r12 * L->t22));
    double ny = k * ((r00 * L->t20 + r01 * L->t21 + r02 * L->t22) - (r20 * L->t00 + r21 * L->t01 + r22 * L->t02));
    double nz = k * ((r10 * L->t00 + r11 * L->t01 + r12 * L->t02) - (r00 * L->t10 + r01 * L->t11 + r02 * L->t12));
    double en = north * L->ft - L->tn, ee = east * L->ft - L->te, ed = -h * L->ft - L->td;
    double e2 = en * en + ee * ee + ed * ed;
    double ex = r00 * en + r01 * ee + r02 * ed;
    double ey = r10 * en + r11 * ee + r12 * ed;
    double ez = r20 * en + r21 * ee + r22 * ed;
    double *o = m->values;
    o[0] = ex; o[1] = ey; o[2] = ez; o[3] = u; o[4] = v; o[5] = w;
    o[6] = p; o[7] = q; o[8] = r; o[9] = nx; o[10] = ny; o[11] = nz;
    o[12] = r00 * L->i0 + r01 * L->i1 + r02 * L->i2;
    o[13] = r10 * L->i0 + r11 * L->i1 + r12 * L->i2;
    o[14] = r20 * L->i0 + r21 * L->i1 + r22 * L->i2;
    if (L->noise != NULL) {
        const double *d = L->noise + step * N_NOISE;
        for (int i = 0; i < N_NOISE; i++)
            o[i] = o[i] + d[i];
        ex = o[0]; ey = o[1]; ez = o[2];
        en = r00 * ex + r10 * ey + r20 * ez;
        ee = r01 * ex + r11 * ey + r21 * ez;
        ed = r02 * ex + r12 * ey + r22 * ez;
    }
    double yaw = py_mod(psi - L->psi_trim + M_PI, 2.0 * M_PI) - M_PI;
    if (read_state(L, 12, &rpm))
        return -1;
    m->en = en; m->ee = ee; m->ed = ed; m->e2 = e2;
    m->n2 = nx * nx + ny * ny + nz * nz;
    m->v2 = u * u + v * v + w * w;
    m->rpm = rpm; m->h = h; m->phi = phi; m->theta = theta; m->yaw = yaw;
    return 0;
}

/* policies.hover.LinearHoverController.act_values */
static void act(const Loop *L, const double *g, int integral, const double *o, double *a)
{
    double lim = L->pos_lim;
    double ex = o[0], ey = o[1], ez = o[2];
    ex = (-lim <= ex && ex <= lim) ? ex : (ex > lim ? lim : -lim);
    ey = (-lim <= ey && ey <= lim) ? ey : (ey > lim ? lim : -lim);
    ez = (-lim <= ez && ez <= lim) ? ez : (ez > lim ? lim : -lim);
    double collective = g[0] * ez + g[1] * o[5];
    double elevator = g[2] * ex + g[3] * o[3] + g[4] * o[7] + g[5] * o[10];
    double aileron = g[6] * ey + g[7] * o[4] + g[8] * o[6] + g[9] * o[9];
    double rudder = g[10] * o[8] + g[11] * o[11];
    if (integral) {
        double ilim = L->int_lim;
        collective += g[12] * py_min(py_max(o[14], -ilim), ilim);
        elevator += g[13] * py_min(py_max(o[12], -ilim), ilim);
        aileron += g[14] * py_min(py_max(o[13], -ilim), ilim);
    }
    double x = L->act_lim;
    if (-x <= collective && collective <= x && -x <= elevator && elevator <= x
            && -x <= aileron && aileron <= x && -x <= rudder && rudder <= x) {
        a[0] = collective; a[1] = elevator; a[2] = aileron; a[3] = rudder;
    } else {
        a[0] = py_min(py_max(collective, -x), x);
        a[1] = py_min(py_max(elevator, -x), x);
        a[2] = py_min(py_max(aileron, -x), x);
        a[3] = py_min(py_max(rudder, -x), x);
    }
}

/* What one episode accumulates from step to step (besides the integrals in Loop). */
typedef struct {
    double pending[MAX_DELAY][4];   /* the actuator delay's queue, a ring of L.delay actions */
    long head, steps, saturated;
    double p[4];                    /* the previous applied offsets */
    double sum_e2, sum_yaw2, totals[5], terms[5];
} State;

/* One step of _hover_episode.Episode.tick: apply offsets a (through the delay queue and the stick
 * range), run, measure into m; *cost is the capped cost, *reason the termination (R_NONE: none). */
static int step_once(Loop *L, State *S, const double *offsets, Measure *m, double *cost, int *reason)
{
    double a[4];
    memcpy(a, offsets, sizeof a);
    if (L->delay > 0) {    /* the queue: push this action, apply the one `delay` steps old */
        double out[4];
        memcpy(out, S->pending[S->head], sizeof out);
        memcpy(S->pending[S->head], a, sizeof a);
        S->head = (S->head + 1) % L->delay;
        memcpy(a, out, sizeof out);
    }
    double c[4];
    int inside = 1;
    for (int i = 0; i < 4; i++) {
        c[i] = L->k[i] + a[i];
        inside = inside && L->lo[i] <= c[i] && c[i] <= L->hi[i];
    }
    if (!inside) {
        S->saturated += 1;
        for (int i = 0; i < 4; i++)
            c[i] = (L->lo[i] <= c[i] && c[i] <= L->hi[i]) ? c[i]
                   : (c[i] < L->lo[i] ? L->lo[i] : (c[i] > L->hi[i] ? L->hi[i] : L->k[i]));
    }
    for (int i = 0; i < 4; i++)
        if (write_stick(L, i, c[i]))
            return -1;
    PyObject *r = PyObject_CallNoArgs(L->run);
    if (r == NULL)
        return -1;
    Py_DECREF(r);
    S->steps += 1;
    if (measure(L, S->steps, m))
        return -1;
    L->i0 += m->en * L->dt;
    L->i1 += m->ee * L->dt;
    L->i2 += m->ed * L->dt;
    double u0 = c[0] - L->k[0], u1 = c[1] - L->k[1], u2 = c[2] - L->k[2], u3 = c[3] - L->k[3];
    double *t = S->terms, *p = S->p;
    t[0] = L->wp * m->e2;
    t[1] = L->wv * m->v2;
    t[2] = L->wa * m->n2;
    t[3] = L->wu * (u0 * u0 + u1 * u1 + u2 * u2 + u3 * u3);
    t[4] = L->wr * (pow(u0 - p[0], 2.0) + pow(u1 - p[1], 2.0) + pow(u2 - p[2], 2.0) + pow(u3 - p[3], 2.0));
    p[0] = u0; p[1] = u1; p[2] = u2; p[3] = u3;
    double total_cost = t[0] + t[1] + t[2] + t[3] + t[4];
    *reason = R_NONE;
    *cost = L->cap;
    if (!(isfinite(total_cost) && isfinite(m->rpm) && isfinite(m->h))) {
        *reason = R_NONFINITE;
        return 0;
    }
    S->sum_e2 += m->e2;
    S->sum_yaw2 += m->yaw * m->yaw;
    for (int i = 0; i < 5; i++)
        S->totals[i] += t[i];
    if (m->e2 > L->max_e2)
        *reason = R_BOX;
    else if (m->phi > L->att_lim || m->phi < -L->att_lim || m->theta > L->att_lim || m->theta < -L->att_lim)
        *reason = R_ATTITUDE;
    else if (m->h < L->h_min)
        *reason = R_LOW;
    else if (m->rpm < L->rpm_low || m->rpm > L->rpm_high)
        *reason = R_RPM;
    if (*reason == R_NONE)
        *cost = total_cost < L->cap ? total_cost : L->cap;
    return 0;
}

static int load_config(Loop *L, PyObject *config)
{
    double c[CONFIG];
    PyObject *seq = PySequence_Fast(config, "config must be a sequence");
    if (seq == NULL)
        return -1;
    if (PySequence_Fast_GET_SIZE(seq) != CONFIG) {
        Py_DECREF(seq);
        PyErr_Format(PyExc_ValueError, "config must hold %d numbers", CONFIG);
        return -1;
    }
    for (int i = 0; i < CONFIG; i++) {
        c[i] = PyFloat_AsDouble(PySequence_Fast_GET_ITEM(seq, i));
        if (c[i] == -1.0 && PyErr_Occurred()) {
            Py_DECREF(seq);
            return -1;
        }
    }
    Py_DECREF(seq);
    const double *x = c;
    L->t00 = *x++; L->t01 = *x++; L->t02 = *x++; L->t10 = *x++; L->t11 = *x++; L->t12 = *x++;
    L->t20 = *x++; L->t21 = *x++; L->t22 = *x++; L->psi_trim = *x++;
    for (int i = 0; i < 4; i++) L->k[i] = *x++;
    for (int i = 0; i < 4; i++) L->lo[i] = *x++;
    for (int i = 0; i < 4; i++) L->hi[i] = *x++;
    L->tn = *x++; L->te = *x++; L->td = *x++;
    L->wp = *x++; L->wv = *x++; L->wa = *x++; L->wu = *x++; L->wr = *x++;
    L->cap = *x++; L->dt = *x++; L->ft = *x++;
    L->max_e2 = *x++; L->att_lim = *x++; L->h_min = *x++; L->rpm_low = *x++; L->rpm_high = *x++;
    L->pos_lim = *x++; L->int_lim = *x++; L->act_lim = *x++;
    double delay = *x++;
    if (!(delay >= 0 && delay <= MAX_DELAY) || delay != (double)(long)delay) {
        PyErr_Format(PyExc_ValueError, "actuator delay must be an integer in [0, %d]", MAX_DELAY);
        return -1;
    }
    L->delay = (long)delay;
    return 0;
}

static int load_callables(PyObject *seq, PyObject **out, Py_ssize_t n, const char *what)
{
    if (!PyTuple_Check(seq) || PyTuple_GET_SIZE(seq) != n) {
        PyErr_Format(PyExc_ValueError, "%s must be a tuple of %zd callables", what, n);
        return -1;
    }
    for (Py_ssize_t i = 0; i < n; i++)
        out[i] = PyTuple_GET_ITEM(seq, i);
    return 0;
}

/* The sensor noise buffer (None: no noise): float64, C-contiguous, (max_steps + 1) x 12. */
static int load_noise(PyObject *noise_obj, long max_steps, Py_buffer *noise, const double **out)
{
    *out = NULL;
    if (noise_obj == Py_None)
        return 0;
    if (PyObject_GetBuffer(noise_obj, noise, PyBUF_C_CONTIGUOUS | PyBUF_FORMAT) < 0)
        return -1;
    if (noise->itemsize != sizeof(double) || noise->format == NULL || strcmp(noise->format, "d") != 0
            || noise->len != (Py_ssize_t)((max_steps + 1) * N_NOISE * sizeof(double))) {
        PyBuffer_Release(noise);
        PyErr_SetString(PyExc_ValueError, "noise must be float64 of shape (max_steps + 1, 12)");
        return -1;
    }
    *out = (const double *)noise->buf;
    return 0;
}

static PyObject *totals_tuple(const State *S)
{
    return Py_BuildValue("(ddddd)", S->totals[0], S->totals[1], S->totals[2], S->totals[3], S->totals[4]);
}

static PyObject *fly(PyObject *self, PyObject *args)
{
    PyObject *run, *getters, *setters, *config, *noise_obj, *gains_obj;
    int integral;
    long max_steps;
    if (!PyArg_ParseTuple(args, "OOOOOOpl", &run, &getters, &setters, &config, &noise_obj, &gains_obj,
                          &integral, &max_steps))
        return NULL;
    Loop L;
    memset(&L, 0, sizeof L);
    L.run = run;
    if (load_callables(getters, L.get, N_STATE, "getters") || load_callables(setters, L.set, N_STICKS, "setters")
            || load_config(&L, config))
        return NULL;
    if (max_steps < 1) {
        PyErr_SetString(PyExc_ValueError, "max_steps must be >= 1");
        return NULL;
    }
    double g[15] = {0};
    PyObject *gseq = PySequence_Fast(gains_obj, "gains must be a sequence");
    if (gseq == NULL)
        return NULL;
    Py_ssize_t ng = PySequence_Fast_GET_SIZE(gseq);
    if (ng != (integral ? 15 : 12)) {
        Py_DECREF(gseq);
        PyErr_SetString(PyExc_ValueError, "gains must hold 12 numbers (15 with integral)");
        return NULL;
    }
    for (Py_ssize_t i = 0; i < ng; i++) {
        g[i] = PyFloat_AsDouble(PySequence_Fast_GET_ITEM(gseq, i));
        if (g[i] == -1.0 && PyErr_Occurred()) {
            Py_DECREF(gseq);
            return NULL;
        }
    }
    Py_DECREF(gseq);

    Py_buffer noise = {0};
    int have_noise = noise_obj != Py_None;
    if (load_noise(noise_obj, max_steps, &noise, &L.noise))
        return NULL;
    State *S = PyMem_Calloc(1, sizeof(State));
    if (S == NULL) {
        if (have_noise)
            PyBuffer_Release(&noise);
        return PyErr_NoMemory();
    }
    double total = 0.0;
    int reason = R_NONE;
    Measure m;
    PyObject *result = NULL;
    if (measure(&L, 0, &m))
        goto done;
    while (S->steps < max_steps) {
        double a[4], cost;
        act(&L, g, integral, m.values, a);
        if (step_once(&L, S, a, &m, &cost, &reason))
            goto done;
        total -= cost;
        if (reason != R_NONE)
            break;
    }
    result = Py_BuildValue("(dlilddN)", total, S->steps, reason, S->saturated, S->sum_e2, S->sum_yaw2,
                           totals_tuple(S));
done:
    PyMem_Free(S);
    if (have_noise)
        PyBuffer_Release(&noise);
    return result;
}

/* -- Stepper: the episode one step at a time ------------------------------------------------- */
typedef struct {
    PyObject_HEAD
    Loop L;
    State *S;
    PyObject *run, *getters, *setters, *noise_obj, *obs_obj, *info_keys;
    Py_buffer noise, obs;
    int have_noise, have_obs;
    long max_steps;
} Stepper;

static void stepper_dealloc(Stepper *self)
{
    if (self->have_noise)
        PyBuffer_Release(&self->noise);
    if (self->have_obs)
        PyBuffer_Release(&self->obs);
    PyMem_Free(self->S);
    Py_XDECREF(self->run);
    Py_XDECREF(self->getters);
    Py_XDECREF(self->setters);
    Py_XDECREF(self->noise_obj);
    Py_XDECREF(self->obs_obj);
    Py_XDECREF(self->info_keys);
    Py_TYPE(self)->tp_free((PyObject *)self);
}

static int stepper_init(Stepper *self, PyObject *args, PyObject *kwds)
{
    PyObject *run, *getters, *setters, *config, *noise_obj, *obs_obj, *info_keys;
    long max_steps;
    if (self->S != NULL) {
        PyErr_SetString(PyExc_RuntimeError, "a Stepper is initialized once");
        return -1;
    }
    if (!PyArg_ParseTuple(args, "OOOOOlOO", &run, &getters, &setters, &config, &noise_obj, &max_steps, &obs_obj,
                          &info_keys))
        return -1;
    memset(&self->L, 0, sizeof self->L);
    if (load_callables(getters, self->L.get, N_STATE, "getters")
            || load_callables(setters, self->L.set, N_STICKS, "setters") || load_config(&self->L, config))
        return -1;
    if (max_steps < 1) {
        PyErr_SetString(PyExc_ValueError, "max_steps must be >= 1");
        return -1;
    }
    if (!PyTuple_Check(info_keys) || PyTuple_GET_SIZE(info_keys) != 5) {
        PyErr_SetString(PyExc_ValueError, "info_keys must be a tuple of 5 keys");
        return -1;
    }
    if (PyObject_GetBuffer(obs_obj, &self->obs, PyBUF_C_CONTIGUOUS | PyBUF_FORMAT | PyBUF_WRITABLE) < 0)
        return -1;
    self->have_obs = 1;
    if (self->obs.itemsize != sizeof(double) || self->obs.format == NULL || strcmp(self->obs.format, "d") != 0
            || self->obs.len != (Py_ssize_t)(N_OBS * sizeof(double))) {
        PyErr_SetString(PyExc_ValueError, "obs_out must be a writable float64 buffer of 15");
        return -1;
    }
    if (load_noise(noise_obj, max_steps, &self->noise, &self->L.noise))
        return -1;
    self->have_noise = noise_obj != Py_None;
    self->S = PyMem_Calloc(1, sizeof(State));
    if (self->S == NULL) {
        PyErr_NoMemory();
        return -1;
    }
    self->L.run = run;
    self->max_steps = max_steps;
    Py_INCREF(run); Py_INCREF(getters); Py_INCREF(setters); Py_INCREF(noise_obj); Py_INCREF(obs_obj);
    Py_INCREF(info_keys);
    self->run = run; self->getters = getters; self->setters = setters; self->noise_obj = noise_obj;
    self->obs_obj = obs_obj; self->info_keys = info_keys;
    return 0;
}

static int stepper_ready(Stepper *self)
{
    if (self->S == NULL) {
        PyErr_SetString(PyExc_RuntimeError, "the Stepper was not initialized");
        return 0;
    }
    return 1;
}

static PyObject *stepper_tick(Stepper *self, PyObject *args)
{
    double a[4], cost;
    int reason;
    Measure m;
    if (!stepper_ready(self) || !PyArg_ParseTuple(args, "dddd", &a[0], &a[1], &a[2], &a[3]))
        return NULL;
    if (self->S->steps >= self->max_steps) {
        PyErr_SetString(PyExc_RuntimeError, "the episode has run its max_steps");
        return NULL;
    }
    if (step_once(&self->L, self->S, a, &m, &cost, &reason))
        return NULL;
    memcpy(self->obs.buf, m.values, N_OBS * sizeof(double));
    PyObject *info = PyDict_New();
    if (info == NULL)
        return NULL;
    for (int i = 0; i < 5; i++) {
        PyObject *x = PyFloat_FromDouble(self->S->terms[i]);
        if (x == NULL || PyDict_SetItem(info, PyTuple_GET_ITEM(self->info_keys, i), x) < 0) {
            Py_XDECREF(x);
            Py_DECREF(info);
            return NULL;
        }
        Py_DECREF(x);
    }
    return Py_BuildValue("(dilN)", cost, reason, self->S->steps, info);
}

static PyObject *stepper_state(Stepper *self, PyObject *unused)
{
    if (!stepper_ready(self))
        return NULL;
    const State *S = self->S;
    return Py_BuildValue("(llddN)", S->steps, S->saturated, S->sum_e2, S->sum_yaw2, totals_tuple(S));
}

static PyMethodDef stepper_methods[] = {
    {"tick", (PyCFunction)stepper_tick, METH_VARARGS,
     "One step: the observation into obs_out; (capped cost, reason index, steps, info)."},
    {"state", (PyCFunction)stepper_state, METH_NOARGS, "(steps, saturated, sum_e2, sum_yaw2, cost totals)."},
    {NULL, NULL, 0, NULL},
};

static PyTypeObject StepperType = {
    PyVarObject_HEAD_INIT(NULL, 0)
    .tp_name = "polsearch.simulators._hover_loop.Stepper",
    .tp_doc = "A hover episode one step at a time, in C (see the module comment).",
    .tp_basicsize = sizeof(Stepper),
    .tp_flags = Py_TPFLAGS_DEFAULT,
    .tp_new = PyType_GenericNew,
    .tp_init = (initproc)stepper_init,
    .tp_dealloc = (destructor)stepper_dealloc,
    .tp_methods = stepper_methods,
};

static PyMethodDef methods[] = {
    {"fly", fly, METH_VARARGS, "Fly one hover episode with the linear controller (see the module comment)."},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {
    PyModuleDef_HEAD_INIT, "_hover_loop",
    "The hover episode with the linear controller as one C loop over the JSBSim bindings.", -1, methods,
};

PyMODINIT_FUNC PyInit__hover_loop(void)
{
    if (PyType_Ready(&StepperType) < 0)
        return NULL;
    PyObject *m = PyModule_Create(&module);
    if (m == NULL)
        return NULL;
    Py_INCREF(&StepperType);
    if (PyModule_AddObject(m, "Stepper", (PyObject *)&StepperType) < 0) {
        Py_DECREF(&StepperType);
        Py_DECREF(m);
        return NULL;
    }
    return m;
}
