"""A plant's parameters as compiled code reads them: ``params["mass"]``, at run time.

A plant function ``f(t, xbar, params)`` is compiled as it is; what it is given
in the compiled loop is a :class:`PlantParamsType` value, a view of the plant's
slice of the loop's run-time parameter vector P whose numba type carries the
layout (each name's offset and shape). ``params["mass"]`` with a constant
name compiles to a read of P at that offset (a float, or a copy of an array of
the declared shape), so a new value never compiles again, while the names and
shapes, which are in the generated source, are part of the loop's cache key.

:func:`register` teaches numba the type (once, when numba is imported).
"""

from __future__ import annotations

import numpy as np

from . import _numba_api

#: The generated wiring's name of the constructor (``_plant_params(P[a:b], layout)``).
CONSTRUCTOR = "_plant_params"


def layout(values: dict) -> tuple[str, np.ndarray]:
    """The layout string of a plant's parameters (``name:offset:shape`` per name, in the
    dict's order, joined by ``;``) and the values packed in that order.

    `values` is keyed as the block's ``params``, ``"<block>.<name>"`` (param_key); the
    layout names each value by its bare name, the part after the last ``"."`` (a
    declared name has none), which is what the plant's f_i and g_i read, as
    ``StrictFeedbackPlant.values`` gives them on the numpy path.
    """
    parts, chunks, o = [], [], 0
    for key, v in values.items():
        name = key.rpartition(".")[2]
        if ";" in name or ":" in name:
            raise ValueError(f"plant parameter {key!r}: names with ';' or ':' have no "
                             "compiled form")
        arr = np.asarray(v, dtype=float)
        parts.append(f"{name}:{o}:{','.join(str(d) for d in arr.shape)}")
        chunks.append(arr.reshape(-1))
        o += arr.size
    return ";".join(parts), np.concatenate(chunks + [np.zeros(0)])


def parse(text: str) -> dict:
    """``name -> (offset, shape)`` of a layout string."""
    out = {}
    for part in filter(None, text.split(";")):
        name, o, shape = part.rsplit(":", 2)
        out[name] = (int(o), tuple(int(d) for d in filter(None, shape.split(","))))
    return out


_REGISTERED = False


def register(numba) -> None:
    """Register the type, its constructor and ``getitem`` with numba (once)."""
    global _REGISTERED
    if _REGISTERED:
        return
    import operator

    from numba.core import types
    from numba.extending import (
        intrinsic,
        make_attribute_wrapper,
        models,
        overload,
        register_model,
    )

    class PlantParamsType(types.Type):
        def __init__(self, text: str, array):
            self.text, self.array, self.fields = text, array, parse(text)
            super().__init__(name=f"PlantParams({text!r}, {array})")

    @register_model(PlantParamsType)
    class _Model(models.StructModel):
        def __init__(self, dmm, fe_type):
            super().__init__(dmm, fe_type, [("values", fe_type.array)])

    make_attribute_wrapper(PlantParamsType, "values", "values")

    @intrinsic(prefer_literal=True)
    def _plant_params(typingctx, values, text):
        if not isinstance(text, types.StringLiteral) or not isinstance(values, types.Array):
            return None
        typ = PlantParamsType(text.literal_value, values)

        def codegen(context, builder, signature, args):
            out = _numba_api.struct_value(context, builder, typ, values=args[0])
            _numba_api.incref(context, builder, values, args[0])    # the struct holds it
            return out

        return typ(values, text), codegen

    @overload(operator.getitem, prefer_literal=True)
    def _getitem(params, key):
        if not isinstance(params, PlantParamsType):
            return None
        if not isinstance(key, types.StringLiteral):
            raise numba.core.errors.TypingError(
                "a plant's params are read with a constant name, params['name']")
        if key.literal_value not in params.fields:
            raise numba.core.errors.TypingError(
                f"the plant has no parameter {key.literal_value!r}; its parameters are "
                f"{sorted(params.fields)}")
        o, shape = params.fields[key.literal_value]
        if shape == ():
            def scalar(params, key):
                return params.values[o]
            return scalar
        size = int(np.prod(shape))

        def array(params, key):
            return params.values[o:o + size].copy().reshape(shape)
        return array

    register.type = PlantParamsType
    register.constructor = _plant_params
    _REGISTERED = True


def constructor():
    """The registered constructor (after :func:`register`)."""
    return register.constructor


__all__ = ["CONSTRUCTOR", "constructor", "layout", "parse", "register"]
