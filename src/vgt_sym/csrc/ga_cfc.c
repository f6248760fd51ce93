/* ga_cfc.c -- computed force control with gains tuned by a genetic algorithm at every step.
 *
 * Paper section 2.3.3 and Appendix 2, with MODEL.md's settings: all 18 elements of Kp and Kv,
 * `bits` bits each (unsigned binary), stochastic universal sampling on linear ranking, uniform
 * crossover of consecutive parents, bit mutation, elitism. The fitness of a
 * candidate (Kp, Kv) is the Euclidean norm of the *predicted* task-space error of the tool point
 * at the first future sample the gains affect (see ga.py for the choice of horizon).
 *
 * The whole closed loop runs here, compiled into one shared library together with
 * generated/vgt_model.c (vgt_sym.compiled.compile_library(..., extra_sources=(this file,))), so
 * the model functions are plain C calls. ga.py drives it through ctypes.
 *
 * Why C: one step evaluates 930 candidates; a generation (30 fitness evaluations and the
 * operators) costs about 6 us here against about 70 us for a vectorized NumPy GA, so the
 * paper's GA at every 1 ms step runs several times faster than real time on one core.
 *
 * No global state: every buffer belongs to one call, so calls from several threads are safe.
 * All randomness comes from the caller's ga_state (xoshiro256**), so runs are reproducible and a
 * run split into chunks gives bitwise the same result as one call.
 */
#include <math.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

#define GA_ABI_VERSION 1
#define GA_N_GENES 18   /* 9 elements of Kp, then 9 of Kv, each row-major */
#define GA_MAX_BITS 32
#define GA_MAX_WORDS ((GA_N_GENES * GA_MAX_BITS + 63) / 64)
#define GA_MAX_IO 16    /* arguments/results of a generated function we accept */

enum { GA_EULER = 0, GA_SEMI_IMPLICIT = 1, GA_RK4 = 2 };

enum {
    GA_OK = 0,
    GA_ERR_CONFIG = -1,
    GA_ERR_ALLOC = -2,
    GA_ERR_GENERATED = -3, /* the generated code has an unexpected interface */
    GA_ERR_ARGS = -4
};

/* --- the generated model (generated/vgt_model.c, same library) -----------------------------
 * Declared here rather than by including vgt_model.h: compile_library() passes no include path
 * (and generated/ may live anywhere, $VGT_SYM_GENERATED). casadi_int is long long and
 * casadi_real double in that file; ga.py checks both with vgt_model_casadi_*_size() on load. */
typedef long long ga_cint;
typedef int (*ga_casadi_fn)(const double **arg, double **res, ga_cint *iw, double *w, int mem);
typedef int (*ga_work_fn)(ga_cint *sz_arg, ga_cint *sz_res, ga_cint *sz_iw, ga_cint *sz_w);

int vgt_fk(const double **arg, double **res, ga_cint *iw, double *w, int mem);
int vgt_fk_work(ga_cint *, ga_cint *, ga_cint *, ga_cint *);
int vgt_mc(const double **arg, double **res, ga_cint *iw, double *w, int mem);
int vgt_mc_work(ga_cint *, ga_cint *, ga_cint *, ga_cint *);
typedef ga_cint (*ga_n_fn)(void);
typedef const char *(*ga_name_fn)(ga_cint i);
#define GA_DECLARE_STEP(name)                                                                  \
    int name(const double **arg, double **res, ga_cint *iw, double *w, int mem);               \
    int name##_work(ga_cint *, ga_cint *, ga_cint *, ga_cint *);                               \
    ga_cint name##_n_in(void);                                                                 \
    const char *name##_name_in(ga_cint i);
GA_DECLARE_STEP(vgt_cfc_step_euler)
GA_DECLARE_STEP(vgt_cfc_step_semi_implicit)
GA_DECLARE_STEP(vgt_cfc_step_rk4)

/* --- public structures (mirrored by ctypes.Structure in ga.py: keep the field order) -------- */
typedef struct {
    int32_t bits;               /* bits per gene, 1..32 */
    int32_t population;         /* >= 2 */
    int32_t generations;        /* offspring generations after the initial population, >= 0 */
    int32_t integrator;         /* GA_EULER, GA_SEMI_IMPLICIT, GA_RK4 */
    int32_t horizon;            /* H >= 1: fitness at sample k + H */
    int32_t causal;             /* 0: oracle (predict with Fd_k), 1: causal (predict with 0) */
    int32_t shortcut;           /* 1: closed-form predictor where it is exact (see below) */
    int32_t seed_from_previous; /* 1: individual 0 of the initial population = last elite */
    double p_crossover;         /* per pair of parents */
    double p_mutation;          /* per bit */
    double kp_lo, kp_hi, kv_lo, kv_hi;
    double selective_pressure;  /* linear ranking, 1..2 */
} ga_config;

typedef struct {
    uint64_t rng[4];                  /* xoshiro256** state */
    uint64_t prev_elite[GA_MAX_WORDS];
    int32_t has_prev;
    int32_t pad_;
} ga_state;

typedef struct {
    const double *ref;    /* (n, 9) rows (q_d, qd_d, qdd_d) */
    const double *p_task; /* (n, 2) desired tool positions */
    const double *fd;     /* (n, 3) disturbance samples */
    int64_t n;
    double dt;
} ga_problem;

/* --- random numbers: splitmix64 seeding, xoshiro256** (Blackman & Vigna) ------------------ */
static uint64_t splitmix64(uint64_t *s) {
    uint64_t z = (*s += 0x9E3779B97F4A7C15ULL);
    z = (z ^ (z >> 30)) * 0xBF58476D1CE4E5B9ULL;
    z = (z ^ (z >> 27)) * 0x94D049BB133111EBULL;
    return z ^ (z >> 31);
}

static inline uint64_t rotl(uint64_t x, int k) { return (x << k) | (x >> (64 - k)); }

static inline uint64_t rng_next(uint64_t *s) {
    const uint64_t result = rotl(s[1] * 5, 7) * 9;
    const uint64_t t = s[1] << 17;
    s[2] ^= s[0];
    s[3] ^= s[1];
    s[1] ^= s[2];
    s[0] ^= s[3];
    s[2] ^= t;
    s[3] = rotl(s[3], 45);
    return result;
}

/* Uniform in [0, 1) with 53 random bits. */
static inline double rng_uniform(uint64_t *s) { return (double)(rng_next(s) >> 11) * 0x1.0p-53; }

/* Uniform integer in [0, n), n >= 1, without modulo bias (Lemire's method). */
static uint32_t rng_below(uint64_t *s, uint32_t n) {
    uint64_t m = (rng_next(s) >> 32) * (uint64_t)n;
    uint32_t low = (uint32_t)m;
    if (low < n) {
        const uint32_t thresh = (uint32_t)(-n) % n;
        while (low < thresh) {
            m = (rng_next(s) >> 32) * (uint64_t)n;
            low = (uint32_t)m;
        }
    }
    return (uint32_t)(m >> 32);
}

/* CDF of Binomial(n, p), computed in log space (no underflow of (1 - p)^n for long
 * chromosomes), normalized so that cdf[n] is exactly 1. */
static void binomial_cdf(int n, double p, double *cdf) {
    double acc = 0;
    const double lp = log(p), lq = log1p(-p), ln = lgamma(n + 1.0);
    for (int k = 0; k <= n; k++) {
        acc += exp(ln - lgamma(k + 1.0) - lgamma(n - k + 1.0) + k * lp + (n - k) * lq);
        cdf[k] = acc;
    }
    for (int k = 0; k < n; k++) cdf[k] /= acc;
    cdf[n] = 1.0;
}

int ga_abi_version(void) { return GA_ABI_VERSION; }

int ga_state_size(void) { return (int)sizeof(ga_state); }

int ga_config_size(void) { return (int)sizeof(ga_config); }

/* Seed the generator from one 64-bit integer (the xoshiro authors' recommended splitmix64). */
void ga_seed(ga_state *st, uint64_t seed) {
    uint64_t s = seed;
    for (int i = 0; i < 4; i++) st->rng[i] = splitmix64(&s);
    memset(st->prev_elite, 0, sizeof st->prev_elite);
    st->has_prev = 0;
    st->pad_ = 0;
}

/* n raw 64-bit draws (to test the generator's reproducibility from Python). */
void ga_random_u64(ga_state *st, int64_t n, uint64_t *out) {
    for (int64_t i = 0; i < n; i++) out[i] = rng_next(st->rng);
}

/* --- configuration ------------------------------------------------------------------------ */
static int n_words(const ga_config *c) { return (GA_N_GENES * c->bits + 63) / 64; }

static int check_config(const ga_config *c) {
    if (c->bits < 1 || c->bits > GA_MAX_BITS) return GA_ERR_CONFIG;
    if (c->population < 2 || c->population > 1000000) return GA_ERR_CONFIG;
    if (c->generations < 0) return GA_ERR_CONFIG;
    if (c->integrator < GA_EULER || c->integrator > GA_RK4) return GA_ERR_CONFIG;
    if (c->horizon < 1 || c->horizon > 1000) return GA_ERR_CONFIG;
    if (!(c->p_crossover >= 0 && c->p_crossover <= 1)) return GA_ERR_CONFIG;
    if (!(c->p_mutation >= 0 && c->p_mutation <= 1)) return GA_ERR_CONFIG;
    if (!(c->kp_lo <= c->kp_hi) || !(c->kv_lo <= c->kv_hi)) return GA_ERR_CONFIG;
    if (!(c->selective_pressure >= 1 && c->selective_pressure <= 2)) return GA_ERR_CONFIG;
    return GA_OK;
}

/* --- decoding (paper 2.3.3: each gain element an 8-bit binary number between its bounds) ---
 * A chromosome is 18 * bits bits in uint64 words; position b is bit (b % 64) of word b / 64.
 * Gene g is the unsigned integer v in positions g*bits .. g*bits + bits - 1, least significant
 * bit at the lowest position (so decoding is one shift and mask, not a loop over bits; the
 * operators treat every position alike, so the order is immaterial to the GA). ga.py's bit
 * strings list each gene most significant bit first. v maps linearly onto [lo, hi] as
 * lo + (hi - lo) v / (2^bits - 1): all zeros give lo and all ones hi, exactly.
 * Genes 0-8 are Kp[i][j] (g = 3 i + j), genes 9-17 Kv[i][j]; outputs are row-major 3x3. */
static inline uint64_t gene_value(const uint64_t *w, int pos, int bits) {
    const int i = pos >> 6, off = pos & 63;
    uint64_t v = w[i] >> off;
    if (off + bits > 64) v |= w[i + 1] << (64 - off);
    return v & ((1ULL << bits) - 1ULL); /* bits <= 32 */
}

static void decode_words(const ga_config *c, const uint64_t *w, double *kp, double *kv) {
    const uint64_t vmax = (1ULL << c->bits) - 1ULL;
    const double inv = 1.0 / (double)vmax;
    for (int g = 0; g < GA_N_GENES; g++) {
        const uint64_t v = gene_value(w, g * c->bits, c->bits);
        /* lo + (hi - lo) * 1 need not round to hi for every pair of bounds, so the two ends are
         * set explicitly; in between the map is monotone (rounding is monotone). */
        const double lo = g < 9 ? c->kp_lo : c->kv_lo, hi = g < 9 ? c->kp_hi : c->kv_hi;
        const double val = v == 0 ? lo : (v == vmax ? hi : lo + (hi - lo) * ((double)v * inv));
        if (g < 9)
            kp[g] = val;
        else
            kv[g - 9] = val;
    }
}

int ga_decode(const ga_config *c, const uint64_t *words, double *kp, double *kv) {
    if (check_config(c) != GA_OK) return GA_ERR_CONFIG;
    decode_words(c, words, kp, kv);
    return GA_OK;
}

/* --- selection ----------------------------------------------------------------------------
 * Linear ranking for minimization, as MATLAB's GA toolbox `ranking` (Chipperfield et al.): the
 * individuals sorted from worst to best get 2 - SP + 2 (SP - 1) pos / (n - 1), pos = 0 .. n-1,
 * so with SP = 2 the worst gets 0 and the best 2 (weights sum to n). Equal errors share the mean
 * weight of their positions, so clones (frequent late in a run) are treated alike whatever
 * their index. Ranking rather than 1/err keeps the selective pressure fixed while the errors
 * shrink by orders of magnitude along a run. Non-finite errors rank worst. */
int ga_rank_weights(const double *err, int n, double sp, double *w, int32_t *order) {
    if (n < 1 || !(sp >= 1 && sp <= 2)) return GA_ERR_ARGS;
    /* w first holds the sort keys (NaN -> +inf), then, group by group, the weights */
    for (int i = 0; i < n; i++) w[i] = isnan(err[i]) ? INFINITY : err[i];
    /* insertion sort of indices by key, descending (worst first); ties keep index order */
    for (int i = 0; i < n; i++) {
        const double ei = w[i];
        int j = i;
        while (j > 0 && w[order[j - 1]] < ei) {
            order[j] = order[j - 1];
            j--;
        }
        order[j] = i;
    }
    if (n == 1) {
        w[0] = 1.0;
        return GA_OK;
    }
    int a = 0;
    while (a < n) {
        const double ea = w[order[a]];
        int b = a + 1;
        while (b < n && w[order[b]] == ea) b++; /* keys of later groups are not yet written */
        /* positions a .. b-1 share the mean of their linear weights */
        const double pos = 0.5 * (double)(a + b - 1);
        const double wt = 2.0 - sp + 2.0 * (sp - 1.0) * pos / (double)(n - 1);
        for (int i = a; i < b; i++) w[order[i]] = wt;
        a = b;
    }
    return GA_OK;
}

/* Stochastic universal sampling (Baker 1987): nsel equally spaced pointers (u + i) * S / nsel,
 * u in [0, 1), S = sum of weights, over the cumulative weights; one random number per
 * selection round. Individual i is selected floor or ceil of nsel w_i / S times. out[] is in
 * individual order; the GA shuffles it before pairing parents. */
int ga_sus(const double *w, int n, int nsel, double u, int32_t *out) {
    if (n < 1 || nsel < 0 || !(u >= 0 && u < 1)) return GA_ERR_ARGS;
    double total = 0;
    for (int i = 0; i < n; i++) {
        if (!(w[i] >= 0) || !isfinite(w[i])) return GA_ERR_ARGS;
        total += w[i];
    }
    if (!(total > 0)) return GA_ERR_ARGS;
    const double step = total / (double)nsel;
    int i = 0;
    double cum = w[0];
    for (int s = 0; s < nsel; s++) {
        const double p = (u + (double)s) * step;
        while (p >= cum && i < n - 1) cum += w[++i];
        out[s] = i;
    }
    return GA_OK;
}

/* --- calling generated functions ----------------------------------------------------------- */
typedef struct {
    ga_casadi_fn f;
    const double *arg[GA_MAX_IO];
    double *res[GA_MAX_IO];
    ga_cint *iw;
    double *w;
} fnbuf;

static int fnbuf_init(fnbuf *b, ga_casadi_fn f, ga_work_fn work) {
    ga_cint na = 0, nr = 0, niw = 0, nw = 0;
    memset(b, 0, sizeof *b);
    b->f = f;
    if (work(&na, &nr, &niw, &nw) != 0 || na > GA_MAX_IO || nr > GA_MAX_IO) return GA_ERR_GENERATED;
    if (niw > 0 && !(b->iw = malloc((size_t)niw * sizeof *b->iw))) return GA_ERR_ALLOC;
    if (nw > 0 && !(b->w = malloc((size_t)nw * sizeof *b->w))) return GA_ERR_ALLOC;
    return GA_OK;
}

static void fnbuf_free(fnbuf *b) {
    free(b->iw);
    free(b->w);
    b->iw = NULL;
    b->w = NULL;
}

static inline int fnbuf_call(fnbuf *b) { return b->f(b->arg, b->res, b->iw, b->w, 0); }

/* The generated step of each integrator and where each named input sits in its argument list
 * (looked up by name, so a regenerated interface that reorders or adds inputs is caught). RK4
 * integrates the continuous closed loop and also takes the reference at t_k + dt, ref_next. */
enum { IN_X, IN_REF, IN_REF_NEXT, IN_KP, IN_KV, IN_FD, IN_DT, IN_COUNT };
static const char *const IN_NAMES[IN_COUNT] = {"x", "ref", "ref_next", "Kp", "Kv", "Fd", "dt"};

typedef struct {
    ga_casadi_fn f;
    ga_work_fn work;
    ga_n_fn n_in;
    ga_name_fn name_in;
} step_api;

static step_api step_functions(int integrator) {
    step_api a;
    switch (integrator) {
        case GA_SEMI_IMPLICIT:
            a.f = vgt_cfc_step_semi_implicit, a.work = vgt_cfc_step_semi_implicit_work;
            a.n_in = vgt_cfc_step_semi_implicit_n_in;
            a.name_in = vgt_cfc_step_semi_implicit_name_in;
            break;
        case GA_RK4:
            a.f = vgt_cfc_step_rk4, a.work = vgt_cfc_step_rk4_work;
            a.n_in = vgt_cfc_step_rk4_n_in, a.name_in = vgt_cfc_step_rk4_name_in;
            break;
        default:
            a.f = vgt_cfc_step_euler, a.work = vgt_cfc_step_euler_work;
            a.n_in = vgt_cfc_step_euler_n_in, a.name_in = vgt_cfc_step_euler_name_in;
    }
    return a;
}

/* slot[i]: argument index of input IN_NAMES[i], or -1 if the function has none (ref_next
 * outside RK4). Every input the function has must be known, and all but ref_next present. */
static int step_slots(const step_api *a, int *slot) {
    const ga_cint n = a->n_in();
    for (int i = 0; i < IN_COUNT; i++) slot[i] = -1;
    if (n < 1 || n > GA_MAX_IO) return GA_ERR_GENERATED;
    for (ga_cint j = 0; j < n; j++) {
        const char *name = a->name_in(j);
        int found = 0;
        for (int i = 0; i < IN_COUNT && name; i++)
            if (strcmp(name, IN_NAMES[i]) == 0) slot[i] = (int)j, found = 1;
        if (!found) return GA_ERR_GENERATED;
    }
    for (int i = 0; i < IN_COUNT; i++)
        if (i != IN_REF_NEXT && slot[i] < 0) return GA_ERR_GENERATED;
    return GA_OK;
}

/* --- the per-call context ------------------------------------------------------------------ */
typedef struct {
    const ga_config *cfg;
    const ga_problem *prob;
    fnbuf step, fk, mc;
    int slot[IN_COUNT];      /* argument index of each named input of the step function */
    int words;
    uint64_t last_mask;      /* valid bits of the last word */
    double *mut_cdf;         /* CDF of the number of flipped bits, n_bits + 1 values */
    int use_shortcut;
    /* prediction data of the current step */
    const double *xk;
    int64_t k;
    double fd_pred[3];
    double e[3], ed[3];      /* q_d - q, qd_d - qd at step k */
    double base[3];          /* shortcut: q_pred = base + dt^2 (Kp e + Kv ed) */
    double target[2];        /* p_task at k + H (clamped) */
    /* population */
    uint64_t *pop, *off;
    double *err, *err_off, *w;
    int32_t *idx, *order;
} ga_ctx;

/* The closed form holds where the first position the gains affect is q + a dt qd + dt^2 qdd:
 * explicit Euler with H = 2 (a = 2) and semi-implicit Euler with H = 1 (a = 1). */
static int shortcut_applies(const ga_config *c) {
    return (c->integrator == GA_EULER && c->horizon == 2) ||
           (c->integrator == GA_SEMI_IMPLICIT && c->horizon == 1);
}

static void ctx_free(ga_ctx *c) {
    fnbuf_free(&c->step);
    fnbuf_free(&c->fk);
    fnbuf_free(&c->mc);
    free(c->pop);
    free(c->off);
    free(c->err);
    free(c->err_off);
    free(c->w);
    free(c->idx);
    free(c->order);
    free(c->mut_cdf);
}

static int ctx_init(ga_ctx *c, const ga_config *cfg, const ga_problem *prob) {
    memset(c, 0, sizeof *c);
    int rc = check_config(cfg);
    if (rc != GA_OK) return rc;
    c->cfg = cfg;
    c->prob = prob;
    c->words = n_words(cfg);
    const int used = GA_N_GENES * cfg->bits - 64 * (c->words - 1);
    c->last_mask = used == 64 ? ~0ULL : ((1ULL << used) - 1ULL);
    c->use_shortcut = cfg->shortcut && shortcut_applies(cfg);
    if (prob) { /* prob == NULL: the genetic operators only (ga_vary) */
        if (prob->n < 1 || !(prob->dt > 0) || !prob->ref || !prob->p_task || !prob->fd)
            return GA_ERR_ARGS;
        const step_api api = step_functions(cfg->integrator);
        if ((rc = step_slots(&api, c->slot)) ||
            (rc = fnbuf_init(&c->step, api.f, api.work)) ||
            (rc = fnbuf_init(&c->fk, vgt_fk, vgt_fk_work)) ||
            (rc = fnbuf_init(&c->mc, vgt_mc, vgt_mc_work))) {
            ctx_free(c);
            return rc;
        }
    }
    const size_t n = (size_t)cfg->population;
    c->pop = calloc(n * (size_t)c->words, sizeof *c->pop);
    c->off = calloc(n * (size_t)c->words, sizeof *c->off);
    c->err = calloc(n, sizeof *c->err);
    c->err_off = calloc(n, sizeof *c->err_off);
    c->w = calloc(n, sizeof *c->w);
    c->idx = calloc(n, sizeof *c->idx);
    c->order = calloc(n, sizeof *c->order);
    c->mut_cdf = calloc((size_t)GA_N_GENES * cfg->bits + 1, sizeof *c->mut_cdf);
    if (!c->pop || !c->off || !c->err || !c->err_off || !c->w || !c->idx || !c->order ||
        !c->mut_cdf) {
        ctx_free(c);
        return GA_ERR_ALLOC;
    }
    if (cfg->p_mutation > 0 && cfg->p_mutation < 1)
        binomial_cdf(GA_N_GENES * cfg->bits, cfg->p_mutation, c->mut_cdf);
    return GA_OK;
}

static inline int64_t clamp_index(const ga_ctx *c, int64_t i) {
    return i < c->prob->n - 1 ? i : c->prob->n - 1;
}

/* Solve the 3x3 system A y = b (A column-major) by Gaussian elimination with partial pivoting;
 * M(q) is symmetric positive definite, so this is well posed wherever the model is. */
static void solve3(const double *Acm, const double *b, double *y) {
    double a[3][4];
    for (int i = 0; i < 3; i++) {
        for (int j = 0; j < 3; j++) a[i][j] = Acm[i + 3 * j];
        a[i][3] = b[i];
    }
    for (int col = 0; col < 3; col++) {
        int p = col;
        for (int r = col + 1; r < 3; r++)
            if (fabs(a[r][col]) > fabs(a[p][col])) p = r;
        if (p != col)
            for (int j = 0; j < 4; j++) {
                const double t = a[col][j];
                a[col][j] = a[p][j];
                a[p][j] = t;
            }
        for (int r = col + 1; r < 3; r++) {
            const double f = a[r][col] / a[col][col];
            for (int j = col; j < 4; j++) a[r][j] -= f * a[col][j];
        }
    }
    for (int i = 2; i >= 0; i--) {
        double s = a[i][3];
        for (int j = i + 1; j < 3; j++) s -= a[i][j] * y[j];
        y[i] = s / a[i][i];
    }
}

/* Everything of step k that does not depend on the candidate gains. */
static void prepare_step(ga_ctx *c, const double *xk, int64_t k) {
    const ga_config *cfg = c->cfg;
    const ga_problem *pb = c->prob;
    const double *ref = pb->ref + 9 * k;
    c->xk = xk;
    c->k = k;
    for (int i = 0; i < 3; i++) {
        c->fd_pred[i] = cfg->causal ? 0.0 : pb->fd[3 * k + i];
        c->e[i] = ref[i] - xk[i];
        c->ed[i] = ref[3 + i] - xk[3 + i];
    }
    const double *pt = pb->p_task + 2 * clamp_index(c, k + cfg->horizon);
    c->target[0] = pt[0];
    c->target[1] = pt[1];
    if (c->use_shortcut) {
        /* With the controller's model equal to the plant's, M qdd + C = M qdd_ref + C + Fd gives
         * qdd = qdd_ref(K) + M^-1 Fd, and the predicted position is
         * q + a dt qd + dt^2 (qdd_d + M^-1 Fd_pred + Kp e + Kv ed): only M(q_k) is needed, once
         * per step, instead of H generated steps per candidate. */
        const double dt = pb->dt, a = cfg->integrator == GA_EULER ? 2.0 : 1.0;
        double M[9], y[3] = {0, 0, 0};
        if (c->fd_pred[0] != 0 || c->fd_pred[1] != 0 || c->fd_pred[2] != 0) {
            c->mc.arg[0] = xk;
            c->mc.arg[1] = xk + 3;
            c->mc.res[0] = M;
            c->mc.res[1] = NULL; /* C(q, qd) is not needed: generated code skips NULL results */
            fnbuf_call(&c->mc);
            solve3(M, c->fd_pred, y);
        }
        for (int i = 0; i < 3; i++)
            c->base[i] = xk[i] + a * dt * xk[3 + i] + dt * dt * (ref[6 + i] + y[i]);
    }
}

/* Bind the step function's arguments for step k (reference rows clamped to the last sample). */
static void set_step_args(ga_ctx *c, const double *x, int64_t k, const double *kpc,
                          const double *kvc, const double *fd, double *x_next, double *force) {
    fnbuf *s = &c->step;
    const double *ref = c->prob->ref;
    s->arg[c->slot[IN_X]] = x;
    s->arg[c->slot[IN_REF]] = ref + 9 * clamp_index(c, k);
    if (c->slot[IN_REF_NEXT] >= 0) s->arg[c->slot[IN_REF_NEXT]] = ref + 9 * clamp_index(c, k + 1);
    s->arg[c->slot[IN_KP]] = kpc;
    s->arg[c->slot[IN_KV]] = kvc;
    s->arg[c->slot[IN_FD]] = fd;
    s->arg[c->slot[IN_DT]] = &c->prob->dt;
    s->res[0] = x_next;
    s->res[1] = force;
}

static inline void to_colmajor(const double *rm, double *cm) {
    for (int i = 0; i < 3; i++)
        for (int j = 0; j < 3; j++) cm[i + 3 * j] = rm[3 * i + j];
}

/* Fitness of gains (row-major kp, kv) at the prepared step: |fk(q_{k+H})[:2] - p_d(t_{k+H})|.
 * Non-finite predictions (a state that does not assemble) get +inf, the worst rank. */
static double fitness_gains(ga_ctx *c, const double *kp, const double *kv) {
    double q[3], pose[3];
    if (c->use_shortcut) {
        const double dt2 = c->prob->dt * c->prob->dt;
        for (int i = 0; i < 3; i++) {
            double acc = 0;
            for (int j = 0; j < 3; j++) acc += kp[3 * i + j] * c->e[j] + kv[3 * i + j] * c->ed[j];
            q[i] = c->base[i] + dt2 * acc;
        }
    } else {
        /* general path: H generated steps with the same gains and the predicted disturbance */
        double kpc[9], kvc[9], xa[6], xb[6], force[3];
        to_colmajor(kp, kpc);
        to_colmajor(kv, kvc);
        memcpy(xa, c->xk, sizeof xa);
        for (int j = 0; j < c->cfg->horizon; j++) {
            set_step_args(c, xa, c->k + j, kpc, kvc, c->fd_pred, xb, force);
            fnbuf_call(&c->step);
            memcpy(xa, xb, sizeof xa);
        }
        memcpy(q, xa, sizeof q);
    }
    c->fk.arg[0] = q;
    c->fk.res[0] = pose;
    fnbuf_call(&c->fk);
    const double ex = pose[0] - c->target[0], ey = pose[1] - c->target[1];
    const double r = sqrt(ex * ex + ey * ey);
    return isfinite(r) ? r : INFINITY;
}

static double fitness_words(ga_ctx *c, const uint64_t *w) {
    double kp[9], kv[9];
    decode_words(c->cfg, w, kp, kv);
    return fitness_gains(c, kp, kv);
}

/* --- one GA run at the prepared step ------------------------------------------------------- */
static void random_individual(ga_ctx *c, uint64_t *rng, uint64_t *w) {
    for (int i = 0; i < c->words; i++) w[i] = rng_next(rng);
    w[c->words - 1] &= c->last_mask;
}

/* Uniform crossover (paper Appendix 2): each bit of the pair swapped with probability 1/2,
 * i.e. under a fair random mask, 64 bits per draw. */
static void crossover(ga_ctx *c, uint64_t *rng, uint64_t *a, uint64_t *b) {
    for (int i = 0; i < c->words; i++) {
        uint64_t m = rng_next(rng);
        if (i == c->words - 1) m &= c->last_mask;
        const uint64_t d = (a[i] ^ b[i]) & m;
        a[i] ^= d;
        b[i] ^= d;
    }
}

/* Bit mutation: each bit flips independently with probability p_mutation. Drawn exactly so,
 * but cheaply: the number of flips of an individual is Binomial(n_bits, p) (inverse CDF, one
 * uniform) and, given it, the flipped positions are a uniformly random subset of that size.
 * About 9 random numbers per individual at the defaults instead of one per bit (144). */
static void mutate(ga_ctx *c, uint64_t *rng, uint64_t *w) {
    const int nbits = GA_N_GENES * c->cfg->bits, W = c->words;
    if (c->cfg->p_mutation <= 0) return;
    uint64_t mask[GA_MAX_WORDS] = {0};
    if (c->cfg->p_mutation >= 1) {
        for (int i = 0; i < W; i++) w[i] ^= i == W - 1 ? c->last_mask : ~0ULL;
        return;
    }
    const double u = rng_uniform(rng);
    int k = 0;
    while (c->mut_cdf[k] <= u) k++; /* mut_cdf[nbits] == 1 > u ends it */
    /* choose the smaller of the flipped and the kept sets by rejection, so that it never
     * needs more than about 2 draws per chosen position */
    const int pick = k <= nbits / 2 ? k : nbits - k;
    for (int got = 0; got < pick;) {
        const uint32_t b = rng_below(rng, (uint32_t)nbits);
        const uint64_t bit = 1ULL << (b & 63);
        if (mask[b >> 6] & bit) continue;
        mask[b >> 6] |= bit;
        got++;
    }
    if (pick != k)
        for (int i = 0; i < W; i++) mask[i] ^= i == W - 1 ? c->last_mask : ~0ULL;
    for (int i = 0; i < W; i++) w[i] ^= mask[i];
}

/* Crossover of the consecutive pairs (0, 1), (2, 3), ... each with probability p_crossover,
 * then mutation of every individual (an odd last one is only mutated). */
static void vary(ga_ctx *c, uint64_t *rng, uint64_t *pop, int n) {
    const int W = c->words;
    for (int i = 0; i + 1 < n; i += 2)
        if (rng_uniform(rng) < c->cfg->p_crossover)
            crossover(c, rng, pop + (size_t)i * W, pop + (size_t)(i + 1) * W);
    for (int i = 0; i < n; i++) mutate(c, rng, pop + (size_t)i * W);
}

static int argmin(const double *v, int n) {
    int best = 0;
    for (int i = 1; i < n; i++)
        if (v[i] < v[best]) best = i;
    return best;
}

static int argmax(const double *v, int n) {
    int worst = 0;
    for (int i = 1; i < n; i++)
        if (v[i] > v[worst]) worst = i;
    return worst;
}

/* The GA of paper 2.3.3 at one control step. The initial population is random ("without
 * depending on the previous outcomes"), optionally with the last step's elite as individual 0.
 * Each generation: rank -> SUS -> shuffle -> uniform crossover of consecutive pairs with
 * probability p_crossover -> bit mutation -> evaluate -> the elite (best so far) replaces the
 * worst offspring. Writes the elite's gains (row-major), its fitness and, if trace is not NULL,
 * the elite's fitness after each generation (generations + 1 values, the first for the initial
 * population). The elite never gets worse, so trace is non-increasing. */
static void optimize_step(ga_ctx *c, ga_state *st, double *kp, double *kv, double *best,
                          double *trace) {
    const ga_config *cfg = c->cfg;
    const int n = cfg->population, W = c->words;
    uint64_t *rng = st->rng;
    uint64_t elite[GA_MAX_WORDS];
    for (int i = 0; i < n; i++) random_individual(c, rng, c->pop + (size_t)i * W);
    if (cfg->seed_from_previous && st->has_prev) memcpy(c->pop, st->prev_elite, W * sizeof *elite);
    for (int i = 0; i < n; i++) c->err[i] = fitness_words(c, c->pop + (size_t)i * W);
    int ib = argmin(c->err, n);
    memcpy(elite, c->pop + (size_t)ib * W, W * sizeof *elite);
    double elite_err = c->err[ib];
    if (trace) trace[0] = elite_err;

    for (int g = 1; g <= cfg->generations; g++) {
        ga_rank_weights(c->err, n, cfg->selective_pressure, c->w, c->order);
        ga_sus(c->w, n, n, rng_uniform(rng), c->idx);
        /* SUS returns parents grouped by individual; shuffle (Fisher-Yates) so that the
         * consecutive pairs are random, as MATLAB's sus does. */
        for (int i = n - 1; i > 0; i--) {
            const int j = (int)rng_below(rng, (uint32_t)i + 1);
            const int32_t t = c->idx[i];
            c->idx[i] = c->idx[j];
            c->idx[j] = t;
        }
        for (int i = 0; i < n; i++)
            memcpy(c->off + (size_t)i * W, c->pop + (size_t)c->idx[i] * W, W * sizeof *elite);
        vary(c, rng, c->off, n);
        for (int i = 0; i < n; i++) c->err_off[i] = fitness_words(c, c->off + (size_t)i * W);
        const int iw = argmax(c->err_off, n);
        memcpy(c->off + (size_t)iw * W, elite, W * sizeof *elite);
        c->err_off[iw] = elite_err;
        uint64_t *tp = c->pop;
        c->pop = c->off;
        c->off = tp;
        double *te = c->err;
        c->err = c->err_off;
        c->err_off = te;
        ib = argmin(c->err, n);
        if (c->err[ib] < elite_err) {
            memcpy(elite, c->pop + (size_t)ib * W, W * sizeof *elite);
            elite_err = c->err[ib];
        }
        if (trace) trace[g] = elite_err;
    }
    decode_words(cfg, elite, kp, kv);
    *best = elite_err;
    memset(st->prev_elite, 0, sizeof st->prev_elite);
    memcpy(st->prev_elite, elite, W * sizeof *elite);
    st->has_prev = 1;
}

/* --- entry points -------------------------------------------------------------------------- */

/* The variation operators of one generation on n chromosomes (n rows of n_words(cfg) words),
 * in place: exactly the code the GA runs, exported to test the operators' statistics. */
int ga_vary(const ga_config *cfg, ga_state *st, int n, uint64_t *words) {
    ga_ctx c;
    int rc = ctx_init(&c, cfg, NULL);
    if (rc != GA_OK) return rc;
    vary(&c, st->rng, words, n);
    ctx_free(&c);
    return GA_OK;
}

/* Fitness of n candidate gain sets (kp, kv: (n, 3, 3) row-major) at state xk and step k. */
int ga_eval_gains(const ga_config *cfg, const ga_problem *prob, const double *xk, int64_t k,
                  int n, const double *kp, const double *kv, double *out) {
    ga_ctx c;
    int rc = ctx_init(&c, cfg, prob);
    if (rc != GA_OK) return rc;
    if (k < 0 || k >= prob->n) {
        ctx_free(&c);
        return GA_ERR_ARGS;
    }
    prepare_step(&c, xk, k);
    for (int i = 0; i < n; i++) out[i] = fitness_gains(&c, kp + 9 * i, kv + 9 * i);
    ctx_free(&c);
    return GA_OK;
}

/* One GA at state xk and step k (the debug entry point): the elite's gains, fitness and the
 * per-generation trace (generations + 1 values). Advances st like a control step does. */
int ga_optimize(const ga_config *cfg, const ga_problem *prob, ga_state *st, const double *xk,
                int64_t k, double *kp, double *kv, double *best, double *trace) {
    ga_ctx c;
    int rc = ctx_init(&c, cfg, prob);
    if (rc != GA_OK) return rc;
    if (k < 0 || k >= prob->n) {
        ctx_free(&c);
        return GA_ERR_ARGS;
    }
    prepare_step(&c, xk, k);
    optimize_step(&c, st, kp, kv, best, trace);
    ctx_free(&c);
    return GA_OK;
}

/* The closed loop for steps k0 <= k < k1 (paper Fig. 3 with the GA of 2.3.3): at each step the
 * GA chooses (Kp, Kv) from the state x[k]; the true plant is then advanced with those gains and
 * the real disturbance fd[k] by the generated step of the chosen integrator. x is (n, 6) and
 * x[k0] must hold the state at step k0; x[k+1] is written for k + 1 < n. F, kp, kv, fitness
 * receive row k (forces of Eq. 20, gains row-major, elite fitness). Returns 0, a negative error
 * code, or k + 1 if the state after step k is not finite (the run stops there). */
int ga_cfc_run(const ga_config *cfg, const ga_problem *prob, ga_state *st, int64_t k0, int64_t k1,
               double *x, double *F, double *kp, double *kv, double *fitness) {
    ga_ctx c;
    int rc = ctx_init(&c, cfg, prob);
    if (rc != GA_OK) return rc;
    if (k0 < 0 || k1 > prob->n || k0 > k1) {
        ctx_free(&c);
        return GA_ERR_ARGS;
    }
    for (int64_t k = k0; k < k1; k++) {
        double *xk = x + 6 * k, xn[6], kpc[9], kvc[9];
        prepare_step(&c, xk, k);
        optimize_step(&c, st, kp + 9 * k, kv + 9 * k, fitness + k, NULL);
        to_colmajor(kp + 9 * k, kpc);
        to_colmajor(kv + 9 * k, kvc);
        set_step_args(&c, xk, k, kpc, kvc, prob->fd + 3 * k, xn, F + 3 * k);
        fnbuf_call(&c.step);
        int finite = 1;
        for (int i = 0; i < 6; i++) finite &= isfinite(xn[i]) != 0;
        if (k + 1 < prob->n) memcpy(x + 6 * (k + 1), xn, sizeof xn);
        if (!finite) {
            ctx_free(&c);
            return (int)(k + 1 > 0x7FFFFFFF ? 0x7FFFFFFF : k + 1);
        }
    }
    ctx_free(&c);
    return GA_OK;
}
