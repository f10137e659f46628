"""A JAX function's program as an ONNX graph, built with ``onnx``'s own helpers from its jaxpr.

Each equation of ``jax.make_jaxpr(fn)`` becomes one or a few ONNX nodes, its closed-over constants
become initializers, and nested ``jit`` calls are inlined, so the graph computes what JAX computes,
operation for operation. It covers the primitives of the observer's programs (:data:`RULES`: float32
elementwise arithmetic, ``logistic``, ``dot_general``, the shape operations); any other primitive is
an ``OnnxError`` naming it. ``deploy.export`` checks every graph it writes in onnxruntime against JAX.

Why not a general exporter: ``jax2onnx`` (0.17) converts these programs too, but imports every one of
its plugins on its first conversion in a process, tracing and compiling their Flax and Equinox
examples (18-30 s here), and brings Flax, Equinox, Orbax and TensorStore with it; see docs/deploy.md.
"""
from __future__ import annotations

from typing import Callable

import jax
import jax.numpy as jnp
from jax.extend import core as jax_core
import numpy as np

# Imports inside functions: onnx comes with the ``export`` extra (deploy.export.need_extra).


class OnnxError(ValueError):
    """A program with a primitive this translation does not cover; one sentence naming it."""


class _Graph:
    """The nodes and initializers being built, and the ONNX name of every jaxpr variable."""

    def __init__(self, helper, numpy_helper):
        self.helper, self.numpy_helper = helper, numpy_helper
        self.nodes, self.inits, self.names = [], [], {}
        self._count = 0

    def fresh(self, stem: str) -> str:
        self._count += 1
        return f"{stem}_{self._count}"

    def const(self, value, dtype=np.float32) -> str:
        name = self.fresh("const")
        self.inits.append(self.numpy_helper.from_array(np.asarray(value, dtype), name))
        return name

    def ints(self, values) -> str:
        return self.const(np.asarray(values, np.int64).reshape(-1), np.int64)

    def node(self, op: str, inputs: list[str], **attrs) -> str:
        out = self.fresh(op.lower())
        self.nodes.append(self.helper.make_node(op, inputs, [out], **attrs))
        return out

    def name(self, atom) -> str:
        """The ONNX name of a jaxpr variable, or a new constant for a literal."""
        if isinstance(atom, jax_core.Literal):
            return self.const(atom.val, np.dtype(atom.aval.dtype))
        return self.names[atom]


def _elementwise(op: str) -> Callable:
    return lambda g, eqn, ins: g.node(op, ins)


def _dot_general(g: _Graph, eqn, ins) -> str:
    (lc, rc), (lb, rb) = eqn.params["dimension_numbers"]
    lhs, rhs = (v.aval.ndim for v in eqn.invars)
    if lhs == 2 and rhs == 2 and tuple(lc) == (1,) and tuple(rc) == (0,) and not lb and not rb:
        return g.node("MatMul", ins)
    letters = iter("abcdefghijklmnopqrstuvwxyz")
    left = [next(letters) for _ in range(lhs)]
    right = [next(letters) for _ in range(rhs)]
    for i, j in zip(list(lc) + list(lb), list(rc) + list(rb)):
        right[j] = left[i]
    out = [left[i] for i in lb] + [c for i, c in enumerate(left) if i not in lc and i not in lb] + \
          [c for j, c in enumerate(right) if j not in rc and j not in rb]
    return g.node("Einsum", ins, equation=f"{''.join(left)},{''.join(right)}->{''.join(out)}")


def _broadcast_in_dim(g: _Graph, eqn, ins) -> str:
    shape, dims = eqn.params["shape"], eqn.params["broadcast_dimensions"]
    operand = eqn.invars[0].aval.shape
    kept = [1] * len(shape)
    for d, size in zip(dims, operand):
        kept[d] = size
    return g.node("Expand", [g.node("Reshape", [ins[0], g.ints(kept)]), g.ints(shape)])


def _slice(g: _Graph, eqn, ins) -> str:
    starts, limits = eqn.params["start_indices"], eqn.params["limit_indices"]
    steps = eqn.params["strides"] or (1,) * len(starts)
    return g.node("Slice", [ins[0], g.ints(starts), g.ints(limits), g.ints(range(len(starts))), g.ints(steps)])


RULES: dict[str, Callable] = {
    "add": _elementwise("Add"), "sub": _elementwise("Sub"), "mul": _elementwise("Mul"), "div": _elementwise("Div"),
    "neg": _elementwise("Neg"), "logistic": _elementwise("Sigmoid"), "exp": _elementwise("Exp"),
    "dot_general": _dot_general, "broadcast_in_dim": _broadcast_in_dim, "slice": _slice,
    "reshape": lambda g, eqn, ins: g.node("Reshape", [ins[0], g.ints(eqn.params["new_sizes"])]),
    "squeeze": lambda g, eqn, ins: g.node("Squeeze", [ins[0], g.ints(eqn.params["dimensions"])]),
    "concatenate": lambda g, eqn, ins: g.node("Concat", ins, axis=int(eqn.params["dimension"])),
    "transpose": lambda g, eqn, ins: g.node("Transpose", ins, perm=list(eqn.params["permutation"])),
}


def _emit(g: _Graph, jaxpr, consts, inputs: list[str]) -> list[str]:
    """Add the equations of ``jaxpr`` (its constvars bound to ``consts``, its invars to ``inputs``);
    the names of its outputs."""
    for var, value in zip(jaxpr.constvars, consts):
        g.names[var] = g.const(value, np.dtype(var.aval.dtype))
    for var, name in zip(jaxpr.invars, inputs):
        g.names[var] = name
    for eqn in jaxpr.eqns:
        ins = [g.name(v) for v in eqn.invars]
        if eqn.primitive.name in ("jit", "pjit"):
            inner = eqn.params["jaxpr"]
            outs = _emit(g, inner.jaxpr, inner.consts, ins)
        elif eqn.primitive.name in RULES:
            outs = [RULES[eqn.primitive.name](g, eqn, ins)]
        else:
            raise OnnxError(f"The ONNX translation does not cover JAX's {eqn.primitive.name!r} operation.")
        if any(np.dtype(v.aval.dtype) != np.float32 for v in eqn.outvars):
            raise OnnxError(f"The ONNX translation covers float32 only ({eqn.primitive.name!r} gives another type).")
        for var, name in zip(eqn.outvars, outs):
            g.names[var] = name
    return [g.name(v) for v in jaxpr.outvars]


def to_onnx(fn: Callable, shapes, input_names, output_names, name: str, opset: int) -> bytes:
    """The ONNX model (serialised) of ``fn`` on float32 arguments of ``shapes``, its inputs and outputs
    named; checked by ``onnx.checker``."""
    import onnx    # the export extra (module note)
    from onnx import helper, numpy_helper

    closed = jax.make_jaxpr(fn)(*[jax.ShapeDtypeStruct(tuple(s), jnp.float32) for s in shapes])
    g = _Graph(helper, numpy_helper)
    outs = _emit(g, closed.jaxpr, closed.consts, list(input_names))
    for out, target in zip(outs, output_names):
        g.nodes.append(helper.make_node("Identity", [out], [target]))
    value = lambda n, s: helper.make_tensor_value_info(n, onnx.TensorProto.FLOAT, list(s))   # noqa: E731
    graph = helper.make_graph(g.nodes, name, [value(n, s) for n, s in zip(input_names, shapes)],
                              [value(n, v.aval.shape) for n, v in zip(output_names, closed.jaxpr.outvars)],
                              initializer=g.inits)
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", opset)], producer_name="complexndm")
    model.ir_version = min(model.ir_version, 8)          # what onnxruntime 1.13+ reads
    onnx.checker.check_model(model)
    return model.SerializeToString()
