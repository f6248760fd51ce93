/*
 * vgt_example.c: calling the generated VGT model from plain C (C99, no Python at run time).
 *
 * Build and run:  make c-example        (out/c-example/vgt_example)
 *   or by hand:   cc -O2 -std=c99 -Igenerated examples/c/vgt_example.c generated/vgt_model.c -lm
 * Static library: make c-static         (out/c-example/libvgt_model.a, see the README)
 * Timing:         out/c-example/vgt_example --bench   (ns per call of each function used)
 *
 * What it shows, at q = (0.25, 0.25, 0.37) m, qdot = (0.1, -0.2, 0.05) m/s:
 *   line 1 (the contract, read by tests/test_c_example.py): the nine entries of M(q), row by
 *          row, then the three of C(q, qdot), as 12 numbers on one line (%.17g, exact doubles);
 *   then lines "label: numbers": forward and inverse dynamics, and one step of computed force
 *   control at 1 kHz (the force law of a real controller, and the generated closed-loop step
 *   that simulates controller + plant), then one second of such steps.
 *
 * The calling convention of every generated function (CasADi's generated C API):
 *
 *   int vgt_NAME(const casadi_real** arg, casadi_real** res, casadi_int* iw, casadi_real* w,
 *                int mem);
 *
 *   - arg[i] points at input i, res[j] at output j; the names, shapes and units of the
 *     inputs and outputs are in the comment block above each prototype in vgt_model.h (and in
 *     generated/manifest.json). casadi_real is double, casadi_int is long long.
 *   - Matrices are dense and COLUMN-MAJOR: entry (r, c) of a 3x3 output is out[r + 3*c]
 *     (M is symmetric; the Jacobian, Kp and Kv need not be).
 *   - arg, res, iw, w must hold at least vgt_NAME_SZ_ARG, _SZ_RES, _SZ_IW, _SZ_W elements
 *     (compile-time macros in vgt_model.h; vgt_NAME_work() returns the same at run time).
 *     SZ_ARG and SZ_RES may exceed the number of inputs/outputs: the function may use the
 *     extra entries as scratch, so size the arrays by the macros, not by n_in/n_out.
 *   - A res[j] that is NULL is not computed. The return value is 0 on success.
 *   - mem: the memory slot from vgt_NAME_checkout(), given back with vgt_NAME_release();
 *     vgt_NAME_incref()/decref() bracket all use. For these functions (pure arithmetic, no
 *     internal state) they are no-ops and checkout returns 0, but calling them is the protocol
 *     and costs nothing. The functions keep no static state: threads may call them
 *     concurrently, each with its own work arrays.
 *   - No allocation, no I/O, no libc beyond <math.h>: suitable for a real-time loop.
 */
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#include "vgt_model.h"

/* Work arrays large enough for every function called below, sized by the header's macros
 * (at least 1 element: C99 has no zero-length arrays). */
#define MAX2(a, b) ((a) > (b) ? (a) : (b))
#define MAX4(a, b, c, d) MAX2(MAX2(a, b), MAX2(c, d))
#define SZ(what) MAX2(MAX4(vgt_mc_##what, vgt_forward_dynamics_##what, \
                             vgt_inverse_dynamics_##what, vgt_cfc_step_euler_##what), \
                        MAX2(vgt_task_acc_bias_##what, vgt_forward_dynamics_jac_##what))
#define N_ARG SZ(SZ_ARG)
#define N_RES SZ(SZ_RES)
#define N_IW MAX2(1, SZ(SZ_IW))
#define N_W MAX2(1, SZ(SZ_W))

typedef int (*vgt_fn)(const casadi_real **arg, casadi_real **res, casadi_int *iw,
                      casadi_real *w, int mem);
typedef int (*vgt_work_fn)(casadi_int *sz_arg, casadi_int *sz_res, casadi_int *sz_iw,
                           casadi_int *sz_w);

static const casadi_real *arg[N_ARG];
static casadi_real *res[N_RES];
static casadi_int iw[N_IW];
static casadi_real w[N_W];

/* Exit with a message if a generated call fails (it does not for finite inputs). */
static void check(int status, const char *what) {
    if (status != 0) {
        fprintf(stderr, "vgt_example: %s returned %d\n", what, status);
        exit(1);
    }
}

/* The run-time query: the static arrays above must be large enough (they are, by the
 * macros; a program that allocates its work arrays would size them from these numbers). */
static void check_work(vgt_work_fn work, const char *what) {
    casadi_int sz_arg, sz_res, sz_iw, sz_w;
    check(work(&sz_arg, &sz_res, &sz_iw, &sz_w), what);
    if (sz_arg > N_ARG || sz_res > N_RES || sz_iw > N_IW || sz_w > N_W) {
        fprintf(stderr, "vgt_example: work arrays too small for %s\n", what);
        exit(1);
    }
}

static void print_vec(const char *label, const casadi_real *v, int n) {
    int i;
    printf("%s:", label);
    for (i = 0; i < n; ++i) printf(" %.17g", v[i]);
    printf("\n");
}

/* --bench: the processor time per call of f (its arg/res already bound), over n calls; mem 0
 * is what checkout returns for these functions. */
static double ns_per_call(vgt_fn f, int mem, long n) {
    long k;
    clock_t t0 = clock();
    for (k = 0; k < n; ++k) check(f(arg, res, iw, w, mem), "benchmarked function");
    return 1e9 * (double)(clock() - t0) / CLOCKS_PER_SEC / (double)n;
}

static int bench(void) {
    const casadi_real q[3] = {0.25, 0.25, 0.37}, qd[3] = {0.1, -0.2, 0.05};
    const casadi_real F[3] = {10.0, -5.0, 20.0}, dt = 1e-3, Fd[3] = {0.0, 0.0, 0.0};
    const casadi_real x[6] = {0.25, 0.25, 0.37, 0.1, -0.2, 0.05};
    const casadi_real ref[9] = {0.251, 0.249, 0.371, 0, 0, 0, 0, 0, 0};
    const casadi_real Kp[9] = {1e4, 0, 0, 0, 1e4, 0, 0, 0, 1e4};
    const casadi_real Kv[9] = {800, 0, 0, 0, 800, 0, 0, 0, 800};
    casadi_real out1[9], out2[9], out3[9];
    const long n = 200000;
    arg[0] = q;
    arg[1] = qd;
    res[0] = out1;
    res[1] = out2;
    printf("vgt_mc [ns/call]: %.1f\n", ns_per_call(vgt_mc, 0, n));
    arg[2] = F;
    res[0] = out1;
    printf("vgt_forward_dynamics [ns/call]: %.1f\n", ns_per_call(vgt_forward_dynamics, 0, n));
    printf("vgt_inverse_dynamics [ns/call]: %.1f\n", ns_per_call(vgt_inverse_dynamics, 0, n));
    printf("vgt_task_acc_bias [ns/call]: %.1f\n", ns_per_call(vgt_task_acc_bias, 0, n));
    res[1] = out2;
    res[2] = out3;
    printf("vgt_forward_dynamics_jac [ns/call]: %.1f\n",
           ns_per_call(vgt_forward_dynamics_jac, 0, n / 4));
    arg[0] = x;
    arg[1] = ref;
    arg[2] = Kp;
    arg[3] = Kv;
    arg[4] = Fd;
    arg[5] = &dt;
    res[0] = out1;
    res[1] = out2;
    printf("vgt_cfc_step_euler [ns/call]: %.1f\n", ns_per_call(vgt_cfc_step_euler, 0, n));
    return 0;
}

int main(int argc, char **argv) {
    /* The state (SI units): strokes [m] and stroke rates [m/s]. */
    const casadi_real q[3] = {0.25, 0.25, 0.37};
    const casadi_real qd[3] = {0.1, -0.2, 0.05};
    casadi_real M[9], C[3];          /* M column-major: M[r + 3*c] */
    casadi_real F[3] = {10.0, -5.0, 20.0}, qdd[3], F_back[3];
    int r, c, k, mem_mc, mem_fd, mem_id, mem_step;

    if (argc > 1) {
        if (argc == 2 && strcmp(argv[1], "--bench") == 0) return bench();
        fprintf(stderr, "usage: %s [--bench]\n", argv[0]);
        return 2;
    }

    check_work(vgt_mc_work, "vgt_mc_work");
    check_work(vgt_forward_dynamics_work, "vgt_forward_dynamics_work");
    check_work(vgt_inverse_dynamics_work, "vgt_inverse_dynamics_work");
    check_work(vgt_cfc_step_euler_work, "vgt_cfc_step_euler_work");
    check_work(vgt_task_acc_bias_work, "vgt_task_acc_bias_work");
    check_work(vgt_forward_dynamics_jac_work, "vgt_forward_dynamics_jac_work");
    vgt_mc_incref();
    vgt_forward_dynamics_incref();
    vgt_inverse_dynamics_incref();
    vgt_cfc_step_euler_incref();
    mem_mc = vgt_mc_checkout();
    mem_fd = vgt_forward_dynamics_checkout();
    mem_id = vgt_inverse_dynamics_checkout();
    mem_step = vgt_cfc_step_euler_checkout();

    /* 1. M(q) and C(q, qdot) of Eq. 18 in one call (C includes the friction c qdot). */
    arg[0] = q;
    arg[1] = qd;
    res[0] = M;
    res[1] = C;
    check(vgt_mc(arg, res, iw, w, mem_mc), "vgt_mc");
    for (r = 0; r < 3; ++r)
        for (c = 0; c < 3; ++c) printf("%.17g ", M[r + 3 * c]); /* row by row */
    printf("%.17g %.17g %.17g\n", C[0], C[1], C[2]);

    /* 2. Forward dynamics qddot = M^-1 (F - C) at F = (10, -5, 20) N, and back. */
    arg[0] = q;
    arg[1] = qd;
    arg[2] = F;
    res[0] = qdd;
    check(vgt_forward_dynamics(arg, res, iw, w, mem_fd), "vgt_forward_dynamics");
    print_vec("forward_dynamics qdd [m/s^2] at F = (10, -5, 20) N", qdd, 3);
    arg[2] = qdd;
    res[0] = F_back;
    check(vgt_inverse_dynamics(arg, res, iw, w, mem_id), "vgt_inverse_dynamics");
    print_vec("inverse_dynamics F [N] of that qdd", F_back, 3);

    /* 3. One step of computed force control at 1 kHz (Eqs. 20-21), towards a set point 1 mm
     * away (q_d), with the case-1 gains Kp = 1e4 I [1/s^2], Kv = 800 I [1/s]. */
    {
        const casadi_real dt = 1e-3;                 /* s: 1 kHz */
        casadi_real Kp[9] = {0}, Kv[9] = {0};        /* column-major 3x3 */
        casadi_real ref[9], qdd_ref[3], F_ctrl[3];
        casadi_real x[6], x_next[6], F_step[3];
        const casadi_real Fd[3] = {0.0, 0.0, 0.0};   /* disturbance of the simulated plant */
        double max_err = 0.0;
        for (k = 0; k < 3; ++k) {
            Kp[k + 3 * k] = 1e4;
            Kv[k + 3 * k] = 800.0;
            ref[k] = q[k] + (k == 1 ? -1e-3 : 1e-3); /* q_d [m] */
            ref[3 + k] = 0.0;                        /* qdot_d [m/s] */
            ref[6 + k] = 0.0;                        /* qddot_d [m/s^2] */
            x[k] = q[k];
            x[3 + k] = qd[k];
        }

        /* 3a. What a controller computes every millisecond from the measured q, qdot:
         * qddot_ref = qddot_d + Kp (q_d - q) + Kv (qdot_d - qdot)   (Eq. 21)
         * F = M qddot_ref + C = inverse_dynamics(q, qdot, qddot_ref) (Eq. 20). */
        for (r = 0; r < 3; ++r) {
            qdd_ref[r] = ref[6 + r];
            for (c = 0; c < 3; ++c)
                qdd_ref[r] += Kp[r + 3 * c] * (ref[c] - q[c])
                              + Kv[r + 3 * c] * (ref[3 + c] - qd[c]);
        }
        arg[0] = q;
        arg[1] = qd;
        arg[2] = qdd_ref;
        res[0] = F_ctrl;
        check(vgt_inverse_dynamics(arg, res, iw, w, mem_id), "vgt_inverse_dynamics");
        print_vec("control F [N] (Eq. 20 by vgt_inverse_dynamics)", F_ctrl, 3);

        /* 3b. The generated closed-loop step: the same force law, the plant M qdd + C = F + Fd
         * and explicit Euler over dt, in one call (what vgt_sym's simulations run). */
        arg[0] = x;
        arg[1] = ref;
        arg[2] = Kp;
        arg[3] = Kv;
        arg[4] = Fd;
        arg[5] = &dt;
        res[0] = x_next;
        res[1] = F_step;
        check(vgt_cfc_step_euler(arg, res, iw, w, mem_step), "vgt_cfc_step_euler");
        print_vec("cfc_step_euler F [N]", F_step, 3);
        print_vec("cfc_step_euler x_next [m, m/s]", x_next, 6);

        /* 3c. One second at 1 kHz: the loop a simulation (or, with 3a, a controller) runs.
         * The arg/res pointers stay bound; only the state is copied forward. */
        arg[0] = x;
        res[0] = x_next;
        res[1] = NULL; /* the force is not needed: a NULL output is skipped */
        for (k = 0; k < 1000; ++k) {
            check(vgt_cfc_step_euler(arg, res, iw, w, mem_step), "vgt_cfc_step_euler");
            for (r = 0; r < 6; ++r) x[r] = x_next[r];
        }
        for (r = 0; r < 3; ++r) max_err = fmax(max_err, fabs(ref[r] - x[r]));
        printf("max |q_d - q| [m] after 1000 steps (1 s): %.17g\n", max_err);
    }

    vgt_mc_release(mem_mc);
    vgt_forward_dynamics_release(mem_fd);
    vgt_inverse_dynamics_release(mem_id);
    vgt_cfc_step_euler_release(mem_step);
    vgt_mc_decref();
    vgt_forward_dynamics_decref();
    vgt_inverse_dynamics_decref();
    vgt_cfc_step_euler_decref();
    return 0;
}
