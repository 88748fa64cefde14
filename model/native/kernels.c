/*
 * Compiled loops of the detector's CPU path (pre-processing, the region stage, decoding, post-processing),
 * loaded with ctypes by model/native.py.
 *
 * Each function computes exactly what its numpy (or torch) twin computes (same floating-point expressions in
 * the same order; the build turns off FMA contraction), one grasp or one pixel at a time instead of in
 * whole-array passes. The twins stay the reference and the fallback:
 *
 *   e3g_grasp_collisions  <->  model.gripper.grasp_collisions (box gripper against a voxelised cloud)
 *   e3g_sensor_grasp_counts <-> model.sensor_check.sensor_collisions (gripper boxes against depth pixels)
 *   e3g_network_input     <->  model.preprocess.build_input (the 6-channel network input)
 *   e3g_cell_min_depth    <->  model.region_feature_propagation._cell_depth (nearest valid depth per cell)
 *   e3g_propose_regions   <->  model.region_feature_propagation.propose_region_centers (after its sigmoid/tanh)
 *   e3g_propagate_regions <->  model.region_feature_propagation.propagate_region_features (grid_sample's
 *                               bilinear features, zero padding, align_corners off, and the geometry channels)
 *   e3g_valid_depth, e3g_plane_ransac, e3g_plane_band, e3g_above_plane, e3g_standing_labels,
 *   e3g_region_moments, e3g_inside_convex, e3g_workspace_keep <-> model.workspace's steps of workspace="auto"
 *   e3g_grasp_nms         <->  model.postprocess.grasp_nms (the greedy pass)
 *   e3g_grasp_collisions_nms <-> model.postprocess.collision_checked_nms (the check, then NMS, in one pass)
 *   e3g_metric_depth, e3g_positive_median <-> model.preprocess's metric depth and valid_depth_median
 *   e3g_decode_grasps     <->  model.decode._decode_numpy (per-grasp arithmetic after torch and numpy's steps)
 *
 * Plain C99, no Python headers: the library is built as a setuptools extension (so that pip compiles
 * it where it installs the package) but never imported as a module.
 */

#include <math.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

/* Visible entry points; everything else is static. */
#if defined(_WIN32)
#define E3G_API __declspec(dllexport)
#else
#define E3G_API __attribute__((visibility("default")))
#endif

#define E3G_OK 0
#define E3G_NO_MEMORY 1
#define E3G_BAD_ARGUMENT 2
/* The cloud's extent needs a larger grid than this library builds: the caller runs its numpy twin. */
#define E3G_TOO_LARGE 3

/* At most this many columns (40 m x 40 m at 2 cm: 16 MB of index); it also bounds every cell index. */
#define MAX_COLUMNS (1LL << 22)

/* Columns of the spatial index: this many voxels (or COLUMN_M without voxels) on a side. */
#define COLUMN_VOXELS 4
#define COLUMN_M 0.02
/* Culling margin (m): far above float rounding at metre scale, far below a voxel. */
#define MARGIN 1e-4

/* The gripper box of one grasp, and the half-extents of its world-axis-aligned bounding box. */
typedef struct {
    double centre[3];
    double extent[3];
} grasp_box;

static grasp_box box_of(const double *r, const double *t, double width, double depth, double height,
                        double finger_width, double x_tail) {
    grasp_box box;
    double x_front = depth > 0.0 ? depth : 0.0;
    double half[3] = {(x_front - x_tail) / 2.0 + MARGIN, width / 2.0 + finger_width + MARGIN, height / 2.0 + MARGIN};
    double mid = (x_front + x_tail) / 2.0;
    for (int i = 0; i < 3; i++) {
        /* r is row-major 3x3: r[3 i + j] = R[i][j]; column j is local axis j in world coordinates. */
        box.centre[i] = t[i] + r[3 * i] * mid;
        box.extent[i] = fabs(r[3 * i]) * half[0] + fabs(r[3 * i + 1]) * half[1] + fabs(r[3 * i + 2]) * half[2] + MARGIN;
    }
    return box;
}

static int64_t clamp_index(double value, int64_t n) {
    if (!(value > 0.0)) return 0; /* also NaN */
    if (value >= (double)(n - 1)) return n - 1;
    return (int64_t)value;
}

/*
 * The spatial index of e3g_grasp_collisions: the test points (voxel centroids, or the raw points) of the
 * columns some grasp's bounding box reaches, sorted by column, and every grasp's box.
 */
typedef struct {
    int a, c, s;        /* columns over axes a and c; s is culled per point */
    double cell;        /* column side (m) */
    int64_t n_a, n_c;   /* columns along a and c */
    const double *origin;
    grasp_box *boxes;   /* (n,) */
    int64_t *starts;    /* (n_a * n_c + 1,) first sorted point of each column */
    double *sorted[3];  /* (m,) x, y, z of the test points in column order */
    double x_palm, x_tail, height, finger_width;
} collision_index;

static void collision_index_free(collision_index *ix) {
    free(ix->boxes);
    free(ix->starts);
    for (int i = 0; i < 3; i++) free(ix->sorted[i]);
}

/* Builds *ix for the n grasps; E3G_OK, E3G_NO_MEMORY or E3G_TOO_LARGE (then nothing is left to free). */
static int collision_index_build(collision_index *ix, const double *xs, const double *ys, const double *zs, int64_t p,
                                 const double *origin, const double *spread, double voxel_size,
                                 const double *rotations, const double *translations, const double *widths,
                                 const double *depths, int64_t n, double height, double finger_width,
                                 double palm_depth, double palm_thickness, double approach_distance) {
    const double *coords[3] = {xs, ys, zs};
    int status = E3G_NO_MEMORY;
    memset(ix, 0, sizeof(*ix));

    /* Columns over the two widest axes a and c; the third, s, is culled per point. */
    int a = 0, c = 1, s = 2;
    for (int i = 0; i < 3; i++) {
        if (spread[i] < spread[s]) s = i;
    }
    a = s == 0 ? 1 : 0;
    c = 3 - s - a;
    const double cell = voxel_size > 0.0 ? COLUMN_VOXELS * voxel_size : COLUMN_M;
    /* Checked in double before any integer conversion (also refuses NaN extents). */
    if (!((spread[a] / cell + 2.0) * (spread[c] / cell + 2.0) <= (double)MAX_COLUMNS)) return E3G_TOO_LARGE;
    /* With voxels a point's column is its voxel cell / COLUMN_VOXELS: the grid must hold the largest. */
    const int64_t n_a = voxel_size > 0.0 ? (int64_t)(spread[a] / voxel_size) / COLUMN_VOXELS + 1
                                         : (int64_t)(spread[a] / cell) + 1;
    const int64_t n_c = voxel_size > 0.0 ? (int64_t)(spread[c] / voxel_size) / COLUMN_VOXELS + 1
                                         : (int64_t)(spread[c] / cell) + 1;
    const int64_t n_columns = n_a * n_c;
    ix->a = a, ix->c = c, ix->s = s, ix->cell = cell, ix->n_a = n_a, ix->n_c = n_c, ix->origin = origin;
    ix->height = height, ix->finger_width = finger_width;
    ix->x_palm = -palm_depth;
    ix->x_tail = ix->x_palm - palm_thickness - approach_distance;

    grasp_box *boxes = malloc((size_t)(n > 0 ? n : 1) * sizeof(grasp_box));
    unsigned char *touched = calloc((size_t)n_columns, 1);
    int64_t *points_column = malloc((size_t)(p > 0 ? p : 1) * sizeof(int64_t));
    int64_t *starts = calloc((size_t)n_columns + 1, sizeof(int64_t));
    double *cx = NULL, *cy = NULL, *cz = NULL, *sx = NULL, *sy = NULL, *sz = NULL;
    int64_t *member = NULL, *fill = NULL, *cells_a = NULL, *cells_c = NULL;
    int64_t *heads = NULL, *chain = NULL, *voxel_s = NULL;
    int32_t *column_slot = NULL;
    if (!boxes || !touched || !points_column || !starts) goto done;

    /* Mark the columns some grasp's bounding box reaches. */
    for (int64_t g = 0; g < n; g++) {
        boxes[g] = box_of(rotations + 9 * g, translations + 3 * g, widths[g], depths[g], height, finger_width,
                          ix->x_tail);
        const grasp_box *b = &boxes[g];
        int64_t a0 = clamp_index((b->centre[a] - b->extent[a] - origin[a]) / cell, n_a);
        int64_t a1 = clamp_index((b->centre[a] + b->extent[a] - origin[a]) / cell, n_a);
        int64_t c0 = clamp_index((b->centre[c] - b->extent[c] - origin[c]) / cell, n_c);
        int64_t c1 = clamp_index((b->centre[c] + b->extent[c] - origin[c]) / cell, n_c);
        for (int64_t i = a0; i <= a1; i++) memset(touched + i * n_c + c0, 1, (size_t)(c1 - c0 + 1));
    }

    /* The points to test: the centroids of the voxels in touched columns, or the raw points there. */
    int64_t m = 0;
    if (voxel_size > 0.0) {
        /* Cells as model.gripper._voxel_centroids computes them; columns are whole voxels. The cells along
         * a and c are kept from the first pass (one division each per point, not two). */
        int64_t kept = 0;
        cells_a = malloc((size_t)(p > 0 ? p : 1) * sizeof(int64_t));
        cells_c = malloc((size_t)(p > 0 ? p : 1) * sizeof(int64_t));
        if (!cells_a || !cells_c) goto done;
        for (int64_t i = 0; i < p; i++) {
            const int64_t ca = (int64_t)((coords[a][i] - origin[a]) / voxel_size);
            const int64_t cc = (int64_t)((coords[c][i] - origin[c]) / voxel_size);
            const int64_t column = (ca / COLUMN_VOXELS) * n_c + cc / COLUMN_VOXELS;
            cells_a[i] = ca;
            cells_c[i] = cc;
            points_column[i] = touched[column] ? column : -1;
            kept += touched[column];
        }
        /* Voxels found through their (a, c) cell inside a touched column, then a short chain along s: a
         * depth image's surface crosses few s-cells per (a, c) cell, and the heads of the touched columns'
         * cells are a small array (no hash table to scatter into). */
        int64_t touched_count = 0;
        column_slot = malloc((size_t)n_columns * sizeof(int32_t));
        if (!column_slot) goto done;
        for (int64_t i = 0; i < n_columns; i++) column_slot[i] = touched[i] ? (int32_t)touched_count++ : -1;
        const int64_t cells_per_column = COLUMN_VOXELS * COLUMN_VOXELS;
        heads = malloc((size_t)(touched_count > 0 ? touched_count * cells_per_column : 1) * sizeof(int64_t));
        chain = malloc((size_t)(kept > 0 ? kept : 1) * sizeof(int64_t));
        voxel_s = malloc((size_t)(kept > 0 ? kept : 1) * sizeof(int64_t));
        if (!heads || !chain || !voxel_s) goto done;
        memset(heads, 0xff, (size_t)(touched_count * cells_per_column) * sizeof(int64_t)); /* all -1 */
        int64_t *counts = calloc((size_t)(kept > 0 ? kept : 1), sizeof(int64_t));
        cx = calloc((size_t)(kept > 0 ? kept : 1), sizeof(double));
        cy = calloc((size_t)(kept > 0 ? kept : 1), sizeof(double));
        cz = calloc((size_t)(kept > 0 ? kept : 1), sizeof(double));
        if (!counts || !cx || !cy || !cz) {
            free(counts);
            goto done;
        }
        for (int64_t i = 0; i < p; i++) {
            if (points_column[i] < 0) continue;
            const int64_t cs = (int64_t)((coords[s][i] - origin[s]) / voxel_size);
            const int64_t inner = (cells_a[i] % COLUMN_VOXELS) * COLUMN_VOXELS + cells_c[i] % COLUMN_VOXELS;
            int64_t *head = heads + (int64_t)column_slot[points_column[i]] * cells_per_column + inner;
            int64_t v = *head;
            while (v >= 0 && voxel_s[v] != cs) v = chain[v];
            if (v < 0) { /* a new voxel, first in its (a, c) cell's chain */
                v = m++;
                voxel_s[v] = cs;
                chain[v] = *head;
                *head = v;
            }
            /* Sums in point order, as np.bincount adds its weights. */
            cx[v] += xs[i];
            cy[v] += ys[i];
            cz[v] += zs[i];
            counts[v]++;
        }
        for (int64_t v = 0; v < m; v++) {
            cx[v] /= (double)counts[v];
            cy[v] /= (double)counts[v];
            cz[v] /= (double)counts[v];
        }
        free(counts);
    } else {
        cx = malloc((size_t)(p > 0 ? p : 1) * sizeof(double));
        cy = malloc((size_t)(p > 0 ? p : 1) * sizeof(double));
        cz = malloc((size_t)(p > 0 ? p : 1) * sizeof(double));
        if (!cx || !cy || !cz) goto done;
        for (int64_t i = 0; i < p; i++) {
            int64_t column = clamp_index((coords[a][i] - origin[a]) / cell, n_a) * n_c +
                             clamp_index((coords[c][i] - origin[c]) / cell, n_c);
            if (!touched[column]) continue;
            cx[m] = xs[i];
            cy[m] = ys[i];
            cz[m] = zs[i];
            m++;
        }
    }

    /* Counting sort of the test points by their own column (its culling must see them where they are). */
    const double *test[3] = {cx, cy, cz};
    member = malloc((size_t)(m > 0 ? m : 1) * sizeof(int64_t));
    fill = malloc((size_t)(m > 0 ? m : 1) * sizeof(int64_t));
    sx = malloc((size_t)(m > 0 ? m : 1) * sizeof(double));
    sy = malloc((size_t)(m > 0 ? m : 1) * sizeof(double));
    sz = malloc((size_t)(m > 0 ? m : 1) * sizeof(double));
    if (!member || !fill || !sx || !sy || !sz) goto done;
    for (int64_t j = 0; j < m; j++) {
        member[j] = clamp_index((test[a][j] - origin[a]) / cell, n_a) * n_c + clamp_index((test[c][j] - origin[c]) / cell, n_c);
        starts[member[j] + 1]++;
    }
    for (int64_t i = 0; i < n_columns; i++) starts[i + 1] += starts[i];
    for (int64_t j = 0; j < m; j++) fill[j] = starts[member[j]]++;
    for (int64_t i = n_columns; i > 0; i--) starts[i] = starts[i - 1];
    starts[0] = 0;
    for (int64_t j = 0; j < m; j++) {
        sx[fill[j]] = cx[j];
        sy[fill[j]] = cy[j];
        sz[fill[j]] = cz[j];
    }
    /* The index owns these; everything else is scratch. */
    ix->boxes = boxes, ix->starts = starts, ix->sorted[0] = sx, ix->sorted[1] = sy, ix->sorted[2] = sz;
    boxes = NULL, starts = NULL, sx = sy = sz = NULL;
    status = E3G_OK;

done:
    free(boxes);
    free(touched);
    free(points_column);
    free(starts);
    free(cx);
    free(cy);
    free(cz);
    free(sx);
    free(sy);
    free(sz);
    free(member);
    free(fill);
    free(cells_a);
    free(cells_c);
    free(heads);
    free(chain);
    free(voxel_s);
    free(column_slot);
    return status;
}

/* Grasp g's counts against the index: the points between the fingers, and those in the fingers, the palm or
 * the approach corridor. */
static void grasp_box_counts(const collision_index *ix, int64_t g, const double *rotations,
                             const double *translations, const double *widths, const double *depths,
                             int64_t *between, int64_t *colliding) {
    const int a = ix->a, c = ix->c, s = ix->s;
    const double cell = ix->cell, *origin = ix->origin;
    const int64_t n_a = ix->n_a, n_c = ix->n_c;
    const double *sx = ix->sorted[0], *sy = ix->sorted[1], *sz = ix->sorted[2], *along_s = ix->sorted[s];
    const double half_height = ix->height / 2.0, x_palm = ix->x_palm, x_tail = ix->x_tail;
    const grasp_box *b = &ix->boxes[g];
    const double *r = rotations + 9 * g, *t = translations + 3 * g;
    const double half_w = widths[g] / 2.0, outer_w = half_w + ix->finger_width, depth = depths[g];
    const double s_lo = b->centre[s] - b->extent[s], s_hi = b->centre[s] + b->extent[s];
    int64_t a0 = clamp_index((b->centre[a] - b->extent[a] - origin[a]) / cell, n_a);
    int64_t a1 = clamp_index((b->centre[a] + b->extent[a] - origin[a]) / cell, n_a);
    int64_t c0 = clamp_index((b->centre[c] - b->extent[c] - origin[c]) / cell, n_c);
    int64_t c1 = clamp_index((b->centre[c] + b->extent[c] - origin[c]) / cell, n_c);
    int64_t inside_between = 0, inside_solid = 0;
    for (int64_t i = a0; i <= a1; i++) {
        for (int64_t j = ix->starts[i * n_c + c0]; j < ix->starts[i * n_c + c1 + 1]; j++) {
            if (along_s[j] < s_lo || along_s[j] > s_hi) continue;
            const double o0 = sx[j] - t[0], o1 = sy[j] - t[1], o2 = sz[j] - t[2];
            /* p_g = R^T (p - t), each row as numpy's einsum sums it: k = 0, 1, 2 in order. */
            const double zg = o0 * r[2] + o1 * r[5] + o2 * r[8];
            if (!(fabs(zg) < half_height)) continue;
            const double x = o0 * r[0] + o1 * r[3] + o2 * r[6];
            const double abs_y = fabs(o0 * r[1] + o1 * r[4] + o2 * r[7]);
            const int outer = abs_y < outer_w;
            const int along_fingers = x > x_palm && x < depth;
            const int fingers = outer && along_fingers && abs_y > half_w;
            const int behind = outer && x > x_tail && x < x_palm;
            inside_solid += fingers || behind;
            inside_between += along_fingers && abs_y <= half_w;
        }
    }
    *between = inside_between;
    *colliding = inside_solid;
}

/*
 * Box-gripper verdict counts of n grasps against p points (model.gripper.grasp_collisions).
 *
 * points: three coordinate rows x, y, z (finite; origin is their minimum, spread max - min).
 * voxel_size > 0: the points are first averaged per occupied voxel of the grid anchored at origin (only
 * the voxels some box can reach: whole voxels, so their centroids are unchanged), sums in point order.
 * rotations: (n, 3, 3) row-major; translations: (n, 3); widths, depths: (n,).
 * between[g]: points in the closing region; colliding[g]: points in the fingers, palm or approach corridor.
 */
E3G_API int e3g_grasp_collisions(const double *xs, const double *ys, const double *zs, int64_t p,
                                 const double *origin, const double *spread, double voxel_size,
                                 const double *rotations, const double *translations, const double *widths,
                                 const double *depths, int64_t n, double height, double finger_width,
                                 double palm_depth, double palm_thickness, double approach_distance,
                                 int64_t *between, int64_t *colliding) {
    memset(between, 0, (size_t)(n > 0 ? n : 0) * sizeof(int64_t));
    memset(colliding, 0, (size_t)(n > 0 ? n : 0) * sizeof(int64_t));
    if (n == 0 || p == 0) return E3G_OK;
    if (n < 0 || p < 0) return E3G_BAD_ARGUMENT;
    collision_index ix;
    const int status = collision_index_build(&ix, xs, ys, zs, p, origin, spread, voxel_size, rotations, translations,
                                             widths, depths, n, height, finger_width, palm_depth, palm_thickness,
                                             approach_distance);
    if (status != E3G_OK) return status;
    for (int64_t g = 0; g < n; g++)
        grasp_box_counts(&ix, g, rotations, translations, widths, depths, between + g, colliding + g);
    collision_index_free(&ix);
    return E3G_OK;
}

/* Whether kept grasp j suppresses grasp i in the greedy NMS of e3g_grasp_nms (see there). */
static inline int nms_suppresses(const double *ti, const double *ri, const double *tj, const double *rj,
                                 double distance, double cos_angle) {
    const double dx = ti[0] - tj[0], dy = ti[1] - tj[1], dz = ti[2] - tj[2];
    if (!(sqrt(dx * dx + dy * dy + dz * dz) < distance)) return 0;
    double col[3];
    for (int c = 0; c < 3; c++) col[c] = rj[c] * ri[c] + rj[3 + c] * ri[3 + c] + rj[6 + c] * ri[6 + c];
    const double first = col[0], rest = col[1] + col[2];
    const double trace = first + rest > first - rest ? first + rest : first - rest;
    return (trace - 1.0) / 2.0 > cos_angle;
}

/*
 * The collision check and the greedy NMS of model.postprocess (grasp_collisions, keep the valid grasps, then
 * grasp_nms) in one pass over n grasps given best first: grasp i is kept iff no kept better grasp suppresses
 * it and it is valid (colliding <= tolerance and between >= empty_threshold). A suppressed grasp is dropped
 * whatever its verdict, so only the others are counted: the same kept grasps as the two steps, with a
 * fraction of the boxes counted. Arguments as e3g_grasp_collisions, then NMS's (e3g_grasp_nms); keep: (n,)
 * 1 or 0.
 */
E3G_API int e3g_grasp_collisions_nms(const double *xs, const double *ys, const double *zs, int64_t p,
                                     const double *origin, const double *spread, double voxel_size,
                                     const double *rotations, const double *translations, const double *widths,
                                     const double *depths, int64_t n, double height, double finger_width,
                                     double palm_depth, double palm_thickness, double approach_distance,
                                     int64_t collision_tolerance, int64_t empty_threshold, double distance,
                                     double cos_angle, uint8_t *keep) {
    if (n < 0 || p < 0) return E3G_BAD_ARGUMENT;
    collision_index ix;
    int status = E3G_OK;
    if (p > 0 && n > 0) {
        status = collision_index_build(&ix, xs, ys, zs, p, origin, spread, voxel_size, rotations, translations,
                                       widths, depths, n, height, finger_width, palm_depth, palm_thickness,
                                       approach_distance);
        if (status != E3G_OK) return status;
    }
    for (int64_t i = 0; i < n; i++) {
        const double *ti = translations + 3 * i, *ri = rotations + 9 * i;
        int suppressed = 0;
        for (int64_t j = 0; j < i && !suppressed; j++)
            suppressed = keep[j] && nms_suppresses(ti, ri, translations + 3 * j, rotations + 9 * j, distance, cos_angle);
        keep[i] = 0;
        if (suppressed) continue;
        int64_t between = 0, colliding = 0; /* no points: nothing collides, everything is empty */
        if (p > 0) grasp_box_counts(&ix, i, rotations, translations, widths, depths, &between, &colliding);
        keep[i] = (uint8_t)(colliding <= collision_tolerance && between >= empty_threshold);
    }
    if (p > 0 && n > 0) collision_index_free(&ix);
    return E3G_OK;
}

/*
 * The pixels of one box's window (sensor_box_counts), for one depth dtype: the loop is written once per dtype
 * so that the per-pixel depth range test compiles without a dtype switch. ray_u holds the window columns'
 * ((double)u - cx) / fx, and each row's ((double)v - cy) / fy is taken once: the same values as computing
 * them at every pixel, without two divisions per pixel.
 */
#define E3G_WINDOW_COUNT(NAME, TYPE)                                                                          \
    static double NAME(const TYPE *depth, int64_t w, double scale, double fy, double cy, int64_t u0,          \
                       int64_t v0, int64_t cols, int64_t rows, int64_t step, double z_near, double z_far,    \
                       const double *ray_u, const double *r, const double *t, const double *lo,              \
                       const double *hi) {                                                                   \
        double inside = 0.0;                                                                                 \
        for (int64_t row = 0; row < rows; row++) {                                                           \
            const int64_t v = v0 + row * step;                                                               \
            const TYPE *line = depth + v * w + u0;                                                           \
            const double ray_v = ((double)v - cy) / fy;                                                      \
            for (int64_t col = 0; col < cols; col++) {                                                       \
                const double raw = (double)line[col * step];                                                 \
                if (!(raw >= z_near && raw <= z_far)) continue;                                              \
                const double z = raw * scale;                                                                \
                const double px = ray_u[col] * z, py = ray_v * z;                                            \
                const double o0 = px - t[0], o1 = py - t[1], o2 = z - t[2];                                  \
                int in = 1;                                                                                  \
                for (int j = 0; j < 3 && in; j++) {                                                          \
                    const double local = o0 * r[j] + o1 * r[3 + j] + o2 * r[6 + j];                          \
                    in = local > lo[j] && local < hi[j];                                                     \
                }                                                                                            \
                if (in) inside += (double)(step * step);                                                     \
            }                                                                                                \
        }                                                                                                    \
        return inside;                                                                                       \
    }
E3G_WINDOW_COUNT(window_count_u16, uint16_t)
E3G_WINDOW_COUNT(window_count_f32, float)
E3G_WINDOW_COUNT(window_count_f64, double)
#undef E3G_WINDOW_COUNT

/*
 * Weighted count of depth pixels inside each of b boxes (model.sensor_check.sensor_collisions).
 *
 * depth: (h, w) C-contiguous raw depth, dtype 0 = uint16, 1 = float32, 2 = float64; metres = raw * scale.
 * Box i reads the pixel window u0[i] + stride[i] * (0 .. cols[i]), v0[i] + stride[i] * (0 .. rows[i]),
 * keeps raw depths in [z_near[i], z_far[i]], back-projects them (x = ((u - cx) / fx) * z, y = ((v - cy) / fy)
 * * z) and tests low[i] < R_i^T (p - t_i) < high[i] (strictly, on all three axes); each pixel inside counts
 * stride[i]^2.
 */
static int sensor_box_counts(const void *depth, int dtype, int64_t h, int64_t w, double scale, double fx,
                             double fy, double cx, double cy, int64_t b, const int64_t *u0, const int64_t *v0,
                             const int64_t *cols, const int64_t *rows, const int64_t *stride, const double *z_near,
                             const double *z_far, const double *rotations, const double *translations,
                             const double *low, const double *high, double *counts) {
    if (dtype < 0 || dtype > 2 || h < 0 || w < 0 || b < 0) return E3G_BAD_ARGUMENT;
    int64_t widest = 1;
    for (int64_t i = 0; i < b; i++) widest = cols[i] > widest ? cols[i] : widest;
    double *ray_u = malloc((size_t)widest * sizeof(double));
    if (ray_u == NULL) return E3G_NO_MEMORY;
    for (int64_t i = 0; i < b; i++) {
        const double *r = rotations + 9 * i, *t = translations + 3 * i, *lo = low + 3 * i, *hi = high + 3 * i;
        const int64_t step = stride[i];
        counts[i] = 0.0;
        if (cols[i] <= 0 || rows[i] <= 0) continue;
        if (step < 1 || u0[i] < 0 || v0[i] < 0 || u0[i] + (cols[i] - 1) * step >= w || v0[i] + (rows[i] - 1) * step >= h) {
            free(ray_u);
            return E3G_BAD_ARGUMENT;
        }
        for (int64_t col = 0; col < cols[i]; col++) ray_u[col] = ((double)(u0[i] + col * step) - cx) / fx;
        const int64_t args_u0 = u0[i], args_v0 = v0[i], n_cols = cols[i], n_rows = rows[i];
        if (dtype == 0)
            counts[i] = window_count_u16((const uint16_t *)depth, w, scale, fy, cy, args_u0, args_v0, n_cols, n_rows,
                                         step, z_near[i], z_far[i], ray_u, r, t, lo, hi);
        else if (dtype == 1)
            counts[i] = window_count_f32((const float *)depth, w, scale, fy, cy, args_u0, args_v0, n_cols, n_rows,
                                         step, z_near[i], z_far[i], ray_u, r, t, lo, hi);
        else
            counts[i] = window_count_f64((const double *)depth, w, scale, fy, cy, args_u0, args_v0, n_cols, n_rows,
                                         step, z_near[i], z_far[i], ray_u, r, t, lo, hi);
    }
    free(ray_u);
    return E3G_OK;
}

/*
 * The sensor re-check of n grasps in one call (model.sensor_check.sensor_collisions): each grasp's three solid
 * parts as boxes in its frame (_part_boxes: left finger, right finger, palm), their camera-frame corners
 * (_corners: each coordinate ((R0 l0 + R1 l1) + R2 l2) + t), pixel windows (_windows: floor/ceil of the
 * projected corners, clipped to the image, strided to at most max_side pixels a side; a box reaching behind
 * the camera reads the whole image) and raw depth ranges, then sensor_box_counts. counts: (n, 3).
 */
E3G_API int e3g_sensor_grasp_counts(const void *depth, int dtype, int64_t h, int64_t w, double scale, double fx,
                                    double fy, double cx, double cy, double min_depth, double max_depth,
                                    const double *rotations, const double *translations, const double *widths,
                                    const double *depths, int64_t n, double height, double finger_width,
                                    double palm_depth, double palm_thickness, double max_side, double *counts) {
    if (n < 0 || h < 0 || w < 0 || !(max_side >= 1.0)) return E3G_BAD_ARGUMENT;
    if (n == 0) return E3G_OK;
    const int64_t b = 3 * n;
    int64_t *windows = malloc((size_t)b * 5 * sizeof(int64_t));
    double *boxes = malloc((size_t)b * (2 + 6 + 9 + 3) * sizeof(double));
    if (!windows || !boxes) {
        free(windows), free(boxes);
        return E3G_NO_MEMORY;
    }
    int64_t *u0 = windows, *v0 = u0 + b, *cols = v0 + b, *rows = cols + b, *stride = rows + b;
    double *z_near = boxes, *z_far = z_near + b, *low = z_far + b, *high = low + 3 * b;
    double *box_rotations = high + 3 * b, *box_translations = box_rotations + 9 * b;
    const double x_palm = -palm_depth, half_h = height / 2.0;
    for (int64_t g = 0; g < n; g++) {
        const double half_w = widths[g] / 2.0, outer = half_w + finger_width, x_front = depths[g];
        const double part_low[9] = {x_palm, -outer, -half_h, x_palm, half_w, -half_h, x_palm - palm_thickness, -outer, -half_h};
        const double part_high[9] = {x_front, -half_w, half_h, x_front, outer, half_h, x_palm, outer, half_h};
        const double *r = rotations + 9 * g, *t = translations + 3 * g;
        for (int part = 0; part < 3; part++) {
            const int64_t i = 3 * g + part;
            const double *lo = part_low + 3 * part, *hi = part_high + 3 * part;
            memcpy(low + 3 * i, lo, 3 * sizeof(double));
            memcpy(high + 3 * i, hi, 3 * sizeof(double));
            memcpy(box_rotations + 9 * i, r, 9 * sizeof(double));
            memcpy(box_translations + 3 * i, t, 3 * sizeof(double));
            double u_min = INFINITY, u_max = -INFINITY, v_min = INFINITY, v_max = -INFINITY;
            double z_min = INFINITY, z_max = -INFINITY;
            int in_front = 1;
            for (int corner = 0; corner < 8; corner++) {
                const double l[3] = {corner & 4 ? hi[0] : lo[0], corner & 2 ? hi[1] : lo[1], corner & 1 ? hi[2] : lo[2]};
                double p[3];
                for (int a = 0; a < 3; a++) p[a] = r[3 * a] * l[0] + r[3 * a + 1] * l[1] + r[3 * a + 2] * l[2] + t[a];
                const double safe_z = p[2] > 1e-6 ? p[2] : 1.0;
                const double u = fx * p[0] / safe_z + cx, v = fy * p[1] / safe_z + cy;
                in_front = in_front && p[2] > 1e-6;
                if (u < u_min) u_min = u;
                if (u > u_max) u_max = u;
                if (v < v_min) v_min = v;
                if (v > v_max) v_max = v;
                if (p[2] < z_min) z_min = p[2];
                if (p[2] > z_max) z_max = p[2];
            }
            const double fw = (double)w, fh = (double)h;
            double a0 = in_front ? floor(u_min) : 0.0, a1 = in_front ? ceil(u_max) + 1.0 : fw;
            double b0 = in_front ? floor(v_min) : 0.0, b1 = in_front ? ceil(v_max) + 1.0 : fh;
            a0 = a0 < 0.0 ? 0.0 : (a0 > fw ? fw : a0), a1 = a1 < 0.0 ? 0.0 : (a1 > fw ? fw : a1);
            b0 = b0 < 0.0 ? 0.0 : (b0 > fh ? fh : b0), b1 = b1 < 0.0 ? 0.0 : (b1 > fh ? fh : b1);
            const double span = a1 - a0 > b1 - b0 ? a1 - a0 : b1 - b0;
            const double step = ceil(span / max_side) > 1.0 ? ceil(span / max_side) : 1.0;
            u0[i] = (int64_t)a0, v0[i] = (int64_t)b0, stride[i] = (int64_t)step;
            cols[i] = (int64_t)ceil((a1 - a0) / (double)stride[i]), rows[i] = (int64_t)ceil((b1 - b0) / (double)stride[i]);
            const double near = z_min - 1e-6 > min_depth ? z_min - 1e-6 : min_depth;
            const double far = z_max + 1e-6 < max_depth ? z_max + 1e-6 : max_depth;
            z_near[i] = near / scale, z_far[i] = far / scale;
        }
    }
    const int status = sensor_box_counts(depth, dtype, h, w, scale, fx, fy, cx, cy, b, u0, v0, cols, rows, stride,
                                             z_near, z_far, box_rotations, box_translations, low, high, counts);
    free(windows), free(boxes);
    return status;
}

/*
 * The valid points of a metric depth image, row-major (model.postprocess.observed_cloud): x = ray_u * z,
 * y = ray_v * z with ray_u = (u - cx) / fx and ray_v = (v - cy) / fy, z = depth as a double; a pixel is
 * valid when its depth is > 0. Writes at most capacity points into xs, ys, zs; returns how many it wrote
 * (capacity + 1 when there are more valid pixels than that), or -1 when out of memory.
 */
E3G_API int64_t e3g_depth_cloud(const float *depth, int64_t h, int64_t w, double fx, double fy, double cx, double cy,
                                int64_t capacity, double *xs, double *ys, double *zs) {
    int64_t count = 0;
    /* The per-column ray, as numpy's (arange(w) - cx) / fx computes it once per column. */
    double *ray_u = malloc((size_t)(w > 0 ? w : 1) * sizeof(double));
    if (!ray_u) return -1;
    for (int64_t u = 0; u < w; u++) ray_u[u] = ((double)u - cx) / fx;
    for (int64_t v = 0; v < h && count <= capacity; v++) {
        const double ray_v = ((double)v - cy) / fy;
        for (int64_t u = 0; u < w; u++) {
            const float d = depth[v * w + u];
            if (!(d > 0.0f)) continue;
            if (count == capacity) { /* more than the caller counted */
                count++;
                break;
            }
            const double z = (double)d;
            xs[count] = ray_u[u] * z;
            ys[count] = ray_v * z;
            zs[count] = z;
            count++;
        }
    }
    free(ray_u);
    return count;
}

/*
 * Integer-factor area downsampling of a (h, w, channels) uint8 image, as OpenCV's cv2.resize(...,
 * INTER_AREA) computes it for an exact integer scale f on both axes (model.preprocess.prepare_frame):
 * each output value is the sum of its f x f input block, divided with OpenCV's rounding: (sum + 2) >> 2
 * for f = 2 (its SIMD path), else the nearest integer (ties to even) of sum * (1.0f / f^2) in float.
 * dst is (h / f, w / f, channels); h and w must be multiples of f.
 */
/* Sum the f pixels of every output pixel of one row of vertical sums (the factors other than 4). */
static inline void area_row_sums(const uint16_t *rows, int64_t ow, int64_t f, int64_t channels, uint32_t *acc) {
    for (int64_t ox = 0; ox < ow; ox++) {
        const uint16_t *block = rows + ox * f * channels;
        uint32_t *out = acc + ox * channels;
        for (int64_t ch = 0; ch < channels; ch++) {
            uint32_t sum = 0;
            for (int64_t dx = 0; dx < f; dx++) sum += block[dx * channels + ch];
            out[ch] = sum;
        }
    }
}

/* f = 4 (1280x720 -> 320x180): the four rows' sums, then every value's sum with the same channel of the next
 * three pixels, each in one contiguous pass (vectorised), then every fourth pixel's sums rounded as below for
 * 16 values (ties to even). 4 x 4 x 255 fits uint16. rows, blocks: (w channels,) scratch. */
static void area_downsample_4(const uint8_t *src, int64_t h, int64_t w, int64_t channels, uint8_t *dst,
                              uint16_t *rows, uint16_t *blocks) {
    const int64_t in_values = w * channels, ow = w / 4, oh = h / 4;
    for (int64_t oy = 0; oy < oh; oy++) {
        const uint8_t *r0 = src + oy * 4 * in_values, *r1 = r0 + in_values, *r2 = r1 + in_values, *r3 = r2 + in_values;
        for (int64_t i = 0; i < in_values; i++) rows[i] = (uint16_t)(r0[i] + r1[i] + r2[i] + r3[i]);
        const uint16_t *next1 = rows + channels, *next2 = next1 + channels, *next3 = next2 + channels;
        for (int64_t i = 0; i < in_values - 3 * channels; i++)
            blocks[i] = (uint16_t)(rows[i] + next1[i] + next2[i] + next3[i]);
        uint8_t *target = dst + oy * ow * channels;
        for (int64_t ox = 0; ox < ow; ox++)
            for (int64_t ch = 0; ch < channels; ch++) {
                const uint16_t sum = blocks[ox * 4 * channels + ch], q = sum >> 4, r = sum & 15;
                target[ox * channels + ch] = (uint8_t)(q + ((r > 8) | ((r == 8) & (q & 1))));
            }
    }
}

E3G_API int e3g_area_downsample_u8(const uint8_t *src, int64_t h, int64_t w, int64_t channels, int64_t f,
                                   uint8_t *dst) {
    if (f < 1 || channels < 1 || h < 0 || w < 0 || h % f != 0 || w % f != 0 || f > 256) return E3G_BAD_ARGUMENT; /* f rows of 255 fit uint16 */
    const int64_t oh = h / f, ow = w / f, row_values = ow * channels, in_values = w * channels;
    if (f == 4) {
        uint16_t *rows4 = malloc((size_t)(in_values > 0 ? in_values : 1) * sizeof(uint16_t));
        uint16_t *blocks = malloc((size_t)(in_values > 0 ? in_values : 1) * sizeof(uint16_t));
        const int status = rows4 && blocks ? E3G_OK : E3G_NO_MEMORY;
        if (status == E3G_OK) area_downsample_4(src, h, w, channels, dst, rows4, blocks);
        free(rows4), free(blocks);
        return status;
    }
    uint32_t *acc = malloc((size_t)(row_values > 0 ? row_values : 1) * sizeof(uint32_t));
    if (!acc) return E3G_NO_MEMORY;
    const float scale = 1.0f / (float)(f * f);
    /* f * f a power of two: acc * scale is exact, so lrintf's ties-to-even rounding is integer arithmetic. */
    int shift = -1;
    if (f > 2 && (f & (f - 1)) == 0) {
        shift = 0;
        while ((INT64_C(1) << shift) < f * f) shift++;
    }
    /* Sums of f rows, value by value (contiguous: the compiler vectorises it), then of f pixels. */
    uint16_t *rows = malloc((size_t)(in_values > 0 ? in_values : 1) * sizeof(uint16_t));
    if (!rows) {
        free(acc);
        return E3G_NO_MEMORY;
    }
    for (int64_t oy = 0; oy < oh; oy++) {
        const uint8_t *first = src + oy * f * in_values;
        for (int64_t i = 0; i < in_values; i++) rows[i] = first[i];
        for (int64_t dy = 1; dy < f; dy++) {
            const uint8_t *row = first + dy * in_values;
            for (int64_t i = 0; i < in_values; i++) rows[i] = (uint16_t)(rows[i] + row[i]);
        }
        area_row_sums(rows, ow, f, channels, acc);
        uint8_t *target = dst + oy * row_values;
        if (f == 2) {
            for (int64_t i = 0; i < row_values; i++) target[i] = (uint8_t)((acc[i] + 2) >> 2);
        } else if (shift > 0) {
            const uint32_t half = UINT32_C(1) << (shift - 1), low = (UINT32_C(1) << shift) - 1;
            for (int64_t i = 0; i < row_values; i++) {
                const uint32_t q = acc[i] >> shift, r = acc[i] & low;
                const uint32_t rounded = q + (uint32_t)((r > half) | ((r == half) & (q & 1u)));
                target[i] = (uint8_t)(rounded > 255 ? 255 : rounded);
            }
        } else {
            for (int64_t i = 0; i < row_values; i++) {
                const long q = lrintf((float)acc[i] * scale);
                target[i] = (uint8_t)(q > 255 ? 255 : q);
            }
        }
    }
    free(rows);
    free(acc);
    return E3G_OK;
}

/*
 * The greedy picks of farthest point sampling (model.region_feature_propagation.farthest_point_sample) on
 * precomputed float32 squared distances, frame by frame: pick, lower every inside point's distance to the
 * picked one, pick the first point with the largest distance (numpy's argmax). distances: (b, m, m);
 * inside: (b, m), 1 for the frame's valid points; first: (b,) the first pick of each frame; picks: (b, k).
 * Points outside keep distance -1, inside ones start at FLT_MAX, as the numpy loop does.
 */
E3G_API int e3g_farthest_points(const float *distances, const uint8_t *inside, const int64_t *first, int64_t b,
                                int64_t m, int64_t k, int64_t *picks) {
    if (b < 0 || m < 1 || k < 0) return E3G_BAD_ARGUMENT;
    float *dist = malloc((size_t)m * sizeof(float));
    if (!dist) return E3G_NO_MEMORY;
    for (int64_t f = 0; f < b; f++) {
        const float *matrix = distances + f * m * m;
        const uint8_t *in = inside + f * m;
        for (int64_t j = 0; j < m; j++) dist[j] = in[j] ? 3.402823466e+38f : -1.0f;
        int64_t current = first[f];
        if (current < 0 || current >= m) {
            free(dist);
            return E3G_BAD_ARGUMENT;
        }
        for (int64_t i = 0; i < k; i++) {
            picks[f * k + i] = current;
            const float *row = matrix + current * m;
            int64_t best = 0;
            for (int64_t j = 0; j < m; j++) {
                if (in[j] && row[j] < dist[j]) dist[j] = row[j];
                if (dist[j] > dist[best]) best = j;
            }
            current = best;
        }
    }
    free(dist);
    return E3G_OK;
}

/*
 * The 6-channel network input of model.preprocess.build_input, in float32 as torch computes it: the RGB
 * channels as given (bytes: (float)value / 255, as collate's .float().div_(255) makes them), the normalised
 * depth ((z - median) / scale, clamped to [-clip, clip], 0 where z <= 0) and the ray grid ((u - cx) / fx,
 * (v - cy) / fy). rgb: float32, or uint8 when rgb_bytes; (b, h, w, 3) when channels_last, else (b, 3, h, w);
 * depth: (b, h, w); median: (b,); intrinsics: (b, 4) fx, fy, cx, cy; out: (b, 6, h, w).
 */
E3G_API int e3g_network_input(const void *rgb, int rgb_bytes, int channels_last, const float *depth,
                              const float *median, const float *intrinsics, int64_t b, int64_t h, int64_t w,
                              float scale, float clip, float *out) {
    if (b < 0 || h < 0 || w < 0 || !(scale > 0.0f)) return E3G_BAD_ARGUMENT;
    const int64_t plane = h * w;
    float byte_value[256]; /* (float)v / 255, looked up instead of divided per pixel: the same values */
    for (int v = 0; v < 256; v++) byte_value[v] = (float)v / 255.0f;
    for (int64_t f = 0; f < b; f++) {
        float *x = out + f * 6 * plane;
        if (rgb_bytes) {
            const uint8_t *source = (const uint8_t *)rgb + f * 3 * plane;
            if (channels_last) {
                for (int64_t i = 0; i < plane; i++) {
                    x[i] = byte_value[source[3 * i]];
                    x[plane + i] = byte_value[source[3 * i + 1]];
                    x[2 * plane + i] = byte_value[source[3 * i + 2]];
                }
            } else {
                for (int64_t i = 0; i < 3 * plane; i++) x[i] = byte_value[source[i]];
            }
        } else {
            const float *source = (const float *)rgb + f * 3 * plane;
            if (channels_last) {
                for (int64_t i = 0; i < plane; i++) {
                    x[i] = source[3 * i];
                    x[plane + i] = source[3 * i + 1];
                    x[2 * plane + i] = source[3 * i + 2];
                }
            } else {
                memcpy(x, source, (size_t)(3 * plane) * sizeof(float));
            }
        }
        const float *z = depth + f * plane;
        const float m = median[f];
        float *normalised = x + 3 * plane;
        for (int64_t i = 0; i < plane; i++) {
            const float v = (z[i] - m) / scale;
            const float clamped = v < -clip ? -clip : (v > clip ? clip : v);
            normalised[i] = z[i] > 0.0f ? clamped : 0.0f;
        }
        const float fx = intrinsics[4 * f], fy = intrinsics[4 * f + 1];
        const float cx = intrinsics[4 * f + 2], cy = intrinsics[4 * f + 3];
        float *ray_x = x + 4 * plane, *ray_y = x + 5 * plane;
        for (int64_t u = 0; u < w; u++) ray_x[u] = ((float)u - cx) / fx; /* the first row, then copies of it */
        for (int64_t v = 0; v < h; v++) {
            const float y = ((float)v - cy) / fy;
            if (v > 0) memcpy(ray_x + v * w, ray_x, (size_t)w * sizeof(float));
            for (int64_t u = 0; u < w; u++) ray_y[v * w + u] = y;
        }
    }
    return E3G_OK;
}

/*
 * The nearest valid depth of every stride x stride cell (model.region_feature_propagation._cell_depth): the
 * minimum of the pixels > 0 in rows [i * stride, (i + 1) * stride) and columns [j * stride, (j + 1) * stride),
 * clipped to the image, 0 where the cell has none (no arithmetic, so the same values as torch's min-pool).
 * depth: (b, h, w); out: (b, cells_y, cells_x).
 */
E3G_API int e3g_cell_min_depth(const float *depth, int64_t b, int64_t h, int64_t w, int64_t stride, int64_t cells_y,
                               int64_t cells_x, float *out) {
    if (b < 0 || h < 0 || w < 0 || stride < 1 || cells_y < 0 || cells_x < 0) return E3G_BAD_ARGUMENT;
    for (int64_t f = 0; f < b; f++) {
        const float *image = depth + f * h * w;
        float *cells = out + f * cells_y * cells_x;
        for (int64_t i = 0; i < cells_y * cells_x; i++) cells[i] = 3.402823466e+38f;
        /* cell by cell along each pixel row: no division per pixel */
        for (int64_t v = 0; v < h && v < cells_y * stride; v++) {
            float *row = cells + (v / stride) * cells_x;
            const float *pixels = image + v * w;
            for (int64_t j = 0; j < cells_x && j * stride < w; j++) {
                const int64_t end = (j + 1) * stride < w ? (j + 1) * stride : w;
                float nearest = row[j];
                for (int64_t u = j * stride; u < end; u++) {
                    const float z = pixels[u] > 0.0f ? pixels[u] : 3.402823466e+38f; /* branch-free: minps */
                    nearest = z < nearest ? z : nearest;
                }
                row[j] = nearest;
            }
        }
        /* FLT_MAX marks a cell without valid pixels (an infinite depth is not valid either: torch drops it) */
        for (int64_t i = 0; i < cells_y * cells_x; i++)
            if (!(cells[i] < 3.402823466e+38f)) cells[i] = 0.0f;
    }
    return E3G_OK;
}

/*
 * workspace="auto" (model.workspace). Each kernel evaluates the numpy reference's float32 expressions in the
 * same order, so the maps and the chosen plane are the same bit for bit.
 */

/* A work map's depth: src (h, w) with element strides (stride_y, stride_x) into out (h, w), 0 where not finite
 * or <= 0. */
E3G_API int e3g_valid_depth(const float *src, int64_t h, int64_t w, int64_t stride_y, int64_t stride_x, float *out) {
    if (h < 0 || w < 0 || stride_y < 0 || stride_x < 0) return E3G_BAD_ARGUMENT;
    for (int64_t v = 0; v < h; v++) {
        const float *row = src + v * stride_y;
        for (int64_t u = 0; u < w; u++) {
            const float z = row[u * stride_x];
            out[v * w + u] = isfinite(z) && z > 0.0f ? z : 0.0f;
        }
    }
    return E3G_OK;
}

/* Points of the plane's band: |((x nx + y ny) + z nz) - offset| < band, over n points in columns x, y, z. */
static int64_t band_count(const float *x, const float *y, const float *z, int64_t n, const float *plane,
                          float band) {
    const float nx = plane[0], ny = plane[1], nz = plane[2], offset = plane[3];
    int64_t count = 0;
    for (int64_t i = 0; i < n; i++) count += fabsf(x[i] * nx + y[i] * ny + z[i] * nz - offset) < band;
    return count;
}

/*
 * Preemptive RANSAC of model.workspace._ransac_plane on a work map (depth 0 = invalid; point = depth * ray).
 * The sample is n_sample of the valid pixels in raster order, spread as numpy.linspace picks them; each
 * hypothesis t is the plane through sample points triplets[3 t .. 3 t + 2]. Hypotheses that are degenerate or
 * (with up) tilted past min_cos are out; the others are scored on every prescore_step-th sample point, the
 * `finalists` best (ties: the earlier one) again on all of them. best: the winner's index, or -1 when no
 * hypothesis qualifies or none has a point in the band; normal, point: its float32 unit normal and first point.
 */
E3G_API int e3g_plane_ransac(const float *depth, int64_t h, int64_t w, const float *ray_x, const float *ray_y,
                             int64_t n_sample, const int64_t *triplets, int64_t iterations, const float *up,
                             float min_cos, float band, int64_t prescore_step, int64_t finalists, int64_t *best,
                             float *normal_out, float *point_out) {
    if (h < 0 || w < 0 || n_sample < 1 || iterations < 0 || prescore_step < 1 || finalists < 1) return E3G_BAD_ARGUMENT;
    *best = -1;
    int64_t n_valid = 0;
    for (int64_t i = 0; i < h * w; i++) n_valid += depth[i] > 0.0f;
    if (n_valid < n_sample) return E3G_BAD_ARGUMENT;
    for (int64_t t = 0; t < 3 * iterations; t++)
        if (triplets[t] < 0 || triplets[t] >= n_sample) return E3G_BAD_ARGUMENT;
    const int64_t n_pre = (n_sample + prescore_step - 1) / prescore_step, slots = iterations > 0 ? iterations : 1;
    /* columns: the sample's x, y, z, then the prescore points' (every prescore_step-th sample point) */
    float *columns = malloc((size_t)(n_sample + n_pre) * 3 * sizeof(float));
    float *planes = malloc((size_t)slots * 4 * sizeof(float));
    int64_t *scores = malloc((size_t)slots * 2 * sizeof(int64_t));
    if (columns == NULL || planes == NULL || scores == NULL) {
        free(columns), free(planes), free(scores);
        return E3G_NO_MEMORY;
    }
    float *sx = columns, *sy = sx + n_sample, *sz = sy + n_sample;
    float *px = sz + n_sample, *py = px + n_pre, *pz = py + n_pre;
    /* numpy.linspace(0, n_valid - 1, n_sample).astype(int64): i * step, truncated; the last is exact */
    const int subsample = n_valid > n_sample;
    const double step = n_sample > 1 ? (double)(n_valid - 1) / (double)(n_sample - 1) : 0.0;
    int64_t seen = 0, taken = 0, target = 0;
    for (int64_t i = 0; i < h * w && taken < n_sample; i++) {
        const float z = depth[i];
        if (!(z > 0.0f)) continue;
        if (seen == target) {
            const double zd = (double)z;
            sx[taken] = (float)((double)ray_x[i % w] * zd);
            sy[taken] = (float)((double)ray_y[i / w] * zd);
            sz[taken] = z;
            taken++;
            if (!subsample) target = seen + 1;
            else target = taken == n_sample - 1 ? n_valid - 1 : (int64_t)((double)taken * step);
        }
        seen++;
    }
    for (int64_t i = 0; i < n_pre; i++) {
        px[i] = sx[i * prescore_step], py[i] = sy[i * prescore_step], pz[i] = sz[i * prescore_step];
    }
    int64_t kept = 0;
    for (int64_t t = 0; t < iterations; t++) {
        const int64_t ia = triplets[3 * t], ib = triplets[3 * t + 1], ic = triplets[3 * t + 2];
        const float a[3] = {sx[ia], sy[ia], sz[ia]};
        const float ab[3] = {sx[ib] - a[0], sy[ib] - a[1], sz[ib] - a[2]};
        const float ac[3] = {sx[ic] - a[0], sy[ic] - a[1], sz[ic] - a[2]};
        float n[3] = {ab[1] * ac[2] - ab[2] * ac[1], ab[2] * ac[0] - ab[0] * ac[2], ab[0] * ac[1] - ab[1] * ac[0]};
        const float length = sqrtf(n[0] * n[0] + n[1] * n[1] + n[2] * n[2]);
        const float divisor = length > 1e-30f ? length : 1e-30f;
        for (int i = 0; i < 3; i++) n[i] = n[i] / divisor;
        int ok = length > 1e-9f;
        if (up != NULL) ok = ok && fabsf(n[0] * up[0] + n[1] * up[1] + n[2] * up[2]) >= min_cos;
        if (!ok) continue;
        float *plane = planes + 4 * kept;
        plane[0] = n[0], plane[1] = n[1], plane[2] = n[2];
        plane[3] = a[0] * n[0] + a[1] * n[1] + a[2] * n[2];
        scores[2 * kept] = band_count(px, py, pz, n_pre, plane, band);
        scores[2 * kept + 1] = t;
        kept++;
    }
    /* The finalists: the best prescores, ties to the earlier hypothesis (a stable sort of -count); the winner:
     * the first finalist with the most points of the whole sample */
    int64_t winner = -1, winner_count = -1;
    for (int64_t f = 0; f < finalists && f < kept; f++) {
        int64_t pick = -1;
        for (int64_t j = 0; j < kept; j++)
            if (scores[2 * j] >= 0 && (pick < 0 || scores[2 * j] > scores[2 * pick])) pick = j;
        scores[2 * pick] = -1; /* taken */
        const int64_t count = band_count(sx, sy, sz, n_sample, planes + 4 * pick, band);
        if (count > winner_count) winner = pick, winner_count = count;
    }
    if (winner >= 0 && winner_count > 0) {
        const int64_t t = scores[2 * winner + 1], ia = triplets[3 * t];
        for (int i = 0; i < 3; i++) normal_out[i] = planes[4 * winner + i];
        point_out[0] = sx[ia], point_out[1] = sy[ia], point_out[2] = sz[ia];
        *best = t;
    }
    free(columns), free(planes), free(scores);
    return E3G_OK;
}

/* Height above the plane n.p + offset = 0 of a work-map pixel: depth * ((ray_y ny) + ((ray_x nx) + nz)) + offset. */
static inline float plane_height(float z, float rx, float ry, const float *n, float offset) {
    return z * (ry * n[1] + (rx * n[0] + n[2])) + offset;
}

/* The support band of a plane: out = depth > 0 and |height| < band (model.workspace._fit's inlier map). */
E3G_API int e3g_plane_band(const float *depth, int64_t h, int64_t w, const float *ray_x, const float *ray_y,
                           const float *normal, float offset, float band, uint8_t *out) {
    if (h < 0 || w < 0) return E3G_BAD_ARGUMENT;
    for (int64_t v = 0; v < h; v++) {
        const float *row = depth + v * w;
        uint8_t *dst = out + v * w;
        for (int64_t u = 0; u < w; u++)
            dst[u] = (row[u] > 0.0f) & (fabsf(plane_height(row[u], ray_x[u], ray_y[v], normal, offset)) < band);
    }
    return E3G_OK;
}

/*
 * Pixels of things above the plane (model.workspace._standing, before its connected components): depth > 0,
 * height > above, and not the occluded rim of a depth jump (depth - the nearest of itself and its in-image
 * 4-neighbours > jump: OpenCV's cross-shaped erosion, which ignores the border).
 */
E3G_API int e3g_above_plane(const float *depth, int64_t h, int64_t w, const float *ray_x, const float *ray_y,
                            const float *normal, float offset, float above, float jump, uint8_t *out) {
    if (h < 0 || w < 0) return E3G_BAD_ARGUMENT;
    if (h == 0 || w == 0) return E3G_OK;
    float *nearest = malloc((size_t)w * sizeof(float));
    if (nearest == NULL) return E3G_NO_MEMORY;
    for (int64_t v = 0; v < h; v++) {
        const float *row = depth + v * w;
        const float *up = v > 0 ? row - w : row, *down = v + 1 < h ? row + w : row;
        /* min(self, up, down) (a missing row repeats this one), then left and right where they exist */
        for (int64_t u = 0; u < w; u++) {
            float m = row[u] < up[u] ? row[u] : up[u];
            nearest[u] = m < down[u] ? m : down[u];
        }
        for (int64_t u = 1; u < w; u++) nearest[u] = row[u - 1] < nearest[u] ? row[u - 1] : nearest[u];
        for (int64_t u = 0; u + 1 < w; u++) nearest[u] = row[u + 1] < nearest[u] ? row[u + 1] : nearest[u];
        uint8_t *dst = out + v * w;
        for (int64_t u = 0; u < w; u++) {
            const float z = row[u];
            dst[u] = (z > 0.0f) & (plane_height(z, ray_x[u], ray_y[v], normal, offset) > above) &
                     !(z - nearest[u] > jump);
        }
    }
    free(nearest);
    return E3G_OK;
}

/*
 * The things that stand (model.workspace._standing, after its connected components): a label stands when the
 * area its pixels cover, the float64 sum in raster order of (z * z) / pixel_scale, reaches min_area and none of
 * its pixels lies within `border` pixels of the image's edge. labels: (h, w) in [0, count), 0 = none;
 * out: 1 on the pixels of standing labels.
 */
E3G_API int e3g_standing_labels(const int32_t *labels, const float *depth, int64_t h, int64_t w, int64_t count,
                                float pixel_scale, double min_area, int64_t border, uint8_t *out) {
    if (h < 0 || w < 0 || count < 1 || border < 0) return E3G_BAD_ARGUMENT;
    double *area = calloc((size_t)count, sizeof(double));
    uint8_t *standing = malloc((size_t)count);
    float *covered = malloc((size_t)(h * w > 0 ? h * w : 1) * sizeof(float));
    if (area == NULL || standing == NULL || covered == NULL) {
        free(area), free(standing), free(covered);
        return E3G_NO_MEMORY;
    }
    /* every pixel's area first, in a loop the compiler vectorises (the divisions dominate otherwise) */
    for (int64_t i = 0; i < h * w; i++) covered[i] = (depth[i] * depth[i]) / pixel_scale;
    /* A run of one label's pixels continues its running sum in a register: the same additions in the same
     * order as adding each pixel into area[label], without a store and reload per pixel. */
    int32_t current = 0;
    double sum = 0.0;
    for (int64_t i = 0; i < h * w; i++) {
        const int32_t l = labels[i];
        if (l == 0) continue;
        if (l < 0 || l >= count) {
            free(area), free(standing), free(covered);
            return E3G_BAD_ARGUMENT;
        }
        if (l != current) {
            if (current > 0) area[current] = sum;
            current = l, sum = area[l];
        }
        sum += (double)covered[i];
    }
    if (current > 0) area[current] = sum;
    for (int64_t l = 0; l < count; l++) standing[l] = l > 0 && area[l] >= min_area;
    for (int64_t v = 0; v < h; v++) {
        const int edge_row = v < border || v >= h - border;
        for (int64_t u = 0; u < w; u++)
            if (edge_row || u < border || u >= w - border) standing[labels[v * w + u]] = 0;
            else if (u == border && w - border > border) u = w - border - 1; /* skip the row's interior */
    }
    for (int64_t i = 0; i < h * w; i++) out[i] = standing[labels[i]];
    free(area), free(standing), free(covered);
    return E3G_OK;
}

/*
 * The support region's moments (model.workspace._fit's refinement): region: 1 on the pixels of `label`;
 * origin: the mean of n_sample of its points (spread over its n_region pixels in raster order as
 * numpy.linspace picks them), summed in order; scatter: the 3x3 sum over those points of (p - origin)(p - origin)^T,
 * each entry summed in order. Points are float64: ray * depth.
 */
E3G_API int e3g_region_moments(const int32_t *labels, int64_t h, int64_t w, int32_t label, const float *depth,
                               const float *ray_x, const float *ray_y, int64_t n_region, int64_t n_sample,
                               uint8_t *region, double *origin, double *scatter) {
    if (h < 0 || w < 0 || n_sample < 1 || n_sample > n_region) return E3G_BAD_ARGUMENT;
    int64_t members = 0;
    for (int64_t i = 0; i < h * w; i++) members += (region[i] = labels[i] == label);
    if (members != n_region) return E3G_BAD_ARGUMENT;
    double *points = malloc((size_t)n_sample * 3 * sizeof(double));
    if (points == NULL) return E3G_NO_MEMORY;
    const int subsample = n_region > n_sample;
    const double step = n_sample > 1 ? (double)(n_region - 1) / (double)(n_sample - 1) : 0.0;
    int64_t seen = 0, taken = 0, target = 0;
    for (int64_t i = 0; i < h * w && taken < n_sample; i++) {
        if (!region[i]) continue;
        if (seen == target) {
            const double z = (double)depth[i];
            double *p = points + 3 * taken;
            p[0] = (double)ray_x[i % w] * z, p[1] = (double)ray_y[i / w] * z, p[2] = z;
            taken++;
            if (!subsample) target = seen + 1;
            else target = taken == n_sample - 1 ? n_region - 1 : (int64_t)((double)taken * step);
        }
        seen++;
    }
    double sum[3] = {0.0, 0.0, 0.0};
    for (int64_t i = 0; i < n_sample; i++)
        for (int k = 0; k < 3; k++) sum[k] += points[3 * i + k];
    for (int k = 0; k < 3; k++) origin[k] = sum[k] / (double)n_sample;
    for (int k = 0; k < 9; k++) scatter[k] = 0.0;
    for (int64_t i = 0; i < n_sample; i++) {
        const double c[3] = {points[3 * i] - origin[0], points[3 * i + 1] - origin[1], points[3 * i + 2] - origin[2]};
        for (int r = 0; r < 3; r++)
            for (int k = 0; k < 3; k++) scatter[3 * r + k] += c[r] * c[k];
    }
    free(points);
    return E3G_OK;
}

/* Candidate order of a top-k selection: higher score first, ties to the lower index. */
typedef struct {
    float score;
    int64_t index;
} scored_cell;

static int by_score_desc(const void *pa, const void *pb) {
    const scored_cell *a = pa, *b = pb;
    if (a->score != b->score) return a->score > b->score ? -1 : 1;
    return a->index < b->index ? -1 : (a->index > b->index);
}

/*
 * Region centres of model.region_feature_propagation.propose_region_centers, after its elementwise maps (which
 * torch computes: sigmoid, tanh). Per frame, on the (hh, ww) heatmap cells:
 *   candidates: cells that are the maximum of their in-image 3x3 window (a NaN in it: not), heat > threshold and
 *   surface > 0, plus the min(k, cells) best of heat where surface > 0 (score -1 elsewhere; ties to the lower
 *   index) whose score is > 0; points: x = ((cell_u - cx) / fx) z, y = ((cell_v - cy) / fy) z; farthest point
 *   sampling of k candidates from the best-scoring one (distances ((dx^2 + dy^2) + dz^2), ties to the earlier
 *   candidate in raster order; with fewer than k the picks repeat; with none, cell 0).
 * Each centre then yields n regions, one per its n best theta bins (ties to the lower bin); region j K + c holds
 * centre c with its j-th bin.
 * heat, surface, z, width: (b, hh, ww); theta_logits, theta_tanh: (b, bins, hh, ww); intrinsics: (b, 4) fx, fy,
 * cx, cy at the input's resolution (h, w pixels; cells of stride pixels). Out, per frame and region: uv (2),
 * z, heat, width, theta (((bin + 0.5) + tanh_offset * 0.5) * (pi / bins), modulo pi), valid (the centre is one
 * of the frame's distinct candidates).
 */
E3G_API int e3g_propose_regions(const float *heat, const float *surface, const float *z, const float *width,
                                const float *theta_logits, const float *theta_tanh, const float *intrinsics,
                                int64_t b, int64_t hh, int64_t ww, int64_t bins, int64_t stride, int64_t h, int64_t w,
                                float threshold, int64_t k, int64_t n, float *uv_out, float *z_out, float *heat_out,
                                float *width_out, float *theta_out, uint8_t *valid_out) {
    if (b < 0 || hh < 1 || ww < 1 || bins < 1 || stride < 1 || h < 1 || w < 1 || k < 1 || n < 1 || n > bins)
        return E3G_BAD_ARGUMENT;
    const int64_t cells = hh * ww;
    scored_cell *order = malloc((size_t)cells * sizeof(scored_cell));
    int64_t *member = malloc((size_t)cells * sizeof(int64_t)), *picks = malloc((size_t)k * sizeof(int64_t));
    float *points = malloc((size_t)cells * 3 * sizeof(float)), *dist = malloc((size_t)cells * sizeof(float));
    float *cell_u = malloc((size_t)ww * sizeof(float)), *cell_v = malloc((size_t)hh * sizeof(float));
    uint8_t *candidate = malloc((size_t)cells);
    int64_t *best_bins = malloc((size_t)n * sizeof(int64_t));
    if (!order || !member || !picks || !points || !dist || !cell_u || !cell_v || !candidate || !best_bins) {
        free(order), free(member), free(picks), free(points), free(dist), free(cell_u), free(cell_v), free(candidate);
        free(best_bins);
        return E3G_NO_MEMORY;
    }
    /* each cell's centre pixel: round-half-even((i + 0.5) * stride - 0.5), clamped into the image */
    for (int64_t j = 0; j < ww; j++) {
        float u = nearbyintf(((float)j + 0.5f) * (float)stride - 0.5f);
        cell_u[j] = u < 0.0f ? 0.0f : (u > (float)(w - 1) ? (float)(w - 1) : u);
    }
    for (int64_t i = 0; i < hh; i++) {
        float v = nearbyintf(((float)i + 0.5f) * (float)stride - 0.5f);
        cell_v[i] = v < 0.0f ? 0.0f : (v > (float)(h - 1) ? (float)(h - 1) : v);
    }
    const int64_t top = k < cells ? k : cells;
    const float bin_angle = (float)(3.14159265358979323846 / (double)bins), pi = (float)3.14159265358979323846;
    for (int64_t f = 0; f < b; f++) {
        const float *hf = heat + f * cells, *sf = surface + f * cells, *zf = z + f * cells;
        const float fx = intrinsics[4 * f], fy = intrinsics[4 * f + 1], cx = intrinsics[4 * f + 2];
        const float cy = intrinsics[4 * f + 3];
        for (int64_t i = 0; i < hh; i++)
            for (int64_t j = 0; j < ww; j++) {
                const float x = hf[i * ww + j];
                float window = -INFINITY;
                int nan = 0;
                for (int64_t di = i > 0 ? -1 : 0; di <= (i + 1 < hh ? 1 : 0); di++)
                    for (int64_t dj = j > 0 ? -1 : 0; dj <= (j + 1 < ww ? 1 : 0); dj++) {
                        const float y = hf[(i + di) * ww + j + dj];
                        nan |= isnan(y);
                        if (y > window) window = y;
                    }
                candidate[i * ww + j] = !nan && x == window && x > threshold && sf[i * ww + j] > 0.0f;
            }
        for (int64_t c = 0; c < cells; c++) order[c].score = sf[c] > 0.0f ? hf[c] : -1.0f, order[c].index = c;
        qsort(order, (size_t)cells, sizeof(scored_cell), by_score_desc);
        for (int64_t t = 0; t < top; t++) candidate[order[t].index] |= order[t].score > 0.0f;
        int64_t m = 0;
        for (int64_t c = 0; c < cells; c++) {
            if (!candidate[c]) continue;
            const float zc = zf[c];
            points[3 * m] = (cell_u[c % ww] - cx) / fx * zc;
            points[3 * m + 1] = (cell_v[c / ww] - cy) / fy * zc;
            points[3 * m + 2] = zc;
            member[m++] = c;
        }
        if (m == 0) {
            for (int64_t i = 0; i < k; i++) picks[i] = 0;
        } else {
            int64_t current = 0;
            for (int64_t j = 1; j < m; j++)
                if (hf[member[j]] > hf[member[current]]) current = j;
            for (int64_t j = 0; j < m; j++) dist[j] = 3.402823466e+38f;
            for (int64_t i = 0; i < k; i++) {
                picks[i] = member[current];
                const float *p = points + 3 * current;
                int64_t next = 0;
                for (int64_t j = 0; j < m; j++) {
                    const float dx = points[3 * j] - p[0], dy = points[3 * j + 1] - p[1], dz = points[3 * j + 2] - p[2];
                    const float d = dx * dx + dy * dy + dz * dz;
                    if (d < dist[j]) dist[j] = d;
                    if (dist[j] > dist[next]) next = j;
                }
                current = next;
            }
        }
        for (int64_t c = 0; c < k; c++) {
            const int64_t cell = picks[c];
            /* the n best bins of this centre: a selection, ties to the lower bin */
            for (int64_t j = 0; j < n; j++) {
                int64_t pick = -1;
                for (int64_t t = 0; t < bins; t++) {
                    int taken = 0;
                    for (int64_t q = 0; q < j; q++) taken |= best_bins[q] == t;
                    if (taken) continue;
                    const float logit = theta_logits[(f * bins + t) * cells + cell];
                    if (pick < 0 || logit > theta_logits[(f * bins + pick) * cells + cell]) pick = t;
                }
                best_bins[j] = pick;
                const int64_t r = f * n * k + j * k + c;
                const float offset = theta_tanh[(f * bins + pick) * cells + cell] * 0.5f;
                theta_out[r] = fmodf(((float)pick + 0.5f + offset) * bin_angle, pi);
                uv_out[2 * r] = cell_u[cell % ww], uv_out[2 * r + 1] = cell_v[cell / ww];
                z_out[r] = zf[cell], heat_out[r] = hf[cell], width_out[r] = width[f * cells + cell];
                valid_out[r] = c < m;
            }
        }
    }
    free(order), free(member), free(picks), free(points), free(dist), free(cell_u), free(cell_v), free(candidate);
    free(best_bins);
    return E3G_OK;
}

/*
 * Region Feature Propagation (model.region_feature_propagation.propagate_region_features) in one pass, for
 * align_corners off. Per frame f and region r: radius_px = (radius_m fx) / max(z, 0.05); the s x s grid of
 * region_grid (steps ((i + 0.5) / s) 2 - 1; u = cu + radius_px ((a cos) - (c sin)), v = cv + radius_px ((a sin)
 * + (c cos)); gx = ((u + 0.5) / w) 2 - 1, likewise gy) with cos and sin of theta from the caller; the first c
 * output channels are grid_sample's bilinear features (e3g_region_features' expressions), then the depth's
 * nearest sample d (round half to even; 0 outside) as ((d - z) / radius_m) clamped to [-3, 3] where d > 0 (else
 * 0), then the validity d > 0. features: (b, c, fh, fw) with element strides stride_c, stride_y, stride_x within
 * each frame's block of c fh fw values; depth: (b, h, w); centers_uv: (b, k, 2); z, cos_t, sin_t, radius_m:
 * (b, k); fx: (b,); out: (b k, c + 2, s s).
 */
E3G_API int e3g_propagate_regions(const float *features, int64_t b, int64_t c, int64_t fh, int64_t fw,
                                  int64_t stride_c, int64_t stride_y, int64_t stride_x, const float *depth, int64_t h,
                                  int64_t w, const float *centers_uv, const float *centers_z, const float *cos_t,
                                  const float *sin_t, const float *radius_m, const float *fx, int64_t k, int64_t s,
                                  float *out) {
    if (b < 0 || c < 1 || fh < 1 || fw < 1 || h < 1 || w < 1 || k < 0 || s < 1) return E3G_BAD_ARGUMENT;
    const int64_t cells = s * s, out_channels = c + 2;
    float *steps = malloc((size_t)s * sizeof(float)), *tile = malloc((size_t)(cells * c) * sizeof(float));
    float *grid = malloc((size_t)cells * 2 * sizeof(float));
    float *map = stride_c == 1 ? NULL : malloc((size_t)(c * fh * fw) * sizeof(float));
    if (!steps || !tile || !grid || (stride_c != 1 && !map)) {
        free(steps), free(tile), free(grid), free(map);
        return E3G_NO_MEMORY;
    }
    for (int64_t i = 0; i < s; i++) steps[i] = ((float)i + 0.5f) / (float)s * 2.0f - 1.0f;
    const float half_w = (float)fw / 2.0f, half_h = (float)fh / 2.0f;
    const float depth_half_w = (float)w / 2.0f, depth_half_h = (float)h / 2.0f;
    for (int64_t f = 0; f < b; f++) {
        /* channels-last features, so each corner's channels are contiguous (a copy unless they already are) */
        const float *frame = features + f * c * fh * fw, *hwc = frame;
        if (map != NULL) {
            for (int64_t y = 0; y < fh; y++)
                for (int64_t x = 0; x < fw; x++) {
                    const float *src = frame + y * stride_y + x * stride_x;
                    float *dst = map + (y * fw + x) * c;
                    for (int64_t ch = 0; ch < c; ch++) dst[ch] = src[ch * stride_c];
                }
            hwc = map;
        }
        const float *depth_f = depth + f * h * w;
        for (int64_t r = 0; r < k; r++) {
            const int64_t fr = f * k + r;
            const float z = centers_z[fr], cu = centers_uv[2 * fr], cv = centers_uv[2 * fr + 1];
            const float cs = cos_t[fr], sn = sin_t[fr], rm = radius_m[fr];
            const float radius = rm * fx[f] / (z > 0.05f ? z : 0.05f);
            float *region = out + fr * out_channels * cells;
            for (int64_t row = 0; row < s; row++)
                for (int64_t col = 0; col < s; col++) {
                    const float a = steps[col], cc = steps[row];
                    const float u = cu + radius * (a * cs - cc * sn), v = cv + radius * (a * sn + cc * cs);
                    grid[2 * (row * s + col)] = (u + 0.5f) / (float)w * 2.0f - 1.0f;
                    grid[2 * (row * s + col) + 1] = (v + 0.5f) / (float)h * 2.0f - 1.0f;
                }
            for (int64_t p = 0; p < cells; p++) {
                /* the depth's nearest sample and the two geometry channels */
                const float dx = nearbyintf((grid[2 * p] + 1.0f) * depth_half_w - 0.5f);
                const float dy = nearbyintf((grid[2 * p + 1] + 1.0f) * depth_half_h - 0.5f);
                float d = 0.0f;
                if (dx >= 0.0f && dx < (float)w && dy >= 0.0f && dy < (float)h) d = depth_f[(int64_t)dy * w + (int64_t)dx];
                const float valid = d > 0.0f ? 1.0f : 0.0f;
                float rel = (d - z) / rm;
                rel = rel < -3.0f ? -3.0f : (rel > 3.0f ? 3.0f : rel);
                region[c * cells + p] = rel * valid;
                region[(c + 1) * cells + p] = valid;
                /* the bilinear features, into a (cells, c) tile */
                const float x = (grid[2 * p] + 1.0f) * half_w - 0.5f, y = (grid[2 * p + 1] + 1.0f) * half_h - 0.5f;
                const float x_west = floorf(x), y_north = floorf(y);
                const float east_t = x - x_west, west_t = 1.0f - east_t;
                const float south_t = y - y_north, north_t = 1.0f - south_t;
                const int near_x = x_west > -2.0f && x_west < (float)fw, near_y = y_north > -2.0f && y_north < (float)fh;
                const int64_t x0 = near_x ? (int64_t)x_west : -2, y0 = near_y ? (int64_t)y_north : -2;
                const int west = x0 >= 0 && x0 < fw, east = x0 + 1 >= 0 && x0 + 1 < fw;
                const int north = y0 >= 0 && y0 < fh, south = y0 + 1 >= 0 && y0 + 1 < fh;
                const float *nw = hwc + (north && west ? (y0 * fw + x0) * c : 0);
                const float *ne = hwc + (north && east ? (y0 * fw + x0 + 1) * c : 0);
                const float *sw = hwc + (south && west ? ((y0 + 1) * fw + x0) * c : 0);
                const float *se = hwc + (south && east ? ((y0 + 1) * fw + x0 + 1) * c : 0);
                const float w_nw = north && west ? north_t * west_t : 0.0f;
                const float w_ne = north && east ? north_t * east_t : 0.0f;
                const float w_sw = south && west ? south_t * west_t : 0.0f;
                const float w_se = south && east ? south_t * east_t : 0.0f;
                /* channels innermost: the corners' channels are contiguous, the writes one cells-stride apart */
                float *dst = region + p;
                for (int64_t ch = 0; ch < c; ch++)
                    dst[ch * cells] = nw[ch] * w_nw + ne[ch] * w_ne + sw[ch] * w_sw + se[ch] * w_se;
            }
        }
    }
    free(steps), free(tile), free(grid), free(map);
    return E3G_OK;
}

/*
 * Greedy grasp NMS of model.postprocess.grasp_nms on grasps already in rank order (best first): grasp i is kept
 * unless a kept better grasp j < i lies within `distance` (sqrt((dx^2 + dy^2) + dz^2), d = t_i - t_j) and within
 * the angle (((max(first + rest, first - rest) - 1) / 2) > cos_angle, first = the dot product of the two
 * rotations' first columns, rest = their second columns' plus their third columns', each dot summed over
 * rows 0, 1, 2 in order: the flip-aware trace of Ra^T Rb). translations: (n, 3); rotations: (n, 3, 3) row-major;
 * keep: (n,) 1 or 0.
 */
E3G_API int e3g_grasp_nms(const double *translations, const double *rotations, int64_t n, double distance,
                          double cos_angle, uint8_t *keep) {
    if (n < 0) return E3G_BAD_ARGUMENT;
    for (int64_t i = 0; i < n; i++) {
        const double *ti = translations + 3 * i, *ri = rotations + 9 * i;
        int suppressed = 0;
        for (int64_t j = 0; j < i && !suppressed; j++)
            suppressed = keep[j] && nms_suppresses(ti, ri, translations + 3 * j, rotations + 9 * j, distance, cos_angle);
        keep[i] = (uint8_t)!suppressed;
    }
    return E3G_OK;
}

/*
 * Metric depth as model.preprocess.prepare_frame computes it: (float32)raw * scale (numpy's astype(float32)
 * rounding), 0 where that is not finite or outside [min_depth, max_depth]. raw: (h, w) of dtype code `dtype`
 * (0 uint16, 1 float32, 2 float64, 3 uint32, 4 int32) with element strides stride_y, stride_x; out: (h, w);
 * counts: [0] the pixels > 0 before the range check, [1] the pixels in range.
 */
#define METRIC_DEPTH_LOOP(type)                                                                          \
    for (int64_t v = 0; v < h; v++) {                                                                    \
        const type *row = (const type *)raw + v * stride_y;                                              \
        float *dst = out + v * w;                                                                        \
        for (int64_t u = 0; u < w; u++) {                                                                \
            float z = (float)row[u * stride_x] * scale;                                                  \
            z = isfinite(z) ? z : 0.0f;                                                                  \
            const int in_range = z >= min_depth && z <= max_depth;                                      \
            nonzero += z > 0.0f;                                                                         \
            valid += in_range;                                                                           \
            dst[u] = in_range ? z : 0.0f;                                                                \
        }                                                                                                \
    }

E3G_API int e3g_metric_depth(const void *raw, int dtype, int64_t h, int64_t w, int64_t stride_y, int64_t stride_x,
                             float scale, float min_depth, float max_depth, float *out, int64_t *counts) {
    if (dtype < 0 || dtype > 4 || h < 0 || w < 0) return E3G_BAD_ARGUMENT;
    int64_t nonzero = 0, valid = 0;
    switch (dtype) { /* one loop per dtype: no switch per pixel */
        case 0: METRIC_DEPTH_LOOP(uint16_t) break;
        case 1: METRIC_DEPTH_LOOP(float) break;
        case 2: METRIC_DEPTH_LOOP(double) break;
        case 3: METRIC_DEPTH_LOOP(uint32_t) break;
        default: METRIC_DEPTH_LOOP(int32_t) break;
    }
    counts[0] = nonzero, counts[1] = valid;
    return E3G_OK;
}
#undef METRIC_DEPTH_LOOP

/*
 * The lower median of the values > 0 (the ((n - 1) / 2)-th smallest, as torch.median and np.partition pick it)
 * by radix selection on their bit patterns, which order positive floats as their values do: linear time, any
 * number of equal values. out: the median, 0 when no value is > 0; returns the count of values > 0 (-1: out of
 * memory).
 */
E3G_API int64_t e3g_positive_median(const float *values, int64_t n, float *out) {
    *out = 0.0f;
    if (n <= 0) return 0;
    uint32_t *keys = malloc((size_t)n * sizeof(uint32_t));
    if (keys == NULL) return -1;
    int64_t m = 0;
    for (int64_t i = 0; i < n; i++)
        if (values[i] > 0.0f) memcpy(keys + m++, values + i, sizeof(uint32_t));
    if (m == 0) {
        free(keys);
        return 0;
    }
    int64_t rank = (m - 1) / 2, count = m;
    uint32_t prefix = 0;
    /* bits 20-30, 9-19, 0-8 (bit 31, the sign, is 0): each round keeps the bucket that holds the rank */
    static const int shifts[3] = {20, 9, 0}, widths[3] = {11, 11, 9};
    int64_t histogram[2048];
    for (int round = 0; round < 3; round++) {
        const int shift = shifts[round];
        const uint32_t mask = (1u << widths[round]) - 1u;
        memset(histogram, 0, sizeof(histogram));
        for (int64_t i = 0; i < count; i++) histogram[(keys[i] >> shift) & mask]++;
        uint32_t bucket = 0;
        while (rank >= histogram[bucket]) rank -= histogram[bucket++];
        prefix |= bucket << shift;
        int64_t kept = 0;
        for (int64_t i = 0; i < count; i++)
            if (((keys[i] >> shift) & mask) == bucket) keys[kept++] = keys[i];
        count = kept;
    }
    memcpy(out, &prefix, sizeof(float));
    free(keys);
    return m;
}

/*
 * Grasps of decoded regions (model.decode.decode_grasps after its torch and numpy steps: the anchor choice, the
 * transcendental functions and cos/sin): for frame f, region r and anchor slot j, when valid[f, r],
 *   width = width_prob max_width + width_margin, offset = turns[1..3] max_offset (float32),
 *   jaw line = ((u - cx) / fx z, (v - cy) / fy z, z) + offset (float32), score = sqrt(top_prob clamp(heat, 0, 1)),
 *   R = R0(theta) Rz(gamma) Ry(beta) written out as model.geometry.angles_to_rotation writes it (float64, from
 *   the cosines and sines given), translation = jaw line - grasp_depth R[:, 0].
 * Shapes: top_prob, width_prob, cos_theta, sin_theta: (b, k, m); top_idx: (b, k, m) anchor indices < anchors;
 * turns: (b, k, m, 4); uv: (b, k, 2); z, heat, valid: (b, k); intrinsics: (b, 4); the anchors' cosines and sines:
 * (anchors,). Out: the valid grasps in order, scores, widths (n,), translations (n, 3), rotations (n, 3, 3), and
 * counts (b,) per frame.
 */
E3G_API int e3g_decode_grasps(int64_t b, int64_t k, int64_t m, const float *top_prob, const int64_t *top_idx,
                              const float *width_prob, const float *turns, const float *uv, const float *z,
                              const float *heat, const uint8_t *valid, const float *intrinsics,
                              const double *cos_theta, const double *sin_theta, const double *cos_gamma,
                              const double *sin_gamma, const double *cos_beta, const double *sin_beta,
                              int64_t anchors, float max_width, float width_margin, float max_offset,
                              double grasp_depth, double *scores, double *widths, double *translations,
                              double *rotations, int64_t *counts) {
    if (b < 0 || k < 0 || m < 0 || anchors < 1) return E3G_BAD_ARGUMENT;
    for (int64_t i = 0; i < b * k * m; i++)
        if (top_idx[i] < 0 || top_idx[i] >= anchors) return E3G_BAD_ARGUMENT;
    int64_t n = 0;
    for (int64_t f = 0; f < b; f++) {
        const float fx = intrinsics[4 * f], fy = intrinsics[4 * f + 1], cx = intrinsics[4 * f + 2];
        const float cy = intrinsics[4 * f + 3];
        const int64_t first = n;
        for (int64_t r = 0; r < k; r++) {
            const int64_t fr = f * k + r;
            if (!valid[fr]) continue;
            const float zc = z[fr];
            const float centre[3] = {(uv[2 * fr] - cx) / fx * zc, (uv[2 * fr + 1] - cy) / fy * zc, zc};
            const float h = heat[fr] < 0.0f ? 0.0f : (heat[fr] > 1.0f ? 1.0f : heat[fr]);
            for (int64_t j = 0; j < m; j++) {
                const int64_t g = fr * m + j, a = top_idx[g];
                const double ct = cos_theta[g], st = sin_theta[g], cg = cos_gamma[a], sg = sin_gamma[a];
                const double cb = cos_beta[a], sb = sin_beta[a], sg_cb = sg * cb, sg_sb = sg * sb;
                double *rot = rotations + 9 * n;
                rot[0] = ct * sg_cb + st * sb, rot[1] = ct * cg, rot[2] = ct * sg_sb - st * cb;
                rot[3] = st * sg_cb - ct * sb, rot[4] = st * cg, rot[5] = st * sg_sb + ct * cb;
                rot[6] = cg * cb, rot[7] = -sg, rot[8] = cg * sb;
                for (int i = 0; i < 3; i++) {
                    const float jaw = centre[i] + turns[4 * g + 1 + i] * max_offset;
                    translations[3 * n + i] = (double)jaw - grasp_depth * rot[3 * i];
                }
                scores[n] = (double)sqrtf(top_prob[g] * h);
                widths[n] = (double)(width_prob[g] * max_width + width_margin);
                n++;
            }
        }
        counts[f] = n - first;
    }
    return E3G_OK;
}

/* Edge j of a polygon runs from vertex j to vertex j + 1 mod k: (k, 2) differences, or NULL (no memory). */
static double *polygon_edges(const double *hull, int64_t k) {
    double *edges = malloc((size_t)(k > 0 ? k : 1) * 2 * sizeof(double));
    if (edges == NULL) return NULL;
    for (int64_t j = 0; j < k; j++) {
        const int64_t next = j + 1 < k ? j + 1 : 0;
        edges[2 * j] = hull[2 * next] - hull[2 * j];
        edges[2 * j + 1] = hull[2 * next + 1] - hull[2 * j + 1];
    }
    return edges;
}

/* One point of e3g_inside_convex (limit = margin * margin). */
static int inside_convex_point(double px, double py, const double *hull, const double *edges, int64_t k,
                               double orientation, double limit) {
    int in = k >= 3;
    for (int64_t j = 0; j < k && in; j++) {
        const double cross = (py - hull[2 * j + 1]) * edges[2 * j] - (px - hull[2 * j]) * edges[2 * j + 1];
        in = cross * orientation >= 0;
    }
    if (in) return 1;
    double best = INFINITY;
    for (int64_t j = 0; j < k; j++) {
        const double ex = edges[2 * j], ey = edges[2 * j + 1];
        const double rx = px - hull[2 * j], ry = py - hull[2 * j + 1];
        const double length2 = ex * ex + ey * ey;
        double t = (rx * ex + ry * ey) / (length2 > 1e-18 ? length2 : 1e-18);
        t = t < 0.0 ? 0.0 : (t > 1.0 ? 1.0 : t);
        const double dx = rx - t * ex, dy = ry - t * ey;
        const double d2 = dx * dx + dy * dy;
        if (d2 < best) best = d2;
    }
    return best <= limit;
}

/*
 * model.workspace._inside_convex: which 2-D points lie inside a convex polygon or within margin of it.
 * points: (n, 2); hull: (k, 2) vertices in order; orientation: +1 or -1, the sign of the hull's signed area
 * (the caller's sum); inside: (n,) 1 or 0. Per point: the side test of every edge, ((py - vy) * ex) -
 * ((px - vx) * ey), times the orientation, >= 0 (no inside when k < 3); failing that, the least squared
 * distance to an edge segment (the projection clipped to [0, 1]) <= margin * margin; the numpy twin's
 * expressions in its order.
 */
E3G_API int e3g_inside_convex(const double *points, int64_t n, const double *hull, int64_t k, double orientation,
                              double margin, uint8_t *inside) {
    if (n < 0 || k < 0) return E3G_BAD_ARGUMENT;
    double *edges = polygon_edges(hull, k);
    if (edges == NULL) return E3G_NO_MEMORY;
    for (int64_t i = 0; i < n; i++)
        inside[i] = (uint8_t)(k > 0 && inside_convex_point(points[2 * i], points[2 * i + 1], hull, edges, k,
                                                           orientation, margin * margin));
    free(edges);
    return E3G_OK;
}

/*
 * model.workspace.AutoWorkspace.keep: which grasp centres stand on the support surface.
 *
 * translations: (n, 3); intrinsics: fx, fy, cx, cy of things, an (h, w) 0/1 map. A centre is kept when it is
 * in front of the camera (z > 0), its pixel (rint(fx * x / z + cx), rint(fy * y / z + cy)) is inside the map
 * and on a thing, its height x * n0 + y * n1 + z * n2 + offset is >= above, and its foot point's plane
 * coordinates (p - origin) . basis_j lie in the hull (e3g_inside_convex's test). keep: (n,) 1 or 0.
 */
E3G_API int e3g_workspace_keep(const double *translations, int64_t n, const double *intrinsics, const uint8_t *things,
                               int64_t h, int64_t w, const double *normal, double offset, double above,
                               const double *origin, const double *basis, const double *hull, int64_t k,
                               double orientation, double margin, uint8_t *keep) {
    if (n < 0 || h < 0 || w < 0 || k < 0) return E3G_BAD_ARGUMENT;
    double *edges = polygon_edges(hull, k);
    if (edges == NULL) return E3G_NO_MEMORY;
    const double fx = intrinsics[0], fy = intrinsics[1], cx = intrinsics[2], cy = intrinsics[3];
    for (int64_t i = 0; i < n; i++) {
        const double *t = translations + 3 * i;
        int kept = 0;
        if (t[2] > 0) {
            const double u = rint(fx * t[0] / t[2] + cx), v = rint(fy * t[1] / t[2] + cy);
            kept = u >= 0 && u < (double)w && v >= 0 && v < (double)h && things[(int64_t)v * w + (int64_t)u];
        }
        if (kept) kept = t[0] * normal[0] + t[1] * normal[1] + t[2] * normal[2] + offset >= above;
        if (kept) {
            const double d0 = t[0] - origin[0], d1 = t[1] - origin[1], d2 = t[2] - origin[2];
            const double p0 = d0 * basis[0] + d1 * basis[1] + d2 * basis[2];
            const double p1 = d0 * basis[3] + d1 * basis[4] + d2 * basis[5];
            kept = k > 0 && inside_convex_point(p0, p1, hull, edges, k, orientation, margin * margin);
        }
        keep[i] = (uint8_t)kept;
    }
    free(edges);
    return E3G_OK;
}
