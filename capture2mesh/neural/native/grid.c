/* Multi-resolution grid encoding on the CPU: trilinear interpolation of per-level feature tables,
 * dense-indexed where a level fits its table and hashed above (instant-ngp's spatial hash).
 *
 * Same arithmetic as the PyTorch path in encodings.py (tests check they agree). Only the table
 * gets gradients (the Jacobian in x is its own output, linear in the table): no derivative with
 * respect to the position and no double backward is ever needed.
 *
 *   x       N×3, each coordinate in [0, 1)
 *   table   T×F features, level l occupying rows [offset[l], offset[l] + size[l])
 *   out     N×(L·F), level-major: out[i, l·F + f]
 *
 * Speed: the corner indices are the cost (the arithmetic per corner is a few multiply-adds), so
 * they are built from per-axis terms (8 adds or XORs, not 8 hashes), and a hashed level whose size
 * is a power of two (always, for GridConfig's tables) wraps with a mask instead of a 64-bit modulo.
 * The low 32 bits of the hash only depend on the low 32 bits of its terms, so uint32 arithmetic
 * gives the PyTorch path's int64 result under a mask below 2^32. Every kernel runs level by level
 * (all points of one level, then the next): a level's rows (≤ 512 KiB at the preview sizes) stay in
 * the core's cache, where a point-by-point order cycles through every level's rows. In training
 * that took the four kernels from 19 to 13–15 ms per step.
 */
#include <math.h>
#include <omp.h>
#include <stdint.h>
#include <string.h>

#define PRIME_Y 2654435761u
#define PRIME_Z 805459861u

typedef struct {
    int64_t index[8];
    float weight[8];
    float frac[3];
} Corners;

/* Corner k = (k>>2 & 1, k>>1 & 1, k & 1) in (x, y, z), as corners in encodings.py. */
static inline void corners_of(const float *p, int resolution, int64_t size, int64_t offset, int dense,
                              Corners *c) {
    float px = p[0] * resolution, py = p[1] * resolution, pz = p[2] * resolution;
    float fx0 = floorf(px), fy0 = floorf(py), fz0 = floorf(pz);
    int64_t bx = (int64_t)fx0, by = (int64_t)fy0, bz = (int64_t)fz0;
    float fx = px - fx0, fy = py - fy0, fz = pz - fz0;
    c->frac[0] = fx, c->frac[1] = fy, c->frac[2] = fz;
    if (dense) { /* x ∈ [0, 1) keeps every corner inside the (r + 1)³ rows: no wrap */
        int64_t side = (int64_t)resolution + 1;
        int64_t base = offset + bx + side * (by + side * bz);
        int64_t ty = side, tz = side * side;
        for (int k = 0; k < 8; k++)
            c->index[k] = base + ((k >> 2) & 1) + ((k >> 1) & 1) * ty + (k & 1) * tz;
    } else if ((size & (size - 1)) == 0) {
        uint32_t mask = (uint32_t)(size - 1);
        uint32_t hx[2] = {(uint32_t)bx, (uint32_t)bx + 1u};
        uint32_t hy[2] = {(uint32_t)by * PRIME_Y, ((uint32_t)by + 1u) * PRIME_Y};
        uint32_t hz[2] = {(uint32_t)bz * PRIME_Z, ((uint32_t)bz + 1u) * PRIME_Z};
        for (int k = 0; k < 8; k++)
            c->index[k] = offset + (int64_t)((hx[(k >> 2) & 1] ^ hy[(k >> 1) & 1] ^ hz[k & 1]) & mask);
    } else {
        for (int k = 0; k < 8; k++) {
            uint64_t cx = (uint64_t)(bx + ((k >> 2) & 1)), cy = (uint64_t)(by + ((k >> 1) & 1)), cz = (uint64_t)(bz + (k & 1));
            c->index[k] = offset + (int64_t)((cx ^ (cy * PRIME_Y) ^ (cz * PRIME_Z)) % (uint64_t)size);
        }
    }
    float wx[2] = {1.0f - fx, fx}, wy[2] = {1.0f - fy, fy}, wz[2] = {1.0f - fz, fz};
    for (int k = 0; k < 8; k++) c->weight[k] = wx[(k >> 2) & 1] * wy[(k >> 1) & 1] * wz[k & 1];
}

/* along[k] = ∇weight_k · g (per unit of x in [0, 1)): how fast corner k's trilinear weight grows
 * along g. ∂w_k/∂x = ±r w_y w_z (− for the lower corner), likewise for y and z. */
static inline void weight_slopes_along(const Corners *c, int resolution, const float g[3], float along[8]) {
    float fx = c->frac[0], fy = c->frac[1], fz = c->frac[2], r = (float)resolution;
    float wx[2] = {1.0f - fx, fx}, wy[2] = {1.0f - fy, fy}, wz[2] = {1.0f - fz, fz};
    float gx[2] = {-r * g[0], r * g[0]}, gy[2] = {-r * g[1], r * g[1]}, gz[2] = {-r * g[2], r * g[2]};
    for (int k = 0; k < 8; k++) {
        int a = (k >> 2) & 1, b = (k >> 1) & 1, d = k & 1;
        along[k] = gx[a] * wy[b] * wz[d] + gy[b] * wx[a] * wz[d] + gz[d] * wx[a] * wy[b];
    }
}

/* The gradient of the trilinear interpolation of corner values v (per unit of x in [0, 1)): along
 * each axis, the resolution times the edge differences blended bilinearly over the other two. */
static inline void trilinear_gradient(const float v[8], const float frac[3], float resolution, float g[3]) {
    float fx = frac[0], fy = frac[1], fz = frac[2], gx = 1.0f - fx, gy = 1.0f - fy, gz = 1.0f - fz;
    g[0] = resolution * (gy * (gz * (v[4] - v[0]) + fz * (v[5] - v[1])) + fy * (gz * (v[6] - v[2]) + fz * (v[7] - v[3])));
    g[1] = resolution * (gx * (gz * (v[2] - v[0]) + fz * (v[3] - v[1])) + fx * (gz * (v[6] - v[4]) + fz * (v[7] - v[5])));
    g[2] = resolution * (gx * (gy * (v[1] - v[0]) + fy * (v[3] - v[2])) + fx * (gy * (v[5] - v[4]) + fy * (v[7] - v[6])));
}

void grid_forward(const float *x, int64_t n, const float *table, int features, int levels,
                  const int32_t *resolution, const int64_t *offset, const int64_t *size, const uint8_t *dense,
                  float *out, int threads) {
#pragma omp parallel num_threads(threads)
    for (int l = 0; l < levels; l++) { /* level-major: each level's rows stay in the core's cache */
        Corners c;
#pragma omp for schedule(static) nowait
        for (int64_t i = 0; i < n; i++) {
            float *o = out + (i * levels + l) * features;
            corners_of(x + 3 * i, resolution[l], size[l], offset[l], dense[l], &c);
            if (features == 2) {
                float a = 0.0f, b = 0.0f;
                for (int k = 0; k < 8; k++) {
                    const float *row = table + c.index[k] * 2;
                    a += c.weight[k] * row[0];
                    b += c.weight[k] * row[1];
                }
                o[0] = a, o[1] = b;
                continue;
            }
            memset(o, 0, sizeof(float) * features);
            for (int k = 0; k < 8; k++) {
                const float *row = table + c.index[k] * features;
                for (int f = 0; f < features; f++) o[f] += c.weight[k] * row[f];
            }
        }
    }
}

/* grad_table (rows × F, zeroed) is shared: threads split the levels, whose rows are disjoint, so
 * no two threads ever add to the same row (no atomics, no per-thread copies to zero and sum). */
void grid_backward(const float *x, int64_t n, const float *grad_out, int features, int levels,
                   const int32_t *resolution, const int64_t *offset, const int64_t *size, const uint8_t *dense,
                   float *grad_table, int threads) {
#pragma omp parallel for schedule(dynamic, 1) num_threads(threads)
    for (int l = 0; l < levels; l++) {
        Corners c;
        for (int64_t i = 0; i < n; i++) {
            const float *g = grad_out + (i * levels + l) * features;
            corners_of(x + 3 * i, resolution[l], size[l], offset[l], dense[l], &c);
            for (int k = 0; k < 8; k++) {
                float *row = grad_table + c.index[k] * features;
                for (int f = 0; f < features; f++) row[f] += c.weight[k] * g[f];
            }
        }
    }
}

/* The encoding (as grid_forward) and its Jacobian in x, for analytic ∇f: jac[(i·L·F + l·F + f)·3 + d]
 * = ∂out[i, l·F + f]/∂x_d per unit of x in [0, 1), the trilinear gradient of feature f's corner
 * values. One pass computes both from the same corners, level-major as grid_forward. */
void grid_forward_jacobian(const float *x, int64_t n, const float *table, int features, int levels,
                           const int32_t *resolution, const int64_t *offset, const int64_t *size,
                           const uint8_t *dense, float *out, float *jac, int threads) {
#pragma omp parallel num_threads(threads)
    for (int l = 0; l < levels; l++) {
        Corners c;
#pragma omp for schedule(static) nowait
        for (int64_t i = 0; i < n; i++) {
            float *o = out + (i * levels + l) * features, *j = jac + (i * levels + l) * features * 3;
            corners_of(x + 3 * i, resolution[l], size[l], offset[l], dense[l], &c);
            for (int f = 0; f < features; f++) {
                float v[8], sum = 0.0f;
                for (int k = 0; k < 8; k++) {
                    v[k] = table[c.index[k] * features + f];
                    sum += c.weight[k] * v[k];
                }
                o[f] = sum;
                trilinear_gradient(v, c.frac, (float)resolution[l], j + 3 * f);
            }
        }
    }
}

/* Backward of grid_forward_jacobian: both outputs are linear in the table, so corner row k of
 * feature f gets w_k · grad_out[f] + ∇w_k · grad_jac[f] (grad_table zeroed, shared, split by level
 * as in grid_backward). */
void grid_backward_jacobian(const float *x, int64_t n, const float *grad_out, const float *grad_jac, int features,
                            int levels, const int32_t *resolution, const int64_t *offset, const int64_t *size,
                            const uint8_t *dense, float *grad_table, int threads) {
#pragma omp parallel for schedule(dynamic, 1) num_threads(threads)
    for (int l = 0; l < levels; l++) {
        Corners c;
        float along[8];
        for (int64_t i = 0; i < n; i++) {
            const float *g = grad_out + (i * levels + l) * features, *gj = grad_jac + (i * levels + l) * features * 3;
            corners_of(x + 3 * i, resolution[l], size[l], offset[l], dense[l], &c);
            for (int f = 0; f < features; f++) {
                weight_slopes_along(&c, resolution[l], gj + 3 * f, along);
                for (int k = 0; k < 8; k++) grad_table[c.index[k] * features + f] += c.weight[k] * g[f] + along[k];
            }
        }
    }
}

/* Jᵀ s per point for the Jacobians of grid_forward_jacobian (N × W × 3, W = L·F): out[i, d] =
 * Σ_w jac[i, w, d] s[i, w], s's rows `stride` floats apart (a view of the MLP's slope). */
void jacobian_apply(const float *jac, const float *s, int64_t stride, int64_t n, int width, float *out, int threads) {
#pragma omp parallel for schedule(static) num_threads(threads)
    for (int64_t i = 0; i < n; i++) {
        const float *j = jac + i * width * 3, *si = s + i * stride;
        float o[3] = {0.0f, 0.0f, 0.0f};
        for (int w = 0; w < width; w++)
            for (int d = 0; d < 3; d++) o[d] += j[3 * w + d] * si[w];
        for (int d = 0; d < 3; d++) out[3 * i + d] = o[d];
    }
}

/* Backward of jacobian_apply for an upstream g (N × 3): grad_jac = g ⊗ s, grad_s = J g (N × W). */
void jacobian_apply_backward(const float *jac, const float *s, int64_t stride, const float *g, int64_t n, int width,
                             float *grad_jac, float *grad_s, int threads) {
#pragma omp parallel for schedule(static) num_threads(threads)
    for (int64_t i = 0; i < n; i++) {
        const float *j = jac + i * width * 3, *si = s + i * stride, *gi = g + 3 * i;
        float *gj = grad_jac + i * width * 3, *gs = grad_s + i * width;
        for (int w = 0; w < width; w++) {
            gs[w] = j[3 * w] * gi[0] + j[3 * w + 1] * gi[1] + j[3 * w + 2] * gi[2];
            for (int d = 0; d < 3; d++) gj[3 * w + d] = gi[d] * si[w];
        }
    }
}

/* The Hi-NeuS grid buffer's accumulation (hi_neus.GridBuffer.record): each sample inside [−1, 1]³
 * adds its weight, its SDF and one sample hit to the sums of its cell of the R³ grid, the cell
 * index cx + R (cy + R cz) as hi_neus.cell_index computes it; samples outside add nothing. The
 * samples come ray by ray (samples_per_ray each, sorted along the ray): a ray adds one ray hit to
 * each cell it has samples in. A line meets a convex cell in one interval, so the samples of one
 * ray in one cell are consecutive and a change of cell is a new hit. One thread: samples of one
 * ray share cells, so threads would contend for the same sums. sums is R³ × 4, each cell's four
 * sums side by side: a sample touches one cache line, not four arrays' (in training they are cold). */
void grid_buffer_record(const float *points, const float *weights, const float *sdf, int64_t n,
                        int64_t samples_per_ray, int resolution, float *sums) {
    const float half = 0.5f * (float)resolution;
    int64_t previous = -1;
    for (int64_t i = 0; i < n; i++) {
        if (i % samples_per_ray == 0) previous = -1;
        const float *p = points + 3 * i;
        if (!(fabsf(p[0]) < 1.0f && fabsf(p[1]) < 1.0f && fabsf(p[2]) < 1.0f)) {
            previous = -1;
            continue;
        }
        int64_t cell[3];
        for (int d = 0; d < 3; d++) {
            int64_t c = (int64_t)((p[d] + 1.0f) * half);
            cell[d] = c < resolution ? c : resolution - 1;
        }
        int64_t index = cell[0] + resolution * (cell[1] + resolution * cell[2]);
        float *cell_sums = sums + 4 * index;  /* Σw, Σf, hits, ray hits: one cache line */
        cell_sums[0] += weights[i];
        cell_sums[1] += sdf[i];
        cell_sums[2] += 1.0f;
        if (index != previous) cell_sums[3] += 1.0f;
        previous = index;
    }
}
