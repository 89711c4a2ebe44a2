"""Every Python block of the README and of ``docs/`` runs as written.

Each block runs on its own (a fresh namespace) in a temporary folder that holds coarse certified
sets at the paths the examples use (``results/sets/cis.json``, ``rcis.json``; a relative set path
is looked for in the current folder first). Only sizes are made small — ``1_000`` and ``2_000``
(episodes, test states, instances) become 20 — and the PythonFMU example's FMU path is that of
an FMU built here (``fmu/pythonfmu/build.py``, about a second).
"""

from __future__ import annotations

import importlib.util
import re
import sys
import types
from pathlib import Path

import pytest

from plantsim.invariance import CISConfig, CSTREnclosureModel, FitConfig, compute_invariant_set
from studies import study as study_registry

ROOT = Path(__file__).resolve().parent.parent
DOCS = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
PY_FMU = "build/fmu/van_de_vusse_pythonfmu.fmu"


def _blocks() -> list[tuple[str, int, str]]:
    out = []
    for f in DOCS:
        for i, b in enumerate(re.findall(r"```python\n(.*?)```", f.read_text("utf-8"), re.S)):
            out.append((f.relative_to(ROOT).as_posix(), i, b))
    return out


BLOCKS = _blocks()


def test_the_docs_have_their_examples() -> None:
    names = [n for n, _, _ in BLOCKS]
    assert names.count("README.md") == 1, "the README has one Python example"
    readme = next(b for n, _, b in BLOCKS if n == "README.md")
    assert "agent.train(" in readme and "failure_rate(" in readme
    assert 'load_set("results/sets/cis.json")' in readme
    assert len(BLOCKS) >= 6


@pytest.fixture(scope="module")
def workdir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("docs")
    sets = root / "results" / "sets"
    coarse = CISConfig(n_cells=(32, 32), n_inputs=(13,), outer=False)
    compute_invariant_set(CSTREnclosureModel(), coarse).save(sets / "cis.json")
    robust = CISConfig(n_cells=(64, 64), n_inputs=(21,), substeps=4, outer=False)
    fit = FitConfig(n_directions=16, regrow_steps=1)
    compute_invariant_set(CSTREnclosureModel(), robust, fit, robust=True).save(sets / "rcis.json")
    spec = importlib.util.spec_from_file_location("_docs_pyfmu", ROOT / "fmu/pythonfmu/build.py")
    assert spec and spec.loader
    build = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(build)
    build.build(root / "van_de_vusse_pythonfmu.fmu")
    return root


@pytest.mark.parametrize(("doc", "i", "code"), BLOCKS, ids=[f"{n}#{i}" for n, i, _ in BLOCKS])
def test_every_python_block_of_the_docs_runs(
    doc: str, i: int, code: str, workdir: Path, monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
) -> None:  # fmt: skip
    small = code.replace("1_000", "20").replace("2_000", "20")
    small = small.replace(PY_FMU, str(workdir / "van_de_vusse_pythonfmu.fmu"))
    monkeypatch.chdir(workdir)
    module = types.ModuleType(f"docs_example_{Path(doc).stem}_{i}")  # a module, as a file is
    monkeypatch.setitem(sys.modules, module.__name__, module)
    monkeypatch.setattr(study_registry, "_REGISTERED", dict(study_registry._REGISTERED))
    scope = module.__dict__
    exec(compile(small, f"{doc} (Python block {i})", "exec"), scope)
    out = capsys.readouterr().out
    if "agent.train(" in code and "failure_rate(" in code:  # the README's example
        assert re.fullmatch(r"\d+\.\d\d% of 20 test episodes left R", out.strip()), out
        assert scope["agent"].episodes_done == 20  # type: ignore[attr-defined]
