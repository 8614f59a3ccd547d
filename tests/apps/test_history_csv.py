"""history.csv: the run's own log keys as columns, and a resumed run's rows under the file's header."""

import csv

import keras
import numpy as np

from epose.apps.training.callbacks import HistoryCSV


class Metric(keras.callbacks.Callback):
    """Adds a log key at the end of each epoch, as the evaluation callback does."""

    def __init__(self, name):
        super().__init__()
        self.name = name

    def on_epoch_end(self, epoch, logs=None):
        logs[self.name] = float(epoch)


def _fit(path, append, epochs, initial_epoch=0, metric="ADD"):
    model = keras.Sequential([keras.Input((2,)), keras.layers.Dense(1)])
    model.compile(optimizer="sgd", loss="mse")
    data = np.ones((4, 2), np.float32), np.zeros((4, 1), np.float32)
    model.fit(*data, epochs=epochs, initial_epoch=initial_epoch, verbose=0,
              callbacks=[Metric(metric), HistoryCSV(str(path), append=append)])


def _rows(path):
    with open(path, newline="") as handle:
        return list(csv.DictReader(handle))


def test_no_val_columns_without_validation_and_a_resume_keeps_the_files_columns(tmp_path):
    path = tmp_path / "history.csv"
    _fit(path, append=False, epochs=2)
    rows = _rows(path)
    assert list(rows[0]) == ["epoch", "ADD", "loss"]
    assert [row["epoch"] for row in rows] == ["0", "1"] and rows[1]["ADD"] == "1.0"

    # The resumed part logs another key as well: its rows keep the file's columns.
    _fit(path, append=True, epochs=3, initial_epoch=2, metric="mAP")
    rows = _rows(path)
    assert list(rows[0]) == ["epoch", "ADD", "loss"] and len(path.read_text().splitlines()) == 4
    assert rows[2]["epoch"] == "2" and rows[2]["ADD"] == "NA" and float(rows[2]["loss"]) >= 0
