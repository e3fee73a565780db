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
    if (have_noise) {
        if (PyObject_GetBuffer(noise_obj, &noise, PyBUF_C_CONTIGUOUS | PyBUF_FORMAT) < 0)
            return NULL;
        if (noise.itemsize != sizeof(double) || noise.format == NULL || strcmp(noise.format, "d") != 0
                || noise.len != (Py_ssize_t)((max_steps + 1) * N_NOISE * sizeof(double))) {
            PyBuffer_Release(&noise);
            PyErr_SetString(PyExc_ValueError, "noise must be float64 of shape (max_steps + 1, 12)");
            return NULL;
        }
        L.noise = (const double *)noise.buf;
    }

    double pending[MAX_DELAY][4];
    long head = 0;
    memset(pending, 0, sizeof(double) * 4 * (size_t)(L.delay > 0 ? L.delay : 1));
    double total = 0.0, sum_e2 = 0.0, sum_yaw2 = 0.0, totals[5] = {0};
    double p0 = 0.0, p1 = 0.0, p2 = 0.0, p3 = 0.0;
    long saturated = 0, steps = 0;
    int reason = R_NONE;
    Measure m;
    if (measure(&L, 0, &m))
        goto fail;
    for (long n = 1; n <= max_steps; n++) {
        double a[4];
        act(&L, g, integral, m.values, a);
        if (L.delay > 0) {    /* the queue: push this action, apply the one `delay` steps old */
            double out[4];
            memcpy(out, pending[head], sizeof out);
            memcpy(pending[head], a, sizeof a);
            head = (head + 1) % L.delay;
            memcpy(a, out, sizeof out);
        }
        double c[4];
        int inside = 1;
        for (int i = 0; i < 4; i++) {
            c[i] = L.k[i] + a[i];
            inside = inside && L.lo[i] <= c[i] && c[i] <= L.hi[i];
        }
        if (!inside) {
            saturated += 1;
            for (int i = 0; i < 4; i++)
                c[i] = (L.lo[i] <= c[i] && c[i] <= L.hi[i]) ? c[i]
                       : (c[i] < L.lo[i] ? L.lo[i] : (c[i] > L.hi[i] ? L.hi[i] : L.k[i]));
        }
        for (int i = 0; i < 4; i++)
            if (write_stick(&L, i, c[i]))
                goto fail;
        PyObject *r = PyObject_CallNoArgs(run);
        if (r == NULL)
            goto fail;
        Py_DECREF(r);
        steps += 1;
        if (measure(&L, steps, &m))
            goto fail;
        L.i0 += m.en * L.dt;
        L.i1 += m.ee * L.dt;
        L.i2 += m.ed * L.dt;
        double u0 = c[0] - L.k[0], u1 = c[1] - L.k[1], u2 = c[2] - L.k[2], u3 = c[3] - L.k[3];
        double terms[5] = {L.wp * m.e2, L.wv * m.v2, L.wa * m.n2,
                           L.wu * (u0 * u0 + u1 * u1 + u2 * u2 + u3 * u3),
                           L.wr * (pow(u0 - p0, 2.0) + pow(u1 - p1, 2.0) + pow(u2 - p2, 2.0) + pow(u3 - p3, 2.0))};
        p0 = u0; p1 = u1; p2 = u2; p3 = u3;
        double cost = terms[0] + terms[1] + terms[2] + terms[3] + terms[4];
        if (!(isfinite(cost) && isfinite(m.rpm) && isfinite(m.h))) {
            total -= L.cap;
            reason = R_NONFINITE;
            break;
        }
        sum_e2 += m.e2;
        sum_yaw2 += m.yaw * m.yaw;
        for (int i = 0; i < 5; i++)
            totals[i] += terms[i];
        if (m.e2 > L.max_e2)
            reason = R_BOX;
        else if (m.phi > L.att_lim || m.phi < -L.att_lim || m.theta > L.att_lim || m.theta < -L.att_lim)
            reason = R_ATTITUDE;
        else if (m.h < L.h_min)
            reason = R_LOW;
        else if (m.rpm < L.rpm_low || m.rpm > L.rpm_high)
            reason = R_RPM;
        if (reason != R_NONE) {
            total -= L.cap;
            break;
        }
        total -= (cost < L.cap ? cost : L.cap);
    }
    if (have_noise)
        PyBuffer_Release(&noise);
    return Py_BuildValue("(dlilddN)", total, steps, reason, saturated, sum_e2, sum_yaw2,
                         Py_BuildValue("(ddddd)", totals[0], totals[1], totals[2], totals[3], totals[4]));
fail:
    if (have_noise)
        PyBuffer_Release(&noise);
    return NULL;
}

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
    return PyModule_Create(&module);
}
