"""Applications: the training run, inference, export and the command lines.

The top of the import stack: these modules import the model, data and
evaluation layers; nothing below imports them.
"""
