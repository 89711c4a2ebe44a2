"""The CSTR FMU build: reproducible bytes, a valid model description, defaults that match the C."""

from __future__ import annotations

import subprocess
import sys
import zipfile
from pathlib import Path

from fmpy import read_model_description
from fmpy.fmi2 import FMU2Slave
from fmpy.validation import validate_fmu

ROOT = Path(__file__).resolve().parents[2]


def test_build_is_byte_reproducible(cstr_fmu: Path, tmp_path: Path) -> None:
    again = tmp_path / "again.fmu"
    subprocess.run(
        [sys.executable, str(ROOT / "fmu" / "build.py"), "--out", str(again)], check=True
    )
    assert again.read_bytes() == cstr_fmu.read_bytes()


def test_fmpy_validate_finds_no_problem(cstr_fmu: Path) -> None:
    assert validate_fmu(str(cstr_fmu)) == []


def test_archive_layout(cstr_fmu: Path) -> None:
    with zipfile.ZipFile(cstr_fmu) as zf:
        names = zf.namelist()
        assert names == sorted(names)
        assert {"modelDescription.xml", "binaries/linux64/CSTR.so", "sources/cstr.c"} <= set(names)
        assert all(i.date_time == (1980, 1, 1, 0, 0, 0) for i in zf.infolist())


def test_public_variable_contract(cstr_fmu: Path) -> None:
    md = read_model_description(str(cstr_fmu))
    by_name = {v.name: v for v in md.modelVariables}
    assert [by_name[n].causality for n in ("cA", "T")] == ["output", "output"]
    assert [by_name[n].causality for n in ("Tc", "cAf", "Tf")] == ["input"] * 3
    assert float(by_name["cAf"].start) == 1.0 and float(by_name["Tf"].start) == 350.0
    for name in ("q", "V", "k0", "E_R", "minus_dH", "rho", "cp", "UA", "rtol", "atol"):
        assert by_name[name].causality == "parameter", name
        assert by_name[name].unit is not None, name
    assert md.coSimulation.canGetAndSetFMUstate


def test_xml_start_values_equal_the_c_defaults(cstr_fmu: Path, tmp_path: Path) -> None:
    """The C source and modelDescription.xml are two files; this keeps them in step."""
    from fmpy import extract

    md = read_model_description(str(cstr_fmu))
    slave = FMU2Slave(
        guid=md.guid,
        unzipDirectory=extract(str(cstr_fmu), str(tmp_path / "x")),
        modelIdentifier="CSTR",
    )
    slave.instantiate()
    try:
        for v in md.modelVariables:
            got = (slave.getReal if v.type == "Real" else slave.getInteger)([v.valueReference])[0]
            assert got == type(got)(v.start), v.name
    finally:
        slave.freeInstance()


def test_fmpy_rebuilds_the_shipped_source(cstr_fmu: Path, tmp_path: Path) -> None:
    """The FMU ships sources/cstr.c: FMPy's own (cmake) build makes a working binary from it."""
    import numpy as np
    from fmpy import extract, simulate_fmu
    from fmpy.build import build_platform_binary

    from plantsim.fmu_plant import cstr_plant

    unzipped = Path(extract(str(cstr_fmu), str(tmp_path / "src")))
    for lib in (unzipped / "binaries").rglob("*.so"):
        lib.unlink()
    build_platform_binary(str(unzipped))
    assert list((unzipped / "binaries").rglob("CSTR.so"))
    res = simulate_fmu(
        str(unzipped),
        stop_time=0.3,
        output_interval=0.1,
        start_values={"cA": 0.6, "T": 349.0, "Tc": 305.0},
    )
    plant = cstr_plant(x0=[0.6, 349.0])
    ours = np.array([plant.step([305.0]) for _ in range(3)])
    np.testing.assert_allclose(np.stack([res["cA"][1:], res["T"][1:]], 1), ours, rtol=1e-9)
