/* NeuS rendering weights, fused, on the CPU: ray–normal cosine with the cos-anneal, the opacity
 * of each section (eq. 3) and the compositing (eq. 1), one ray at a time (rendering.py gives the
 * math and the PyTorch path, which this matches to float rounding).
 *
 * Per sample k of a ray with direction d (S samples; sdf f, ∇f g, section length δ, sharpness s):
 *   t = d · g,   c = −((1 − a) relu(½ − ½ t) + a relu(−t))                cos-anneal, a ∈ [0, 1]
 *   p = σ((f − c δ/2) s),   n = σ((f + c δ/2) s),   α = clamp((p − n + ε) / (p + ε), 0, 1)
 *   w_k = α_k T_k,   T_k = Π_{j<k} q_j,   q_j = 1 − α_j + 1e-7
 *
 * Backward, for upstream gradients gw of the weights: with A_k = Σ_{i>k} gw_i α_i Π_{k<j<i} q_j,
 * summed from the ray's end (A_{k−1} = gw_k α_k + q_k A_k: no division by q),
 *   ∂/∂α_k = T_k (gw_k − A_k),
 * then through the clamp (passed where 0 ≤ ratio ≤ 1, as torch.clamp), the two sigmoids and the
 * cosine (relu' = [input > 0], as torch.relu) to f, g (∂t/∂g = d) and s (one sum per ray, added up
 * by the caller: the result does not depend on the thread count).
 *
 * Why: in PyTorch this is ~20 elementwise ops each way over all samples, 3.3 ms per 1024-ray step
 * on the 2-core AMD EPYC VM; one pass per ray keeps everything in registers.
 */
#include <math.h>
#include <omp.h>
#include <stdint.h>
#include <string.h>

#define EPS_ALPHA 1e-5f
#define EPS_TRANSMITTANCE 1e-7f

typedef float v8 __attribute__((vector_size(32)));
typedef int32_t v8i __attribute__((vector_size(32)));

static inline v8 splat(float s) { return (v8){s, s, s, s, s, s, s, s}; }
static inline v8 select(v8i mask, v8 yes, v8 no) { return (v8)((mask & (v8i)yes) | (~mask & (v8i)no)); }

/* σ(x) = 1 / (1 + e^−x), 8 at a time, e^y for |y| ≤ 86 (clamped): y = m ln 2 + r with m an integer
 * and |r| ≤ ln2 / 2, e^r by its Taylor series to r⁷ (truncated: relative error < 1e-8 there), 2^m built in
 * the exponent bits. libm's expf is one call per value, which no loop vectorizes. */
static inline v8 sigmoid8(v8 x) {
    const v8 low = splat(-86.0f), high = splat(86.0f), shifter = splat(12582912.0f); /* 1.5 · 2^23 */
    v8 y = -x;
    y = select(y < low, low, y);
    y = select(y > high, high, y);
    v8 m = (y * 1.44269504f + shifter) - shifter; /* adding and subtracting the shifter rounds */
    v8 r = (y - m * 0.693145752f) - m * 1.42860677e-6f; /* ln 2 in two parts: r stays exact */
    v8 series = splat(1.0f / 5040.0f);
    series = series * r + 1.0f / 720.0f;
    series = series * r + 1.0f / 120.0f;
    series = series * r + 1.0f / 24.0f;
    series = series * r + 1.0f / 6.0f;
    series = series * r + 0.5f;
    series = series * r + 1.0f;
    series = series * r + 1.0f;
    v8 scale = (v8)((__builtin_convertvector(m, v8i) + 127) << 23);
    return 1.0f / (1.0f + series * scale);
}

/* max(x, 0) and clamp(x, 0, 1) as selects: libm's fmaxf is a call here, which no loop vectorizes. */
static inline float relu(float x) { return x > 0.0f ? x : 0.0f; }
static inline float clamp01(float x) { return x < 0.0f ? 0.0f : (x > 1.0f ? 1.0f : x); }

/* α before its clamp to [0, 1] (eq. 3), from the section's two sigmoids: forward and backward take
 * it alike, so that both see the same clamp. */
static inline float opacity_ratio(float p, float n) { return (p - n + EPS_ALPHA) / (p + EPS_ALPHA); }

static inline float ray_cos(const float *d, const float *g, float anneal, float *t) {
    *t = d[0] * g[0] + d[1] * g[1] + d[2] * g[2];
    return -(relu(-*t * 0.5f + 0.5f) * (1.0f - anneal) + relu(-*t) * anneal);
}

/* sdf, dists, weights: rays × samples; grad: rays × samples × 3; dirs: rays × 3. sigmoids (rays ×
 * samples × 2: p, n), unless NULL, keeps them for the backward. samples ≤ 4096 (the caller checks):
 * one ray's sigmoids are held on the stack between the vectorized pass and the compositing. */
void neus_weights_forward(const float *sdf, const float *grad, const float *dirs, const float *dists, int64_t rays,
                          int samples, float inv_s, float anneal, float *weights, float *sigmoids, int threads) {
    const int padded = (samples + 7) / 8 * 8;
#pragma omp parallel for schedule(static) num_threads(threads)
    for (int64_t r = 0; r < rays; r++) {
        const float *d = dirs + 3 * r;
        const int64_t first = r * samples;
        float p[padded], n[padded], t;
        for (int k = 0; k < padded; k++) { /* the sigmoids' arguments first, then σ 8 at a time */
            float half = k < samples ? ray_cos(d, grad + 3 * (first + k), anneal, &t) * dists[first + k] * 0.5f : 0.0f;
            float f = k < samples ? sdf[first + k] : 0.0f;
            p[k] = (f - half) * inv_s, n[k] = (f + half) * inv_s;
        }
        for (int k = 0; k < padded; k += 8) {
            v8 u, v;
            memcpy(&u, p + k, sizeof u), memcpy(&v, n + k, sizeof v);
            u = sigmoid8(u), v = sigmoid8(v);
            memcpy(p + k, &u, sizeof u), memcpy(n + k, &v, sizeof v);
        }
        float transmittance = 1.0f;
        for (int k = 0; k < samples; k++) {
            float alpha = clamp01(opacity_ratio(p[k], n[k]));
            weights[first + k] = alpha * transmittance;
            transmittance *= (1.0f - alpha) + EPS_TRANSMITTANCE;
            if (sigmoids) sigmoids[2 * (first + k)] = p[k], sigmoids[2 * (first + k) + 1] = n[k];
        }
    }
}

/* grad_weights and the forward's sigmoids in; grad_sdf (rays × samples), grad_grad (rays × samples
 * × 3), grad_inv_s (rays) out. samples ≤ 4096 (the caller checks): α's unclamped ratio and T of
 * one ray are held on the stack. */
void neus_weights_backward(const float *sdf, const float *grad, const float *dirs, const float *dists, int64_t rays,
                           int samples, float inv_s, float anneal, const float *sigmoids, const float *grad_weights,
                           float *grad_sdf, float *grad_grad, float *grad_inv_s, int threads) {
#pragma omp parallel for schedule(static) num_threads(threads)
    for (int64_t r = 0; r < rays; r++) {
        const float *d = dirs + 3 * r;
        const float *pn = sigmoids + 2 * r * samples;
        float ratio[samples], transmittance[samples];
        float carried = 1.0f;
        for (int k = 0; k < samples; k++) {
            ratio[k] = opacity_ratio(pn[2 * k], pn[2 * k + 1]);
            transmittance[k] = carried;
            carried *= (1.0f - clamp01(ratio[k])) + EPS_TRANSMITTANCE;
        }
        float later = 0.0f, ds_sum = 0.0f, t; /* later = A_k */
        for (int k = samples - 1; k >= 0; k--) {
            int64_t i = r * samples + k;
            float gw = grad_weights[i], alpha = clamp01(ratio[k]);
            float g_alpha = transmittance[k] * (gw - later);
            later = gw * alpha + ((1.0f - alpha) + EPS_TRANSMITTANCE) * later;

            float cos = ray_cos(d, grad + 3 * i, anneal, &t), f = sdf[i], half = dists[i] * 0.5f;
            float p = pn[2 * k], n = pn[2 * k + 1];
            float g_ratio = ratio[k] >= 0.0f && ratio[k] <= 1.0f ? g_alpha : 0.0f;
            float inverse = 1.0f / (p + EPS_ALPHA);
            float g_p = g_ratio * n * inverse * inverse, g_n = -g_ratio * inverse;
            float g_u = g_p * p * (1.0f - p), g_v = g_n * n * (1.0f - n); /* u, v: the sigmoids' inputs */
            grad_sdf[i] = (g_u + g_v) * inv_s;
            ds_sum += g_u * (f - cos * half) + g_v * (f + cos * half);
            float g_cos = (g_v - g_u) * half * inv_s;
            float dcos_dt = (-t * 0.5f + 0.5f > 0.0f ? 0.5f * (1.0f - anneal) : 0.0f) + (-t > 0.0f ? anneal : 0.0f);
            float g_t = g_cos * dcos_dt;
            for (int c = 0; c < 3; c++) grad_grad[3 * i + c] = g_t * d[c];
        }
        grad_inv_s[r] = ds_sum;
    }
}

/* The eikonal term (eq. 9) for N gradients g (N × 3): (|g| − 1)² per gradient (squares, N; their
 * mean is the loss), and its backward, ∂/∂g = upstream · 2 (|g| − 1) g / |g| (0 where |g| = 0, as
 * torch.linalg.vector_norm's). */
void eikonal_forward(const float *grad, int64_t count, float *squares, int threads) {
#pragma omp parallel for simd schedule(static) num_threads(threads)
    for (int64_t i = 0; i < count; i++) {
        const float *g = grad + 3 * i;
        float excess = sqrtf(g[0] * g[0] + g[1] * g[1] + g[2] * g[2]) - 1.0f;
        squares[i] = excess * excess;
    }
}

void eikonal_backward(const float *grad, int64_t count, float upstream, float *grad_grad, int threads) {
#pragma omp parallel for simd schedule(static) num_threads(threads)
    for (int64_t i = 0; i < count; i++) {
        const float *g = grad + 3 * i;
        float norm = sqrtf(g[0] * g[0] + g[1] * g[1] + g[2] * g[2]);
        float scale = norm > 0.0f ? 2.0f * (norm - 1.0f) / norm * upstream : 0.0f;
        grad_grad[3 * i] = scale * g[0], grad_grad[3 * i + 1] = scale * g[1], grad_grad[3 * i + 2] = scale * g[2];
    }
}
