/*
 * The primal-dual active-set method of the kkt-riccati solver on one stage-wise QP
 * (solvers/kkt/_riccati_kernels.py: riccati_factor, riccati_solve, _riccati_column,
 * active_set_staged), for sizes fixed at compile time.
 *
 * Problem, stages k = 0..N:
 *
 *   min  sum_k 1/2 x_k' Q_k x_k + q_k' x_k  +  sum_{k<N} 1/2 w_k' R_k w_k + r_k' w_k
 *   s.t. x_{k+1} = A_k x_k + B_k w_k + c_k            (multipliers lam_k)
 *        lb_j <= (row j) <= ub_j                      (multipliers y_j, y >= 0 at an upper bound)
 *
 * with the bound rows in the canonical order: x rows ((N+1) nx), w rows (N nw), C rows
 * ((N+1) nc, row i of stage k is C_k[i] x_k); +-INFINITY where a row has no bound and
 * lb == ub for an equality row. The LQ problem without bounds is factored once by the
 * Riccati recursion (the comment of _riccati_kernels.py states it) and solved for z_0;
 * each held row j adds the column c_j = -M F_j' (one partial Riccati solve, cached for the
 * call) and the working-set solution is z = z_0 + sum nu_j c_j with the Schur complement
 * S nu = F z_0 - f, S = F M F' (Cholesky). The working set is updated as the Python kernel
 * does: all rows at once for the first KR_FULL_PASSES passes, then one row per pass.
 *
 * Needs before it: the type `real`, the macros R(), R_SQRT, R_FABS, INFINITY (<math.h>)
 * and the solver's data kr_qp of riccati_active_set.h. With KR_B_IDENTITY (B_k = I,
 * nw = nx) the products with B are skipped: the terms with a zero of B add nothing, so the
 * numbers are those of the general code. No dynamic memory, no recursion,
 * no variable-length arrays.
 */

/* the loops over a stage's 4 (nx, nw) entries are unrolled (GCC's pragma through C99's
   _Pragma; empty for other compilers): the same operations in the same order */
#ifndef KR_UNROLL
#if defined(__GNUC__) && !defined(__clang__)
#define KR_UNROLL _Pragma("GCC unroll 4")
#else
#define KR_UNROLL
#endif
#endif

/* R_k and r_k: the data's, or a constant R and r = 0 (KR_CONST_RW) */
#ifdef KR_CONST_RW
#define KR_RW(s, k, i, j) KR_CONST_RW[i][j]
static const real kr_zero_r[KR_N][KR_NW];
#define KR_R_TERMS(s) kr_zero_r
#else
#define KR_RW(s, k, i, j) ((s)->Rw[k][i][j])
#define KR_R_TERMS(s) ((const real (*)[KR_NW])(s)->r)
#endif

/* passes that update every row at once; later passes change one row */
#define KR_FULL_PASSES 4
/* smallest squared pivot of the Schur factor, relative to its largest diagonal entry */
#define KR_SCHUR_PIVOT R(1e-12)
/* kinds of bound rows */
#define KR_ROW_X 0
#define KR_ROW_W 1
#define KR_ROW_C 2
/* return codes of kr_active_set */
#define KR_SOLVED 1
#define KR_FALLBACK (-1)


/* M = L L' (lower L, row strides ldm, ldl; L may be M itself: only M's lower triangle is
   read, each entry before L overwrites it); 0 when M is not numerically positive definite */
static int kr_cholesky(int n, const real *M, int ldm, real *L, int ldl)
{
    int i, j, k;
    for (j = 0; j < n; ++j) {
        real d = M[j * ldm + j];
        real ljj;
        KR_UNROLL
        for (k = 0; k < j; ++k) {
            d -= L[j * ldl + k] * L[j * ldl + k];
        }
        if (!(d > R(0.0))) {
            return 0;
        }
        ljj = R_SQRT(d);
        L[j * ldl + j] = ljj;
        for (i = j + 1; i < n; ++i) {
            real acc = M[i * ldm + j];
            KR_UNROLL
            for (k = 0; k < j; ++k) {
                acc -= L[i * ldl + k] * L[j * ldl + k];
            }
            L[i * ldl + j] = acc / ljj;
        }
        KR_UNROLL
        for (i = 0; i < j; ++i) {
            L[i * ldl + j] = R(0.0);
        }
    }
    return 1;
}

/* kr_cholesky of a stage block, n = KR_NW (KR_NX when nx_size): its loops unrolled */
static int kr_cholesky_stage(int nx_size, const real *M, real *L)
{
    const int n = nx_size ? KR_NX : KR_NW;
    int i, j, k;
    KR_UNROLL
    for (j = 0; j < n; ++j) {
        real d = M[j * n + j];
        real ljj;
        KR_UNROLL
        for (k = 0; k < j; ++k) {
            d -= L[j * n + k] * L[j * n + k];
        }
        if (!(d > R(0.0))) {
            return 0;
        }
        ljj = R_SQRT(d);
        L[j * n + j] = ljj;
        KR_UNROLL
        for (i = j + 1; i < n; ++i) {
            real acc = M[i * n + j];
            KR_UNROLL
            for (k = 0; k < j; ++k) {
                acc -= L[i * n + k] * L[j * n + k];
            }
            L[i * n + j] = acc / ljj;
        }
        KR_UNROLL
        for (i = 0; i < j; ++i) {
            L[i * n + j] = R(0.0);
        }
    }
    return 1;
}

/* out = (L L')^{-1} b (b and out distinct) */
static void kr_chol_solve(int n, const real *L, int ldl, const real *b, real *out)
{
    int i, k;
    for (i = 0; i < n; ++i) {
        real acc = b[i];
        KR_UNROLL
        for (k = 0; k < i; ++k) {
            acc -= L[i * ldl + k] * out[k];
        }
        out[i] = acc / L[i * ldl + i];
    }
    for (i = n - 1; i >= 0; --i) {
        real acc = out[i];
        for (k = i + 1; k < n; ++k) {
            acc -= L[k * ldl + i] * out[k];
        }
        out[i] = acc / L[i * ldl + i];
    }
}

/* v = -(L L')^{-1} v in place, L the n x n factor of a stage (as riccati_solve writes it) */
static void kr_neg_chol_solve_inplace(int n, const real *L, real *v)
{
    int i, l;
    KR_UNROLL
    for (i = 0; i < n; ++i) {
        real acc = v[i];
        KR_UNROLL
        for (l = 0; l < i; ++l) {
            acc -= L[i * n + l] * v[l];
        }
        v[i] = acc / L[i * n + i];
    }
    KR_UNROLL
    for (i = n - 1; i >= 0; --i) {
        real acc = v[i];
        KR_UNROLL
        for (l = i + 1; l < n; ++l) {
            acc -= L[l * n + i] * v[l];
        }
        v[i] = acc / L[i * n + i];
    }
    KR_UNROLL
    for (i = 0; i < n; ++i) {
        v[i] = -v[i];
    }
}

/* Qt_k = Q_k + Gx' W Gx into P_k (Wx null: W = 0) */
static void kr_stage_hessian(kr_qp *s, const real (*Wx)[KR_MXW], int k)
{
    int i, j, c;
    KR_UNROLL
    for (i = 0; i < KR_NX; ++i) {
        KR_UNROLL
        for (j = 0; j < KR_NX; ++j) {
            s->Pm[k][i][j] = s->Q[k][i][j];
        }
        if (Wx) {
            s->Pm[k][i][i] += Wx[k][i] + Wx[k][KR_NX + i];
        }
    }
    if (!Wx) {
        return;
    }
    for (c = 0; c < KR_NC; ++c) {
        real wc = Wx[k][2 * KR_NX + c] + Wx[k][2 * KR_NX + KR_NC + c];
        if (wc != R(0.0)) {
            KR_UNROLL
            for (i = 0; i < KR_NX; ++i) {
                real f = wc * s->C[k][c][i];
                KR_UNROLL
                for (j = 0; j < KR_NX; ++j) {
                    s->Pm[k][i][j] += f * s->C[k][c][j];
                }
            }
        }
    }
}

/* Backward pass: P_k, K_k, the factors of H_ww and of P_0, with the barrier weights Wx, Ww
   of the interior point (null: none, the active-set method's factorization).
   0 when a pivot is not positive (the LQ problem is not convex). */
static int kr_riccati_factor(kr_qp *s, const real (*Wx)[KR_MXW], const real (*Ww)[KR_MWW])
{
    real F[KR_NX][KR_NX];
    real Gm[KR_NX][KR_NW];
    real H[KR_NW][KR_NW];
    int k, i, j, l;
    kr_stage_hessian(s, Wx, KR_N);
    for (k = KR_N - 1; k >= 0; --k) {
        real (*Pk)[KR_NX] = s->Pm[k];
        real (*Pn)[KR_NX] = s->Pm[k + 1];
        real (*Kk)[KR_NX] = s->Kg[k];
        real (*Lk)[KR_NW] = s->Lww[k];
        kr_stage_hessian(s, Wx, k);
        /* F = P_{k+1} A_k, Gm = P_{k+1} B_k */
        KR_UNROLL
        for (i = 0; i < KR_NX; ++i) {
            KR_UNROLL
            for (j = 0; j < KR_NX; ++j) {
                real acc = R(0.0);
                KR_UNROLL
                for (l = 0; l < KR_NX; ++l) {
                    acc += Pn[i][l] * s->A[k][l][j];
                }
                F[i][j] = acc;
            }
            KR_UNROLL
            for (j = 0; j < KR_NW; ++j) {
#if KR_B_IDENTITY
                Gm[i][j] = R(0.0) + Pn[i][j];
#else
                real acc = R(0.0);
                KR_UNROLL
                for (l = 0; l < KR_NX; ++l) {
                    acc += Pn[i][l] * s->B[k][l][j];
                }
                Gm[i][j] = acc;
#endif
            }
        }
        /* H_ww = R_k + B'Gm, symmetrized */
        KR_UNROLL
        for (i = 0; i < KR_NW; ++i) {
            KR_UNROLL
            for (j = 0; j < KR_NW; ++j) {
                real acc = KR_RW(s, k, i, j);
#if KR_B_IDENTITY
                acc += Gm[i][j];
#else
                KR_UNROLL
                for (l = 0; l < KR_NX; ++l) {
                    acc += s->B[k][l][i] * Gm[l][j];
                }
#endif
                H[i][j] = acc;
            }
            if (Ww) {
                H[i][i] += Ww[k][i] + Ww[k][KR_NW + i];
            }
        }
        KR_UNROLL
        for (i = 0; i < KR_NW; ++i) {
            KR_UNROLL
            for (j = 0; j < i; ++j) {
                real v = R(0.5) * (H[i][j] + H[j][i]);
                H[i][j] = v;
                H[j][i] = v;
            }
        }
        if (!kr_cholesky_stage(0, &H[0][0], &Lk[0][0])) {
            return 0;
        }
        /* H_xx = Q + A'F into P_k; H_wx = B'F into K_k, then K = -H_ww^-1 H_wx */
        KR_UNROLL
        for (i = 0; i < KR_NX; ++i) {
            KR_UNROLL
            for (j = 0; j < KR_NX; ++j) {
                real acc = R(0.0);
                KR_UNROLL
                for (l = 0; l < KR_NX; ++l) {
                    acc += s->A[k][l][i] * F[l][j];
                }
                Pk[i][j] += acc;
            }
        }
        KR_UNROLL
        for (i = 0; i < KR_NW; ++i) {
            KR_UNROLL
            for (j = 0; j < KR_NX; ++j) {
#if KR_B_IDENTITY
                Kk[i][j] = R(0.0) + F[i][j];
#else
                real acc = R(0.0);
                KR_UNROLL
                for (l = 0; l < KR_NX; ++l) {
                    acc += s->B[k][l][i] * F[l][j];
                }
                Kk[i][j] = acc;
#endif
            }
        }
        KR_UNROLL
        for (j = 0; j < KR_NX; ++j) {
            KR_UNROLL
            for (i = 0; i < KR_NW; ++i) {
                real acc = -Kk[i][j];
                KR_UNROLL
                for (l = 0; l < i; ++l) {
                    acc -= Lk[i][l] * Kk[l][j];
                }
                Kk[i][j] = acc / Lk[i][i];
            }
            KR_UNROLL
            for (i = KR_NW - 1; i >= 0; --i) {
                real acc = Kk[i][j];
                KR_UNROLL
                for (l = i + 1; l < KR_NW; ++l) {
                    acc -= Lk[l][i] * Kk[l][j];
                }
                Kk[i][j] = acc / Lk[i][i];
            }
        }
        /* P_k = H_xx - (L'K)'(L'K), symmetric; (L'K)' into Gm */
        KR_UNROLL
        for (i = 0; i < KR_NW; ++i) {
            KR_UNROLL
            for (j = 0; j < KR_NX; ++j) {
                real acc = R(0.0);
                KR_UNROLL
                for (l = i; l < KR_NW; ++l) {
                    acc += Lk[l][i] * Kk[l][j];
                }
                Gm[j][i] = acc;
            }
        }
        KR_UNROLL
        for (i = 0; i < KR_NX; ++i) {
            for (j = 0; j <= i; ++j) {
                real acc = R(0.0);
                real v;
                KR_UNROLL
                for (l = 0; l < KR_NW; ++l) {
                    acc += Gm[i][l] * Gm[j][l];
                }
                v = R(0.5) * (Pk[i][j] + Pk[j][i]) - acc;
                Pk[i][j] = v;
                Pk[j][i] = v;
            }
        }
    }
    return kr_cholesky_stage(1, &s->Pm[0][0][0], &s->L0[0][0]);
}

/* The LQ problem with the linear terms g (N+1, nx), h (N, nw) and the offsets e (N, nx) on the
   factorization of kr_riccati_factor, into dx (N+1, nx), dw (N, nw), dlam (N, nx) */
static void kr_riccati_solve(kr_qp *s, const real (*g)[KR_NX], const real (*h)[KR_NW], const real (*e)[KR_NX],
                             real (*dx)[KR_NX], real (*dw)[KR_NW], real (*dlam)[KR_NX])
{
    real u[KR_NX];
    real hw[KR_NW];
    int k, i, j, l;
    KR_UNROLL
    for (i = 0; i < KR_NX; ++i) {
        s->pv[KR_N][i] = g[KR_N][i];
    }
    for (k = KR_N - 1; k >= 0; --k) {
        KR_UNROLL
        for (i = 0; i < KR_NX; ++i) {
            real acc = s->pv[k + 1][i];
            KR_UNROLL
            for (j = 0; j < KR_NX; ++j) {
                acc += s->Pm[k + 1][i][j] * e[k][j];
            }
            u[i] = acc;
        }
        KR_UNROLL
        for (i = 0; i < KR_NW; ++i) {
            real acc = h[k][i];
#if KR_B_IDENTITY
            acc += u[i];
#else
            KR_UNROLL
            for (l = 0; l < KR_NX; ++l) {
                acc += s->B[k][l][i] * u[l];
            }
#endif
            hw[i] = acc;
            s->kff[k][i] = acc;
        }
        kr_neg_chol_solve_inplace(KR_NW, &s->Lww[k][0][0], s->kff[k]);
        KR_UNROLL
        for (i = 0; i < KR_NX; ++i) {
            real acc = g[k][i];
            KR_UNROLL
            for (l = 0; l < KR_NX; ++l) {
                acc += s->A[k][l][i] * u[l];
            }
            KR_UNROLL
            for (l = 0; l < KR_NW; ++l) {
                acc += s->Kg[k][l][i] * hw[l];
            }
            s->pv[k][i] = acc;
        }
    }
    KR_UNROLL
    for (i = 0; i < KR_NX; ++i) {
        dx[0][i] = s->pv[0][i];
    }
    kr_neg_chol_solve_inplace(KR_NX, &s->L0[0][0], dx[0]);
    for (k = 0; k < KR_N; ++k) {
        KR_UNROLL
        for (i = 0; i < KR_NW; ++i) {
            real acc = s->kff[k][i];
            KR_UNROLL
            for (j = 0; j < KR_NX; ++j) {
                acc += s->Kg[k][i][j] * dx[k][j];
            }
            dw[k][i] = acc;
        }
        KR_UNROLL
        for (i = 0; i < KR_NX; ++i) {
            real acc = e[k][i];
            KR_UNROLL
            for (j = 0; j < KR_NX; ++j) {
                acc += s->A[k][i][j] * dx[k][j];
            }
#if KR_B_IDENTITY
            acc += dw[k][i];
#else
            KR_UNROLL
            for (j = 0; j < KR_NW; ++j) {
                acc += s->B[k][i][j] * dw[k][j];
            }
#endif
            dx[k + 1][i] = acc;
        }
#if KR_DUALS
        KR_UNROLL
        for (i = 0; i < KR_NX; ++i) {
            real acc = s->pv[k + 1][i];
            KR_UNROLL
            for (j = 0; j < KR_NX; ++j) {
                acc += s->Pm[k + 1][i][j] * dx[k + 1][j];
            }
            dlam[k][i] = acc;
        }
#else
        (void)dlam;
#endif
    }
}

/* kind, stage and index within the stage of bound row j */
static void kr_row_of(int j, int *kind, int *k, int *i)
{
    if (j < KR_N1 * KR_NX) {
        *kind = KR_ROW_X;
        *k = j / KR_NX;
        *i = j % KR_NX;
    } else if (j < KR_N1 * KR_NX + KR_N * KR_NW) {
        j -= KR_N1 * KR_NX;
        *kind = KR_ROW_W;
        *k = j / KR_NW;
        *i = j % KR_NW;
    } else {
        j -= KR_N1 * KR_NX + KR_N * KR_NW;
        *kind = KR_ROW_C;
        *k = j / KR_NCA;
        *i = j % KR_NCA;
    }
}

/* value of row (kind, k, i) at the point (X, W) */
static real kr_row_value(const kr_qp *s, int kind, int k, int i, const real (*X)[KR_NX], const real (*W)[KR_NW])
{
    real acc = R(0.0);
    int l;
    if (kind == KR_ROW_X) {
        return X[k][i];
    }
    if (kind == KR_ROW_W) {
        return W[k][i];
    }
    KR_UNROLL
    for (l = 0; l < KR_NX; ++l) {
        acc += s->C[k][i][l] * X[k][l];
    }
    return acc;
}

/* Column col: c_j = -M F_j' for bound row (kind, kj, ij); the backward pass starts at kj */
static void kr_riccati_column(kr_qp *s, int kind, int kj, int ij, int col)
{
    real (*cx)[KR_NX] = s->cx[col];
    real (*cw)[KR_NW] = s->cw[col];
#if KR_DUALS
    real (*cl)[KR_NX] = s->cl[col];
#endif
    real hw[KR_NW];
    real u[KR_NX];
    int k, i, j, l;
    if (kind == KR_ROW_W) {
        KR_UNROLL
        for (i = 0; i < KR_NW; ++i) {
            s->kff[kj][i] = (i == ij) ? R(1.0) : R(0.0);
        }
        kr_neg_chol_solve_inplace(KR_NW, &s->Lww[kj][0][0], s->kff[kj]);
        KR_UNROLL
        for (i = 0; i < KR_NX; ++i) {
            s->pv[kj][i] = s->Kg[kj][ij][i];
        }
    } else {
        KR_UNROLL
        for (i = 0; i < KR_NX; ++i) {
            s->pv[kj][i] = (kind == KR_ROW_X) ? ((i == ij) ? R(1.0) : R(0.0)) : s->C[kj][ij][i];
        }
        if (kj < KR_N) {
            KR_UNROLL
            for (i = 0; i < KR_NW; ++i) {
                s->kff[kj][i] = R(0.0);
            }
        }
    }
    for (k = kj - 1; k >= 0; --k) {
        KR_UNROLL
        for (i = 0; i < KR_NW; ++i) {
#if KR_B_IDENTITY
            real acc = R(0.0) + s->pv[k + 1][i];
#else
            real acc = R(0.0);
            KR_UNROLL
            for (l = 0; l < KR_NX; ++l) {
                acc += s->B[k][l][i] * s->pv[k + 1][l];
            }
#endif
            hw[i] = acc;
            s->kff[k][i] = acc;
        }
        kr_neg_chol_solve_inplace(KR_NW, &s->Lww[k][0][0], s->kff[k]);
        KR_UNROLL
        for (i = 0; i < KR_NX; ++i) {
            real acc = R(0.0);
            KR_UNROLL
            for (l = 0; l < KR_NX; ++l) {
                acc += s->A[k][l][i] * s->pv[k + 1][l];
            }
            KR_UNROLL
            for (l = 0; l < KR_NW; ++l) {
                acc += s->Kg[k][l][i] * hw[l];
            }
            u[i] = acc;
        }
        KR_UNROLL
        for (i = 0; i < KR_NX; ++i) {
            s->pv[k][i] = u[i];
        }
    }
    KR_UNROLL
    for (i = 0; i < KR_NX; ++i) {
        cx[0][i] = s->pv[0][i];
    }
    kr_neg_chol_solve_inplace(KR_NX, &s->L0[0][0], cx[0]);
    for (k = 0; k < KR_N; ++k) {
        KR_UNROLL
        for (i = 0; i < KR_NW; ++i) {
            real acc = (k <= kj) ? s->kff[k][i] : R(0.0);
            KR_UNROLL
            for (j = 0; j < KR_NX; ++j) {
                acc += s->Kg[k][i][j] * cx[k][j];
            }
            cw[k][i] = acc;
        }
        KR_UNROLL
        for (i = 0; i < KR_NX; ++i) {
            real acc = R(0.0);
            KR_UNROLL
            for (j = 0; j < KR_NX; ++j) {
                acc += s->A[k][i][j] * cx[k][j];
            }
#if KR_B_IDENTITY
            acc += cw[k][i];
#else
            KR_UNROLL
            for (j = 0; j < KR_NW; ++j) {
                acc += s->B[k][i][j] * cw[k][j];
            }
#endif
            cx[k + 1][i] = acc;
        }
#if KR_DUALS
        KR_UNROLL
        for (i = 0; i < KR_NX; ++i) {
            real acc = (k + 1 <= kj) ? s->pv[k + 1][i] : R(0.0);
            KR_UNROLL
            for (j = 0; j < KR_NX; ++j) {
                acc += s->Pm[k + 1][i][j] * cx[k + 1][j];
            }
            cl[k][i] = acc;
        }
#endif
    }
}

/* Schur system of the na held rows: S nu = F z_0 - f; 0 when it is singular */
static int kr_schur(kr_qp *s, int na)
{
    int a, b;
    real s_max = R(0.0);
    real l_min = INFINITY;
    for (a = 0; a < na; ++a) {
        int ja = s->rows[a];
        int kind, k, i;
        kr_row_of(ja, &kind, &k, &i);
        s->nu[a] = kr_row_value(s, kind, k, i, (const real (*)[KR_NX])s->x0, (const real (*)[KR_NW])s->w0)
                   - (s->act[ja] > 0 ? s->ub[ja] : s->lb[ja]);
        for (b = 0; b < na; ++b) {
            int cb = s->col_of[s->rows[b]];
            s->S[a][b] = -kr_row_value(s, kind, k, i, (const real (*)[KR_NX])s->cx[cb],
                                       (const real (*)[KR_NW])s->cw[cb]);
        }
    }
    for (a = 0; a < na; ++a) {
        for (b = 0; b < a; ++b) {
            real v = R(0.5) * (s->S[a][b] + s->S[b][a]);
            s->S[a][b] = v;
            s->S[b][a] = v;
        }
    }
    if (na == 0) {
        return 1;
    }
    for (a = 0; a < na; ++a) {
        if (s->S[a][a] > s_max) {
            s_max = s->S[a][a];
        }
    }
    if (!kr_cholesky(na, &s->S[0][0], KR_CAP, &s->S[0][0], KR_CAP)) {
        return 0;
    }
    /* dependent held rows (a singular S) are not always caught by a zero pivot */
    for (a = 0; a < na; ++a) {
        real d = s->S[a][a] * s->S[a][a];
        if (d < l_min) {
            l_min = d;
        }
    }
    if (l_min <= KR_SCHUR_PIVOT * s_max) {
        return 0;
    }
    for (a = 0; a < na; ++a) {
        s->work[a] = s->nu[a];
    }
    kr_chol_solve(na, &s->S[0][0], KR_CAP, s->work, s->nu);
    return 1;
}

/* z = z_0 + sum_b nu_b c_b */
static void kr_combine(kr_qp *s, int na)
{
    int b, k, i;
    for (k = 0; k < KR_N1; ++k) {
        KR_UNROLL
        for (i = 0; i < KR_NX; ++i) {
            s->x[k][i] = s->x0[k][i];
        }
    }
    for (k = 0; k < KR_N; ++k) {
        KR_UNROLL
        for (i = 0; i < KR_NW; ++i) {
            s->w[k][i] = s->w0[k][i];
        }
#if KR_DUALS
        KR_UNROLL
        for (i = 0; i < KR_NX; ++i) {
            s->lam[k][i] = s->l0[k][i];
        }
#endif
    }
    for (b = 0; b < na; ++b) {
        int cb = s->col_of[s->rows[b]];
        real nb = s->nu[b];
        for (k = 0; k < KR_N1; ++k) {
            KR_UNROLL
            for (i = 0; i < KR_NX; ++i) {
                s->x[k][i] += nb * s->cx[cb][k][i];
            }
        }
        for (k = 0; k < KR_N; ++k) {
            KR_UNROLL
            for (i = 0; i < KR_NW; ++i) {
                s->w[k][i] += nb * s->cw[cb][k][i];
            }
#if KR_DUALS
            KR_UNROLL
            for (i = 0; i < KR_NX; ++i) {
                s->lam[k][i] += nb * s->cl[cb][k][i];
            }
#endif
        }
    }
}

/* Release held rows whose multiplier has the wrong sign (all of them, or with `single`
   the worst one); the multipliers into y. Returns whether the working set changed. */
static int kr_release(kr_qp *s, int na, real eps_abs, real eps_rel, int single)
{
    int a, j;
    int changed = 0;
    int worst_row = -1;
    real worst = R(0.0);
    real ymax = R(0.0);
    real y_tol;
    for (a = 0; a < na; ++a) {
        real m = R_FABS(s->nu[a]);
        if (m > ymax) {
            ymax = m;
        }
    }
    y_tol = eps_abs + eps_rel * ymax;
#if KR_DUALS
    for (j = 0; j < KR_MR; ++j) {
        s->y[j] = R(0.0);
    }
#endif
    for (a = 0; a < na; ++a) {
        real wrong;
        j = s->rows[a];
#if KR_DUALS
        s->y[j] = s->nu[a];
#endif
        if (s->lb[j] == s->ub[j]) {
            continue;
        }
        wrong = s->act[j] > 0 ? -s->nu[a] : s->nu[a];
        if (wrong > y_tol) {
            if (single) {
                if (wrong > worst) {
                    worst = wrong;
                    worst_row = j;
                }
            } else {
                s->act[j] = 0;
                changed = 1;
            }
        }
    }
    if (single && worst_row >= 0) {
        s->act[worst_row] = 0;
        changed = 1;
    }
    return changed;
}

/* Hold the free rows the point violates (all of them, or with `single` the most violated
   one). Returns whether the working set changed. Stage by stage, the row values inline. */
static int kr_add_violated(kr_qp *s, real eps_abs, real eps_rel, int single)
{
    int j = 0, kind, k, i, l;
    int changed = 0;
    int worst_row = -1;
    int worst_side = 0;
    real worst = R(0.0);
    for (kind = 0; kind < 3; ++kind) {
        int n_st = kind == KR_ROW_W ? KR_N : KR_N1;
        int width = kind == KR_ROW_X ? KR_NX : (kind == KR_ROW_W ? KR_NW : KR_NC);
        for (k = 0; k < n_st; ++k) {
            for (i = 0; i < width; ++i, ++j) {
                real ub = s->ub[j];
                real lb = s->lb[j];
                real v, over, under;
                if (s->act[j] != 0 || (ub == INFINITY && lb == -INFINITY)) {
                    continue;
                }
                if (kind == KR_ROW_X) {
                    v = s->x[k][i];
                } else if (kind == KR_ROW_W) {
                    v = s->w[k][i];
                } else {
                    v = R(0.0);
                    KR_UNROLL
                    for (l = 0; l < KR_NX; ++l) {
                        v += s->C[k][i][l] * s->x[k][l];
                    }
                }
                over = v - ub - eps_abs - eps_rel * R_FABS(ub);
                under = lb - eps_abs - eps_rel * R_FABS(lb) - v;
                if (over > R(0.0) || under > R(0.0)) {
                    int side = over > R(0.0) ? 1 : -1;
                    real viol = over > R(0.0) ? over : under;
                    if (single) {
                        if (viol > worst) {
                            worst = viol;
                            worst_row = j;
                            worst_side = side;
                        }
                    } else {
                        s->act[j] = (signed char)side;
                        changed = 1;
                    }
                }
            }
        }
    }
    if (single && worst_row >= 0) {
        s->act[worst_row] = (signed char)worst_side;
        changed = 1;
    }
    return changed;
}

/* The held rows sit on their bounds (else the working set was inconsistent) */
static int kr_held_on_bounds(const kr_qp *s, int na, real eps_abs, real eps_rel)
{
    int a;
    for (a = 0; a < na; ++a) {
        int j = s->rows[a];
        int kind, k, i;
        real f = s->act[j] > 0 ? s->ub[j] : s->lb[j];
        real v;
        kr_row_of(j, &kind, &k, &i);
        v = kr_row_value(s, kind, k, i, (const real (*)[KR_NX])s->x, (const real (*)[KR_NW])s->w);
        if (R_FABS(v - f) > R(10.0) * (eps_abs + eps_rel * R_FABS(f))) {
            return 0;
        }
    }
    return 1;
}

/* Solve the window in s warm started from s->act (see the comment at the top).
   Returns KR_SOLVED or KR_FALLBACK (a non-convex stage, a singular working set, more than
   KR_CAP held rows or columns, max_iter passes that do not settle); *iterations: passes. */
static int kr_active_set(kr_qp *s, real eps_abs, real eps_rel, int max_iter, int *iterations)
{
    int it, j, a;
    s->ncol = 0;
    *iterations = 0;
    if (!kr_riccati_factor(s, 0, 0)) {
        return KR_FALLBACK;
    }
    kr_riccati_solve(s, (const real (*)[KR_NX])s->q, KR_R_TERMS(s), (const real (*)[KR_NX])s->c, s->x0, s->w0,
                     s->l0);
    for (j = 0; j < KR_MR; ++j) {
        s->col_of[j] = -1;
        if (s->lb[j] == s->ub[j]) {
            s->act[j] = 1; /* an equality row is always held */
        } else if ((s->act[j] > 0 && s->ub[j] == INFINITY) || (s->act[j] < 0 && s->lb[j] == -INFINITY)) {
            s->act[j] = 0;
        }
    }
    for (it = 0; it < max_iter; ++it) {
        int na = 0;
        int single = it >= KR_FULL_PASSES;
        int changed;
        *iterations = it;
        for (j = 0; j < KR_MR; ++j) {
            if (s->act[j] != 0) {
                if (na >= KR_CAP) {
                    return KR_FALLBACK;
                }
                s->rows[na] = (short)j;
                ++na;
            }
        }
        for (a = 0; a < na; ++a) {
            int kind, k, i;
            j = s->rows[a];
            if (s->col_of[j] >= 0) {
                continue;
            }
            if (s->ncol >= KR_CAP) {
                return KR_FALLBACK;
            }
            kr_row_of(j, &kind, &k, &i);
            kr_riccati_column(s, kind, k, i, s->ncol);
            s->col_of[j] = (short)s->ncol;
            ++s->ncol;
        }
        if (!kr_schur(s, na)) {
            return KR_FALLBACK;
        }
        kr_combine(s, na);
        changed = kr_release(s, na, eps_abs, eps_rel, single);
        if (!(single && changed)) {
            changed = kr_add_violated(s, eps_abs, eps_rel, single) || changed;
        }
        if (!changed) {
            *iterations = it + 1;
            return kr_held_on_bounds(s, na, eps_abs, eps_rel) ? KR_SOLVED : KR_FALLBACK;
        }
    }
    *iterations = max_iter;
    return KR_FALLBACK;
}
