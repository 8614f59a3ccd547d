"""A fit stopped inside an epoch ends without TensorFlow's "Could not find callback" trace."""

import gc

import keras
import numpy as np

from epose.apps.training import run


class _Batches(keras.utils.PyDataset):
    def __len__(self):
        return 40

    def __getitem__(self, index):
        return np.full((2, 3), index, "float32"), np.ones((2, 1), "float32")


class _StopAfter(keras.callbacks.Callback):
    def on_train_batch_end(self, batch, logs=None):
        if batch >= 3:
            self.model.stop_training = True


def test_a_fit_stopped_inside_an_epoch_frees_its_iterator_without_a_trace(capfd):
    data = _Batches()
    model = keras.Sequential([keras.Input((3,)), keras.layers.Dense(1)])
    model.compile("sgd", "mse")
    model.fit(data, epochs=1, verbose=0, callbacks=[_StopAfter()])
    assert run._close_stopped_epoch(data) == 1
    assert run._close_stopped_epoch(data) == 0
    del model
    gc.collect()
    keras.backend.clear_session()
    assert "Could not find callback" not in capfd.readouterr().err


def test_only_a_py_dataset_is_looked_for():
    assert run._close_stopped_epoch([1, 2, 3]) == 0
