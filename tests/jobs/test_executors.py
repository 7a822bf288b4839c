"""The local executor's memory-aware admission and estimate; the solver choice."""

import pytest

from usdfacekey.cli.main import main
from usdfacekey.engine.solver_choice import SOLVER_VARIABLE, cholmod_installed, requested_solver
from usdfacekey.jobs.executors import admits, estimate_bytes
from usdfacekey.jobs.generate import BATCH_MEMORY_BYTES


def test_big_targets_do_not_run_together():
    big, small = estimate_bytes(295_360), estimate_bytes(18_460)
    assert small < big and estimate_bytes(0) > 0
    assert big - small < BATCH_MEMORY_BYTES + 295_360 * 3000    # the batch budget bounds the expressions' part
    budget = 1.5 * big
    assert admits([], big, budget, 2)                  # alone, always
    assert not admits([big], big, budget, 2)           # two big ones would not fit
    assert admits([big], small, budget, 2)             # a small one beside a big one does
    assert not admits([small, small], small, 10 * budget, 2)   # no free worker
    assert admits([], 10 * budget, budget, 2)          # bigger than the budget: runs alone


def test_solver_choice(monkeypatch):
    monkeypatch.setenv(SOLVER_VARIABLE, "superlu")
    assert requested_solver() == "superlu"
    monkeypatch.setenv(SOLVER_VARIABLE, "auto")
    assert requested_solver() == ("cholmod" if cholmod_installed() else "superlu")
    monkeypatch.setenv(SOLVER_VARIABLE, "magic")
    with pytest.raises(ValueError, match="USDFACEKEY_SOLVER"):
        requested_solver()


def test_a_bad_solver_variable_is_a_usage_error(monkeypatch, capsys):
    monkeypatch.setenv(SOLVER_VARIABLE, "magic")
    assert main(["inspect", "nothing.usda"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("usdfacekey: error:") and "USDFACEKEY_SOLVER" in err
