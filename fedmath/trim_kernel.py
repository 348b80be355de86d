"""Compiled coordinate-wise trimmed mean (eq. 6) for large updates.

numpy sorts each coordinate's n values one row at a time (about 14 ms for 50 x 100 000
here). This kernel runs one fixed compare-exchange network per coordinate instead
(Batcher's odd-even merge sort, pruned to what a trimmed mean needs), written out as
straight-line code over local variables, so that LLVM vectorises the loop over
coordinates: 16 coordinates per AVX-512 instruction, no branches, one pass over memory.

Two details make the vectoriser take it, both found by reading the assembly:
- the rows are read from one flat array at constant offsets (row r at r * d, d a
  literal), so all loads form one pointer group and a single run-time alias check
  suffices; with a 2-D array, or the row stride as a variable, LLVM needs one check per
  row, gives up above its threshold and emits scalar vminss;
- min/max rather than conditional expressions: the same vminps/vmaxps come out, but
  700 conditionals make 1400 basic blocks and a 50 s compile instead of 6 s.

So a kernel is compiled per (n, f, d) (and dtype), a few seconds each, kept for the
process. numba is imported lazily: the servers of a normal run aggregate 33-parameter
models, where numpy wins over any compile, and never pay the JIT.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np


def batcher_network(n: int) -> list[tuple[int, int]]:
    """Comparators (i, j), i < j, of Batcher's odd-even merge sort for the next power of
    two >= n, with every comparator touching an index >= n dropped (those wires would
    carry +inf, which never moves)."""
    p = 1
    while p < n:
        p *= 2
    pairs = []
    t = 1
    while t < p:
        k = t
        while k >= 1:
            j = k % t
            while j <= p - 1 - k:
                for i in range(min(k, p - j - k)):
                    if (i + j) // (2 * t) == (i + j + k) // (2 * t) and i + j + k < n:
                        pairs.append((i + j, i + j + k))
                j += 2 * k
            k //= 2
        t *= 2
    return pairs


def trim_network(n: int, f: int) -> list[tuple[int, int]]:
    """The sorting network pruned to a partition into the f smallest, the middle n - 2f
    and the f largest wires: walking back from the end, a comparator whose two wires
    are still interchangeable (same final group, no kept comparator after it on either)
    is dropped."""
    label = [0 if w < f else (2 if w >= n - f else 1) for w in range(n)]
    fresh = 3
    kept = []
    for i, j in reversed(batcher_network(n)):
        if label[i] == label[j]:
            continue
        kept.append((i, j))
        label[i], label[j] = fresh, fresh + 1
        fresh += 2
    kept.reverse()
    return kept


def _source(n: int, f: int, d: int) -> str:
    lines = ["def trim_range(x, out, start, stop):", "    for c in range(start, stop):"]
    lines += [f"        v{r} = x[c + {r * d}]" for r in range(n)]
    for i, j in trim_network(n, f):
        lines.append(f"        v{i}, v{j} = min(v{i}, v{j}), max(v{i}, v{j})")
    middle = " + ".join(f"v{r}" for r in range(f, n - f))
    lines.append(f"        out[c] = ({middle}) * {1.0 / (n - 2 * f)!r}")
    return "\n".join(lines)


@lru_cache(maxsize=16)
def _compiled(n: int, f: int, d: int):
    import numba

    namespace: dict = {}
    exec(compile(_source(n, f, d), f"<trimmed mean n={n} f={f} d={d}>", "exec"), namespace)
    inner = numba.njit(fastmath={"nsz", "contract", "reassoc"}, nogil=True)(namespace["trim_range"])

    @numba.njit(parallel=True)
    def run(x, parts):
        out = np.empty(d, dtype=x.dtype)
        step = (d + parts - 1) // parts
        for p in numba.prange(parts):
            inner(x, out, p * step, min(d, (p + 1) * step))
        return out

    parts = max(1, 4 * numba.get_num_threads())
    return lambda flat: run(flat, parts)


def available() -> bool:
    import importlib.util

    return importlib.util.find_spec("numba") is not None


def trimmed_mean_compiled(g: np.ndarray, f: int) -> np.ndarray:
    """aggregate.trimmed_mean for finite float32/float64 (n, d), n > 2f, f > 0. Values
    must be finite: a NaN is not ordered by the network the way np.sort orders it."""
    g = np.ascontiguousarray(g)
    n, d = g.shape
    return _compiled(n, f, d)(g.reshape(-1))   # numba specialises per dtype itself
