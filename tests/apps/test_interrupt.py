"""The first Ctrl-C of a training run stops it between two steps; a second one at once.

Driven by hand with real SIGINTs sent to this process; no model is built.
"""

import os
import signal

import pytest

from epose.apps.training.callbacks import InterruptBetweenSteps


def _ctrl_c():
    os.kill(os.getpid(), signal.SIGINT)


@pytest.fixture
def default_sigint():
    """Python's own SIGINT handler for the test (a background test run may inherit SIGINT ignored)."""
    before = signal.signal(signal.SIGINT, signal.default_int_handler)
    yield
    signal.signal(signal.SIGINT, before)


def test_the_first_ctrl_c_stops_at_the_end_of_the_step_and_a_second_at_once(default_sigint, capsys):
    with InterruptBetweenSteps() as interrupt:
        _ctrl_c()  # the step in progress is not interrupted
        assert interrupt.requested
        assert "stopping after this step" in capsys.readouterr().err
        with pytest.raises(KeyboardInterrupt):
            interrupt.on_train_batch_end(0)
        with pytest.raises(KeyboardInterrupt):
            _ctrl_c()  # the handler before is back: at once
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler


def test_a_ctrl_c_during_an_epochs_end_stops_before_the_next_epoch(default_sigint):
    with InterruptBetweenSteps() as interrupt:
        interrupt.on_epoch_begin(0)
        interrupt.on_train_batch_end(0)  # nothing asked: training goes on
        _ctrl_c()  # say, during the evaluation of on_epoch_end
        with pytest.raises(KeyboardInterrupt):
            interrupt.on_epoch_begin(1)


def test_the_handler_is_put_back_and_an_ignored_sigint_stays_ignored(default_sigint):
    with InterruptBetweenSteps() as interrupt:
        assert signal.getsignal(signal.SIGINT) != signal.default_int_handler
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler and not interrupt.requested
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    with InterruptBetweenSteps():
        assert signal.getsignal(signal.SIGINT) is signal.SIG_IGN
