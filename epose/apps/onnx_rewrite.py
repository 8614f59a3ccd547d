"""Rewrites of a converted ONNX graph that ONNX Runtime runs faster, with the same results.

tf2onnx lowers Keras' ``GroupNormalization`` op by op, as TensorFlow computes it
in NHWC: a reshape to (N, H, W, G, C/G), three ``ReduceMean`` over the axes
(1, 2, 4), which are not contiguous, and a dozen element-wise nodes. ONNX
Runtime cannot keep its blocked convolution layout through that chain either,
so each norm also costs layout reorders. ``group_norms_to_instance_norms``
replaces each such chain with the same normalisation in NCHW::

    Transpose(NCHW) -> Reshape(N, G, C/G*H*W) -> InstanceNormalization
    -> Reshape(N, C, H, W) -> Mul(gamma) -> Add(beta) -> Transpose(NHWC)

``InstanceNormalization`` over (N, G, C/G*H*W) normalises each group with its
own mean and (biased) variance, which is GroupNormalization's definition; the
transposes cancel against the ones tf2onnx puts around the neighbouring
convolutions when ONNX Runtime optimises the graph, which then runs the
network faster (``benchmarks/bench_runtime.py`` measures it).

The functions take and return ``onnx.ModelProto`` and change nothing else.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class GroupNormSpec:
    """What the rewrite needs of one Keras GroupNormalization layer.

    Attributes:
        name: the layer's name (its op scope in the converted graph).
        groups: int G.
        epsilon: float added to the variance.
        gamma: (C,) float32 scale, or None for none.
        beta: (C,) float32 offset, or None for none.
    """

    name: str
    groups: int
    epsilon: float
    gamma: np.ndarray | None
    beta: np.ndarray | None

    @classmethod
    def of_layer(cls, layer):
        """The spec of a keras.layers.GroupNormalization, or None when it cannot be rewritten.

        Only float32 norms over the last (channel) axis are rewritten; others
        (channels-first layouts, mixed precision) keep tf2onnx's lowering.
        """
        if layer.axis != -1 or layer.compute_dtype != "float32":
            return None
        gamma = np.asarray(layer.gamma.numpy(), np.float32) if layer.scale else None
        beta = np.asarray(layer.beta.numpy(), np.float32) if layer.center else None
        return cls(layer.name, int(layer.groups), float(layer.epsilon), gamma, beta)


def group_norms_to_instance_norms(model, specs):
    """Replaces each converted GroupNormalization of ``specs`` with the NCHW form above.

    Args:
        model: onnx.ModelProto converted by tf2onnx from NHWC Keras layers.
        specs: iterable of GroupNormSpec (the float32 norms of the Keras model).
    Returns:
        (onnx.ModelProto, int): the rewritten model (a copy) and the number of
        norm calls replaced. A scope whose nodes do not have the expected
        shape (one reshape in, one reshape out) is left as it was.
    """
    import onnx  # optional: the ``export`` extra
    from onnx import numpy_helper

    model = _copy(model)
    graph = model.graph
    producers = {out: node for node in graph.node for out in node.output}
    initializers = {init.name for init in graph.initializer}
    consumers = _consumers(graph)
    replaced = 0
    for spec in specs:
        for scope in _scopes(graph, spec.name):
            found = _boundary(scope, producers, consumers, graph)
            if found is None:
                continue
            entry, exit_node = found
            constants, nodes = _nchw_norm(spec, entry.input[0], exit_node.output[0], f"{exit_node.name}__nchw")
            for name, value in constants.items():
                if name not in initializers:
                    graph.initializer.append(numpy_helper.from_array(value, name))
                    initializers.add(name)
            position = list(graph.node).index(exit_node)
            graph.node.remove(exit_node)
            for offset, node in enumerate(nodes):
                graph.node.insert(position + offset, node)
            producers = {out: node for node in graph.node for out in node.output}
            consumers = _consumers(graph)
            replaced += 1
    _remove_dead_nodes(graph)
    onnx.checker.check_model(model)
    return model, replaced


def _nchw_norm(spec, x, y, prefix):
    """(initializers {name: array}, nodes) of one GroupNormalization in NCHW, from tensor ``x`` to ``y``.

    Every new name starts with ``prefix``.
    """
    from onnx import helper  # optional: the ``export`` extra

    constants = {
        f"{prefix}/grouped_shape": np.array([0, spec.groups, -1], np.int64),
        f"{prefix}/ones": np.ones(spec.groups, np.float32),
        f"{prefix}/zeros": np.zeros(spec.groups, np.float32),
    }
    nodes = [
        helper.make_node("Transpose", [x], [f"{prefix}/nchw"], perm=[0, 3, 1, 2], name=f"{prefix}/to_nchw"),
        helper.make_node("Shape", [f"{prefix}/nchw"], [f"{prefix}/shape"], name=f"{prefix}/shape"),
        helper.make_node("Reshape", [f"{prefix}/nchw", f"{prefix}/grouped_shape"], [f"{prefix}/grouped"],
                         name=f"{prefix}/group"),
        helper.make_node("InstanceNormalization", [f"{prefix}/grouped", f"{prefix}/ones", f"{prefix}/zeros"],
                         [f"{prefix}/normalized"], epsilon=spec.epsilon, name=f"{prefix}/normalize"),
        helper.make_node("Reshape", [f"{prefix}/normalized", f"{prefix}/shape"], [f"{prefix}/ungrouped"],
                         name=f"{prefix}/ungroup"),
    ]
    last = f"{prefix}/ungrouped"
    for op, value, step in (("Mul", spec.gamma, "scale"), ("Add", spec.beta, "centre")):
        if value is not None:
            constants[f"{prefix}/{step}_by"] = value.reshape(-1, 1, 1)
            nodes.append(helper.make_node(op, [last, f"{prefix}/{step}_by"], [f"{prefix}/{step}d"],
                                          name=f"{prefix}/{step}"))
            last = f"{prefix}/{step}d"
    nodes.append(helper.make_node("Transpose", [last], [y], perm=[0, 2, 3, 1], name=f"{prefix}/to_nhwc"))
    return constants, nodes


def _copy(model):
    import onnx  # optional: the ``export`` extra

    copy = onnx.ModelProto()
    copy.CopyFrom(model)
    return copy


def _consumers(graph):
    found = {}
    for node in graph.node:
        for name in node.input:
            found.setdefault(name, []).append(node)
    return found


def _scopes(graph, layer_name):
    """Op-scope prefixes ``.../<layer_name>[_k]/`` of the graph's nodes, in order of appearance."""
    pattern = re.compile(rf"^(.*?(?:^|/){re.escape(layer_name)}(?:_\d+)?/)")
    seen = {}
    for node in graph.node:
        match = pattern.match(node.name)
        if match:
            seen.setdefault(match.group(1), []).append(node)
    return list(seen.values())


def _boundary(scope, producers, consumers, graph):
    """(entry Reshape, exit Reshape) of one norm's nodes, or None if the scope has another shape.

    The entry reshape takes the norm's input from outside the scope; the exit
    reshape produces the only tensor computed from that input and used
    outside the scope (folded constants that tf2onnx shares between scopes
    may be used outside too).
    """
    inside = {id(node) for node in scope}
    graph_outputs = {out.name for out in graph.output}

    def produced_inside(name):
        node = producers.get(name)
        return node is not None and id(node) in inside

    def used_outside(name):
        return name in graph_outputs or any(id(c) not in inside for c in consumers.get(name, []))

    entries = [n for n in scope if n.op_type == "Reshape" and n.input[0] in producers
               and not produced_inside(n.input[0])]
    exits = [n for n in scope if n.op_type == "Reshape" and produced_inside(n.input[0])
             and used_outside(n.output[0])]
    if len(entries) != 1 or len(exits) != 1:
        return None
    leaks = [out for n in scope if n is not exits[0] for out in n.output
             if used_outside(out) and not _is_constant(n, producers)]
    return None if leaks else (entries[0], exits[0])


def _is_constant(node, producers, depth=0):
    """True when a node computes only from initializers and constants (shared folded values)."""
    if depth > 8:
        return False
    for name in node.input:
        parent = producers.get(name)
        if parent is not None and not _is_constant(parent, producers, depth + 1):
            return False
    return True


def _subgraph_inputs(node):
    """Names that the subgraphs of a node (Loop, If, Scan bodies) read, at any depth."""
    names = set()
    for attr in node.attribute:
        graphs = ([attr.g] if attr.HasField("g") else []) + list(attr.graphs)
        for sub in graphs:
            for inner in sub.node:
                names.update(inner.input)
                names.update(_subgraph_inputs(inner))
    return names


def _remove_dead_nodes(graph):
    """Removes the nodes and initializers that no graph output depends on."""
    needed = {out.name for out in graph.output}
    kept = []
    for node in reversed(list(graph.node)):
        if any(out in needed for out in node.output):
            kept.append(node)
            needed.update(name for name in node.input if name)
            needed.update(_subgraph_inputs(node))
    kept.reverse()
    del graph.node[:]
    graph.node.extend(kept)
    for init in [init for init in graph.initializer if init.name not in needed]:
        graph.initializer.remove(init)
