/*
 * Interval operations of plantsim.plants.intervals, one box at a time, for the generated interval
 * functions of controllers/sound_codegen.py. Template text: pasted after the generated
 * definitions of IV_C, IV_CT, IV_ETA (the rounding constants), IV_TWO_PI, IV_PI, IV_HALF_PI,
 * IV_NEG_HALF_PI, IV_TRIG_MAX_ABS, IV_TRIG_TOL, IV_ATAN_LO, IV_ATAN_HI (intervals.py's float64
 * values, as exact hexadecimal literals).
 *
 * Each function is the numpy one of intervals.py operation by operation: the same outward
 * rounding (v -/+ (|v| c + 2^-1022)), NaN for "undefined" (np.minimum / np.maximum propagate NaN
 * here as there; np.where becomes a conditional), the same domain tests and interior-extremum
 * handling. An interval is (lo, hi); results go to *ol, *oh (arguments are values, so an output
 * may alias an input register).
 */
#include <math.h>

static inline double iv_mn(double x, double y) { return (x != x || y != y) ? NAN : (x < y ? x : y); }
static inline double iv_mx(double x, double y) { return (x != x || y != y) ? NAN : (x > y ? x : y); }
static inline double iv_dn(double v) { return v - (fabs(v) * IV_C + IV_ETA); }
static inline double iv_up(double v) { return v + (fabs(v) * IV_C + IV_ETA); }
static inline double iv_dn_t(double v) { return v - (fabs(v) * IV_CT + IV_ETA); }
static inline double iv_up_t(double v) { return v + (fabs(v) * IV_CT + IV_ETA); }
static inline double iv_sgn(double x) { return x > 0.0 ? 1.0 : (x < 0.0 ? -1.0 : (x == 0.0 ? 0.0 : x)); }

static inline void iv_copy(double a, double b, double *ol, double *oh) { *ol = a; *oh = b; }
static inline void iv_add(double a, double b, double c, double d, double *ol, double *oh) {
    *ol = iv_dn(a + c);
    *oh = iv_up(b + d);
}
static inline void iv_sub(double a, double b, double c, double d, double *ol, double *oh) {
    *ol = iv_dn(a - d);
    *oh = iv_up(b - c);
}
static inline void iv_mul(double a, double b, double c, double d, double *ol, double *oh) {
    double p1 = a * c, p2 = a * d, p3 = b * c, p4 = b * d;
    *ol = iv_dn(iv_mn(iv_mn(p1, p2), iv_mn(p3, p4)));
    *oh = iv_up(iv_mx(iv_mx(p1, p2), iv_mx(p3, p4)));
}
static inline void iv_mul_const(double k, double a, double b, double *ol, double *oh) {
    if (k > 0.0) {
        *ol = iv_dn(k * a);
        *oh = iv_up(k * b);
    } else if (k < 0.0) {
        *ol = iv_dn(k * b);
        *oh = iv_up(k * a);
    } else {
        *ol = 0.0 * a; /* NaN and 0 * inf stay NaN */
        *oh = 0.0 * b;
    }
}
static inline void iv_add_const(double k, double a, double b, double *ol, double *oh) {
    if (k == 0.0) {
        *ol = a;
        *oh = b;
        return;
    }
    *ol = iv_dn(a + k);
    *oh = iv_up(b + k);
}
static inline void iv_const_sub(double k, double a, double b, double *ol, double *oh) {
    *ol = iv_dn(k - b);
    *oh = iv_up(k - a);
}
static inline void iv_const_div(double k, double a, double b, double *ol, double *oh) {
    double pen = ((a > 0.0) || (b < 0.0)) ? 0.0 : NAN;
    if (k > 0.0) {
        *ol = iv_dn(k / b) + pen;
        *oh = iv_up(k / a) + pen;
    } else if (k < 0.0) {
        *ol = iv_dn(k / a) + pen;
        *oh = iv_up(k / b) + pen;
    } else {
        *ol = pen;
        *oh = pen;
    }
}
static inline void iv_div(double a, double b, double c, double d, double *ol, double *oh) {
    double pen = ((c > 0.0) || (d < 0.0)) ? 0.0 : NAN; /* NaN: the denominator contains 0 */
    double q1 = a / c, q2 = a / d, q3 = b / c, q4 = b / d;
    double lo = iv_mn(iv_mn(q1, q2), iv_mn(q3, q4));
    double hi = iv_mx(iv_mx(q1, q2), iv_mx(q3, q4));
    *ol = iv_dn(lo) + pen;
    *oh = iv_up(hi) + pen;
}
static inline void iv_div_by_const(double k, double a, double b, double *ol, double *oh) {
    if (k == 0.0) {
        *ol = NAN + 0.0 * a;
        *oh = NAN + 0.0 * b;
    } else if (k > 0.0) {
        *ol = iv_dn(a / k);
        *oh = iv_up(b / k);
    } else {
        *ol = iv_dn(b / k);
        *oh = iv_up(a / k);
    }
}
static inline void iv_inv(double a, double b, double *ol, double *oh) { iv_div(1.0, 1.0, a, b, ol, oh); }
static inline void iv_neg(double a, double b, double *ol, double *oh) {
    *ol = -b;
    *oh = -a;
}
static inline void iv_twice(double a, double b, double *ol, double *oh) {
    *ol = 2.0 * a;
    *oh = 2.0 * b;
}
static inline void iv_mig_mag(double a, double b, double *mig, double *mag) {
    *mig = iv_mx(iv_mx(a, -b), 0.0);
    *mag = iv_mx(-a, b);
}
static inline void iv_fabs(double a, double b, double *ol, double *oh) { iv_mig_mag(a, b, ol, oh); }
static inline void iv_sq(double a, double b, double *ol, double *oh) {
    double mig, mag;
    iv_mig_mag(a, b, &mig, &mag);
    *ol = iv_mx(iv_dn(mig * mig), 0.0);
    *oh = iv_up(mag * mag);
}
static inline void iv_sqrt(double a, double b, double *ol, double *oh) {
    int bad = !(a >= 0.0);
    double lo = sqrt(iv_mx(a, 0.0)), hi = sqrt(iv_mx(b, 0.0));
    *ol = bad ? NAN : iv_mx(iv_dn(lo), 0.0);
    *oh = bad ? NAN : iv_up(hi);
}
/* _monotone: a nondecreasing library function, clamped to its range */
static inline void iv_exp(double a, double b, double *ol, double *oh) {
    *ol = iv_mx(iv_dn_t(exp(a)), 0.0);
    *oh = iv_up_t(exp(b));
}
static inline void iv_expm1(double a, double b, double *ol, double *oh) {
    *ol = iv_mx(iv_dn_t(expm1(a)), -1.0);
    *oh = iv_up_t(expm1(b));
}
static inline void iv_tanh(double a, double b, double *ol, double *oh) {
    *ol = iv_mx(iv_dn_t(tanh(a)), -1.0);
    *oh = iv_mn(iv_up_t(tanh(b)), 1.0);
}
static inline void iv_sinh(double a, double b, double *ol, double *oh) {
    *ol = iv_dn_t(sinh(a));
    *oh = iv_up_t(sinh(b));
}
static inline void iv_atan(double a, double b, double *ol, double *oh) {
    *ol = iv_mx(iv_dn_t(atan(a)), IV_ATAN_LO);
    *oh = iv_mn(iv_up_t(atan(b)), IV_ATAN_HI);
}
static inline void iv_log(double a, double b, double *ol, double *oh) {
    int bad = !(a >= 0.0);
    double lo = iv_dn_t(log(iv_mx(a, 0.0))), hi = iv_up_t(log(iv_mx(b, 0.0)));
    *ol = bad ? NAN : lo;
    *oh = bad ? NAN : hi;
}
static inline void iv_log1p(double a, double b, double *ol, double *oh) {
    int bad = !(a >= -1.0);
    double lo = iv_dn_t(log1p(iv_mx(a, -1.0))), hi = iv_up_t(log1p(iv_mx(b, -1.0)));
    *ol = bad ? NAN : lo;
    *oh = bad ? NAN : hi;
}
static inline void iv_cosh(double a, double b, double *ol, double *oh) {
    double mig, mag;
    iv_mig_mag(a, b, &mig, &mag);
    *ol = iv_mx(iv_dn_t(cosh(mig)), 1.0);
    *oh = iv_up_t(cosh(mag));
}
/* [a, b] contains c + k period for an integer k (tolerant: may say yes just outside) */
static inline int iv_contains(double a, double b, double c, double period) {
    double ka = ceil((a - c) / period - IV_TRIG_TOL);
    double kb = floor((b - c) / period + IV_TRIG_TOL);
    return ka <= kb;
}
static inline void iv_periodic(double fa, double fb, double a, double b, double at_max,
                               double at_min, double *ol, double *oh) {
    double lo = iv_mx(iv_dn_t(iv_mn(fa, fb)), -1.0);
    double hi = iv_mn(iv_up_t(iv_mx(fa, fb)), 1.0);
    int wide = (b - a >= IV_TWO_PI) || (fabs(a) > IV_TRIG_MAX_ABS) || (fabs(b) > IV_TRIG_MAX_ABS);
    hi = (wide || iv_contains(a, b, at_max, IV_TWO_PI)) ? 1.0 : hi;
    lo = (wide || iv_contains(a, b, at_min, IV_TWO_PI)) ? -1.0 : lo;
    int nan = (a != a) || (b != b);
    *ol = nan ? NAN : lo;
    *oh = nan ? NAN : hi;
}
static inline void iv_sin(double a, double b, double *ol, double *oh) {
    iv_periodic(sin(a), sin(b), a, b, IV_HALF_PI, IV_NEG_HALF_PI, ol, oh);
}
static inline void iv_cos(double a, double b, double *ol, double *oh) {
    iv_periodic(cos(a), cos(b), a, b, 0.0, IV_PI, ol, oh);
}
static inline void iv_tan(double a, double b, double *ol, double *oh) {
    int bad = (b - a >= IV_PI) || (fabs(a) > IV_TRIG_MAX_ABS) || (fabs(b) > IV_TRIG_MAX_ABS) ||
              iv_contains(a, b, IV_HALF_PI, IV_PI);
    double lo = iv_dn_t(tan(a)), hi = iv_up_t(tan(b));
    *ol = bad ? NAN : lo;
    *oh = bad ? NAN : hi;
}
static inline void iv_sign(double a, double b, double *ol, double *oh) {
    *ol = iv_sgn(a);
    *oh = iv_sgn(b);
}
static inline void iv_fmin(double a, double b, double c, double d, double *ol, double *oh) {
    *ol = iv_mn(a, c);
    *oh = iv_mn(b, d);
}
static inline void iv_fmax(double a, double b, double c, double d, double *ol, double *oh) {
    *ol = iv_mx(a, c);
    *oh = iv_mx(b, d);
}
/* x ** y = exp(y log x) for x > 0 (undefined elsewhere) */
static inline void iv_pow(double a, double b, double c, double d, double *ol, double *oh) {
    int bad = !(a > 0.0);
    double ll, lh, ml, mh, el, eh;
    iv_log(a, b, &ll, &lh);
    iv_mul(c, d, ll, lh, &ml, &mh);
    iv_exp(ml, mh, &el, &eh);
    *ol = bad ? NAN : el;
    *oh = bad ? NAN : eh;
}
/* x ** k for a constant exponent k: the cases of _const_pow (chosen by the generator) */
static inline void iv_pow_zero(double a, double b, double *ol, double *oh) {
    *ol = 1.0 + 0.0 * a;
    *oh = 1.0 + 0.0 * b;
}
static inline void iv_pow_odd(double k, double a, double b, double *ol, double *oh) {
    *ol = iv_dn_t(pow(a, k));
    *oh = iv_up_t(pow(b, k));
}
static inline void iv_pow_even(double k, double a, double b, double *ol, double *oh) {
    double mig, mag;
    iv_mig_mag(a, b, &mig, &mag);
    *ol = iv_mx(iv_dn_t(pow(mig, k)), 0.0);
    *oh = iv_up_t(pow(mag, k));
}
static inline void iv_pow_neg_int(double k, int even, double a, double b, double *ol, double *oh) {
    int bad = !((a > 0.0) || (b < 0.0));
    double pa = pow(a, k), pb = pow(b, k), lo, hi;
    if (even) {
        double mig, mag;
        iv_mig_mag(a, b, &mig, &mag);
        lo = pow(mag, k);
        hi = pow(mig, k);
    } else {
        lo = pb;
        hi = pa;
    }
    *ol = bad ? NAN : iv_dn_t(lo);
    *oh = bad ? NAN : iv_up_t(hi);
}
static inline void iv_pow_real(double k, double a, double b, double *ol, double *oh) {
    int bad = k > 0.0 ? !(a >= 0.0) : !(a > 0.0);
    double pa = pow(iv_mx(a, 0.0), k), pb = pow(iv_mx(b, 0.0), k);
    double lo = k > 0.0 ? pa : pb, hi = k > 0.0 ? pb : pa;
    *ol = bad ? NAN : iv_mx(iv_dn_t(lo), 0.0);
    *oh = bad ? NAN : iv_up_t(hi);
}
