"""The bottom and the top of ePose for Keras 3's import stack.

``epose.core`` is the layer every other one stands on (numpy and OpenCV
only: configuration, naming, anchors, preprocessing, geometry, dataset
facts, file writing). ``epose.apps`` is the layer nothing imports: the
training run, inference, export and the command lines. Between them, from
the bottom up: ``efficientpose`` (the Keras model), ``generators`` (data) and
``eval`` (evaluation). ``docs/ARCHITECTURE.md`` draws the whole stack.
"""
