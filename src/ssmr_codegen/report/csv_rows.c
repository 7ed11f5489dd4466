/* Rows of float64 as CSV text, each value exactly as Python's "%.10g" % x writes it.
 *
 * Hand-written (not generated); build.py compiles it into libssmr.so. Python's float
 * formatting is correctly rounded (round half to even on exact ties), so this is too:
 * the value is scaled to ten integer digits in double arithmetic with a proven error
 * bound, and whenever the scaled value lies within that bound of a rounding tie (or the
 * magnitude is outside the range the bound covers) snprintf, which glibc and every C99
 * library with exact conversions also round correctly, formats it instead. NaN is "nan"
 * whatever its sign bit, as in Python (C would write "-nan").
 */
#include <math.h>
#include <stdint.h>
#include <stdio.h>
#include <string.h>

/* 10^k and 10^-k for 0 <= k <= 44, each the double nearest to it (the compiler rounds
 * decimal literals correctly; 10^0 .. 10^22 are exact) */
static const double POW10[45] = {
    1e0, 1e1, 1e2, 1e3, 1e4, 1e5, 1e6, 1e7, 1e8, 1e9, 1e10, 1e11, 1e12, 1e13, 1e14, 1e15, 1e16,
    1e17, 1e18, 1e19, 1e20, 1e21, 1e22, 1e23, 1e24, 1e25, 1e26, 1e27, 1e28, 1e29, 1e30, 1e31,
    1e32, 1e33, 1e34, 1e35, 1e36, 1e37, 1e38, 1e39, 1e40, 1e41, 1e42, 1e43, 1e44
};
static const double POW10_NEG[45] = {
    1e-0, 1e-1, 1e-2, 1e-3, 1e-4, 1e-5, 1e-6, 1e-7, 1e-8, 1e-9, 1e-10, 1e-11, 1e-12, 1e-13,
    1e-14, 1e-15, 1e-16, 1e-17, 1e-18, 1e-19, 1e-20, 1e-21, 1e-22, 1e-23, 1e-24, 1e-25, 1e-26,
    1e-27, 1e-28, 1e-29, 1e-30, 1e-31, 1e-32, 1e-33, 1e-34, 1e-35, 1e-36, 1e-37, 1e-38, 1e-39,
    1e-40, 1e-41, 1e-42, 1e-43, 1e-44
};

/* x 10^k, |k| <= 44, in one multiplication by a rounded power: two roundings, so
 * |result - exact| <= (2u + u^2) |exact| < 2.3e-16 |exact| (u = 2^-53) */
static double scale(double x, int k) { return x * (k >= 0 ? POW10[k] : POW10_NEG[-k]); }

/* The slow, always correct path. */
static int with_snprintf(double x, char *out) {
    char buf[32];
    int n = snprintf(buf, sizeof buf, "%.10g", x);
    memcpy(out, buf, (size_t)n);
    return n;
}

/* The ten digits of r (1e9 <= r < 1e10) into d[0..9]. */
static void digits10(uint64_t r, char *d) {
    for (int i = 9; i >= 0; i--) {
        d[i] = (char)('0' + (int)(r % 10u));
        r /= 10u;
    }
}

/* "%.10g" % x into out (at most 24 bytes, no terminating NUL); returns its length. */
static int format_g10(double x, char *out) {
    if (isnan(x)) {
        memcpy(out, "nan", 3);
        return 3;
    }
    char *p = out;
    double a = x;
    if (signbit(x)) {
        *p++ = '-';
        a = -x;
    }
    if (isinf(a)) {
        memcpy(p, "inf", 3);
        return (int)(p - out) + 3;
    }
    if (a == 0.0) {
        *p++ = '0';
        return (int)(p - out);
    }
    /* 10^-35 .. 10^53: the scale factor then needs |k| <= 44 (two exact powers) */
    if (!(a >= 1e-35 && a < 1e53)) {
        return with_snprintf(x, out);
    }
    /* a = m 2^b, 1/2 <= m < 1: log10(a) lies in [(b - 1) log10(2), b log10(2)), so this is
     * the decimal exponent or one less; the loop below corrects it */
    int b;
    (void)frexp(a, &b);
    int e = (int)floor((b - 1) * 0.30102999566398120);
    double y = 0.0;
    int tries = 0;
    for (;;) {
        if (e < -35 || e > 53) { /* |9 - e| <= 44 */
            return with_snprintf(x, out);
        }
        y = scale(a, 9 - e);
        if (y < 1e9) {
            e--;
        } else if (y >= 1e10) {
            e++;
        } else {
            break;
        }
        if (++tries == 3) {
            return with_snprintf(x, out);
        }
    }
    /* y < 1e10 < 2^53: floor and the fraction are exact. The exact x 10^(9-e) lies within
     * 2.3e-16 * 1e10 = 2.3e-6 of y; 1e-5 away from a half, both round to the same integer.
     * Near 1e9 or 1e10 the exponent may be the neighbour's, but the rounded value is the
     * same either way (10^9 or 10^10 digits normalised below). */
    double f = floor(y);
    double frac = y - f;
    if (fabs(frac - 0.5) < 1e-5) {
        return with_snprintf(x, out);
    }
    uint64_t r = (uint64_t)f + (frac > 0.5 ? 1u : 0u);
    if (r == 10000000000u) {
        r = 1000000000u;
        e++;
    }
    char d[10];
    digits10(r, d);
    int last = 9; /* the last nonzero digit: %g drops trailing zeros */
    while (last > 0 && d[last] == '0') {
        last--;
    }
    if (e >= -4 && e < 10) { /* fixed notation with 9 - e decimals */
        if (e >= 0) {
            memcpy(p, d, (size_t)e + 1);
            p += e + 1;
            if (last > e) {
                *p++ = '.';
                memcpy(p, d + e + 1, (size_t)(last - e));
                p += last - e;
            }
        } else {
            *p++ = '0';
            *p++ = '.';
            for (int i = 0; i < -e - 1; i++) {
                *p++ = '0';
            }
            memcpy(p, d, (size_t)last + 1);
            p += last + 1;
        }
        return (int)(p - out);
    }
    *p++ = d[0];
    if (last > 0) {
        *p++ = '.';
        memcpy(p, d + 1, (size_t)last);
        p += last;
    }
    *p++ = 'e';
    *p++ = e < 0 ? '-' : '+';
    int ae = e < 0 ? -e : e; /* 5 <= |e| <= 53 here: two digits */
    *p++ = (char)('0' + ae / 10);
    *p++ = (char)('0' + ae % 10);
    return (int)(p - out);
}

/* Bytes one value may take, separator included ("-1.234567891e-308," is 18). */
#define SSMR_CSV_VALUE_BYTES 25

long ssmr_csv_value_bytes(void) { return SSMR_CSV_VALUE_BYTES; }

/* rows x cols values, row-major, as CSV lines ("," between values, "\n" after each row)
 * into out, which holds at least rows * cols * ssmr_csv_value_bytes() bytes. Returns the
 * number of bytes written. */
long ssmr_csv_rows(const double *values, long rows, long cols, char *out) {
    char *p = out;
    for (long i = 0; i < rows; i++) {
        const double *row = values + i * cols;
        for (long j = 0; j < cols; j++) {
            p += format_g10(row[j], p);
            *p++ = j + 1 < cols ? ',' : '\n';
        }
    }
    return (long)(p - out);
}

/* One value (tests): returns its length, out holds at least ssmr_csv_value_bytes(). */
long ssmr_csv_format_one(double x, char *out) { return format_g10(x, out); }
