/* Brute-force nearest neighbours for L_geo (hi_neus.nearest): for each point of a, the index of
 * the point of b closest to it. A step matches ~1024 pulled points against ~1024 targets, far too
 * few for a tree to pay; in PyTorch the match is a matrix product, an argmin over it and their
 * temporaries, here one pass over b per point of a (1–1.6 ms less per Hi-NeuS step on the 2-core
 * AMD EPYC VM).
 *
 * b is copied once into coordinate planes padded to 8, so the distances to 8 of its points are one
 * vector expression; the padding lies at +inf and is never picked. Ties go to the lowest index,
 * as torch.argmin's. The distance is |a − b|² itself, not |b|² − 2 a·b: no cancellation.
 */
#include <math.h>
#include <omp.h>
#include <stdint.h>
#include <stdlib.h>

typedef float v8 __attribute__((vector_size(32)));
typedef int32_t v8i __attribute__((vector_size(32)));

/* a: na × 3, b: nb × 3 (nb ≥ 1); index: na. Returns 0 when the planes cannot be allocated. */
int nearest_index(const float *a, int64_t na, const float *b, int64_t nb, int64_t *index, int threads) {
    const int64_t blocks = (nb + 7) / 8;
    v8 *planes = aligned_alloc(32, (size_t)blocks * 3 * sizeof(v8)); /* block k: x, y, z of 8 points */
    if (!planes) return 0;
    for (int64_t k = 0; k < blocks; k++)
        for (int c = 0; c < 3; c++)
            for (int lane = 0; lane < 8; lane++) {
                int64_t j = 8 * k + lane;
                planes[3 * k + c][lane] = j < nb ? b[3 * j + c] : INFINITY;
            }
#pragma omp parallel for schedule(static) num_threads(threads)
    for (int64_t i = 0; i < na; i++) {
        const v8 x = (v8){} + a[3 * i], y = (v8){} + a[3 * i + 1], z = (v8){} + a[3 * i + 2]; /* splats */
        v8 best = (v8){} + INFINITY;
        v8i best_block = {};
        for (int64_t k = 0; k < blocks; k++) {
            v8 dx = planes[3 * k] - x, dy = planes[3 * k + 1] - y, dz = planes[3 * k + 2] - z;
            v8 squared = dx * dx + dy * dy + dz * dz;
            v8i closer = squared < best; /* strict: an equal later point does not replace an earlier one */
            best = (v8)((closer & (v8i)squared) | (~closer & (v8i)best));
            best_block = (closer & ((v8i){} + (int32_t)k)) | (~closer & best_block);
        }
        int64_t chosen = -1;
        float least = INFINITY;
        for (int lane = 0; lane < 8; lane++) { /* the lanes' winners: least distance, then lowest index */
            int64_t j = 8 * (int64_t)best_block[lane] + lane;
            if (j < nb && (best[lane] < least || (best[lane] == least && j < chosen) || chosen < 0)) {
                least = best[lane], chosen = j;
            }
        }
        index[i] = chosen;
    }
    free(planes);
    return 1;
}
