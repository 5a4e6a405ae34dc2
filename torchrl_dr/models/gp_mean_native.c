/* The GP posterior mean mu_n(x, l) = sum_i w_li k_l(x, x_i) in one fused float64 pass.
 *
 * Built and loaded by torchrl_dr/models/gp_mean_native.py (see there for the layout of the
 * arguments). Per kernel group g (outputs with the same length-scales and signal std), query x_j
 * and training point x_i the kernel is
 *     k_g(x_j, x_i) = 2^{y_gji},  y_gji = C_gi + sum_d A_gdi b_gjd - h_gj,
 * with b_gj = x_j / l_g, A_gdi = log2(e) x_id / l_gd, C_gi = log2(e) (log alpha_g^2 - |a_gi|^2 / 2)
 * and h_gj = log2(e) |b_gj|^2 / 2, i.e. log2 of alpha^2 exp(-|a - b|^2 / 2) expanded the way the
 * tiled torch path expands it. The exponent, 2^y and the contraction with w are fused, so no
 * [batch, n] kernel tile is ever written to memory.
 *
 * 2^y: y = k + r with k = round(y) (the 1.5 * 2^52 trick) and r in [-1/2, 1/2]; 2^r by a degree-10
 * polynomial (a Chebyshev fit of 2^r on [-1/2, 1/2], relative error <= 5e-16, i.e. ~2 ulp) and 2^k
 * added to the exponent bits. Below y = -1021 (2^y < 4.5e-308) the term is exactly 0 (the
 * float64 exp would give a denormal or 0); that mask is skipped for a row block whose exponents
 * are all above -1000 by the Cauchy-Schwarz bound y >= min_i C_gi - h_gj - max_i |A_gi| |b_gj|. The caller guarantees finite inputs and y <= 1023,
 * which holds because y <= log2(alpha^2) up to rounding.
 *
 * x86-64 CPUs with AVX2 and FMA take the vectorised path (chosen at run time); every other CPU the
 * scalar loop with libm's exp2. Rows are shared out over OpenMP threads (the process's own
 * runtime: torch's libgomp is already loaded under the same soname, so there is one thread pool).
 */
#include <math.h>
#include <stdint.h>
#if defined(__x86_64__)
#include <immintrin.h>
#define GP_MEAN_X86 1
#endif

#define ROWS 4      /* query rows per block of the vectorised path */
#define MAX_DI 64   /* input dimension bound (the row block's broadcasts live on the stack) */

typedef struct {
    int64_t n, di, ngroups, dout;
    const double *x;        /* [bsz, di] normalised query inputs */
    const double *inv_ls;   /* [ngroups, di] 1 / l_g */
    const double *a_t;      /* [ngroups, di, n] A_g (transposed) */
    const double *c;        /* [ngroups, n] C_g */
    const double *w;        /* [dout, n] w_l, rows ordered by group */
    const int64_t *gstart;  /* [ngroups + 1] the rows of w of group g: gstart[g] .. gstart[g+1] - 1 */
    const int64_t *col;     /* [dout] the output column of each row of w */
    double *out;            /* [bsz, dout] */
    const double *cmin, *anorm; /* [ngroups] min_i C_gi and max_i |A_gi| (padding included: its C keeps the mask on) */
} gp_mean_args;

static const double LOG2E = 1.4426950408889634;

static void rows_scalar(const gp_mean_args *A, int64_t j0, int64_t j1) {
    const int64_t n = A->n, di = A->di;
    for (int64_t j = j0; j < j1; j++) {
        const double *xj = A->x + j * di;
        for (int64_t g = 0; g < A->ngroups; g++) {
            double b[MAX_DI], h = 0.0;
            for (int64_t d = 0; d < di; d++) {
                b[d] = xj[d] * A->inv_ls[g * di + d];
                h += b[d] * b[d];
            }
            h *= 0.5 * LOG2E;
            for (int64_t q = A->gstart[g]; q < A->gstart[g + 1]; q++) A->out[j * A->dout + A->col[q]] = 0.0;
            for (int64_t i = 0; i < n; i++) {
                double y = A->c[g * n + i] - h;
                for (int64_t d = 0; d < di; d++) y += A->a_t[(g * di + d) * n + i] * b[d];
                double e = y < -1021.0 ? 0.0 : exp2(y);
                for (int64_t q = A->gstart[g]; q < A->gstart[g + 1]; q++)
                    A->out[j * A->dout + A->col[q]] += A->w[q * n + i] * e;
            }
        }
    }
}

#ifdef GP_MEAN_X86
__attribute__((target("avx2,fma"), always_inline)) static inline __m256d exp2_pd(__m256d y, const int mask) {
    const __m256d magic = _mm256_set1_pd(6755399441055744.0); /* 1.5 * 2^52: t's low bits hold round(y) */
    __m256d t = _mm256_add_pd(y, magic);
    __m256d r = _mm256_sub_pd(y, _mm256_sub_pd(t, magic)); /* in [-1/2, 1/2], exact */
    __m256d p = _mm256_set1_pd(7.072585949269223e-09);
    p = _mm256_fmadd_pd(p, r, _mm256_set1_pd(1.0208690299958306e-07));
    p = _mm256_fmadd_pd(p, r, _mm256_set1_pd(1.321544258792169e-06));
    p = _mm256_fmadd_pd(p, r, _mm256_set1_pd(1.5252657260200837e-05));
    p = _mm256_fmadd_pd(p, r, _mm256_set1_pd(0.0001540353044173605));
    p = _mm256_fmadd_pd(p, r, _mm256_set1_pd(0.0013333558230164974));
    p = _mm256_fmadd_pd(p, r, _mm256_set1_pd(0.009618129107606888));
    p = _mm256_fmadd_pd(p, r, _mm256_set1_pd(0.05550410866444772));
    p = _mm256_fmadd_pd(p, r, _mm256_set1_pd(0.24022650695910097));
    p = _mm256_fmadd_pd(p, r, _mm256_set1_pd(0.69314718055995));
    p = _mm256_fmadd_pd(p, r, _mm256_set1_pd(1.0));
    __m256i k52 = _mm256_slli_epi64(_mm256_castpd_si256(t), 52); /* round(y) << 52 (mod 2^64) */
    __m256d e = _mm256_castsi256_pd(_mm256_add_epi64(_mm256_castpd_si256(p), k52));
    if (!mask) return e;
    __m256d under = _mm256_cmp_pd(y, _mm256_set1_pd(-1021.0), _CMP_LT_OQ);
    return _mm256_andnot_pd(under, e);
}

/* the sums of one row block of group g for the rows q (and r1 when two) of w */
__attribute__((target("avx2,fma"), always_inline)) static inline void block_sums(
        const gp_mean_args *A, int64_t j, int64_t rows, int64_t g, __m256d bb[ROWS][MAX_DI], const __m256d *h,
        int64_t q, int64_t q2, const int two, const int mask) {
    const int64_t n = A->n, di = A->di;
    const double *cg = A->c + g * n, *ag = A->a_t + g * di * n, *w0 = A->w + q * n, *w1 = A->w + q2 * n;
    __m256d s0[ROWS], s1[ROWS];
    for (int r = 0; r < ROWS; r++) s0[r] = s1[r] = _mm256_setzero_pd();
    for (int64_t i = 0; i < n; i += 8) {
        const __m256d c0 = _mm256_loadu_pd(cg + i), c1 = _mm256_loadu_pd(cg + i + 4);
        __m256d e[ROWS][2];
        for (int r = 0; r < ROWS; r++) {
            e[r][0] = _mm256_sub_pd(c0, h[r]);
            e[r][1] = _mm256_sub_pd(c1, h[r]);
        }
        for (int64_t d = 0; d < di; d++) {
            const __m256d a0 = _mm256_loadu_pd(ag + d * n + i), a1 = _mm256_loadu_pd(ag + d * n + i + 4);
            for (int r = 0; r < ROWS; r++) {
                e[r][0] = _mm256_fmadd_pd(a0, bb[r][d], e[r][0]);
                e[r][1] = _mm256_fmadd_pd(a1, bb[r][d], e[r][1]);
            }
        }
        const __m256d u0 = _mm256_loadu_pd(w0 + i), u1 = _mm256_loadu_pd(w0 + i + 4);
        for (int r = 0; r < ROWS; r++) {
            const __m256d k0 = exp2_pd(e[r][0], mask), k1 = exp2_pd(e[r][1], mask);
            s0[r] = _mm256_fmadd_pd(k1, u1, _mm256_fmadd_pd(k0, u0, s0[r]));
            if (two) {
                const __m256d v0 = _mm256_loadu_pd(w1 + i), v1 = _mm256_loadu_pd(w1 + i + 4);
                s1[r] = _mm256_fmadd_pd(k1, v1, _mm256_fmadd_pd(k0, v0, s1[r]));
            }
        }
    }
    for (int r = 0; r < rows; r++) {
        double v[4];
        _mm256_storeu_pd(v, s0[r]);
        A->out[(j + r) * A->dout + A->col[q]] = (v[0] + v[1]) + (v[2] + v[3]);
        if (two) {
            _mm256_storeu_pd(v, s1[r]);
            A->out[(j + r) * A->dout + A->col[q2]] = (v[0] + v[1]) + (v[2] + v[3]);
        }
    }
}

/* rows j0 .. j1 - 1 of every group; n is a multiple of 8 (the caller pads with C far below -1021, w = 0) */
__attribute__((target("avx2,fma"))) static void rows_avx2(const gp_mean_args *A, int64_t j0, int64_t j1) {
    const int64_t di = A->di;
    __m256d bb[ROWS][MAX_DI];
    for (int64_t j = j0; j < j1; j += ROWS) {
        const int64_t rows = j1 - j < ROWS ? j1 - j : ROWS;
        for (int64_t g = 0; g < A->ngroups; g++) {
            const double *ig = A->inv_ls + g * di;
            __m256d h[ROWS];
            int safe = 1;
            for (int r = 0; r < ROWS; r++) {
                const double *xr = A->x + (j + (r < rows ? r : rows - 1)) * di; /* a short block repeats its last row */
                double hr = 0.0;
                for (int64_t d = 0; d < di; d++) {
                    const double bd = xr[d] * ig[d];
                    bb[r][d] = _mm256_set1_pd(bd);
                    hr += bd * bd;
                }
                h[r] = _mm256_set1_pd(0.5 * LOG2E * hr);
                /* y >= min C - h - max |A_i| |b| (Cauchy-Schwarz): no term can fall below 2^-1021 */
                if (A->cmin[g] - 0.5 * LOG2E * hr - A->anorm[g] * sqrt(hr) < -1000.0) safe = 0;
            }
            const int64_t q0 = A->gstart[g], q1 = A->gstart[g + 1];
            for (int64_t q = q0; q < q1; q += 2) { /* two outputs of the group per pass over i */
                if (safe) {
                    if (q + 1 < q1) block_sums(A, j, rows, g, bb, h, q, q + 1, 1, 0);
                    else block_sums(A, j, rows, g, bb, h, q, q, 0, 0);
                } else {
                    if (q + 1 < q1) block_sums(A, j, rows, g, bb, h, q, q + 1, 1, 1);
                    else block_sums(A, j, rows, g, bb, h, q, q, 0, 1);
                }
            }
        }
    }
}
#endif

/* 1 when this CPU takes the vectorised path */
int gp_mean_vectorized(void) {
#ifdef GP_MEAN_X86
    return __builtin_cpu_supports("avx2") && __builtin_cpu_supports("fma");
#else
    return 0;
#endif
}

/* 1 when built with OpenMP (else every call runs on one thread) */
int gp_mean_openmp(void) {
#ifdef _OPENMP
    return 1;
#else
    return 0;
#endif
}

/* cmin, anorm [ngroups]: min_i C_gi and max_i |A_gi| over every point, padding included (cached by the caller) */
/* mu[j, col[q]] for every query row j < bsz (vectorised where the CPU allows and vectorize is 1,
 * else the scalar loop); returns 0, or -1 for arguments out of range */
int gp_mean(int64_t bsz, int64_t n, int64_t di, int64_t ngroups, int64_t dout, const double *x,
            const double *inv_ls, const double *a_t, const double *c, const double *w, const int64_t *gstart,
            const int64_t *col, const double *cmin, const double *anorm, double *out, int nthreads, int vectorize) {
    if (bsz < 0 || n <= 0 || n % 8 || di <= 0 || di > MAX_DI || ngroups <= 0 || nthreads < 1) return -1;
    const gp_mean_args A = {n, di, ngroups, dout, x, inv_ls, a_t, c, w, gstart, col, out, cmin, anorm};
    const int vec = vectorize && gp_mean_vectorized();
    const int64_t blocks = (bsz + ROWS - 1) / ROWS;
    #pragma omp parallel for schedule(static) num_threads(nthreads) if (nthreads > 1 && blocks > 1)
    for (int64_t blk = 0; blk < blocks; blk++) {
        const int64_t j0 = blk * ROWS, j1 = j0 + ROWS < bsz ? j0 + ROWS : bsz;
#ifdef GP_MEAN_X86
        if (vec) { rows_avx2(&A, j0, j1); continue; }
#endif
        rows_scalar(&A, j0, j1);
    }
    return 0;
}
