"""Views of the record arrays inside the kernel, without reference counts.

The core's state is a numpy structured array, one record per robot (``engine.schema``): a field
of every robot (``state.pose``, (N, 3)) is a strided view, robot-major, so a kernel walking the
robots reads one record after the other (per-field arrays made it read ~30 memory streams at
once, more than the prefetchers follow: docs/benchmarks.md).

An array that came from Python carries a reference count, and numba counts references on it
every time it is passed to a compiled function, an atomic operation that two threads stepping
their own robots fight over. :func:`bare` gives the kernel the same view without a reference
count; :func:`repeat_row` views row 0 of a one-record array as N rows (a zero row stride: the
localizer's intermediates of a thread, reused by every robot of the thread, stay in L1).

Views without a reference count do not keep their buffer alive: make them inside the kernel
from its own arguments, which outlive the call, and never return them.
"""

from __future__ import annotations

import numba
from numba.core import cgutils, types
from numba.extending import intrinsic
from numba.np.arrayobj import populate_array

__all__ = ["bare", "repeat_row"]


@intrinsic
def _ptr_at(typingctx, arr, offset):  # pragma: no cover - compile-time
    """The address of ``arr.flat[offset]`` (in items of its dtype), typed as a pointer."""
    sig = types.CPointer(arr.dtype)(arr, offset)

    def codegen(context, builder, signature, args):
        ary = context.make_array(signature.args[0])(context, builder, args[0])
        return builder.gep(ary.data, [args[1]])

    return sig, codegen


@intrinsic
def _strided(typingctx, ptr, shape, strides):  # pragma: no cover - compile-time
    """An array (layout 'A', no reference count) over ``ptr`` with the given shape and strides
    [bytes] (tuples of ints): ``numba.carray`` with strides."""
    arrty = types.Array(ptr.dtype, len(shape), "A")
    sig = arrty(ptr, shape, strides)

    def codegen(context, builder, signature, args):
        ary = context.make_array(arrty)(context, builder)
        itemsize = context.get_abi_sizeof(context.get_data_type(arrty.dtype))
        populate_array(ary, data=args[0], shape=cgutils.unpack_tuple(builder, args[1]),
                       strides=cgutils.unpack_tuple(builder, args[2]),
                       itemsize=context.get_constant(types.intp, itemsize), meminfo=None)
        return ary._getvalue()

    return sig, codegen


@numba.njit(cache=True, inline="always")
def bare(a):  # pragma: no cover - numba
    """``a`` (any layout) without a reference count."""
    return _strided(_ptr_at(a, 0), a.shape, a.strides)


@numba.njit(cache=True, inline="always")
def repeat_row(a, n):  # pragma: no cover - numba
    """Row 0 of ``a`` as ``n`` rows (row stride 0), without a reference count."""
    return _strided(_ptr_at(a, 0), (n,) + a.shape[1:], (0,) + a.strides[1:])
