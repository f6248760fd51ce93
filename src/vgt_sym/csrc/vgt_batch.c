/* vgt_batch.c -- one generated function over N states, on several threads (vgt_sym.parallel).
 *
 * vgt_sym.parallel passes the address of a generated function (e.g. vgt_mc and vgt_mc_work) of
 * the model's own compiled library, the one CasADi's external calls: so a state evaluates in
 * the same machine code on any thread count, and the results are bitwise those of the serial
 * path. The states are split into n_threads contiguous blocks; the calling thread takes the
 * first, one POSIX thread each of the others. Every thread has its own work arrays (the
 * generated code keeps no global state: checkout returns 0, no static buffers), so nothing is
 * shared but the read-only inputs and the disjoint output rows.
 *
 * Compiled with generated/ on the include path for casadi_real and casadi_int (vgt_model.h).
 */
#include <math.h>
#include <pthread.h>
#include <stdint.h>
#include <stdlib.h>

#include "vgt_model.h"

#define VB_ABI_VERSION 1
#define VB_MAX_IO 16      /* inputs and outputs of one function */
#define VB_MAX_THREADS 1024

enum { VB_OK = 0, VB_ERR_EVAL = 1, VB_ERR_ARGS = -1, VB_ERR_ALLOC = -2 };

typedef int (*vb_eval_fn)(const casadi_real **arg, casadi_real **res, casadi_int *iw,
                          casadi_real *w, int mem);
typedef int (*vb_work_fn)(casadi_int *sz_arg, casadi_int *sz_res, casadi_int *sz_iw,
                          casadi_int *sz_w);

typedef struct {
    vb_eval_fn eval;
    casadi_int sz_arg, sz_res, sz_iw, sz_w;
    int n_in, n_out;
    const double *const *in;
    const int64_t *in_stride; /* doubles per state; 0: the same values for every state */
    double *const *out;
    const int64_t *out_stride; /* doubles per state (every output varies) */
    uint8_t *bad;             /* NULL, or 1 where an input or output of the state is not finite */
} vb_job;

typedef struct {
    const vb_job *job;
    int64_t k0, k1; /* states [k0, k1) */
    int rc;
} vb_block;

int vgt_batch_abi_version(void) { return VB_ABI_VERSION; }

int vgt_batch_max_threads(void) { return VB_MAX_THREADS; }

static int all_finite(const double *x, int64_t n) {
    for (int64_t i = 0; i < n; ++i)
        if (!isfinite(x[i])) return 0;
    return 1;
}

static void run_block(vb_block *b) {
    const vb_job *j = b->job;
    const casadi_real **arg = malloc((size_t)j->sz_arg * sizeof *arg);
    casadi_real **res = malloc((size_t)j->sz_res * sizeof *res);
    casadi_int *iw = malloc((size_t)(j->sz_iw > 0 ? j->sz_iw : 1) * sizeof *iw);
    casadi_real *w = malloc((size_t)(j->sz_w > 0 ? j->sz_w : 1) * sizeof *w);
    b->rc = VB_OK;
    if (!arg || !res || !iw || !w) {
        b->rc = VB_ERR_ALLOC;
    } else {
        for (int64_t k = b->k0; k < b->k1; ++k) {
            for (int i = 0; i < j->n_in; ++i) arg[i] = j->in[i] + k * j->in_stride[i];
            for (int i = 0; i < j->n_out; ++i) res[i] = j->out[i] + k * j->out_stride[i];
            if (j->eval(arg, res, iw, w, 0)) {
                b->rc = VB_ERR_EVAL;
                break;
            }
            if (j->bad) {
                int ok = 1;
                for (int i = 0; i < j->n_in && ok; ++i) ok = all_finite(arg[i], j->in_stride[i]);
                for (int i = 0; i < j->n_out && ok; ++i) ok = all_finite(res[i], j->out_stride[i]);
                j->bad[k] = (uint8_t)!ok;
            }
        }
    }
    free(arg);
    free(res);
    free(iw);
    free(w);
}

static void *thread_main(void *p) {
    run_block((vb_block *)p);
    return NULL;
}

/* Evaluate `eval` at the states 0 .. n-1 on n_threads threads (see the file comment): input i
 * of state k at in[i] + k * in_stride[i], output i at out[i] + k * out_stride[i]. A thread
 * that cannot be started leaves its block to the calling thread (slower, same result).
 * Returns VB_OK, VB_ERR_EVAL (the generated function reported a failure), VB_ERR_ARGS or
 * VB_ERR_ALLOC. */
int vgt_batch_eval(vb_eval_fn eval, vb_work_fn work, int64_t n, int n_threads, int n_in,
                   const double *const *in, const int64_t *in_stride, int n_out,
                   double *const *out, const int64_t *out_stride, uint8_t *bad) {
    vb_job job = {eval, 0, 0, 0, 0, n_in, n_out, in, in_stride, out, out_stride, bad};
    if (!eval || !work || n < 0 || n_threads < 1 || n_threads > VB_MAX_THREADS || n_in < 0 ||
        n_in > VB_MAX_IO || n_out < 1 || n_out > VB_MAX_IO || !in || !in_stride || !out ||
        !out_stride)
        return VB_ERR_ARGS;
    if (work(&job.sz_arg, &job.sz_res, &job.sz_iw, &job.sz_w) != 0 || job.sz_arg < n_in ||
        job.sz_res < n_out)
        return VB_ERR_ARGS;
    for (int i = 0; i < n_in; ++i)
        if (!in[i] || in_stride[i] < 0) return VB_ERR_ARGS;
    for (int i = 0; i < n_out; ++i)
        if (!out[i] || out_stride[i] < 1) return VB_ERR_ARGS;
    if (n == 0) return VB_OK;
    if (n_threads > n) n_threads = (int)n;

    vb_block *blocks = calloc((size_t)n_threads, sizeof *blocks);
    pthread_t *ids = calloc((size_t)n_threads, sizeof *ids);
    char *started = calloc((size_t)n_threads, 1);
    int rc = VB_OK;
    if (!blocks || !ids || !started) {
        rc = VB_ERR_ALLOC;
        goto done;
    }
    for (int t = 0; t < n_threads; ++t) {
        blocks[t].job = &job;
        blocks[t].k0 = n * t / n_threads;
        blocks[t].k1 = n * (t + 1) / n_threads;
    }
    for (int t = 1; t < n_threads; ++t)
        started[t] = pthread_create(&ids[t], NULL, thread_main, &blocks[t]) == 0;
    run_block(&blocks[0]);
    for (int t = 1; t < n_threads; ++t) {
        if (started[t])
            pthread_join(ids[t], NULL);
        else
            run_block(&blocks[t]);
    }
    for (int t = 0; t < n_threads; ++t)
        if (blocks[t].rc != VB_OK && (rc == VB_OK || blocks[t].rc < 0)) rc = blocks[t].rc;
done:
    free(blocks);
    free(ids);
    free(started);
    return rc;
}
