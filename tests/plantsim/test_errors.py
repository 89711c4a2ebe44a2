"""One base class for the toolkit's errors: every purposeful error is a PlantsimError and keeps
its builtin base; a backup input outside R is an OutsideSetError; the CLI reports them in one
line."""

from __future__ import annotations

import numpy as np
import pytest

from controllers.ppo_config import PPOConfig
from plantsim.config import ConfigError
from plantsim.economics import SteadyStateError
from plantsim.errors import PlantsimError
from plantsim.fmu_plant import FMUError
from plantsim.invariance import (
    BackupTable,
    CISConfig,
    CSTREnclosureModel,
    Grid,
    ModelEvaluationError,
    OutsideSetError,
    SetMismatchError,
    compute_invariant_set,
)
from plantsim.io import CorruptFileError, MissingFileError
from plantsim.model import ModelError
from plantsim.rewards import ObjectiveError
from plantsim.sets import EmptySetError, PolytopeError
from plantsim.spec import Box, SpecError
from studies.cli import main as cli_main

VALUE_ERRORS = [
    SpecError,
    ConfigError,
    CorruptFileError,
    PolytopeError,
    EmptySetError,
    SetMismatchError,
    OutsideSetError,
    ObjectiveError,
]
RUNTIME_ERRORS = [FMUError, ModelError, ModelEvaluationError, SteadyStateError]


@pytest.mark.parametrize("cls", VALUE_ERRORS)
def test_value_errors_are_plantsim_errors_and_value_errors(cls: type) -> None:
    assert issubclass(cls, PlantsimError)
    assert issubclass(cls, ValueError)
    with pytest.raises(ValueError):  # an existing ``except ValueError`` still catches it
        raise cls("bad value")


@pytest.mark.parametrize("cls", RUNTIME_ERRORS)
def test_runtime_errors_are_plantsim_errors_and_runtime_errors(cls: type) -> None:
    assert issubclass(cls, PlantsimError)
    assert issubclass(cls, RuntimeError)
    assert not issubclass(cls, ValueError)


def test_missing_file_error_is_a_file_not_found_error() -> None:
    assert issubclass(MissingFileError, PlantsimError)
    assert issubclass(MissingFileError, FileNotFoundError)


def test_outside_set_error_is_a_spec_error() -> None:
    # callers that caught the SpecError of backup_input before it had its own class still do
    assert issubclass(OutsideSetError, SpecError)


def test_errors_raised_by_the_toolkit_are_caught_by_the_base() -> None:
    with pytest.raises(PlantsimError, match="clip_range"):
        PPOConfig(clip_range=0.0)
    with pytest.raises(PlantsimError, match="CISConfig.n_cells"):
        CISConfig(n_cells=(0, 10))
    with pytest.raises(PlantsimError, match="degenerate"):
        Grid(Box((0.0, 1.0), (0.0, 2.0)), (2, 2))


def _table() -> BackupTable:
    # a 2 x 2 grid over the unit square whose table covers the lower-left cell only
    grid = Grid(Box((0.0, 0.0), (1.0, 1.0)), (2, 2))
    inputs = np.array([[1.0], [2.0]])
    return BackupTable(
        grid,
        inputs,
        np.array([0], dtype=np.int64),
        np.array([[False, True]]),
        np.array([1], dtype=np.int64),
    )


def test_backup_input_outside_the_table_raises_outside_set_error() -> None:
    table = _table()
    assert table.backup_input([0.2, 0.2]).tolist() == [2.0]
    with pytest.raises(OutsideSetError, match=r"state \[0\.9, 0\.9\].*outside R"):
        table.backup_input([0.9, 0.9])
    with pytest.raises(OutsideSetError):  # outside X altogether
        table.backup_input([[0.2, 0.2], [5.0, 0.2]])
    with pytest.raises(OutsideSetError):
        table.safe_inputs([0.9, 0.1])
    # a malformed state is not "outside R": it stays a plain SpecError
    with pytest.raises(SpecError) as info:
        table.backup_input([0.2, np.nan])
    assert not isinstance(info.value, OutsideSetError)


def test_invariant_set_backup_input_outside_r() -> None:
    # a coarse but certified CIS (seconds)
    cis = compute_invariant_set(
        CSTREnclosureModel(), CISConfig(n_cells=(32, 32), n_inputs=(13,), outer=False)
    )
    x_in = cis.polytope.sample(np.random.default_rng(0), 1)[0]
    assert cis.backup_input(x_in).shape == (1,)
    corner = np.array([0.999, 354.99])  # the ignition corner of X is far outside the CIS
    assert not cis.contains(corner)
    with pytest.raises(OutsideSetError, match="outside R"):
        cis.backup_input(corner)


def test_cli_reports_a_toolkit_error_in_one_line(capsys: pytest.CaptureFixture[str]) -> None:
    code = cli_main(["study", "timing", "--set-file", "no/such/rcis.json", "--out", "/nonexistent"])
    err = capsys.readouterr().err
    assert code == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith("plantsim study timing: error: ")
    assert "no/such/rcis.json" in lines[0]
    assert "Traceback" not in err


def test_cli_catches_the_base_class(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    # any PlantsimError a command raises — here one that is neither a ValueError nor a
    # RuntimeError, so only the base class can catch it — ends in one line and exit status 2
    class Odd(PlantsimError):
        pass

    def boom(args: object) -> int:
        raise Odd("the odd error, naming the bad value 42")

    import studies.cli as cli
    import studies.demo as demo

    monkeypatch.setattr(demo, "_command", boom)
    assert cli.main(["demo"]) == 2
    err = capsys.readouterr().err
    assert err == "plantsim demo: error: the odd error, naming the bad value 42\n"


def test_cli_lets_a_bug_keep_its_traceback(monkeypatch: pytest.MonkeyPatch) -> None:
    def bug(args: object) -> int:
        raise KeyError("a bug")

    import studies.cli as cli
    import studies.demo as demo

    monkeypatch.setattr(demo, "_command", bug)
    with pytest.raises(KeyError):
        cli.main(["demo"])


def test_every_error_of_the_toolkit_is_defined_in_errors_py_on_plantsim_error() -> None:
    """One module holds them all (the old homes import them): no error class is defined in any
    other module of the package, and each one is a PlantsimError."""
    import ast
    from pathlib import Path

    import plantsim.errors as errors

    root = Path(errors.__file__).resolve().parent.parent
    elsewhere = []
    for pkg in ("plantsim", "controllers", "studies"):
        for f in (root / pkg).rglob("*.py"):
            if f.name == "errors.py" and f.parent.name == "plantsim":
                continue
            for node in ast.walk(ast.parse(f.read_text(encoding="utf-8"))):
                if isinstance(node, ast.ClassDef) and node.name.endswith("Error"):
                    elsewhere.append(f"{f.relative_to(root)}: {node.name}")
    assert elsewhere == []
    names = [n for n in errors.__all__ if n != "PlantsimError"]
    assert len(names) >= 24
    for n in names:
        assert issubclass(getattr(errors, n), errors.PlantsimError), n
    from controllers.mpc import MPCError
    from controllers.safety import WorstCaseError
    from plantsim.reference import ReferenceSolverError

    for cls in (MPCError, WorstCaseError, ReferenceSolverError):  # once plain RuntimeErrors
        assert issubclass(cls, errors.PlantsimError) and issubclass(cls, RuntimeError)
