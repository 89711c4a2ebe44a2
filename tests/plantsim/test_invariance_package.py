"""plantsim.invariance as a package: its public names import, and the set hashes are the ones
the one-file module computed (set files written before the split stay valid)."""

from __future__ import annotations

import plantsim.invariance as inv
from plantsim.cstr import CSTR_SPEC


def test_all_is_importable() -> None:
    for name in inv.__all__:
        assert hasattr(inv, name), name


def test_hashes_are_those_of_the_one_file_module() -> None:
    # computed with the former plantsim/invariance.py (the same values are in set files
    # written before the split, so they are reused, not recomputed)
    model = inv.CSTREnclosureModel().to_dict()
    nominal = inv.model_hash(CSTR_SPEC, model, False)
    assert nominal == "361e97ece54b6f2b833ddc6fd31bd7499ae56aea800cd7576c33053b68d962ae"
    assert (
        inv.model_hash(CSTR_SPEC, model, True)
        == "b1c953e79d012b590f4f870d5f615ae9e9b493328200753d5ebf697c3c22ccb4"
    )
    assert (
        inv.config_hash(nominal, inv.CISConfig(), inv.FitConfig(), {"preset": "default"})
        == "7e509778e5eda3801786c00431dd8e42ad45f4beb5928cc74a47a7f8e48a9b57"
    )
