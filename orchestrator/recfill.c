/* The MCAP Message records of a batch of steps, from one orjson text of their numbers.
 *
 * orchestrator/mcap_format.py builds the same bytes in Python (split, itemgetter, join); this is
 * the same plan done in one pass of memcpy: the Python objects per token and piece were ~80 % of
 * the formatting cost. Built on first use by orchestrator/native.py (cc -O2), loaded with ctypes;
 * tests/test_recording.py checks both give the same bytes.
 *
 * The plan is the same for every step: `n_ops` (op, arg) pairs.
 *   OP_BEGIN m   start message m's record: opcode, length (patched at OP_END), channel, sequence,
 *                log time, publish time (= log time), all little-endian
 *   OP_END m     end it: patch its length, note its offset and length
 *   OP_CONST i   constant text i of the pool
 *   OP_NUMBER i  the step's number i: token step * n_numbers + i of the orjson text
 *   OP_STAMP     {"sec":S,"nsec":N} of the step's log time
 *   OP_BOOL i    true or false: the step's flag i
 *   OP_WHOLE     the step's whole message (given per step)
 *
 * Returns the bytes written, -1 if `out` is too small, -2 if the text does not have
 * n_steps * n_numbers tokens.
 */

#include <stdint.h>
#include <string.h>

enum { OP_BEGIN = 0, OP_END = 1, OP_CONST = 2, OP_NUMBER = 3, OP_STAMP = 4, OP_BOOL = 5, OP_WHOLE = 6 };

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

int64_t railcosim_fill_records(const uint8_t *text, int64_t text_len, int64_t n_numbers,
                               const int32_t *ops, int64_t n_ops, const uint8_t *pool,
                               const int64_t *const_off, const int64_t *const_len,
                               const uint8_t *flags, int64_t n_flags,
                               const uint8_t *whole, const int64_t *whole_off,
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
    for (int64_t i = 1; i < text_len - 1; i++) {
        if (text[i] == ',') {
            if (++k >= n_tok) {
                return -2;
            }
            tok[k] = i + 1;
        }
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
            case OP_WHOLE:
                src = whole + whole_off[b];
                len = whole_off[b + 1] - whole_off[b];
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
