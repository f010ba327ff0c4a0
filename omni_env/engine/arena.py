"""Arrays for numba kernels: many arrays as one argument, and arrays without reference counts.

Two costs of numba that the fused kernels avoid (both measured on this project's kernels,
docs/benchmarks.md):

- **Dispatch.** A call from Python costs ~0.15 us per array argument. :func:`arena` lays many
  arrays out in one flat buffer with a layout table of (offset, shape) rows; the kernel gets the
  buffer and the table (two arguments) and rebuilds each array with :func:`view1` /
  :func:`view2` / :func:`view3` (a ``numba.carray`` over a pointer into the buffer, ~10 ns; a
  slice and a reshape cost ~100 ns because reshape goes through a C helper).
- **Reference counts.** Passing an array that owns a reference count (any array that came from
  Python) to a compiled function that numba does not inline counts references on it, an atomic
  operation; in a ``prange`` loop both threads then fight over the same cache line. :func:`bare`
  returns the same array without a reference count, so nothing is counted inside the loop
  (figures in docs/benchmarks.md).

- **Memory locality.** Per-robot fields laid out one after the other (an (N, 3) pose array, then
  an (N, 3, 3) covariance array, ...) make a kernel that walks the robots read ~30 separate
  streams, more than the prefetchers follow: at N = 4096 a robot-step cost 5.6 us against 3.1 us
  at N = 64. :func:`record_arena` lays them out robot by robot instead (one record of all of a
  robot's fields per row of an (N, W) matrix); the views are strided ((N, 3) with a row stride of
  W items), built by :func:`rview1` / :func:`rview2` / :func:`rview3` in the kernel and by
  :func:`record_views` in Python.

Views without a reference count do not keep their buffer alive: make them inside the kernel from
its own arguments, which outlive the call, and never return them.
"""

from __future__ import annotations

import numpy as np

__all__ = ["arena", "bare", "record_arena", "record_views", "rview1", "rview2", "rview3",
           "view1", "view2", "view3", "views"]


def arena(dtype: type, fields: list[tuple[str, tuple[int, ...]]]) -> tuple[
        np.ndarray, np.ndarray, dict[str, np.ndarray]]:
    """(buffer, layout, views) for ``fields`` (name, shape) laid out one after the other.

    ``layout`` is (K, 4) int64: offset, d0, d1, d2 (-1 past the field's ndim); ``views`` maps
    each name to its (zeroed) array, a view into ``buffer``.
    """
    sizes = [int(np.prod(shape)) for _, shape in fields]
    buf = np.zeros(max(sum(sizes), 1), dtype=dtype)
    layout = np.full((len(fields), 4), -1, dtype=np.int64)  # -1: no such dimension
    views, off = {}, 0
    for k, ((name, shape), size) in enumerate(zip(fields, sizes)):
        layout[k, 0] = off
        layout[k, 1: 1 + len(shape)] = shape
        views[name] = buf[off: off + size].reshape(shape)
        off += size
    return buf, layout, views


def views(buf: np.ndarray, layout: np.ndarray, names: tuple[str, ...]) -> dict[str, np.ndarray]:
    """The named views of an arena again (e.g. after unpickling its buffer and layout)."""
    out = {}
    for name, (o, *shape) in zip(names, layout.tolist()):
        shape = tuple(d for d in shape if d >= 0)
        out[name] = buf[o: o + int(np.prod(shape))].reshape(shape)
    return out


def record_arena(dtype: type, n: int, fields: list[tuple[str, tuple[int, ...]]]) -> tuple[
        np.ndarray, np.ndarray, int, dict[str, np.ndarray]]:
    """(buffer, layout, width, views) for per-robot ``fields`` (name, shape of one robot's part),
    robot-major: robot i's record is row i of ``buffer.reshape(n, width)``.

    ``layout`` is (K, 4) int64: offset in the record, then the field's shape with the leading n
    (d0 = n, d1, d2; -1 past its ndim); ``views[name]`` is the (n, *shape) strided view.
    """
    sizes = [int(np.prod(shape)) for _, shape in fields]
    width = max(sum(sizes), 1)
    buf = np.zeros(n * width, dtype=dtype)
    layout = np.full((len(fields), 4), -1, dtype=np.int64)
    off = 0
    for k, ((_, shape), size) in enumerate(zip(fields, sizes)):
        layout[k, 0] = off
        layout[k, 1: 2 + len(shape)] = (n, *shape)
        off += size
    return buf, layout, width, record_views(buf, layout, width, tuple(f for f, _ in fields))


def record_views(buf: np.ndarray, layout: np.ndarray, width: int,
                 names: tuple[str, ...]) -> dict[str, np.ndarray]:
    """The named (n, *shape) views of a record arena (strided, no copies)."""
    rec = buf.reshape(-1, width)
    out = {}
    for name, (o, n, *shape) in zip(names, layout.tolist()):
        shape = tuple(d for d in shape if d >= 0)
        out[name] = rec[:, o: o + int(np.prod(shape))].reshape((n, *shape))
    return out


def rview1(buf, lay, k, width):  # pragma: no cover - numba: field k of a record arena, (n,)
    s = buf.itemsize
    return _strided(_ptr_at(buf, lay[k, 0]), (lay[k, 1],), (width * s,))


def rview2(buf, lay, k, width):  # pragma: no cover - (n, d1)
    s = buf.itemsize
    return _strided(_ptr_at(buf, lay[k, 0]), (lay[k, 1], lay[k, 2]), (width * s, s))


def rview3(buf, lay, k, width):  # pragma: no cover - (n, d1, d2)
    s = buf.itemsize
    return _strided(_ptr_at(buf, lay[k, 0]), (lay[k, 1], lay[k, 2], lay[k, 3]),
                    (width * s, lay[k, 3] * s, s))


def view1(buf, lay, k):  # pragma: no cover - numba: view k of an arena, 1-D
    return _numba.carray(_ptr_at(buf, lay[k, 0]), (lay[k, 1],))


def view2(buf, lay, k):  # pragma: no cover - 2-D
    return _numba.carray(_ptr_at(buf, lay[k, 0]), (lay[k, 1], lay[k, 2]))


def view3(buf, lay, k):  # pragma: no cover - 3-D
    return _numba.carray(_ptr_at(buf, lay[k, 0]), (lay[k, 1], lay[k, 2], lay[k, 3]))


def bare(a):  # pragma: no cover - numba: the same (C-contiguous) array, no reference count
    if not a.flags.c_contiguous:  # a carray has C strides: anything else would be misread
        raise ValueError("bare() needs a C-contiguous array")
    return _numba.carray(_ptr_at(a, 0), a.shape)


if True:
    import numba as _numba
    from numba.core import types as _types
    from numba.extending import intrinsic as _intrinsic

    @_intrinsic
    def _ptr_at(typingctx, arr, offset):  # pragma: no cover - compile-time
        """The address of ``arr.flat[offset]``, typed as a pointer to its dtype."""
        sig = _types.CPointer(arr.dtype)(arr, offset)

        def codegen(context, builder, signature, args):
            ary = context.make_array(signature.args[0])(context, builder, args[0])
            return builder.gep(ary.data, [args[1]])

        return sig, codegen

    @_intrinsic
    def _strided(typingctx, ptr, shape, strides):  # pragma: no cover - compile-time
        """An array (layout 'A', no reference count) over ``ptr`` with the given shape and
        strides [bytes] (both tuples of ints): numba.carray with strides."""
        arrty = _types.Array(ptr.dtype, len(shape), "A")
        sig = arrty(ptr, shape, strides)

        def codegen(context, builder, signature, args):
            from numba.core import cgutils
            from numba.np.arrayobj import populate_array

            ary = context.make_array(arrty)(context, builder)
            itemsize = context.get_abi_sizeof(context.get_data_type(arrty.dtype))
            populate_array(ary, data=args[0], shape=cgutils.unpack_tuple(builder, args[1]),
                           strides=cgutils.unpack_tuple(builder, args[2]),
                           itemsize=context.get_constant(_types.intp, itemsize), meminfo=None)
            return ary._getvalue()

        return sig, codegen

    view1, view2, view3, bare, rview1, rview2, rview3 = (
        _numba.njit(cache=True)(f) for f in (view1, view2, view3, bare, rview1, rview2, rview3))
