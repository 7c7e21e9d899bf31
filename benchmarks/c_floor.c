/* The C floor of the 2R closed loop: the algorithm of smcarm's compiled loop (fixed-step DP5,
 * the 2R plant of the paper's Eq. (1) with friction and disturbance, CTC Eq. (42) or BIFTSMC
 * Eqs. (17)-(40) evaluated in every stage), written as one tight C loop with nothing generic
 * left: n = 2, six stages, every array of fixed size, the records written once per step.
 *
 * benchmarks/bench_single_run.py compiles it (cc -O2) and writes its input file: the tableau,
 * the parameters, the gains, and the reference and disturbance at every stage (precomputed, as
 * smcarm does). Usage: c_floor INPUT REPEATS; prints the best CPU seconds of one run, then the
 * final q, dq, tau, written back to compare against smcarm's run.
 */
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <time.h>

#define S 6

static double A[S][S], B[S], P[9], FV[2], FC[2], FS[2], G[16][2];
static double q0[2], dq0[2], h;
static long N;
static int law; /* 0 CTC, 1 BIFTSMC */
static double *ref, *dist, *Tq, *Tdq, *Ttau, *Tqdd, *Tz;

static void model(const double *q, const double *dq, double M[2][2], double b[2]) {
    double l1 = P[0], m1 = P[2], m2 = P[3], lc1 = P[4], lc2 = P[5], I1 = P[6], I2 = P[7];
    double g = P[8];
    double c2 = cos(q[1]), hh = m2 * l1 * lc2 * sin(q[1]);
    double c1 = cos(q[0]), c12 = cos(q[0] + q[1]);
    M[0][0] = I1 + I2 + m1 * lc1 * lc1 + m2 * (l1 * l1 + lc2 * lc2 + 2.0 * l1 * lc2 * c2);
    M[0][1] = M[1][0] = I2 + m2 * (lc2 * lc2 + l1 * lc2 * c2);
    M[1][1] = I2 + m2 * lc2 * lc2;
    b[0] = -hh * (2.0 * dq[0] * dq[1] + dq[1] * dq[1]) + (m1 * lc1 + m2 * l1) * g * c1
           + m2 * lc2 * g * c12;
    b[1] = hh * dq[0] * dq[0] + m2 * lc2 * g * c12;
}

static double sgn(double x) { return x > 0.0 ? 1.0 : (x < 0.0 ? -1.0 : 0.0); }
static double sigmoid(double x) {
    if (x >= 0.0) return 1.0 / (1.0 + exp(-x));
    double ex = exp(x);
    return ex / (1.0 + ex);
}

/* one stage: x = [q, dq, z] -> xdot, tau, qdd */
static void stage(double t, const double *x, const double *r, const double *d, double *xd,
                  double *tau, double *qdd) {
    (void)t;
    const double *q = x, *dq = x + 2, *z = x + 4;
    double M[2][2], b[2], v[2], e[2], de[2], sd[2], Zt[2];
    model(q, dq, M, b);
    for (int i = 0; i < 2; i++) {
        e[i] = q[i] - r[i];
        de[i] = dq[i] - r[2 + i];
    }
    if (law == 0) {
        for (int i = 0; i < 2; i++) v[i] = r[4 + i] - G[0][i] * e[i] - G[1][i] * de[i];
    } else {
        for (int i = 0; i < 2; i++) {
            double a1 = G[0][i], a2 = G[1][i], b1 = G[2][i], b2 = G[3][i], k = G[4][i];
            double ef = G[10][i], phi = G[11][i], fp = G[12][i];
            double ae = fabs(e[i]);
            double s1 = sigmoid(b1 * (ae - phi)), s2 = sigmoid(-b2 * (ae - phi));
            double A1 = 2.0 * a1 * s1, A2 = 2.0 * a2 * s2, aek = pow(ae, k);
            double aekm1 = ae > ef ? aek / ae : fp;
            sd[i] = de[i] + A1 * e[i] + A2 * aek * sgn(e[i]);
            Zt[i] = A1 * de[i] + 2.0 * a1 * b1 * s1 * (1.0 - s1) * ae * de[i]
                    + A2 * k * aekm1 * de[i] - 2.0 * a2 * b2 * s2 * (1.0 - s2) * aek * de[i];
            double th2 = sd[i] + G[7][i] * z[i];
            double vs2 = -z[i] - G[8][i] * th2 - G[7][i] * sd[i];
            v[i] = -Zt[i] + r[4 + i] + vs2 - z[2 + i] - z[4 + i];
        }
    }
    for (int i = 0; i < 2; i++) tau[i] = b[i] + M[i][0] * v[0] + M[i][1] * v[1];
    double rhs[2];
    for (int i = 0; i < 2; i++)
        rhs[i] = tau[i] - b[i] - (FV[i] * dq[i] + FC[i] * sgn(dq[i]) + FS[i] * sin(dq[i]))
                 - d[i];
    double f = M[1][0] / M[0][0];
    qdd[1] = (rhs[1] - f * rhs[0]) / (M[1][1] - f * M[0][1]);
    qdd[0] = (rhs[0] - M[0][1] * qdd[1]) / M[0][0];
    xd[0] = dq[0]; xd[1] = dq[1]; xd[2] = qdd[0]; xd[3] = qdd[1];
    if (law == 1) {
        for (int i = 0; i < 2; i++) {
            double th2 = sd[i] + G[7][i] * z[i];
            double vs2 = -z[i] - G[8][i] * th2 - G[7][i] * sd[i];
            double th3 = qdd[i] - r[4 + i] + Zt[i] - vs2;
            xd[4 + i] = sd[i];
            xd[6 + i] = G[9][i] * th3 + th2;
            xd[8 + i] = (G[5][i] + G[6][i]) * sgn(th3);
        }
    }
}

static void run(void) {
    int nx = law == 0 ? 4 : 10;
    double x[10] = {0}, xs[10], K[S][10], tau[2], qdd[2];
    x[0] = q0[0]; x[1] = q0[1]; x[2] = dq0[0]; x[3] = dq0[1];
    for (long k = 0; k <= N; k++) {
        int last = k == N;
        for (int j = 0; j < (last ? 1 : S); j++) {
            for (int m = 0; m < nx; m++) {
                double acc = x[m];
                for (int l = 0; l < j; l++) acc += h * A[j][l] * K[l][m];
                xs[m] = acc;
            }
            const double *r = ref + (k * S + j) * 6;
            stage((k + 0.0) * h, xs, r, dist + (k * S + j) * 2, K[j], tau, qdd);
            if (j == 0) {
                for (int i = 0; i < 2; i++) {
                    Tq[2 * k + i] = xs[i]; Tdq[2 * k + i] = xs[2 + i];
                    Ttau[2 * k + i] = tau[i]; Tqdd[2 * k + i] = qdd[i];
                }
                for (int m = 4; m < nx; m++) Tz[6 * k + m - 4] = xs[m];
            }
        }
        if (last) break;
        for (int m = 0; m < nx; m++) {
            double acc = 0.0;
            for (int j = 0; j < S; j++) acc += B[j] * K[j][m];
            x[m] += h * acc;
        }
    }
}

static void rd(FILE *f, double *dst, size_t cnt) {
    if (fread(dst, sizeof(double), cnt, f) != cnt) {
        fprintf(stderr, "c_floor: short input\n");
        exit(2);
    }
}

int main(int argc, char **argv) {
    if (argc < 3) return 2;
    FILE *f = fopen(argv[1], "rb");
    if (!f) return 2;
    double hdr[3];
    rd(f, hdr, 3);
    law = (int)hdr[0]; N = (long)hdr[1]; h = hdr[2];
    rd(f, &A[0][0], S * S); rd(f, B, S); rd(f, P, 9);
    rd(f, FV, 2); rd(f, FC, 2); rd(f, FS, 2); rd(f, &G[0][0], 32);
    rd(f, q0, 2); rd(f, dq0, 2);
    size_t stages = (size_t)(N + 1) * S;
    ref = malloc(stages * 6 * sizeof(double));
    dist = malloc(stages * 2 * sizeof(double));
    rd(f, ref, stages * 6); rd(f, dist, stages * 2);
    fclose(f);
    Tq = malloc((N + 1) * 2 * sizeof(double)); Tdq = malloc((N + 1) * 2 * sizeof(double));
    Ttau = malloc((N + 1) * 2 * sizeof(double)); Tqdd = malloc((N + 1) * 2 * sizeof(double));
    Tz = malloc((N + 1) * 6 * sizeof(double));
    int reps = atoi(argv[2]);
    double best = 1e30;
    for (int r = 0; r < reps; r++) {
        clock_t c0 = clock();
        run();
        double s = (double)(clock() - c0) / CLOCKS_PER_SEC;
        if (s < best) best = s;
    }
    printf("%.9f\n%.17g %.17g %.17g %.17g %.17g %.17g\n", best, Tq[2 * N], Tq[2 * N + 1],
           Tdq[2 * N], Tdq[2 * N + 1], Ttau[2 * N], Ttau[2 * N + 1]);
    return 0;
}
