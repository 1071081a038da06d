"""A static bound on what one step of an ONNX graph costs, from its inferred shapes.

Data submissions run in the scorer's process with no deadline of their own, so
their cost per step is bounded before they run: with every shape static at
batch 1 (the loader refuses other graphs), the arithmetic of each node is
known from the shapes alone. Contractions are counted as multiply-adds × 2:

* ``MatMul`` / ``MatMulInteger`` / ``QLinearMatMul``: ``2 · batch · m · k · n``;
* ``Gemm``: ``2 · M · K · N``;
* ``Conv`` / ``ConvInteger`` / ``QLinearConv``: ``2 · |output| · C_in/group · |kernel|``;
  ``ConvTranspose``: ``2 · |input| · C_out/group · |kernel|``;
* ``Einsum``: ``2 · ∏`` of the sizes of every index in the equation;
* ``RNN`` / ``GRU`` / ``LSTM``: ``2 · seq · batch · gates · hidden · (input + hidden) · directions``;
* pools with a window (``MaxPool``, ``AveragePool``, ``LpPool``): ``|output| · |kernel|``;
* elementwise ops, reductions, normalisations, reshapes, slices and gathers (the sets below): the
  elements they read plus the elements they write, each a small constant of work;
* **any other op is refused** (:class:`UnmodelledOp`, naming it): an op the bound does not model could
  hide arbitrary work behind small shapes (a 256×256 pooling window over a 512×512 image costs 1.7e10
  comparisons in outputs of 6.6e4 elements).

The bound is what a naive kernel would do; onnxruntime's kernels do no more
arithmetic than that, so a graph under the bound cannot be made slow by its
arithmetic (e.g. thousands of chained large ``MatMul`` nodes are refused).
"""

from __future__ import annotations

import math

import numpy as np

_GATES = {"RNN": 1, "GRU": 3, "LSTM": 4}
_CONTRACTIONS = {
    "MatMul",
    "MatMulInteger",
    "QLinearMatMul",
    "Gemm",
    "Conv",
    "ConvInteger",
    "QLinearConv",
    "ConvTranspose",
    "Einsum",
    *_GATES,
}
_WINDOW_POOLS = {"MaxPool", "AveragePool", "LpPool"}
#: Ops whose work is linear in the elements they read and write: elementwise maths, comparisons, casts,
#: reductions (one pass over the input), normalisations, and data movement (reshape, slice, gather, concat).
LINEAR_OPS = frozenset("""
Abs Acos Acosh Add And Asin Asinh Atan Atanh BitShift BitwiseAnd BitwiseNot BitwiseOr BitwiseXor Cast CastLike
Ceil Celu Clip Cos Cosh Div Dropout Elu Equal Erf Exp Floor Gelu Greater GreaterOrEqual HardSigmoid HardSwish
Identity IsInf IsNaN LeakyRelu Less LessOrEqual Log Max Mean Min Mish Mod Mul Neg Not Or PRelu Pow Reciprocal
Relu Round Selu Shrink Sigmoid Sign Sin Sinh Softplus Softsign Sqrt Sub Sum Tan Tanh ThresholdedRelu Where Xor
ArgMax ArgMin CumSum ReduceL1 ReduceL2 ReduceLogSum ReduceLogSumExp ReduceMax ReduceMean ReduceMin ReduceProd
ReduceSum ReduceSumSquare Softmax LogSoftmax Hardmax GlobalAveragePool GlobalMaxPool GlobalLpPool
BatchNormalization InstanceNormalization LayerNormalization GroupNormalization LpNormalization
MeanVarianceNormalization QuantizeLinear DequantizeLinear DynamicQuantizeLinear
Concat Constant ConstantOfShape DepthToSpace Expand Flatten Gather GatherElements GatherND OneHot Pad Range
Reshape Shape Size Slice SpaceToDepth Split Squeeze Tile Transpose Trilu Unsqueeze
""".split())  # fmt: skip
#: Ops the bound can model, for the refusal message.
MODELLED_OPS = frozenset(_CONTRACTIONS | _WINDOW_POOLS | LINEAR_OPS)


class UnmodelledOp(ValueError):
    """A node whose op the bound has no cost model for (the graph is refused rather than guessed at)."""

    def __init__(self, op: str, name: str):
        super().__init__(f"node {name!r} uses op {op!r}, which the static cost bound does not model")
        self.op = op


def value_shapes(model) -> dict[str, list[int]]:
    """Static shapes of every named value of a shape-inferred model (-1 where unknown)."""
    shapes: dict[str, list[int]] = {}
    graph = model.graph
    for vi in list(graph.input) + list(graph.value_info) + list(graph.output):
        if vi.type.HasField("tensor_type") and vi.type.tensor_type.HasField("shape"):
            shapes[vi.name] = [d.dim_value if d.HasField("dim_value") else -1 for d in vi.type.tensor_type.shape.dim]
    for t in graph.initializer:
        shapes[t.name] = list(t.dims)
    return shapes


def _size(shape) -> int:
    return int(np.prod(shape, dtype=np.float64)) if shape else 1


def node_flops(node, shapes: dict[str, list[int]]) -> float:
    """The arithmetic bound of one node (see the module docstring); inputs of unknown shape count as 0.

    Raises :class:`UnmodelledOp` for an op of another domain (custom operators) or one not modelled here.
    """
    if node.domain not in ("", "ai.onnx") or node.op_type not in MODELLED_OPS:
        raise UnmodelledOp(
            node.op_type if node.domain in ("", "ai.onnx") else f"{node.domain}.{node.op_type}",
            node.name or node.op_type,
        )
    ins = [shapes.get(name) for name in node.input if name]
    outs = [shapes.get(name) for name in node.output if name]
    known_in = [s for s in ins if s is not None and min(s, default=0) >= 0]
    known_out = [s for s in outs if s is not None and min(s, default=0) >= 0]
    op = node.op_type
    a = ins[0] if ins else None
    b = ins[1] if len(ins) > 1 else None
    if op in ("MatMul", "MatMulInteger") and a and b:
        return 2.0 * _size(known_out[0] if known_out else []) * (a[-1] if a else 1)
    if op == "QLinearMatMul" and len(ins) > 3 and ins[0] and known_out:
        return 2.0 * _size(known_out[0]) * ins[0][-1]
    if op == "Gemm" and a and b and known_out:
        trans_a = any(att.name == "transA" and att.i for att in node.attribute)
        k = a[0] if trans_a else a[-1]
        return 2.0 * _size(known_out[0]) * k
    if op in ("Conv", "ConvInteger", "QLinearConv", "ConvTranspose") and known_out:
        w = ins[3] if op == "QLinearConv" and len(ins) > 3 else b
        if w and len(w) >= 2:
            # W is [C_out, C_in/group, k...] (ConvTranspose: [C_in, C_out/group, k...]): w[1]·|k| per element.
            per_element = w[1] * _size(w[2:])
            return 2.0 * _size(a if op == "ConvTranspose" else known_out[0]) * per_element
    if op == "Einsum":
        eq = next((att.s.decode() for att in node.attribute if att.name == "equation"), "")
        lhs = eq.replace(" ", "").split("->")[0].split(",")
        sizes: dict[str, int] = {}
        for term, shape in zip(lhs, ins, strict=False):
            letters = [c for c in term if c.isalpha()]
            if shape is None or "." in term:
                return math.inf  # ellipses / unknown shapes: cannot bound, refuse
            for letter, dim in zip(letters, shape, strict=False):
                sizes[letter] = max(sizes.get(letter, 1), dim)
        return 2.0 * _size(list(sizes.values()))
    if op in _GATES and a and b:
        seq, batch, inp = a[0], a[1], a[2]
        directions, rows = b[0], b[1]
        hidden = rows // _GATES[op]
        return 2.0 * seq * batch * rows * (inp + hidden) * directions
    if op in _WINDOW_POOLS:
        kernel = next((list(att.ints) for att in node.attribute if att.name == "kernel_shape"), None)
        if not kernel or not known_out:
            return math.inf  # no window: cannot bound, refuse
        return float(_size(known_out[0]) * _size(kernel) + sum(_size(s) for s in known_in))
    if op in _CONTRACTIONS:
        return math.inf  # a contraction whose shapes did not fit its model: refuse rather than undercount
    return float(sum(_size(s) for s in known_in) + sum(_size(s) for s in known_out))


def step_flops(model) -> tuple[float, str]:
    """Total arithmetic bound of one step of a shape-inferred model, and the costliest node's name."""
    shapes = value_shapes(model)
    total, worst, worst_cost = 0.0, "", -1.0
    for node in model.graph.node:
        cost = node_flops(node, shapes)
        total += cost
        if cost > worst_cost:
            worst, worst_cost = node.name or node.op_type, cost
    return total, worst
