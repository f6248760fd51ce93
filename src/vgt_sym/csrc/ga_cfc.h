/* ga_cfc.h -- the interface of ga_cfc.c: its data layouts, error codes and entry points.
 *
 * The one definition of the structures vgt_sym/ga.py passes through ctypes. Each structure is
 * written once, as a field list (an X-macro), from which both the C struct and a layout table
 * are made; ga.py reads the table at load (ga_layout_count / ga_layout_entry: every field's name,
 * offset, size, count and kind) and refuses a library whose layout differs from its ctypes
 * Structures in any field (a reordered, resized or retyped field included).
 *
 * Compiled with generated/ on the include path: the generated functions' prototypes come from
 * the generated vgt_model.h, not from copies here.
 */
#ifndef VGT_SYM_GA_CFC_H
#define VGT_SYM_GA_CFC_H

#include <stdint.h>

#include "vgt_model.h"

#define GA_ABI_VERSION 3
#define GA_N_GENES 18 /* 9 elements of Kp, then 9 of Kv, each row-major */
#define GA_MAX_BITS 32
#define GA_MAX_WORDS ((GA_N_GENES * GA_MAX_BITS + 63) / 64)

/* The fitness of a candidate (ga_config.objective). */
enum { GA_TASK = 0, GA_POSE = 1 };

enum {
    GA_OK = 0,
    GA_ERR_CONFIG = -1,    /* ga_config_error() names the setting */
    GA_ERR_ALLOC = -2,
    GA_ERR_GENERATED = -3, /* a generated function has an unexpected interface */
    GA_ERR_ARGS = -4
};

/* A generated CasADi function, passed by address from Python (so this file names no
 * integrator: the plant's step is whichever vgt_cfc_step_<name> the caller chose). */
typedef int (*ga_eval_fn)(const casadi_real **arg, casadi_real **res, casadi_int *iw,
                          casadi_real *w, int mem);
typedef int (*ga_work_fn)(casadi_int *sz_arg, casadi_int *sz_res, casadi_int *sz_iw,
                          casadi_int *sz_w);
typedef casadi_int (*ga_count_fn)(void);
typedef const char *(*ga_name_fn)(casadi_int i);

/* Field lists: FIELD(type, name) or ARRAY(type, name, count), in memory order. */
#define GA_FUNCTION_FIELDS(FIELD, ARRAY)                                                        \
    FIELD(ga_eval_fn, eval) /* NULL: no such function */                                       \
    FIELD(ga_work_fn, work)                                                                    \
    FIELD(ga_count_fn, n_in)                                                                   \
    FIELD(ga_name_fn, name_in)                                                                 \
    FIELD(ga_count_fn, n_out)                                                                  \
    FIELD(ga_name_fn, name_out)

#define GA_CONFIG_FIELDS(FIELD, ARRAY)                                                          \
    FIELD(int32_t, bits)               /* bits per gene, 1..32 */                              \
    FIELD(int32_t, population)         /* 2..1000000 */                                        \
    FIELD(int32_t, generations)        /* offspring generations after the initial one */       \
    FIELD(int32_t, horizon)            /* H >= 1: fitness at sample k + H */                   \
    FIELD(int32_t, causal)             /* 0: oracle (predict with Fd_k), 1: with Fd = 0 */     \
    FIELD(int32_t, shortcut)           /* 1: closed-form predictor (problem.free_response) */  \
    FIELD(int32_t, seed_from_previous) /* 1: individual 0 of the initial population = elite */ \
    FIELD(int32_t, objective)          /* 0: task (x, y); 1: task+orientation (GA_POSE) */     \
    FIELD(double, p_crossover)         /* per pair of parents */                               \
    FIELD(double, p_mutation)          /* per bit */                                           \
    FIELD(double, kp_lo)                                                                       \
    FIELD(double, kp_hi)                                                                       \
    FIELD(double, kv_lo)                                                                       \
    FIELD(double, kv_hi)                                                                       \
    FIELD(double, selective_pressure)  /* linear ranking, 1..2 */                              \
    FIELD(double, orientation_length)  /* L [m]: objective 1 weighs theta - theta_d by it */   \
    FIELD(double, orientation_band)    /* [rad]: objective 1 ignores |theta - theta_d| below */

#define GA_STATE_FIELDS(FIELD, ARRAY)                                                           \
    ARRAY(uint64_t, rng, 4) /* xoshiro256** state */                                           \
    ARRAY(uint64_t, prev_elite, GA_MAX_WORDS)                                                  \
    FIELD(int32_t, has_prev)                                                                   \
    FIELD(int32_t, pad_)

#define GA_PROBLEM_FIELDS(FIELD, ARRAY)                                                         \
    FIELD(const double *, ref)    /* (n, 9) rows (q_d, qd_d, qdd_d) */                         \
    FIELD(const double *, p_task) /* (n, 2) desired tool positions */                          \
    FIELD(const double *, fd)     /* (n - 1, 3) or (n, 3) disturbance samples */               \
    FIELD(int64_t, n)                                                                          \
    FIELD(double, dt)                                                                          \
    FIELD(ga_function, step)          /* vgt_cfc_step_<integrator>: the plant */               \
    FIELD(ga_function, free_response) /* vgt_ga_free_<integrator>, or eval NULL */          \
    FIELD(const double *, theta_task) /* (n,) resolved orientations; objective 1 only */

#define GA_DECLARE_FIELD(type, name) type name;
#define GA_DECLARE_ARRAY(type, name, count) type name[count];
typedef struct { GA_FUNCTION_FIELDS(GA_DECLARE_FIELD, GA_DECLARE_ARRAY) } ga_function;
typedef struct { GA_CONFIG_FIELDS(GA_DECLARE_FIELD, GA_DECLARE_ARRAY) } ga_config;
typedef struct { GA_STATE_FIELDS(GA_DECLARE_FIELD, GA_DECLARE_ARRAY) } ga_state;
typedef struct { GA_PROBLEM_FIELDS(GA_DECLARE_FIELD, GA_DECLARE_ARRAY) } ga_problem;

/* --- entry points (ga.py declares their ctypes signatures) ------------------------------- */
int ga_abi_version(void);
/* The layout table: entry i (0 <= i < ga_layout_count()) of structure `structure` ("ga_config",
 * ...): field name ("" for the whole structure), offset, size in bytes, element count and kind
 * ('i' int32, 'q' int64, 'Q' uint64, 'd' double, 'p' pointer, 's' structure). */
int ga_layout_count(void);
int ga_layout_entry(int i, const char **structure, const char **field, int64_t *offset,
                    int64_t *size, int64_t *count, int32_t *kind);
/* NULL if the configuration is valid, else a message naming the setting and its range. */
const char *ga_config_error(const ga_config *c);
void ga_seed(ga_state *st, uint64_t seed);
void ga_random_u64(ga_state *st, int64_t n, uint64_t *out);
int ga_decode(const ga_config *c, const uint64_t *words, double *kp, double *kv);
int ga_rank_weights(const double *err, int n, double sp, double *w, int32_t *order);
int ga_sus(const double *w, int n, int nsel, double u, int32_t *out);
int ga_vary(const ga_config *cfg, ga_state *st, int n, uint64_t *words);
int ga_eval_gains(const ga_config *cfg, const ga_problem *prob, const double *xk, int64_t k,
                  int n, const double *kp, const double *kv, double *out);
int ga_optimize(const ga_config *cfg, const ga_problem *prob, ga_state *st, const double *xk,
                int64_t k, double *kp, double *kv, double *best, double *trace);
int ga_cfc_run(const ga_config *cfg, const ga_problem *prob, ga_state *st, int64_t k0,
               int64_t k1, double *x, double *F, double *kp, double *kv, double *fitness);

#endif /* VGT_SYM_GA_CFC_H */
