"""Progress bars end their line: a bar drawn by a new postfix alone (tqdm's ``refresh``)
was left without its final state or newline when the stream is not a terminal, and the next
log record was written on its line (a new user's piped ``train.py`` output); and a postfix
set before the bar's delay drew it at once."""

from __future__ import annotations

import logging
import time
from types import SimpleNamespace

from torchpromp import progress
from torchpromp.model import regularization_choice


def test_a_bar_drawn_by_its_postfix_ends_with_its_final_state(capsys):
    bar = progress.progress_bar(24, "LOOCV", delay=0.2, unit="fold")
    time.sleep(0.25)
    bar.set_postfix_str("K=3")            # drawn (after the delay), the update throttled
    bar.update(24)
    bar.close()
    out = capsys.readouterr().err
    assert "0/24" in out and out.endswith("\n")
    assert "24/24" in out.splitlines()[-1].split("\r")[-1]


def test_a_postfix_before_the_delay_draws_nothing(capsys):
    bar = progress.progress_bar(24, "LOOCV", delay=5.0, unit="fold")
    bar.set_postfix_str("K=3")
    bar.update(24)
    bar.close()
    assert capsys.readouterr().err == ""


def test_a_repeated_choice_is_logged_once(caplog):
    """train.py's leave-one-out score refits its demos to choose once for all folds: the
    choice at the top of a grid, already logged by the fit, is not logged again at INFO."""
    sel = SimpleNamespace(reg=1e-3, shrinkage=0.0, noise=2.0, variance_scale=5.0)
    with caplog.at_level(logging.DEBUG, logger=regularization_choice.logger.name):
        regularization_choice.log_choice(sel, {})
        with regularization_choice.repeated_choice():
            regularization_choice.log_choice(sel, {})
    levels = [r.levelno for r in caplog.records]
    assert levels == [logging.INFO, logging.DEBUG]
    assert "at the top of its grid: variance_scale" in caplog.records[0].getMessage()
