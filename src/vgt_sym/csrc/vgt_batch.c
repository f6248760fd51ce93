/* vgt_batch.c -- one generated function over N states, on several threads (vgt_sym.parallel).
 *
 * vgt_sym.parallel passes the address of a generated function (e.g. vgt_mc and vgt_mc_work) of
 * the model's own compiled library, the one CasADi's external calls: so a state evaluates in
 * the same machine code on any thread count, and the results are bitwise those of the serial
 * path. The states are cut into a few contiguous chunks per thread, which the calling thread
 * and the POSIX threads it starts take in turn. Every thread has its own work arrays (the
 * generated code keeps no global state: checkout returns 0, no static buffers), so nothing is
 * shared but the read-only inputs, the disjoint output rows and the chunk counter.
 *
 * Compiled with generated/ on the include path for casadi_real and casadi_int (vgt_model.h).
 */
#include <pthread.h>
#include <stdatomic.h>
#include <stdint.h>
#include <stdlib.h>

#include "vgt_model.h"

#define VB_ABI_VERSION 1
#define VB_MAX_IO 16      /* inputs and outputs of one function */
#define VB_MAX_THREADS 1024
#define VB_CHUNKS_PER_THREAD 4

enum { VB_OK = 0, VB_ERR_EVAL = 1, VB_ERR_ARGS = -1, VB_ERR_ALLOC = -2 };

typedef int (*vb_eval_fn)(const casadi_real **arg, casadi_real **res, casadi_int *iw,
                          casadi_real *w, int mem);
typedef int (*vb_work_fn)(casadi_int *sz_arg, casadi_int *sz_res, casadi_int *sz_iw,
                          casadi_int *sz_w);

/* One call's work, shared by the calling thread and the threads it starts. The states are cut
 * into n_chunks chunks that every thread takes in turn (an atomic counter), so a thread the
 * scheduler starts late (a loaded machine) finds its work done by the others: the call waits
 * for the chunks, never for a thread to start. The last user frees it (refs). */
typedef struct {
    vb_eval_fn eval;
    casadi_int sz_arg, sz_res, sz_iw, sz_w;
    int n_in, n_out;
    const double *in[VB_MAX_IO];
    int64_t in_stride[VB_MAX_IO]; /* doubles per state; 0: the same values for every state */
    double *out[VB_MAX_IO];
    int64_t out_stride[VB_MAX_IO]; /* doubles per state (every output varies) */
    uint8_t *bad; /* NULL, or 1 where an input or output of the state is not finite */
    int64_t n, chunk, n_chunks;
    atomic_int_fast64_t next; /* the next chunk to take */
    pthread_mutex_t lock;
    pthread_cond_t all_done;
    int64_t done; /* chunks finished (under lock) */
    int refs;     /* the caller and every started thread (under lock) */
    int rc;       /* the first failure (under lock) */
} vb_job;

int vgt_batch_abi_version(void) { return VB_ABI_VERSION; }

int vgt_batch_max_threads(void) { return VB_MAX_THREADS; }

/* 0 if every x[i] is finite, else NaN: x - x is 0 for a finite x and NaN for inf or NaN (no
 * -ffast-math here, so it is not folded), and a sum with a NaN is NaN. Branch-free, so the
 * check costs about a nanosecond a state. */
static double nonfinite(const double *x, int64_t n) {
    double acc = 0.0;
    for (int64_t i = 0; i < n; ++i) acc += x[i] - x[i];
    return acc;
}

/* States [k0, k1) with this thread's work arrays; VB_OK or VB_ERR_EVAL. */
static int run_states(vb_job *j, int64_t k0, int64_t k1, const casadi_real **arg,
                      casadi_real **res, casadi_int *iw, casadi_real *w) {
    for (int64_t k = k0; k < k1; ++k) {
        for (int i = 0; i < j->n_in; ++i) arg[i] = j->in[i] + k * j->in_stride[i];
        for (int i = 0; i < j->n_out; ++i) res[i] = j->out[i] + k * j->out_stride[i];
        if (j->eval(arg, res, iw, w, 0)) return VB_ERR_EVAL;
        if (j->bad) {
            double acc = 0.0;
            for (int i = 0; i < j->n_in; ++i) acc += nonfinite(arg[i], j->in_stride[i]);
            for (int i = 0; i < j->n_out; ++i) acc += nonfinite(res[i], j->out_stride[i]);
            j->bad[k] = (uint8_t)!(acc == 0.0);
        }
    }
    return VB_OK;
}

static void finish_chunk(vb_job *j, int rc) {
    pthread_mutex_lock(&j->lock);
    if (rc != VB_OK && (j->rc == VB_OK || rc < 0)) j->rc = rc;
    if (++j->done == j->n_chunks) pthread_cond_broadcast(&j->all_done);
    pthread_mutex_unlock(&j->lock);
}

/* Take chunks until none is left. Without work arrays (out of memory) the chunks taken are
 * finished as failed, so the call still ends. */
static void take_chunks(vb_job *j) {
    const casadi_real **arg = malloc((size_t)j->sz_arg * sizeof *arg);
    casadi_real **res = malloc((size_t)j->sz_res * sizeof *res);
    casadi_int *iw = malloc((size_t)(j->sz_iw > 0 ? j->sz_iw : 1) * sizeof *iw);
    casadi_real *w = malloc((size_t)(j->sz_w > 0 ? j->sz_w : 1) * sizeof *w);
    int have = arg && res && iw && w;
    for (;;) {
        int64_t c = atomic_fetch_add(&j->next, 1);
        if (c >= j->n_chunks) break;
        int64_t k0 = c * j->chunk, k1 = k0 + j->chunk < j->n ? k0 + j->chunk : j->n;
        finish_chunk(j, have ? run_states(j, k0, k1, arg, res, iw, w) : VB_ERR_ALLOC);
    }
    free(arg);
    free(res);
    free(iw);
    free(w);
}

static void release(vb_job *j) {
    pthread_mutex_lock(&j->lock);
    int last = --j->refs == 0;
    pthread_mutex_unlock(&j->lock);
    if (last) {
        pthread_mutex_destroy(&j->lock);
        pthread_cond_destroy(&j->all_done);
        free(j);
    }
}

static void *thread_main(void *p) {
    take_chunks((vb_job *)p);
    release((vb_job *)p);
    return NULL;
}

/* Evaluate `eval` at the states 0 .. n-1 on up to n_threads threads, the calling thread one of
 * them (see the file comment and vb_job): input i of state k at in[i] + k * in_stride[i],
 * output i at out[i] + k * out_stride[i]. A thread that cannot be started leaves its share to
 * the others (slower, same result). Returns VB_OK, VB_ERR_EVAL (the generated function
 * reported a failure), VB_ERR_ARGS or VB_ERR_ALLOC. */
int vgt_batch_eval(vb_eval_fn eval, vb_work_fn work, int64_t n, int n_threads, int n_in,
                   const double *const *in, const int64_t *in_stride, int n_out,
                   double *const *out, const int64_t *out_stride, uint8_t *bad) {
    casadi_int sz_arg = 0, sz_res = 0, sz_iw = 0, sz_w = 0;
    if (!eval || !work || n < 0 || n_threads < 1 || n_threads > VB_MAX_THREADS || n_in < 0 ||
        n_in > VB_MAX_IO || n_out < 1 || n_out > VB_MAX_IO || !in || !in_stride || !out ||
        !out_stride)
        return VB_ERR_ARGS;
    if (work(&sz_arg, &sz_res, &sz_iw, &sz_w) != 0 || sz_arg < n_in || sz_res < n_out)
        return VB_ERR_ARGS;
    for (int i = 0; i < n_in; ++i)
        if (!in[i] || in_stride[i] < 0) return VB_ERR_ARGS;
    for (int i = 0; i < n_out; ++i)
        if (!out[i] || out_stride[i] < 1) return VB_ERR_ARGS;
    if (n == 0) return VB_OK;
    if (n_threads > n) n_threads = (int)n;

    vb_job *j = calloc(1, sizeof *j);
    if (!j) return VB_ERR_ALLOC;
    j->eval = eval;
    j->sz_arg = sz_arg, j->sz_res = sz_res, j->sz_iw = sz_iw, j->sz_w = sz_w;
    j->n_in = n_in, j->n_out = n_out, j->bad = bad, j->n = n;
    for (int i = 0; i < n_in; ++i) j->in[i] = in[i], j->in_stride[i] = in_stride[i];
    for (int i = 0; i < n_out; ++i) j->out[i] = out[i], j->out_stride[i] = out_stride[i];
    /* a few chunks per thread: a late thread's share is small and taken by the others */
    int64_t want = (int64_t)n_threads * VB_CHUNKS_PER_THREAD;
    j->chunk = (n + want - 1) / want;
    j->n_chunks = (n + j->chunk - 1) / j->chunk;
    atomic_init(&j->next, 0);
    pthread_mutex_init(&j->lock, NULL);
    pthread_cond_init(&j->all_done, NULL);
    j->refs = 1;

    pthread_attr_t attr;
    int detached = pthread_attr_init(&attr) == 0 &&
                   pthread_attr_setdetachstate(&attr, PTHREAD_CREATE_DETACHED) == 0;
    for (int t = 1; t < n_threads && detached; ++t) {
        pthread_t id;
        pthread_mutex_lock(&j->lock);
        j->refs++;
        pthread_mutex_unlock(&j->lock);
        if (pthread_create(&id, &attr, thread_main, j) != 0) {
            release(j); /* not started: its share is left to the others */
            break;
        }
    }
    if (detached) pthread_attr_destroy(&attr);
    take_chunks(j);
    pthread_mutex_lock(&j->lock);
    while (j->done < j->n_chunks) pthread_cond_wait(&j->all_done, &j->lock);
    int rc = j->rc;
    pthread_mutex_unlock(&j->lock);
    release(j);
    return rc;
}
