/* The loops of ilc.learning.update.RiccatiSolver in C: the same recursions, in the same
 * order, on the augmented state of dimension m = n + 1 (see the docstring of
 * RiccatiSolver for the maths).  All arrays are row-major float64.
 *
 *   ilc_riccati_gains:  backward Riccati recursion -> K, Qgg, Pc, Phi
 *   ilc_riccati_step:   affine backward pass and forward pass -> g
 *   ilc_ltv_outputs:    the model's output change for an input (predicted_errors)
 *
 * The Python loops stay as the reference implementation; tests compare the two.
 */
#include <stddef.h>
#include <string.h>

/* work: 3 m*m + 2 m doubles */
int ilc_riccati_gains(size_t N, size_t m, const double *Abar, const double *Bbar,
                      const double *Cbar, const double *W, double q_u,
                      double *K, double *Qgg, double *Pc, double *Phi, double *work) {
    size_t i, j, l, k, n = m - 1;
    double *P = work, *T = P + m * m, *R = T + m * m, *PB = R + m * m, *Qxg = PB + m;
    /* P = Cbar[N]^T diag(W[N]) Cbar[N] */
    const double *C = Cbar + N * 2 * m, *w = W + N * 2;
    for (i = 0; i < m; i++)
        for (j = 0; j < m; j++)
            P[i * m + j] = C[i] * w[0] * C[j] + C[m + i] * w[1] * C[m + j];
    for (k = N; k-- > 0;) {
        const double *A = Abar + k * m * m, *B = Bbar + k * m;
        double q = q_u;
        for (i = 0; i < m; i++) {
            double s = 0;
            for (l = 0; l < m; l++) s += P[i * m + l] * B[l];
            PB[i] = s;
        }
        for (i = 0; i < m; i++) q += B[i] * PB[i];
        Qgg[k] = q;
        for (i = 0; i < m; i++) {
            double s = 0;
            for (l = 0; l < m; l++) s += A[l * m + i] * PB[l];
            Qxg[i] = s - (i == n ? q_u : 0.0);
            K[k * m + i] = Qxg[i] / q;
            Pc[k * m + i] = P[i * m + n];
        }
        for (i = 0; i < m; i++)
            for (j = 0; j < m; j++)
                Phi[k * m * m + i * m + j] = A[j * m + i] - K[k * m + i] * B[j];
        /* R = A^T P A - Qxg K^T (+ q_u at [n][n], + C^T W C for k >= 1), symmetrised */
        for (i = 0; i < m; i++)
            for (j = 0; j < m; j++) {
                double s = 0;
                for (l = 0; l < m; l++) s += P[i * m + l] * A[l * m + j];
                T[i * m + j] = s;
            }
        for (i = 0; i < m; i++)
            for (j = 0; j < m; j++) {
                double s = 0;
                for (l = 0; l < m; l++) s += A[l * m + i] * T[l * m + j];
                R[i * m + j] = s - Qxg[i] * K[k * m + j];
            }
        R[n * m + n] += q_u;
        if (k >= 1) {
            C = Cbar + k * 2 * m;
            w = W + k * 2;
            for (i = 0; i < m; i++)
                for (j = 0; j < m; j++)
                    R[i * m + j] += C[i] * w[0] * C[j] + C[m + i] * w[1] * C[m + j];
        }
        for (i = 0; i < m; i++)
            for (j = 0; j < m; j++)
                P[i * m + j] = 0.5 * (R[i * m + j] + R[j * m + i]);
    }
    return 0;
}

/* CtWe: (N+1) x m, Cbar_k^T W_k ebar_k; work: 3 m doubles */
int ilc_riccati_step(size_t N, size_t m, const double *Abar, const double *Bbar,
                     const double *K, const double *Qgg, const double *Pc, const double *Phi,
                     const double *CtWe, const double *u, double q_u,
                     double *kappa, double *g, double *work) {
    size_t i, l, k, n = m - 1;
    double *p = work, *w = p + m, *xi = w + m;
    memcpy(p, CtWe + N * m, m * sizeof(double));
    for (k = N; k-- > 0;) {
        const double *B = Bbar + k * m, *F = Phi + k * m * m, *Kk = K + k * m, *c = CtWe + k * m;
        double s = 0;
        for (i = 0; i < m; i++) w[i] = p[i] - u[k] * Pc[k * m + i];
        for (i = 0; i < m; i++) s += B[i] * w[i];
        kappa[k] = (s - q_u * u[k]) / Qgg[k];
        for (i = 0; i < m; i++) {
            double t = 0;
            for (l = 0; l < m; l++) t += F[i * m + l] * w[l];
            p[i] = t + (q_u * u[k]) * ((i == n ? 1.0 : 0.0) + Kk[i]) + c[i];
        }
    }
    memset(xi, 0, m * sizeof(double));
    for (k = 0; k < N; k++) {
        const double *A = Abar + k * m * m, *B = Bbar + k * m, *Kk = K + k * m;
        double s = 0;
        for (i = 0; i < m; i++) s += Kk[i] * xi[i];
        g[k] = kappa[k] - s;
        for (i = 0; i < m; i++) {
            double t = 0;
            for (l = 0; l < m; l++) t += A[i * m + l] * xi[l];
            w[i] = t + B[i] * g[k];
        }
        memcpy(xi, w, m * sizeof(double));
        xi[n] += u[k];
    }
    return 0;
}

/* the model's output change for an input g, from a zero state (RiccatiSolver.predicted_errors):
 * z(k+1) = A[k] z(k) + B[k] g[k], dy[k] = C2[k+1] z(k+1); A (N, n, n), B (N, n), C2 (N+1, 2, n), dy (N, 2);
 * work: 2 n doubles */
int ilc_ltv_outputs(size_t N, size_t n, const double *A, const double *B, const double *C2,
                    const double *g, double *dy, double *work) {
    size_t i, l, k;
    double *z = work, *w = work + n;
    memset(z, 0, n * sizeof(double));
    for (k = 0; k < N; k++) {
        const double *Ak = A + k * n * n, *Bk = B + k * n, *C = C2 + (k + 1) * 2 * n;
        double s0 = 0, s1 = 0;
        for (i = 0; i < n; i++) {
            double t = 0;
            for (l = 0; l < n; l++) t += Ak[i * n + l] * z[l];
            w[i] = t + Bk[i] * g[k];
        }
        memcpy(z, w, n * sizeof(double));
        for (i = 0; i < n; i++) {
            s0 += C[i] * z[i];
            s1 += C[n + i] * z[i];
        }
        dy[2 * k] = s0;
        dy[2 * k + 1] = s1;
    }
    return 0;
}
