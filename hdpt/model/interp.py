"""Table look-ups used inside the kernel (clamped at the ends; callers report clamping)."""

from hdpt._jit import inlined


@inlined
def segment(axis, xq):
    """Index i and fraction f with axis[i] <= xq <= axis[i+1], clamped to the table."""
    n = axis.shape[0]
    if xq <= axis[0]:
        return 0, 0.0
    if xq >= axis[n - 1]:
        return n - 2, 1.0
    lo = 0
    hi = n - 1
    while hi - lo > 1:
        mid = (lo + hi) >> 1
        if axis[mid] <= xq:
            lo = mid
        else:
            hi = mid
    return lo, (xq - axis[lo]) / (axis[lo + 1] - axis[lo])


@inlined
def at(values, i, f):
    return values[i] + f * (values[i + 1] - values[i])


@inlined
def segment_hint(axis, xq, hint):
    """Like ``segment`` but starts from a previous index: O(1) for monotone time queries."""
    n = axis.shape[0]
    i = hint
    if i < 0:
        i = 0
    if i > n - 2:
        i = n - 2
    while i > 0 and axis[i] > xq:
        i -= 1
    while i < n - 2 and axis[i + 1] <= xq:
        i += 1
    if xq <= axis[0]:
        return 0, 0.0
    if xq >= axis[n - 1]:
        return n - 2, 1.0
    return i, (xq - axis[i]) / (axis[i + 1] - axis[i])
