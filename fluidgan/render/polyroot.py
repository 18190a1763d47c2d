# First real root of a degree-6 polynomial on an interval (warp functions): a Bernstein sign test
# rejects root-free intervals, then roots are isolated bottom-up through the derivative chain.
from __future__ import annotations

import warp as wp

from fluidgan.render.field import vec7

vec8 = wp.types.vector(length=8, dtype=wp.float32)

NO_ROOT = wp.constant(1.0e30)


@wp.func
def poly_eval(c: vec7, x: float):
    """Horner evaluation of sum_k c[k] x^k."""
    r = c[6]
    for k in range(5, -1, -1):
        r = r * x + c[k]
    return r


@wp.func
def poly_deriv(c: vec7):
    d = vec7()
    for k in range(6):
        d[k] = float(k + 1) * c[k + 1]
    return d


@wp.func
def bernstein_may_have_root(c: vec7, lo: float, hi: float, tol: float):
    """False when the Bernstein coefficients of c on [lo, hi] all share one strict sign (|b| > tol):
    by the convex-hull property c then has no root there."""
    # Taylor shift to lo and scale to [0,1]: e[k] = c^(k)(lo)/k! * L^k
    L = hi - lo
    e = vec7()
    cur = c
    fact = float(1.0)
    powl = float(1.0)
    for k in range(7):
        e[k] = poly_eval(cur, lo) / fact * powl
        cur = poly_deriv(cur)
        fact = fact * float(k + 1)
        powl = powl * L
    # monomial -> Bernstein, b_j = sum_{k<=j} C(j,k)/C(6,k) e_k
    binom6 = vec7(1.0, 6.0, 15.0, 20.0, 15.0, 6.0, 1.0)
    pos = int(0)
    neg = int(0)
    for j in range(7):
        b = float(0.0)
        cjk = float(1.0)  # C(j, k)
        for k in range(j + 1):
            b += cjk / binom6[k] * e[k]
            cjk = cjk * float(j - k) / float(k + 1)
        if b > tol:
            pos += 1
        elif b < -tol:
            neg += 1
    return not (pos == 7 or neg == 7)


@wp.func
def bisect_root(c: vec7, x0: float, x1: float, f0: float):
    """Root of c in [x0, x1] given f0 = c(x0) and a sign change, to float32 resolution: Newton steps
    from inside the bracket where they stay inside it and shrink fast, bisection otherwise (rtsafe,
    Numerical Recipes sec. 9.4); the bracket is kept, so the result never leaves [x0, x1]."""
    dc = poly_deriv(c)
    a = x0
    b = x1
    fa = f0
    x = 0.5 * (a + b)
    step_old = b - a
    for _it in range(60):
        fx = poly_eval(c, x)
        if fx == 0.0:
            return x
        if (fx < 0.0) == (fa < 0.0):
            a = x
            fa = fx
        else:
            b = x
        dfx = poly_eval(dc, x)
        xn = float(0.5) * (a + b)
        use_newton = False
        if dfx != 0.0:
            xt = x - fx / dfx
            if xt > a and xt < b and wp.abs(xt - x) < 0.5 * step_old:
                xn = xt
                use_newton = True
        step = wp.abs(xn - x)
        if not use_newton:
            step = 0.5 * (b - a)
        step_old = step
        if xn <= a or xn >= b or xn == x:  # float32 resolution reached
            return xn
        x = xn
    return x


@wp.func
def first_root(c: vec7, lo: float, hi: float):
    """Smallest x in [lo, hi] where c changes sign (zero counts as positive), else NO_ROOT.

    Real roots of c^(k) are separated by those of c^(k+1): starting from the linear c^(5), each
    level's sign changes are bracketed between the previous level's roots and bisected."""
    if (c[0] == 0.0 and c[1] == 0.0 and c[2] == 0.0 and c[3] == 0.0 and c[4] == 0.0
            and c[5] == 0.0 and c[6] == 0.0):
        return NO_ROOT
    roots = vec8()
    n = int(0)
    result = float(NO_ROOT)
    for level in range(1, 7):  # level = degree of the polynomial c^(6 - level)
        p = c
        for _k in range(6 - level):
            p = poly_deriv(p)
        new_roots = vec8()
        m = int(0)
        x0 = lo
        f0 = poly_eval(p, lo)
        for i in range(n + 1):
            x1 = hi
            if i < n:
                x1 = roots[i]
            f1 = poly_eval(p, x1)
            if (f0 < 0.0) != (f1 < 0.0):
                r = bisect_root(p, x0, x1, f0)
                if level == 6:
                    result = r
                    break
                new_roots[m] = r
                m += 1
            x0 = x1
            f0 = f1
        roots = new_roots
        n = m
    return result
