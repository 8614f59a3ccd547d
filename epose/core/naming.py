"""The one rule that maps the original layer names to Keras 3 names.

Keras 3 forbids ``/`` in layer names, and 86 of the original phi-0 layer
names contain one (``fpn_cells/cell_0/fnode0/add``, ``resample_p6/conv2d``).
The port writes each ``/`` as ``.`` and keeps every other name unchanged.
No original name contains a ``.``, so the rule is reversible:
``original_name(keras_name(n)) == n`` for every original name ``n``.
"""

SEPARATOR = "/"
REPLACEMENT = "."


def keras_name(original: str) -> str:
    """Keras 3 layer name of an original layer name (``/`` -> ``.``)."""
    if REPLACEMENT in original:
        raise ValueError(
            f"Original layer name {original!r} already contains {REPLACEMENT!r}; "
            "the naming rule would not be reversible."
        )
    return original.replace(SEPARATOR, REPLACEMENT)


def original_name(keras: str) -> str:
    """Original layer name of a Keras 3 layer name (``.`` -> ``/``)."""
    return keras.replace(REPLACEMENT, SEPARATOR)
