/* The recording's native kernels, each the exact counterpart of a Python function (the Python
 * stays as the fallback; tests/test_recording_batch.py compares bits and bytes):
 *
 *   railcosim_fill_records  mcap_format.BatchFormatter.format
 *   railcosim_frames        scene.VehicleFrames.update_batch
 *   railcosim_indices       indices.IndexCalculator.step_batch between Sperling windows
 *   railcosim_crc32         zlib.crc32
 *
 * Built on first use by orchestrator/native.py (cc -O2 -ffp-contract=off: every product and
 * sum rounded as written, as numpy and Python do), loaded with ctypes.
 *
 * ---- railcosim_fill_records: the MCAP Message records of a batch of steps, from one orjson
 * text of their numbers. mcap_format.py builds the same bytes in Python (split, itemgetter,
 * join); this is the same plan done in one pass of memcpy: the Python objects per token and piece
 * were ~80 % of the formatting cost.
 *
 * The plan is the same for every step: `n_ops` (op, arg) pairs.
 *   OP_BEGIN m   start message m's record: opcode, length (patched at OP_END), channel, sequence,
 *                log time, publish time (= log time), all little-endian
 *   OP_END m     end it: patch its length, note its offset and length
 *   OP_CONST i   constant text i of the pool
 *   OP_NUMBER i  the step's number i: token step * n_numbers + i of the orjson text
 *   OP_STAMP     {"sec":S,"nsec":N} of the step's log time
 *   OP_BOOL i    true or false: the step's flag i
 *   OP_COSIM n   the step's /cosim/step message: its JSON text if it came as text (modes[b] is
 *                its length), else the n ops that follow, in which
 *   OP_STEP        the step number (int64 `steps`, in decimal)
 *   OP_VALUE j     value j: the int64 ivals[b, j] in decimal if its kind is 1, else number
 *                  value_base + j (the float64)
 *
 * Returns the bytes written, -1 if `out` is too small, -2 if the text does not have
 * n_steps * n_numbers tokens.
 *
 * railcosim_crc32: zlib's crc32 (CRC-32, polynomial 0xEDB88320), by carry-less multiplication
 * folding where the CPU has PCLMULQDQ (~8x zlib's speed here: the CRC of every 1 MiB chunk
 * took a sixth of the compression's time), else bytewise.
 */

#include <math.h>
#include <stddef.h>
#include <stdint.h>
#include <string.h>

enum {
    OP_BEGIN = 0, OP_END = 1, OP_CONST = 2, OP_NUMBER = 3, OP_STAMP = 4, OP_BOOL = 5,
    OP_COSIM = 6, OP_STEP = 7, OP_VALUE = 8
};

static void put_le(uint8_t *p, uint64_t v, int n) {
    for (int i = 0; i < n; i++) {
        p[i] = (uint8_t)(v >> (8 * i));
    }
}

static int64_t put_decimal(uint8_t *p, uint64_t v) {
    char digits[20];
    int64_t n = 0;
    do {
        digits[n++] = (char)('0' + v % 10);
        v /= 10;
    } while (v);
    for (int64_t i = 0; i < n; i++) {
        p[i] = (uint8_t)digits[n - 1 - i];
    }
    return n;
}

/* an int64 as Python and orjson write it */
static int64_t put_signed(uint8_t *p, int64_t v) {
    if (v >= 0) {
        return put_decimal(p, (uint64_t)v);
    }
    p[0] = '-';
    return 1 + put_decimal(p + 1, (uint64_t)(-(v + 1)) + 1u);
}

int64_t railcosim_fill_records(const uint8_t *text, int64_t text_len, int64_t n_numbers,
                               const int32_t *ops, int64_t n_ops, const uint8_t *pool,
                               const int64_t *const_off, const int64_t *const_len,
                               const uint8_t *flags, int64_t n_flags,
                               const uint8_t *whole, const int64_t *whole_off,
                               const int64_t *modes, const int64_t *steps, const int64_t *ivals,
                               const uint8_t *kinds, int64_t n_values, int64_t value_base,
                               const uint16_t *channels, int64_t n_msgs,
                               const int64_t *log_times, const int64_t *sequences, int64_t n_steps,
                               int64_t *tok, uint8_t *out, int64_t out_cap,
                               int64_t *rec_off, int64_t *rec_len) {
    const int64_t n_tok = n_steps * n_numbers;
    int64_t k = 0;
    if (text_len < 2) {
        return -2;
    }
    /* token j is text[tok[j] .. tok[j + 1] - 2]: between '[' or ',' and ',' or ']' */
    tok[0] = 1;
    const uint8_t *end = text + text_len - 1, *at = text + 1;
    while ((at = memchr(at, ',', (size_t)(end - at))) != NULL) {
        if (++k >= n_tok) {
            return -2;
        }
        tok[k] = ++at - text;
    }
    if (k != n_tok - 1) {
        return -2;
    }
    tok[n_tok] = text_len;

    int64_t pos = 0;
    for (int64_t b = 0; b < n_steps; b++) {
        const uint64_t log_time = (uint64_t)log_times[b];
        int64_t start = 0;
        for (int64_t o = 0; o < n_ops; o++) {
            const int32_t op = ops[2 * o], arg = ops[2 * o + 1];
            const uint8_t *src = NULL;
            int64_t len = 0;
            switch (op) {
            case OP_BEGIN:
                if (pos + 31 > out_cap) {
                    return -1;
                }
                start = pos;
                out[pos] = 0x05; /* Message */
                put_le(out + pos + 9, channels[arg], 2);
                put_le(out + pos + 11, (uint64_t)sequences[b], 4);
                put_le(out + pos + 15, log_time, 8);
                put_le(out + pos + 23, log_time, 8);
                pos += 31;
                continue;
            case OP_END:
                put_le(out + start + 1, (uint64_t)(pos - start - 9), 8);
                rec_off[b * n_msgs + arg] = start;
                rec_len[b * n_msgs + arg] = pos - start;
                continue;
            case OP_CONST:
                src = pool + const_off[arg];
                len = const_len[arg];
                break;
            case OP_NUMBER: {
                const int64_t j = b * n_numbers + arg;
                src = text + tok[j];
                len = tok[j + 1] - tok[j] - 1;
                break;
            }
            case OP_STAMP:
                if (pos + 48 > out_cap) {
                    return -1;
                }
                memcpy(out + pos, "{\"sec\":", 7);
                pos += 7;
                pos += put_decimal(out + pos, log_time / 1000000000u);
                memcpy(out + pos, ",\"nsec\":", 8);
                pos += 8;
                pos += put_decimal(out + pos, log_time % 1000000000u);
                out[pos++] = '}';
                continue;
            case OP_BOOL:
                if (flags[b * n_flags + arg]) {
                    src = (const uint8_t *)"true";
                    len = 4;
                } else {
                    src = (const uint8_t *)"false";
                    len = 5;
                }
                break;
            case OP_COSIM:
                if (modes[b] < 0) {
                    continue; /* the template's ops follow */
                }
                o += arg; /* the JSON text instead of them */
                src = whole + whole_off[b];
                len = whole_off[b + 1] - whole_off[b];
                break;
            case OP_STEP:
                if (pos + 21 > out_cap) {
                    return -1;
                }
                pos += put_signed(out + pos, steps[b]);
                continue;
            case OP_VALUE:
                if (kinds[b * n_values + arg]) {
                    if (pos + 21 > out_cap) {
                        return -1;
                    }
                    pos += put_signed(out + pos, ivals[b * n_values + arg]);
                    continue;
                } else {
                    const int64_t j = b * n_numbers + value_base + arg;
                    src = text + tok[j];
                    len = tok[j + 1] - tok[j] - 1;
                }
                break;
            default:
                return -3;
            }
            if (pos + len > out_cap) {
                return -1;
            }
            memcpy(out + pos, src, (size_t)len);
            pos += len;
        }
    }
    return pos;
}

/* ---- CRC-32 ----------------------------------------------------------------------------- */

static uint32_t crc_table[256];

__attribute__((constructor)) static void crc_init(void) {
    for (uint32_t i = 0; i < 256; i++) {
        uint32_t c = i;
        for (int k = 0; k < 8; k++) {
            c = (c & 1) ? (c >> 1) ^ 0xEDB88320u : c >> 1;
        }
        crc_table[i] = c;
    }
}

static uint32_t crc_bytewise(uint32_t c, const uint8_t *p, size_t n) {
    while (n--) {
        c = crc_table[(c ^ *p++) & 0xFF] ^ (c >> 8);
    }
    return c;
}

#if defined(__x86_64__) && defined(__GNUC__)
#include <immintrin.h>

/* Fold 64, then 16 bytes at a time, reduce to 32 bits (Barrett): the constants of Intel's "Fast
 * CRC Computation for Generic Polynomials Using PCLMULQDQ" for the bit-reflected polynomial, as
 * zlib's x86 SIMD CRC (Chromium) uses them. len >= 64 and a multiple of 16; c is the inverted
 * running CRC, as in crc_bytewise. */
__attribute__((target("pclmul,sse4.1")))
static uint32_t crc_fold(const uint8_t *buf, size_t len, uint32_t c) {
    const __m128i k1k2 = _mm_set_epi64x(0x01c6e41596, 0x0154442bd4);
    const __m128i k3k4 = _mm_set_epi64x(0x00ccaa009e, 0x01751997d0);
    const __m128i k5k0 = _mm_set_epi64x(0x0000000000, 0x0163cd6124);
    const __m128i poly = _mm_set_epi64x(0x01f7011641, 0x01db710641);
    __m128i x0, x1, x2, x3, x4, x5, x6, x7, x8;
    x1 = _mm_loadu_si128((const __m128i *)(buf + 0x00));
    x2 = _mm_loadu_si128((const __m128i *)(buf + 0x10));
    x3 = _mm_loadu_si128((const __m128i *)(buf + 0x20));
    x4 = _mm_loadu_si128((const __m128i *)(buf + 0x30));
    x1 = _mm_xor_si128(x1, _mm_cvtsi32_si128((int)c));
    x0 = k1k2;
    buf += 64;
    len -= 64;
    while (len >= 64) {
        x5 = _mm_clmulepi64_si128(x1, x0, 0x00);
        x6 = _mm_clmulepi64_si128(x2, x0, 0x00);
        x7 = _mm_clmulepi64_si128(x3, x0, 0x00);
        x8 = _mm_clmulepi64_si128(x4, x0, 0x00);
        x1 = _mm_clmulepi64_si128(x1, x0, 0x11);
        x2 = _mm_clmulepi64_si128(x2, x0, 0x11);
        x3 = _mm_clmulepi64_si128(x3, x0, 0x11);
        x4 = _mm_clmulepi64_si128(x4, x0, 0x11);
        x1 = _mm_xor_si128(_mm_xor_si128(x1, x5), _mm_loadu_si128((const __m128i *)(buf + 0x00)));
        x2 = _mm_xor_si128(_mm_xor_si128(x2, x6), _mm_loadu_si128((const __m128i *)(buf + 0x10)));
        x3 = _mm_xor_si128(_mm_xor_si128(x3, x7), _mm_loadu_si128((const __m128i *)(buf + 0x20)));
        x4 = _mm_xor_si128(_mm_xor_si128(x4, x8), _mm_loadu_si128((const __m128i *)(buf + 0x30)));
        buf += 64;
        len -= 64;
    }
    x0 = k3k4;
    x5 = _mm_clmulepi64_si128(x1, x0, 0x00);
    x1 = _mm_clmulepi64_si128(x1, x0, 0x11);
    x1 = _mm_xor_si128(_mm_xor_si128(x1, x2), x5);
    x5 = _mm_clmulepi64_si128(x1, x0, 0x00);
    x1 = _mm_clmulepi64_si128(x1, x0, 0x11);
    x1 = _mm_xor_si128(_mm_xor_si128(x1, x3), x5);
    x5 = _mm_clmulepi64_si128(x1, x0, 0x00);
    x1 = _mm_clmulepi64_si128(x1, x0, 0x11);
    x1 = _mm_xor_si128(_mm_xor_si128(x1, x4), x5);
    while (len >= 16) {
        x2 = _mm_loadu_si128((const __m128i *)buf);
        x5 = _mm_clmulepi64_si128(x1, x0, 0x00);
        x1 = _mm_clmulepi64_si128(x1, x0, 0x11);
        x1 = _mm_xor_si128(_mm_xor_si128(x1, x2), x5);
        buf += 16;
        len -= 16;
    }
    x2 = _mm_clmulepi64_si128(x1, x0, 0x10);
    x3 = _mm_setr_epi32(~0, 0, ~0, 0);
    x1 = _mm_srli_si128(x1, 8);
    x1 = _mm_xor_si128(x1, x2);
    x0 = k5k0;
    x2 = _mm_srli_si128(x1, 4);
    x1 = _mm_and_si128(x1, x3);
    x1 = _mm_clmulepi64_si128(x1, x0, 0x00);
    x1 = _mm_xor_si128(x1, x2);
    x0 = poly;
    x2 = _mm_and_si128(x1, x3);
    x2 = _mm_clmulepi64_si128(x2, x0, 0x10);
    x2 = _mm_and_si128(x2, x3);
    x2 = _mm_clmulepi64_si128(x2, x0, 0x00);
    x1 = _mm_xor_si128(x1, x2);
    return (uint32_t)_mm_extract_epi32(x1, 1);
}
#endif

/* 1 if railcosim_crc32 folds with PCLMULQDQ here (else it is bytewise, slower than zlib's) */
int railcosim_crc32_fast(void) {
#if defined(__x86_64__) && defined(__GNUC__)
    return __builtin_cpu_supports("pclmul") && __builtin_cpu_supports("sse4.1");
#else
    return 0;
#endif
}

uint32_t railcosim_crc32(uint32_t crc, const uint8_t *p, size_t n) {
    uint32_t c = ~crc;
#if defined(__x86_64__) && defined(__GNUC__)
    if (n >= 64 && railcosim_crc32_fast()) {
        const size_t m = n & ~(size_t)15;
        c = crc_fold(p, m, c);
        p += m;
        n -= m;
    }
#endif
    return ~crc_bytewise(c, p, n);
}

/* ---- railcosim_frames: VehicleFrames.update_batch ----------------------------------------- */

static const int FRAME_Z[7] = {0, 3, 6, 9, 13, 17, 21};
static const int FRAME_Y[4] = {10, 14, 18, 22};
static const int FRAME_A1[7] = {1, 4, 7, 11, 15, 19, 23};  /* roll */
static const int FRAME_A2[7] = {2, 5, 8, 12, 16, 20, 24};  /* pitch (bodies) or yaw (wheelsets) */

void railcosim_frames(const double *outputs, int64_t outputs_stride, const double *position,
                      int64_t n_rows, const double *x0, const double *z0, double scale,
                      double *out, int64_t out_stride) {
    const double h = 0.5 * scale;
    for (int64_t r = 0; r < n_rows; r++) {
        const double *u = outputs + r * outputs_stride;
        double *d = out + r * out_stride;
        for (int i = 0; i < 7; i++) {
            d[i] = position[r] + x0[i];
        }
        d[7] = d[8] = d[9] = 0.0;
        for (int j = 0; j < 4; j++) {
            d[10 + j] = scale * u[FRAME_Y[j]];
        }
        for (int i = 0; i < 7; i++) {
            d[14 + i] = z0[i] + scale * u[FRAME_Z[i]];
        }
        for (int f = 0; f < 7; f++) {
            const double a1 = h * u[FRAME_A1[f]], a2 = h * u[FRAME_A2[f]];
            const double c1 = cos(a1), s1 = sin(a1), c2 = cos(a2), s2 = sin(a2);
            d[21 + f] = s1 * c2;
            if (f < 3) {
                d[28 + f] = c1 * s2;
                d[35 + f] = -s1 * s2;
            } else {
                d[28 + f] = s1 * s2;
                d[35 + f] = c1 * s2;
            }
            d[42 + f] = c1 * c2;
        }
    }
}

/* ---- railcosim_indices: IndexCalculator.step_batch between Sperling windows --------------- */

/* numpy's maximum and minimum: NaN propagates, the first argument wins ties */
static double np_maximum(double a, double b) { return (a >= b || isnan(a)) ? a : b; }
static double np_minimum(double a, double b) { return (a <= b || isnan(a)) ? a : b; }

/* SlidingMean.push: state[0] = i, state[1] = count; `inv` its 1/count */
static void mean_push(double *ring, double *sum, int64_t n, int64_t size, int64_t *state,
                      double *inv, const double *value, double *out) {
    double *row = ring + state[0] * size;
    for (int64_t j = 0; j < size; j++) {
        sum[j] += value[j];
    }
    for (int64_t j = 0; j < size; j++) {
        sum[j] -= row[j];
    }
    memcpy(row, value, (size_t)size * sizeof(double));
    if (++state[0] == n) {
        state[0] = 0;
        for (int64_t j = 0; j < size; j++) { /* ring.sum(axis=0): from 0, row after row */
            double s = 0.0;
            for (int64_t r = 0; r < n; r++) {
                s += ring[r * size + j];
            }
            sum[j] = s;
        }
    }
    if (state[1] < n) {
        state[1]++;
        *inv = 1.0 / (double)state[1];
    }
    for (int64_t j = 0; j < size; j++) {
        out[j] = sum[j] * *inv;
    }
}

/* Steps of IndexCalculator.step for n_rows rows, none of them a Sperling window (the caller
 * evaluates those) and all loaded or all not (the caller splits at the static load).
 *   outputs (75), normal, lateral (8), gen (16: (4, 4), the lateral force at 4 a + 1) per row,
 *            each with its row stride (in doubles)
 *   ints:    k, n_sperling, nadal n, nadal i, nadal count, prud n, prud i, prud count, loaded,
 *            settle steps (k and the means' i and count are updated)
 *   params:  dt, speed, floor height, tilt g, bogie x 1, bogie x 2, min wheel load
 *   doubles: nadal inv, prud inv (updated)
 *   accel (4, n_sperling), nadal ring (n, 8) and sum (8), prud ring (n, 4) and sum (4), q0 (8),
 *   inv_q0 (8), dq_before (8: ΔQ/Q0 when not loaded), sy_limit (4), wz (4), maxima (20: Y/Q,
 *   ΔQ/Q0, ΣY), min_sy (4): the calculator's arrays; out (n_rows, 29), out_stride: the values. */
void railcosim_indices(const double *outputs, int64_t outputs_stride, const double *normals,
                       int64_t normal_stride, const double *laterals, int64_t lateral_stride,
                       const double *gens, int64_t gen_stride, int64_t n_rows, int64_t *ints,
                       const double *params,
                       double *doubles, double *accel, double *nadal_ring, double *nadal_sum,
                       double *prud_ring, double *prud_sum, const double *q0,
                       const double *inv_q0, const double *dq_before, const double *sy_limit,
                       const double *wz, double *maxima, double *min_sy, double *out,
                       int64_t out_stride) {
    const int64_t n_s = ints[1], loaded = ints[8], settle = ints[9];
    const double dt = params[0], speed = params[1], floor_h = params[2], tilt_g = params[3];
    const double bx0 = params[4], bx1 = params[5], min_q = params[6];
    int64_t nadal[2] = {ints[3], ints[4]}, prud[2] = {ints[6], ints[7]};
    int64_t k = ints[0];
    for (int64_t r = 0; r < n_rows; r++, k++) {
        const double *u = outputs + r * outputs_stride;
        const double *normal = normals + r * normal_stride, *lateral = laterals + r * lateral_stride;
        const double *gen = gens + r * gen_stride;
        double *v = out + r * out_stride;
        const double az = u[50], pa = u[52];
        const double ay = -floor_h * u[51] + tilt_g * u[1];
        const int64_t j = k % n_s;
        accel[j] = az;
        accel[n_s + j] = az - bx0 * pa;
        accel[2 * n_s + j] = az - bx1 * pa;
        accel[3 * n_s + j] = ay;
        for (int c = 0; c < 4; c++) {
            v[1 + c] = wz[c];
        }
        double work[8], axle[4];
        for (int w = 0; w < 8; w++) {
            work[w] = fabs(lateral[w]) / np_maximum(normal[w], min_q);
        }
        mean_push(nadal_ring, nadal_sum, ints[2], 8, nadal, &doubles[0], work, v + 5);
        for (int w = 0; w < 8; w++) {
            v[13 + w] = loaded ? (q0[w] - normal[w]) * inv_q0[w] : dq_before[w];
        }
        for (int a = 0; a < 4; a++) {
            axle[a] = gen[4 * a + 1];
        }
        mean_push(prud_ring, prud_sum, ints[5], 4, prud, &doubles[1], axle, v + 21);
        v[0] = (double)k * dt * speed;
        for (int a = 0; a < 4; a++) {
            v[25 + a] = sy_limit[a];
        }
        if (loaded && k >= settle) {
            for (int m = 0; m < 20; m++) {
                maxima[m] = np_maximum(maxima[m], v[5 + m]);
            }
            for (int a = 0; a < 4; a++) {
                min_sy[a] = np_minimum(min_sy[a], v[21 + a]);
            }
        }
    }
    ints[0] = k;
    ints[3] = nadal[0];
    ints[4] = nadal[1];
    ints[6] = prud[0];
    ints[7] = prud[1];
}
