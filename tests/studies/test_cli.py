"""The lazy ``plantsim`` command line: help without importing the studies, the same commands and
options as registering them all at once."""

from __future__ import annotations

import argparse
import importlib
import importlib.util
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from studies import cli
from studies.study import study_entries

HEAVY = ("torch", "stable_baselines3", "casadi", "matplotlib", "pyomo", "control")


def _imported_after(args: list[str]) -> set[str]:
    """Top-level modules imported by ``plantsim <args>`` (parsing only, in a fresh process)."""
    code = (
        "import sys, json\n"
        "from studies import cli\n"
        "try:\n"
        f"    cli.build_parser().parse_args({args!r})\n"
        "except SystemExit:\n"
        "    pass\n"
        "print(json.dumps(sorted({m.split('.')[0] for m in sys.modules})))\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True
    ).stdout
    return set(json.loads(out.strip().splitlines()[-1]))


def test_help_imports_no_heavy_module() -> None:
    mods = _imported_after(["--help"])
    assert not mods & set(HEAVY), sorted(mods & set(HEAVY))
    mods = _imported_after(["study", "--help"])
    assert not mods & set(HEAVY), sorted(mods & set(HEAVY))


def _studies_loaded_after(args: list[str]) -> list[str]:
    code = (
        "import sys\n"
        "from studies import cli\n"
        "try:\n"
        f"    cli.build_parser().parse_args({args!r})\n"
        "except SystemExit:\n"
        "    pass\n"
        "print(sorted(m for m in sys.modules if m.startswith('studies.')))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    return eval(out.stdout.strip().splitlines()[-1])


def test_help_imports_no_study_module() -> None:
    modules = {e.target.partition(":")[0] for e in study_entries().values()}
    for args in (["--help"], ["study", "--help"]):
        loaded = _studies_loaded_after(args)
        assert not modules & set(loaded), (args, loaded)
        assert "studies.demo" not in loaded and "studies.sets_study" not in loaded


def test_a_command_imports_only_its_module() -> None:
    loaded = _studies_loaded_after(["sets", "compute", "--preset", "quick"])
    assert "studies.sets_study" in loaded
    assert "studies.offline_training" not in loaded and "studies.objectives" not in loaded
    loaded = _studies_loaded_after(["study", "timing", "--preset", "quick"])
    assert "studies.timing" in loaded and "studies.objectives" not in loaded


def _subparsers(parser: argparse.ArgumentParser) -> argparse._SubParsersAction:  # type: ignore[type-arg]
    return next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))


def _help_lines(action: argparse._SubParsersAction) -> dict[str, str]:  # type: ignore[type-arg]
    return {a.dest: a.help for a in action._choices_actions}


def test_listed_help_lines_are_what_each_study_says() -> None:
    lazy = cli.build_parser()
    eager = cli.build_parser(lazy=False)
    top_lazy, top_eager = _subparsers(lazy), _subparsers(eager)
    assert _help_lines(top_lazy) == _help_lines(top_eager)
    study_lazy = _subparsers(top_lazy.choices["study"])
    study_eager = _subparsers(top_eager.choices["study"])
    assert list(_help_lines(study_lazy)) == [
        "offline-training",
        "sampling-efficiency",
        "online-stability",
        "online-robust",
        "timing",
        "objectives",
    ]
    assert _help_lines(study_lazy) == _help_lines(study_eager)
    for entry in study_entries().values():
        assert entry.load().help == entry.help


@pytest.mark.parametrize(
    "argv",
    [
        ["sets", "compute", "--robust", "--preset", "quick", "--out", "x"],
        ["study", "offline-training", "--preset", "quick", "--runs", "2", "--trainer", "sb3"],
        ["study", "sampling-efficiency", "--workers", "1"],
        ["study", "online-stability", "--preset", "default"],
        ["study", "online-robust"],
        ["study", "timing", "--preset", "paper"],
        ["study", "objectives", "--no-mpc"],
        ["demo", "--steps", "3"],
    ],
)
def test_lazy_and_eager_parse_the_same(argv: list[str]) -> None:
    a = vars(cli.build_parser().parse_args(argv))
    b = vars(cli.build_parser(lazy=False).parse_args(argv))
    assert a == b


def test_every_command_row_registers_its_command() -> None:
    for name, module, _ in cli.COMMANDS:
        if importlib.util.find_spec(module) is None:
            continue
        sub = argparse.ArgumentParser().add_subparsers()
        importlib.import_module(module).add_cli(sub)
        assert name in sub.choices, (module, name)


def test_unknown_arguments_still_name_themselves(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as e:
        cli.main(["study", "timing", "--bogus", "1"])
    assert e.value.code == 2
    assert "unrecognized arguments: --bogus 1" in capsys.readouterr().err


def test_a_sub_study_help_lists_its_options(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit):
        cli.main(["study", "timing", "--help"])
    out = capsys.readouterr().out
    assert "usage: plantsim study timing" in out and "--set-file" in out


# -- options derived from the config dataclasses --------------------------------------------------
def _scalar_fields(cls: type, prefix: str = "") -> list[str]:
    """Every field of ``cls`` (nested configs recursively) the command line can take."""
    import dataclasses
    import typing

    from studies.flags import _dataclass_of, _parser_of

    out = []
    hints = typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):
        if not prefix and f.name in ("preset", "plant"):
            continue
        sub = _dataclass_of(hints[f.name])
        if sub is not None:
            out += _scalar_fields(sub, f"{prefix}{f.name}.")
        elif hints[f.name] is bool or _parser_of(hints[f.name]) is not None:
            out.append(prefix + f.name)
    return out


@pytest.mark.parametrize("name", list(study_entries()))
def test_every_setting_of_a_study_is_a_flag_with_its_docstring(name: str) -> None:
    from studies.flags import _plain, field_docs

    study = study_entries()[name].load()
    parser = argparse.ArgumentParser()
    study.add_cli(parser.add_subparsers())
    sub = _subparsers(parser).choices[name]
    flags = {o for a in sub._actions for o in a.option_strings}
    fields = _scalar_fields(study.config)
    assert fields, name
    for path in fields:
        assert "--" + path.replace("_", "-") in flags, (name, path)
    # the help is the field's docstring (one copy of each help line)
    docs = field_docs(study.config)
    by_flag = {o: a.help for a in sub._actions for o in a.option_strings}
    for path in fields:
        if "." in path or path not in docs:
            continue
        assert _plain(docs[path]) in by_flag["--" + path.replace("_", "-")], (name, path)


def test_given_flags_reach_the_config_nested_ones_too() -> None:
    study = study_entries()["online-robust"].load()
    args = cli.build_parser().parse_args(
        ["study", "online-robust", "--episodes", "3", "--checks", "sound,nominal",
         "--supervisor.max-itr", "2", "--worst.grid", "5"]
    )  # fmt: skip
    cfg = study.config_from_args(args)
    assert cfg.episodes == 3 and cfg.checks == ("sound", "nominal")
    assert cfg.supervisor.max_itr == 2 and cfg.worst.grid == 5
    quick = study.config_from_args(cli.build_parser().parse_args(["study", "online-robust"]))
    assert cfg.milp_episodes == quick.milp_episodes  # what was not given is the preset's
    assert quick.preset == "quick"


@pytest.mark.parametrize(
    ("argv", "words"),
    [
        (["study", "online-robust", "--checks", ""], ["checks", "sound"]),
        (["study", "online-robust", "--episodes", "0"], ["episodes", ">= 1"]),
        (["study", "timing", "--seed", "-1"], ["seed"]),
        (["study", "offline-training", "--ppo.learning-rate", "inf"], ["learning_rate", "finite"]),
    ],
)
def test_a_bad_setting_is_one_line_naming_it(
    argv: list[str], words: list[str], capsys: pytest.CaptureFixture[str]
) -> None:
    assert cli.main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1, err
    assert all(w in err for w in words), err


def test_a_value_of_the_wrong_kind_is_refused_by_the_parser(
    capsys: pytest.CaptureFixture[str],
) -> None:
    with pytest.raises(SystemExit) as e:
        cli.main(["study", "timing", "--samples", "many"])
    assert e.value.code == 2
    assert "--samples: expected an integer, got 'many'" in capsys.readouterr().err


# -- a new study in one file ----------------------------------------------------------------------
STUDY_MODULE = '''
"""A study of a user's own: counts to its config's steps."""
from dataclasses import dataclass
from pathlib import Path

from plantsim.config import ConfigError
from plantsim.io import write_json_atomic
from studies.study import Study


@dataclass(frozen=True)
class CountConfig:
    preset: str = "default"
    """Preset name."""
    steps: int = 3
    """How far to count."""
    out: str = "results"
    """Results root."""

    def __post_init__(self) -> None:
        if self.steps < 1:
            raise ConfigError(f"CountConfig.steps must be >= 1, got {self.steps}")


class Count(Study):
    name = "count"
    help = "count to a number"
    config = CountConfig
    presets = "count"

    def run(self, config: CountConfig) -> Path:
        folder = Path(config.out) / self.name / config.preset
        folder.mkdir(parents=True, exist_ok=True)
        write_json_atomic(folder / "results.json", {"counted": list(range(config.steps))})
        return folder
'''


def test_a_study_in_one_file_runs_from_the_command_line(tmp_path: Path) -> None:
    """A plugin study: one module, its presets, and the entry point an installed package lists."""
    pkg = tmp_path / "site"
    (pkg / "presets" / "count").mkdir(parents=True)
    (pkg / "my_count_study.py").write_text(STUDY_MODULE, encoding="utf-8")
    for preset, steps in (("quick", 2), ("default", 4), ("paper", 8)):
        (pkg / "presets" / "count" / f"{preset}.json").write_text(
            json.dumps({"preset": preset, "steps": steps}), encoding="utf-8"
        )
    dist = pkg / "my_count_study-1.0.dist-info"
    dist.mkdir()
    (dist / "METADATA").write_text("Name: my-count-study\nVersion: 1.0\n", encoding="utf-8")
    (dist / "entry_points.txt").write_text(
        "[plantsim.studies]\ncount = my_count_study:Count\n", encoding="utf-8"
    )
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(pkg), *sys.path])}

    def plantsim(*args: str) -> subprocess.CompletedProcess[str]:
        return subprocess.run(
            [sys.executable, "-m", "studies.cli", *args],
            capture_output=True, text=True, env=env, cwd=tmp_path,
        )  # fmt: skip

    listed = plantsim("study", "--help")
    assert "count to a number" in listed.stdout, listed
    done = plantsim("study", "count", "--out", "res")
    assert done.returncode == 0, done.stderr
    assert json.loads((tmp_path / "res/count/quick/results.json").read_text())["counted"] == [0, 1]
    done = plantsim("study", "count", "--preset", "paper", "--steps", "5", "--out", "res")
    assert done.returncode == 0, done.stderr
    assert len(json.loads((tmp_path / "res/count/paper/results.json").read_text())["counted"]) == 5
    bad = plantsim("study", "count", "--steps", "0")
    assert bad.returncode == 2 and "CountConfig.steps must be >= 1, got 0" in bad.stderr


# -- answers at once: no heavy library before the work starts ------------------------------------
LIGHT = ("torch", "stable_baselines3", "gymnasium", "pyomo", "control", "matplotlib")


def _heavy_after(code: str) -> list[str]:
    out = subprocess.run(
        [sys.executable, "-c", code + "\nprint(sorted({m.split('.')[0] for m in sys.modules}))"],
        capture_output=True, text=True, check=True,
    )  # fmt: skip
    return sorted(set(eval(out.stdout.strip().splitlines()[-1])) & set(LIGHT))


@pytest.mark.parametrize("name", list(study_entries()))
def test_a_study_module_and_its_help_import_no_heavy_library(name: str) -> None:
    target = study_entries()[name].target.partition(":")[0]
    assert _heavy_after(f"import sys\nimport {target}") == []
    code = (
        "import sys\nfrom studies import cli\n"
        f"try:\n    cli.main(['study', {name!r}, '--help'])\nexcept SystemExit:\n    pass"
    )
    assert _heavy_after(code) == []


def test_a_config_error_is_found_before_any_heavy_import() -> None:
    code = (
        "import sys\nfrom studies import cli\n"
        "assert cli.main(['study', 'online-robust', '--episodes', '0']) == 2\n"
        "assert cli.main(['study', 'offline-training', '--ppo.gamma', 'inf']) == 2\n"
        "assert cli.main(['demo', '--steps', '0']) == 2"
    )
    assert _heavy_after(code) == []
