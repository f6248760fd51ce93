/* ga_cfc.c -- computed force control with gains tuned by a genetic algorithm at every step.
 *
 * Paper section 2.3.3 and Appendix 2, with docs/conventions.md's settings: all 18 elements of Kp and Kv,
 * `bits` bits each (unsigned binary), stochastic universal sampling on linear ranking, uniform
 * crossover of consecutive parents, bit mutation, elitism. The fitness of a candidate
 * (Kp, Kv) is the Euclidean norm of the *predicted* task-space error of the tool point at the
 * first future sample the gains affect (see ga.py for the choice of horizon); with the objective
 * GA_POSE (task+orientation) the orientation error, weighed by a length, joins it.
 *
 * This file holds only what CasADi cannot express: the random numbers, the selection, the
 * crossover and mutation, and the loop. Every piece of model and control arithmetic is a
 * generated function of generated/vgt_model.c (compiled into the same shared library,
 * vgt_sym.compiled.compile_library(..., extra_sources=(this file,), include_dirs=(generated/,
 * csrc/))): the plant's step vgt_cfc_step_<integrator> and the closed-form prediction
 * vgt_ga_free_<integrator> (passed by address in ga_problem, so no integrator is named here),
 * and the candidates' fitness vgt_ga_fitness / vgt_ga_task_error, or with GA_POSE
 * vgt_ga_fitness_pose / vgt_ga_pose_error (declared by vgt_model.h).
 * Every generated function's inputs and outputs are looked up by name, so a regenerated
 * interface that reorders them is caught (GA_ERR_GENERATED) rather than misread.
 *
 * Why C: one step evaluates 930 candidates; a generation (30 fitness evaluations and the
 * operators) costs about 6 us here against about 70 us for a vectorized NumPy GA, so the
 * paper's GA at every 1 ms step runs several times faster than real time on one core.
 *
 * No global state: every buffer belongs to one call, so calls from several threads are safe.
 * All randomness comes from the caller's ga_state (xoshiro256**), so runs are reproducible and a
 * run split into chunks gives bitwise the same result as one call.
 */
#include "ga_cfc.h"

#include <math.h>
#include <stddef.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

#define GA_MAX_IO 32 /* argument/result slots (sz_arg, sz_res) of a generated function we accept */

_Static_assert(sizeof(casadi_real) == sizeof(double), "casadi_real must be double");

/* --- the layout table (read by ga.py at load) --------------------------------------------- */
#define GA_KIND(x)                                                                              \
    _Generic((x), int32_t: 'i', int64_t: 'q', uint64_t: 'Q', double: 'd', ga_function: 's',    \
             default: 'p')

typedef struct {
    const char *structure, *field;
    int64_t offset, size, count;
    int32_t kind;
} ga_field_info;

#define GA_INFO(S, name, n, elem)                                                               \
    {#S, #name, (int64_t)offsetof(S, name), (int64_t)sizeof(((S *)0)->name), n, GA_KIND(elem)},
#define GA_WHOLE(S) {#S, "", 0, (int64_t)sizeof(S), 1, 's'},
#define FN_F(type, name) GA_INFO(ga_function, name, 1, ((ga_function *)0)->name)
#define FN_A(type, name, n) GA_INFO(ga_function, name, n, ((ga_function *)0)->name[0])
#define CFG_F(type, name) GA_INFO(ga_config, name, 1, ((ga_config *)0)->name)
#define CFG_A(type, name, n) GA_INFO(ga_config, name, n, ((ga_config *)0)->name[0])
#define ST_F(type, name) GA_INFO(ga_state, name, 1, ((ga_state *)0)->name)
#define ST_A(type, name, n) GA_INFO(ga_state, name, n, ((ga_state *)0)->name[0])
#define PB_F(type, name) GA_INFO(ga_problem, name, 1, ((ga_problem *)0)->name)
#define PB_A(type, name, n) GA_INFO(ga_problem, name, n, ((ga_problem *)0)->name[0])

static const ga_field_info LAYOUT[] = {
    GA_WHOLE(ga_function) GA_FUNCTION_FIELDS(FN_F, FN_A)
    GA_WHOLE(ga_config) GA_CONFIG_FIELDS(CFG_F, CFG_A)
    GA_WHOLE(ga_state) GA_STATE_FIELDS(ST_F, ST_A)
    GA_WHOLE(ga_problem) GA_PROBLEM_FIELDS(PB_F, PB_A)
};

int ga_layout_count(void) { return (int)(sizeof LAYOUT / sizeof LAYOUT[0]); }

int ga_layout_entry(int i, const char **structure, const char **field, int64_t *offset,
                    int64_t *size, int64_t *count, int32_t *kind) {
    if (i < 0 || i >= ga_layout_count()) return GA_ERR_ARGS;
    *structure = LAYOUT[i].structure;
    *field = LAYOUT[i].field;
    *offset = LAYOUT[i].offset;
    *size = LAYOUT[i].size;
    *count = LAYOUT[i].count;
    *kind = LAYOUT[i].kind;
    return GA_OK;
}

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

/* --- configuration ------------------------------------------------------------------------ */
static int n_words(const ga_config *c) { return (GA_N_GENES * c->bits + 63) / 64; }

/* The same ranges as ga.py's GAConfig (which checks them first): a backstop that says which
 * setting is wrong. */
const char *ga_config_error(const ga_config *c) {
    if (c->bits < 1 || c->bits > GA_MAX_BITS) return "bits must lie in [1, 32]";
    if (c->population < 2 || c->population > 1000000) return "population must lie in [2, 1000000]";
    if (c->generations < 0 || c->generations > 1000000)
        return "generations must lie in [0, 1000000]";
    if (c->horizon < 1 || c->horizon > 1000) return "horizon must lie in [1, 1000]";
    if (!(c->p_crossover >= 0 && c->p_crossover <= 1)) return "p_crossover must lie in [0, 1]";
    if (!(c->p_mutation >= 0 && c->p_mutation <= 1)) return "p_mutation must lie in [0, 1]";
    if (!(c->kp_lo <= c->kp_hi)) return "kp_bounds must be finite with lo <= hi";
    if (!(c->kv_lo <= c->kv_hi)) return "kv_bounds must be finite with lo <= hi";
    if (!(c->selective_pressure >= 1 && c->selective_pressure <= 2))
        return "selective_pressure must lie in [1, 2]";
    if (c->objective != GA_TASK && c->objective != GA_POSE)
        return "objective must be 0 (task) or 1 (task+orientation)";
    if (c->objective == GA_POSE) {
        if (!(c->orientation_length >= 0 && isfinite(c->orientation_length)))
            return "orientation_length must be finite and >= 0";
        if (!(c->orientation_band >= 0 && isfinite(c->orientation_band)))
            return "orientation_band must be finite and >= 0";
    }
    return NULL;
}

static int check_config(const ga_config *c) { return ga_config_error(c) ? GA_ERR_CONFIG : GA_OK; }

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


/* --- decoding (paper 2.3.3: each gain element an 8-bit binary number between its bounds) ---
 * A chromosome is 18 * bits bits in uint64 words; position b is bit (b % 64) of word b / 64.
 * Gene g is the unsigned integer v in positions g*bits .. g*bits + bits - 1, least significant
 * bit at the lowest position (so decoding is one shift and mask, not a loop over bits; the
 * operators treat every position alike, so the order is immaterial to the GA). ga.py's bit
 * strings list each gene most significant bit first. v maps linearly onto [lo, hi] as
 * lo + (hi - lo) v / (2^bits - 1): all zeros give lo and all ones hi, exactly.
 * Genes 0-8 are Kp[i][j] (g = 3 i + j), genes 9-17 Kv[i][j]. */
static inline uint64_t gene_value(const uint64_t *w, int pos, int bits) {
    const int i = pos >> 6, off = pos & 63;
    uint64_t v = w[i] >> off;
    if (off + bits > 64) v |= w[i + 1] << (64 - off);
    return v & ((1ULL << bits) - 1ULL); /* bits <= 32 */
}

/* The gains of a chromosome in gene order: G[0..8] = Kp row-major, G[9..17] = Kv row-major
 * (the layout of vgt_ga_fitness's KT = [Kp^T Kv^T] and of ga.py's (3, 3) arrays). */
static void decode_words(const ga_config *c, const uint64_t *w, double *G) {
    const uint64_t vmax = (1ULL << c->bits) - 1ULL;
    const double inv = 1.0 / (double)vmax;
    for (int g = 0; g < GA_N_GENES; g++) {
        const uint64_t v = gene_value(w, g * c->bits, c->bits);
        /* lo + (hi - lo) * 1 need not round to hi for every pair of bounds, so the two ends are
         * set explicitly; in between the map is monotone (rounding is monotone). */
        const double lo = g < 9 ? c->kp_lo : c->kv_lo, hi = g < 9 ? c->kp_hi : c->kv_hi;
        G[g] = v == 0 ? lo : (v == vmax ? hi : lo + (hi - lo) * ((double)v * inv));
    }
}

/* Row-major gains G (Kp, Kv) -> column-major Kp, Kv (the generated steps' layout). */
static void to_colmajor(const double *G, double *Kcm) {
    for (int m = 0; m < 2; m++)
        for (int i = 0; i < 3; i++)
            for (int j = 0; j < 3; j++) Kcm[9 * m + i + 3 * j] = G[9 * m + 3 * i + j];
}

int ga_decode(const ga_config *c, const uint64_t *words, double *kp, double *kv) {
    double G[18];
    if (check_config(c) != GA_OK) return GA_ERR_CONFIG;
    decode_words(c, words, G);
    memcpy(kp, G, 9 * sizeof *G);
    memcpy(kv, G + 9, 9 * sizeof *G);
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
    ga_eval_fn f;
    const double *arg[GA_MAX_IO];
    double *res[GA_MAX_IO];
    casadi_int *iw;
    double *w;
} fnbuf;

/* A generated function of this library by its name (its companions follow CasADi's naming). */
#define GA_GENERATED(name)                                                                      \
    ((ga_function){name, name##_work, name##_n_in, name##_name_in, name##_n_out, name##_name_out})

/* Where each of `count` named inputs (or outputs) sits: slot[i] is the index of names[i], -1 if
 * absent. Every one the function has must be known, and all present but those whose bit
 * (1 << i) is set in the mask `optional`. */
static int find_slots(ga_count_fn n_fn, ga_name_fn name_fn, const char *const *names, int count,
                      unsigned optional, int *slot) {
    const casadi_int n = n_fn();
    for (int i = 0; i < count; i++) slot[i] = -1;
    if (n < 1 || n > GA_MAX_IO) return GA_ERR_GENERATED;
    for (casadi_int j = 0; j < n; j++) {
        const char *name = name_fn(j);
        int found = 0;
        for (int i = 0; i < count && name; i++)
            if (strcmp(name, names[i]) == 0) slot[i] = (int)j, found = 1;
        if (!found) return GA_ERR_GENERATED;
    }
    for (int i = 0; i < count; i++)
        if (!(optional >> i & 1u) && slot[i] < 0) return GA_ERR_GENERATED;
    return GA_OK;
}

/* Bind a generated function: work buffers, and the slots of its named inputs and outputs. */
static int fnbuf_init(fnbuf *b, const ga_function *fn, const char *const *in, int n_in,
                      unsigned optional_in, int *in_slot, const char *const *out, int n_out,
                      int *out_slot) {
    casadi_int na = 0, nr = 0, niw = 0, nw = 0;
    memset(b, 0, sizeof *b);
    if (!fn->eval || !fn->work || !fn->n_in || !fn->name_in || !fn->n_out || !fn->name_out)
        return GA_ERR_GENERATED;
    b->f = fn->eval;
    int rc = find_slots(fn->n_in, fn->name_in, in, n_in, optional_in, in_slot);
    if (rc == GA_OK) rc = find_slots(fn->n_out, fn->name_out, out, n_out, 0, out_slot);
    if (rc != GA_OK) return rc;
    if (fn->work(&na, &nr, &niw, &nw) != 0 || na > GA_MAX_IO || nr > GA_MAX_IO)
        return GA_ERR_GENERATED;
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

/* The named inputs and outputs of each generated function this file calls. The plant's step
 * takes ref_next (the reference at t_k + dt) only with RK4. */
enum { ST_X, ST_REF, ST_REF_NEXT, ST_KP, ST_KV, ST_FD, ST_DT, ST_N };
static const char *const STEP_IN[ST_N] = {"x", "ref", "ref_next", "Kp", "Kv", "Fd", "dt"};
enum { ST_X_NEXT, ST_F, ST_NOUT };
static const char *const STEP_OUT[ST_NOUT] = {"x_next", "F"};
enum { FR_X, FR_REF, FR_FD, FR_DT, FR_N };
static const char *const FREE_IN[FR_N] = {"x", "ref", "Fd", "dt"};
enum { FR_BASE, FR_E, FR_ED, FR_DT2, FR_NOUT };
static const char *const FREE_OUT[FR_NOUT] = {"base", "e", "ed", "dt2"};
/* "length" and "band" (the orientation's weight and tolerance) only in the GA_POSE functions
 * vgt_ga_fitness_pose and vgt_ga_pose_error, whose target is (x_d, y_d, theta_d) rather than
 * (x_d, y_d). Both or neither: "band" is checked after binding. */
enum { FI_KT, FI_BASE, FI_E, FI_ED, FI_DT2, FI_TARGET, FI_LENGTH, FI_BAND, FI_N };
static const char *const FIT_IN[FI_N] = {"KT",  "base",   "e",      "ed",
                                         "dt2", "target", "length", "band"};
enum { TE_Q, TE_TARGET, TE_LENGTH, TE_BAND, TE_N };
static const char *const TASK_IN[TE_N] = {"q", "target", "length", "band"};
#define POSE_INPUTS(P) (1u << P##_LENGTH | 1u << P##_BAND) /* optional in find_slots */
static const char *const ERROR_OUT[1] = {"error"};

/* --- the per-call context ------------------------------------------------------------------ */
typedef struct {
    const ga_config *cfg;
    const ga_problem *prob;
    fnbuf step, free_resp, fit, task;
    int step_in[ST_N], step_out[ST_NOUT], free_in[FR_N], free_out[FR_NOUT], fit_in[FI_N],
        task_in[TE_N], error_out[1];
    int words;
    uint64_t last_mask; /* valid bits of the last word */
    double *mut_cdf;    /* CDF of the number of flipped bits, n_bits + 1 values */
    int use_shortcut;
    /* prediction data of the current step (the generated functions' bound inputs) */
    const double *xk;
    int64_t k;
    double fd_pred[3];
    double base[3], e[3], ed[3], dt2; /* vgt_ga_free_<integrator>: q_pred = base + dt2 (...) */
    double target[3];            /* p_task (and with GA_POSE theta_task) at k + H (clamped) */
    double error;                /* the fitness functions' result */
    /* population */
    uint64_t *pop, *off;
    double *err, *err_off, *w;
    int32_t *idx, *order;
} ga_ctx;

static void ctx_free(ga_ctx *c) {
    fnbuf_free(&c->step);
    fnbuf_free(&c->free_resp);
    fnbuf_free(&c->fit);
    fnbuf_free(&c->task);
    free(c->pop);
    free(c->off);
    free(c->err);
    free(c->err_off);
    free(c->w);
    free(c->idx);
    free(c->order);
    free(c->mut_cdf);
}

/* Bind the generated functions; the inputs that stay the same for a whole call point into the
 * context once here. */
static int bind_functions(ga_ctx *c) {
    const ga_problem *pb = c->prob;
    const int pose = c->cfg->objective == GA_POSE;
    const ga_function fit = pose ? GA_GENERATED(vgt_ga_fitness_pose)
                                 : GA_GENERATED(vgt_ga_fitness),
                      task = pose ? GA_GENERATED(vgt_ga_pose_error)
                                  : GA_GENERATED(vgt_ga_task_error);
    int rc;
    if ((rc = fnbuf_init(&c->step, &pb->step, STEP_IN, ST_N, 1u << ST_REF_NEXT, c->step_in,
                         STEP_OUT, ST_NOUT, c->step_out)) ||
        (rc = fnbuf_init(&c->task, &task, TASK_IN, TE_N, POSE_INPUTS(TE), c->task_in, ERROR_OUT,
                         1, c->error_out)))
        return rc;
    /* the pose functions must take the length and the band, the task ones neither */
    if ((c->task_in[TE_LENGTH] >= 0) != pose || (c->task_in[TE_BAND] >= 0) != pose)
        return GA_ERR_GENERATED;
    if (pose) {
        c->task.arg[c->task_in[TE_LENGTH]] = &c->cfg->orientation_length;
        c->task.arg[c->task_in[TE_BAND]] = &c->cfg->orientation_band;
    }
    c->task.arg[c->task_in[TE_TARGET]] = c->target;
    c->task.res[c->error_out[0]] = &c->error;
    c->step.arg[c->step_in[ST_DT]] = &pb->dt;
    if (!c->use_shortcut) return GA_OK;
    if ((rc = fnbuf_init(&c->free_resp, &pb->free_response, FREE_IN, FR_N, 0, c->free_in,
                         FREE_OUT, FR_NOUT, c->free_out)) ||
        (rc = fnbuf_init(&c->fit, &fit, FIT_IN, FI_N, POSE_INPUTS(FI), c->fit_in, ERROR_OUT, 1,
                         c->error_out)))
        return rc;
    if ((c->fit_in[FI_LENGTH] >= 0) != pose || (c->fit_in[FI_BAND] >= 0) != pose)
        return GA_ERR_GENERATED;
    if (pose) {
        c->fit.arg[c->fit_in[FI_LENGTH]] = &c->cfg->orientation_length;
        c->fit.arg[c->fit_in[FI_BAND]] = &c->cfg->orientation_band;
    }
    c->free_resp.arg[c->free_in[FR_FD]] = c->fd_pred;
    c->free_resp.arg[c->free_in[FR_DT]] = &pb->dt;
    c->free_resp.res[c->free_out[FR_BASE]] = c->base;
    c->free_resp.res[c->free_out[FR_E]] = c->e;
    c->free_resp.res[c->free_out[FR_ED]] = c->ed;
    c->free_resp.res[c->free_out[FR_DT2]] = &c->dt2;
    c->fit.arg[c->fit_in[FI_BASE]] = c->base;
    c->fit.arg[c->fit_in[FI_E]] = c->e;
    c->fit.arg[c->fit_in[FI_ED]] = c->ed;
    c->fit.arg[c->fit_in[FI_DT2]] = &c->dt2;
    c->fit.arg[c->fit_in[FI_TARGET]] = c->target;
    c->fit.res[c->error_out[0]] = &c->error;
    return GA_OK;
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
    if (prob) { /* prob == NULL: the genetic operators only (ga_vary) */
        if (prob->n < 1 || !(prob->dt > 0) || !prob->ref || !prob->p_task || !prob->fd ||
            (cfg->objective == GA_POSE && !prob->theta_task))
            return GA_ERR_ARGS;
        /* the closed form exists for the horizon the caller checked (ga.py) */
        c->use_shortcut = cfg->shortcut && prob->free_response.eval != NULL;
        if ((rc = bind_functions(c)) != GA_OK) {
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

/* Everything of step k that does not depend on the candidate gains: the predicted disturbance,
 * the target and, for the closed form, vgt_ga_free_<integrator> (once per step). */
static void prepare_step(ga_ctx *c, const double *xk, int64_t k) {
    const ga_config *cfg = c->cfg;
    const ga_problem *pb = c->prob;
    c->xk = xk;
    c->k = k;
    for (int i = 0; i < 3; i++) c->fd_pred[i] = cfg->causal ? 0.0 : pb->fd[3 * k + i];
    const double *pt = pb->p_task + 2 * clamp_index(c, k + cfg->horizon);
    c->target[0] = pt[0];
    c->target[1] = pt[1];
    c->target[2] = cfg->objective == GA_POSE ? pb->theta_task[clamp_index(c, k + cfg->horizon)]
                                             : 0.0;
    if (c->use_shortcut) {
        c->free_resp.arg[c->free_in[FR_X]] = xk;
        c->free_resp.arg[c->free_in[FR_REF]] = pb->ref + 9 * k;
        fnbuf_call(&c->free_resp);
    }
}

/* Bind the step function's arguments for step k (reference rows clamped to the last sample);
 * Kcm: column-major Kp, then Kv. */
static void set_step_args(ga_ctx *c, const double *x, int64_t k, const double *Kcm,
                          const double *fd, double *x_next, double *force) {
    fnbuf *s = &c->step;
    const double *ref = c->prob->ref;
    s->arg[c->step_in[ST_X]] = x;
    s->arg[c->step_in[ST_REF]] = ref + 9 * clamp_index(c, k);
    if (c->step_in[ST_REF_NEXT] >= 0)
        s->arg[c->step_in[ST_REF_NEXT]] = ref + 9 * clamp_index(c, k + 1);
    s->arg[c->step_in[ST_KP]] = Kcm;
    s->arg[c->step_in[ST_KV]] = Kcm + 9;
    s->arg[c->step_in[ST_FD]] = fd;
    s->res[c->step_out[ST_X_NEXT]] = x_next;
    s->res[c->step_out[ST_F]] = force;
}

/* Fitness of the gains G (row-major Kp, then Kv) at the prepared step:
 * |fk(q_{k+H})[:2] - p_d(t_{k+H})|, by the closed form (vgt_ga_fitness) or by H generated steps
 * with the same gains and the predicted disturbance (then vgt_ga_task_error); with GA_POSE
 * |...| + L max(|theta_{k+H} - theta_d| - band, 0) by their _pose counterparts. Non-finite
 * predictions (a state that does not assemble) get +inf, the worst rank. */
static double fitness_gains(ga_ctx *c, const double *G) {
    if (c->use_shortcut) {
        c->fit.arg[c->fit_in[FI_KT]] = G;
        fnbuf_call(&c->fit);
    } else {
        double Kcm[18], xa[6], xb[6], force[3];
        to_colmajor(G, Kcm);
        memcpy(xa, c->xk, sizeof xa);
        for (int j = 0; j < c->cfg->horizon; j++) {
            set_step_args(c, xa, c->k + j, Kcm, c->fd_pred, xb, force);
            fnbuf_call(&c->step);
            memcpy(xa, xb, sizeof xa);
        }
        c->task.arg[c->task_in[TE_Q]] = xa;
        fnbuf_call(&c->task);
    }
    return isfinite(c->error) ? c->error : INFINITY;
}

static double fitness_words(ga_ctx *c, const uint64_t *w) {
    double G[18];
    decode_words(c->cfg, w, G);
    return fitness_gains(c, G);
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


/* The fitness of n chromosomes (consecutive rows of c->words words). */
static void evaluate(ga_ctx *c, const uint64_t *pop, int n, double *err) {
    for (int i = 0; i < n; i++) err[i] = fitness_words(c, pop + (size_t)i * c->words);
}

/* The GA of paper 2.3.3 at one control step. The initial population is random ("without
 * depending on the previous outcomes"), optionally with the last step's elite as individual 0.
 * Each generation: rank -> SUS -> shuffle -> uniform crossover of consecutive pairs with
 * probability p_crossover -> bit mutation -> evaluate -> the elite (best so far) replaces the
 * worst offspring. Writes the elite's gains G (row-major Kp, Kv), its fitness and, if
 * trace is not NULL, the elite's fitness after each generation (generations + 1 values, the
 * first for the initial population). The elite never gets worse, so trace is non-increasing. */
static void optimize_step(ga_ctx *c, ga_state *st, double *G, double *best, double *trace) {
    const ga_config *cfg = c->cfg;
    const int n = cfg->population, W = c->words;
    uint64_t *rng = st->rng;
    uint64_t elite[GA_MAX_WORDS];
    for (int i = 0; i < n; i++) random_individual(c, rng, c->pop + (size_t)i * W);
    if (cfg->seed_from_previous && st->has_prev) memcpy(c->pop, st->prev_elite, W * sizeof *elite);
    evaluate(c, c->pop, n, c->err);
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
        evaluate(c, c->off, n, c->err_off);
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
    decode_words(cfg, elite, G);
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
    for (int i = 0; i < n; i++) {
        double G[18];
        memcpy(G, kp + 9 * i, 9 * sizeof *G);
        memcpy(G + 9, kv + 9 * i, 9 * sizeof *G);
        out[i] = fitness_gains(&c, G);
    }
    ctx_free(&c);
    return GA_OK;
}

/* One GA at state xk and step k (the debug entry point): the elite's gains (row-major), fitness
 * and the per-generation trace (generations + 1 values). Advances st like a control step does. */
int ga_optimize(const ga_config *cfg, const ga_problem *prob, ga_state *st, const double *xk,
                int64_t k, double *kp, double *kv, double *best, double *trace) {
    ga_ctx c;
    double G[18];
    int rc = ctx_init(&c, cfg, prob);
    if (rc != GA_OK) return rc;
    if (k < 0 || k >= prob->n) {
        ctx_free(&c);
        return GA_ERR_ARGS;
    }
    prepare_step(&c, xk, k);
    optimize_step(&c, st, G, best, trace);
    memcpy(kp, G, 9 * sizeof *G);
    memcpy(kv, G + 9, 9 * sizeof *G);
    ctx_free(&c);
    return GA_OK;
}

/* The closed loop for steps k0 <= k < k1 (paper Fig. 3 with the GA of 2.3.3): at each step the
 * GA chooses (Kp, Kv) from the state x[k]; the plant is then advanced with those gains and the
 * real disturbance fd[k] by the generated step. x is (n, 6) and x[k0] must hold the state at
 * step k0; x[k+1] is written for k + 1 < n. F, kp, kv, fitness receive row k (forces of Eq. 20,
 * gains row-major, elite fitness). Returns 0, a negative error code, or k + 1 if the state after
 * step k is not finite (the run stops there). */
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
        double *xk = x + 6 * k, xn[6], G[18], Kcm[18];
        prepare_step(&c, xk, k);
        optimize_step(&c, st, G, fitness + k, NULL);
        memcpy(kp + 9 * k, G, 9 * sizeof *G);
        memcpy(kv + 9 * k, G + 9, 9 * sizeof *G);
        to_colmajor(G, Kcm);
        set_step_args(&c, xk, k, Kcm, prob->fd + 3 * k, xn, F + 3 * k);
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
