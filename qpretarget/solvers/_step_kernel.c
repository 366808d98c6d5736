/*
 * The compiled hot path of one weighted IK solve (qpretarget.solvers.kernel explains the
 * plan and when it serves): the rows of keypoint and posture tasks, H = R^T R and
 * c = -R^T r with the Levenberg-Marquardt and Tikhonov terms, the joint-limit box, and the
 * box QP (first on the last active set, by one Cholesky, then DAQP), in one call.
 *
 * Plain CPython C API: no numpy headers (arrays are read through the buffer protocol) and
 * no link-time dependency on MuJoCo or DAQP. Their functions are given as addresses at
 * construction (qpretarget/solvers/kernel.py finds them with ctypes in the libraries the
 * installed mujoco and daqp packages load), so the kernel uses no MuJoCo struct layout.
 *
 * DAQP's three public structs below are declared after daqp 0.11.0's own headers
 * (csrc/include/types.h: DAQPProblem, DAQPSettings; csrc/include/api.h: DAQPResult);
 * kernel.py pins the daqp versions this holds for and checks one solve against daqp's
 * Python API before the kernel is used.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>

#include <math.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

typedef struct {
    int n;
    int m;
    int ms;
    double *H;
    double *f;
    double *A;
    double *bupper;
    double *blower;
    int *sense;
    int *break_points;
    int nh;
    int problem_type;
} DaqpProblem;

typedef struct {
    double primal_tol;
    double dual_tol;
    double zero_tol;
    double pivot_tol;
    double progress_tol;
    int cycle_tol;
    int iter_limit;
    double fval_bound;
    double eps_prox;
    double eta_prox;
    double rho_soft;
    double rel_subopt;
    double abs_subopt;
    double sing_tol;
    double refactor_tol;
    double time_limit;
    double w_soft;
    int eq_reduction;
    int presolve;
} DaqpSettings;

typedef struct {
    double *x;
    double *lam;
    double fval;
    double soft_slack;
    int exitflag;
    int iter;
    int nodes;
    double solve_time;
    double setup_time;
} DaqpResult;

typedef int (*chol_factor_fn)(double *mat, int n, double mindiag);
typedef void (*chol_solve_fn)(double *res, const double *mat, const double *vec, int n);
typedef void (*quadprog_fn)(DaqpResult *res, DaqpProblem *qp, DaqpSettings *settings);
typedef void (*default_settings_fn)(DaqpSettings *settings);

/* What a solve ended with (kernel.py turns it into a QPResult). */
enum {
    KERNEL_OBJECTIVE = 0,  /* H, c and the box written; no solve asked for */
    KERNEL_KEPT = 1,       /* solved on the kept active set */
    KERNEL_SOLVED = 2,     /* solved by DAQP */
    KERNEL_FAILED = 3,     /* DAQP's exit flag <= 0, or a non-finite solution */
    KERNEL_NOT_FINITE = 4  /* the problem holds NaN or infinite values */
};

#define INFINITE_BOUND 1e20
/* Equal to qpretarget.solvers.active_set's PIVOT_TOLERANCE and DUAL_TOLERANCE (checked by
 * kernel.py at import). */
#define PIVOT_TOLERANCE 1e-12
#define DUAL_TOLERANCE 1e-12
/* qpretarget.solvers.active_set.GUESS_UPDATES (checked by kernel.py at import) */
#define GUESS_UPDATES 1

typedef struct {
    int row_start;
    int count;
    int hand; /* the palm body of hand-frame tasks, -1 for world-frame ones */
    int *bodies;
    int *roots;
    double *offsets;      /* (count, 3) */
    double *row_weights;  /* (count, 3, nv), the writer's buffer */
    double *error_scale;  /* (count, 3), the writer's buffer */
    double *lm_rows;      /* (3 count,), the writer's buffer */
    int *columns;         /* (count, nv): the dofs each point's rows keep (its chain) */
    int *column_count;    /* (count,) */
} KeypointBlock;

/* What a solve reads of a run of keypoint tasks, of a posture task and of the limit. */
typedef struct {
    const double *records; /* (count, 8) */
    int isotropic;
    int lm_mode;
    double uniform_lm;
} KeypointParameters;

typedef struct {
    const double *target, *cost;
    double gain, lm_damping;
} PostureParameters;

typedef struct {
    const double *low, *high;
    double gain;
} BoxParameters;

/* An array read at every solve, whose pointer is looked up again only when the object
 * changes (a numpy array's data stay where they are while a reference is held). */
typedef struct {
    PyObject *object;
    void *data;
} Cached;

typedef void (*kinematics_fn)(const void *model, void *data);
typedef void (*mat2quat_fn)(double quat[4], const double mat[9]);
typedef void (*negquat_fn)(double res[4], const double quat[4]);
typedef void (*mulquat_fn)(double res[4], const double a[4], const double b[4]);
typedef void (*quat2vel_fn)(double res[3], const double quat[4], double dt);

/* The six rows of a qpretarget.tasks.PalmPoseTask (see palm_rows). */
typedef struct {
    int row_start;
    int body;
    int root;
    int *columns; /* the dofs of the body's chain */
    int column_count;
    PyObject *task;
} PalmBlock;

typedef struct {
    PyObject_HEAD
    int nv;
    int nrows;
    double *rows, *errors, *H, *c, *lower, *upper;
    double *qpos, *xpos, *xmat, *subtree_com, *cdof;
    double *lam;
    int n_keypoint;
    KeypointBlock *keypoint;
    int n_posture;
    int *posture_start;
    char *python_row; /* (nrows,): 1 where Python writes the row (dense) */
    chol_factor_fn chol_factor;
    chol_solve_fn chol_solve;
    quadprog_fn quadprog;
    DaqpSettings settings;
    DaqpSettings fallback;
    int has_fallback;
    /* scratch */
    double *jacobian; /* (3, nv) */
    double *scaled_H, *scaled_c, *bupper, *blower, *system, *right, *values;
    int *sense;
    PyObject *kept_alive; /* the arrays whose memory the pointers above point into */
    Cached *cache;        /* per keypoint block, 2 per posture block, limits (2), box (2),
                           * sign, sense */
    int n_cache;
    kinematics_fn kinematics[2]; /* mj_kinematics, mj_comPos */
    const void *model;
    void *data;
    double *cache_x; /* the x of the last run() */
    KeypointParameters *keypoint_parameters; /* per keypoint block */
    PostureParameters *posture_parameters;   /* per posture block */
    /* step(): what bind_step() gave (NULL until it is called) */
    PyObject *step_binding; /* the tuple bind_step() was given, kept alive */
    PyTypeObject *array_type;
    int n_points;
    int *flat;                /* (3 n_points,) indices into the flat hand points */
    Py_ssize_t hand_length;   /* the length of the hand points' buffer */
    double **target_records;  /* (n_points,) each tracked point's task record */
    PyObject **writers;       /* (n_keypoint,) the KeypointRowWriters */
    PyObject **blocks;        /* (n_keypoint,) their KeypointTaskBlocks, or None */
    PyObject *block_class;    /* KeypointTaskBlock (its bindings count) */
    long *block_version;      /* (n_keypoint,) the version the parameters were read at */
    long *block_bindings;     /* (n_keypoint,) and the bindings count, -1 none yet */
    PyObject **posture_tasks, **posture_writers; /* (n_posture,) */
    PyObject *limit;          /* the ConfigurationLimit, or None */
    /* add_palms(): the palm pose tasks' rows (n_palm 0 before) */
    int n_palm;
    PalmBlock *palm;
    PyObject *palm_alive;
    const double *xquat;
    mat2quat_fn mat2quat;
    negquat_fn negquat;
    mulquat_fn mulquat;
    quat2vel_fn quat2vel;
    double small_angle;
    /* add_couplings(): coupled joints eliminated into their leaders (n_coupled 0 before) */
    int n_coupled;
    int reduced_n;      /* the box QP's variables: the dofs that follow no other */
    int *follower_dof;  /* (n_coupled,) */
    int *leader_dof;    /* (n_coupled,) */
    int *leader_column; /* (n_coupled,) the leader's variable in the box QP */
    int *free_dof;      /* (reduced_n,) the dof of each variable of the box QP */
    double *coefficients;               /* (n_coupled, 5): the law's quartic, lowest first */
    double *leader_zero, *follower_zero; /* (n_coupled,) */
    double *slope, *shift;              /* (n_coupled,): x_f = slope x_l + shift, this solve */
    double *reduced;    /* the box QP: H m^2, c m, lower m, upper m, z m; then g nv, HT nv m */
    PyObject *coupling_task; /* its gain is read at every solve */
    char *box_limited; /* (nv,) 1 where the box's limit holds the dof; NULL: every dof */
    /* step(): the fixed frame of world-frame point targets (NULL: the hand frame) */
    const double *anchor_position, *anchor_rotation; /* (3,), (3, 3) */
} Kernel;

/* A box QP min 1/2 x^T H x + c^T x, lower <= x <= upper, of n variables: the kernel's own
 * H, c and box, or those left when coupled joints are eliminated. */
typedef struct {
    int n;
    double *H, *c, *lower, *upper;
} BoxQP;

static double now(void) {
    struct timespec t;
    clock_gettime(CLOCK_MONOTONIC, &t);
    return (double)t.tv_sec + 1e-9 * (double)t.tv_nsec;
}

/* The data pointer of a C-contiguous float64 buffer of `length` numbers (-1: any). */
static double *doubles(PyObject *object, Py_ssize_t length, int writable, const char *what) {
    Py_buffer view;
    int flags = PyBUF_C_CONTIGUOUS | PyBUF_FORMAT | (writable ? PyBUF_WRITABLE : 0);
    if (PyObject_GetBuffer(object, &view, flags) != 0) {
        PyErr_Format(PyExc_ValueError, "%s: a C-contiguous float64 array is needed", what);
        return NULL;
    }
    double *data = (double *)view.buf;
    int ok = view.format != NULL && strcmp(view.format, "d") == 0 && view.itemsize == 8
             && (length < 0 || view.len == length * 8);
    PyBuffer_Release(&view); /* the caller keeps the object alive (kept_alive) */
    if (!ok) {
        PyErr_Format(PyExc_ValueError, "%s: %zd float64 numbers are needed", what, length);
        return NULL;
    }
    return data;
}

static int *ints(PyObject *object, Py_ssize_t length, const char *what) {
    Py_buffer view;
    if (PyObject_GetBuffer(object, &view, PyBUF_C_CONTIGUOUS | PyBUF_FORMAT) != 0) {
        PyErr_Format(PyExc_ValueError, "%s: a C-contiguous int array is needed", what);
        return NULL;
    }
    int *data = (int *)view.buf;
    int ok = view.format != NULL && (strcmp(view.format, "i") == 0) && view.itemsize == 4
             && view.len == length * 4;
    PyBuffer_Release(&view);
    if (!ok) {
        PyErr_Format(PyExc_ValueError, "%s: %zd intc numbers are needed", what, length);
        return NULL;
    }
    return data;
}

static double *cached_doubles(Cached *slot, PyObject *object, Py_ssize_t length,
                              const char *what) {
    if (slot->object == object)
        return (double *)slot->data;
    double *data = doubles(object, length, 0, what);
    if (data == NULL)
        return NULL;
    Py_INCREF(object);
    Py_XDECREF(slot->object);
    slot->object = object;
    slot->data = data;
    return data;
}

static int *cached_ints(Cached *slot, PyObject *object, Py_ssize_t length, const char *what) {
    if (slot->object == object)
        return (int *)slot->data;
    int *data = ints(object, length, what);
    if (data == NULL)
        return NULL;
    Py_INCREF(object);
    Py_XDECREF(slot->object);
    slot->object = object;
    slot->data = data;
    return data;
}

static void *address(PyObject *object) {
    void *pointer = PyLong_AsVoidPtr(object);
    if (pointer == NULL && !PyErr_Occurred())
        PyErr_SetString(PyExc_ValueError, "a function address is zero");
    return pointer;
}

/* Settings from a sequence of (name, value) pairs, on top of DAQP's defaults. */
static int read_settings(PyObject *pairs, DaqpSettings *settings) {
    PyObject *sequence = PySequence_Fast(pairs, "settings: a sequence of (name, value)");
    if (sequence == NULL)
        return -1;
    Py_ssize_t count = PySequence_Fast_GET_SIZE(sequence);
    for (Py_ssize_t i = 0; i < count; i++) {
        const char *name;
        PyObject *value;
        if (!PyArg_ParseTuple(PySequence_Fast_GET_ITEM(sequence, i), "sO", &name, &value))
            goto fail;
#define DOUBLE_FIELD(field)                                    \
    if (strcmp(name, #field) == 0) {                           \
        settings->field = PyFloat_AsDouble(value);             \
        if (PyErr_Occurred())                                  \
            goto fail;                                         \
        continue;                                              \
    }
#define INT_FIELD(field)                                       \
    if (strcmp(name, #field) == 0) {                           \
        settings->field = (int)PyLong_AsLong(value);           \
        if (PyErr_Occurred())                                  \
            goto fail;                                         \
        continue;                                              \
    }
        DOUBLE_FIELD(primal_tol) DOUBLE_FIELD(dual_tol) DOUBLE_FIELD(zero_tol)
        DOUBLE_FIELD(pivot_tol) DOUBLE_FIELD(progress_tol) INT_FIELD(cycle_tol)
        INT_FIELD(iter_limit) DOUBLE_FIELD(fval_bound) DOUBLE_FIELD(eps_prox)
        DOUBLE_FIELD(eta_prox) DOUBLE_FIELD(rho_soft) DOUBLE_FIELD(rel_subopt)
        DOUBLE_FIELD(abs_subopt) DOUBLE_FIELD(sing_tol) DOUBLE_FIELD(refactor_tol)
        DOUBLE_FIELD(time_limit) DOUBLE_FIELD(w_soft) INT_FIELD(eq_reduction)
        INT_FIELD(presolve)
#undef DOUBLE_FIELD
#undef INT_FIELD
        PyErr_Format(PyExc_KeyError, "not a DAQP setting: %s", name);
        goto fail;
    }
    Py_DECREF(sequence);
    return 0;
fail:
    Py_DECREF(sequence);
    return -1;
}

static void Kernel_dealloc(Kernel *self) {
    if (self->keypoint != NULL) {
        for (int i = 0; i < self->n_keypoint; i++) {
            PyMem_Free(self->keypoint[i].bodies);
            PyMem_Free(self->keypoint[i].roots);
            PyMem_Free(self->keypoint[i].columns);
            PyMem_Free(self->keypoint[i].column_count);
        }
        PyMem_Free(self->keypoint);
    }
    PyMem_Free(self->posture_start);
    PyMem_Free(self->keypoint_parameters);
    PyMem_Free(self->posture_parameters);
    PyMem_Free(self->python_row);
    PyMem_Free(self->jacobian);
    PyMem_Free(self->scaled_H);
    PyMem_Free(self->sense);
    if (self->cache != NULL) {
        for (int i = 0; i < self->n_cache; i++)
            Py_XDECREF(self->cache[i].object);
        PyMem_Free(self->cache);
    }
    Py_XDECREF(self->kept_alive);
    Py_XDECREF(self->step_binding);
    if (self->palm != NULL) {
        for (int i = 0; i < self->n_palm; i++)
            PyMem_Free(self->palm[i].columns);
        PyMem_Free(self->palm);
    }
    Py_XDECREF(self->palm_alive);
    PyMem_Free(self->flat);
    PyMem_Free(self->target_records);
    PyMem_Free(self->block_version);
    PyMem_Free(self->follower_dof);
    PyMem_Free(self->coefficients);
    PyMem_Free(self->reduced);
    PyMem_Free(self->box_limited);
    Py_XDECREF(self->coupling_task);
    Py_TYPE(self)->tp_free((PyObject *)self);
}

/*
 * Kernel(buffers, keypoint_blocks, posture_starts, functions, settings, fallback)
 *   buffers: (rows, errors, H, c, lower, upper, qpos, xpos, xmat, subtree_com, cdof, lam)
 *   keypoint_blocks: ((row_start, hand, bodies, roots, offsets, row_weights, error_scale,
 *                      lm_rows, mask), ...); bodies and roots intc arrays, mask (count, nv)
 *                      the columns the rows keep (1) or leave zero (0)
 *   posture_starts: (row_start, ...)
 *   functions: (mju_cholFactor, mju_cholSolve, daqp_quadprog, daqp_default_settings,
 *               mj_kinematics, mj_comPos)
 *   model, data: the addresses of the mjModel and mjData (for kinematics())
 *   settings / fallback: ((name, value), ...); fallback None for no retry
 */
static int Kernel_init(Kernel *self, PyObject *args, PyObject *kwargs) {
    PyObject *buffers, *blocks, *postures, *functions, *settings, *fallback, *model, *data;
    if (!PyArg_ParseTuple(args, "O!O!O!O!OOOO", &PyTuple_Type, &buffers, &PyTuple_Type, &blocks,
                          &PyTuple_Type, &postures, &PyTuple_Type, &functions, &settings,
                          &fallback, &model, &data))
        return -1;
    if (self->kept_alive != NULL) {
        PyErr_SetString(PyExc_RuntimeError, "a Kernel is set up once");
        return -1;
    }
    if (PyTuple_GET_SIZE(buffers) != 12 || PyTuple_GET_SIZE(functions) != 6) {
        PyErr_SetString(PyExc_ValueError, "12 buffers and 6 functions are needed");
        return -1;
    }
    self->kept_alive = Py_BuildValue("(OOO)", buffers, blocks, postures);
    if (self->kept_alive == NULL)
        return -1;
    PyObject *H = PyTuple_GET_ITEM(buffers, 2);
    Py_buffer view;
    if (PyObject_GetBuffer(PyTuple_GET_ITEM(buffers, 3), &view, PyBUF_SIMPLE) != 0)
        return -1;
    int nv = (int)(view.len / 8);
    PyBuffer_Release(&view);
    if (PyObject_GetBuffer(PyTuple_GET_ITEM(buffers, 1), &view, PyBUF_SIMPLE) != 0)
        return -1;
    int nrows = (int)(view.len / 8);
    PyBuffer_Release(&view);
    self->nv = nv;
    self->nrows = nrows;
    if (!(self->rows = doubles(PyTuple_GET_ITEM(buffers, 0), (Py_ssize_t)nrows * nv, 1, "rows"))
        || !(self->errors = doubles(PyTuple_GET_ITEM(buffers, 1), nrows, 1, "errors"))
        || !(self->H = doubles(H, (Py_ssize_t)nv * nv, 1, "H"))
        || !(self->c = doubles(PyTuple_GET_ITEM(buffers, 3), nv, 1, "c"))
        || !(self->lower = doubles(PyTuple_GET_ITEM(buffers, 4), nv, 1, "lower"))
        || !(self->upper = doubles(PyTuple_GET_ITEM(buffers, 5), nv, 1, "upper"))
        || !(self->qpos = doubles(PyTuple_GET_ITEM(buffers, 6), nv, 0, "qpos"))
        || !(self->xpos = doubles(PyTuple_GET_ITEM(buffers, 7), -1, 0, "xpos"))
        || !(self->xmat = doubles(PyTuple_GET_ITEM(buffers, 8), -1, 0, "xmat"))
        || !(self->subtree_com = doubles(PyTuple_GET_ITEM(buffers, 9), -1, 0, "subtree_com"))
        || !(self->cdof = doubles(PyTuple_GET_ITEM(buffers, 10), (Py_ssize_t)nv * 6, 0, "cdof"))
        || !(self->lam = doubles(PyTuple_GET_ITEM(buffers, 11), nv, 1, "lam")))
        return -1;

    Py_ssize_t n_blocks = PyTuple_GET_SIZE(blocks);
    self->keypoint = PyMem_Calloc(n_blocks > 0 ? n_blocks : 1, sizeof(KeypointBlock));
    if (self->keypoint == NULL) {
        PyErr_NoMemory();
        return -1;
    }
    self->n_keypoint = (int)n_blocks;
    for (Py_ssize_t i = 0; i < n_blocks; i++) {
        KeypointBlock *block = &self->keypoint[i];
        PyObject *bodies, *roots, *offsets, *weights, *scale, *lm_rows, *mask_object;
        if (!PyArg_ParseTuple(PyTuple_GET_ITEM(blocks, i), "iiOOOOOOO", &block->row_start,
                              &block->hand, &bodies, &roots, &offsets, &weights, &scale,
                              &lm_rows, &mask_object))
            return -1;
        Py_ssize_t count = PyObject_Length(roots);
        if (count < 0)
            return -1;
        block->count = (int)count;
        if (block->row_start < 0 || block->row_start + 3 * count > nrows) {
            PyErr_SetString(PyExc_ValueError, "a keypoint block's rows leave the buffer");
            return -1;
        }
        int *source_bodies = ints(bodies, count, "bodies");
        int *source_roots = source_bodies ? ints(roots, count, "roots") : NULL;
        if (source_roots == NULL)
            return -1;
        block->bodies = PyMem_Malloc(count * sizeof(int));
        block->roots = PyMem_Malloc(count * sizeof(int));
        if (block->bodies == NULL || block->roots == NULL) {
            PyErr_NoMemory();
            return -1;
        }
        memcpy(block->bodies, source_bodies, count * sizeof(int));
        memcpy(block->roots, source_roots, count * sizeof(int));
        if (!(block->offsets = doubles(offsets, 3 * count, 0, "offsets"))
            || !(block->row_weights = doubles(weights, 3 * count * nv, 0, "row_weights"))
            || !(block->error_scale = doubles(scale, 3 * count, 0, "error_scale"))
            || !(block->lm_rows = doubles(lm_rows, 3 * count, 0, "lm_rows")))
            return -1;
        const double *mask = doubles(mask_object, count * nv, 0, "mask");
        if (mask == NULL)
            return -1;
        block->columns = PyMem_Calloc(count * nv + 1, sizeof(int));
        block->column_count = PyMem_Calloc(count + 1, sizeof(int));
        if (block->columns == NULL || block->column_count == NULL) {
            PyErr_NoMemory();
            return -1;
        }
        for (Py_ssize_t p = 0; p < count; p++)
            for (int j = 0; j < nv; j++)
                if (mask[p * nv + j] != 0.0)
                    block->columns[p * nv + block->column_count[p]++] = j;
    }
    Py_ssize_t n_postures = PyTuple_GET_SIZE(postures);
    self->posture_start = PyMem_Calloc(n_postures > 0 ? n_postures : 1, sizeof(int));
    if (self->posture_start == NULL) {
        PyErr_NoMemory();
        return -1;
    }
    self->n_posture = (int)n_postures;
    self->keypoint_parameters = PyMem_Calloc(n_blocks + 1, sizeof(KeypointParameters));
    self->posture_parameters = PyMem_Calloc(n_postures + 1, sizeof(PostureParameters));
    if (self->keypoint_parameters == NULL || self->posture_parameters == NULL) {
        PyErr_NoMemory();
        return -1;
    }
    for (Py_ssize_t i = 0; i < n_postures; i++) {
        long start = PyLong_AsLong(PyTuple_GET_ITEM(postures, i));
        if (PyErr_Occurred())
            return -1;
        if (start < 0 || start + nv > nrows) {
            PyErr_SetString(PyExc_ValueError, "a posture block's rows leave the buffer");
            return -1;
        }
        self->posture_start[i] = (int)start;
    }

    self->python_row = PyMem_Malloc(nrows + 1);
    if (self->python_row == NULL) {
        PyErr_NoMemory();
        return -1;
    }
    memset(self->python_row, 1, nrows + 1);
    for (int b = 0; b < self->n_keypoint; b++)
        memset(self->python_row + self->keypoint[b].row_start, 0, 3 * self->keypoint[b].count);
    for (int b = 0; b < self->n_posture; b++)
        memset(self->python_row + self->posture_start[b], 0, nv);
    void *pointers[6];
    for (int i = 0; i < 6; i++)
        if ((pointers[i] = address(PyTuple_GET_ITEM(functions, i))) == NULL)
            return -1;
    self->kinematics[0] = (kinematics_fn)pointers[4];
    self->kinematics[1] = (kinematics_fn)pointers[5];
    if ((self->model = address(model)) == NULL || (self->data = address(data)) == NULL)
        return -1;
    self->n_cache = (int)(n_blocks + 2 * n_postures + 6);
    self->cache = PyMem_Calloc(self->n_cache, sizeof(Cached));
    if (self->cache == NULL) {
        PyErr_NoMemory();
        return -1;
    }
    self->chol_factor = (chol_factor_fn)pointers[0];
    self->chol_solve = (chol_solve_fn)pointers[1];
    self->quadprog = (quadprog_fn)pointers[2];
    default_settings_fn defaults = (default_settings_fn)pointers[3];
    defaults(&self->settings);
    if (read_settings(settings, &self->settings) != 0)
        return -1;
    self->has_fallback = fallback != Py_None;
    defaults(&self->fallback);
    if (self->has_fallback && read_settings(fallback, &self->fallback) != 0)
        return -1;

    /* scratch: jacobian 3nv; scaled_H nv^2, system nv^2, then eight nv vectors (the last
     * four: values, and kept_solve's free flags, dual tests and guess before an update) */
    self->jacobian = PyMem_Malloc(3 * (size_t)nv * sizeof(double) + 1);
    self->scaled_H = PyMem_Malloc((2 * (size_t)nv * nv + 8 * (size_t)nv) * sizeof(double) + 1);
    self->sense = PyMem_Calloc(nv + 1, sizeof(int));
    if (!self->jacobian || !self->scaled_H || !self->sense) {
        PyErr_NoMemory();
        return -1;
    }
    self->system = self->scaled_H + (size_t)nv * nv;
    self->scaled_c = self->system + (size_t)nv * nv;
    self->bupper = self->scaled_c + nv;
    self->blower = self->bupper + nv;
    self->right = self->blower + nv;
    self->values = self->right + nv;
    return 0;
}

/* A keypoint block's rows and errors; returns its Levenberg-Marquardt term. */
static double keypoint_rows(Kernel *self, const KeypointBlock *block, const double *records,
                            int isotropic, int lm_mode, double uniform_lm) {
    const int nv = self->nv;
    double *jacobian = self->jacobian;
    const double *hand_rotation = block->hand >= 0 ? self->xmat + 9 * block->hand : NULL;
    const double *hand_origin = block->hand >= 0 ? self->xpos + 3 * block->hand : NULL;
    double lm = 0.0;
    for (int i = 0; i < block->count; i++) {
        const int body = block->bodies[i];
        const double *rotation = self->xmat + 9 * body, *origin = self->xpos + 3 * body;
        const double *offset = block->offsets + 3 * i;
        const double *com = self->subtree_com + 3 * block->roots[i];
        const double *target = records + 8 * i;
        const double *weights = block->row_weights + (size_t)3 * i * nv;
        const double *scale = block->error_scale + 3 * i;
        double *rows = self->rows + (size_t)(block->row_start + 3 * i) * nv;
        double *errors = self->errors + block->row_start + 3 * i;
        double point[3], d[3];
        for (int k = 0; k < 3; k++) {
            point[k] = rotation[3 * k] * offset[0] + rotation[3 * k + 1] * offset[1]
                       + rotation[3 * k + 2] * offset[2];
            point[k] += origin[k];
            d[k] = point[k] - com[k];
        }
        /* mj_jac's column v + w x (p - c) of each dof of the point's chain; the other
         * entries of the rows stay zero (as the chain mask in the weights makes them) */
        const int *columns = block->columns + (size_t)i * nv;
        const int column_count = block->column_count[i];
        for (int a = 0; a < column_count; a++) {
            const int j = columns[a];
            const double *w = self->cdof + 6 * j, *v = w + 3;
            jacobian[j] = v[0] + (w[1] * d[2] - w[2] * d[1]);
            jacobian[nv + j] = v[1] + (w[2] * d[0] - w[0] * d[2]);
            jacobian[2 * nv + j] = v[2] + (w[0] * d[1] - w[1] * d[0]);
        }
        if (hand_rotation == NULL || isotropic) {
            if (hand_rotation == NULL) {
                for (int k = 0; k < 3; k++)
                    errors[k] = (target[k] - point[k]) * scale[k];
            } else {
                /* in world axes: R_h t + o_h - p, rows w J (see KeypointRowWriter.write) */
                for (int k = 0; k < 3; k++) {
                    double value = hand_rotation[3 * k] * target[0]
                                   + hand_rotation[3 * k + 1] * target[1]
                                   + hand_rotation[3 * k + 2] * target[2];
                    value += hand_origin[k];
                    value -= point[k];
                    errors[k] = value * scale[k];
                }
            }
            for (int k = 0; k < 3; k++)
                for (int a = 0; a < column_count; a++) {
                    const int j = columns[a];
                    rows[k * nv + j] = jacobian[k * nv + j] * weights[k * nv + j];
                }
        } else {
            /* in hand axes: t - R_h^T (p - o_h), rows w R_h^T J */
            double relative[3];
            for (int k = 0; k < 3; k++)
                relative[k] = point[k] - hand_origin[k];
            for (int k = 0; k < 3; k++) {
                double value = relative[0] * hand_rotation[k] + relative[1] * hand_rotation[3 + k]
                               + relative[2] * hand_rotation[6 + k];
                errors[k] = (target[k] - value) * scale[k];
            }
            for (int k = 0; k < 3; k++)
                for (int a = 0; a < column_count; a++) {
                    const int j = columns[a];
                    double value = hand_rotation[k] * jacobian[j]
                                   + hand_rotation[3 + k] * jacobian[nv + j]
                                   + hand_rotation[6 + k] * jacobian[2 * nv + j];
                    rows[k * nv + j] = value * weights[k * nv + j];
                }
        }
        if (lm_mode == 1)
            lm += errors[0] * errors[0] + errors[1] * errors[1] + errors[2] * errors[2];
        else if (lm_mode == 2)
            for (int k = 0; k < 3; k++)
                lm += errors[k] * errors[k] * block->lm_rows[3 * i + k];
    }
    return lm_mode == 1 ? uniform_lm * lm : lm;
}

/* max_i max(x_i - u_i, l_i - x_i), NaN when any of it is (numpy's maximum and max). */
static double box_excess(const double *x, const double *lower, const double *upper, int n) {
    double worst = -INFINITY;
    for (int i = 0; i < n; i++) {
        const double above = x[i] - upper[i], below = lower[i] - x[i];
        if (isnan(above) || isnan(below))
            return NAN;
        if (above > worst)
            worst = above;
        if (below > worst)
            worst = below;
    }
    return worst;
}

/* The solve on the kept guess of qpretarget.solvers.active_set.BoxActiveSet._candidate:
 * 1 with x when it passes the KKT tests; else 0, with *readable 1 when the tests were
 * numbers (then self->dual holds the fixed variables' multiplier tests). */
static int kept_candidate(Kernel *self, const BoxQP *qp, const double *sign, double top,
                          double *x, int *readable) {
    const int n = qp->n;
    const double *H = qp->H, *c = qp->c, *lower = qp->lower, *upper = qp->upper;
    double *system = self->system, *right = self->right, *values = self->values;
    double *dual = self->values + 2 * n;
    *readable = 0;
    int fixed = 0;
    double *free_flag = self->values + n; /* scratch after values */
    for (int i = 0; i < n; i++) {
        free_flag[i] = sign[i] != 0.0 ? 0.0 : 1.0;
        fixed += sign[i] != 0.0;
    }
    if (fixed) {
        for (int i = 0; i < n; i++)
            values[i] = sign[i] > 0.0 ? lower[i] : (sign[i] < 0.0 ? upper[i] : 0.0);
        for (int i = 0; i < n; i++) {
            const double free_i = free_flag[i];
            const double *H_row = H + (size_t)i * n;
            double *system_row = system + (size_t)i * n;
            double sum = 0.0;
            for (int j = 0; j < n; j++) {
                system_row[j] = H_row[j] * (free_i * free_flag[j]);
                sum += H_row[j] * values[j];
            }
            system_row[i] += 1.0 - free_i;
            right[i] = values[i] - (sum + c[i]) * free_i;
        }
    } else {
        memcpy(system, H, (size_t)n * n * sizeof(double));
        for (int i = 0; i < n; i++)
            right[i] = -c[i];
    }
    if (self->chol_factor(system, n, PIVOT_TOLERANCE * top) != n)
        return 0;
    self->chol_solve(x, system, right, n);
    double worst = box_excess(x, lower, upper, n);
    if (isnan(worst))
        return 0;
    for (int i = 0; i < n; i++)
        dual[i] = 0.0;
    if (fixed) {
        /* a free variable's test is -DUAL_TOLERANCE * top < 0: only the fixed ones count */
        for (int i = 0; i < n; i++) {
            if (sign[i] == 0.0)
                continue;
            double gradient = c[i];
            for (int j = 0; j < n; j++)
                gradient += H[i * n + j] * x[j];
            gradient *= -sign[i];
            gradient -= DUAL_TOLERANCE * top;
            if (isnan(gradient))
                return 0;
            dual[i] = gradient;
            if (gradient > worst)
                worst = gradient;
        }
    }
    *readable = 1;
    return worst <= 0.0;
}

/* BoxActiveSet.solve: the candidate on the kept guess and, when it fails with readable
 * tests, on GUESS_UPDATES update of the guess (written into sign when it solves, with
 * *changed and *fixed_count; put back when it does not). */
static int kept_solve(Kernel *self, const BoxQP *qp, double *sign, double top, double *x,
                      int *changed, int *fixed_count) {
    const int n = qp->n;
    int readable;
    *changed = 0;
    if (!(top > 0.0))
        return 0;
    if (kept_candidate(self, qp, sign, top, x, &readable))
        return 1;
    if (!GUESS_UPDATES || !readable)
        return 0;
    double *dual = self->values + 2 * n, *before = self->values + 3 * n;
    const double *lower = qp->lower, *upper = qp->upper;
    for (int i = 0; i < n; i++) {
        before[i] = sign[i];
        if (sign[i] == 0.0) {
            if (x[i] > upper[i])
                sign[i] = -1.0;
            if (x[i] < lower[i])
                sign[i] = 1.0;
        } else if (dual[i] > 0.0) {
            sign[i] = 0.0;
        }
    }
    if (kept_candidate(self, qp, sign, top, x, &readable)) {
        int fixed = 0;
        for (int i = 0; i < n; i++) {
            fixed += sign[i] != 0.0;
            *changed |= sign[i] != before[i];
        }
        *fixed_count = fixed;
        return 1;
    }
    memcpy(sign, before, (size_t)n * sizeof(double));
    return 0;
}

static PyObject *solve_failed(int code, int iterations, double elapsed, int exitflag) {
    return Py_BuildValue("(iidddiii)", code, iterations, elapsed, NAN, 0.0, exitflag, 0, 0);
}

/*
 * kernel.solve(x, damping, lm_extra, keypoint_parameters, posture_parameters, box,
 *              kept_sign, warm_sense, solve)
 *   keypoint_parameters: ((records, isotropic, lm_mode, uniform_lm), ...) per block
 *   posture_parameters: ((target_q, cost, gain, lm_damping), ...) per block
 *   box: (limit_lower, limit_upper, gain) of one ConfigurationLimit, or None when lower
 *        and upper are filled already
 *   kept_sign: BoxActiveSet's sign (nv,) or None (no kept active set)
 *   warm_sense: intc (nv,) of the last active set, or None
 *   solve: 0 writes H, c and the box only
 * Returns (code, iterations, solve_time, primal_residual, lm_term, exitflag, sign_changed,
 * fixed): after a DAQP solve, the kept sign holds the new active set (sign_changed 1 when
 * it changed) with `fixed` variables at a bound.
 */
/* Attribute names step() and palm_rows() read (interned at import). */
static PyObject *name_version, *name_bindings, *name_kernel_parameters, *name_target_q,
    *name_cost, *name_gain, *name_lm_damping, *name_lower, *name_upper, *name_position,
    *name_rotation, *name_target;

static int double_attribute(PyObject *object, PyObject *name, double *value);

/* `count` float64 numbers of a buffer of any strides, copied into out. */
static int read_numbers(PyObject *object, int count, double *out, const char *what) {
    Py_buffer view;
    if (PyObject_GetBuffer(object, &view, PyBUF_STRIDES | PyBUF_FORMAT) != 0)
        return -1;
    int ok = view.format != NULL && strcmp(view.format, "d") == 0
             && view.len == (Py_ssize_t)count * 8 && view.ndim >= 1 && view.ndim <= 2;
    if (ok) {
        const char *base = (const char *)view.buf;
        if (view.ndim == 1) {
            for (int i = 0; i < count; i++)
                out[i] = *(const double *)(base + i * view.strides[0]);
        } else {
            const Py_ssize_t rows = view.shape[0], columns = view.shape[1];
            for (Py_ssize_t i = 0; i < rows; i++)
                for (Py_ssize_t j = 0; j < columns; j++)
                    out[i * columns + j] = *(const double *)(base + i * view.strides[0]
                                                             + j * view.strides[1]);
        }
    }
    PyBuffer_Release(&view);
    if (!ok) {
        PyErr_Format(PyExc_ValueError, "%s: %d float64 numbers are needed", what, count);
        return -1;
    }
    return 0;
}

/* qpretarget.tasks.palm_pose_task.left_jacobian_inverse, the same operations. */
static void left_jacobian_inverse(const double *phi, double small_angle, double *out) {
    const double x = phi[0], y = phi[1], z = phi[2];
    const double squared = x * x + y * y + z * z;
    const double theta = sqrt(squared);
    double coefficient;
    if (theta < small_angle)
        coefficient = 1.0 / 12.0 + squared / 720.0;
    else
        coefficient = (1.0 / squared - (1.0 + cos(theta)) / (2.0 * theta * sin(theta)));
    const double diagonal = 1.0 - coefficient * squared;
    out[0] = diagonal + coefficient * x * x;
    out[1] = 0.5 * z + coefficient * x * y;
    out[2] = -0.5 * y + coefficient * x * z;
    out[3] = -0.5 * z + coefficient * x * y;
    out[4] = diagonal + coefficient * y * y;
    out[5] = 0.5 * x + coefficient * y * z;
    out[6] = 0.5 * y + coefficient * x * z;
    out[7] = -0.5 * x + coefficient * y * z;
    out[8] = diagonal + coefficient * z * z;
}

/* PalmPoseTask.qp_rows_into: e = [p - p*; log(R R*^T)], rows W [J_p; J_l^-1(phi) J_w],
 * errors -gain W e; adds the LM term to *lm_term. The parameters are read from the task
 * (its target, cost, gain and lm_damping) at every solve. */
static int palm_rows(Kernel *self, double *lm_term) {
    const int nv = self->nv;
    for (int b = 0; b < self->n_palm; b++) {
        const PalmBlock *block = &self->palm[b];
        PyObject *task = block->task;
        double position[3], rotation[9], cost[6], gain, lm_damping;
        PyObject *position_object = PyObject_GetAttr(task, name_position);
        if (position_object == NULL)
            return -1;
        if (position_object == Py_None) {
            Py_DECREF(position_object);
            PyObject *raised = PyObject_GetAttr(task, name_target); /* TargetNotSet */
            Py_XDECREF(raised);
            if (raised != NULL)
                PyErr_SetString(PyExc_RuntimeError, "a palm pose task without a target");
            return -1;
        }
        int failed = read_numbers(position_object, 3, position, "palm target position");
        Py_DECREF(position_object);
        if (failed)
            return -1;
        PyObject *rotation_object = PyObject_GetAttr(task, name_rotation);
        if (rotation_object == NULL)
            return -1;
        failed = read_numbers(rotation_object, 9, rotation, "palm target rotation");
        Py_DECREF(rotation_object);
        if (failed)
            return -1;
        PyObject *cost_object = PyObject_GetAttr(task, name_cost);
        if (cost_object == NULL)
            return -1;
        failed = read_numbers(cost_object, 6, cost, "palm cost");
        Py_DECREF(cost_object);
        if (failed || double_attribute(task, name_gain, &gain) != 0
            || double_attribute(task, name_lm_damping, &lm_damping) != 0)
            return -1;

        double *rows = self->rows + (size_t)block->row_start * nv;
        double *errors = self->errors + block->row_start;
        const double *origin = self->xpos + 3 * block->body;
        for (int k = 0; k < 3; k++)
            errors[k] = origin[k] - position[k];
        double target_quat[4], error_quat[4], phi[3], inverse[9];
        self->mat2quat(target_quat, rotation);
        self->negquat(target_quat, target_quat);
        self->mulquat(error_quat, self->xquat + 4 * block->body, target_quat);
        self->quat2vel(phi, error_quat, 1.0);
        errors[3] = phi[0];
        errors[4] = phi[1];
        errors[5] = phi[2];
        left_jacobian_inverse(phi, self->small_angle, inverse);
        const double *com = self->subtree_com + 3 * block->root;
        double d[3] = {origin[0] - com[0], origin[1] - com[1], origin[2] - com[2]};
        for (int a = 0; a < block->column_count; a++) {
            const int j = block->columns[a];
            const double *w = self->cdof + 6 * j, *v = w + 3;
            /* mj_jacBody's columns: v + w x (p - c), and w */
            const double linear[3] = {v[0] + (w[1] * d[2] - w[2] * d[1]),
                                      v[1] + (w[2] * d[0] - w[0] * d[2]),
                                      v[2] + (w[0] * d[1] - w[1] * d[0])};
            for (int k = 0; k < 3; k++) {
                rows[(size_t)k * nv + j] = linear[k] * cost[k];
                double angular = inverse[3 * k] * w[0] + inverse[3 * k + 1] * w[1]
                                 + inverse[3 * k + 2] * w[2];
                rows[(size_t)(3 + k) * nv + j] = angular * cost[3 + k];
            }
        }
        double squared = 0.0;
        for (int k = 0; k < 6; k++) {
            double value = errors[k] * cost[k];
            value *= -gain;
            errors[k] = value;
            squared += value * value;
        }
        if (lm_damping != 0.0)
            *lm_term += lm_damping * squared;
    }
    return 0;
}

/*
 * kernel.add_palms(palms, functions, xquat, small_angle): the rows of PalmPoseTasks, written
 * by the kernel from then on.
 *   palms: ((row_start, body, root, chain, task), ...): chain (nv,) float64, 1 at the dofs
 *          that move the body; task the PalmPoseTask (read at every solve)
 *   functions: (mju_mat2Quat, mju_negQuat, mju_mulQuat, mju_quat2Vel)
 */
static PyObject *Kernel_add_palms(Kernel *self, PyObject *args) {
    PyObject *palms, *functions, *xquat_object;
    double small_angle;
    if (!PyArg_ParseTuple(args, "O!O!Od", &PyTuple_Type, &palms, &PyTuple_Type, &functions,
                          &xquat_object, &small_angle))
        return NULL;
    if (self->palm != NULL || PyTuple_GET_SIZE(functions) != 4) {
        PyErr_SetString(PyExc_ValueError, "add_palms: once, with four functions");
        return NULL;
    }
    const int nv = self->nv;
    const double *xquat = doubles(xquat_object, -1, 0, "xquat");
    void *pointers[4];
    if (xquat == NULL)
        return NULL;
    for (int i = 0; i < 4; i++)
        if ((pointers[i] = address(PyTuple_GET_ITEM(functions, i))) == NULL)
            return NULL;
    const Py_ssize_t count = PyTuple_GET_SIZE(palms);
    PalmBlock *blocks = PyMem_Calloc(count + 1, sizeof(PalmBlock));
    if (blocks == NULL)
        return PyErr_NoMemory();
    for (Py_ssize_t i = 0; i < count; i++) {
        PalmBlock *block = &blocks[i];
        PyObject *chain_object;
        const double *chain;
        if (!PyArg_ParseTuple(PyTuple_GET_ITEM(palms, i), "iiiOO", &block->row_start,
                              &block->body, &block->root, &chain_object, &block->task)
            || !(chain = doubles(chain_object, nv, 0, "chain")))
            goto fail;
        if (block->row_start < 0 || block->row_start + 6 > self->nrows) {
            PyErr_SetString(PyExc_ValueError, "a palm block's rows leave the buffer");
            goto fail;
        }
        if (!(block->columns = PyMem_Calloc(nv + 1, sizeof(int)))) {
            PyErr_NoMemory();
            goto fail;
        }
        for (int j = 0; j < nv; j++)
            if (chain[j] != 0.0)
                block->columns[block->column_count++] = j;
    }
    self->palm_alive = Py_BuildValue("(OO)", palms, xquat_object);
    if (self->palm_alive == NULL)
        goto fail;
    self->xquat = xquat;
    self->mat2quat = (mat2quat_fn)pointers[0];
    self->negquat = (negquat_fn)pointers[1];
    self->mulquat = (mulquat_fn)pointers[2];
    self->quat2vel = (quat2vel_fn)pointers[3];
    self->small_angle = small_angle;
    self->palm = blocks;
    self->n_palm = (int)count;
    for (Py_ssize_t i = 0; i < count; i++) {
        /* the entries off the chain stay zero, as mj_jacBody leaves them */
        memset(self->rows + (size_t)blocks[i].row_start * nv, 0, 6 * (size_t)nv * sizeof(double));
        memset(self->python_row + blocks[i].row_start, 0, 6);
    }
    Py_RETURN_NONE;
fail:
    for (Py_ssize_t i = 0; i < count; i++)
        PyMem_Free(blocks[i].columns);
    PyMem_Free(blocks);
    return NULL;
}

/* The parameters of one solve, read from the tasks (run) or kept by the kernel (step). */
static PyObject *run_parsed(Kernel *self, double *x, double damping, double lm_term,
                            const BoxParameters *box, double *kept_sign, const int *warm,
                            int solve);
static PyObject *solve_box(Kernel *self, const BoxQP *qp, double *x, double *kept_sign,
                           const int *warm, double lm_term);

/* The variables of the box QP: the dofs, less the coupled joints' followers. */
static int box_size(const Kernel *self) {
    return self->n_coupled ? self->reduced_n : self->nv;
}

/*
 * Coupled joints, eliminated. The hard rows of a TendonCouplingTask, J x = -gain e, say
 * that each follower f of a leader l moves as x_f = s x_l + d, with s = f'(q_l), the law's
 * slope at q, and d = -gain (q_f - f(q_l)). So x = T z + d over the other dofs z, and the
 * QP in z is a box QP: H_z = T^T H T, c_z = T^T (c + H d); a follower's box, less d and
 * divided by s, bounds its leader's variable (a slope of 0 leaves the follower where d
 * puts it). Its solution is the solution of the QP with the equality rows, which the
 * pure-Python path solves. Returns 0 with qp the box QP in z, 1 when the box QP has no
 * point (a follower's box its leader cannot keep), -1 with an exception set.
 */
static int eliminate(Kernel *self, BoxQP *qp) {
    const int nv = self->nv, m = self->reduced_n, k = self->n_coupled;
    const int *follower = self->follower_dof, *leader = self->leader_dof;
    const int *column = self->leader_column, *free_dof = self->free_dof;
    double gain;
    if (double_attribute(self->coupling_task, name_gain, &gain) != 0)
        return -1;
    const double *q = self->qpos;
    double *slope = self->slope, *shift = self->shift;
    for (int i = 0; i < k; i++) {
        /* models.joint_equality_target and joint_equality_slope, in their order */
        const double *coefficient = self->coefficients + 5 * i;
        const double x = q[leader[i]] - self->leader_zero[i];
        const double value = self->follower_zero[i] + coefficient[0]
                             + x * (coefficient[1] + x * (coefficient[2] + x * (coefficient[3]
                                                                  + x * coefficient[4])));
        slope[i] = coefficient[1]
                   + x * (2.0 * coefficient[2] + x * (3.0 * coefficient[3]
                                                      + x * 4.0 * coefficient[4]));
        shift[i] = -gain * (q[follower[i]] - value);
    }
    const double *H = qp->H, *c = qp->c, *lower = qp->lower, *upper = qp->upper;
    double *Hz = self->reduced, *cz = Hz + (size_t)m * m, *lz = cz + m, *uz = lz + m;
    double *g = uz + 2 * m, *HT = g + nv;
    /* HT = H T (nv, m) */
    for (int j = 0; j < nv; j++) {
        const double *H_row = H + (size_t)j * nv;
        double *HT_row = HT + (size_t)j * m;
        for (int a = 0; a < m; a++)
            HT_row[a] = H_row[free_dof[a]];
        for (int i = 0; i < k; i++)
            HT_row[column[i]] += slope[i] * H_row[follower[i]];
    }
    /* H_z = T^T HT, its upper triangle mirrored (T^T H T is symmetric; its rounding is
     * not) */
    for (int a = 0; a < m; a++)
        memcpy(Hz + (size_t)a * m, HT + (size_t)free_dof[a] * m, m * sizeof(double));
    for (int i = 0; i < k; i++) {
        double *Hz_row = Hz + (size_t)column[i] * m;
        const double *HT_row = HT + (size_t)follower[i] * m;
        for (int b = 0; b < m; b++)
            Hz_row[b] += slope[i] * HT_row[b];
    }
    for (int a = 0; a < m; a++)
        for (int b = 0; b < a; b++)
            Hz[a * m + b] = Hz[b * m + a];
    /* c_z = T^T (c + H d) */
    memcpy(g, c, nv * sizeof(double));
    for (int j = 0; j < nv; j++)
        for (int i = 0; i < k; i++)
            g[j] += H[(size_t)j * nv + follower[i]] * shift[i];
    for (int a = 0; a < m; a++) {
        cz[a] = g[free_dof[a]];
        lz[a] = lower[free_dof[a]];
        uz[a] = upper[free_dof[a]];
    }
    for (int i = 0; i < k; i++) {
        cz[column[i]] += slope[i] * g[follower[i]];
        double low = lower[follower[i]] - shift[i], high = upper[follower[i]] - shift[i];
        if (slope[i] == 0.0) {
            if (low > 0.0 || high < 0.0)
                return 1;
            continue;
        }
        low /= slope[i];
        high /= slope[i];
        if (slope[i] < 0.0) {
            const double swap = low;
            low = high;
            high = swap;
        }
        const int a = column[i];
        if (isnan(low) || low > lz[a])
            lz[a] = low;
        if (isnan(high) || high < uz[a])
            uz[a] = high;
    }
    for (int a = 0; a < m; a++)
        if (lz[a] > uz[a])
            return 1;
    *qp = (BoxQP){m, Hz, cz, lz, uz};
    return 0;
}

/* x = T z + d (see eliminate). */
static void expand(const Kernel *self, const double *z, double *x) {
    for (int a = 0; a < self->reduced_n; a++)
        x[self->free_dof[a]] = z[a];
    for (int i = 0; i < self->n_coupled; i++)
        x[self->follower_dof[i]] = self->slope[i] * z[self->leader_column[i]] + self->shift[i];
}

static PyObject *run(Kernel *self, PyObject *x_object, double damping, double lm_term,
                     PyObject *keypoint_parameters, PyObject *posture_parameters,
                     PyObject *box_object, PyObject *kept_object, PyObject *warm_object,
                     int solve) {
    const int nv = self->nv;
    double *x = doubles(x_object, nv, 1, "x");
    if (x == NULL)
        return NULL;
    if (PyTuple_GET_SIZE(keypoint_parameters) != self->n_keypoint
        || PyTuple_GET_SIZE(posture_parameters) != self->n_posture) {
        PyErr_SetString(PyExc_ValueError, "parameters for every block are needed");
        return NULL;
    }
    for (int b = 0; b < self->n_keypoint; b++) {
        PyObject *records_object;
        KeypointParameters *parameters = &self->keypoint_parameters[b];
        if (!PyArg_ParseTuple(PyTuple_GET_ITEM(keypoint_parameters, b), "Oiid", &records_object,
                              &parameters->isotropic, &parameters->lm_mode,
                              &parameters->uniform_lm))
            return NULL;
        parameters->records = cached_doubles(&self->cache[b], records_object,
                                             8 * self->keypoint[b].count, "records");
        if (parameters->records == NULL)
            return NULL;
    }
    for (int b = 0; b < self->n_posture; b++) {
        PyObject *target_object, *cost_object;
        PostureParameters *parameters = &self->posture_parameters[b];
        if (!PyArg_ParseTuple(PyTuple_GET_ITEM(posture_parameters, b), "OOdd", &target_object,
                              &cost_object, &parameters->gain, &parameters->lm_damping))
            return NULL;
        Cached *slots = self->cache + self->n_keypoint + 2 * b;
        parameters->target = cached_doubles(&slots[0], target_object, nv, "target_q");
        parameters->cost = parameters->target
                               ? cached_doubles(&slots[1], cost_object, nv, "cost") : NULL;
        if (parameters->cost == NULL)
            return NULL;
    }
    BoxParameters box = {NULL, NULL, 0.0};
    if (box_object != Py_None) {
        PyObject *low_object, *high_object;
        if (!PyArg_ParseTuple(box_object, "OOd", &low_object, &high_object, &box.gain))
            return NULL;
        Cached *slots = self->cache + self->n_cache - 4;
        box.low = cached_doubles(&slots[0], low_object, nv, "limit lower");
        box.high = box.low ? cached_doubles(&slots[1], high_object, nv, "limit upper") : NULL;
        if (box.high == NULL)
            return NULL;
    }
    double *kept_sign = NULL;
    if (kept_object != Py_None) {
        /* a writable array (BoxActiveSet._sign) */
        kept_sign = (double *)cached_doubles(&self->cache[self->n_cache - 2], kept_object,
                                             box_size(self), "kept sign");
        if (kept_sign == NULL)
            return NULL;
    }
    const int *warm = NULL;
    if (warm_object != Py_None) {
        warm = cached_ints(&self->cache[self->n_cache - 1], warm_object, box_size(self),
                           "warm sense");
        if (warm == NULL)
            return NULL;
    }
    return run_parsed(self, x, damping, lm_term, box_object != Py_None ? &box : NULL,
                      kept_sign, warm, solve);
}

static PyObject *run_parsed(Kernel *self, double *x, double damping, double lm_term,
                            const BoxParameters *box, double *kept_sign, const int *warm,
                            int solve) {
    const int nv = self->nv;
    self->cache_x = x;
    for (int b = 0; b < self->n_keypoint; b++) {
        const KeypointParameters *parameters = &self->keypoint_parameters[b];
        lm_term += keypoint_rows(self, &self->keypoint[b], parameters->records,
                                 parameters->isotropic, parameters->lm_mode,
                                 parameters->uniform_lm);
    }
    for (int b = 0; b < self->n_posture; b++) {
        const PostureParameters *parameters = &self->posture_parameters[b];
        const double *target = parameters->target, *cost = parameters->cost;
        const double gain = parameters->gain, lm_damping = parameters->lm_damping;
        const int start = self->posture_start[b];
        double *errors = self->errors + start, squared = 0.0;
        for (int j = 0; j < nv; j++) {
            self->rows[(size_t)(start + j) * nv + j] = cost[j];
            double value = target[j] - self->qpos[j];
            value *= cost[j];
            value *= gain;
            errors[j] = value;
            squared += value * value;
        }
        if (lm_damping != 0.0)
            lm_term += lm_damping * squared;
    }

    if (self->n_palm && palm_rows(self, &lm_term) != 0)
        return NULL;

    /* H = R^T R, c = -R^T r, over the entries each row can hold: a point's chain, a
     * posture row's one entry, all of a row Python wrote */
    double *H = self->H, *c = self->c;
    memset(H, 0, (size_t)nv * nv * sizeof(double));
    memset(c, 0, (size_t)nv * sizeof(double));
    for (int b = 0; b < self->n_palm; b++) {
        const PalmBlock *block = &self->palm[b];
        const int *columns = block->columns;
        const int count = block->column_count;
        for (int k = 0; k < 6; k++) {
            const int r = block->row_start + k;
            const double *row = self->rows + (size_t)r * nv;
            const double error = self->errors[r];
            for (int a = 0; a < count; a++) {
                const int column = columns[a];
                const double value = row[column];
                c[column] += error * value;
                double *H_row = H + (size_t)column * nv;
                for (int e = a; e < count; e++)
                    H_row[columns[e]] += value * row[columns[e]];
            }
        }
    }
    for (int b = 0; b < self->n_keypoint; b++) {
        const KeypointBlock *block = &self->keypoint[b];
        for (int i = 0; i < block->count; i++) {
            const int *columns = block->columns + (size_t)i * nv;
            const int count = block->column_count[i];
            for (int k = 0; k < 3; k++) {
                const int r = block->row_start + 3 * i + k;
                const double *row = self->rows + (size_t)r * nv;
                const double error = self->errors[r];
                for (int a = 0; a < count; a++) {
                    const int column = columns[a];
                    const double value = row[column];
                    c[column] += error * value;
                    double *H_row = H + (size_t)column * nv;
                    for (int e = a; e < count; e++)
                        H_row[columns[e]] += value * row[columns[e]];
                }
            }
        }
    }
    for (int b = 0; b < self->n_posture; b++) {
        const int start = self->posture_start[b];
        for (int j = 0; j < nv; j++) {
            const double value = self->rows[(size_t)(start + j) * nv + j];
            c[j] += self->errors[start + j] * value;
            H[j * nv + j] += value * value;
        }
    }
    for (int r = 0; r < self->nrows; r++) {
        if (!self->python_row[r])
            continue;
        const double *row = self->rows + (size_t)r * nv;
        const double error = self->errors[r];
        for (int i = 0; i < nv; i++) {
            const double value = row[i];
            c[i] += error * value;
            double *H_row = H + (size_t)i * nv;
            for (int j = i; j < nv; j++)
                H_row[j] += value * row[j];
        }
    }
    const double diagonal = damping + lm_term;
    for (int i = 0; i < nv; i++) {
        c[i] = -c[i];
        for (int j = 0; j < i; j++)
            H[i * nv + j] = H[j * nv + i];
        H[i * nv + i] += diagonal;
    }

    double *lower = self->lower, *upper = self->upper;
    if (box != NULL) {
        const double *low = box->low, *high = box->high;
        const double gain = box->gain;
        for (int i = 0; i < nv; i++) {
            lower[i] = low[i] - self->qpos[i];
            lower[i] *= gain;
            upper[i] = high[i] - self->qpos[i];
            upper[i] *= gain;
        }
        if (self->box_limited != NULL) /* a limit on some dofs only: the others are free */
            for (int i = 0; i < nv; i++)
                if (!self->box_limited[i]) {
                    lower[i] = -INFINITY;
                    upper[i] = INFINITY;
                }
    }
    if (!solve)
        return Py_BuildValue("(iidddiii)", KERNEL_OBJECTIVE, 0, 0.0, NAN, lm_term, 0, 0, 0);

    /* coupled joints: the box QP in the dofs that follow no other (eliminate()) */
    BoxQP qp = {nv, H, c, lower, upper};
    double *solution = x;
    if (self->n_coupled) {
        const int outcome = eliminate(self, &qp);
        if (outcome < 0)
            return NULL;
        if (outcome > 0) /* a follower's box that its leader cannot keep: no step */
            return solve_failed(KERNEL_FAILED, 0, 0.0, 0);
        solution = qp.upper + qp.n; /* z, after the reduced upper bounds */
    }
    PyObject *outcome = solve_box(self, &qp, solution, kept_sign, warm, lm_term);
    if (outcome != NULL && self->n_coupled) {
        const long code = PyLong_AsLong(PyTuple_GET_ITEM(outcome, 0));
        if (code == KERNEL_KEPT || code == KERNEL_SOLVED)
            expand(self, solution, x);
    }
    return outcome;
}

/* The box QP's solve, as DaqpBackend._solve_box does it: the finite checks, the kept
 * active set, then DAQP (with its retry) on H and c scaled by their largest diagonal. */
static PyObject *solve_box(Kernel *self, const BoxQP *qp, double *x, double *kept_sign,
                           const int *warm, double lm_term) {
    const int n = qp->n;
    const double *H = qp->H, *c = qp->c;
    double *lower = qp->lower, *upper = qp->upper;
    double top = n ? -INFINITY : 0.0; /* numpy's max: a NaN wins */
    for (int i = 0; i < n; i++) {
        const double value = H[i * n + i];
        if (isnan(value)) {
            top = value;
            break;
        }
        if (value > top)
            top = value;
    }
    double check = top, cc = 0.0, ul = 0.0;
    for (int i = 0; i < n; i++) {
        cc += c[i] * c[i];
        ul += upper[i] * lower[i];
    }
    check += cc;
    check += ul;
    double *bupper = upper, *blower = lower;
    if (!isfinite(check)) {
        double high_sum = 0.0, low_sum = 0.0;
        bupper = self->bupper;
        blower = self->blower;
        for (int i = 0; i < n; i++) {
            bupper[i] = upper[i] < INFINITE_BOUND ? upper[i] : INFINITE_BOUND;
            if (isnan(upper[i]))
                bupper[i] = upper[i];
            blower[i] = lower[i] > -INFINITE_BOUND ? lower[i] : -INFINITE_BOUND;
            if (isnan(lower[i]))
                blower[i] = lower[i];
            high_sum += bupper[i];
            low_sum += blower[i];
        }
        check = top + cc + high_sum - low_sum;
        if (!isfinite(check))
            return solve_failed(KERNEL_NOT_FINITE, 0, 0.0, 0);
    }
    if (kept_sign != NULL) {
        double started = now();
        int changed = 0, fixed = 0;
        if (kept_solve(self, qp, kept_sign, top, x, &changed, &fixed))
            return Py_BuildValue("(iidddiii)", KERNEL_KEPT, 0, now() - started, 0.0, lm_term, 0,
                                 changed, fixed);
    }
    const double scale = top > 0.0 ? 1.0 / top : 1.0;
    for (int i = 0; i < n * n; i++)
        self->scaled_H[i] = H[i] * scale;
    for (int i = 0; i < n; i++)
        self->scaled_c[i] = c[i] * scale;
    int *sense = self->sense;
    if (warm != NULL) {
        memcpy(sense, warm, n * sizeof(int));
    } else if (kept_sign != NULL) {
        /* the last active set as DAQP's first working set (as the Python adapter's kept
         * daqp.Model carries it): 1 an active upper bound, 3 (active | lower) a lower one */
        for (int i = 0; i < n; i++)
            sense[i] = kept_sign[i] > 0.0 ? 3 : (kept_sign[i] < 0.0 ? 1 : 0);
    } else {
        memset(sense, 0, n * sizeof(int));
    }
    DaqpProblem problem = {n, n, n, self->scaled_H, self->scaled_c, NULL, bupper, blower,
                           sense, NULL, 0, 0};
    DaqpResult result = {x, self->lam, 0.0, 0.0, 0, 0, 0, 0.0, 0.0};
    double started = now();
    self->quadprog(&result, &problem, &self->settings);
    if (result.exitflag <= 0 && self->has_fallback) {
        memset(sense, 0, n * sizeof(int)); /* the retry starts cold */
        result = (DaqpResult){x, self->lam, 0.0, 0.0, 0, 0, 0, 0.0, 0.0};
        self->quadprog(&result, &problem, &self->fallback);
    }
    double elapsed = now() - started;
    double xx = 0.0;
    for (int i = 0; i < n; i++)
        xx += x[i] * x[i];
    if (result.exitflag <= 0 || !isfinite(xx))
        return solve_failed(KERNEL_FAILED, result.iter, elapsed, result.exitflag);
    double residual = box_excess(x, lower, upper, n);
    if (residual < 0.0)
        residual = 0.0; /* max(excess, 0.0); a NaN stays NaN */
    /* BoxActiveSet.remember_multipliers: the new guess is the sign of -lam (DAQP's lam is
     * positive at an upper bound); written into the kept sign when it changed, with the
     * number of fixed variables, for kernel.py to tell the BoxActiveSet */
    int changed = 0, fixed = 0;
    if (kept_sign != NULL) {
        for (int i = 0; i < n; i++) {
            const double value = self->lam[i];
            const double guess = value < 0.0 ? 1.0 : (value > 0.0 ? -1.0 : 0.0);
            fixed += guess != 0.0;
            if (guess != kept_sign[i]) {
                kept_sign[i] = guess;
                changed = 1;
            }
        }
    }
    return Py_BuildValue("(iidddiii)", KERNEL_SOLVED, result.iter, elapsed, residual, lm_term,
                         result.exitflag, changed, fixed);
}

static PyObject *Kernel_solve(Kernel *self, PyObject *args) {
    PyObject *x_object, *keypoint_parameters, *posture_parameters, *box, *kept_object,
        *warm_object;
    double damping, lm_term;
    int solve;
    if (!PyArg_ParseTuple(args, "OddO!O!OOOp", &x_object, &damping, &lm_term, &PyTuple_Type,
                          &keypoint_parameters, &PyTuple_Type, &posture_parameters, &box,
                          &kept_object, &warm_object, &solve))
        return NULL;
    return run(self, x_object, damping, lm_term, keypoint_parameters, posture_parameters, box,
               kept_object, warm_object, solve);
}

static int set_qpos(Kernel *self, PyObject *q_object, const double **q) {
    Py_buffer view;
    if (PyObject_GetBuffer(q_object, &view, PyBUF_C_CONTIGUOUS | PyBUF_FORMAT) != 0)
        return -1;
    int ok = view.format != NULL && strcmp(view.format, "d") == 0
             && view.len == (Py_ssize_t)self->nv * 8;
    if (ok) {
        memcpy(self->qpos, view.buf, (size_t)self->nv * sizeof(double));
        *q = (const double *)view.buf; /* the caller holds q */
    }
    PyBuffer_Release(&view);
    if (!ok) {
        PyErr_Format(PyExc_ValueError, "q: %d float64 numbers are needed", self->nv);
        return -1;
    }
    self->kinematics[0](self->model, self->data);
    self->kinematics[1](self->model, self->data);
    return 0;
}

/*
 * kernel.iterate(q, out, x, damping, lm_extra, keypoint_parameters, posture_parameters,
 *                box, kept_sign, warm_sense[, (lower, upper)]): one QP iteration from q: the
 * kinematics at q (as kinematics()), the solve (as solve(..., True)), and, when the solve
 * found a step within its box (kept active set, or DAQP with no residual), out = q + x,
 * clipped to (lower, upper) when they are given. Returns what solve() returns.
 */
static PyObject *Kernel_iterate(Kernel *self, PyObject *args) {
    PyObject *q_object, *out_object, *x_object, *keypoint_parameters, *posture_parameters,
        *box, *kept_object, *warm_object, *limits = Py_None;
    double damping, lm_term;
    if (!PyArg_ParseTuple(args, "OOOddO!O!OOO|O", &q_object, &out_object, &x_object, &damping,
                          &lm_term, &PyTuple_Type, &keypoint_parameters, &PyTuple_Type,
                          &posture_parameters, &box, &kept_object, &warm_object, &limits))
        return NULL;
    const int nv = self->nv;
    const double *low = NULL, *high = NULL;
    if (limits != Py_None) {
        PyObject *low_object, *high_object;
        if (!PyArg_ParseTuple(limits, "OO", &low_object, &high_object))
            return NULL;
        Cached *slots = self->cache + self->n_cache - 6;
        low = cached_doubles(&slots[0], low_object, nv, "lower limits");
        high = low ? cached_doubles(&slots[1], high_object, nv, "upper limits") : NULL;
        if (high == NULL)
            return NULL;
    }
    double *out = doubles(out_object, nv, 1, "out");
    const double *q = NULL;
    if (out == NULL || set_qpos(self, q_object, &q) != 0)
        return NULL;
    PyObject *outcome = run(self, x_object, damping, lm_term, keypoint_parameters,
                            posture_parameters, box, kept_object, warm_object, 1);
    if (outcome == NULL)
        return NULL;
    const long code = PyLong_AsLong(PyTuple_GET_ITEM(outcome, 0));
    const double residual = PyFloat_AsDouble(PyTuple_GET_ITEM(outcome, 3));
    if (code == KERNEL_KEPT || (code == KERNEL_SOLVED && residual <= 0.0)) {
        const double *x = (const double *)self->cache_x;
        for (int i = 0; i < nv; i++)
            out[i] = q[i] + x[i];
        if (low != NULL) /* clip(out, low, high): np.maximum, then np.minimum */
            for (int i = 0; i < nv; i++) {
                double value = out[i] >= low[i] || isnan(out[i]) ? out[i] : low[i];
                out[i] = value <= high[i] || isnan(value) ? value : high[i];
            }
    }
    return outcome;
}


/*
 * kernel.bind_step(array_type, records, flat, writers, blocks, block_class, posture_tasks,
 *                  posture_writers, limit): what step() reads of a controller's tasks:
 *   records: each tracked point's task record (8 float64, its target first)
 *   flat: intc (3 points,) where a tracked point's coordinates are in the flat hand points
 *   writers, blocks: per keypoint block its KeypointRowWriter and KeypointTaskBlock (or
 *                    None); a block's parameters are read again when its version or
 *                    block_class.bindings changed since they were read (else they are the
 *                    ones read last)
 *   posture_tasks, posture_writers: per posture block (the task's target_q, cost, gain and
 *                    lm_damping are read at every step)
 *   limit: the ConfigurationLimit of the box (lower, upper and gain read at every step), or
 *          None (the box is filled by the caller)
 * The caller binds again when the tasks' records may have moved (a new binding of blocks).
 */
static PyObject *Kernel_bind_step(Kernel *self, PyObject *args) {
    PyObject *array_type, *records, *flat_object, *writers, *blocks, *block_class,
        *posture_tasks, *posture_writers, *limit, *anchor = Py_None;
    if (!PyArg_ParseTuple(args, "O!O!OO!O!OO!O!O|O", &PyType_Type, &array_type, &PyTuple_Type,
                          &records, &flat_object, &PyTuple_Type, &writers, &PyTuple_Type,
                          &blocks, &block_class, &PyTuple_Type, &posture_tasks, &PyTuple_Type,
                          &posture_writers, &limit, &anchor))
        return NULL;
    const double *anchor_position = NULL, *anchor_rotation = NULL;
    if (anchor != Py_None) {
        PyObject *position_object, *rotation_object;
        if (!PyArg_ParseTuple(anchor, "OO", &position_object, &rotation_object)
            || !(anchor_position = doubles(position_object, 3, 0, "anchor position"))
            || !(anchor_rotation = doubles(rotation_object, 9, 0, "anchor rotation")))
            return NULL;
    }
    const int n_points = (int)PyTuple_GET_SIZE(records);
    if (PyTuple_GET_SIZE(writers) != self->n_keypoint
        || PyTuple_GET_SIZE(blocks) != self->n_keypoint
        || PyTuple_GET_SIZE(posture_tasks) != self->n_posture
        || PyTuple_GET_SIZE(posture_writers) != self->n_posture) {
        PyErr_SetString(PyExc_ValueError, "bind_step: one writer and block per block");
        return NULL;
    }
    const int *flat = ints(flat_object, 3 * (Py_ssize_t)n_points, "flat");
    if (flat == NULL)
        return NULL;
    int *flat_copy = PyMem_Malloc((3 * (size_t)n_points + 1) * sizeof(int));
    double **target_records = PyMem_Malloc(((size_t)n_points + 1) * sizeof(double *));
    long *versions = PyMem_Malloc((2 * (size_t)self->n_keypoint + 1) * sizeof(long));
    if (flat_copy == NULL || target_records == NULL || versions == NULL) {
        PyMem_Free(flat_copy);
        PyMem_Free(target_records);
        PyMem_Free(versions);
        return PyErr_NoMemory();
    }
    Py_ssize_t length = 0;
    for (int i = 0; i < 3 * n_points; i++) {
        flat_copy[i] = flat[i];
        if (flat[i] < 0) {
            PyErr_SetString(PyExc_ValueError, "bind_step: a negative index");
            goto fail;
        }
        if (flat[i] + 1 > length)
            length = flat[i] + 1;
    }
    for (int i = 0; i < n_points; i++)
        if ((target_records[i] = doubles(PyTuple_GET_ITEM(records, i), 8, 1, "record"))
            == NULL)
            goto fail;
    PyObject *binding = PyTuple_Pack(9, records, writers, blocks, block_class, posture_tasks,
                                     posture_writers, limit, array_type, anchor);
    if (binding == NULL)
        goto fail;
    Py_XDECREF(self->step_binding);
    PyMem_Free(self->flat);
    PyMem_Free(self->target_records);
    PyMem_Free(self->block_version);
    self->step_binding = binding;
    self->array_type = (PyTypeObject *)array_type;
    self->n_points = n_points;
    self->flat = flat_copy;
    self->hand_length = length;
    self->target_records = target_records;
    self->writers = &PyTuple_GET_ITEM(writers, 0);
    self->blocks = &PyTuple_GET_ITEM(blocks, 0);
    self->block_class = block_class;
    self->block_version = versions;
    self->block_bindings = versions + self->n_keypoint;
    for (int b = 0; b < self->n_keypoint; b++)
        self->block_bindings[b] = -1;
    self->posture_tasks = &PyTuple_GET_ITEM(posture_tasks, 0);
    self->posture_writers = &PyTuple_GET_ITEM(posture_writers, 0);
    self->limit = limit;
    self->anchor_position = anchor_position;
    self->anchor_rotation = anchor_rotation;
    Py_RETURN_NONE;
fail:
    PyMem_Free(flat_copy);
    PyMem_Free(target_records);
    PyMem_Free(versions);
    return NULL;
}

static int long_attribute(PyObject *object, PyObject *name, long *value) {
    PyObject *attribute = PyObject_GetAttr(object, name);
    if (attribute == NULL)
        return -1;
    *value = PyLong_AsLong(attribute);
    Py_DECREF(attribute);
    return *value == -1 && PyErr_Occurred() ? -1 : 0;
}

static int double_attribute(PyObject *object, PyObject *name, double *value) {
    PyObject *attribute = PyObject_GetAttr(object, name);
    if (attribute == NULL)
        return -1;
    *value = PyFloat_AsDouble(attribute);
    Py_DECREF(attribute);
    return *value == -1.0 && PyErr_Occurred() ? -1 : 0;
}

/* An array attribute's data through a cached slot (the slot holds the array). */
static const double *array_attribute(PyObject *object, PyObject *name, Cached *slot,
                                     Py_ssize_t length, const char *what) {
    PyObject *attribute = PyObject_GetAttr(object, name);
    if (attribute == NULL)
        return NULL;
    const double *data = cached_doubles(slot, attribute, length, what);
    Py_DECREF(attribute);
    return data;
}

/* The parameters of a step: a keypoint block's read again (its writer's
 * kernel_parameters()) when the block changed, a posture task's and the limit's at every
 * step (as kernel.py's StepPlan reads them). */
static int step_parameters(Kernel *self, BoxParameters *box) {
    const int nv = self->nv;
    long bindings;
    if (self->n_keypoint && long_attribute(self->block_class, name_bindings, &bindings) != 0)
        return -1;
    for (int b = 0; b < self->n_keypoint; b++) {
        PyObject *block = self->blocks[b];
        long version = 0;
        if (block != Py_None) {
            if (long_attribute(block, name_version, &version) != 0)
                return -1;
            if (version == self->block_version[b] && bindings == self->block_bindings[b])
                continue;
        }
        PyObject *parameters = PyObject_CallMethodNoArgs(self->writers[b],
                                                         name_kernel_parameters);
        if (parameters == NULL)
            return -1;
        KeypointParameters *kept = &self->keypoint_parameters[b];
        PyObject *records_object;
        int ok = PyArg_ParseTuple(parameters, "Oiid", &records_object, &kept->isotropic,
                                  &kept->lm_mode, &kept->uniform_lm);
        if (ok)
            kept->records = cached_doubles(&self->cache[b], records_object,
                                           8 * self->keypoint[b].count, "records");
        Py_DECREF(parameters);
        if (!ok || kept->records == NULL)
            return -1;
        if (block != Py_None) {
            /* what the read saw: it may bind the block again (a new version) */
            if (long_attribute(block, name_version, &self->block_version[b]) != 0
                || long_attribute(self->block_class, name_bindings, &self->block_bindings[b])
                       != 0)
                return -1;
        }
    }
    for (int b = 0; b < self->n_posture; b++) {
        PyObject *task = self->posture_tasks[b];
        PostureParameters *parameters = &self->posture_parameters[b];
        Cached *slots = self->cache + self->n_keypoint + 2 * b;
        PyObject *target = PyObject_GetAttr(task, name_target_q);
        if (target == NULL)
            return -1;
        if (target == Py_None) {
            Py_DECREF(target);
            /* the writer raises mink's TargetNotSet */
            PyObject *raised = PyObject_CallMethodNoArgs(self->posture_writers[b],
                                                         name_kernel_parameters);
            Py_XDECREF(raised);
            if (raised != NULL)
                PyErr_SetString(PyExc_RuntimeError, "a posture task without a target_q");
            return -1;
        }
        parameters->target = cached_doubles(&slots[0], target, nv, "target_q");
        Py_DECREF(target);
        if (parameters->target == NULL
            || !(parameters->cost = array_attribute(task, name_cost, &slots[1], nv, "cost"))
            || double_attribute(task, name_gain, &parameters->gain) != 0
            || double_attribute(task, name_lm_damping, &parameters->lm_damping) != 0)
            return -1;
    }
    if (self->limit != Py_None) {
        Cached *slots = self->cache + self->n_cache - 4;
        if (!(box->low = array_attribute(self->limit, name_lower, &slots[0], nv, "limit lower"))
            || !(box->high = array_attribute(self->limit, name_upper, &slots[1], nv,
                                             "limit upper"))
            || double_attribute(self->limit, name_gain, &box->gain) != 0)
            return -1;
    }
    return 0;
}

/*
 * kernel.step(q, hand_points, dt, out, x, damping, kept_sign, warm_sense[, (lower, upper)]):
 * a whole control step of one iteration (QPController.step's path for it, after
 * bind_step()): when q is a float64 array of nv numbers, dt a float in (0, inf) and q and
 * the tracked hand points finite, the tracked points written into the tasks' records,
 * the tasks' parameters, the kinematics at q, the solve, and out = q + x clipped to
 * (lower, upper) as iterate() does; returns what iterate() returns. Returns None, having
 * changed nothing, when the inputs are not of that common kind (the caller's checks say
 * what is wrong).
 */
static PyObject *Kernel_step(Kernel *self, PyObject *const *args, Py_ssize_t nargs) {
    if (nargs != 8 && nargs != 9) {
        PyErr_SetString(PyExc_TypeError, "step takes 8 or 9 arguments");
        return NULL;
    }
    if (self->step_binding == NULL) {
        PyErr_SetString(PyExc_RuntimeError, "step before bind_step");
        return NULL;
    }
    const int nv = self->nv;
    PyObject *q_object = args[0], *points_object = args[1], *dt_object = args[2];
    if (Py_TYPE(q_object) != self->array_type || !PyFloat_CheckExact(dt_object))
        Py_RETURN_NONE;
    const double dt = PyFloat_AS_DOUBLE(dt_object);
    if (!(0.0 < dt && dt < INFINITY))
        Py_RETURN_NONE;
    Py_buffer q_view, points_view;
    if (PyObject_GetBuffer(q_object, &q_view, PyBUF_ND | PyBUF_FORMAT) != 0) {
        PyErr_Clear();
        Py_RETURN_NONE;
    }
    const int q_ok = q_view.ndim == 1 && q_view.format != NULL && strcmp(q_view.format, "d") == 0
                     && q_view.len == (Py_ssize_t)nv * 8
                     && PyBuffer_IsContiguous(&q_view, 'C');
    const double *q = (const double *)q_view.buf;
    PyBuffer_Release(&q_view); /* the caller holds q */
    if (!q_ok)
        Py_RETURN_NONE;
    if (PyObject_GetBuffer(points_object, &points_view, PyBUF_C_CONTIGUOUS | PyBUF_FORMAT)
        != 0) {
        PyErr_Clear();
        Py_RETURN_NONE;
    }
    const int points_ok = points_view.format != NULL && strcmp(points_view.format, "d") == 0
                          && points_view.len >= self->hand_length * 8;
    const double *points = (const double *)points_view.buf;
    PyBuffer_Release(&points_view); /* the caller holds the targets */
    if (!points_ok)
        Py_RETURN_NONE;
    /* QPController.step's test: a NaN or infinity makes the sum of squares fail */
    double q_squares = 0.0, point_squares = 0.0;
    for (int i = 0; i < nv; i++)
        q_squares += q[i] * q[i];
    for (int i = 0; i < 3 * self->n_points; i++)
        point_squares += points[self->flat[i]] * points[self->flat[i]];
    if (!(q_squares + point_squares < INFINITY))
        Py_RETURN_NONE;

    double *out = doubles(args[3], nv, 1, "out");
    double *x = out ? doubles(args[4], nv, 1, "x") : NULL;
    const double damping = x ? PyFloat_AsDouble(args[5]) : 0.0;
    if (x == NULL || (damping == -1.0 && PyErr_Occurred()))
        return NULL;
    double *kept_sign = NULL;
    if (args[6] != Py_None
        && !(kept_sign = (double *)cached_doubles(&self->cache[self->n_cache - 2], args[6],
                                                  box_size(self), "kept sign")))
        return NULL;
    const int *warm = NULL;
    if (args[7] != Py_None
        && !(warm = cached_ints(&self->cache[self->n_cache - 1], args[7], box_size(self),
                                "warm sense")))
        return NULL;
    const double *low = NULL, *high = NULL;
    if (nargs == 9 && args[8] != Py_None) {
        PyObject *low_object, *high_object;
        if (!PyArg_ParseTuple(args[8], "OO", &low_object, &high_object))
            return NULL;
        Cached *slots = self->cache + self->n_cache - 6;
        low = cached_doubles(&slots[0], low_object, nv, "lower limits");
        high = low ? cached_doubles(&slots[1], high_object, nv, "upper limits") : NULL;
        if (high == NULL)
            return NULL;
    }
    /* QPController.set_points: p0 + R p in a fixed frame, else p */
    const double *p0 = self->anchor_position, *R = self->anchor_rotation;
    for (int i = 0; i < self->n_points; i++) {
        double *target = self->target_records[i];
        const int *flat = self->flat + 3 * i;
        const double x = points[flat[0]], y = points[flat[1]], z = points[flat[2]];
        if (p0 == NULL) {
            target[0] = x;
            target[1] = y;
            target[2] = z;
        } else {
            for (int j = 0; j < 3; j++)
                target[j] = p0[j] + (x * R[3 * j] + y * R[3 * j + 1] + z * R[3 * j + 2]);
        }
    }
    BoxParameters box = {NULL, NULL, 0.0};
    if (step_parameters(self, &box) != 0)
        return NULL;
    memcpy(self->qpos, q, (size_t)nv * sizeof(double));
    self->kinematics[0](self->model, self->data);
    self->kinematics[1](self->model, self->data);
    PyObject *outcome = run_parsed(self, x, damping, 0.0,
                                   self->limit != Py_None ? &box : NULL, kept_sign, warm, 1);
    if (outcome == NULL)
        return NULL;
    const long code = PyLong_AsLong(PyTuple_GET_ITEM(outcome, 0));
    const double residual = PyFloat_AsDouble(PyTuple_GET_ITEM(outcome, 3));
    if (code == KERNEL_KEPT || (code == KERNEL_SOLVED && residual <= 0.0)) {
        for (int i = 0; i < nv; i++)
            out[i] = q[i] + x[i];
        if (low != NULL) /* clip(out, low, high): np.maximum, then np.minimum */
            for (int i = 0; i < nv; i++) {
                double value = out[i] >= low[i] || isnan(out[i]) ? out[i] : low[i];
                out[i] = value <= high[i] || isnan(value) ? value : high[i];
            }
    }
    return outcome;
}

/* daqp_solve_box(functions, settings, H, f, upper, lower, x, lam): one box QP through
 * DAQP's C API, for kernel.py's check against daqp's Python API. Returns the exit flag. */
static PyObject *daqp_solve_box(PyObject *module, PyObject *args) {
    PyObject *functions, *settings, *H_object, *f_object, *upper_object, *lower_object,
        *x_object, *lam_object;
    if (!PyArg_ParseTuple(args, "O!OOOOOOO", &PyTuple_Type, &functions, &settings, &H_object,
                          &f_object, &upper_object, &lower_object, &x_object, &lam_object))
        return NULL;
    Py_buffer view;
    if (PyObject_GetBuffer(f_object, &view, PyBUF_SIMPLE) != 0)
        return NULL;
    int n = (int)(view.len / 8);
    PyBuffer_Release(&view);
    double *H = doubles(H_object, (Py_ssize_t)n * n, 1, "H");
    double *f = H ? doubles(f_object, n, 1, "f") : NULL;
    double *upper = f ? doubles(upper_object, n, 1, "upper") : NULL;
    double *lower = upper ? doubles(lower_object, n, 1, "lower") : NULL;
    double *x = lower ? doubles(x_object, n, 1, "x") : NULL;
    double *lam = x ? doubles(lam_object, n, 1, "lam") : NULL;
    if (lam == NULL || PyTuple_GET_SIZE(functions) != 2)
        return NULL;
    quadprog_fn quadprog = (quadprog_fn)address(PyTuple_GET_ITEM(functions, 0));
    default_settings_fn defaults = (default_settings_fn)address(PyTuple_GET_ITEM(functions, 1));
    if (quadprog == NULL || defaults == NULL)
        return NULL;
    DaqpSettings daqp_settings;
    defaults(&daqp_settings);
    if (read_settings(settings, &daqp_settings) != 0)
        return NULL;
    int *sense = PyMem_Calloc(n + 1, sizeof(int));
    if (sense == NULL)
        return PyErr_NoMemory();
    DaqpProblem problem = {n, n, n, H, f, NULL, upper, lower, sense, NULL, 0, 0};
    DaqpResult result = {x, lam, 0.0, 0.0, 0, 0, 0, 0.0, 0.0};
    quadprog(&result, &problem, &daqp_settings);
    PyMem_Free(sense);
    return PyLong_FromLong(result.exitflag);
}

/* kernel.kinematics(q): qpos = q, then mj_kinematics and mj_comPos (what the point
 * Jacobians read: cdof and subtree_com). */
static PyObject *Kernel_kinematics(Kernel *self, PyObject *q_object) {
    const double *q;
    if (set_qpos(self, q_object, &q) != 0)
        return NULL;
    Py_RETURN_NONE;
}

/*
 * kernel.add_couplings(follower_dofs, leader_dofs, coefficients, leader_zero, follower_zero,
 *                      task): coupled joints, eliminated from the box QP from then on (see
 *                      eliminate()): per pair the follower's and the leader's dof (intc,
 *                      each follower once and none a leader), the law's quartic (k, 5),
 *                      lowest order first, and the leader's and follower's zero; the task's
 *                      gain is read at every solve.
 */
static PyObject *Kernel_add_couplings(Kernel *self, PyObject *args) {
    PyObject *followers_object, *leaders_object, *coefficients_object, *leader_zero_object,
        *follower_zero_object, *task;
    if (!PyArg_ParseTuple(args, "OOOOOO", &followers_object, &leaders_object,
                          &coefficients_object, &leader_zero_object, &follower_zero_object,
                          &task))
        return NULL;
    if (self->n_coupled) {
        PyErr_SetString(PyExc_RuntimeError, "couplings are added once");
        return NULL;
    }
    const int nv = self->nv;
    Py_ssize_t count = PyObject_Length(followers_object);
    if (count < 0)
        return NULL;
    const int k = (int)count;
    const int *followers = ints(followers_object, k, "follower dofs");
    const int *leaders = followers ? ints(leaders_object, k, "leader dofs") : NULL;
    const double *coefficients = leaders ? doubles(coefficients_object, 5 * k, 0,
                                                   "coefficients") : NULL;
    const double *leader_zero = coefficients ? doubles(leader_zero_object, k, 0,
                                                       "leader zero") : NULL;
    const double *follower_zero = leader_zero ? doubles(follower_zero_object, k, 0,
                                                        "follower zero") : NULL;
    if (follower_zero == NULL)
        return NULL;
    if (k < 1 || k >= nv) {
        PyErr_SetString(PyExc_ValueError, "couplings need 1 to nv - 1 pairs");
        return NULL;
    }
    char *role = PyMem_Calloc(nv, 1); /* 1 a follower, 2 a leader */
    if (role == NULL) {
        PyErr_NoMemory();
        return NULL;
    }
    for (int i = 0; i < k; i++) {
        const int f = followers[i], l = leaders[i];
        if (f < 0 || f >= nv || l < 0 || l >= nv || f == l || role[f] || role[l] == 1) {
            PyMem_Free(role);
            PyErr_SetString(PyExc_ValueError,
                            "each follower once, on a dof of its own, and no follower a leader");
            return NULL;
        }
        role[f] = 1;
        role[l] = 2;
    }
    for (int i = 0; i < k; i++)
        if (role[leaders[i]] != 2) {
            PyMem_Free(role);
            PyErr_SetString(PyExc_ValueError, "a follower is also a leader");
            return NULL;
        }
    const int m = nv - k;
    self->follower_dof = PyMem_Malloc((3 * (size_t)k + m) * sizeof(int));
    self->coefficients = PyMem_Malloc(9 * (size_t)k * sizeof(double));
    self->reduced = PyMem_Malloc(((size_t)m * m + 5 * (size_t)m + nv + (size_t)nv * m)
                                 * sizeof(double));
    if (!self->follower_dof || !self->coefficients || !self->reduced) {
        PyMem_Free(role);
        PyErr_NoMemory();
        return NULL;
    }
    self->leader_dof = self->follower_dof + k;
    self->leader_column = self->leader_dof + k;
    self->free_dof = self->leader_column + k;
    int *column_of = PyMem_Malloc(nv * sizeof(int));
    if (column_of == NULL) {
        PyMem_Free(role);
        PyErr_NoMemory();
        return NULL;
    }
    for (int j = 0, a = 0; j < nv; j++)
        if (role[j] != 1) {
            column_of[j] = a;
            self->free_dof[a++] = j;
        }
    memcpy(self->follower_dof, followers, k * sizeof(int));
    memcpy(self->leader_dof, leaders, k * sizeof(int));
    for (int i = 0; i < k; i++)
        self->leader_column[i] = column_of[leaders[i]];
    PyMem_Free(column_of);
    PyMem_Free(role);
    memcpy(self->coefficients, coefficients, 5 * (size_t)k * sizeof(double));
    self->leader_zero = self->coefficients + 5 * k;
    self->follower_zero = self->leader_zero + k;
    self->slope = self->follower_zero + k;
    self->shift = self->slope + k;
    memcpy(self->leader_zero, leader_zero, k * sizeof(double));
    memcpy(self->follower_zero, follower_zero, k * sizeof(double));
    Py_INCREF(task);
    self->coupling_task = task;
    self->reduced_n = m;
    self->n_coupled = k;
    Py_RETURN_NONE;
}

/* kernel.limit_dofs(indices): the box's ConfigurationLimit holds these dofs only (intc);
 * the others are unbounded, as BoxBounds leaves them. */
static PyObject *Kernel_limit_dofs(Kernel *self, PyObject *indices_object) {
    const int nv = self->nv;
    Py_ssize_t count = PyObject_Length(indices_object);
    if (count < 0)
        return NULL;
    const int *indices = ints(indices_object, count, "limited dofs");
    if (indices == NULL)
        return NULL;
    char *limited = PyMem_Calloc(nv + 1, 1);
    if (limited == NULL)
        return PyErr_NoMemory();
    for (Py_ssize_t i = 0; i < count; i++) {
        if (indices[i] < 0 || indices[i] >= nv) {
            PyMem_Free(limited);
            PyErr_SetString(PyExc_ValueError, "a limited dof outside the model");
            return NULL;
        }
        limited[indices[i]] = 1;
    }
    PyMem_Free(self->box_limited);
    self->box_limited = limited;
    Py_RETURN_NONE;
}

static PyMethodDef Kernel_methods[] = {
    {"limit_dofs", (PyCFunction)Kernel_limit_dofs, METH_O,
     "The dofs the box's limit holds (the others unbounded)."},
    {"add_couplings", (PyCFunction)Kernel_add_couplings, METH_VARARGS,
     "Coupled joints, eliminated from the box QP from then on."},
    {"add_palms", (PyCFunction)Kernel_add_palms, METH_VARARGS,
     "The rows of palm pose tasks, written by the kernel from then on."},
    {"bind_step", (PyCFunction)Kernel_bind_step, METH_VARARGS,
     "What step() reads of a controller's tasks."},
    {"step", (PyCFunction)(void (*)(void))Kernel_step, METH_FASTCALL,
     "A control step of one iteration, or None for inputs the caller checks."},
    {"iterate", (PyCFunction)Kernel_iterate, METH_VARARGS,
     "One QP iteration from q: kinematics, solve, and q + x when the step is inside its box."},
    {"kinematics", (PyCFunction)Kernel_kinematics, METH_O,
     "qpos = q, then mj_kinematics and mj_comPos."},
    {"solve", (PyCFunction)Kernel_solve, METH_VARARGS,
     "One weighted IK solve: rows, H, c, box and the box QP (see qpretarget.solvers.kernel)."},
    {NULL, NULL, 0, NULL},
};

static PyTypeObject KernelType = {
    PyVarObject_HEAD_INIT(NULL, 0)
    .tp_name = "qpretarget.solvers._step_kernel.Kernel",
    .tp_basicsize = sizeof(Kernel),
    .tp_dealloc = (destructor)Kernel_dealloc,
    .tp_flags = Py_TPFLAGS_DEFAULT,
    .tp_doc = "The compiled plan of one IKSolver (built by qpretarget.solvers.kernel).",
    .tp_methods = Kernel_methods,
    .tp_init = (initproc)Kernel_init,
    .tp_new = PyType_GenericNew,
};

static PyMethodDef module_methods[] = {
    {"daqp_solve_box", daqp_solve_box, METH_VARARGS,
     "One box QP through DAQP's C API (the check of the struct declarations)."},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {
    PyModuleDef_HEAD_INIT, "_step_kernel",
    "The compiled hot path of a weighted IK solve (see qpretarget.solvers.kernel).", -1,
    module_methods,
};

PyMODINIT_FUNC PyInit__step_kernel(void) {
    if (PyType_Ready(&KernelType) < 0)
        return NULL;
    if (!(name_version = PyUnicode_InternFromString("version"))
        || !(name_bindings = PyUnicode_InternFromString("bindings"))
        || !(name_kernel_parameters = PyUnicode_InternFromString("kernel_parameters"))
        || !(name_target_q = PyUnicode_InternFromString("target_q"))
        || !(name_cost = PyUnicode_InternFromString("cost"))
        || !(name_gain = PyUnicode_InternFromString("gain"))
        || !(name_lm_damping = PyUnicode_InternFromString("lm_damping"))
        || !(name_lower = PyUnicode_InternFromString("lower"))
        || !(name_upper = PyUnicode_InternFromString("upper"))
        || !(name_position = PyUnicode_InternFromString("_position"))
        || !(name_rotation = PyUnicode_InternFromString("_rotation"))
        || !(name_target = PyUnicode_InternFromString("target")))
        return NULL;
    PyObject *m = PyModule_Create(&module);
    if (m == NULL)
        return NULL;
    Py_INCREF(&KernelType);
    if (PyModule_AddObject(m, "Kernel", (PyObject *)&KernelType) < 0) {
        Py_DECREF(&KernelType);
        Py_DECREF(m);
        return NULL;
    }
    PyModule_AddIntConstant(m, "OBJECTIVE", KERNEL_OBJECTIVE);
    PyModule_AddIntConstant(m, "KEPT", KERNEL_KEPT);
    PyModule_AddIntConstant(m, "SOLVED", KERNEL_SOLVED);
    PyModule_AddIntConstant(m, "FAILED", KERNEL_FAILED);
    PyModule_AddIntConstant(m, "NOT_FINITE", KERNEL_NOT_FINITE);
    PyModule_AddObject(m, "PIVOT_TOLERANCE", PyFloat_FromDouble(PIVOT_TOLERANCE));
    PyModule_AddObject(m, "DUAL_TOLERANCE", PyFloat_FromDouble(DUAL_TOLERANCE));
    PyModule_AddIntConstant(m, "GUESS_UPDATES", GUESS_UPDATES);
    PyModule_AddObject(m, "INFINITE_BOUND", PyFloat_FromDouble(INFINITE_BOUND));
    return m;
}
