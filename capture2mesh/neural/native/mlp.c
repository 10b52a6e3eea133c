/* A one-hidden-layer ReLU MLP with the input gradient of its first output, fused, on the CPU:
 * the SDF network of the ngp backbone (relu_mlp.py gives the math and the PyTorch path).
 *
 *   pre = W1 z + b1,   m = [pre > 0],   h = m ⊙ pre,   out = W2 h + b2
 *   slope = ∂out₀/∂z = W1ᵀ v,   v = m ⊙ W2[0]
 *
 * Backward, for upstream gradients go (of out) and gs (of slope), the masks held fixed (ReLU's
 * second derivative is zero):
 *   gp = m ⊙ W2ᵀ go                     ∂/∂z = W1ᵀ gp
 *   ∂/∂W1 = gp zᵀ + v gsᵀ               ∂/∂b1 = gp
 *   ∂/∂W2 = go hᵀ, and row 0 += m ⊙ W1 gs   ∂/∂b2 = go
 *
 * Why: as matrix products over all N points these are skinny (K = 16 or 19): in a training step
 * on a 2-core AMD EPYC VM BLAS ran them at 8–29 GFLOPS, against 100 for a 256³ product, and each
 * wrote an N × hidden tensor to memory. Here each point is
 * taken whole while its hidden vector sits in registers (8-float vectors across the hidden units;
 * hidden must be a multiple of 8), nothing of width `hidden` is stored per point, and the backward
 * recomputes pre instead of reading it. The points are split into chunks of a fixed size, each
 * with its own weight-gradient sums, which threads fill and which are added in chunk order at the
 * end: the result depends neither on timing nor on the thread count.
 *
 * Shapes (row-major, PyTorch's Linear layout): z N×I, W1 H×I, b1 H, W2 O×H, b2 O; out N×O,
 * slope N×I. I, O ≤ MAX_WIDTH; H ≤ MAX_HIDDEN.
 */
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

#define MAX_HIDDEN 256
#define MAX_WIDTH 64

typedef float v8 __attribute__((vector_size(32)));
typedef int32_t v8i __attribute__((vector_size(32)));

static inline v8 load8(const float *p) { v8 v; memcpy(&v, p, sizeof v); return v; }
static inline void store8(float *p, v8 v) { memcpy(p, &v, sizeof v); }
static inline v8 splat(float s) { return (v8){s, s, s, s, s, s, s, s}; }
static inline v8 masked(v8 v, v8i mask) { return (v8)((v8i)v & mask); }
static inline int padded(int width) { return (width + 7) / 8 * 8; }

/* The weights re-laid for 8-wide rows: w1t (I × H) = W1ᵀ, w1p (H × I8) = W1 zero-padded, w2t
 * (H × O8) = W2ᵀ zero-padded, b2p (O8) = b2 padded. */
typedef struct {
    int inputs, hidden, outputs, in8, out8;
    const float *w2, *b1;
    float *w1t, *w1p, *w2t, *b2p;
} Layout;

static int layout_make(Layout *l, const float *w1, const float *b1, const float *w2, const float *b2,
                       int inputs, int hidden, int outputs) {
    l->inputs = inputs, l->hidden = hidden, l->outputs = outputs;
    l->in8 = padded(inputs), l->out8 = padded(outputs);
    l->w2 = w2, l->b1 = b1;
    l->w1t = calloc((size_t)inputs * hidden, sizeof(float));
    l->w1p = calloc((size_t)hidden * l->in8, sizeof(float));
    l->w2t = calloc((size_t)hidden * l->out8, sizeof(float));
    l->b2p = calloc((size_t)l->out8, sizeof(float));
    if (!l->w1t || !l->w1p || !l->w2t || !l->b2p) return 0;
    for (int j = 0; j < hidden; j++) {
        for (int i = 0; i < inputs; i++) {
            l->w1t[i * hidden + j] = w1[j * inputs + i];
            l->w1p[j * l->in8 + i] = w1[j * inputs + i];
        }
        for (int k = 0; k < outputs; k++) l->w2t[j * l->out8 + k] = w2[k * hidden + j];
    }
    if (b2) memcpy(l->b2p, b2, sizeof(float) * outputs);
    return 1;
}

static void layout_free(Layout *l) { free(l->w1t), free(l->w1p), free(l->w2t), free(l->b2p); }

/* pre = W1 z + b1, 8 units per vector; hb = H / 8. */
static inline __attribute__((always_inline)) void pre_activation(const Layout *l, const float *z, int hb, v8 *pre) {
#pragma GCC unroll 32
    for (int b = 0; b < hb; b++) pre[b] = load8(l->b1 + 8 * b);
    for (int i = 0; i < l->inputs; i++) {
        v8 s = splat(z[i]);
        const float *row = l->w1t + (int64_t)i * l->hidden;
#pragma GCC unroll 32
        for (int b = 0; b < hb; b++) pre[b] += s * load8(row + 8 * b);
    }
}

/* acc (cb vectors) = Σ_j scalars[j] rows[j], rows of `stride` floats, count a multiple of 4: a
 * product with the hidden vector on the left, which needs no horizontal sums. Four partial sums
 * per vector: one chain of count dependent FMAs would wait on the FMA's latency at every step. */
static inline __attribute__((always_inline)) void sum_rows(const float *scalars, const float *rows, int count,
                                                          int stride, int cb, v8 *acc) {
    v8 part[4][MAX_WIDTH / 8];
    for (int u = 0; u < 4; u++) /* all of them: unused ones are dropped, and no "uninitialised" warning */
        for (int c = 0; c < MAX_WIDTH / 8; c++) part[u][c] = u == 0 && c < cb ? acc[c] : splat(0.0f);
    for (int j = 0; j < count; j += 4) {
#pragma GCC unroll 4
        for (int u = 0; u < 4; u++) {
            v8 s = splat(scalars[j + u]);
            const float *row = rows + (int64_t)(j + u) * stride;
#pragma GCC unroll 8
            for (int c = 0; c < cb; c++) part[u][c] += s * load8(row + 8 * c);
        }
    }
#pragma GCC unroll 8
    for (int c = 0; c < cb; c++) acc[c] = (part[0][c] + part[1][c]) + (part[2][c] + part[3][c]);
}

/* One point's out and (unless NULL) slope. Inlined into each parallel loop with hb, ob, ib constant
 * there, so that the loops over vectors unroll and the vectors stay in registers. */
static inline __attribute__((always_inline)) void forward_point(const Layout *l, const float *z, float *out,
                                                               float *slope, int hb, int ob, int ib) {
    const int I = l->inputs, O = l->outputs, H = l->hidden;
    {
        v8 pre[MAX_HIDDEN / 8], acc[MAX_WIDTH / 8];
        float h[MAX_HIDDEN], v[MAX_HIDDEN], result[MAX_WIDTH];
        const v8 zero = splat(0.0f);
        pre_activation(l, z, hb, pre);
#pragma GCC unroll 32
        for (int b = 0; b < hb; b++) {
            v8i mask = pre[b] > zero;
            store8(h + 8 * b, masked(pre[b], mask));
            store8(v + 8 * b, masked(load8(l->w2 + 8 * b), mask));
        }
        for (int c = 0; c < ob; c++) acc[c] = load8(l->b2p + 8 * c);
        sum_rows(h, l->w2t, H, l->out8, ob, acc);
        for (int c = 0; c < ob; c++) store8(result + 8 * c, acc[c]);
        memcpy(out, result, sizeof(float) * O);
        if (!slope) return;
        for (int c = 0; c < ib; c++) acc[c] = zero;
        sum_rows(v, l->w1p, H, l->in8, ib, acc);
        for (int c = 0; c < ib; c++) store8(result + 8 * c, acc[c]);
        memcpy(slope, result, sizeof(float) * I);
    }
}

/* A chunk's gradient sums: gw1t I × H (W1's, transposed), gw2 O × H, gb1 H, gb2 O. */
typedef struct {
    float *gw1t, *gw2, *gb1, *gb2;
} Sums;

#define BLOCK 8 /* points whose weight-gradient terms are summed before they are added to a chunk's sums */
#define CHUNK 512 /* points per chunk of sums (a multiple of BLOCK): a training step's ~40k samples make ~80 */

/* The share of `count` ≤ BLOCK consecutive points in the weight gradients, added to `mine`, and
 * (unless gz is NULL) their ∂/∂z; gs NULL: no slope gradient. Each point's h, v and gp wait in
 * the block's buffers, so a chunk's sums are read and written once per block, not per point.
 * Inlined as forward_point. */
static inline __attribute__((always_inline)) void backward_block(const Layout *l, const float *z, const float *go,
                                                                const float *gs, float *gz, int count, Sums *mine,
                                                                int hb, int ib) {
    const int I = l->inputs, O = l->outputs, H = l->hidden;
    const v8 zero = splat(0.0f);
    v8 hs[BLOCK][MAX_HIDDEN / 8], vs[BLOCK][MAX_HIDDEN / 8], gps[BLOCK][MAX_HIDDEN / 8];
    v8 a_sum[MAX_HIDDEN / 8], gp_sum[MAX_HIDDEN / 8], acc[MAX_HIDDEN / 8];
#pragma GCC unroll 32
    for (int b = 0; b < hb; b++) a_sum[b] = gp_sum[b] = zero;
    for (int q = 0; q < count; q++) {
        const float *zq = z + q * I, *goq = go + q * O;
        v8 pre[MAX_HIDDEN / 8], gp[MAX_HIDDEN / 8];
        v8i mask[MAX_HIDDEN / 8];
        pre_activation(l, zq, hb, pre);
#pragma GCC unroll 32
        for (int b = 0; b < hb; b++) {
            mask[b] = pre[b] > zero, gp[b] = zero;
            hs[q][b] = masked(pre[b], mask[b]), vs[q][b] = masked(load8(l->w2 + 8 * b), mask[b]);
        }
        for (int k = 0; k < O; k++) { /* gp = m ⊙ W2ᵀ go */
            v8 s = splat(goq[k]);
            const float *row = l->w2 + (int64_t)k * H;
#pragma GCC unroll 32
            for (int b = 0; b < hb; b++) gp[b] += s * load8(row + 8 * b);
            mine->gb2[k] += goq[k];
        }
#pragma GCC unroll 32
        for (int b = 0; b < hb; b++) gp[b] = masked(gp[b], mask[b]), gps[q][b] = gp[b], gp_sum[b] += gp[b];
        if (gs) { /* the slope's path: ∂/∂W2[0] += m ⊙ W1 gs */
            v8 a[MAX_HIDDEN / 8];
#pragma GCC unroll 32
            for (int b = 0; b < hb; b++) a[b] = zero;
            for (int i = 0; i < I; i++) {
                v8 s = splat(gs[q * I + i]);
                const float *row = l->w1t + (int64_t)i * H;
#pragma GCC unroll 32
                for (int b = 0; b < hb; b++) a[b] += s * load8(row + 8 * b);
            }
#pragma GCC unroll 32
            for (int b = 0; b < hb; b++) a_sum[b] += masked(a[b], mask[b]);
        }
        if (gz) { /* ∂/∂z = W1ᵀ gp */
            float gpf[MAX_HIDDEN], result[MAX_WIDTH];
            v8 out[MAX_WIDTH / 8];
#pragma GCC unroll 32
            for (int b = 0; b < hb; b++) store8(gpf + 8 * b, gp[b]);
            for (int c = 0; c < ib; c++) out[c] = zero;
            sum_rows(gpf, l->w1p, H, l->in8, ib, out);
            for (int c = 0; c < ib; c++) store8(result + 8 * c, out[c]);
            memcpy(gz + q * I, result, sizeof(float) * I);
        }
    }
    for (int i = 0; i < I; i++) { /* ∂/∂W1 += gp zᵀ + v gsᵀ, v = m ⊙ W2[0] */
        float *row = mine->gw1t + (int64_t)i * H;
#pragma GCC unroll 32
        for (int b = 0; b < hb; b++) acc[b] = load8(row + 8 * b);
        for (int q = 0; q < count; q++) {
            v8 sz = splat(z[q * I + i]), sg = splat(gs ? gs[q * I + i] : 0.0f);
#pragma GCC unroll 32
            for (int b = 0; b < hb; b++) acc[b] += sz * gps[q][b] + sg * vs[q][b];
        }
#pragma GCC unroll 32
        for (int b = 0; b < hb; b++) store8(row + 8 * b, acc[b]);
    }
    for (int k = 0; k < O; k++) { /* ∂/∂W2 += go hᵀ */
        float *row = mine->gw2 + (int64_t)k * H;
#pragma GCC unroll 32
        for (int b = 0; b < hb; b++) acc[b] = load8(row + 8 * b);
        for (int q = 0; q < count; q++) {
            v8 s = splat(go[q * O + k]);
#pragma GCC unroll 32
            for (int b = 0; b < hb; b++) acc[b] += s * hs[q][b];
        }
        if (k == 0) {
#pragma GCC unroll 32
            for (int b = 0; b < hb; b++) acc[b] += a_sum[b];
        }
#pragma GCC unroll 32
        for (int b = 0; b < hb; b++) store8(row + 8 * b, acc[b]);
    }
#pragma GCC unroll 32
    for (int b = 0; b < hb; b++) store8(mine->gb1 + 8 * b, load8(mine->gb1 + 8 * b) + gp_sum[b]);
}

static int shape_ok(int inputs, int hidden, int outputs) {
    return hidden % 8 == 0 && hidden > 0 && hidden <= MAX_HIDDEN && inputs > 0 && inputs <= MAX_WIDTH
           && outputs > 0 && outputs <= MAX_WIDTH;
}

/* 1 where relu_mlp_forward and relu_mlp_backward take this shape: the callers ask here, so the
 * limits live in one place. */
int relu_mlp_takes(int inputs, int hidden, int outputs) { return shape_ok(inputs, hidden, outputs); }

/* out (N×O) and, unless NULL, slope (N×I). Returns 0 on a shape it does not take or no memory. */
int relu_mlp_forward(const float *z, int64_t n, int inputs, int hidden, int outputs, const float *w1,
                     const float *b1, const float *w2, const float *b2, float *out, float *slope, int threads) {
    Layout l = {0};
    if (!shape_ok(inputs, hidden, outputs)) return 0;
    if (!layout_make(&l, w1, b1, w2, b2, inputs, hidden, outputs)) return layout_free(&l), 0;
    const int ob = l.out8 / 8, ib = l.in8 / 8, hb = hidden / 8;
#define FORWARD_LOOP(HB, OB, IB)                                                                             \
    _Pragma("omp parallel for schedule(static) num_threads(threads)")                                       \
    for (int64_t p = 0; p < n; p++) forward_point(&l, z + p * inputs, out + p * outputs, slope ? slope + p * inputs : NULL, HB, OB, IB)
    if (hb == 8 && ob == 2 && ib == 3) /* the preview's SDF network (19 → 64 → 16), specialised */
        FORWARD_LOOP(8, 2, 3);
    else
        FORWARD_LOOP(hb, ob, ib);
    layout_free(&l);
    return 1;
}

/* Weight gradients (written, not added) and, unless NULL, grad_z (N×I); gs may be NULL (no slope
 * gradient). Returns 0 on a shape it does not take or no memory. */
int relu_mlp_backward(const float *z, int64_t n, int inputs, int hidden, int outputs, const float *w1,
                      const float *b1, const float *w2, const float *go, const float *gs, float *gz,
                      float *gw1, float *gb1, float *gw2, float *gb2, int threads) {
    Layout l = {0};
    if (!shape_ok(inputs, hidden, outputs)) return 0;
    if (threads < 1) threads = 1;
    const int64_t chunks = n > 0 ? (n + CHUNK - 1) / CHUNK : 1;
    Sums *sums = calloc((size_t)chunks, sizeof(Sums));
    size_t per_chunk = (size_t)inputs * hidden + (size_t)outputs * hidden + hidden + outputs;
    float *storage = calloc(per_chunk * chunks, sizeof(float));
    int ok = sums && storage && layout_make(&l, w1, b1, w2, NULL, inputs, hidden, outputs);
    if (ok) {
        for (int64_t c = 0; c < chunks; c++) {
            float *base = storage + per_chunk * c;
            sums[c].gw1t = base, sums[c].gw2 = base + inputs * hidden;
            sums[c].gb1 = sums[c].gw2 + outputs * hidden, sums[c].gb2 = sums[c].gb1 + hidden;
        }
        const int hb = hidden / 8, ib = l.in8 / 8;
#define BACKWARD_LOOP(HB, IB)                                                                                \
    _Pragma("omp parallel for schedule(static) num_threads(threads)")                                       \
    for (int64_t c = 0; c < chunks; c++) {                                                                   \
        const int64_t end = (c + 1) * CHUNK < n ? (c + 1) * CHUNK : n;                                       \
        for (int64_t p = c * CHUNK; p < end; p += BLOCK)                                                     \
            backward_block(&l, z + p * inputs, go + p * outputs, gs ? gs + p * inputs : NULL,                \
                           gz ? gz + p * inputs : NULL, end - p < BLOCK ? (int)(end - p) : BLOCK, &sums[c], HB, IB); \
    }
        if (hb == 8 && ib == 3)
            BACKWARD_LOOP(8, 3)
        else
            BACKWARD_LOOP(hb, ib)
        memset(gw1, 0, sizeof(float) * inputs * hidden), memset(gw2, 0, sizeof(float) * outputs * hidden);
        memset(gb1, 0, sizeof(float) * hidden), memset(gb2, 0, sizeof(float) * outputs);
        for (int64_t c = 0; c < chunks; c++) { /* in chunk order: repeatable */
            for (int i = 0; i < inputs; i++)
                for (int j = 0; j < hidden; j++) gw1[j * inputs + i] += sums[c].gw1t[i * hidden + j];
            for (int e = 0; e < outputs * hidden; e++) gw2[e] += sums[c].gw2[e];
            for (int j = 0; j < hidden; j++) gb1[j] += sums[c].gb1[j];
            for (int k = 0; k < outputs; k++) gb2[k] += sums[c].gb2[k];
        }
    }
    layout_free(&l); /* free(NULL) where layout_make never ran */
    free(sums), free(storage);
    return ok;
}
