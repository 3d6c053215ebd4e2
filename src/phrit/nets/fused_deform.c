/* The inference layer's DeformNets and skinning blend in one pass (phrit.nets.fused).
 *
 * No autograd, float32, CPU. For every slot s (Q part-local points of part p = slot_part[s])
 * of every hand b, the points go through the part's skip-form DeformNet -- stages of
 * Linear(3 + C, H) -> softplus -> Linear(H, 3), one hidden layer each -- with the hidden
 * activations in registers instead of (B, P, N, H) tensors, and are then blended into the
 * posed vertices: verts[b, v] += w (R_p y + t_p).
 *
 * The weights come folded by phrit.nets.fused (beta applied; the conditioning already in the
 * per-(hand, part) first-layer bias), so with y in network units (metres / point_scale) a
 * stage is
 *     u = y0 w0[0] + y1 w0[1] + y2 w0[2] + b0[b]       (H,)
 *     y += softplus_1(u) w1 + b1                         (3,)
 *
 * softplus_1(u) = max(u, 0) + log1p(exp(-|u|)) is two polynomials, so the loop vectorises with
 * no libm call: 2^f on [0, 1) (degree 6, relative error 1e-7) and log1p on [0, 1] (degree 8,
 * absolute error 2e-7); |u| is capped at 87, where exp(-|u|) is still a normal float (its
 * log1p is far below the result's resolution).  With AVX2 + FMA, 16 points go through all
 * stages at once in registers (two interleaved 8-lane blocks); otherwise, and for a slot's
 * remainder, a portable loop that the compiler vectorises as it can.
 *
 * Threads: OpenMP, num_threads passed by the caller (torch.get_num_threads()).
 */
#include <math.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

#if defined(__AVX2__) && defined(__FMA__)
#include <immintrin.h>
#define PHRIT_AVX2 1
#endif

#define PHRIT_MAX_Q 1024

/* exp(-a) for a in [0, 87]: 2^t, t = -a log2(e), as 2^floor(t) times a degree-6 2^f */
static inline float exp_neg(float a) {
    const float t = -a * 1.4426950408889634f; /* t in [-125.6, 0] */
    const float n = floorf(t);
    const float f = t - n; /* [0, 1) */
    float p = 0.000218712582074184f;
    p = p * f + 0.0012382412400973064f;
    p = p * f + 0.00968618724066469f;
    p = p * f + 0.055478911548749364f;
    p = p * f + 0.24023109713718913f;
    p = p * f + 0.6931468376371382f;
    p = p * f + 1.0000000061614156f;
    const int32_t bits = ((int32_t)n + 127) << 23;
    float scale;
    memcpy(&scale, &bits, sizeof(scale));
    return p * scale; /* (0, 1] */
}

/* log1p(e) for e in [0, 1], degree 8 */
static inline float log1p_unit(float e) {
    float l = -0.006074808083615455f;
    l = l * e + 0.034418214600372254f;
    l = l * e - 0.09231295801723789f;
    l = l * e + 0.16478260299026642f;
    l = l * e - 0.2391901644658728f;
    l = l * e + 0.3313338129225977f;
    l = l * e - 0.49980112728861054f;
    l = l * e + 0.999991451478632f;
    l = l * e + 9.092255220943812e-08f;
    return l;
}

static inline float softplus_unit(float u) {
    float a = fabsf(u);
    a = a < 87.0f ? a : 87.0f;
    return (u > 0.0f ? u : 0.0f) + log1p_unit(exp_neg(a));
}

#ifdef PHRIT_AVX2
/* softplus_unit on 8 lanes: the same polynomials */
static inline __m256 softplus_unit8(__m256 u) {
    const __m256 abs_mask = _mm256_castsi256_ps(_mm256_set1_epi32(0x7fffffff));
    const __m256 a = _mm256_min_ps(_mm256_and_ps(u, abs_mask), _mm256_set1_ps(87.0f));
    const __m256 t = _mm256_mul_ps(a, _mm256_set1_ps(-1.4426950408889634f));
    const __m256 n = _mm256_floor_ps(t);
    const __m256 f = _mm256_sub_ps(t, n);
    __m256 p = _mm256_set1_ps(0.000218712582074184f);
    p = _mm256_fmadd_ps(p, f, _mm256_set1_ps(0.0012382412400973064f));
    p = _mm256_fmadd_ps(p, f, _mm256_set1_ps(0.00968618724066469f));
    p = _mm256_fmadd_ps(p, f, _mm256_set1_ps(0.055478911548749364f));
    p = _mm256_fmadd_ps(p, f, _mm256_set1_ps(0.24023109713718913f));
    p = _mm256_fmadd_ps(p, f, _mm256_set1_ps(0.6931468376371382f));
    p = _mm256_fmadd_ps(p, f, _mm256_set1_ps(1.0000000061614156f));
    const __m256i bits =
        _mm256_slli_epi32(_mm256_add_epi32(_mm256_cvtps_epi32(n), _mm256_set1_epi32(127)), 23);
    const __m256 e = _mm256_mul_ps(p, _mm256_castsi256_ps(bits));
    __m256 l = _mm256_set1_ps(-0.006074808083615455f);
    l = _mm256_fmadd_ps(l, e, _mm256_set1_ps(0.034418214600372254f));
    l = _mm256_fmadd_ps(l, e, _mm256_set1_ps(-0.09231295801723789f));
    l = _mm256_fmadd_ps(l, e, _mm256_set1_ps(0.16478260299026642f));
    l = _mm256_fmadd_ps(l, e, _mm256_set1_ps(-0.2391901644658728f));
    l = _mm256_fmadd_ps(l, e, _mm256_set1_ps(0.3313338129225977f));
    l = _mm256_fmadd_ps(l, e, _mm256_set1_ps(-0.49980112728861054f));
    l = _mm256_fmadd_ps(l, e, _mm256_set1_ps(0.999991451478632f));
    l = _mm256_fmadd_ps(l, e, _mm256_set1_ps(9.092255220943812e-08f));
    return _mm256_add_ps(_mm256_max_ps(u, _mm256_setzero_ps()), l);
}

/* 16 points (y0, y1, y2: 16 each) through all K stages of part p for hand b, in registers */
static void deform16(float *y0, float *y1, float *y2, const float *w0, const float *b0,
                     const float *w1, const float *b1, int64_t K, int64_t P, int64_t H,
                     int64_t p, int64_t b) {
    __m256 ya0 = _mm256_loadu_ps(y0), ya1 = _mm256_loadu_ps(y1), ya2 = _mm256_loadu_ps(y2);
    __m256 yb0 = _mm256_loadu_ps(y0 + 8), yb1 = _mm256_loadu_ps(y1 + 8);
    __m256 yb2 = _mm256_loadu_ps(y2 + 8);
    for (int64_t k = 0; k < K; ++k) {
        const float *w0k = w0 + (k * P + p) * 3 * H;
        const float *b0k = b0 + ((b * K + k) * P + p) * H;
        const float *w1k = w1 + (k * P + p) * H * 3;
        const float *b1k = b1 + (k * P + p) * 3;
        __m256 aa0 = _mm256_set1_ps(b1k[0]), aa1 = _mm256_set1_ps(b1k[1]);
        __m256 aa2 = _mm256_set1_ps(b1k[2]);
        __m256 ab0 = aa0, ab1 = aa1, ab2 = aa2;
        for (int64_t j = 0; j < H; ++j) {
            const __m256 c0 = _mm256_set1_ps(w0k[j]), c1 = _mm256_set1_ps(w0k[H + j]);
            const __m256 c2 = _mm256_set1_ps(w0k[2 * H + j]), d = _mm256_set1_ps(b0k[j]);
            __m256 ua = _mm256_fmadd_ps(ya0, c0, d), ub = _mm256_fmadd_ps(yb0, c0, d);
            ua = _mm256_fmadd_ps(ya1, c1, ua);
            ub = _mm256_fmadd_ps(yb1, c1, ub);
            ua = _mm256_fmadd_ps(ya2, c2, ua);
            ub = _mm256_fmadd_ps(yb2, c2, ub);
            const __m256 sa = softplus_unit8(ua), sb = softplus_unit8(ub);
            const __m256 e0 = _mm256_set1_ps(w1k[3 * j]), e1 = _mm256_set1_ps(w1k[3 * j + 1]);
            const __m256 e2 = _mm256_set1_ps(w1k[3 * j + 2]);
            aa0 = _mm256_fmadd_ps(sa, e0, aa0);
            ab0 = _mm256_fmadd_ps(sb, e0, ab0);
            aa1 = _mm256_fmadd_ps(sa, e1, aa1);
            ab1 = _mm256_fmadd_ps(sb, e1, ab1);
            aa2 = _mm256_fmadd_ps(sa, e2, aa2);
            ab2 = _mm256_fmadd_ps(sb, e2, ab2);
        }
        ya0 = _mm256_add_ps(ya0, aa0);
        ya1 = _mm256_add_ps(ya1, aa1);
        ya2 = _mm256_add_ps(ya2, aa2);
        yb0 = _mm256_add_ps(yb0, ab0);
        yb1 = _mm256_add_ps(yb1, ab1);
        yb2 = _mm256_add_ps(yb2, ab2);
    }
    _mm256_storeu_ps(y0, ya0);
    _mm256_storeu_ps(y1, ya1);
    _mm256_storeu_ps(y2, ya2);
    _mm256_storeu_ps(y0 + 8, yb0);
    _mm256_storeu_ps(y1 + 8, yb1);
    _mm256_storeu_ps(y2 + 8, yb2);
}
#endif

/* points[first..last) of a slot, portable: all K stages, stage by stage over the points */
static void deform_rest(float *y0, float *y1, float *y2, int64_t first, int64_t last,
                        const float *w0, const float *b0, const float *w1, const float *b1,
                        int64_t K, int64_t P, int64_t H, int64_t p, int64_t b) {
    float a0[PHRIT_MAX_Q], a1[PHRIT_MAX_Q], a2[PHRIT_MAX_Q];
    for (int64_t k = 0; k < K; ++k) {
        const float *w0k = w0 + (k * P + p) * 3 * H;
        const float *b0k = b0 + ((b * K + k) * P + p) * H;
        const float *w1k = w1 + (k * P + p) * H * 3;
        const float *b1k = b1 + (k * P + p) * 3;
        for (int64_t i = first; i < last; ++i) {
            a0[i] = b1k[0];
            a1[i] = b1k[1];
            a2[i] = b1k[2];
        }
        for (int64_t j = 0; j < H; ++j) {
            const float c0 = w0k[j], c1 = w0k[H + j], c2 = w0k[2 * H + j], d = b0k[j];
            const float e0 = w1k[3 * j], e1 = w1k[3 * j + 1], e2 = w1k[3 * j + 2];
            for (int64_t i = first; i < last; ++i) {
                const float s = softplus_unit(y0[i] * c0 + y1[i] * c1 + y2[i] * c2 + d);
                a0[i] += s * e0;
                a1[i] += s * e1;
                a2[i] += s * e2;
            }
        }
        for (int64_t i = first; i < last; ++i) {
            y0[i] += a0[i];
            y1[i] += a1[i];
            y2[i] += a2[i];
        }
    }
}

/* Returns 0, or -1 when Q is above PHRIT_MAX_Q (nothing written).
 *
 * points (S, Q, 3) part-local metres; slot_part (S,); slot_vertex (S, Q); slot_weight (S, Q)
 * (0 = padding); w0 (K, P, 3, H) = beta W0; b0 (B, K, P, H) = beta (b0 + c Wc); w1 (K, P, H, 3)
 * = W1 / beta; b1 (K, P, 3); frames (B, P, 3, 4) = [R_p, t_p]; scratch (B, S, Q, 3); verts
 * (B, V, 3), zeroed by the caller, receives the blend. All C-contiguous. */
int phrit_deform_blend(const float *points, const int64_t *slot_part, const int64_t *slot_vertex,
                       const float *slot_weight, int64_t S, int64_t Q, const float *w0,
                       const float *b0, const float *w1, const float *b1, int64_t B, int64_t K,
                       int64_t P, int64_t H, const float *frames, float *scratch, float *verts,
                       int64_t V, float point_scale, int num_threads) {
    if (Q > PHRIT_MAX_Q) return -1;
    const float inv_scale = 1.0f / point_scale;
#pragma omp parallel for schedule(dynamic, 4) num_threads(num_threads)
    for (int64_t item = 0; item < B * S; ++item) {
        float y0[PHRIT_MAX_Q], y1[PHRIT_MAX_Q], y2[PHRIT_MAX_Q];
        const int64_t b = item / S, s = item % S, p = slot_part[s];
        const float *x = points + s * Q * 3;
        for (int64_t i = 0; i < Q; ++i) {
            y0[i] = x[3 * i] * inv_scale;
            y1[i] = x[3 * i + 1] * inv_scale;
            y2[i] = x[3 * i + 2] * inv_scale;
        }
        int64_t done = 0;
#ifdef PHRIT_AVX2
        for (; done + 16 <= Q; done += 16)
            deform16(y0 + done, y1 + done, y2 + done, w0, b0, w1, b1, K, P, H, p, b);
#endif
        if (done < Q) deform_rest(y0, y1, y2, done, Q, w0, b0, w1, b1, K, P, H, p, b);
        float *out = scratch + item * Q * 3;
        for (int64_t i = 0; i < Q; ++i) {
            out[3 * i] = y0[i] * point_scale;
            out[3 * i + 1] = y1[i] * point_scale;
            out[3 * i + 2] = y2[i] * point_scale;
        }
    }
    /* the blend, one hand per thread (no two threads write the same vertex) */
#pragma omp parallel for schedule(static) num_threads(num_threads)
    for (int64_t b = 0; b < B; ++b) {
        float *vb = verts + b * V * 3;
        for (int64_t s = 0; s < S; ++s) {
            const float *T = frames + (b * P + slot_part[s]) * 12;
            const float *y = scratch + (b * S + s) * Q * 3;
            for (int64_t i = 0; i < Q; ++i) {
                const float w = slot_weight[s * Q + i];
                if (w == 0.0f) continue;
                const float u0 = y[3 * i], u1 = y[3 * i + 1], u2 = y[3 * i + 2];
                float *v = vb + slot_vertex[s * Q + i] * 3;
                v[0] += w * (T[0] * u0 + T[1] * u1 + T[2] * u2 + T[3]);
                v[1] += w * (T[4] * u0 + T[5] * u1 + T[6] * u2 + T[7]);
                v[2] += w * (T[8] * u0 + T[9] * u1 + T[10] * u2 + T[11]);
            }
        }
    }
    return 0;
}

/* the derivative of softplus_unit, sigmoid(u), from the same polynomial exp(-|u|) */
static inline float sigmoid_unit(float u) {
    float a = fabsf(u);
    a = a < 87.0f ? a : 87.0f;
    const float e = exp_neg(a);
    const float r = 1.0f / (1.0f + e);
    return u > 0.0f ? r : e * r;
}

/* The backward of phrit_deform_blend with respect to its per-(hand, part) inputs: given
 * grad_verts (B, V, 3) = dL/dverts, writes for every (hand, slot) item
 *     grad_b0 (B, S, K, H): dL/db0[b, k, slot_part[s]] from that slot's points, and
 *     grad_frames (B, S, 12): dL/d[R_p, t_p] (row-major 3 x 4) from that slot's points;
 * the caller sums them over the slots of each part. The weights w0, w1, b1 and the points
 * are constants here (their gradients are not computed). Per slot the forward is recomputed
 * stage by stage (keeping every stage's input, 3 K floats a point), then run backwards:
 *     d = dL/dy_K = point_scale w R^T g;  per stage k, from the last:
 *     du_j = sigmoid(u_j) (w1_j . d);  grad_b0[k, j] += du_j;  d += sum_j du_j w0[:, j].
 * The loops run over the slot's points, vectorised (OpenMP simd, reductions included).
 * Returns 0, or -1 when Q is above PHRIT_MAX_Q or K above PHRIT_MAX_K (nothing written). */
#define PHRIT_MAX_K 8
int phrit_deform_blend_backward(const float *points, const int64_t *slot_part,
                                const int64_t *slot_vertex, const float *slot_weight, int64_t S,
                                int64_t Q, const float *w0, const float *b0, const float *w1,
                                const float *b1, int64_t B, int64_t K, int64_t P, int64_t H,
                                const float *frames, const float *grad_verts, int64_t V,
                                float point_scale, float *grad_b0, float *grad_frames,
                                int num_threads) {
    if (Q > PHRIT_MAX_Q || K > PHRIT_MAX_K) return -1;
    const float inv_scale = 1.0f / point_scale;
#pragma omp parallel for schedule(dynamic, 4) num_threads(num_threads)
    for (int64_t item = 0; item < B * S; ++item) {
        const int64_t b = item / S, s = item % S, p = slot_part[s];
        const float *T = frames + (b * P + p) * 12;
        const float *wt = slot_weight + s * Q;
        float *gb = grad_b0 + item * K * H;
        float *gf = grad_frames + item * 12;
        float ys[PHRIT_MAX_K][3][PHRIT_MAX_Q]; /* every stage's input, network units */
        float y0[PHRIT_MAX_Q], y1[PHRIT_MAX_Q], y2[PHRIT_MAX_Q];
        float a0[PHRIT_MAX_Q], a1[PHRIT_MAX_Q], a2[PHRIT_MAX_Q];
        const float *x = points + s * Q * 3;
        for (int64_t i = 0; i < Q; ++i) {
            y0[i] = x[3 * i] * inv_scale;
            y1[i] = x[3 * i + 1] * inv_scale;
            y2[i] = x[3 * i + 2] * inv_scale;
        }
        for (int64_t k = 0; k < K; ++k) {
            const float *w0k = w0 + (k * P + p) * 3 * H;
            const float *b0k = b0 + ((b * K + k) * P + p) * H;
            const float *w1k = w1 + (k * P + p) * H * 3;
            const float *b1k = b1 + (k * P + p) * 3;
            memcpy(ys[k][0], y0, sizeof(float) * Q);
            memcpy(ys[k][1], y1, sizeof(float) * Q);
            memcpy(ys[k][2], y2, sizeof(float) * Q);
            for (int64_t i = 0; i < Q; ++i) a0[i] = b1k[0], a1[i] = b1k[1], a2[i] = b1k[2];
            for (int64_t j = 0; j < H; ++j) {
                const float c0 = w0k[j], c1 = w0k[H + j], c2 = w0k[2 * H + j], dj = b0k[j];
                const float e0 = w1k[3 * j], e1 = w1k[3 * j + 1], e2 = w1k[3 * j + 2];
#pragma omp simd
                for (int64_t i = 0; i < Q; ++i) {
                    const float sp = softplus_unit(y0[i] * c0 + y1[i] * c1 + y2[i] * c2 + dj);
                    a0[i] += sp * e0;
                    a1[i] += sp * e1;
                    a2[i] += sp * e2;
                }
            }
            for (int64_t i = 0; i < Q; ++i) y0[i] += a0[i], y1[i] += a1[i], y2[i] += a2[i];
        }
        /* the blend v += w (R (point_scale y) + t): the frames' gradient and d = dL/dy_K */
        float g0[PHRIT_MAX_Q], g1[PHRIT_MAX_Q], g2[PHRIT_MAX_Q];
        for (int64_t i = 0; i < Q; ++i) {
            const float *g = grad_verts + (b * V + slot_vertex[s * Q + i]) * 3;
            g0[i] = wt[i] * g[0], g1[i] = wt[i] * g[1], g2[i] = wt[i] * g[2]; /* 0: padding */
        }
        for (int r = 0; r < 3; ++r) {
            const float *gr = r == 0 ? g0 : r == 1 ? g1 : g2;
            float s0 = 0.0f, s1 = 0.0f, s2 = 0.0f, s3 = 0.0f;
#pragma omp simd reduction(+ : s0, s1, s2, s3)
            for (int64_t i = 0; i < Q; ++i) {
                s0 += gr[i] * y0[i];
                s1 += gr[i] * y1[i];
                s2 += gr[i] * y2[i];
                s3 += gr[i];
            }
            gf[4 * r] = s0 * point_scale, gf[4 * r + 1] = s1 * point_scale;
            gf[4 * r + 2] = s2 * point_scale, gf[4 * r + 3] = s3;
        }
        float *d0 = y0, *d1 = y1, *d2 = y2; /* y is no longer needed: d in its place */
        for (int64_t i = 0; i < Q; ++i) {
            d0[i] = point_scale * (T[0] * g0[i] + T[4] * g1[i] + T[8] * g2[i]);
            d1[i] = point_scale * (T[1] * g0[i] + T[5] * g1[i] + T[9] * g2[i]);
            d2[i] = point_scale * (T[2] * g0[i] + T[6] * g1[i] + T[10] * g2[i]);
        }
        for (int64_t k = K - 1; k >= 0; --k) {
            const float *w0k = w0 + (k * P + p) * 3 * H;
            const float *b0k = b0 + ((b * K + k) * P + p) * H;
            const float *w1k = w1 + (k * P + p) * H * 3;
            const float *z0 = ys[k][0], *z1 = ys[k][1], *z2 = ys[k][2];
            for (int64_t i = 0; i < Q; ++i) a0[i] = 0.0f, a1[i] = 0.0f, a2[i] = 0.0f;
            for (int64_t j = 0; j < H; ++j) {
                const float c0 = w0k[j], c1 = w0k[H + j], c2 = w0k[2 * H + j], dj = b0k[j];
                const float e0 = w1k[3 * j], e1 = w1k[3 * j + 1], e2 = w1k[3 * j + 2];
                float acc = 0.0f;
#pragma omp simd reduction(+ : acc)
                for (int64_t i = 0; i < Q; ++i) {
                    const float sg = sigmoid_unit(z0[i] * c0 + z1[i] * c1 + z2[i] * c2 + dj);
                    const float du = sg * (e0 * d0[i] + e1 * d1[i] + e2 * d2[i]);
                    acc += du;
                    a0[i] += du * c0;
                    a1[i] += du * c1;
                    a2[i] += du * c2;
                }
                gb[k * H + j] = acc;
            }
            for (int64_t i = 0; i < Q; ++i) d0[i] += a0[i], d1[i] += a1[i], d2[i] += a2[i];
        }
    }
    return 0;
}

/* RefNet's training activations (phrit.nets.refnet, _ValueAndGradient), elementwise over n
 * float32 values, one pass each instead of torch's ten:
 *   phrit_softplus_slope:  h = softplus_beta(z) = softplus_unit(beta z) / beta and
 *                          s = sigmoid(beta z), from one exp(-|beta z|);
 *   phrit_slope_adjoint:   the adjoint of delta = D s, s = sigmoid(beta z): given delta_bar
 *                          (rows x H), z2 = beta s (1 - s) delta_bar D, and delta_bar := delta_bar s
 *                          in place (the adjoint of D). D is rows x H, or one row of H
 *                          broadcast over the rows (d_row_stride 0);
 *   phrit_softplus_pair_backward: the adjoint of (h, s) given h_bar and s_bar (n values
 *                          each): z_bar = s (h_bar + beta (1 - s) s_bar) (torch: six passes). */
void phrit_softplus_slope(const float *z, float *h, float *s, int64_t n, float beta,
                          int num_threads) {
    const float inv_beta = 1.0f / beta;
#pragma omp parallel for simd schedule(static) num_threads(num_threads)
    for (int64_t i = 0; i < n; ++i) {
        const float u = beta * z[i];
        float a = fabsf(u);
        a = a < 87.0f ? a : 87.0f;
        const float e = exp_neg(a);
        h[i] = ((u > 0.0f ? u : 0.0f) + log1p_unit(e)) * inv_beta;
        const float r = 1.0f / (1.0f + e);
        s[i] = u > 0.0f ? r : e * r;
    }
}

void phrit_softplus_pair_backward(const float *h_bar, const float *s_bar, const float *s,
                                  float *z_bar, int64_t n, float beta, int num_threads) {
#pragma omp parallel for simd schedule(static) num_threads(num_threads)
    for (int64_t i = 0; i < n; ++i) {
        const float si = s[i];
        z_bar[i] = si * (h_bar[i] + beta * (1.0f - si) * s_bar[i]);
    }
}

void phrit_slope_adjoint(float *delta_bar, const float *s, const float *D, float *z2,
                         int64_t rows, int64_t H, int64_t d_row_stride, float beta,
                         int num_threads) {
#pragma omp parallel for schedule(static) num_threads(num_threads)
    for (int64_t r = 0; r < rows; ++r) {
        float *db = delta_bar + r * H;
        const float *sr = s + r * H;
        const float *dr = D + r * d_row_stride;
        float *zr = z2 + r * H;
#pragma omp simd
        for (int64_t j = 0; j < H; ++j) {
            const float sj = sr[j], g = db[j];
            zr[j] = beta * sj * (1.0f - sj) * g * dr[j];
            db[j] = g * sj;
        }
    }
}

/* The part DeformNets with their Jacobians, for Newton's method on the forward map
 * (phrit.layer.model.HandModel.sdf): for every point i of one hand (b0 of that hand,
 * (K, P, H)), of part part[i],
 *     g[i] = g_p(x_i) (metres),   jac[i][a][c] = d g_c / d x_a,
 * x (M, 3) part-local metres, the points sorted by part (the caller's order).  A stage
 * y += softplus_1(u) w1 + b1, u = y w0 + b0, has the Jacobian I + w0 diag(sigmoid(u)) w1
 * (rows: input coordinates), and the stages chain as J := J (I + M_k).  The Jacobian is
 * unit-free, so it is the same in network units (y = x / point_scale) as in metres.  Blocks
 * of up to PHRIT_JB points of one part, OpenMP over the blocks; within a block the loop over
 * its points vectorises.  Returns 0, or -1 when the points are not sorted by part or it runs
 * out of memory (nothing written). */
#define PHRIT_JB 64
int phrit_deform_jacobian(const float *x, const int64_t *part, int64_t M, const float *w0,
                          const float *b0, const float *w1, const float *b1, int64_t K,
                          int64_t P, int64_t H, float point_scale, float *g, float *jac,
                          int num_threads) {
    const float inv_scale = 1.0f / point_scale;
    int64_t num_blocks = 0;
    for (int64_t i = 1; i < M; ++i)
        if (part[i] < part[i - 1]) return -1;
    /* block starts: a new block at every change of part and every PHRIT_JB points */
    int64_t *starts = (int64_t *)malloc(sizeof(int64_t) * (M / PHRIT_JB + P + 2));
    if (starts == NULL) return -1;
    for (int64_t i = 0, run = 0; i < M; ++i, ++run) {
        if (i == 0 || part[i] != part[i - 1] || run == PHRIT_JB) {
            starts[num_blocks++] = i;
            run = 0;
        }
    }
    starts[num_blocks] = M;
#pragma omp parallel for schedule(dynamic, 8) num_threads(num_threads)
    for (int64_t blk = 0; blk < num_blocks; ++blk) {
        const int64_t first = starts[blk], n = starts[blk + 1] - first, p = part[first];
        float y0[PHRIT_JB], y1[PHRIT_JB], y2[PHRIT_JB];
        float J[9][PHRIT_JB], A[3][PHRIT_JB], S[9][PHRIT_JB];
        for (int64_t i = 0; i < n; ++i) {
            const float *xi = x + 3 * (first + i);
            y0[i] = xi[0] * inv_scale, y1[i] = xi[1] * inv_scale, y2[i] = xi[2] * inv_scale;
            for (int r = 0; r < 9; ++r) J[r][i] = (r % 4 == 0) ? 1.0f : 0.0f;
        }
        for (int64_t k = 0; k < K; ++k) {
            const float *w0k = w0 + (k * P + p) * 3 * H;
            const float *b0k = b0 + (k * P + p) * H;
            const float *w1k = w1 + (k * P + p) * H * 3;
            const float *b1k = b1 + (k * P + p) * 3;
            for (int64_t i = 0; i < n; ++i) {
                A[0][i] = b1k[0], A[1][i] = b1k[1], A[2][i] = b1k[2];
                for (int r = 0; r < 9; ++r) S[r][i] = (r % 4 == 0) ? 1.0f : 0.0f;
            }
            for (int64_t j = 0; j < H; ++j) {
                const float c0 = w0k[j], c1 = w0k[H + j], c2 = w0k[2 * H + j], dj = b0k[j];
                const float e0 = w1k[3 * j], e1 = w1k[3 * j + 1], e2 = w1k[3 * j + 2];
#pragma omp simd
                for (int64_t i = 0; i < n; ++i) {
                    const float u = y0[i] * c0 + y1[i] * c1 + y2[i] * c2 + dj;
                    float au = fabsf(u);
                    au = au < 87.0f ? au : 87.0f;
                    const float e = exp_neg(au);
                    const float sp = (u > 0.0f ? u : 0.0f) + log1p_unit(e);
                    const float r = 1.0f / (1.0f + e);
                    const float sg = u > 0.0f ? r : e * r;
                    A[0][i] += sp * e0, A[1][i] += sp * e1, A[2][i] += sp * e2;
                    const float s0 = sg * c0, s1 = sg * c1, s2 = sg * c2;
                    S[0][i] += s0 * e0, S[1][i] += s0 * e1, S[2][i] += s0 * e2;
                    S[3][i] += s1 * e0, S[4][i] += s1 * e1, S[5][i] += s1 * e2;
                    S[6][i] += s2 * e0, S[7][i] += s2 * e1, S[8][i] += s2 * e2;
                }
            }
#pragma omp simd
            for (int64_t i = 0; i < n; ++i) {
                y0[i] += A[0][i], y1[i] += A[1][i], y2[i] += A[2][i];
                float T[9];
                for (int r = 0; r < 3; ++r)
                    for (int c = 0; c < 3; ++c)
                        T[3 * r + c] = J[3 * r][i] * S[c][i] + J[3 * r + 1][i] * S[3 + c][i] +
                                       J[3 * r + 2][i] * S[6 + c][i];
                for (int r = 0; r < 9; ++r) J[r][i] = T[r];
            }
        }
        for (int64_t i = 0; i < n; ++i) {
            float *gi = g + 3 * (first + i), *ji = jac + 9 * (first + i);
            gi[0] = y0[i] * point_scale, gi[1] = y1[i] * point_scale;
            gi[2] = y2[i] * point_scale;
            for (int r = 0; r < 9; ++r) ji[r] = J[r][i];
        }
    }
    free(starts);
    return 0;
}

/* Trilinear reads of a grid of C channels (C, R2, R1, R0) (z, y, x order, grid_sample's),
 * as torch's grid_sample(mode="bilinear", padding_mode="border", align_corners=True): for n
 * points u (n, 3) in [-1, 1] box units (x, y, z), out[i] = grid[channel[i]] at u_i (channel
 * NULL: 0), the coordinates clamped to the grid.  OpenMP over the points. */
void phrit_trilinear(const float *grid, int64_t R0, int64_t R1, int64_t R2, const float *u,
                     const int64_t *channel, float *out, int64_t n, int num_threads) {
    const int64_t plane = R0 * R1, volume = plane * R2;
#pragma omp parallel for schedule(static) num_threads(num_threads)
    for (int64_t i = 0; i < n; ++i) {
        const float *g = grid + (channel ? channel[i] : 0) * volume;
        float c[3];
        int64_t lo[3];
        const int64_t R[3] = {R0, R1, R2};
        for (int a = 0; a < 3; ++a) {
            float pos = (u[3 * i + a] + 1.0f) * 0.5f * (float)(R[a] - 1);
            pos = pos > 0.0f ? pos : 0.0f;
            pos = pos < (float)(R[a] - 1) ? pos : (float)(R[a] - 1);
            int64_t l = (int64_t)pos;
            if (l > R[a] - 2) l = R[a] - 2 > 0 ? R[a] - 2 : 0;
            lo[a] = l;
            c[a] = pos - (float)l;
        }
        const float *b = g + lo[2] * plane + lo[1] * R0 + lo[0];
        const int64_t dx = R0 > 1 ? 1 : 0, dy = R1 > 1 ? R0 : 0, dz = R2 > 1 ? plane : 0;
        const float v00 = b[0] + c[0] * (b[dx] - b[0]);
        const float v01 = b[dy] + c[0] * (b[dy + dx] - b[dy]);
        const float v10 = b[dz] + c[0] * (b[dz + dx] - b[dz]);
        const float v11 = b[dz + dy] + c[0] * (b[dz + dy + dx] - b[dz + dy]);
        const float v0 = v00 + c[1] * (v01 - v00), v1 = v10 + c[1] * (v11 - v10);
        out[i] = v0 + c[2] * (v1 - v0);
    }
}
