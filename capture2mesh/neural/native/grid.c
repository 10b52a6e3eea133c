/* Multi-resolution grid encoding on the CPU: trilinear interpolation of per-level feature tables,
 * dense-indexed where a level fits its table and hashed above (instant-ngp's spatial hash).
 *
 * Same arithmetic as the PyTorch path in encodings.py (tests check they agree). Only the table
 * gets gradients: callers take spatial derivatives by finite differences, so no derivative with
 * respect to the position (and no double backward) is ever needed.
 *
 *   x       N×3, each coordinate in [0, 1)
 *   table   T×F features, level l occupying rows [offset[l], offset[l] + size[l])
 *   out     N×(L·F), level-major: out[i, l·F + f]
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
    float slope[8][3]; /* d weight / d position, per grid-unit coordinate (x, y, z in [0, 1)) */
} Corners;

static inline void corners_of(const float *p, int resolution, int64_t size, int64_t offset, int dense,
                              Corners *c) {
    float px = p[0] * resolution, py = p[1] * resolution, pz = p[2] * resolution;
    float fx0 = floorf(px), fy0 = floorf(py), fz0 = floorf(pz);
    int64_t bx = (int64_t)fx0, by = (int64_t)fy0, bz = (int64_t)fz0;
    float fx = px - fx0, fy = py - fy0, fz = pz - fz0;
    int64_t side = (int64_t)resolution + 1;
    for (int k = 0; k < 8; k++) {
        int64_t cx = bx + ((k >> 2) & 1), cy = by + ((k >> 1) & 1), cz = bz + (k & 1);
        uint64_t index;
        if (dense) {
            index = (uint64_t)(cx + side * (cy + side * cz));
        } else {
            index = ((uint64_t)cx) ^ ((uint64_t)cy * PRIME_Y) ^ ((uint64_t)cz * PRIME_Z);
        }
        c->index[k] = offset + (int64_t)(index % (uint64_t)size);
        float wx = (k >> 2) & 1 ? fx : 1.0f - fx, wy = (k >> 1) & 1 ? fy : 1.0f - fy, wz = k & 1 ? fz : 1.0f - fz;
        c->weight[k] = wx * wy * wz;
        float r = (float)resolution; /* d frac / d position */
        c->slope[k][0] = ((k >> 2) & 1 ? r : -r) * wy * wz;
        c->slope[k][1] = ((k >> 1) & 1 ? r : -r) * wx * wz;
        c->slope[k][2] = (k & 1 ? r : -r) * wx * wy;
    }
}

void grid_forward(const float *x, int64_t n, const float *table, int features, int levels,
                  const int32_t *resolution, const int64_t *offset, const int64_t *size, const uint8_t *dense,
                  float *out, int threads) {
#pragma omp parallel for schedule(static) num_threads(threads)
    for (int64_t i = 0; i < n; i++) {
        Corners c;
        for (int l = 0; l < levels; l++) {
            float *o = out + (i * levels + l) * features;
            memset(o, 0, sizeof(float) * features);
            corners_of(x + 3 * i, resolution[l], size[l], offset[l], dense[l], &c);
            for (int k = 0; k < 8; k++) {
                const float *row = table + c.index[k] * features;
                for (int f = 0; f < features; f++) o[f] += c.weight[k] * row[f];
            }
        }
    }
}

/* grad_table holds `threads` zeroed copies of the table's shape (threads × rows × F): each thread
 * accumulates into its own copy, without atomics; the caller sums them. */
void grid_backward(const float *x, int64_t n, const float *grad_out, int features, int levels,
                   const int32_t *resolution, const int64_t *offset, const int64_t *size, const uint8_t *dense,
                   float *grad_table, int threads, int64_t rows) {
#pragma omp parallel num_threads(threads)
    {
        float *mine = grad_table + (int64_t)omp_get_thread_num() * rows * features;
#pragma omp for schedule(static)
        for (int64_t i = 0; i < n; i++) {
            Corners c;
            for (int l = 0; l < levels; l++) {
                const float *g = grad_out + (i * levels + l) * features;
                corners_of(x + 3 * i, resolution[l], size[l], offset[l], dense[l], &c);
                for (int k = 0; k < 8; k++) {
                    float *row = mine + c.index[k] * features;
                    for (int f = 0; f < features; f++) row[f] += c.weight[k] * g[f];
                }
            }
        }
    }
}

/* d out[i, l·F + f] / d x[i, d], written as jacobian[(i·L·F + l·F + f)·3 + d]: the encoding is
 * linear in the table, so this is Σ_k slope_k · table[corner_k] (used for analytic ∇f). */
void grid_jacobian(const float *x, int64_t n, const float *table, int features, int levels,
                   const int32_t *resolution, const int64_t *offset, const int64_t *size, const uint8_t *dense,
                   float *jacobian, int threads) {
#pragma omp parallel for schedule(static) num_threads(threads)
    for (int64_t i = 0; i < n; i++) {
        Corners c;
        for (int l = 0; l < levels; l++) {
            float *j = jacobian + (i * levels + l) * features * 3;
            memset(j, 0, sizeof(float) * features * 3);
            corners_of(x + 3 * i, resolution[l], size[l], offset[l], dense[l], &c);
            for (int k = 0; k < 8; k++) {
                const float *row = table + c.index[k] * features;
                for (int f = 0; f < features; f++)
                    for (int d = 0; d < 3; d++) j[f * 3 + d] += c.slope[k][d] * row[f];
            }
        }
    }
}

/* The table's gradient of Σ grad_jacobian · jacobian, into per-thread copies as grid_backward. */
void grid_jacobian_backward(const float *x, int64_t n, const float *grad_jacobian, int features, int levels,
                            const int32_t *resolution, const int64_t *offset, const int64_t *size,
                            const uint8_t *dense, float *grad_table, int threads, int64_t rows) {
#pragma omp parallel num_threads(threads)
    {
        float *mine = grad_table + (int64_t)omp_get_thread_num() * rows * features;
#pragma omp for schedule(static)
        for (int64_t i = 0; i < n; i++) {
            Corners c;
            for (int l = 0; l < levels; l++) {
                const float *g = grad_jacobian + (i * levels + l) * features * 3;
                corners_of(x + 3 * i, resolution[l], size[l], offset[l], dense[l], &c);
                for (int k = 0; k < 8; k++) {
                    float *row = mine + c.index[k] * features;
                    for (int f = 0; f < features; f++)
                        row[f] += c.slope[k][0] * g[f * 3] + c.slope[k][1] * g[f * 3 + 1] + c.slope[k][2] * g[f * 3 + 2];
                }
            }
        }
    }
}
