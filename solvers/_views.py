"""A cheap reshape for compiled kernels: :func:`as_shape`, a C-contiguous array seen as a
C-contiguous array of another shape with as many entries, in place.

numba's ``a.reshape(shape)`` normalizes the shape and calls a runtime helper that works out
the strides of a general array (about 40 ns a view here); the stage kernels make dozens of
views of one flat buffer per solve, so that overhead was a good part of a small window's
solve. For a C-contiguous source the strides follow from the shape alone, which is what
:func:`as_shape` writes; the view shares the source's memory and reference count like any
numba view. Its arithmetic does not exist: no operation on the data changes.
"""

from __future__ import annotations

from typing import Any

from numba import njit, types
from numba.core import cgutils
from numba.core.errors import TypingError
from numba.core.imputils import impl_ret_borrowed
from numba.extending import intrinsic
from numba.np.arrayobj import make_array, populate_array


def _shaped(typingctx: Any, a: Any, shape: Any) -> tuple[Any, Any]:
    """Typing and code of :func:`shaped`."""
    if not (isinstance(a, types.Array) and a.layout == "C"):
        raise TypingError("shaped: a C-contiguous array is needed")
    if not (isinstance(shape, types.BaseTuple) and all(isinstance(t, types.Integer) for t in shape.types)):  # type: ignore[attr-defined]
        raise TypingError("shaped: the shape is a tuple of integers")
    ndim = len(shape)
    ret = types.Array(a.dtype, ndim, "C")
    sig = ret(a, shape)

    def codegen(context: Any, builder: Any, signature: Any, args: Any) -> Any:
        src = make_array(a)(context, builder, args[0])
        intp = context.get_value_type(types.intp)
        dims = [
            builder.sext(d, intp) if d.type.width < intp.width else d
            for d in cgutils.unpack_tuple(builder, args[1], ndim)
        ]
        itemsize = context.get_constant(types.intp, context.get_abi_sizeof(context.get_data_type(a.dtype)))
        strides = []
        step = itemsize
        for d in reversed(dims):
            strides.append(step)
            step = builder.mul(step, d)
        strides.reverse()
        out = make_array(ret)(context, builder)
        populate_array(
            out, data=src.data, shape=dims, strides=strides, itemsize=src.itemsize, meminfo=src.meminfo,
            parent=src.parent,
        )  # fmt: skip
        return impl_ret_borrowed(context, builder, ret, out._getvalue())

    return sig, codegen


#: ``shaped(a, shape)``: the C-contiguous ``a`` as an array of ``shape`` (C order), a view,
#: unchecked: :func:`as_shape` checks the size first
shaped: Any = intrinsic(_shaped)


@njit(cache=True, nogil=True, inline="always")
def as_shape(a, shape):  # type: ignore[no-untyped-def]
    """``a.reshape(shape)`` for a C-contiguous ``a`` (a view); ValueError when ``shape`` does
    not hold ``a.size`` entries."""
    n = 1
    for d in shape:
        n *= d
    if n != a.size:
        raise ValueError("as_shape: the shape does not hold the array's entries")
    return shaped(a, shape)
